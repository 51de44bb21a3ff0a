"""PPO training throughput: ``python benchmarks/train.py [--source elsa] [--frames 1920]`` prints JSON.

Aircraft-steps per second of collection and of PPO updates (each aircraft-step counted once
per epoch) with 1 and 2 collector workers, each measured by a short run of the PPO recipe
(``torchrl_atc.recipes.ppo``) in the same process, so the 1 → 2 ratio is what to compare across machines.
"""

import argparse
import json
import tempfile

from torchrl_atc.recipes import ppo


def main(argv=None) -> dict:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--source", default="elsa", help="traffic (default: %(default)s)")
    p.add_argument("--frames", type=int, default=1_920, help="environment steps per measurement (default: %(default)s)")
    args = p.parse_args(argv)
    figures = {"source": args.source, "frames": args.frames}
    for workers in (1, 2):
        with tempfile.TemporaryDirectory() as runs:
            cfg = ppo.Config(source=args.source, workers=workers, frames=args.frames, steps_per_batch=40,
                             scenarios_per_env=4, epochs=4, validation_scenarios=1, runs=runs)
            s = ppo.train(cfg)
        figures[f"workers{workers}_collect_aircraft_steps_per_s"] = s["aircraft_steps"] / s["collect_seconds"]
        figures[f"workers{workers}_update_aircraft_steps_per_s"] = s["aircraft_steps"] * cfg.epochs / s["update_seconds"]
        figures[f"workers{workers}_collect_seconds"] = s["collect_seconds"]
        figures[f"workers{workers}_update_seconds"] = s["update_seconds"]
    figures["collect_ratio_2_over_1"] = (figures["workers2_collect_aircraft_steps_per_s"]
                                         / figures["workers1_collect_aircraft_steps_per_s"])
    print(json.dumps(figures, indent=2))
    return figures


if __name__ == "__main__":
    main()

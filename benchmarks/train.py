"""PPO training throughput: ``python benchmarks/train.py [--source elsa] [--frames 1920]`` prints JSON.

Aircraft-steps per second of collection and of PPO updates (each aircraft-step counted once
per epoch) with 1 and 2 collector workers, and of the updates with the learner on the CPU and
on CUDA (when torch sees a device; ``--device`` of the recipe), each measured by a short run of
the PPO recipe (``torchrl_atc.recipes.ppo``) in the same process, so the 1 → 2 and GPU / CPU
ratios are what to compare across machines. ``--only-devices`` skips the worker runs: the short
device check for a GPU machine.
"""

import argparse
import json
import tempfile

import torch

from torchrl_atc.recipes import ppo


def _run(source: str, frames: int, workers: int = 1, device: str = "cpu") -> tuple[dict, ppo.Config]:
    with tempfile.TemporaryDirectory() as runs:
        cfg = ppo.Config(source=source, workers=workers, frames=frames, steps_per_batch=40, scenarios_per_env=4,
                         epochs=4, validation_scenarios=1, runs=runs, device=device)
        return ppo.train(cfg), cfg


def main(argv=None) -> dict:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--source", default="elsa", help="traffic (default: %(default)s)")
    p.add_argument("--frames", type=int, default=1_920, help="environment steps per measurement (default: %(default)s)")
    p.add_argument("--only-devices", action="store_true", help="measure the learner on CPU and CUDA only")
    args = p.parse_args(argv)
    figures = {"source": args.source, "frames": args.frames, "cuda": torch.cuda.get_device_name(0)
               if torch.cuda.is_available() else None}
    for workers in () if args.only_devices else (1, 2):
        s, cfg = _run(args.source, args.frames, workers=workers)
        figures[f"workers{workers}_collect_aircraft_steps_per_s"] = s["aircraft_steps"] / s["collect_seconds"]
        figures[f"workers{workers}_update_aircraft_steps_per_s"] = s["aircraft_steps"] * cfg.epochs / s["update_seconds"]
        figures[f"workers{workers}_collect_seconds"] = s["collect_seconds"]
        figures[f"workers{workers}_update_seconds"] = s["update_seconds"]
    if not args.only_devices:
        figures["collect_ratio_2_over_1"] = (figures["workers2_collect_aircraft_steps_per_s"]
                                             / figures["workers1_collect_aircraft_steps_per_s"])
    for device in ("cpu", "cuda") if torch.cuda.is_available() else ("cpu",):
        s, cfg = _run(args.source, args.frames, device=device)
        figures[f"{device}_update_aircraft_steps_per_s"] = s["aircraft_steps"] * cfg.epochs / s["update_seconds"]
    if torch.cuda.is_available():
        figures["update_ratio_cuda_over_cpu"] = (figures["cuda_update_aircraft_steps_per_s"]
                                                 / figures["cpu_update_aircraft_steps_per_s"])
    print(json.dumps(figures, indent=2))
    return figures


if __name__ == "__main__":
    main()

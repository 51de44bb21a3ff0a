"""The paper's whole pipeline on its own day, and its results table next to the paper's.

    python recipes/paper.py              # every fuel preset, the full budgets (≤ 3 h on 2 cores)
    python recipes/paper.py --quick      # the README's main command: a few minutes, medium fuel
    python recipes/paper.py --ppo-frames 80000 --presets medium   # a bigger PPO budget, one preset

For each fuel preset: KBSF (recipes/kbsf.py), shared PPO (recipes/ppo.py), DD-MARL
(recipes/ddmarl.py) and the ensemble over the first two (recipes/ensemble.py); then every
method, the baseline and local search on the test scenarios (``torchrl-atc evaluate``).
Writes logs/paper/: results.md (with the paper's gains beside ours, the command and the time
it took), results.json, test_rewards.png, action_distribution.png, training_curves.png (read
from the training logs), and rollouts.mcap (the ensemble's test days; open it in Foxglove,
Map panel on /traffic/0, or run ``torchrl-atc logs inspect`` / ``logs plot`` on it).
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

from torchrl_atc.data import ensure_default_source
from torchrl_atc.evaluation.compare import METHODS, evaluate, markdown, write
from torchrl_atc.record import RolloutRecorder

HERE = Path(__file__).resolve().parent

# gains over the baseline reported by Ghosh et al. (2020), in percent
PAPER_GAINS = {
    "high": {"local_search": 5.5, "ppo": 3.6, "ensemble": 3.6, "ddmarl": 0.0},
    "medium": {"ddmarl": 6.2, "local_search": 8.9, "ppo": 7.0, "kbsf": 9.2, "ensemble": 12.1},
    "low": {"ddmarl": 10.3, "local_search": 10.1, "ppo": 11.3, "kbsf": 18.3, "ensemble": 18.8},
}
# extra arguments of the training recipes: none means each recipe's own full budget
FULL = {"presets": ["high", "medium", "low"], "episodes": 30, "kbsf": [], "ppo": []}
QUICK = {"presets": ["medium"], "episodes": 4, "kbsf": ["--quick"], "ppo": ["--quick"]}


def load(name: str):
    """A sibling recipe as a module."""
    import importlib.util

    spec = importlib.util.spec_from_file_location(f"recipe_{name}", HERE / f"{name}.py")
    module = importlib.util.module_from_spec(spec)
    sys.modules[spec.name] = module
    spec.loader.exec_module(module)
    return module


def main(argv=None) -> dict:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--quick", action="store_true", help="medium fuel, quick budgets, 4 test scenarios")
    p.add_argument("--out", default="logs/paper")
    p.add_argument("--data-dir", default=None)
    p.add_argument("--presets", default=None, help="comma-separated fuel presets (default: the plan's)")
    p.add_argument("--ppo-frames", type=int, default=None, help="environment steps of each PPO method")
    args = p.parse_args(argv)
    plan = dict(QUICK if args.quick else FULL)
    if args.presets:
        plan["presets"] = args.presets.split(",")
    if args.ppo_frames:
        plan["ppo"] = [*plan["ppo"], "--frames", str(args.ppo_frames)]
    start = time.perf_counter()
    source = ensure_default_source(args.data_dir)
    print(f"traffic: {source}")
    out = Path(args.out)
    for preset in plan["presets"]:
        common = ["--reward", preset, "--source", source]
        load("kbsf").main([*plan["kbsf"], *common, "--out", str(out / "kbsf")])
        load("ppo").main([*plan["ppo"], *common, "--out", str(out / "ppo")])
        load("ddmarl").main([*plan["ppo"], *common, "--out", str(out / "ddmarl")])
        load("ensemble").main([*plan["ppo"], *common, "--out", str(out / "ensemble"),
                               "--kbsf", str(out / "kbsf" / preset / "kbsf.pt"),
                               "--deep", str(out / "ppo" / preset / "checkpoint.pt")])
    with RolloutRecorder(out / "rollouts.mcap", {"policy": "ensemble", "split": "test", "source": source,
                                                 "seed": 0, "plan": plan}) as recorder:
        results = evaluate(list(METHODS), plan["presets"], "test", plan["episodes"], out, source, 0, recorder)
    minutes = (time.perf_counter() - start) / 60
    command = " ".join(["python recipes/paper.py", *(argv if argv is not None else sys.argv[1:])])
    results["command"], results["minutes"], results["source"] = command, minutes, source
    written = write(results, out, PAPER_GAINS, checkpoints=out)
    md = out / "results.md"
    md.write_text(f"`{command}` on {source}: {minutes:.1f} min.\n\n" + md.read_text())
    print(markdown(results, PAPER_GAINS))
    print(f"{minutes:.1f} min; wrote {', '.join(str(p) for p in written)} and {out / 'rollouts.mcap'}")
    print(f"open {out / 'rollouts.mcap'} in Foxglove (Map panel, topic /traffic/0), or run "
          f"`torchrl-atc logs inspect {out / 'rollouts.mcap'}` / `torchrl-atc logs plot ...`")
    return results


if __name__ == "__main__":
    main(sys.argv[1:])

"""Two trees of the project timed alternately in one session: ``python benchmarks/trees.py
[--old REV] [--source elsa] [--rounds 5]`` prints JSON.

The old tree is a git worktree of REV (default: main before issue 28 compiled the conflict
probe) in a temporary folder; the new one is this checkout. One child process per tree (its
``PYTHONPATH`` the tree) loads the day, builds a simulator per setting and flies each once to
warm up; then the parent asks the children in turn for one day of one setting, round after
round, so that both trees meet the same machine. Each child times its day itself
(``rollout(...).seconds``: reset to the last step, observations and rewards included, the
scheduled baseline's actions). Figures per setting and tree: the median and fastest day, and
``old_over_new``, the median of each round's own ratio.

Settings: the decision step of the paper (240 s) and ELSA-ABM's example time step (24 s; a
24 s conflict sub-step, and the probe's 5 steps then look 2 min ahead), each with the conflict
probe (``predict``, the default) and without (``SimConfig(prediction_steps=0)``).
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import sys
import tempfile
from pathlib import Path

REPO = Path(__file__).resolve().parent.parent
OLD = "969772e"
"""main before issue 28: the numpy conflict probe."""
SETTINGS = {
    "step240_predict": dict(),
    "step240_no_predict": dict(prediction_steps=0),
    "step24_predict": dict(step_s=24.0, substep_s=24.0, max_steps=3600),
    "step24_no_predict": dict(step_s=24.0, substep_s=24.0, max_steps=3600, prediction_steps=0),
}

CHILD = """
import json, sys
import numpy as np
from torchrl_atc.data import load_source
from torchrl_atc.sim import SimConfig, Simulator
from torchrl_atc.sim.rollout import rollout
plans = load_source(sys.argv[1])
shifts = np.zeros((1, plans.n_flights))
sims = {name: Simulator(plans, SimConfig(**kw)) for name, kw in json.loads(sys.argv[2]).items()}
for sim in sims.values():
    rollout(sim, shifts)
print("ready", flush=True)
for line in sys.stdin:
    s = rollout(sims[line.strip()], shifts)
    print(json.dumps([s.seconds, s.aircraft_steps]), flush=True)
"""


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--old", default=OLD, help="the old tree's git revision (default: %(default)s)")
    parser.add_argument("--source", default="elsa", help="traffic: elsa, so6, so6:REGION (default: %(default)s)")
    parser.add_argument("--rounds", type=int, default=5, help="timed days per setting and tree (default: %(default)s)")
    parser.add_argument("--settings", default=",".join(SETTINGS),
                        help="comma-separated settings, of " + ", ".join(SETTINGS) + " (default: all)")
    args = parser.parse_args(argv)
    chosen = {name: SETTINGS[name] for name in args.settings.split(",")}
    with tempfile.TemporaryDirectory() as tmp:
        old_tree = Path(tmp) / "old"
        subprocess.run(["git", "-C", str(REPO), "worktree", "add", "--detach", "-q", str(old_tree), args.old], check=True)
        try:
            figures = _race({"old": old_tree, "new": REPO}, args.source, chosen, args.rounds)
        finally:
            subprocess.run(["git", "-C", str(REPO), "worktree", "remove", "--force", str(old_tree)], check=True)
    print(json.dumps({"old": args.old, "source": args.source, "rounds": args.rounds} | figures, indent=2))
    return 0


def _race(trees: dict[str, Path], source: str, settings: dict, rounds: int) -> dict:
    children = {}
    for name, tree in trees.items():
        env = dict(os.environ, PYTHONPATH=str(tree))
        children[name] = subprocess.Popen([sys.executable, "-c", CHILD, source, json.dumps(settings)], env=env,
                                          stdin=subprocess.PIPE, stdout=subprocess.PIPE, text=True, cwd=tree)
    try:
        for child in children.values():
            if child.stdout.readline().strip() != "ready":
                raise RuntimeError("a tree's child failed to start (its error is above)")
        seconds = {(tree, s): [] for tree in trees for s in settings}
        steps = {}
        for _ in range(rounds):
            for setting in settings:
                for tree, child in children.items():
                    child.stdin.write(setting + "\n")
                    child.stdin.flush()
                    day_s, aircraft_steps = json.loads(child.stdout.readline())
                    seconds[tree, setting].append(day_s)
                    steps[tree, setting] = aircraft_steps
    finally:
        for child in children.values():
            child.stdin.close()
            child.wait(timeout=60)
    out = {}
    for setting in settings:
        out[setting] = {tree: {"day_seconds": statistics.median(seconds[tree, setting]),
                               "day_seconds_min": min(seconds[tree, setting]),
                               "aircraft_steps": steps[tree, setting]} for tree in trees}
        out[setting]["old_over_new"] = statistics.median(
            o / n for o, n in zip(seconds["old", setting], seconds["new", setting]))
    return out


if __name__ == "__main__":
    sys.exit(main())

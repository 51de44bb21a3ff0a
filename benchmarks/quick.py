"""What each recipe's ``--quick`` costs: ``python benchmarks/quick.py [--source so6:italy]`` prints JSON.

Runs ``torchrl-atc train METHOD --quick`` for every method in the order their dependencies
need (kbsf and ppo before the two ensembles), one after the other, into a temporary runs
folder, as a user would; then, with ``--paper``, ``torchrl-atc paper --quick`` (the demo).
Per command: ``wall_s``, and ``cpu_s``, the user + system time of the command and of every
process it started and waited for (its simulator servers, its jobs), from
``getrusage(RUSAGE_CHILDREN)`` before and after. Each command runs once: a recipe's quick run
is the figure itself, not a kernel to repeat (run the script again to see the spread).
"""

from __future__ import annotations

import argparse
import json
import os
import resource
import subprocess
import sys
import tempfile
import time

COMMANDS = ("kbsf", "ppo", "ddmarl", "ensemble", "ensemble_taught")
"""The recipes' methods, in an order where every ensemble finds the runs it arbitrates."""


def timed(argv: list[str], env: dict) -> dict:
    """Wall and CPU seconds of one command, which must succeed."""
    before = resource.getrusage(resource.RUSAGE_CHILDREN)
    start = time.perf_counter()
    done = subprocess.run(argv, env=env, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
    wall = time.perf_counter() - start
    after = resource.getrusage(resource.RUSAGE_CHILDREN)
    if done.returncode != 0:
        raise SystemExit(f"{' '.join(argv)} failed ({done.returncode}): {done.stderr.strip().splitlines()[-1:]}")
    cpu = (after.ru_utime - before.ru_utime) + (after.ru_stime - before.ru_stime)
    return {"wall_s": round(wall, 1), "cpu_s": round(cpu, 1)}


def main(argv: list[str] | None = None) -> dict:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--source", default=None, help="traffic (default: the recipes' own: elsa when its file is "
                                                       "in the data dir, else so6:italy)")
    parser.add_argument("--paper", action="store_true", help="also time torchrl-atc paper --quick (the demo)")
    args = parser.parse_args(argv)
    command = [sys.executable, "-m", "torchrl_atc"]
    env = dict(os.environ)
    figures: dict = {"source": args.source or "default", "cores": os.cpu_count()}
    with tempfile.TemporaryDirectory() as runs:
        for method in COMMANDS:
            source = ["--source", args.source] if args.source else []
            figures[f"train {method} --quick"] = timed([*command, "train", method, "--quick", "--runs", runs, *source],
                                                       env)
        if args.paper:
            if args.source:
                raise SystemExit("--paper flies the default source (paper has no --source)")
            figures["paper --quick"] = timed([*command, "paper", "--quick", "--out", os.path.join(runs, "paper")], env)
    print(json.dumps(figures, indent=2))
    return figures


if __name__ == "__main__":
    main()

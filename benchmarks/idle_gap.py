"""How much slower a simulator step runs after a short wait: ``python benchmarks/idle_gap.py``
prints JSON.

The same in-process session flies the same day (seeded random actions) with nothing between
its steps, with a HELLO round trip to a spawned server between them (what a server sees:
it waits while its client works), and with a short sleep instead. Only the steps are timed;
the days alternate (in an order that turns each round), and the ratios are medians of the per-round ratios to the first. Not a
``torchrl-atc bench`` command: it measures the machine, not the project (benchmarks/README.md).
"""

import argparse
import json
import time

import numpy as np

from torchrl_atc.bridge import protocol as P
from torchrl_atc.bridge.client import spawn
from torchrl_atc.keys import N_ACTIONS
from torchrl_atc.sim.session import Session

parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
parser.add_argument("--source", default="elsa", help="traffic (default: %(default)s)")
parser.add_argument("--steps", type=int, default=300, help="steps timed a day (default: %(default)s)")
parser.add_argument("--rounds", type=int, default=7, help="rounds after one warm-up (default: %(default)s)")
parser.add_argument("--sleep-ms", type=float, default=0.8, help="the sleep between steps (default: %(default)s)")
args = parser.parse_args()

settings = {"source": args.source, "split": "test", "batch": 1, "scenarios": [0]}
session = Session()
session.configure(settings)
server = spawn()


def day(between) -> float:
    rng = np.random.default_rng(0)
    session.reset()
    stepping = 0.0
    for _ in range(args.steps):
        action = rng.integers(0, N_ACTIONS, (1, session.n_slots)).astype(np.int8)
        between()
        start = time.perf_counter()
        session.step(action)
        stepping += time.perf_counter() - start
    return stepping


gaps = {"nothing": lambda: None, "hello_round_trip": lambda: server.request(P.HELLO),
        "sleep": lambda: time.sleep(args.sleep_ms / 1000)}
seconds = {name: [] for name in gaps}
try:
    for round_ in range(args.rounds + 1):  # the order turns each round: no kind always runs first
        names = list(gaps)[round_ % len(gaps):] + list(gaps)[:round_ % len(gaps)]
        for name in names:
            seconds[name].append(day(gaps[name]))
finally:
    server.close()
first = np.array(seconds["nothing"][1:])
print(json.dumps({"source": args.source, "steps": args.steps, "sleep_ms": args.sleep_ms} | {
    f"{name}_step_seconds_a_day": float(np.median(s[1:])) for name, s in seconds.items()} | {
    f"{name}_over_nothing": float(np.median(np.array(s[1:]) / first)) for name, s in seconds.items() if name != "nothing"}))

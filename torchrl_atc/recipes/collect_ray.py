"""Collect ATC transitions with TorchRL's Ray collector from simulator servers over tcp.

Each collector worker (a Ray actor) drives one ``ATCEnv(backend="connect")`` whose simulator
runs in its own ``torchrl-atc sim serve`` process. Here the servers are started on this
machine on loopback ports and Ray starts a local cluster; across machines, start the
servers on the simulation hosts yourself and pass their addresses:

    # one secret for the whole set-up, in a file only you can read, on every host
    python -c 'import secrets; print(secrets.token_hex(16))' > ~/.torchrl-atc-secret; chmod 600 ~/.torchrl-atc-secret
    export TORCHRL_ATC_SECRET_FILE=~/.torchrl-atc-secret
    # on each simulation host (tcp is not encrypted: keep it inside a trusted network)
    torchrl-atc sim serve --listen tcp://0.0.0.0:5555
    # on the learner, with `ray start --head` / `ray start --address=...` done beforehand
    # (with the variable exported, so the Ray workers have it too)
    python -m torchrl_atc.recipes.collect_ray --servers tcp://sim-a:5555,tcp://sim-b:5555 --ray-address auto

Needs the optional extra: ``pip install -e '.[ray]'``.

    python -m torchrl_atc.recipes.collect_ray --workers 2 --frames 200
"""

from __future__ import annotations

import sys
import time
from dataclasses import dataclass
from functools import partial

from torchrl_atc.console.errors import exit_code
from torchrl_atc.console.options import option, parse
from torchrl_atc.envs import ATCEnv
from torchrl_atc.keys import MASK, REWARD
from torchrl_atc.training import ray_backend

PROG = "python -m torchrl_atc.recipes.collect_ray"


@dataclass
class Config:
    servers: list[str] = option([], "comma-separated tcp:// addresses (default: start local ones)")
    workers: int = option(2, "local servers and collector workers to start", at_least=1)
    first_port: int = option(47_510, "port of the first local server", at_least=1, at_most=65_535)
    source: str | None = option(None, "traffic (default: elsa when its file is in the data dir, else so6:italy)")
    split: str = option("train", "scenario split")
    frames: int = option(200, "total environment steps to collect", at_least=1)
    frames_per_batch: int = option(50, "environment steps per batch", at_least=1)
    ray_address: str | None = option(None, "an existing Ray cluster ('auto'; default: a local one)")


def make_env(url: str, source: str | None, split: str, seed: int) -> ATCEnv:
    return ATCEnv(source, split=split, backend="connect", url=url, seed=seed)


def main(argv: list[str] | None = None, prog: str = PROG) -> int:
    """Collect with the settings of the command line ``argv``."""
    ray = ray_backend.ray_module()  # a one-line error without the extra

    args = parse(Config, argv, __doc__, prog=prog)
    procs, secret = [], None
    if args.servers:
        urls = args.servers
    else:  # local servers share a fresh secret with the Ray workers (ray_backend)
        urls, procs, secret = ray_backend.start_local_servers(args.workers, args.source, args.first_port)
    try:
        env_fns = [partial(make_env, url, args.source, args.split, seed) for seed, url in enumerate(urls)]
        collector = ray_backend.ray_collector(env_fns, None, args.frames_per_batch, args.frames, args.ray_address,
                                              secret)  # random actions: the env's action spec
        start = time.perf_counter()
        steps = aircraft_steps = 0
        for batch in collector:
            steps += batch.numel()
            aircraft_steps += int(batch.get(MASK).sum())
            reward = batch.get(("next", *REWARD)).sum().item()
            print(f"batch of {batch.numel()} steps, {aircraft_steps} aircraft-steps so far, reward {reward:.0f}")
        seconds = time.perf_counter() - start
        collector.shutdown()
        print(f"{steps} steps ({aircraft_steps} aircraft-steps) from {len(urls)} servers in {seconds:.1f} s")
    finally:
        if ray.is_initialized():
            ray.shutdown()
        ray_backend.stop_local_servers(procs)
    return 0


if __name__ == "__main__":
    sys.exit(exit_code(PROG, main))

"""Collect ATC transitions with TorchRL's Ray collector from simulator servers over tcp.

Each collector worker (a Ray actor) drives one ``ATCEnv(backend="connect")`` whose simulator
runs in its own ``torchrl-atc sim serve`` process. Here the servers are started on this
machine on loopback ports and Ray starts a local cluster; across machines, start the
servers on the simulation hosts yourself and pass their addresses:

    # on each simulation host (no authentication: keep it inside a trusted network)
    torchrl-atc sim serve --listen tcp://0.0.0.0:5555
    # on the learner, with `ray start --head` / `ray start --address=...` done beforehand
    python recipes/collect_ray.py --servers tcp://sim-a:5555,tcp://sim-b:5555 --ray-address auto

Needs the optional extra: ``pip install -e '.[ray]'``.

    python recipes/collect_ray.py --workers 2 --frames 200
"""

from __future__ import annotations

import argparse
import subprocess
import sys
import time
from functools import partial

from torchrl_atc.envs import ATCEnv


def parse_args(argv=None):
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--servers", default=None, help="comma-separated tcp:// addresses (default: start local ones)")
    p.add_argument("--workers", type=int, default=2, help="local servers and collector workers to start")
    p.add_argument("--first-port", type=int, default=47_510)
    p.add_argument("--source", default=None, help="traffic source (default: elsa if present, else so6:italy)")
    p.add_argument("--split", default="train")
    p.add_argument("--frames", type=int, default=200, help="total environment steps to collect")
    p.add_argument("--frames-per-batch", type=int, default=50)
    p.add_argument("--ray-address", default=None, help="an existing Ray cluster ('auto'); default: a local one")
    return p.parse_args(argv)


def start_local_servers(n: int, first_port: int) -> tuple[list[str], list[subprocess.Popen]]:
    urls = [f"tcp://127.0.0.1:{first_port + i}" for i in range(n)]
    procs = [
        subprocess.Popen([sys.executable, "-m", "torchrl_atc", "sim", "serve", "--listen", url],
                         stderr=subprocess.DEVNULL)
        for url in urls
    ]
    return urls, procs


def make_env(url: str, source: str | None, split: str, seed: int) -> ATCEnv:
    return ATCEnv(source, split=split, backend="connect", url=url, seed=seed)


def main(argv=None) -> int:
    import ray
    from torchrl.collectors import Collector

    args = parse_args(argv)
    procs = []
    if args.servers:
        urls = args.servers.split(",")
    else:
        urls, procs = start_local_servers(args.workers, args.first_port)
    try:
        ray.init(address=args.ray_address, num_cpus=None if args.ray_address else len(urls),
                 include_dashboard=False, log_to_driver=False)
        env_fns = [partial(make_env, url, args.source, args.split, seed) for seed, url in enumerate(urls)]
        collector = Collector(
            env_fns,
            policy=None,  # random actions: the env's action spec
            frames_per_batch=args.frames_per_batch,
            total_frames=args.frames,
            backend="ray",
        )
        start = time.perf_counter()
        steps = aircraft_steps = 0
        for batch in collector:
            steps += batch.numel()
            aircraft_steps += int(batch.get(("aircraft", "mask")).sum())
            reward = batch.get(("next", "aircraft", "reward")).sum().item()
            print(f"batch of {batch.numel()} steps, {aircraft_steps} aircraft-steps so far, reward {reward:.0f}")
        seconds = time.perf_counter() - start
        collector.shutdown()
        print(f"{steps} steps ({aircraft_steps} aircraft-steps) from {len(urls)} servers in {seconds:.1f} s")
    finally:
        if ray.is_initialized():
            ray.shutdown()
        for proc in procs:
            proc.terminate()
            proc.wait(timeout=10)
    return 0


if __name__ == "__main__":
    sys.exit(main())

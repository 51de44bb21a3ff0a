"""Collection on a Ray cluster: TorchRL's ``RayCollector`` over simulator servers on tcp.

Each collector worker is a Ray actor (on any node of the cluster) holding one
``ATCEnv(backend="connect")`` whose simulator runs in a ``torchrl-atc sim serve`` process
reached over tcp; the learner stays in the driver and pushes its policy weights to every
worker after each update (``RayCollector.update_policy_weights_``: TorchRL's Ray weight sync
scheme). Servers either run on the simulation hosts already (their addresses given, the
secret exported as ``$TORCHRL_ATC_SECRET_FILE``/``$TORCHRL_ATC_SECRET``), or are started here
on loopback, one per worker, with a fresh secret given to them and to no one else in this
process. The secret reaches the workers through Ray's ``runtime_env``, whichever node they
run on.

Needs the optional extra: ``pip install -e '.[ray]'``.
"""

from __future__ import annotations

import os
import socket
import subprocess
import sys
from pathlib import Path

import torch

from torchrl_atc.bridge import auth

REMOTE = {"num_cpus": 1, "num_gpus": 0, "memory": 2 * 1024**3}
"""What each collector actor asks of its node (1 CPU, no GPU, 2 GiB)."""


def ray_module():
    """``ray``, or a one-line error naming the extra to install."""
    try:
        import ray
    except ImportError:
        raise ImportError("--backend ray needs Ray: pip install 'torchrl-atc[ray]' (or pip install ray)") from None
    return ray


def free_ports(n: int) -> list[int]:
    """``n`` tcp ports of 127.0.0.1 that nothing listens on now."""
    sockets = [socket.socket() for _ in range(n)]
    try:
        for s in sockets:
            s.bind(("127.0.0.1", 0))
        return [s.getsockname()[1] for s in sockets]
    finally:
        for s in sockets:
            s.close()


def start_local_servers(n: int, source: str | None = None, first_port: int | None = None
                        ) -> tuple[list[str], list[subprocess.Popen], str]:
    """``n`` simulator servers on loopback tcp (ports from ``first_port``, default free ones),
    each exiting with this process, and the fresh secret they share (only in their
    environment: this process's stays as it was). A ``source`` that is a file is served from
    its folder."""
    secret = auth.new_token()
    env = os.environ | {auth.SECRET_ENV: secret}
    env.pop(auth.SECRET_FILE_ENV, None)  # the file would take precedence over the fresh secret
    ports = free_ports(n) if first_port is None else [first_port + i for i in range(n)]
    urls = [f"tcp://127.0.0.1:{port}" for port in ports]
    allow = [] if source is None or not Path(source).is_file() else ["--allow-dir", str(Path(source).resolve().parent)]
    procs = [subprocess.Popen([sys.executable, "-m", "torchrl_atc.bridge.server", "--listen", url, "--quiet",
                               "--parent-pid", str(os.getpid()), *allow], stdin=subprocess.DEVNULL, env=env)
             for url in urls]
    return urls, procs, secret


def stop_local_servers(procs: list[subprocess.Popen]) -> None:
    for proc in procs:
        proc.terminate()
    for proc in procs:
        proc.wait(timeout=10)


def init_ray(ray_address: str | None, n_workers: int):
    """Join the cluster at ``ray_address`` ("auto", or ``ray://host:10001``), or start a local
    one with a CPU for each of ``n_workers`` and at least this machine's cores (a later run of
    this process with more workers reuses it); nothing when this process is connected already."""
    ray = ray_module()
    if not ray.is_initialized():
        ray.init(address=ray_address, num_cpus=None if ray_address else max(n_workers, os.cpu_count() or 1),
                 include_dashboard=False, log_to_driver=False)
    return ray


def worker_env(secret: str | None) -> dict:
    """The environment variables of a collector actor: ``secret`` (the local servers') whatever
    secret file its node exports, or else this process's own secret, if any."""
    if secret is not None:
        return {auth.SECRET_ENV: secret, auth.SECRET_FILE_ENV: ""}
    secret = auth.load_secret()
    return {auth.SECRET_ENV: secret} if secret else {}


def ray_collector(env_fns: list, policy, frames_per_batch: int, total_frames: int, ray_address: str | None = None,
                  secret: str | None = None):
    """A synchronous ``RayCollector`` on :func:`init_ray`'s cluster: every iteration stacks
    one batch of each worker ([workers, ...]); ``frames_per_batch`` counts all workers
    together. Each actor gets :func:`worker_env` in its own ``runtime_env``, so runs with
    different secrets can share one Ray session. ``policy`` None: random actions."""
    init_ray(ray_address, len(env_fns))
    from torchrl.collectors.distributed import RayCollector

    collector = RayCollector(env_fns, policy=policy, frames_per_batch=frames_per_batch, total_frames=total_frames,
                             sync=True, remote_configs=REMOTE | {"runtime_env": {"env_vars": worker_env(secret)}},
                             num_collectors=len(env_fns),
                             collector_kwargs={"device": "cpu", "storing_device": "cpu",
                                               "auto_register_policy_transforms": False})
    if policy is not None:  # the workers start from the learner's weights (TorchRL's weight sync scheme)
        collector.update_policy_weights_(policy)
    return collector


def weights_in_sync(collector, policy) -> bool:
    """Whether every Ray worker's policy holds exactly the learner's weights (checked after
    each update: one small round trip per worker)."""
    learner = {k: v.detach().cpu() for k, v in policy.state_dict().items()}
    workers = collector.map_fn("policy.state_dict")
    return all(state.keys() == learner.keys() and all(torch.equal(state[k].cpu(), v) for k, v in learner.items())
               for state in workers)

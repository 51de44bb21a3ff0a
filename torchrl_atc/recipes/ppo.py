"""PPO on a real day for the paper's three PPO-trained methods, with TorchRL's parts.

    torchrl-atc train ppo --quick                     # shared PPO ("deep MARL"), about a minute on the ELSA day
    torchrl-atc train ddmarl --reward conflict_only   # Brittain & Wei on their own reward
    torchrl-atc train ensemble                        # the arbitrator over KBSF and deep MARL
    torchrl-atc train ppo --frames 200000 --workers 2 --reward low
    torchrl-atc train ppo --resume                    # go on from the run's checkpoint

``torchrl-atc train METHOD`` runs this recipe as ``python -m torchrl_atc.recipes.ppo --method METHOD``.

- ``ppo``: one policy and one critic shared by every aircraft (2×256, tanh) over the local
  features, the nearest neighbours and the two geohash grids;
- ``ddmarl``: Brittain & Wei's shared PPO over the ownship and its nearest intruders
  (``torchrl_atc/modules/ddmarl.py`` says which parts follow their paper);
- ``ensemble``: the paper's Algorithm 2, a PPO arbitrator over the KBSF features choosing,
  per aircraft and step, which frozen sub-policy acts (``torchrl-atc train kbsf`` and
  ``torchrl-atc train ppo`` first); only its choice enters the PPO ratio.

Observations are normalised by TorchRL's ObservationNorm with statistics over real aircraft;
padded slots are masked out of every loss term. The loop below reads top to bottom like
TorchRL's multi-agent PPO (``sota-implementations/multiagent/mappo_ippo.py``): environments,
models, loss, collector, then per batch GAE, epochs of minibatches, logs and a checkpoint.
Outputs in <runs>/<method>/<reward>/: checkpoint.pt, the logger's files, summary.json.
"""

from __future__ import annotations

import json
import sys
import time
from dataclasses import asdict, replace
from functools import partial

import torch
from torchrl.collectors import Collector, MultiSyncCollector
from torchrl.data import LazyTensorStorage, ReplayBuffer, SamplerWithoutReplacement
from torchrl.envs.utils import ExplorationType, set_exploration_type

from torchrl_atc.console.errors import exit_code
from torchrl_atc.console.options import parse
from torchrl_atc.evaluation import add_gains, fly_days, score
from torchrl_atc.keys import MASK
from torchrl_atc.modules import ensemble
from torchrl_atc.modules.ppo import aircraft_transitions, minibatch_keys, normalise_advantage, ppo_loss
from torchrl_atc.modules.reference import ScheduledBaseline
from torchrl_atc.progress import progress_bar
from torchrl_atc.recipes.configs import PPO_PRESETS as PRESETS, PPOConfig as Config
from torchrl_atc.training import checkpoint, methods, ray_backend
from torchrl_atc.training.checkpoint import RunDir
from torchrl_atc.training.metrics import DayTotals, batch_metrics
from torchrl_atc.training.devices import learner_device

PROG = "python -m torchrl_atc.recipes.ppo"


def train(cfg: Config) -> dict:
    """Train ``cfg.method`` with PPO, checkpointing every iteration; returns the summary."""
    device = learner_device(cfg.device)  # first, with the logger and Ray: refused before any work
    for flag, given in (("--arbiter-where-differ", cfg.arbiter_where_differ),
                        ("--arbiter-kbsf-prior", cfg.arbiter_kbsf_prior != 0.5)):
        if given and cfg.method != "ensemble":
            raise ValueError(f"{flag} is an option of the ensemble's arbitrator (--method ensemble)")
    if cfg.backend == "ray":
        ray_backend.ray_module()
        if cfg.servers and len(cfg.servers) != cfg.workers:
            raise ValueError(f"--servers names {len(cfg.servers)} servers for {cfg.workers} workers: one each")
    run = RunDir(cfg.runs, cfg.method, cfg.reward).create()
    logger = run.logger(cfg.logger)
    torch.set_num_threads(cfg.threads)
    torch.manual_seed(cfg.seed)
    method = methods.build(cfg.method, cfg.runs, cfg.reward, cfg.kbsf, cfg.deep, cfg.features)
    settings = methods.EnvSettings(source=cfg.source, reward=cfg.reward)

    # Environments: the method's observation, normalised over real aircraft
    norms = methods.fit_norms(settings, method, cfg.scenarios_per_env, cfg.seed)
    probe = methods.make_env(settings, method, "train", 1, cfg.seed, norms)

    # Models and loss
    models = method.make_models(probe)
    if cfg.arbiter_kbsf_prior != 0.5:
        ensemble.prefer_kbsf(models.actor, cfg.arbiter_kbsf_prior)
    models.policy.to(device)  # the policy holds the actor
    models.critic.to(device)
    n_flights, n_slots = probe.base_env.layout["flights"], probe.base_env.n_slots
    probe.close()
    loss, gae = ppo_loss(models.actor, models.critic, clip_epsilon=cfg.clip, entropy_coeff=cfg.entropy,
                         gamma=cfg.gamma, lmbda=cfg.lmbda)
    loss.set_keys(action=models.action_key, sample_log_prob=models.log_prob_key)
    if cfg.arbiter_where_differ:
        loss.reduction = "none"  # a value per aircraft-step, each term averaged over its own steps below
    optim = torch.optim.Adam(loss.parameters(), lr=cfg.lr)
    if cfg.minibatch_of == "aircraft":  # minibatches of aircraft-steps: only what the update reads
        sampled = minibatch_keys(loss, *([ensemble.DIFFER] if cfg.arbiter_where_differ else []))

    iteration, frames_done = 0, 0
    if cfg.resume and run.checkpoint.exists():
        state = checkpoint.load(run.checkpoint)
        models.actor.load_state_dict(state["actor"])
        models.critic.load_state_dict(state["critic"])
        optim.load_state_dict(state["optim"])
        for norm, saved in zip(norms, state["norms"]):
            norm.load_state_dict(saved)
        torch.set_rng_state(state["rng"])
        iteration, frames_done = state["iteration"], state["frames"]
        print(f"resumed from {run.checkpoint} at iteration {iteration} ({frames_done} frames)")

    # Collector: each worker steps its own simulator server with a CPU copy of the policy
    # (TorchRL copies it when the learner is elsewhere); new seeds after a resume
    frames_per_batch = cfg.scenarios_per_env * cfg.steps_per_batch * cfg.workers
    remaining = max(cfg.frames - frames_done, frames_per_batch)
    urls, local_servers, secret = cfg.servers, [], None
    if cfg.backend == "ray" and not urls:  # Ray actors connect to servers over tcp: start them here
        urls, local_servers, secret = ray_backend.start_local_servers(cfg.workers, cfg.source)
    worker_settings = ([replace(settings, backend="connect", url=url) for url in urls] if cfg.backend == "ray"
                       else [settings] * cfg.workers)
    env_fns = [partial(methods.make_env, s, method, "train", cfg.scenarios_per_env, cfg.seed + 1000 * (iteration + 1) + w,
                       norms, reward_scale=cfg.reward_scale) for w, s in enumerate(worker_settings)]
    # our policies need no recurrent-state transforms: TorchRL 0.14 would warn that it may add InitTracker
    on_cpu = dict(policy_device="cpu", env_device="cpu", storing_device="cpu", auto_register_policy_transforms=False)
    if cfg.backend == "ray":
        collector = ray_backend.ray_collector(env_fns, models.policy, frames_per_batch, remaining, cfg.ray_address,
                                              secret)
    elif cfg.workers == 1:
        collector = Collector(env_fns[0], models.policy, frames_per_batch=frames_per_batch, total_frames=remaining,
                              **on_cpu)
    else:
        collector = MultiSyncCollector(env_fns, models.policy, frames_per_batch=frames_per_batch,
                                       total_frames=remaining, **on_cpu)
    capacity = frames_per_batch * (n_slots if cfg.minibatch_of == "aircraft" else 1)
    buffer = ReplayBuffer(storage=LazyTensorStorage(capacity, device=device), sampler=SamplerWithoutReplacement(),
                          batch_size=cfg.minibatch)
    days = DayTotals(cfg.scenarios_per_env * cfg.workers, n_flights, cfg.reward_scale)

    timing = {"collect_seconds": 0.0, "update_seconds": 0.0, "aircraft_steps": 0}
    in_sync = []  # Ray: after each update, whether every worker holds the learner's weights
    bar = progress_bar(total=cfg.frames, initial=frames_done, desc=f"{method.name} frames")
    waited = time.perf_counter()
    for batch in collector:
        t0 = time.perf_counter()
        timing["collect_seconds"] += t0 - waited
        host = batch.reshape(-1, batch.shape[-1]) if batch.ndim > 2 else batch  # [envs, T], for the logs
        batch = host.to(device)  # the one transfer of the iteration

        # Advantages over each aircraft's own trajectory, normalised over real aircraft
        with torch.no_grad():
            gae(batch)
        normalise_advantage(batch)
        buffer.empty()
        buffer.extend(aircraft_transitions(batch, sampled) if cfg.minibatch_of == "aircraft" else batch.reshape(-1))

        # Epochs of minibatches
        losses = []
        for _ in range(cfg.epochs):
            for minibatch in buffer:
                parts = loss(minibatch)
                if cfg.arbiter_where_differ:
                    parts = ensemble.policy_terms_where_differ(parts, minibatch)
                total = parts["loss_objective"] + parts["loss_critic"] + parts["loss_entropy"]
                optim.zero_grad()
                total.backward()
                grad_norm = torch.nn.utils.clip_grad_norm_(loss.parameters(), 1.0)
                optim.step()
                losses.append({k: v.item() for k, v in parts.items() if v.numel() == 1} | {"grad_norm": grad_norm.item()})
        collector.update_policy_weights_()
        if cfg.backend == "ray":
            in_sync.append(ray_backend.weights_in_sync(collector, models.policy))
        iteration += 1
        frames_done += batch.numel()
        bar.update(batch.numel())

        # Logs and a checkpoint
        aircraft_steps = int(host.get(MASK).sum())
        metrics = batch_metrics(host, cfg.reward_scale) | {k: sum(d[k] for d in losses) / len(losses) for k in losses[0]}
        metrics["gradient_steps"] = len(losses)
        metrics["update_seconds"] = time.perf_counter() - t0
        metrics["aircraft_steps_per_s"] = aircraft_steps / (time.perf_counter() - waited)
        timing["update_seconds"] += metrics["update_seconds"]
        timing["aircraft_steps"] += aircraft_steps
        for name, value in metrics.items():
            logger.log_scalar(name, value, step=frames_done)
        for name, values in days.update(host).items():
            for value in values:
                logger.log_scalar(name, value, step=frames_done)
        checkpoint.save({
            "actor": models.actor.state_dict(), "critic": models.critic.state_dict(), "optim": optim.state_dict(),
            "norms": checkpoint.norms_state(norms), "rng": torch.get_rng_state(),
            "iteration": iteration, "frames": frames_done, "config": asdict(cfg), "method": method.name,
            "parts": method.parts,
        }, run.checkpoint)
        waited = time.perf_counter()
    bar.close()
    collector.shutdown()
    ray_backend.stop_local_servers(local_servers)

    # The greedy policy against the scheduled baseline on validation scenarios (on the CPU, beside its env)
    models.policy.to("cpu")
    env = methods.make_env(settings, method, "validation", cfg.validation_scenarios, cfg.seed, norms,
                           scenarios=list(range(cfg.validation_scenarios)))
    with set_exploration_type(ExplorationType.DETERMINISTIC):
        validation = {"baseline": score(fly_days(env, ScheduledBaseline(), seed=cfg.seed), n_flights),
                      method.name: score(fly_days(env, models.policy, seed=cfg.seed), n_flights)}
    env.close()
    add_gains(validation)
    summary = {"method": method.name, "config": asdict(cfg), "device": str(device), "iterations": iteration,
               "frames": frames_done, "checkpoint": str(run.checkpoint)} | timing | {"validation": validation}
    if cfg.backend == "ray":
        summary["ray"] = {"workers": cfg.workers, "servers": urls, "weights_in_sync": in_sync}
    run.write_summary(summary)
    print(json.dumps({name: round(row["reward_per_aircraft"], 1) for name, row in validation.items()}))
    print(f"checkpoint, logs and summary in {run.path}/")
    return summary


def main(argv: list[str] | None = None, prog: str = PROG, **fixed) -> int:
    """Train with the settings of the command line ``argv``; ``fixed`` settings are not offered
    as options (``torchrl-atc train ddmarl`` is ``method="ddmarl"``)."""
    train(parse(Config, argv, __doc__, PRESETS, prog=prog, fixed=fixed))
    return 0


if __name__ == "__main__":
    sys.exit(exit_code(PROG, main))

"""Shared PPO ("Deep MARL" in the paper) on a real day, with TorchRL's collector, loss and GAE.

    python recipes/ppo.py --quick                  # about a minute, for smoke tests
    python recipes/ppo.py --frames 200000 --workers 2 --reward low
    python recipes/ppo.py --resume                 # go on from logs/ppo/<reward>/checkpoint.pt

Each iteration: collect ``frames_per_batch`` environment steps (B scenarios × T steps, every
slot of every step an aircraft-agent) with the current policy; compute advantages with
MultiAgentGAE; normalise them over real aircraft; run ``epochs`` passes of minibatches drawn
without replacement through ClipPPOLoss (masked to real aircraft); log and checkpoint.
Finally the greedy policy flies the validation scenarios next to the scheduled baseline.

Outputs in logs/ppo/<reward>/: checkpoint.pt (atomic, loadable with weights_only=True),
TorchRL CSV logs (TensorBoard with --logger tensorboard), summary.json.
"""

from __future__ import annotations

import argparse
import json
import time
from dataclasses import asdict, dataclass
from functools import partial
from pathlib import Path

import torch
from torchrl.collectors import Collector, MultiSyncCollector
from torchrl.data import LazyTensorStorage, ReplayBuffer, SamplerWithoutReplacement
from torchrl.envs import RewardScaling, TransformedEnv
from torchrl.envs.utils import ExplorationType, set_exploration_type
from torchrl.record.loggers import CSVLogger
from tqdm import tqdm

from torchrl_atc.envs import ATCEnv
from torchrl_atc.envs.transforms import deep_observation, masked_observation_norm
from torchrl_atc.evaluation import fly_days
from torchrl_atc.modules.ppo import normalise_advantage, ppo_loss, shared_actor, shared_critic
from torchrl_atc.modules.reference import ScheduledBaseline

A = "aircraft"


@dataclass
class Config:
    source: str | None = None  # elsa when its file is in the data dir, else so6:italy
    reward: str = "medium"
    scenarios_per_env: int = 4  # B, scenarios each environment steps at once
    workers: int = 1  # collector processes, each with its own simulator server
    steps_per_batch: int = 60  # T, environment steps per scenario per iteration
    frames: int = 40_000  # total environment steps (scenario-steps) to train on
    epochs: int = 4
    minibatch: int = 128  # environment steps per minibatch (each holds every slot)
    lr: float = 5e-4  # the paper's
    clip: float = 0.3  # the paper's
    gamma: float = 0.99  # the paper's
    lmbda: float = 0.95  # a choice: the usual GAE λ
    entropy: float = 0.01
    reward_scale: float = 0.01  # rewards are hundreds per step: scaled for the critic
    validation_scenarios: int = 4
    seed: int = 0
    logger: str = "csv"
    out: str = "logs/ppo"


QUICK = dict(frames=2_400, steps_per_batch=40, scenarios_per_env=4, epochs=3, validation_scenarios=2)


def parse_args(argv=None) -> tuple[Config, bool]:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    for name, value in asdict(Config()).items():
        kind = type(value) if value is not None else str
        p.add_argument(f"--{name.replace('_', '-')}", type=kind, default=None)
    p.add_argument("--quick", action="store_true", help="a small budget that runs in about a minute")
    p.add_argument("--resume", action="store_true", help="continue from the checkpoint in the output directory")
    args = vars(p.parse_args(argv))
    quick, resume = args.pop("quick"), args.pop("resume")
    cfg = Config(**(QUICK if quick else {}))
    for name, value in args.items():
        if value is not None:
            setattr(cfg, name.replace("-", "_"), value)
    return cfg, resume


def make_env(cfg: Config, split: str, n: int, seed: int, scenarios=None, obs_norm=None) -> TransformedEnv:
    env = TransformedEnv(
        ATCEnv(cfg.source, split=split, scenarios=scenarios, num_scenarios=n, reward=cfg.reward,
               backend="spawn", seed=seed),
        deep_observation(),
    )
    if obs_norm is not None:
        env.append_transform(obs_norm.clone())
    return env


def save_checkpoint(path: Path, state: dict) -> None:
    """Write ``state`` (tensors and plain values only) atomically."""
    tmp = path.with_suffix(".tmp")
    torch.save(state, tmp)
    tmp.replace(path)


def main(argv=None) -> dict:
    cfg, resume = parse_args(argv)
    out = Path(cfg.out) / cfg.reward
    out.mkdir(parents=True, exist_ok=True)
    ckpt_path = out / "checkpoint.pt"
    torch.manual_seed(cfg.seed)

    # observation normalisation: TorchRL's ObservationNorm, statistics over real aircraft
    probe = make_env(cfg, "train", cfg.scenarios_per_env, cfg.seed)
    obs_norm = masked_observation_norm(probe, steps=100, seed=cfg.seed)
    obs_dim = probe.observation_spec[A, "observation"].shape[-1]
    probe.close()

    actor, critic = shared_actor(obs_dim), shared_critic(obs_dim)
    loss, gae = ppo_loss(actor, critic, clip_epsilon=cfg.clip, entropy_coeff=cfg.entropy,
                         gamma=cfg.gamma, lmbda=cfg.lmbda)
    optim = torch.optim.Adam(loss.parameters(), lr=cfg.lr)
    start_iter, frames_done = 0, 0
    if resume and ckpt_path.exists():
        state = torch.load(ckpt_path, weights_only=True)
        actor.load_state_dict(state["actor"])
        critic.load_state_dict(state["critic"])
        optim.load_state_dict(state["optim"])
        obs_norm.loc.copy_(state["obs_loc"])
        obs_norm.scale.copy_(state["obs_scale"])
        torch.set_rng_state(state["rng"])
        start_iter, frames_done = state["iteration"], state["frames"]
        print(f"resumed from {ckpt_path} at iteration {start_iter} ({frames_done} frames)")

    def train_env(seed):
        env = make_env(cfg, "train", cfg.scenarios_per_env, seed, obs_norm=obs_norm)
        env.append_transform(RewardScaling(loc=0.0, scale=cfg.reward_scale, in_keys=[(A, "reward")]))
        return env

    frames_per_batch = cfg.scenarios_per_env * cfg.steps_per_batch * cfg.workers
    remaining = max(cfg.frames - frames_done, frames_per_batch)
    env_fns = [partial(train_env, cfg.seed + 1000 * (start_iter + 1) + w) for w in range(cfg.workers)]
    if cfg.workers == 1:
        collector = Collector(env_fns[0], actor, frames_per_batch=frames_per_batch, total_frames=remaining)
    else:
        collector = MultiSyncCollector(env_fns, actor, frames_per_batch=frames_per_batch, total_frames=remaining)
    buffer = ReplayBuffer(storage=LazyTensorStorage(frames_per_batch), sampler=SamplerWithoutReplacement(),
                          batch_size=cfg.minibatch)
    logger = CSVLogger(exp_name="ppo", log_dir=str(out)) if cfg.logger == "csv" else _tensorboard(out)

    iteration = start_iter
    bar = tqdm(total=cfg.frames, initial=frames_done, desc="ppo frames")
    for batch in collector:
        t0 = time.perf_counter()
        batch = batch.reshape(-1, batch.shape[-1]) if batch.ndim > 2 else batch  # [envs, T]
        with torch.no_grad():
            gae(batch)
        normalise_advantage(batch)
        buffer.empty()
        buffer.extend(batch.reshape(-1))
        losses = []
        for _ in range(cfg.epochs):
            for minibatch in buffer:
                parts = loss(minibatch)
                total = parts["loss_objective"] + parts["loss_critic"] + parts["loss_entropy"]
                optim.zero_grad()
                total.backward()
                torch.nn.utils.clip_grad_norm_(loss.parameters(), 1.0)
                optim.step()
                losses.append({k: v.item() for k, v in parts.items() if v.numel() == 1})
        collector.update_policy_weights_()
        iteration += 1
        frames_done += batch.numel()
        bar.update(batch.numel())

        mask = batch.get((A, "mask"))
        nxt = batch.get("next")
        terms = nxt.get((A, "reward_terms"))[mask]
        actions = torch.bincount(batch.get((A, "action"))[mask], minlength=3)
        metrics = {
            "reward_per_aircraft_step": nxt.get((A, "reward"))[mask].mean().item() / cfg.reward_scale,
            **{f"term_{name}": terms[:, i].mean().item() for i, name in enumerate(("conflict", "congestion", "delay", "fuel"))},
            "conflicts_per_step": nxt.get((A, "conflict")).float().sum((-1,)).mean().item(),
            **{f"action_{name}": (actions[i] / actions.sum()).item() for i, name in enumerate(("slow", "keep", "fast"))},
            **{k: sum(d[k] for d in losses) / len(losses) for k in losses[0]},
            "update_seconds": time.perf_counter() - t0,
        }
        for name, value in metrics.items():
            logger.log_scalar(name, value, step=frames_done)
        save_checkpoint(ckpt_path, {
            "actor": actor.state_dict(), "critic": critic.state_dict(), "optim": optim.state_dict(),
            "obs_loc": obs_norm.loc.clone(), "obs_scale": obs_norm.scale.clone(), "rng": torch.get_rng_state(),
            "iteration": iteration, "frames": frames_done, "config": asdict(cfg),
        })
    bar.close()
    collector.shutdown()

    # greedy policy against the baseline on validation scenarios
    validation = make_env(cfg, "validation", cfg.validation_scenarios, cfg.seed,
                          scenarios=list(range(cfg.validation_scenarios)), obs_norm=obs_norm)
    n_flights = validation.base_env.layout["flights"]
    with set_exploration_type(ExplorationType.DETERMINISTIC):
        ppo = fly_days(validation, actor, seed=cfg.seed).per_aircraft(n_flights).mean().item()
    baseline = fly_days(validation, ScheduledBaseline(), seed=cfg.seed).per_aircraft(n_flights).mean().item()
    validation.close()
    summary = {
        "config": asdict(cfg), "iterations": iteration, "frames": frames_done,
        "validation_reward_per_aircraft": {"baseline": baseline, "ppo": ppo},
        "gain_over_baseline_percent": 100 * (ppo - baseline) / abs(baseline),
        "checkpoint": str(ckpt_path),
    }
    (out / "summary.json").write_text(json.dumps(summary, indent=2))
    print(json.dumps(summary["validation_reward_per_aircraft"], indent=2))
    print(f"checkpoint, logs and summary in {out}/")
    return summary


def _tensorboard(out: Path):
    from torchrl.record.loggers import TensorboardLogger

    return TensorboardLogger(exp_name="ppo", log_dir=str(out))


if __name__ == "__main__":
    main()

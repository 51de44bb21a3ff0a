"""The PPO training loop every learned method shares (deep MARL, DD-MARL, the ensemble).

A method says what differs (:class:`Method`): the observation transforms of its
environments, which observation keys get a masked ``ObservationNorm``, and its models. This
loop does the rest with TorchRL's parts: a ``Collector`` (``MultiSyncCollector`` over
several simulator servers), ``MultiAgentGAE``, a replay buffer sampled without replacement,
``ClipPPOLoss`` masked to real aircraft, a TorchRL logger, atomic checkpoints and resume, and
the final flight of the validation scenarios next to the scheduled baseline.
"""

from __future__ import annotations

import json
import time
from dataclasses import asdict, dataclass, field
from functools import partial
from pathlib import Path
from typing import Callable

import torch
from tensordict import TensorDictBase
from tensordict.nn import TensorDictModuleBase
from torchrl.collectors import Collector, MultiSyncCollector
from torchrl.data import LazyTensorStorage, ReplayBuffer, SamplerWithoutReplacement
from torchrl.envs import Compose, ObservationNorm, RewardScaling, Transform, TransformedEnv
from torchrl.envs.utils import ExplorationType, set_exploration_type
from torchrl.record.loggers import CSVLogger
from tqdm import tqdm

from torchrl_atc.envs import ATCEnv
from torchrl_atc.envs.transforms import masked_observation_norm
from torchrl_atc.evaluation import fly_days
from torchrl_atc.modules.ppo import KEYS, normalise_advantage, ppo_loss
from torchrl_atc.modules.reference import ScheduledBaseline

A = "aircraft"
REWARD_TERMS = ("conflict", "congestion", "delay", "fuel")


@dataclass
class PPOConfig:
    """Training settings; the paper's where it gives them (lr, clip, γ, minibatch)."""

    source: str | None = None  # elsa when its file is in the data dir, else so6:italy
    reward: str = "medium"
    scenarios_per_env: int = 4  # B, scenarios each environment steps at once
    workers: int = 1  # collector processes, each with its own simulator server
    steps_per_batch: int = 60  # T, environment steps per scenario per iteration
    frames: int = 40_000  # total environment steps (scenario-steps) to train on
    epochs: int = 4
    minibatch: int = 128  # environment steps per minibatch (each holds every slot)
    lr: float = 5e-4
    clip: float = 0.3
    gamma: float = 0.99
    lmbda: float = 0.95  # a choice: the usual GAE λ
    entropy: float = 0.01
    reward_scale: float = 0.01  # rewards are hundreds per step: scaled for the critic
    validation_scenarios: int = 4
    seed: int = 0
    logger: str = "csv"  # or "tensorboard"
    out: str = "logs/ppo"


QUICK = dict(frames=4_800, steps_per_batch=40, scenarios_per_env=4, epochs=3, validation_scenarios=2)


@dataclass
class Models:
    """The networks of a method: ``policy`` acts in the environment (writes
    ("aircraft", "action")); ``actor`` is the part PPO trains, whose sampled choice and log
    probability are under ``action_key``/``log_prob_key`` (the same as the policy's, except
    for an arbitrator); ``critic`` values each aircraft."""

    policy: TensorDictModuleBase
    actor: TensorDictModuleBase
    critic: TensorDictModuleBase
    action_key: tuple = KEYS["action"]
    log_prob_key: tuple = KEYS["sample_log_prob"]
    frozen: dict = field(default_factory=dict)  # sub-policies loaded from checkpoints


@dataclass
class Method:
    """What a PPO-trained method brings to :func:`train`."""

    name: str
    transforms: Callable[[], list[Transform]]  # observation transforms, before normalisation
    norm_keys: list  # observation keys that get a masked ObservationNorm
    make_models: Callable[[TransformedEnv], Models]
    norm_out_keys: list | None = None  # where the normalised keys go (default: in place)
    fixed_norms: list = field(default_factory=list)  # ObservationNorms that are not fitted here


def make_env(cfg: PPOConfig, method: Method, split: str, n: int, seed: int, norms=(), scenarios=None,
             scaled: bool = False) -> TransformedEnv:
    """An ``ATCEnv`` with the method's observation transforms and normalisation."""
    env = TransformedEnv(
        ATCEnv(cfg.source, split=split, scenarios=scenarios, num_scenarios=n, reward=cfg.reward,
               backend="spawn", seed=seed),
        Compose(*method.transforms(), *[t.clone() for t in method.fixed_norms], *[t.clone() for t in norms]),
    )
    if scaled:
        env.append_transform(RewardScaling(loc=0.0, scale=cfg.reward_scale, in_keys=[(A, "reward")]))
    return env


def _fit_norms(cfg: PPOConfig, method: Method) -> list[ObservationNorm]:
    norms = []
    for key, out_key in zip(method.norm_keys, method.norm_out_keys or method.norm_keys):
        probe = make_env(cfg, method, "train", cfg.scenarios_per_env, cfg.seed, norms)
        norms.append(masked_observation_norm(probe, steps=100, key=key, seed=cfg.seed, out_key=out_key))
        probe.close()
    return norms


def save_checkpoint(path: Path, state: dict) -> None:
    """Write ``state`` (tensors and plain values only) atomically."""
    tmp = path.with_suffix(".tmp")
    torch.save(state, tmp)
    tmp.replace(path)


def train(cfg: PPOConfig, method: Method, resume: bool = False) -> dict:
    """Train ``method`` with PPO, checkpointing every iteration; returns the summary."""
    out = Path(cfg.out) / cfg.reward
    out.mkdir(parents=True, exist_ok=True)
    ckpt_path = out / "checkpoint.pt"
    torch.manual_seed(cfg.seed)
    norms = _fit_norms(cfg, method)
    probe = make_env(cfg, method, "train", 1, cfg.seed, norms)
    models = method.make_models(probe)
    n_flights = probe.base_env.layout["flights"]
    probe.close()
    loss, gae = ppo_loss(models.actor, models.critic, clip_epsilon=cfg.clip, entropy_coeff=cfg.entropy,
                         gamma=cfg.gamma, lmbda=cfg.lmbda)
    loss.set_keys(action=models.action_key, sample_log_prob=models.log_prob_key)
    optim = torch.optim.Adam(loss.parameters(), lr=cfg.lr)

    start_iter, frames_done = 0, 0
    if resume and ckpt_path.exists():
        state = torch.load(ckpt_path, weights_only=True)
        models.actor.load_state_dict(state["actor"])
        models.critic.load_state_dict(state["critic"])
        optim.load_state_dict(state["optim"])
        for norm, (loc, scale) in zip(norms, state["norms"]):
            norm.loc.copy_(loc)
            norm.scale.copy_(scale)
        torch.set_rng_state(state["rng"])
        start_iter, frames_done = state["iteration"], state["frames"]
        print(f"resumed from {ckpt_path} at iteration {start_iter} ({frames_done} frames)")

    frames_per_batch = cfg.scenarios_per_env * cfg.steps_per_batch * cfg.workers
    remaining = max(cfg.frames - frames_done, frames_per_batch)
    env_fns = [
        partial(make_env, cfg, method, "train", cfg.scenarios_per_env, cfg.seed + 1000 * (start_iter + 1) + w, norms,
                scaled=True)
        for w in range(cfg.workers)
    ]
    if cfg.workers == 1:
        collector = Collector(env_fns[0], models.policy, frames_per_batch=frames_per_batch, total_frames=remaining)
    else:
        collector = MultiSyncCollector(env_fns, models.policy, frames_per_batch=frames_per_batch, total_frames=remaining)
    buffer = ReplayBuffer(storage=LazyTensorStorage(frames_per_batch), sampler=SamplerWithoutReplacement(),
                          batch_size=cfg.minibatch)
    logger = _logger(cfg, method, out)
    days = DayReturns(cfg.scenarios_per_env * cfg.workers, n_flights, cfg.reward_scale)

    iteration = start_iter
    timing = {"collect_seconds": 0.0, "update_seconds": 0.0, "aircraft_steps": 0}
    bar = tqdm(total=cfg.frames, initial=frames_done, desc=f"{method.name} frames")
    waited = time.perf_counter()
    for batch in collector:
        t0 = time.perf_counter()
        timing["collect_seconds"] += t0 - waited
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
        metrics = _metrics(batch, models, cfg) | {k: sum(d[k] for d in losses) / len(losses) for k in losses[0]}
        metrics["update_seconds"] = time.perf_counter() - t0
        metrics["aircraft_steps_per_s"] = int(batch.get((A, "mask")).sum()) / (time.perf_counter() - waited)
        timing["update_seconds"] += metrics["update_seconds"]
        timing["aircraft_steps"] += int(batch.get((A, "mask")).sum())
        for name, value in metrics.items():
            logger.log_scalar(name, value, step=frames_done)
        for value in days.update(batch):
            logger.log_scalar("day_reward_per_aircraft", value, step=frames_done)
        save_checkpoint(ckpt_path, {
            "actor": models.actor.state_dict(), "critic": models.critic.state_dict(), "optim": optim.state_dict(),
            "norms": [(n.loc.clone(), n.scale.clone()) for n in norms], "rng": torch.get_rng_state(),
            "iteration": iteration, "frames": frames_done, "config": asdict(cfg), "method": method.name,
        })
        waited = time.perf_counter()
    bar.close()
    collector.shutdown()

    summary = {"method": method.name, "config": asdict(cfg), "iterations": iteration, "frames": frames_done,
               "checkpoint": str(ckpt_path)} | timing | validate(cfg, method, models, norms)
    (out / "summary.json").write_text(json.dumps(summary, indent=2))
    print(json.dumps(summary["validation_reward_per_aircraft"], indent=2))
    print(f"checkpoint, logs and summary in {out}/")
    return summary


class DayReturns:
    """The reward per aircraft of each training day as it ends: the evaluation's figure
    (a whole day's reward over the day's flights), on the training scenarios.

    Per-batch means swing with the hour of the day that the batch covers; whole days do
    not, so these make the learning curve. Rows are the collector's scenario rows, which
    keep their order from batch to batch."""

    def __init__(self, rows: int, n_flights: int, reward_scale: float):
        self.running = torch.zeros(rows, dtype=torch.float64)
        self.n_flights, self.reward_scale = n_flights, reward_scale

    def update(self, batch: TensorDictBase) -> list[float]:
        """Add a [rows, T] batch; the reward per aircraft of every day that ended in it."""
        nxt = batch.get("next")
        reward = (nxt.get((A, "reward")).squeeze(-1) * batch.get((A, "mask"))).sum(-1).double() / self.reward_scale
        done = nxt.get("done").reshape(reward.shape)
        ended = []
        for t in range(reward.shape[1]):
            self.running += reward[:, t]
            ended += (self.running[done[:, t]] / self.n_flights).tolist()
            self.running[done[:, t]] = 0.0
        return ended


def validate(cfg: PPOConfig, method: Method, models: Models, norms) -> dict:
    """The greedy policy and the scheduled baseline on the first validation scenarios."""
    env = make_env(cfg, method, "validation", cfg.validation_scenarios, cfg.seed, norms,
                   scenarios=list(range(cfg.validation_scenarios)))
    n_flights = env.base_env.layout["flights"]
    with set_exploration_type(ExplorationType.DETERMINISTIC):
        learned = fly_days(env, models.policy, seed=cfg.seed)
    baseline = fly_days(env, ScheduledBaseline(), seed=cfg.seed).per_aircraft(n_flights).mean().item()
    env.close()
    value = learned.per_aircraft(n_flights).mean().item()
    out = {
        "validation_reward_per_aircraft": {"baseline": baseline, method.name: value},
        "gain_over_baseline_percent": 100 * (value - baseline) / abs(baseline),
        "validation_actions": (learned.actions.sum(0) / learned.actions.sum()).tolist(),
    }
    if learned.arbitration is not None:  # how often the ensemble used KBSF / deep MARL
        out["validation_arbitration"] = (learned.arbitration.sum(0) / learned.arbitration.sum()).tolist()
    return out


def _metrics(batch, models: Models, cfg: PPOConfig) -> dict:
    mask = batch.get((A, "mask"))
    nxt = batch.get("next")
    terms = nxt.get((A, "reward_terms"))[mask]
    actions = torch.bincount(batch.get((A, "action"))[mask], minlength=3).double()
    out = {
        "reward_per_aircraft_step": nxt.get((A, "reward"))[mask].mean().item() / cfg.reward_scale,
        **{f"term_{name}": terms[:, i].mean().item() for i, name in enumerate(REWARD_TERMS)},
        "conflicts_per_step": nxt.get((A, "conflict")).float().sum(-1).mean().item(),
        **{f"action_{name}": (actions[i] / actions.sum()).item() for i, name in enumerate(("slow", "keep", "fast"))},
    }
    if models.action_key != KEYS["action"]:  # an arbitrator: how often each sub-policy is used
        choice = batch.get(models.action_key)[mask]
        out["share_first_subpolicy"] = (choice == 0).double().mean().item()
    return out


def _logger(cfg: PPOConfig, method: Method, out: Path):
    if cfg.logger == "tensorboard":
        from torchrl.record.loggers import TensorboardLogger

        return TensorboardLogger(exp_name=method.name, log_dir=str(out))
    return CSVLogger(exp_name=method.name, log_dir=str(out))


def parse_config(argv, default_out: str) -> tuple[PPOConfig, bool]:
    """``PPOConfig`` from the command line (every field is an option), ``--quick`` and
    ``--resume``."""
    import argparse

    p = argparse.ArgumentParser()
    for name, value in asdict(PPOConfig()).items():
        p.add_argument(f"--{name.replace('_', '-')}", type=type(value) if value is not None else str, default=None)
    p.add_argument("--quick", action="store_true", help="a small budget that runs in about a minute")
    p.add_argument("--resume", action="store_true", help="continue from the checkpoint in the output directory")
    args = vars(p.parse_args(argv))
    quick, resume = args.pop("quick"), args.pop("resume")
    cfg = PPOConfig(out=default_out, **(QUICK if quick else {}))
    for name, value in args.items():
        if value is not None:
            setattr(cfg, name, value)
    return cfg, resume


def load_trained(cfg: PPOConfig, method: Method, checkpoint: str | Path, split: str, scenarios: list[int]):
    """(env, greedy-ready policy) of a method trained by :func:`train`, from its checkpoint:
    the observation normalisation and the trained actor are restored, frozen parts reloaded."""
    state = torch.load(checkpoint, weights_only=True)
    out_keys = method.norm_out_keys or method.norm_keys
    norms = [ObservationNorm(loc=loc, scale=scale, in_keys=[key], out_keys=[out], standard_normal=True)
             for (loc, scale), key, out in zip(state["norms"], method.norm_keys, out_keys)]
    env = make_env(cfg, method, split, len(scenarios), cfg.seed, norms, scenarios=scenarios)
    models = method.make_models(env)
    models.actor.load_state_dict(state["actor"])
    return env, models.policy

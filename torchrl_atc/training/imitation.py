"""Learning from the planner: demonstrations and behaviour cloning, a start for PPO.

The receding-horizon planner (:mod:`torchrl_atc.sim.planning`) resolves most avoidable
conflicts but reads the simulator's future; a policy cannot. Its actions are labels a policy
can learn from its own observation ("learning from a privileged teacher"): fly training
days with the planner (a share of the actions random, so the states also cover the planner's
mistakes' neighbourhood), record every aircraft's observation with the planner's action,
and fit the actor to them by cross-entropy. PPO then trains on from that actor, on the real
reward. Rewards of a single aircraft are far too noisy to learn "keep away from that one"
quickly; the planner's labels say it directly.
"""

from __future__ import annotations

import torch
from tensordict import TensorDict, TensorDictBase
from torchrl.collectors import Collector
from tqdm import tqdm

from torchrl_atc.keys import ACTION, GROUP, MASK, PLAN
from torchrl_atc.modules.reference import FollowPlan, Perturbed


def demonstrations(make_env, days: int, epsilon: float, seed: int, frames_per_batch: int = 240,
                   keys: list | None = None) -> TensorDictBase:
    """[N] aircraft transitions of ``days`` scenario-days flown by the planner (each action
    random with probability ``epsilon``) in environments made by ``make_env`` (which must
    observe the plan, ``plan_horizon > 0``): the ``keys`` a policy reads, and the planner's
    action under ``("aircraft", "plan")``."""
    collector = Collector(make_env, policy=Perturbed(FollowPlan(), epsilon, seed), frames_per_batch=frames_per_batch,
                          total_frames=-1)
    parts, ended = [], 0
    with tqdm(total=days, desc="planner days", unit="day") as bar:
        for batch in collector:
            mask = batch.get(MASK)
            group = batch.get(GROUP)[mask]
            parts.append(group.select(*(k[1:] for k in (keys or [])), PLAN[1:], ACTION[1:]).clone())
            done = int(batch.get(("next", "done")).sum())
            ended += done
            bar.update(min(done, days - bar.n))
            if ended >= days:
                break
    collector.shutdown()
    flat = torch.cat(parts)
    return TensorDict({GROUP: flat}, batch_size=flat.batch_size)


def clone(actor, data: TensorDictBase, epochs: int, minibatch: int, lr: float, seed: int) -> list[float]:
    """Fit ``actor`` (a TorchRL ``ProbabilisticActor``) to the planner's actions in ``data``
    by cross-entropy (the negative log likelihood of the planner's action); the mean loss of
    each epoch."""
    params = [p for p in actor.parameters() if p.requires_grad]
    optim = torch.optim.Adam(params, lr=lr)
    label = data.get(PLAN)
    generator = torch.Generator().manual_seed(seed)
    losses = []
    for _ in tqdm(range(epochs), desc="behaviour cloning", unit="epoch"):
        order = torch.randperm(len(label), generator=generator)
        total = 0.0
        for start in range(0, len(order), minibatch):
            idx = order[start:start + minibatch]
            loss = -actor.get_dist(data[idx]).log_prob(label[idx]).mean()
            optim.zero_grad()
            loss.backward()
            optim.step()
            total += loss.item() * len(idx)
        losses.append(total / len(order))
    return losses

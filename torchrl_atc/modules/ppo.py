"""Shared PPO (the paper's "Deep MARL"): one policy and one critic for every aircraft.

Decentralised execution: each slot's action depends on its own observation only, through
the same networks (2 hidden layers of 256, tanh, the paper's architecture). Built from
TorchRL's parts: ``MLP``, ``ProbabilisticActor`` with a categorical distribution over the
three actions, ``ValueOperator``, ``ClipPPOLoss`` with ``loss_mask_key`` on the aircraft
mask, and ``MultiAgentGAE``.
"""

from __future__ import annotations

import torch
from tensordict import TensorDictBase
from tensordict.nn import TensorDictModule
from torch import nn
from torchrl.modules import MLP, ProbabilisticActor, ValueOperator
from torchrl.objectives import ClipPPOLoss
from torchrl.objectives.value import MultiAgentGAE

A = "aircraft"
OBSERVATION, MASK = (A, "observation"), (A, "mask")
KEYS = dict(
    action=(A, "action"),
    sample_log_prob=(A, "action_log_prob"),
    value=(A, "state_value"),
    advantage=(A, "advantage"),
    value_target=(A, "value_target"),
    reward=(A, "reward"),
    done=(A, "done"),
    terminated=(A, "terminated"),
)


def shared_actor(obs_dim: int, hidden: int = 256, n_actions: int = 3) -> ProbabilisticActor:
    """Categorical policy over slow down / keep / speed up, the same for every aircraft."""
    net = MLP(in_features=obs_dim, out_features=n_actions, num_cells=[hidden, hidden], activation_class=nn.Tanh)
    return ProbabilisticActor(
        TensorDictModule(net, in_keys=[OBSERVATION], out_keys=[(A, "logits")]),
        in_keys={"logits": (A, "logits")},
        out_keys=[KEYS["action"]],
        distribution_class=torch.distributions.Categorical,
        return_log_prob=True,
        log_prob_key=KEYS["sample_log_prob"],
    )


def shared_critic(obs_dim: int, hidden: int = 256) -> ValueOperator:
    """State value of each aircraft from its own observation."""
    net = MLP(in_features=obs_dim, out_features=1, num_cells=[hidden, hidden], activation_class=nn.Tanh)
    return ValueOperator(net, in_keys=[OBSERVATION], out_keys=[KEYS["value"]])


def ppo_loss(actor, critic, clip_epsilon: float = 0.3, entropy_coeff: float = 0.01,
             gamma: float = 0.99, lmbda: float = 0.95) -> tuple[ClipPPOLoss, MultiAgentGAE]:
    """TorchRL's clipped PPO loss and multi-agent GAE, keyed to the aircraft group.

    Padded slots are excluded from every loss term by ``loss_mask_key``. Advantages are
    normalised by :func:`normalise_advantage` over real aircraft only (the loss's own
    normalisation would count the padded slots), so the loss's is turned off.
    """
    loss = ClipPPOLoss(actor, critic, clip_epsilon=clip_epsilon, entropy_coeff=entropy_coeff, normalize_advantage=False)
    loss.set_keys(**KEYS)
    loss.loss_mask_key = MASK
    gae = MultiAgentGAE(gamma=gamma, lmbda=lmbda, value_network=critic)
    gae.set_keys(**{k: KEYS[k] for k in ("value", "advantage", "value_target", "reward", "done", "terminated")})
    return loss, gae


def normalise_advantage(batch: TensorDictBase) -> TensorDictBase:
    """Standardise ``("aircraft", "advantage")`` over the slots that hold an aircraft."""
    adv, mask = batch.get(KEYS["advantage"]), batch.get(MASK).unsqueeze(-1)
    real = adv[mask]
    scale = real.std().clamp_min(1e-6) if real.numel() > 1 else torch.ones((), dtype=adv.dtype)
    return batch.set(KEYS["advantage"], torch.where(mask, (adv - real.mean()) / scale, torch.zeros_like(adv)))

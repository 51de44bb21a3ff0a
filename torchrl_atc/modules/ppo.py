"""Shared PPO (the paper's "Deep MARL"): one policy and one critic for every aircraft.

Decentralised execution: each slot's action depends on its own observation only, through
the same networks (2 hidden layers of 256, tanh, the paper's architecture). Built from
TorchRL's parts: ``MLP``, ``ProbabilisticActor`` with a categorical distribution over the
three actions, ``ValueOperator``, ``ClipPPOLoss`` with ``loss_mask_key`` on the aircraft
mask, and ``MultiAgentGAE``.
"""

from __future__ import annotations

import torch
from tensordict import TensorDict, TensorDictBase
from tensordict.nn import TensorDictModule
from torch import nn
from torchrl.modules import MLP, ProbabilisticActor, ValueOperator
from torchrl.objectives import ClipPPOLoss
from torchrl.objectives.value import MultiAgentGAE

from torchrl_atc.keys import ACTION, DONE, GROUP, MASK, N_ACTIONS, OBSERVATION, REWARD, TERMINATED

KEYS = dict(
    action=ACTION,
    sample_log_prob=(GROUP, "action_log_prob"),
    value=(GROUP, "state_value"),
    advantage=(GROUP, "advantage"),
    value_target=(GROUP, "value_target"),
    reward=REWARD,
    done=DONE,
    terminated=TERMINATED,
)
"""The keys of TorchRL's PPO loss and GAE, in the aircraft group."""


def mlp(in_features: int, out_features: int, hidden: int = 256) -> MLP:
    """The paper's network: two hidden layers of ``hidden`` units, tanh."""
    return MLP(in_features=in_features, out_features=out_features, num_cells=[hidden, hidden], activation_class=nn.Tanh)


def categorical_actor(net: nn.Module, in_keys=(OBSERVATION,), action_key=KEYS["action"],
                      log_prob_key=KEYS["sample_log_prob"]) -> ProbabilisticActor:
    """A policy sampling from the categorical distribution whose logits ``net`` computes
    from ``in_keys``, the same network for every aircraft."""
    logits = (*action_key[:-1], f"{action_key[-1]}_logits")
    return ProbabilisticActor(
        TensorDictModule(net, in_keys=list(in_keys), out_keys=[logits]),
        in_keys={"logits": logits},
        out_keys=[action_key],
        distribution_class=torch.distributions.Categorical,
        return_log_prob=True,
        log_prob_key=log_prob_key,
    )


def shared_actor(obs_dim: int, hidden: int = 256, n_actions: int = N_ACTIONS) -> ProbabilisticActor:
    """Categorical policy over slow down / keep / speed up from ("aircraft", "observation")."""
    return categorical_actor(mlp(obs_dim, n_actions, hidden))


def shared_critic(obs_dim: int, hidden: int = 256, in_key=OBSERVATION) -> ValueOperator:
    """State value of each aircraft from its own observation."""
    return ValueOperator(mlp(obs_dim, 1, hidden), in_keys=[in_key], out_keys=[KEYS["value"]])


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


def aircraft_transitions(batch: TensorDictBase, keys: list | None = None) -> TensorDictBase:
    """[N] the transitions of the slots that hold an aircraft, out of a [..., S] batch: one
    aircraft's observation, action, log probability, value and advantage each (what PPO's
    minibatches sample when they count agent steps, as RLlib does). ``keys``: only these
    aircraft-group entries (e.g. :func:`minibatch_keys`), the mask always."""
    mask = batch.get(MASK)
    group = batch.get(GROUP)
    if keys is not None:
        group = group.select(*{key[1:] for key in [*keys, MASK]})
    flat = group[mask]
    return TensorDict({GROUP: flat}, batch_size=flat.batch_size)


def minibatch_keys(loss: ClipPPOLoss, *extra) -> list:
    """The aircraft-group entries a PPO update reads from its minibatches: the actor's and the
    critic's inputs, the action and its log probability as collected, the advantage, value
    target and old value, the loss's mask, and ``extra`` (what a loss's caller reads beside).

    A minibatch of every entry (the features twice over, as ``observation`` and in parts, the
    reward terms, the done flags...) took 0.66 ms to sample at 128 aircraft, these 0.19 ms, of
    a ~5 ms gradient step; the sampler draws the same indices either way."""
    tk = loss.tensor_keys
    keys = [*loss.actor_network.in_keys, *loss.critic_network.in_keys, tk.action, tk.sample_log_prob,
            tk.advantage, tk.value_target, tk.value, loss.loss_mask_key, *extra]
    if any(not isinstance(k, tuple) or k[0] != GROUP for k in keys):
        raise ValueError(f"PPO's minibatches of aircraft hold {GROUP!r} entries only, got {keys}")
    return list(dict.fromkeys(keys))


def normalise_advantage(batch: TensorDictBase) -> TensorDictBase:
    """Standardise ``("aircraft", "advantage")`` over the slots that hold an aircraft."""
    adv, mask = batch.get(KEYS["advantage"]), batch.get(MASK).unsqueeze(-1)
    real = adv[mask]
    scale = real.std().clamp_min(1e-6) if real.numel() > 1 else torch.ones((), dtype=adv.dtype)
    return batch.set(KEYS["advantage"], torch.where(mask, (adv - real.mean()) / scale, torch.zeros_like(adv)))

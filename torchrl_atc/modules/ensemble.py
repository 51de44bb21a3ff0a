"""The deep ensemble (the paper's Algorithm 2): an arbitrator picks, per aircraft and step,
whether the KBSF policy or the deep MARL policy acts.

Composed of TensorDictModules so it drops into any TorchRL loop, over any two policies of a
discrete action (:class:`Proposals` and :class:`ChooseAction` take their keys; the defaults
are ATCEnv's)::

    TensorDictSequential(kbsf, deep, Proposals(state_key, out_key), arbitrator, ChooseAction())

The arbitrator sees the state and what each sub-policy proposes there (:class:`Proposals`,
one-hot): where the two agree its choice changes nothing, so without the proposals it has
to learn both sub-policies before it can learn where they differ (our addition to the
paper's arbitrator, which sees the state only). It samples ("aircraft", "arbiter_action") (0 = KBSF, 1 = deep MARL) with its log
probability; the frozen sub-policies write ("aircraft", "kbsf_action") and
("aircraft", "deep_action"); :class:`ChooseAction` writes the chosen one into
("aircraft", "action"), which the simulator executes, and ("aircraft", "proposals_differ"),
the real aircraft whose two proposals differ. Only the arbitrator's choice enters the PPO
ratio, and the choices stay in the data, so evaluation can show how often each sub-policy is
used. :func:`policy_terms_where_differ` restricts the arbitrator's policy loss and entropy
bonus to the aircraft-steps where its choice changes the action (the recipe's
``--arbiter-where-differ``).

The arbitrator can also be *taught* instead of trained by PPO (``recipes/arbiter.py``, our
addition): :class:`PlannerArbiter` is its teacher, the receding-horizon planner's preference
between the two proposals, which reads the simulator's future; :func:`teacher_targets` turns
that into classification targets, and :func:`prefer_kbsf` later makes the classifier hand
an aircraft to deep MARL only where it is confident.
"""

from __future__ import annotations

import math

import torch
from tensordict import TensorDictBase
from tensordict.nn import TensorDictModuleBase

from torchrl_atc.keys import ACTION, GROUP, KEEP, MASK, N_ACTIONS, PLAN

ARBITER_ACTION, KBSF_ACTION, DEEP_ACTION = (GROUP, "arbiter_action"), (GROUP, "kbsf_action"), (GROUP, "deep_action")
DIFFER = (GROUP, "proposals_differ")  # a real aircraft whose two proposals differ: only there does the choice matter
POLICY_TERMS = ("loss_objective", "loss_entropy")
SUBPOLICIES = ("kbsf", "deep_marl")
"""What each arbitrator action chooses."""


class Proposals(TensorDictModuleBase):
    """``out_key`` = the state ``state_key`` [..., F] followed by the two sub-policies' actions,
    one-hot [..., F + 2·n_actions]: the arbitrator's input. The proposals' keys default to
    the ensemble's on ATCEnv; on another env, name where its two policies wrote their actions."""

    def __init__(self, state_key, out_key, proposal_keys=(KBSF_ACTION, DEEP_ACTION), n_actions: int = N_ACTIONS):
        super().__init__()
        self.n_actions = n_actions
        self.in_keys, self.out_keys = [state_key, *proposal_keys], [out_key]

    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        state = tensordict.get(self.in_keys[0])
        onehot = [torch.nn.functional.one_hot(tensordict.get(k), self.n_actions).to(state.dtype)
                  for k in self.in_keys[1:]]
        return tensordict.set(self.out_keys[0], torch.cat([state, *onehot], dim=-1))


class ChooseAction(TensorDictModuleBase):
    """``action_key`` = the first proposal where the arbitrator (``arbiter_key``) chose 0, else
    the second's; ``differ_key`` = the agents whose two proposals differ (only there does the
    choice matter). With a ``mask_key``, empty slots get ``keys.KEEP`` and never differ.

    The defaults are the ensemble's keys on ATCEnv (KBSF first, deep MARL second, the slot
    mask); on another env, e.g. ``ChooseAction("arbiter_action", ("a_action", "b_action"),
    mask_key=None, action_key="action", differ_key="differ")``.
    """

    def __init__(self, arbiter_key=ARBITER_ACTION, proposal_keys=(KBSF_ACTION, DEEP_ACTION), mask_key=MASK,
                 action_key=ACTION, differ_key=DIFFER):
        super().__init__()
        self.in_keys = [arbiter_key, *proposal_keys] + ([mask_key] if mask_key else [])
        self.out_keys = [action_key, differ_key]
        self.mask_key = mask_key

    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        arbiter_key, first_key, second_key = self.in_keys[:3]
        first, second = tensordict.get(first_key), tensordict.get(second_key)
        chosen = torch.where(tensordict.get(arbiter_key) == 0, first, second)
        differ = first != second
        if self.mask_key:
            mask = tensordict.get(self.mask_key)
            differ, chosen = mask & differ, torch.where(mask, chosen, torch.full_like(chosen, KEEP))
        tensordict.set(self.out_keys[1], differ)
        return tensordict.set(self.out_keys[0], chosen)


class PlannerArbiter(TensorDictModuleBase):
    """The arbitrator's teacher: ("aircraft", "arbiter_action") = 1 (deep MARL) where
    :func:`teacher_targets` names deep MARL's proposal, else 0 (KBSF). It reads the
    simulator's future (("aircraft", "plan"), an ``ATCEnv`` with ``plan_horizon``): a teacher
    for training, never a policy to evaluate."""

    in_keys = [PLAN, KBSF_ACTION, DEEP_ACTION, MASK]
    out_keys = [ARBITER_ACTION]

    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        where, target = teacher_targets(tensordict)
        return tensordict.set(ARBITER_ACTION, where * target)


def teacher_targets(tensordict: TensorDictBase) -> tuple[torch.Tensor, torch.Tensor]:
    """(where, target) [..., S]: the real aircraft whose proposals differ and where the
    planner takes one of them, and which one (0: KBSF's, 1: deep MARL's). Where the two
    agree the choice changes nothing; where the planner takes the third action it says
    nothing about these two."""
    plan, kbsf, deep = tensordict.get(PLAN), tensordict.get(KBSF_ACTION), tensordict.get(DEEP_ACTION)
    where = tensordict.get(MASK) & (kbsf != deep) & ((plan == kbsf) | (plan == deep))
    return where, (plan == deep).long()


def policy_terms_where_differ(parts: TensorDictBase, tensordict: TensorDictBase) -> TensorDictBase:
    """The terms of a ``ClipPPOLoss`` with ``reduction="none"`` (one value per aircraft-step,
    zero where its ``loss_mask_key`` is off), averaged as ``reduction="mean"`` would: the
    critic's over the real aircraft (``MASK``), the arbitrator's policy loss and entropy bonus
    over the aircraft-steps where the proposals differ (``DIFFER``). Where they agree, the
    arbitrator's choice changes nothing, so its PPO term there is noise; a minibatch without
    any such step gives 0."""
    out = parts.clone(False)
    for name, key in [(name, DIFFER) for name in POLICY_TERMS] + [("loss_critic", MASK)]:
        if name not in parts.keys():
            continue
        value, where = parts.get(name), tensordict.get(key)
        while where.ndim > value.ndim and where.shape[-1] == 1:
            where = where.squeeze(-1)
        where = where.expand_as(value)
        out.set(name, torch.where(where, value, torch.zeros_like(value)).sum() / where.sum().clamp_min(1))
    return out


def prefer_kbsf(arbiter: torch.nn.Module, probability: float) -> torch.nn.Module:
    """``arbiter`` with the bias of its last layer shifted so that it chooses KBSF with
    ``probability`` where its weights alone would not prefer either (a start near the better
    part; 0.5 changes nothing). Equivalently, its greedy choice becomes deep MARL exactly where
    the unshifted arbiter gives deep MARL a probability above ``probability``."""
    last = [m for m in arbiter.modules() if isinstance(m, torch.nn.Linear)][-1]
    with torch.no_grad():
        last.bias[0] += math.log(probability / (1 - probability))  # the logit of KBSF against the deep policy's
    return arbiter


def frozen(module: torch.nn.Module) -> torch.nn.Module:
    """``module`` with gradients off (a pre-trained sub-policy)."""
    for p in module.parameters():
        p.requires_grad_(False)
    return module.eval()

"""The paper's two simplest benchmarks as TensorDictModules over ``ATCEnv``'s keys.

- :class:`ScheduledBaseline`: every aircraft keeps its scheduled speed ("keep" every step).
  It is the :class:`ConstantAction` of "keep"; "speed up" every step is the ablations'
  reference for a policy that has learned only to hurry.
- :class:`FollowPlan`: the receding-horizon planner of :mod:`torchrl_atc.sim.planning`, the
  reference of what speed control can achieve when it looks several steps ahead.
- :class:`LocalSearch`: each airborne aircraft takes the action with the highest global
  reward of the next step, assuming every other aircraft keeps its speed. It reads the
  simulator's vectorised look-ahead, ``("aircraft", "lookahead")``, which ``ATCEnv`` observes
  when created with ``lookahead=True`` (so it works over the NNG bridge like everything else).

Both write ``("aircraft", "action")`` for every slot (KEEP in empty ones, which the simulator
ignores) and work for any batch shape.
"""

from __future__ import annotations

import torch
from tensordict import TensorDictBase
from tensordict.nn import TensorDictModuleBase

from torchrl_atc.keys import ACTION, ACTIONS, KEEP, LOOKAHEAD, MASK, PLAN


class ConstantAction(TensorDictModuleBase):
    """The same action for every aircraft at every step (an index into :data:`~torchrl_atc.keys.ACTIONS`)."""

    in_keys = [MASK]
    out_keys = [ACTION]

    def __init__(self, action: int):
        super().__init__()
        if action not in range(len(ACTIONS)):
            choices = ", ".join(f"{i} ({name})" for i, name in enumerate(ACTIONS))
            raise ValueError(f"action must be one of {choices}, not {action!r}")
        self.action = action

    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        mask = tensordict.get(MASK)
        return tensordict.set(ACTION, torch.full_like(mask, self.action, dtype=torch.int64))


class ScheduledBaseline(ConstantAction):
    """Keep the scheduled speed: the paper's baseline."""

    def __init__(self):
        super().__init__(KEEP)


class LocalSearch(TensorDictModuleBase):
    """Myopic best improvement: argmax over the next step's global reward of each action."""

    in_keys = [LOOKAHEAD, MASK]
    out_keys = [ACTION]

    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        value, mask = tensordict.get(LOOKAHEAD), tensordict.get(MASK)
        # keep the speed unless another action is strictly better (ties resolve to "keep")
        best_value, best = value.max(dim=-1)
        best = torch.where(value[..., KEEP] >= best_value, torch.full_like(best, KEEP), best)
        return tensordict.set(ACTION, torch.where(mask, best, torch.full_like(best, KEEP)))


class FollowPlan(TensorDictModuleBase):
    """The receding-horizon planner's action (``("aircraft", "plan")``, which ``ATCEnv``
    observes when created with ``plan_horizon > 0``): a reference of what speed control can
    achieve when it reads the simulator's future."""

    in_keys = [PLAN, MASK]
    out_keys = [ACTION]

    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        plan, mask = tensordict.get(PLAN), tensordict.get(MASK)
        return tensordict.set(ACTION, torch.where(mask, plan, torch.full_like(plan, KEEP)))


class Perturbed(TensorDictModuleBase):
    """``policy``'s action, except that each aircraft takes a uniformly random one with
    probability ``epsilon``: a behaviour policy that samples every action everywhere (what
    KBSF's kernel model needs) in the states a better policy visits."""

    def __init__(self, policy: TensorDictModuleBase, epsilon: float, seed: int = 0):
        super().__init__()
        if not 0.0 <= epsilon <= 1.0:
            raise ValueError(f"epsilon must be in [0, 1], got {epsilon}")
        self.policy, self.epsilon = policy, epsilon
        self.in_keys, self.out_keys = list(policy.in_keys), [ACTION]
        self._generator = torch.Generator().manual_seed(seed)

    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        tensordict = self.policy(tensordict)
        action = tensordict.get(ACTION)
        swap = torch.rand(action.shape, generator=self._generator) < self.epsilon
        random = torch.randint(0, len(ACTIONS), action.shape, generator=self._generator)
        return tensordict.set(ACTION, torch.where(swap, random.to(action), action))

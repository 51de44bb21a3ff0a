"""TorchRL transforms that shape ``ATCEnv``'s observations for learned policies.

:func:`deep_observation` writes a flat vector per aircraft of a subset of the features, by
name (``ATCEnv`` already observes the whole one as ``("aircraft", "observation")``), built
from TorchRL's own ``FlattenObservation`` and ``CatTensors`` (the original keys stay).
:func:`masked_observation_norm` is TorchRL's ``ObservationNorm`` with its statistics taken
over real aircraft only: padded slots hold zeros and would drag a plain running mean/std
towards them. :class:`AircraftReturn` is TorchRL's ``RewardSum`` per aircraft: a slot's sum
starts again from zero when the slot changes aircraft, and :func:`aircraft_returns` picks each
finished aircraft's return out of a rollout.
"""

from __future__ import annotations

import torch
from torchrl.data import Unbounded
from tensordict import TensorDictBase
from torchrl.envs import CatTensors, Compose, EnvBase, ExcludeTransform, FlattenObservation, ObservationNorm, RewardSum
from torchrl.envs.transforms import ObservationTransform

from torchrl_atc.keys import (DONE, EPISODE_REWARD, GRID_COUNTS, GROUP, LOCAL, LOCAL_FEATURES, MASK, NEIGHBOUR_FEATURES,
                              NEIGHBOURS, OBSERVATION, REWARD)


class SelectFeatures(ObservationTransform):
    """Keep some of the features of ``in_key`` (its last dimension) into ``out_key``, by name:
    what an ablation without some features needs."""

    def __init__(self, in_key, out_key, names: tuple[str, ...], all_names: tuple[str, ...]):
        unknown = set(names) - set(all_names)
        if unknown:
            raise ValueError(f"unknown features {sorted(unknown)}; known: {list(all_names)}")
        super().__init__(in_keys=[in_key], out_keys=[out_key])
        self.names = tuple(names)
        self.register_buffer("index", torch.tensor([all_names.index(n) for n in names]))

    def _apply_transform(self, observation: torch.Tensor) -> torch.Tensor:
        return observation.index_select(-1, self.index)

    def _reset(self, tensordict, tensordict_reset):
        return self._call(tensordict_reset)

    def transform_observation_spec(self, observation_spec):
        for in_key, out_key in zip(self.in_keys, self.out_keys):
            spec = observation_spec[in_key]
            observation_spec[out_key] = Unbounded((*spec.shape[:-1], len(self.names)), dtype=spec.dtype,
                                                  device=spec.device)
        return observation_spec


def deep_observation(with_grids: bool = True, out_key=OBSERVATION, local: tuple[str, ...] | None = None,
                     neighbours: tuple[str, ...] | None = None) -> Compose:
    """Transforms writing ``out_key`` (default ``("aircraft", "observation")``): local +
    neighbours (+ grids); ``local`` / ``neighbours`` name the features to keep (default all)."""
    parts, local_key, neighbours_key = [], LOCAL, NEIGHBOURS
    if local is not None:
        local_key = (GROUP, "local_selected")
        parts.append(SelectFeatures(LOCAL, local_key, local, LOCAL_FEATURES))
    if neighbours is not None:
        neighbours_key = (GROUP, "neighbours_selected")
        parts.append(SelectFeatures(NEIGHBOURS, neighbours_key, neighbours, NEIGHBOUR_FEATURES))
    parts.append(FlattenObservation(-2, -1, in_keys=[neighbours_key], out_keys=[(GROUP, "neighbours_flat")]))
    keys = [local_key, (GROUP, "neighbours_flat")]
    if with_grids:
        parts.append(FlattenObservation(-3, -1, in_keys=[GRID_COUNTS], out_keys=[(GROUP, "grids_flat")]))
        keys.append((GROUP, "grids_flat"))
    parts.append(CatTensors(in_keys=keys, out_key=out_key, del_keys=False, sort=False))
    temporary = [k for k in (*keys, neighbours_key) if k not in (LOCAL, NEIGHBOURS)]
    parts.append(ExcludeTransform(*dict.fromkeys(temporary)))  # the copies; the originals stay
    return Compose(*parts)


def masked_observation_norm(env: EnvBase, steps: int = 200, key=OBSERVATION, seed: int = 0,
                            out_key=None) -> ObservationNorm:
    """An ``ObservationNorm`` of ``key`` (into ``out_key``, default in place) whose mean/std
    come from a random-policy rollout of ``env`` (``steps`` steps), counting only slots that
    hold an aircraft."""
    torch.manual_seed(seed)
    env.set_seed(seed)
    data = env.rollout(steps, break_when_any_done=False)
    x = data.get(key)[data.get(MASK)]
    loc, scale = x.mean(0), x.std(0).clamp_min(1e-6)
    return ObservationNorm(loc=loc, scale=scale, in_keys=[key], out_keys=[out_key or key], standard_normal=True)


class AircraftReturn(RewardSum):
    """``("aircraft", "episode_reward")`` [B, S, 1]: the return so far of the aircraft in each
    slot, from its entry.

    TorchRL's ``RewardSum`` sums per slot, across the slot's successive aircraft. Here a slot's
    sum is kept only while the slot holds an aircraft: a slot is always empty for at least one
    step between two aircraft (the slot map frees a leaver's slot at the next observation), so
    every aircraft starts from zero, and the value at its exit transition is its whole return.
    Scenarios that restart (root ``"_reset"``) start from zero too. ``group``: the env's group
    (``ATCEnv(group=...)``), where the keys are.
    """

    def __init__(self, in_key=None, out_key=None, group: str = GROUP):
        in_key, out_key = in_key or (group, REWARD[-1]), out_key or (group, EPISODE_REWARD[-1])
        super().__init__(in_keys=[in_key], out_keys=[out_key], reset_keys=["_reset"])
        self.mask_key = (group, MASK[-1])

    def _step(self, tensordict: TensorDictBase, next_tensordict: TensorDictBase) -> TensorDictBase:
        (in_key,), (out_key,) = self.in_keys, self.out_keys
        reward = next_tensordict.get(in_key)
        held = tensordict.get(self.mask_key).unsqueeze(-1)  # the slot's aircraft flew this transition
        previous = tensordict.get(out_key, torch.zeros_like(reward))
        next_tensordict.set(out_key, torch.where(held, previous + reward, torch.zeros_like(reward)))
        return next_tensordict


def aircraft_returns(rollout: TensorDictBase, key=None, group: str = GROUP) -> torch.Tensor:
    """[n] the return of every aircraft that left (or was cut off by the horizon) in a rollout
    of an env with :class:`AircraftReturn`: the reward per aircraft is its mean."""
    key = key or (group, EPISODE_REWARD[-1])
    ended = rollout.get(("next", group, DONE[-1])).squeeze(-1) & rollout.get((group, MASK[-1]))
    return rollout.get(("next", *key)).squeeze(-1)[ended]

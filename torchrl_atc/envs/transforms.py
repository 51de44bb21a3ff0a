"""TorchRL transforms that shape ``ATCEnv``'s observations for learned policies.

:func:`deep_observation` appends one flat vector per aircraft, ``("aircraft", "observation")``
= local (7) + nearest neighbours (N×3) + the two 3×3 geohash grids (18), built from TorchRL's
own ``FlattenObservation`` and ``CatTensors`` (the original keys stay, for KBSF and logs).
:func:`masked_observation_norm` is TorchRL's ``ObservationNorm`` with its statistics taken
over real aircraft only: padded slots hold zeros and would drag a plain running mean/std
towards them.
"""

from __future__ import annotations

import torch
from torchrl.envs import CatTensors, Compose, EnvBase, ExcludeTransform, FlattenObservation, ObservationNorm

from torchrl_atc.keys import GRID_COUNTS, GROUP, LOCAL, MASK, NEIGHBOURS, OBSERVATION


def deep_observation(with_grids: bool = True, out_key=OBSERVATION) -> Compose:
    """Transforms writing ``out_key`` (default ``("aircraft", "observation")``): local +
    neighbours (+ grids)."""
    parts = [FlattenObservation(-2, -1, in_keys=[NEIGHBOURS], out_keys=[(GROUP, "neighbours_flat")])]
    keys = [LOCAL, (GROUP, "neighbours_flat")]
    if with_grids:
        parts.append(FlattenObservation(-3, -1, in_keys=[GRID_COUNTS], out_keys=[(GROUP, "grids_flat")]))
        keys.append((GROUP, "grids_flat"))
    parts.append(CatTensors(in_keys=keys, out_key=out_key, del_keys=False, sort=False))
    parts.append(ExcludeTransform(*keys[1:]))  # the flattened copies; the originals stay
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

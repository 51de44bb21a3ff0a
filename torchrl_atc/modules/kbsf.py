"""The KBSF policy (Barreto, Precup & Pineau's kernel-based stochastic factorization) as a
TensorDictModule: π(s) = argmax_a Σ_i κ̄(s, s̄_i) Q*(s̄_i, a), the paper's Eq. (3).

Its whole state lives in buffers (representative states s̄, Q*, the kernel width τ̄, the
feature mean μ and scale σ), so its ``state_dict()`` is all a file needs
(``torchrl_atc.training.checkpoint.save``) and :meth:`KBSFPolicy.load` reads it back with
``torch.load(weights_only=True)``. Fitting is in
:mod:`torchrl_atc.objectives.kbsf`.

Features (:data:`KBSF_FEATURES`): a compact agent-centric state, read from the aircraft's local
view (``("aircraft", "local")``) and its nearest neighbours (``("aircraft", "neighbours")``):
how late it is, how far its speed is from the schedule's, how far it still has to go, and
its most threatening neighbour: how close and how soon they would pass, and how much closer
or farther a speed step either way would make them pass. A kernel over the raw local +
neighbour vector (19 or more standardised dimensions, latitude weighing as much as the
nearest intruder's distance) averages over exactly the dimensions that decide the action,
and at the widths where its estimates are not noise it is one constant action.
"""

from __future__ import annotations

from pathlib import Path

import torch
from tensordict import TensorDictBase
from tensordict.nn import TensorDictModuleBase

from torchrl_atc.keys import ACTION, KEEP, LOCAL, LOCAL_FEATURES, MASK, NEIGHBOUR_FEATURES, NEIGHBOURS

KBSF_FEATURES = (
    "lateness_s",
    "speed_offset_mps",
    "distance_to_go_m",
    "threat_closest_approach_m",  # MISS_CAP_M when no neighbour threatens
    "threat_closest_approach_s",
    "threat_faster_gain_m",  # how much farther apart a speed step faster would make them pass
    "threat_slower_gain_m",  # ...and a step slower
)
"""The KBSF state of an aircraft."""
THREAT_ALTITUDE_M = 609.6
"""Choice: a neighbour within 2000 ft (two flight levels) may threaten: closer than the
1000 ft minimum now, or about to be after a level change."""
THREAT_HORIZON_S = 1200.0
"""Choice: closest approaches within 20 min (five decision steps): the horizon in which a
speed advisory still moves an aircraft a few kilometres."""
MISS_CAP_M = 50_000.0
"""Choice: a miss of more than 50 km (five separation minima) is no threat; misses are
capped there, so that far traffic does not spread the kernel's states."""

_LOCAL = [LOCAL_FEATURES.index(n) for n in KBSF_FEATURES[:3]]
_ALT, _CPA_S, _CPA_M, _FASTER, _SLOWER = (NEIGHBOUR_FEATURES.index(n) for n in (
    "altitude_diff_m", "closest_approach_s", "closest_approach_m", "closest_approach_faster_m",
    "closest_approach_slower_m"))


def kbsf_features(local: torch.Tensor, neighbours: torch.Tensor) -> torch.Tensor:
    """[..., len(KBSF_FEATURES)] the KBSF state of each aircraft, in float64, from its local
    features [..., L] and its neighbours' [..., N, K]. The most threatening neighbour is the
    one that would pass closest among those within :data:`THREAT_ALTITUDE_M` and closing
    within :data:`THREAT_HORIZON_S`."""
    local, neighbours = local.double(), neighbours.double()
    cpa_s = neighbours[..., _CPA_S]
    threat = (neighbours[..., _ALT].abs() < THREAT_ALTITUDE_M) & (cpa_s > 0) & (cpa_s <= THREAT_HORIZON_S)
    miss = torch.where(threat, neighbours[..., _CPA_M].clamp(max=MISS_CAP_M), torch.full_like(cpa_s, MISS_CAP_M))
    closest = miss.argmin(dim=-1, keepdim=True)
    found = threat.gather(-1, closest).squeeze(-1)

    def of_threat(column: int, capped: bool = False) -> torch.Tensor:
        value = neighbours[..., column]
        value = value.clamp(max=MISS_CAP_M) if capped else value
        return value.gather(-1, closest).squeeze(-1)

    threat_miss = miss.gather(-1, closest).squeeze(-1)
    zero = torch.zeros_like(threat_miss)
    return torch.stack((
        *(local[..., i] for i in _LOCAL),
        threat_miss,
        torch.where(found, of_threat(_CPA_S), zero),
        torch.where(found, of_threat(_FASTER, capped=True) - threat_miss, zero),
        torch.where(found, of_threat(_SLOWER, capped=True) - threat_miss, zero),
    ), dim=-1)


def raw_features(local: torch.Tensor, neighbours: torch.Tensor) -> torch.Tensor:
    """[..., L + N·K] the aircraft's whole local view and its neighbours' features, flattened,
    in float64: the state the paper's KBSF worked on (for the ablation against
    :func:`kbsf_features`)."""
    return torch.cat((local, neighbours.flatten(-2)), dim=-1).to(torch.float64)


FEATURE_SETS = {"compact": kbsf_features, "raw": raw_features}
"""The states KBSF can work on, by name."""


def normalised_kernel(x: torch.Tensor, centres: torch.Tensor, width: float) -> torch.Tensor:
    """Rows of κ̄(x, c_j) = φ(‖x − c_j‖/τ) / Σ_k φ(‖x − c_k‖/τ) with φ(z) = exp(−z²).

    Computed as a softmax of −d²/τ², so that even tiny widths stay finite (they tend to
    the nearest centre) and huge ones tend to the uniform average.
    """
    d2 = torch.cdist(x, centres).square()
    return torch.softmax(-d2 / (width * width), dim=-1)


class KBSFPolicy(TensorDictModuleBase):
    """Greedy policy over the kernel-interpolated Q* of the representative states.

    Args:
        states: [m, d] representative states, standardised.
        q: [m, 3] Q* of each representative state and action.
        width: τ̄, the kernel width in standardised units.
        mean, scale: [d] the standardisation of the features.
        features: the name of its state in :data:`FEATURE_SETS`.
        action_key: where the chosen action goes.
    """

    in_keys = [LOCAL, NEIGHBOURS, MASK]
    out_keys = [ACTION]

    def __init__(self, states: torch.Tensor, q: torch.Tensor, width: float, mean: torch.Tensor, scale: torch.Tensor,
                 action_key=ACTION, features: str = "compact"):
        super().__init__()
        self.out_keys = [action_key]  # e.g. ("aircraft", "kbsf_action") inside the ensemble
        self.features = features
        self.register_buffer("feature_set", torch.tensor(list(FEATURE_SETS).index(features)))
        self.register_buffer("states", torch.as_tensor(states, dtype=torch.float64))
        self.register_buffer("q", torch.as_tensor(q, dtype=torch.float64))
        self.register_buffer("width", torch.tensor(float(width), dtype=torch.float64))
        self.register_buffer("mean", torch.as_tensor(mean, dtype=torch.float64))
        self.register_buffer("scale", torch.as_tensor(scale, dtype=torch.float64))

    def q_values(self, features: torch.Tensor) -> torch.Tensor:
        """[..., 3] interpolated Q of raw (unstandardised) KBSF features [..., d]."""
        z = (features - self.mean) / self.scale
        flat = z.reshape(-1, z.shape[-1])
        q = normalised_kernel(flat, self.states, float(self.width)) @ self.q
        return q.reshape(*z.shape[:-1], self.q.shape[-1])

    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        mask = tensordict.get(MASK)
        features = FEATURE_SETS[self.features](tensordict.get(LOCAL), tensordict.get(NEIGHBOURS))
        action = torch.full(mask.shape, KEEP, dtype=torch.int64, device=mask.device)
        if mask.any():  # only airborne aircraft: padded slots would cost kernel rows for nothing
            action[mask] = self.q_values(features[mask]).argmax(dim=-1)
        return tensordict.set(self.out_keys[0], action)

    @classmethod
    def load(cls, path: str | Path, action_key=ACTION) -> "KBSFPolicy":
        """A policy from a file holding its ``state_dict()`` (loaded with ``weights_only=True``)."""
        state = torch.load(path, weights_only=True)
        features = list(FEATURE_SETS)[int(state.get("feature_set", 0))]
        policy = cls(state["states"], state["q"], float(state["width"]), state["mean"], state["scale"], action_key,
                     features)
        policy.load_state_dict(state)
        return policy

"""The KBSF policy (Barreto, Precup & Pineau's kernel-based stochastic factorization) as a
TensorDictModule: π(s) = argmax_a Σ_i κ̄(s, s̄_i) Q*(s̄_i, a), the paper's Eq. (3).

It works on any TorchRL environment with a discrete action and a state vector (its keys are
arguments); its defaults are ``ATCEnv``'s. Its whole state lives in buffers (representative states s̄, Q*, the kernel width τ̄, the
feature mean μ and scale σ), so its ``state_dict()`` is all a file needs
(``torchrl_atc.training.checkpoint.save``) and :meth:`KBSFPolicy.load` reads it back with
``torch.load(weights_only=True)``. Fitting is in
:mod:`torchrl_atc.objectives.kbsf`.

Features (:data:`KBSF_FEATURES`): a compact agent-centric state, read from the aircraft's local
view (``("aircraft", "local")``): how late it is, how far its speed is from the schedule's,
how far it still has to go, and its predicted closest pass to anyone (along the flight
plans, :mod:`torchrl_atc.sim.prediction`): how close, how soon, and how much closer or
farther a speed step either way would make it. A kernel over the raw local +
neighbour vector (19 or more standardised dimensions, latitude weighing as much as the
nearest intruder's distance) averages over exactly the dimensions that decide the action,
and at the widths where its estimates are not noise it is one constant action.
"""

from __future__ import annotations

from pathlib import Path

import torch
from tensordict import TensorDictBase
from tensordict.nn import TensorDictModuleBase

from torchrl_atc.keys import (ACTION, KEEP, LOCAL, LOCAL_FEATURES, MASK, NEIGHBOUR_FEATURES, NEIGHBOURS,
                              PAPER_LOCAL_FEATURES, PAPER_NEIGHBOUR_FEATURES)

KBSF_FEATURES = (
    "lateness_s",
    "speed_offset_mps",
    "distance_to_go_m",
    "predicted_miss_m",  # the closest pass to anyone in the prediction horizon (sim.prediction)
    "predicted_miss_s",
    "faster_gain_m",  # how much farther that pass would be a speed step faster (negative: closer)
    "slower_gain_m",  # ...and a speed step slower
)
"""The KBSF state of an aircraft, from its local features."""

_LOCAL = [LOCAL_FEATURES.index(n) for n in ("lateness_s", "speed_offset_mps", "distance_to_go_m", "predicted_miss_m",
                                            "predicted_miss_s", "predicted_miss_faster_m", "predicted_miss_slower_m")]


def kbsf_features(local: torch.Tensor, neighbours: torch.Tensor) -> torch.Tensor:
    """[..., len(KBSF_FEATURES)] the KBSF state of each aircraft, in float64, from its local
    features [..., L] (the neighbours' [..., N, K] are not needed: the predicted closest pass
    already summarises who threatens it, along the flight plans)."""
    lateness, offset, to_go, miss, when, faster, slower = local.double()[..., _LOCAL].unbind(-1)
    return torch.stack((lateness, offset, to_go, miss, when, faster - miss, slower - miss), dim=-1)


_PAPER_LOCAL = [LOCAL_FEATURES.index(n) for n in PAPER_LOCAL_FEATURES]
_PAPER_NEIGHBOUR = [NEIGHBOUR_FEATURES.index(n) for n in PAPER_NEIGHBOUR_FEATURES]


def raw_features(local: torch.Tensor, neighbours: torch.Tensor) -> torch.Tensor:
    """[..., 7 + N·3] the state the paper's KBSF worked on, in float64: the aircraft's local
    view and its neighbours' features as the paper has them (``keys.PAPER_*_FEATURES``),
    flattened (for the ablation against :func:`kbsf_features`)."""
    return torch.cat((local[..., _PAPER_LOCAL], neighbours[..., _PAPER_NEIGHBOUR].flatten(-2)), dim=-1).double()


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

    On ``ATCEnv`` it computes its state from the aircraft's features (``features``) and acts
    only for airborne aircraft (``mask_key``). On any other TorchRL environment with a discrete
    action, give ``state_key`` (a [..., d] vector it reads as it is) and ``mask_key=None``
    (``examples/kbsf_cartpole.py``); it writes the action's index, so build such an env
    with its action as an index (e.g. ``GymEnv(..., categorical_action_encoding=True)``).

    Args:
        states: [m, d] representative states, standardised.
        q: [m, A] Q* of each representative state and action.
        width: τ̄, the kernel width in standardised units.
        mean, scale: [d] the standardisation of the states.
        action_key: where the chosen action goes.
        features: ATCEnv: the name of its state in :data:`FEATURE_SETS` (ignored with ``state_key``).
        state_key: any env: the key of the state vector; ``None``: the ATC features.
        mask_key: the key of a boolean [...] mask of the agents that act (the others get
            ``keys.KEEP``); ``None``: every entry acts.
    """

    def __init__(self, states: torch.Tensor, q: torch.Tensor, width: float, mean: torch.Tensor, scale: torch.Tensor,
                 action_key=ACTION, features: str = "compact", state_key=None, mask_key=MASK):
        super().__init__()
        self.features, self.state_key, self.mask_key = features, state_key, mask_key
        self.in_keys = ([LOCAL, NEIGHBOURS] if state_key is None else [state_key]) + ([mask_key] if mask_key else [])
        self.out_keys = [action_key]  # e.g. ("aircraft", "kbsf_action") inside the ensemble
        self.register_buffer("feature_set", torch.tensor(list(FEATURE_SETS).index(features)))
        self.register_buffer("states", torch.as_tensor(states, dtype=torch.float64))
        self.register_buffer("q", torch.as_tensor(q, dtype=torch.float64))
        self.register_buffer("width", torch.tensor(float(width), dtype=torch.float64))
        self.register_buffer("mean", torch.as_tensor(mean, dtype=torch.float64))
        self.register_buffer("scale", torch.as_tensor(scale, dtype=torch.float64))

    def q_values(self, features: torch.Tensor) -> torch.Tensor:
        """[..., A] interpolated Q of raw (unstandardised) states [..., d]."""
        z = (features - self.mean) / self.scale
        flat = z.reshape(-1, z.shape[-1])
        q = normalised_kernel(flat, self.states, float(self.width)) @ self.q
        return q.reshape(*z.shape[:-1], self.q.shape[-1])

    def state(self, tensordict: TensorDictBase) -> torch.Tensor:
        """[..., d] the state the policy reads, in float64."""
        if self.state_key is not None:
            return tensordict.get(self.state_key).double()
        return FEATURE_SETS[self.features](tensordict.get(LOCAL), tensordict.get(NEIGHBOURS))

    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        features = self.state(tensordict)
        if self.mask_key is None:
            return tensordict.set(self.out_keys[0], self.q_values(features).argmax(dim=-1))
        mask = tensordict.get(self.mask_key)
        action = torch.full(mask.shape, KEEP, dtype=torch.int64, device=mask.device)
        if mask.any():  # only airborne aircraft: padded slots would cost kernel rows for nothing
            action[mask] = self.q_values(features[mask]).argmax(dim=-1)
        return tensordict.set(self.out_keys[0], action)

    @classmethod
    def load(cls, path: str | Path, action_key=ACTION, state_key=None, mask_key=MASK) -> "KBSFPolicy":
        """A policy from a file holding its ``state_dict()`` (loaded with ``weights_only=True``);
        the keys as in the constructor (the file holds tensors only)."""
        state = torch.load(path, weights_only=True)
        features = list(FEATURE_SETS)[int(state.get("feature_set", 0))]
        policy = cls(state["states"], state["q"], float(state["width"]), state["mean"], state["scale"], action_key,
                     features, state_key, mask_key)
        policy.load_state_dict(state)
        return policy

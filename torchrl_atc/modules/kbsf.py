"""The KBSF policy (Barreto, Precup & Pineau's kernel-based stochastic factorization) as a
TensorDictModule: π(s) = argmax_a Σ_i κ̄(s, s̄_i) Q*(s̄_i, a), the paper's Eq. (3).

Its whole state lives in buffers (representative states s̄, Q*, the kernel width τ̄, the
feature mean μ and scale σ), so its ``state_dict()`` is all a file needs
(``torchrl_atc.training.checkpoint.save``) and :meth:`KBSFPolicy.load` reads it back with
``torch.load(weights_only=True)``. Fitting is in
:mod:`torchrl_atc.objectives.kbsf`.

Features: the local view of the aircraft (``("aircraft", "local")``) and its nearest
neighbours (``("aircraft", "neighbours")``, flattened), the paper's "KBSF features".
"""

from __future__ import annotations

from pathlib import Path

import torch
from tensordict import TensorDictBase
from tensordict.nn import TensorDictModuleBase

from torchrl_atc.keys import ACTION, KEEP, LOCAL, MASK, NEIGHBOURS


def kbsf_features(local: torch.Tensor, neighbours: torch.Tensor) -> torch.Tensor:
    """[..., L + N·K] the KBSF state of each aircraft (local features, then the neighbours'
    flattened), in float64."""
    return torch.cat((local, neighbours.flatten(-2)), dim=-1).to(torch.float64)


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
        action_key: where the chosen action goes.
    """

    in_keys = [LOCAL, NEIGHBOURS, MASK]
    out_keys = [ACTION]

    def __init__(self, states: torch.Tensor, q: torch.Tensor, width: float, mean: torch.Tensor, scale: torch.Tensor,
                 action_key=ACTION):
        super().__init__()
        self.out_keys = [action_key]  # e.g. ("aircraft", "kbsf_action") inside the ensemble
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
        features = kbsf_features(tensordict.get(LOCAL), tensordict.get(NEIGHBOURS))
        action = torch.full(mask.shape, KEEP, dtype=torch.int64, device=mask.device)
        if mask.any():  # only airborne aircraft: padded slots would cost kernel rows for nothing
            action[mask] = self.q_values(features[mask]).argmax(dim=-1)
        return tensordict.set(self.out_keys[0], action)

    @classmethod
    def load(cls, path: str | Path, action_key=ACTION) -> "KBSFPolicy":
        """A policy from a file holding its ``state_dict()`` (loaded with ``weights_only=True``)."""
        state = torch.load(path, weights_only=True)
        policy = cls(state["states"], state["q"], float(state["width"]), state["mean"], state["scale"], action_key)
        policy.load_state_dict(state)
        return policy

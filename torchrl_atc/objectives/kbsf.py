"""Fitting KBSF (the paper's Algorithm 1) from sampled transitions.

From n transitions (s, a, r, s') and m representative states s̄ (k-means on the
standardised states, scikit-learn), for each action a with its n_a samples:

    D^a [n_a, m]  d_ki = κ̄_τ̄(s'_k, s̄_i)    normalised over the representatives
    K^a [m, n_a]  k_ik = κ_τ(s̄_i, s_k)      normalised over the samples of action a
    r^a = K^a r,  P^a = K^a D^a            an m-state MDP, solved by policy iteration

Nothing here is specific to air traffic: :class:`Transitions`, :func:`collect_transitions` and
:class:`KBSFModel` take the keys of any TorchRL environment with a discrete action
(``examples/kbsf_cartpole.py``: CartPole through ``GymEnv``); their defaults are ``ATCEnv``'s.

A transition whose aircraft left (terminal) leads nowhere: its row of D^a is zero, so its
value is its reward. Neither n×m matrix is ever built: both products are summed over chunks
of samples, with the normalisation of K^a over all samples done by a streaming log-sum-exp
first pass. The result is the dense one to float32 rounding of the products (only weights
under e^-35 of their row are dropped; ``tests/test_kbsf.py`` checks it). Truncating the kernels to each sample's
nearest representative states was tried and dropped: on the reference day it was slower
than the chunked BLAS products at m = 300 and lost most of the kernel mass at the widths
the grid search picks.
"""

from __future__ import annotations

import time
from dataclasses import dataclass

import numpy as np
import torch
import torch.nn.functional as F
from sklearn.cluster import MiniBatchKMeans
from tensordict import TensorDictBase

from torchrl_atc.keys import ACTION, LOCAL, MASK, N_ACTIONS, NEIGHBOURS, REWARD, TERMINATED
from torchrl_atc.modules.kbsf import FEATURE_SETS, KBSFPolicy

_LOG_CUT = -35.0


@dataclass
class Transitions:
    """Per-agent transitions, float64 tensors: state/next_state [n, d], action [n] (int64),
    reward [n], terminal [n] (bool: the agent's episode ended during the step, so nothing
    follows; on ATCEnv the aircraft left)."""

    state: torch.Tensor
    action: torch.Tensor
    reward: torch.Tensor
    next_state: torch.Tensor
    terminal: torch.Tensor

    def __len__(self) -> int:
        return len(self.action)

    @classmethod
    def from_batch(cls, batch: TensorDictBase, features: str = "compact", *, state_key=None, action_key=ACTION,
                   reward_key=REWARD, terminal_key=TERMINATED, mask_key=MASK) -> "Transitions":
        """The transitions in a batch collected by a TorchRL collector.

        On ``ATCEnv`` (the default keys): those of the airborne aircraft, in the state of
        :data:`~torchrl_atc.modules.kbsf.FEATURE_SETS` ``features``. On any env with a
        discrete action: ``state_key`` names the state vector, ``mask_key=None`` keeps every
        entry, and a one-hot action is read as its index. A truncated step is not terminal:
        its next state is still valued.
        """
        nxt = batch.get("next")
        if state_key is None:
            state = FEATURE_SETS[features]
            s, s_next = state(batch.get(LOCAL), batch.get(NEIGHBOURS)), state(nxt.get(LOCAL), nxt.get(NEIGHBOURS))
        else:
            s, s_next = batch.get(state_key).double(), nxt.get(state_key).double()
        action = batch.get(action_key)
        if action.dim() == s.dim():  # one-hot [..., A]: its index
            action = action.argmax(dim=-1)
        reward, terminal = nxt.get(reward_key).squeeze(-1), nxt.get(terminal_key).squeeze(-1)
        if mask_key is None:
            mask = torch.ones(action.shape, dtype=torch.bool, device=action.device)
        else:
            mask = batch.get(mask_key)
        return cls(state=s[mask], action=action[mask].long(), reward=reward[mask].double(), next_state=s_next[mask],
                   terminal=terminal[mask])

    @classmethod
    def cat(cls, parts: list["Transitions"]) -> "Transitions":
        return cls(*(torch.cat([getattr(p, f) for p in parts]) for f in cls.__dataclass_fields__))


def standardisation(states: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """Feature mean and scale (constant features get scale 1)."""
    mean, std = states.mean(0), states.std(0)
    return mean, torch.where(std > 1e-12, std, torch.ones_like(std))


def representative_states(z: torch.Tensor, m: int, seed: int) -> torch.Tensor:
    """[m, d] k-means centres of standardised states (MiniBatchKMeans: n is in the 10^5s)."""
    kmeans = MiniBatchKMeans(n_clusters=m, random_state=seed, batch_size=max(4096, 4 * m), n_init=1)
    kmeans.fit(z.numpy())
    return torch.from_numpy(kmeans.cluster_centers_).double()


def kernel_mdp(
    z: torch.Tensor,
    action: torch.Tensor,
    reward: torch.Tensor,
    z_next: torch.Tensor,
    terminal: torch.Tensor,
    centres: torch.Tensor,
    width: float,
    next_width: float,
    chunk: int = 1024,
    n_actions: int = N_ACTIONS,
) -> tuple[torch.Tensor, torch.Tensor]:
    """P^a = K^a D^a [A, m, m] and r^a = K^a r [A, m] of the KBSF MDP (standardised
    states; kernel widths τ for K, τ̄ for D).

    Each chunk of c samples adds its [m, c] @ [c, m] product, O(m² n) in all. The kernels
    are computed in float64 (logits, log-sum-exp) and multiplied in float32, twice BLAS's
    float64 speed; chunks are summed in float64. Weights under e^-35 of their row's total
    are dropped (see below). P keeps a relative accuracy of about 1e-6
    (``tests/test_kbsf.py`` checks it against the dense float64 products).
    """
    return _kernel_mdp(z, action, reward, z_next, terminal, centres, width, next_width, chunk, n_actions)


def _sq_dist(a: torch.Tensor, b: torch.Tensor) -> torch.Tensor:
    """[len(a), len(b)] squared distances, in one fused BLAS call (no sqrt, no temporaries)."""
    d2 = torch.addmm((a * a).sum(1)[:, None] + (b * b).sum(1)[None, :], a, b.T, alpha=-2.0)
    return d2.clamp_min_(0.0)


def _kernel_mdp(z, action, reward, z_next, terminal, centres, width, next_width, chunk, n_actions):
    # Chunks are sized to stay in cache and every [m, c] step runs in place: the products
    # are bound by memory bandwidth, not arithmetic.
    m = len(centres)
    P = torch.zeros(n_actions, m, m, dtype=torch.float64)
    R = torch.zeros(n_actions, m, dtype=torch.float64)
    inv_w, inv_nw = 1.0 / (width * width), 1.0 / (next_width * next_width)
    for a in range(n_actions):
        idx = torch.nonzero(action == a).squeeze(-1)
        if len(idx) == 0:
            raise ValueError(f"no sampled transition takes action {a}: collect more (random-policy) samples")
        chunks = torch.split(idx, chunk)
        # pass 1: log of the normaliser of each row of K^a, over every sample of action a
        lse = torch.full((m,), -torch.inf, dtype=torch.float64)
        for c in chunks:
            lse = torch.logaddexp(lse, torch.logsumexp(_sq_dist(centres, z[c]).mul_(-inv_w), dim=1))
        # pass 2: accumulate K^a D^a and K^a r chunk by chunk
        for c in chunks:
            # [m, c], rows sum to 1 over all chunks. Weights below e^-35 of a row's total are
            # set to 0 (at most 1e-10 of a row's mass for 10^5 samples, far below float32
            # rounding): every product in the float32 matmul then stays a normal number;
            # denormals would slow BLAS tenfold (its threads do not flush them to zero).
            k = F.threshold_(_sq_dist(centres, z[c]).mul_(-inv_w).sub_(lse[:, None]), _LOG_CUT, -torch.inf).exp_()
            d = _sq_dist(z_next[c], centres).mul_(-inv_nw)  # [c, m] logits of D, normalised per row
            d = F.threshold_(d.sub_(d.max(dim=1, keepdim=True).values), _LOG_CUT, -torch.inf).exp_()
            d = d.div_(d.sum(dim=1, keepdim=True))
            d[terminal[c]] = 0.0
            P[a] += (k.float() @ d.float()).double()
            R[a] += k @ reward[c]
    return P, R


def policy_iteration(P: torch.Tensor, R: torch.Tensor, gamma: float = 0.99, max_iterations: int = 200):
    """Q* [m, A] of the MDP (P [A, m, m], R [A, m]) and the number of iterations it took.

    Howard's policy iteration: exact evaluation by a linear solve, greedy improvement, until
    the policy no longer changes (finite for a finite MDP; ``max_iterations`` is a guard)."""
    n_actions, m, _ = P.shape
    rows = torch.arange(m)
    policy = R.argmax(dim=0)
    eye = torch.eye(m, dtype=P.dtype)
    for iteration in range(1, max_iterations + 1):
        p_pi, r_pi = P[policy, rows], R[policy, rows]
        value = torch.linalg.solve(eye - gamma * p_pi, r_pi)
        q = (R + gamma * P @ value).T  # [m, A]
        improved = q.argmax(dim=1)
        # keep the current action where it is as good (guards against float ping-pong)
        stay = q[rows, policy] >= q[rows, improved] - 1e-9 * q.abs().max().clamp_min(1.0)
        improved = torch.where(stay, policy, improved)
        if torch.equal(improved, policy):
            return q, iteration
        policy = improved
    raise RuntimeError(f"policy iteration did not converge in {max_iterations} iterations")


@dataclass
class KBSFFit:
    """What :func:`fit_kbsf` returns: the policy and how the fit went."""

    policy: KBSFPolicy
    iterations: int
    kmeans_seconds: float
    kernel_seconds: float
    solve_seconds: float


class KBSFModel:
    """Standardisation and representative states of a sample, kept to fit several widths.

    ``n_actions`` is the size of the discrete action space (ATCEnv's 3 by default); the
    ``policy_keys`` (``state_key``, ``action_key``, ``mask_key``) go to every
    :class:`~torchrl_atc.modules.kbsf.KBSFPolicy` it fits, for an env other than ATCEnv."""

    def __init__(self, transitions: Transitions, n_states: int = 1000, seed: int = 0, features: str = "compact",
                 n_actions: int = N_ACTIONS, **policy_keys):
        self.transitions, self.features, self.n_actions, self.policy_keys = transitions, features, n_actions, policy_keys
        self.mean, self.scale = standardisation(transitions.state)
        self.z = (transitions.state - self.mean) / self.scale
        self.z_next = (transitions.next_state - self.mean) / self.scale
        start = time.perf_counter()
        m = min(n_states, len(transitions))
        self.centres = representative_states(self.z, m, seed)
        self.kmeans_seconds = time.perf_counter() - start

    def fit(self, width: float, next_width: float | None = None, gamma: float = 0.99, chunk: int = 1024) -> KBSFFit:
        """Solve the KBSF MDP with kernel widths τ (``width``) and τ̄ (``next_width``,
        default the same) and return the greedy policy, which interpolates with τ̄."""
        next_width = width if next_width is None else next_width
        t = self.transitions
        start = time.perf_counter()
        P, R = kernel_mdp(self.z, t.action, t.reward, self.z_next, t.terminal, self.centres, width, next_width, chunk,
                          self.n_actions)
        kernel_s = time.perf_counter() - start
        q, iterations = policy_iteration(P, R, gamma)
        solve_s = time.perf_counter() - start - kernel_s
        policy = KBSFPolicy(self.centres, q, next_width, self.mean, self.scale, features=self.features,
                            **self.policy_keys)
        return KBSFFit(policy, iterations, self.kmeans_seconds, kernel_s, solve_s)


def width_grid(low: float = 1e-3, high: float = 1e3, per_decade: int = 1) -> np.ndarray:
    """Log-spaced kernel widths from ``low`` to ``high`` (the paper's 0.001 … 1000)."""
    n = int(round(np.log10(high / low) * per_decade)) + 1
    return np.logspace(np.log10(low), np.log10(high), n)


def collect_transitions(make_env, n: int, seed: int = 0, frames_per_batch: int = 960, progress: bool = False,
                        policy=None, features: str = "compact", **keys) -> Transitions:
    """``n`` per-agent transitions of a behaviour ``policy`` (default: the random policy),
    through a TorchRL ``Collector`` over environments made by ``make_env``: whole batches of
    ``frames_per_batch`` environment steps are collected until there are enough, then ``n`` of
    them are drawn uniformly (seeded), so no part of the day is favoured by where collection
    stopped. The bar counts aircraft transitions, as ``n`` does, not environment steps (a batch
    holds every airborne aircraft of each of its steps: tens of thousands on the ELSA day), up
    to ``n``, with the surplus beside it. ``keys`` go to :meth:`Transitions.from_batch` (an env
    other than ATCEnv: ``state_key``, ``action_key``, ``mask_key=None``...)."""
    from torchrl.collectors import Collector

    from torchrl_atc.progress import progress_bar

    collector = Collector(make_env, policy=policy, frames_per_batch=frames_per_batch, total_frames=-1,
                          auto_register_policy_transforms=False)  # a feed-forward policy: no InitTracker to add
    parts, total = [], 0
    with progress_bar(total=n, desc="aircraft transitions", disable=not progress, unit="tr") as bar:
        for batch in collector:
            part = Transitions.from_batch(batch, features, **keys)
            parts.append(part)
            total += len(part)
            bar.update(min(total, n) - bar.n)
            if total >= n:
                bar.set_postfix_str(f"{total:,} collected, {n:,} drawn from them")
                break
    collector.shutdown()
    samples = Transitions.cat(parts)
    keep = torch.randperm(len(samples), generator=torch.Generator().manual_seed(seed))[:n].sort().values
    return Transitions(*(getattr(samples, f)[keep] for f in Transitions.__dataclass_fields__))

"""KBSF on an environment that is not air traffic: gymnasium's CartPole through TorchRL's GymEnv.

    pip install gymnasium               # or: pip install -e '.[dev]'
    python examples/kbsf_cartpole.py    # about half a minute on one core

KBSF (Barreto, Precup & Pineau's kernel-based stochastic factorization, the paper's Algorithm
1) needs a discrete action and a state vector; nothing in :mod:`torchrl_atc.objectives.kbsf`
or :class:`torchrl_atc.modules.kbsf.KBSFPolicy` is specific to ATCEnv once their keys are
given. Here, as in the ATC recipe (``torchrl-atc train kbsf``): transitions of the random
policy from a TorchRL Collector, representative states by k-means, one kernel MDP per width,
solved by policy iteration, each width scored by flying its greedy policy, the best kept.
The policy is a TensorDictModule: ``env.rollout(500, policy)`` flies it.
"""

from __future__ import annotations

import argparse
import json

import torch
from torchrl.envs import GymEnv

from torchrl_atc.objectives.kbsf import KBSFModel, collect_transitions, width_grid

KEYS = dict(state_key="observation", action_key="action", mask_key=None)
"""Where KBSF reads the state and writes the action on a GymEnv; no padded agents to mask."""
TRANSITION_KEYS = KEYS | dict(reward_key="reward", terminal_key="terminated")
"""...and where a collected batch holds the reward and the end of an episode."""


def make_env(seed: int) -> GymEnv:
    """CartPole-v1 with its action as an index (KBSF's output), seeded."""
    env = GymEnv("CartPole-v1", categorical_action_encoding=True)
    env.set_seed(seed)
    return env


def mean_return(env: GymEnv, policy, episodes: int) -> float:
    """The mean undiscounted return of ``policy`` (``None``: the random policy) over ``episodes``
    episodes of at most 500 steps (CartPole-v1's own limit)."""
    total = 0.0
    for _ in range(episodes):
        rollout = env.rollout(500, policy)
        total += float(rollout["next", "reward"].sum())
    return total / episodes


def main(argv: list[str] | None = None) -> dict:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--samples", type=int, default=20_000, help="random-policy transitions (default: 20000)")
    parser.add_argument("--states", type=int, default=300, help="representative states, by k-means (default: 300)")
    parser.add_argument("--episodes", type=int, default=10, help="episodes that score each width (default: 10)")
    parser.add_argument("--seed", type=int, default=0, help="seed of everything random (default: 0)")
    args = parser.parse_args(argv)

    torch.manual_seed(args.seed)
    transitions = collect_transitions(lambda: make_env(args.seed), args.samples, seed=args.seed, frames_per_batch=1000,
                                      **TRANSITION_KEYS)
    model = KBSFModel(transitions, n_states=args.states, seed=args.seed, n_actions=2, **KEYS)
    env = make_env(args.seed + 1)  # scored on episodes the samples did not come from
    scores = {"random": mean_return(env, None, args.episodes)}
    best = None
    for width in width_grid(0.1, 10.0, per_decade=2):
        fit = model.fit(float(width))
        scores[f"width {width:.3g}"] = score = mean_return(env, fit.policy, args.episodes)
        if best is None or score > best[0]:
            best = (score, float(width), fit.policy)
    env.close()
    print(json.dumps({name: round(value, 1) for name, value in scores.items()}))
    print(f"best width {best[1]:.3g}: mean return {best[0]:.1f} over {args.episodes} episodes (random: "
          f"{scores['random']:.1f}; CartPole-v1 caps an episode at 500)")
    return {"scores": scores, "best_width": best[1], "policy": best[2]}


if __name__ == "__main__":
    main()

"""The PPO-trained methods of the paper: what each brings to the training loop.

A :class:`Method` says what differs between shared PPO ("deep MARL"), DD-MARL and the
ensemble: the observation transforms of its environments, which observation keys get a
masked ``ObservationNorm``, and its networks (:class:`Models`). The loop itself is the
recipe :mod:`torchrl_atc.recipes.ppo`. Defined here, below the recipes, so that collector
worker processes can import what they run, and evaluation can rebuild a trained method from
its checkpoint.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from functools import partial
from pathlib import Path
from typing import Callable

from tensordict.nn import TensorDictModuleBase, TensorDictSequential
from torchrl.envs import Compose, ObservationNorm, RewardScaling, Transform, TransformedEnv
from torchrl.modules import ValueOperator

from torchrl_atc.envs import ATCEnv
from torchrl_atc.envs.transforms import deep_observation, masked_observation_norm
from torchrl_atc.keys import (GROUP, LOCAL, LOCAL_FEATURES, N_ACTIONS, NEIGHBOURS, OBSERVATION, PAPER_LOCAL_FEATURES,
                              PAPER_NEIGHBOUR_FEATURES, REWARD)
from torchrl_atc.modules.ddmarl import IntruderEncoderNet
from torchrl_atc.modules.ensemble import ARBITER_ACTION, DEEP_ACTION, KBSF_ACTION, ChooseAction, Proposals, frozen
from torchrl_atc.modules.kbsf import KBSFPolicy
from torchrl_atc.modules.ppo import KEYS, categorical_actor, mlp, shared_actor, shared_critic
from torchrl_atc.training import checkpoint
from torchrl_atc.training.checkpoint import RunDir

KBSF_OBSERVATION = (GROUP, "kbsf_observation")
ARBITER_OBSERVATION = (GROUP, "arbiter_observation")  # the state and both proposals (modules.ensemble.Proposals)
LOCAL_NORM, NEIGHBOURS_NORM = (GROUP, "local_norm"), (GROUP, "neighbours_norm")


@dataclass
class Models:
    """The networks of a method: ``policy`` acts in the environment (writes
    ("aircraft", "action")); ``actor`` is the part PPO trains, whose sampled choice and log
    probability are under ``action_key``/``log_prob_key`` (the same as the policy's, except
    for an arbitrator); ``critic`` values each aircraft."""

    policy: TensorDictModuleBase
    actor: TensorDictModuleBase
    critic: TensorDictModuleBase
    action_key: tuple = KEYS["action"]
    log_prob_key: tuple = KEYS["sample_log_prob"]
    frozen: dict = field(default_factory=dict)  # sub-policies loaded from checkpoints


@dataclass
class Method:
    """What a PPO-trained method brings to the training loop."""

    name: str
    transforms: Callable[[], list[Transform]]  # observation transforms, before normalisation
    norm_keys: list[tuple]  # (in_key, out_key) of each masked ObservationNorm fitted for it
    make_models: Callable[[TransformedEnv], Models]
    fixed_norms: list = field(default_factory=list)  # ObservationNorms that are not fitted here
    parts: dict = field(default_factory=dict)  # how to build it again (sub-policy files, feature set): in the checkpoint


@dataclass(frozen=True)
class EnvSettings:
    """What every environment of one training run shares."""

    source: str | None = None  # the simulator side's default day when None
    reward: str = "medium"
    backend: str = "spawn"
    url: str | None = None  # the server of backend "connect"


def make_env(settings: EnvSettings, method: Method, split: str, n: int, seed: int, norms=(), scenarios=None,
             reward_scale: float | None = None, **observe) -> TransformedEnv:
    """An ``ATCEnv`` of ``n`` scenarios with the method's observation transforms and
    normalisation; ``reward_scale`` scales the reward for the critic (training only);
    ``observe``: what else the env observes (``plan_horizon=H``, ``plan_base=...`` for the
    arbitrator's teacher)."""
    env = TransformedEnv(
        ATCEnv(settings.source, split=split, scenarios=scenarios, num_scenarios=n, reward=settings.reward,
               backend=settings.backend, url=settings.url, seed=seed, timeout_s=600.0, **observe),
        Compose(*method.transforms(), *[t.clone() for t in method.fixed_norms], *[t.clone() for t in norms]),
    )
    if reward_scale is not None:
        env.append_transform(RewardScaling(loc=0.0, scale=reward_scale, in_keys=[REWARD]))
    return env


def fit_norms(settings: EnvSettings, method: Method, n: int, seed: int, steps: int = 100) -> list[ObservationNorm]:
    """The method's observation norms, fitted on random-policy rollouts of ``n`` training
    scenarios (statistics over real aircraft only)."""
    norms = []
    for key, out_key in method.norm_keys:
        probe = make_env(settings, method, "train", n, seed, norms)
        norms.append(masked_observation_norm(probe, steps=steps, key=key, seed=seed, out_key=out_key))
        probe.close()
    return norms


def load_trained(settings: EnvSettings, method: Method, run: RunDir, split: str, scenarios: list[int], seed: int = 0):
    """(env, policy) of a method trained into ``run``: its observation norms and trained
    actor restored from the checkpoint, frozen parts reloaded (``method`` built on the parts
    the run recorded, :func:`parts_of`)."""
    state = checkpoint.load(run.checkpoint)
    norms = checkpoint.norms_from_state(state["norms"], method.norm_keys)
    env = make_env(settings, method, split, len(scenarios), seed, norms, scenarios=scenarios)
    models = method.make_models(env)
    models.actor.load_state_dict(state["actor"])
    return env, models.policy


# --------------------------------------------------------------- deep MARL
def _deep_transforms(local=None, neighbours=None):
    """Every feature: the env's own flat observation already is that; a subset: selected here."""
    return [] if local is None and neighbours is None else [deep_observation(local=local, neighbours=neighbours)]


def _deep_models(env) -> Models:
    dim = env.observation_spec[OBSERVATION].shape[-1]
    actor = shared_actor(dim)
    return Models(policy=actor, actor=actor, critic=shared_critic(dim))


def deep_marl(local: tuple[str, ...] | None = None, neighbours: tuple[str, ...] | None = None) -> Method:
    """Shared PPO over local features, neighbours and the two geohash grids (``local`` /
    ``neighbours``: the features to keep, by name; default all)."""
    return Method("ppo", partial(_deep_transforms, local, neighbours), [(OBSERVATION, OBSERVATION)], _deep_models)


# ----------------------------------------------------------------- DD-MARL
def _no_transforms():
    return []


def _ddmarl_models(env) -> Models:
    own = env.observation_spec[LOCAL_NORM].shape[-1]
    intruder = env.observation_spec[NEIGHBOURS_NORM].shape[-1]
    keys = [LOCAL_NORM, NEIGHBOURS_NORM]
    actor = categorical_actor(IntruderEncoderNet(own, intruder, N_ACTIONS), in_keys=keys)
    critic = ValueOperator(IntruderEncoderNet(own, intruder, 1), in_keys=keys, out_keys=[KEYS["value"]])
    return Models(policy=actor, actor=actor, critic=critic)


def ddmarl() -> Method:
    """Brittain & Wei's shared PPO over the ownship and its nearest intruders (normalised
    copies of the raw features, which stay for logs and evaluation)."""
    return Method("ddmarl", _no_transforms, [(LOCAL, LOCAL_NORM), (NEIGHBOURS, NEIGHBOURS_NORM)], _ddmarl_models)


# ---------------------------------------------------------------- ensemble
def _ensemble_transforms():
    return [deep_observation(with_grids=False, out_key=KBSF_OBSERVATION)]  # beside the env's full observation


def _ensemble_models(kbsf_path: str, deep_checkpoint: str, env) -> Models:
    kbsf = frozen(KBSFPolicy.load(kbsf_path, action_key=KBSF_ACTION))
    dim = env.observation_spec[OBSERVATION].shape[-1]
    deep = categorical_actor(mlp(dim, N_ACTIONS), action_key=DEEP_ACTION, log_prob_key=(GROUP, "deep_log_prob"))
    deep.load_state_dict(checkpoint.load(deep_checkpoint)["actor"])
    frozen(deep)
    kbsf_dim = env.observation_spec[KBSF_OBSERVATION].shape[-1]
    arbiter = categorical_actor(mlp(kbsf_dim + 2 * N_ACTIONS, 2), in_keys=[ARBITER_OBSERVATION],
                                action_key=ARBITER_ACTION, log_prob_key=(GROUP, "arbiter_log_prob"))
    critic = ValueOperator(mlp(kbsf_dim, 1), in_keys=[KBSF_OBSERVATION], out_keys=[KEYS["value"]])
    return Models(policy=ensemble_policy(kbsf, deep, arbiter), actor=arbiter, critic=critic, action_key=ARBITER_ACTION,
                  log_prob_key=(GROUP, "arbiter_log_prob"), frozen={"kbsf": kbsf, "deep": deep})


def ensemble_policy(kbsf: TensorDictModuleBase, deep: TensorDictModuleBase,
                    arbiter: TensorDictModuleBase) -> TensorDictSequential:
    """The ensemble's policy: both sub-policies' proposals, the arbitrator's input (the KBSF
    state and both proposals), its choice (``arbiter``: the trained one, or a teacher), and
    the chosen action in ("aircraft", "action")."""
    return TensorDictSequential(kbsf, deep, Proposals(KBSF_OBSERVATION, ARBITER_OBSERVATION), arbiter, ChooseAction())


def ensemble(kbsf_policy: str | Path, deep_checkpoint: str | Path) -> Method:
    """The arbitrator over the KBSF features choosing between two frozen policies: KBSF's
    (``kbsf_policy``, a ``kbsf.pt``) and deep MARL's (``deep_checkpoint``), whose
    observation norm comes with it."""
    deep_norm = checkpoint.norms_from_state(checkpoint.load(deep_checkpoint)["norms"], deep_marl().norm_keys)
    return Method("ensemble", _ensemble_transforms, [(KBSF_OBSERVATION, KBSF_OBSERVATION)],
                  partial(_ensemble_models, str(kbsf_policy), str(deep_checkpoint)), fixed_norms=deep_norm,
                  parts={"kbsf_policy": str(kbsf_policy), "deep_checkpoint": str(deep_checkpoint)})


PPO_METHODS = ("ppo", "ddmarl", "ensemble")
"""The methods trained by the PPO recipe (``torchrl-atc train ppo|ddmarl|ensemble``)."""
FEATURE_SETS = {
    "all": (None, None),
    "straight": (tuple(n for n in LOCAL_FEATURES if not n.startswith("predicted_")), None),
    "paper": (PAPER_LOCAL_FEATURES, PAPER_NEIGHBOUR_FEATURES),
}
"""Deep MARL's observation (local, neighbour feature names; None for all of them), for the
ablations that measure what the features add: ``paper`` is the paper's state; ``straight``
adds the speed offset and the neighbours' relative positions and straight-line closest
approaches; ``all`` adds the closest pass predicted along the flight plans."""


def parts_of(run: RunDir) -> dict:
    """What a trained run was built with (:func:`build`'s keywords: the ensemble's sub-policy
    files, deep MARL's feature set)."""
    return checkpoint.load(run.checkpoint).get("parts", {}) if run.checkpoint.is_file() else {}


def build(name: str, runs: str | Path, preset: str, kbsf_policy: str | Path | None = None,
          deep_checkpoint: str | Path | None = None, features: str = "all") -> Method:
    """The method ``name``; the ensemble's sub-policies default to the KBSF and deep MARL
    runs of the same preset under ``runs``; ``features`` names deep MARL's
    :data:`FEATURE_SETS`."""
    if name == "ppo":
        method = deep_marl(*FEATURE_SETS[features])
        method.parts["features"] = features
        return method
    if name == "ddmarl":
        return ddmarl()
    if name == "ensemble":
        kbsf_policy = Path(kbsf_policy or RunDir(runs, "kbsf", preset).policy)
        deep_checkpoint = Path(deep_checkpoint or RunDir(runs, "ppo", preset).checkpoint)
        checkpoint.require_runs([(kbsf_policy, "kbsf", preset), (deep_checkpoint, "ppo", preset)])
        return ensemble(kbsf_policy, deep_checkpoint)
    raise ValueError(f"unknown PPO-trained method {name!r}; choose from {', '.join(PPO_METHODS)}")

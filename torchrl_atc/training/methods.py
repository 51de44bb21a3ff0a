"""The PPO-trained methods of the paper, as :class:`~torchrl_atc.training.ppo.Method`s.

Defined here, in the package, so that collector worker processes can import them.
"""

from __future__ import annotations

from functools import partial

import torch
from tensordict.nn import TensorDictSequential
from torchrl.envs import ObservationNorm
from torchrl.modules import ValueOperator

from torchrl_atc.envs.transforms import OBSERVATION, deep_observation
from torchrl_atc.modules.ddmarl import IntruderEncoderNet
from torchrl_atc.modules.ensemble import ARBITER_ACTION, DEEP_ACTION, KBSF_ACTION, ChooseAction, frozen
from torchrl_atc.modules.kbsf import KBSFPolicy
from torchrl_atc.modules.ppo import KEYS, categorical_actor, mlp, shared_actor, shared_critic
from torchrl_atc.training.ppo import Method, Models

A = "aircraft"
LOCAL, NEIGHBOURS = (A, "local"), (A, "neighbours")
KBSF_OBSERVATION = (A, "kbsf_observation")


def _deep_transforms():
    return [deep_observation()]


def _deep_models(env) -> Models:
    dim = env.observation_spec[OBSERVATION].shape[-1]
    actor = shared_actor(dim)
    return Models(policy=actor, actor=actor, critic=shared_critic(dim))


def deep_marl() -> Method:
    """Shared PPO over local features, neighbours and the two geohash grids."""
    return Method("ppo", _deep_transforms, [OBSERVATION], _deep_models)


def _no_transforms():
    return []


LOCAL_NORM, NEIGHBOURS_NORM = (A, "local_norm"), (A, "neighbours_norm")


def _ddmarl_models(env) -> Models:
    own = env.observation_spec[LOCAL_NORM].shape[-1]
    intruder = env.observation_spec[NEIGHBOURS_NORM].shape[-1]
    keys = [LOCAL_NORM, NEIGHBOURS_NORM]
    actor = categorical_actor(IntruderEncoderNet(own, intruder, 3), in_keys=keys)
    critic = ValueOperator(IntruderEncoderNet(own, intruder, 1), in_keys=keys, out_keys=[KEYS["value"]])
    return Models(policy=actor, actor=actor, critic=critic)


def ddmarl() -> Method:
    """Brittain & Wei's shared PPO over the ownship and its nearest intruders (normalised
    copies of the raw features, which stay for logs and evaluation)."""
    return Method("ddmarl", _no_transforms, [LOCAL, NEIGHBOURS], _ddmarl_models,
                  norm_out_keys=[LOCAL_NORM, NEIGHBOURS_NORM])


def _ensemble_transforms():
    return [deep_observation(), deep_observation(with_grids=False, out_key=KBSF_OBSERVATION)]


def _ensemble_models(kbsf_path: str, ppo_checkpoint: str, env) -> Models:
    kbsf = frozen(KBSFPolicy.load(kbsf_path, action_key=KBSF_ACTION))
    state = torch.load(ppo_checkpoint, weights_only=True)
    dim = env.observation_spec[OBSERVATION].shape[-1]
    deep = categorical_actor(mlp(dim, 3), action_key=DEEP_ACTION, log_prob_key=(A, "deep_log_prob"))
    deep.load_state_dict(state["actor"])
    frozen(deep)
    kbsf_dim = env.observation_spec[KBSF_OBSERVATION].shape[-1]
    arbiter = categorical_actor(mlp(kbsf_dim, 2), in_keys=[KBSF_OBSERVATION], action_key=ARBITER_ACTION,
                                log_prob_key=(A, "arbiter_log_prob"))
    critic = ValueOperator(mlp(kbsf_dim, 1), in_keys=[KBSF_OBSERVATION], out_keys=[KEYS["value"]])
    policy = TensorDictSequential(arbiter, kbsf, deep, ChooseAction())
    return Models(policy=policy, actor=arbiter, critic=critic, action_key=ARBITER_ACTION,
                  log_prob_key=(A, "arbiter_log_prob"), frozen={"kbsf": kbsf, "deep": deep})


def ensemble(kbsf_path: str, ppo_checkpoint: str) -> Method:
    """The arbitrator over the KBSF features choosing between the two frozen policies."""
    state = torch.load(ppo_checkpoint, weights_only=True)
    loc, scale = state["norms"][0]
    deep_norm = ObservationNorm(loc=loc, scale=scale, in_keys=[OBSERVATION], standard_normal=True)
    return Method("ensemble", _ensemble_transforms, [KBSF_OBSERVATION],
                  partial(_ensemble_models, str(kbsf_path), str(ppo_checkpoint)), fixed_norms=[deep_norm])

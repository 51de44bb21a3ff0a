"""The air traffic simulator (numpy only): a batch of scenarios of one day, stepped together."""

from torchrl_atc.sim.config import KEEP, REWARD_PRESETS, REWARD_TERMS, SLOW_DOWN, SPEED_UP, RewardWeights, SimConfig
from torchrl_atc.sim.observations import LOCAL_FEATURES, NEIGHBOUR_FEATURES, Observation
from torchrl_atc.sim.simulator import ACTIVE, LEFT, WAITING, Simulator, StepResult, Transition

__all__ = [
    "ACTIVE",
    "KEEP",
    "LEFT",
    "LOCAL_FEATURES",
    "NEIGHBOUR_FEATURES",
    "REWARD_PRESETS",
    "REWARD_TERMS",
    "SLOW_DOWN",
    "SPEED_UP",
    "WAITING",
    "Observation",
    "RewardWeights",
    "SimConfig",
    "Simulator",
    "StepResult",
    "Transition",
]

"""The air traffic simulator (numpy, and numba for the conflict probe; no torch): a batch of scenarios of one day, stepped together."""

from torchrl_atc.sim.config import REWARD_PRESETS, RewardWeights, SimConfig
from torchrl_atc.sim.observations import Observation
from torchrl_atc.sim.simulator import ACTIVE, LEFT, WAITING, Simulator, StepResult, Transition

__all__ = [
    "ACTIVE",
    "LEFT",
    "REWARD_PRESETS",
    "WAITING",
    "Observation",
    "RewardWeights",
    "SimConfig",
    "Simulator",
    "StepResult",
    "Transition",
]

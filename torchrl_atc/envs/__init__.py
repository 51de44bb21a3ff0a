"""TorchRL environments over the air traffic simulator."""

from torchrl_atc.envs.atc_env import ATCEnv

__all__ = ["ATCEnv"]

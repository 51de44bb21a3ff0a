"""torchrl-atc: multi-agent reinforcement learning for en-route air traffic control on TorchRL."""

__version__ = "0.1.0"

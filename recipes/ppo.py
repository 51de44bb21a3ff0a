"""Shared PPO ("Deep MARL" in the paper) on a real day, trained with TorchRL's parts.

    python recipes/ppo.py --quick                  # about a minute, for smoke tests
    python recipes/ppo.py --frames 200000 --workers 2 --reward low
    python recipes/ppo.py --resume                 # go on from logs/ppo/<reward>/checkpoint.pt

One policy and one critic shared by every aircraft (2×256, tanh) over the local features,
the nearest neighbours and the two geohash grids, normalised by TorchRL's ObservationNorm
with statistics over real aircraft. Every option is a field of
:class:`torchrl_atc.training.ppo.PPOConfig`; the loop is :func:`torchrl_atc.training.ppo.train`.
Outputs in logs/ppo/<reward>/: checkpoint.pt, TorchRL CSV logs, summary.json.
"""

import sys

from torchrl_atc.training.methods import deep_marl
from torchrl_atc.training.ppo import QUICK, parse_config, train  # noqa: F401 (QUICK: the --quick budget)


def main(argv=None) -> dict:
    cfg, resume = parse_config(argv, default_out="logs/ppo")
    return train(cfg, deep_marl(), resume)


if __name__ == "__main__":
    main(sys.argv[1:])

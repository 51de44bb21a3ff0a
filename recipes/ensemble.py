"""The deep ensemble (the paper's Algorithm 2): a PPO arbitrator between KBSF and deep MARL.

    python recipes/kbsf.py && python recipes/ppo.py      # the two frozen sub-policies first
    python recipes/ensemble.py                           # then the arbitrator
    python recipes/ensemble.py --quick --kbsf logs/kbsf/medium/kbsf.pt --deep logs/ppo/medium/checkpoint.pt

The arbitrator sees the KBSF features and chooses, per aircraft and step, which frozen
sub-policy acts; only its choice enters the PPO ratio. Same loop and options as
recipes/ppo.py, plus where the sub-policies are. Outputs in logs/ensemble/<reward>/.
"""

import argparse
import sys

from torchrl_atc.training.methods import ensemble
from torchrl_atc.training.ppo import QUICK, parse_config, train  # noqa: F401


def main(argv=None) -> dict:
    p = argparse.ArgumentParser(add_help=False)
    p.add_argument("--kbsf", default=None, help="KBSF policy (default logs/kbsf/<reward>/kbsf.pt)")
    p.add_argument("--deep", default=None, help="deep MARL checkpoint (default logs/ppo/<reward>/checkpoint.pt)")
    known, rest = p.parse_known_args(argv)
    cfg, resume = parse_config(rest, default_out="logs/ensemble")
    kbsf = known.kbsf or f"logs/kbsf/{cfg.reward}/kbsf.pt"
    deep = known.deep or f"logs/ppo/{cfg.reward}/checkpoint.pt"
    return train(cfg, ensemble(kbsf, deep), resume)


if __name__ == "__main__":
    main(sys.argv[1:])

"""DD-MARL (Brittain & Wei 2019), the paper's third benchmark, on a real day.

    python recipes/ddmarl.py --quick
    python recipes/ddmarl.py --reward conflict_only      # their own, conflict-only reward

One PPO policy shared by every aircraft over its own state and its nearest intruders, through
an intruder encoder feeding two layers of 256 (``torchrl_atc/modules/ddmarl.py`` says which
parts follow their paper and which are adapted). Same loop and options as recipes/ppo.py.
Outputs in logs/ddmarl/<reward>/.
"""

import sys

from torchrl_atc.training.methods import ddmarl
from torchrl_atc.training.ppo import QUICK, parse_config, train  # noqa: F401


def main(argv=None) -> dict:
    cfg, resume = parse_config(argv, default_out="logs/ddmarl")
    return train(cfg, ddmarl(), resume)


if __name__ == "__main__":
    main(sys.argv[1:])

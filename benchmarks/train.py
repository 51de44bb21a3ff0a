"""PPO training throughput: ``python benchmarks/train.py`` prints JSON.

The same as ``torchrl-atc bench train --json``: aircraft-steps per second of collection and
of PPO updates (each aircraft-step counted once per epoch) with 1 and 2 collector workers.
"""

import sys

from torchrl_atc.cli.main import main

sys.exit(main(["bench", "train", "--json", *sys.argv[1:]]))

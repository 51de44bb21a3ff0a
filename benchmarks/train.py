"""PPO training throughput: ``python benchmarks/train.py [--backend ray] [--workers 1,2,4] [--devices cpu,cuda]``
prints JSON.

The same as ``torchrl-atc bench train --json``: collection and update aircraft-steps/s per
worker count (local processes or Ray actors), the learner on CPU and CUDA, and the model of
where scaling saturates; see benchmarks/README.md. On a GPU machine,
``python benchmarks/train.py --workers 1 --devices cpu,cuda`` is the short device check.
"""

import sys

from torchrl_atc.cli.main import main

sys.exit(main(["bench", "train", "--json", *sys.argv[1:]]))

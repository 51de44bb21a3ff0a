"""KBSF fit time and peak memory: ``python benchmarks/kbsf.py [--samples N --states M]`` prints JSON.

The same as ``torchrl-atc bench kbsf --json``; see benchmarks/README.md for the targets.
"""

import sys

from torchrl_atc.cli.main import main

sys.exit(main(["bench", "kbsf", "--json", *sys.argv[1:]]))

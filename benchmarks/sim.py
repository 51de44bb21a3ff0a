"""Simulator speed: ``python benchmarks/sim.py [--source elsa|so6] [--batch 16]`` prints JSON.

The same as ``torchrl-atc bench sim --json``; see benchmarks/README.md for the targets.
"""

import sys

from torchrl_atc.cli.main import main

sys.exit(main(["bench", "sim", "--json", *sys.argv[1:]]))

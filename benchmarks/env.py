"""ATCEnv speed, inproc against NNG: ``python benchmarks/env.py [--batch 16]`` prints JSON.

The same as ``torchrl-atc bench env --json``; see benchmarks/README.md for the targets.
"""

import sys

from torchrl_atc.cli.main import main

sys.exit(main(["bench", "env", "--json", *sys.argv[1:]]))

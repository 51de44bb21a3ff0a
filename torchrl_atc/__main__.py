"""``python -m torchrl_atc``: the same as the ``torchrl-atc`` command."""

import sys

from torchrl_atc.cli.main import main

sys.exit(main())

"""The ``torchrl-atc`` command line (see :mod:`torchrl_atc.cli.main`)."""

"""Where the real traffic data lives on this machine.

Layout of a data directory (the same as the project's shared data)::

    elsa/M1_example.dat        the ELSA-ABM reference day (1,668 flights)
    so6/sample_m3.so6.7z       one day over Europe, from the ``traffic`` package on PyPI
"""

from __future__ import annotations

import os
from pathlib import Path

ENV_VAR = "TORCHRL_ATC_DATA"
ELSA_M1 = Path("elsa") / "M1_example.dat"
SO6_SAMPLE = Path("so6") / "sample_m3.so6.7z"


def data_dir(explicit: str | Path | None = None) -> Path:
    """The data directory: ``explicit`` if given, else ``$TORCHRL_ATC_DATA``, else the user
    cache (``$XDG_CACHE_HOME/torchrl-atc``, or ``~/.cache/torchrl-atc``). Not created here."""
    if explicit is not None and str(explicit):
        return Path(explicit).expanduser()
    if os.environ.get(ENV_VAR):
        return Path(os.environ[ENV_VAR]).expanduser()
    cache = os.environ.get("XDG_CACHE_HOME") or str(Path.home() / ".cache")
    return Path(cache).expanduser() / "torchrl-atc"


def elsa_path(root: str | Path | None = None) -> Path:
    """The ELSA M1 file in the data directory ``root`` (resolved as :func:`data_dir`)."""
    return data_dir(root) / ELSA_M1


def so6_path(root: str | Path | None = None) -> Path:
    """The so6 sample archive in the data directory ``root`` (resolved as :func:`data_dir`)."""
    return data_dir(root) / SO6_SAMPLE

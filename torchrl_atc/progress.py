"""Progress bars that suit where they are shown: live on a terminal, a few lines in a log.

tqdm redraws a bar ten times a second; redirected to a file or a CI log, each redraw is one
more line (a redirected ``make demo`` wrote 4,621). Off a terminal, :func:`progress_bar` redraws
at most once every :data:`LOG_INTERVAL_S` seconds, and always at the end, in plain ASCII: a
line when a phase starts, one a minute while it runs, and its total.
"""

from __future__ import annotations

import sys

from tqdm import tqdm

LOG_INTERVAL_S = 60.0
"""Seconds between two redraws of a bar whose output is not a terminal."""


def on_terminal() -> bool:
    """Whether the bars' stream (stderr) is a terminal."""
    return sys.stderr.isatty()


def progress_bar(iterable=None, **kwargs) -> tqdm:
    """``tqdm(iterable, **kwargs)``, redrawn as often as tqdm likes on a terminal and at most every
    :data:`LOG_INTERVAL_S` seconds elsewhere; ``disable=True`` hides it."""
    if not on_terminal():
        kwargs = {"mininterval": LOG_INTERVAL_S, "maxinterval": LOG_INTERVAL_S, "ascii": True, "ncols": 100} | kwargs
    return tqdm(iterable, **kwargs)

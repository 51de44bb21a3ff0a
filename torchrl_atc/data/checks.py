"""Physical bounds on what a traffic file may hold, and the vectorised checks readers share.

A value outside these bounds is not a wart of real data but a broken file (a changed digit,
a shifted column, a unit mixed up): a reader raises a
:class:`~torchrl_atc.data.errors.DataFormatError` naming the file, line and field of the
first one rather than load it. The bounds are generous: the real days of the data
directory meet them with a wide margin (each bound gives their values). Warts that real
days do have (the so6 sample's position and altitude spikes, stale times) are the so6
reader's to clean, and ``FlightPlans.dropped`` counts them.
"""

from __future__ import annotations

import numpy as np

LAT_LIMIT_DEG = 90.0  # |latitude| at most, degrees
LON_LIMIT_DEG = 180.0  # |longitude| at most, degrees
# Flight levels (hundreds of feet) a flight plan may hold: from the lowest airfield (Bar
# Yehuda, -1,266 ft) to above the highest civil cruise (Concorde's FL 600). ELSA day: 240-430.
PLAN_FL_RANGE = (-15.0, 660.0)
# Flight levels a recorded track (so6 "m3", from radar) may hold: a Mode C transponder
# reports at most 126,700 ft, and the so6 sample's altitude spikes span FL -33 to FL 1263
# (the so6 reader's median filter and floor clean them). Beyond, a value is no altitude.
TRACK_FL_RANGE = (-50.0, 1300.0)
# Ground speed (m/s; 1,512 km/h) between successive points of a plan that no airliner flies:
# above the subsonic ground-speed records (about 370 m/s, in a jet stream). ELSA day: 191-295.
MAX_PLAN_SPEED_MPS = 420.0
# Longest a planned flight may last (s): nonstop airline flights take under 19 h, and a digit
# changed in a date moves a point by a day or more. The ELSA day's longest flight: 1.8 h.
MAX_PLAN_DURATION_S = 24 * 3600.0


def first_outside(values: np.ndarray, lo: float, hi: float) -> int | None:
    """Index of the first value not within [lo, hi] (NaN is within nothing), or None."""
    bad = np.flatnonzero(~((values >= lo) & (values <= hi)))
    return int(bad[0]) if len(bad) else None


def first_repeat(values: np.ndarray) -> tuple[int, int] | None:
    """(earlier, later) indices of the first value met a second time, in order, or None."""
    order = np.argsort(values, kind="stable")
    ordered = values[order]
    later = np.flatnonzero(ordered[1:] == ordered[:-1]) + 1
    if not len(later):
        return None
    k = later[np.argmin(order[later])]
    return int(order[np.searchsorted(ordered, ordered[k])]), int(order[k])


def first_unconvertible(text: np.ndarray, dtype) -> int:
    """Index of the first entry of ``text`` that numpy cannot convert to ``dtype``, given
    that the whole column cannot: bisection, each entry converted about twice in all."""
    lo, hi = 0, len(text)  # text[:lo] converts, text[lo:hi] holds an entry that does not
    while hi - lo > 1:
        mid = (lo + hi) // 2
        try:
            text[lo:mid].astype(dtype)
            lo = mid
        except (ValueError, OverflowError):
            hi = mid
    return lo


def unconvertible_reason(token: str | bytes, dtype) -> str:
    """Why ``token`` (an entry :func:`first_unconvertible` found) is no ``dtype`` number."""
    text = token.decode(errors="replace") if isinstance(token, bytes) else str(token)
    if np.issubdtype(dtype, np.integer):
        try:
            int(text)
            return f"{text!r} is too large for a whole number"
        except ValueError:
            pass
    return f"{text!r} is not a number"

"""Latitude/longitude boxes that select the part of a day of traffic a study simulates.

A box is closed (its edges belong to it) and axis-aligned in degrees: its edges are
parallels and meridians, which a great-circle segment crosses at points found in closed
form (see :mod:`torchrl_atc.data.so6`). Named boxes:

- ``italy``: lat 37–47, lon 6–19 (the Italian peninsula and the Tyrrhenian/Adriatic seas,
  the airspace of the paper's reference day);
- ``iberia``: lat 36–44, lon −10–4;
- ``europe``: the whole sphere, i.e. no cut at all.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class Box:
    """A closed latitude/longitude box in degrees (no antimeridian wrap)."""

    lat_min: float
    lat_max: float
    lon_min: float
    lon_max: float

    def __post_init__(self):
        if not (-90.0 <= self.lat_min < self.lat_max <= 90.0):
            raise ValueError(f"box latitudes must satisfy -90 <= lat_min < lat_max <= 90, got {self.lat_min}, {self.lat_max}")
        if not (-180.0 <= self.lon_min < self.lon_max <= 180.0):
            raise ValueError(f"box longitudes must satisfy -180 <= lon_min < lon_max <= 180, got {self.lon_min}, {self.lon_max}")

    @classmethod
    def parse(cls, text: str) -> "Box":
        """A box from ``box:LAT_MIN,LAT_MAX,LON_MIN,LON_MAX`` (degrees), e.g. ``box:37,47,6,19``."""
        body = text.strip()
        if not body.startswith("box:"):
            raise ValueError(f"a box is written 'box:LAT_MIN,LAT_MAX,LON_MIN,LON_MAX', got {text!r}")
        parts = body[4:].split(",")
        if len(parts) != 4:
            raise ValueError(f"a box needs 4 numbers 'box:LAT_MIN,LAT_MAX,LON_MIN,LON_MAX', got {text!r}")
        try:
            values = [float(p) for p in parts]
        except ValueError:
            raise ValueError(f"a box needs 4 numbers 'box:LAT_MIN,LAT_MAX,LON_MIN,LON_MAX', got {text!r}") from None
        return cls(*values)

    def __str__(self) -> str:
        return "box:" + ",".join(f"{v:g}" for v in (self.lat_min, self.lat_max, self.lon_min, self.lon_max))

    @property
    def is_everything(self) -> bool:
        """True for the box that covers the whole sphere (cutting at it changes nothing)."""
        return self == EVERYWHERE

    def contains(self, lat_deg, lon_deg) -> np.ndarray:
        """Elementwise: is the point inside the box, edges included?"""
        lat, lon = np.asarray(lat_deg), np.asarray(lon_deg)
        return (lat >= self.lat_min) & (lat <= self.lat_max) & (lon >= self.lon_min) & (lon <= self.lon_max)


EVERYWHERE = Box(-90.0, 90.0, -180.0, 180.0)

REGIONS: dict[str, Box] = {
    "italy": Box(37.0, 47.0, 6.0, 19.0),
    "iberia": Box(36.0, 44.0, -10.0, 4.0),
    "europe": EVERYWHERE,
}


def region(spec: "str | Box") -> Box:
    """The box a region spec names: a :class:`Box`, a name of :data:`REGIONS`, or ``box:...``."""
    if isinstance(spec, Box):
        return spec
    key = spec.strip().lower()
    if key in REGIONS:
        return REGIONS[key]
    if key.startswith("box:"):
        return Box.parse(key)
    raise ValueError(f"unknown region {spec!r}: use one of {', '.join(REGIONS)} or 'box:LAT_MIN,LAT_MAX,LON_MIN,LON_MAX'")

"""Flight plans of one real day, as flat arrays (the contract between readers and simulator).

A day holds F flights; flight ``f`` owns the points ``offsets[f]:offsets[f + 1]`` of the
point arrays (a CSR layout), in the order it flies them. Units are SI: latitude and
longitude in degrees (as in every source file), altitude in metres, time in seconds since
the Unix epoch (UTC). Segment speeds are derived, never stored: great-circle distance over
scheduled time between consecutive points.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from torchrl_atc.geodesy import haversine_m


@dataclass(frozen=True)
class FlightPlans:
    """Scheduled 4-D routes of a day of flights.

    Attributes:
        flight_id: [F] str, the identifier the source file gives each flight.
        callsign: [F] str, "" where the source has none (ELSA M1).
        aircraft_type: [F] str, ICAO type designator, "" where unknown.
        offsets: [F + 1] int64, flight ``f``'s points are ``offsets[f]:offsets[f + 1]``.
        lat_deg, lon_deg: [P] float64 degrees.
        altitude_m: [P] float64 metres above mean sea level (flight level × 30.48 m).
        time_s: [P] float64 scheduled time at the point, seconds since the Unix epoch (UTC).
        source: a human-readable description of where the day came from.
        dropped: why flights of the source were left out, and how many for each reason
            (keys ending in ``_points`` count points a reader removed, not flights).
    """

    flight_id: np.ndarray
    callsign: np.ndarray
    aircraft_type: np.ndarray
    offsets: np.ndarray
    lat_deg: np.ndarray
    lon_deg: np.ndarray
    altitude_m: np.ndarray
    time_s: np.ndarray
    source: str = ""
    dropped: dict[str, int] = field(default_factory=dict)

    def __post_init__(self):
        n_f = len(self.flight_id)
        if len(self.offsets) != n_f + 1 or self.offsets[0] != 0:
            raise ValueError("offsets must have one entry per flight plus one, starting at 0")
        n_p = int(self.offsets[-1])
        for name in ("lat_deg", "lon_deg", "altitude_m", "time_s"):
            if len(getattr(self, name)) != n_p:
                raise ValueError(f"{name} has {len(getattr(self, name))} points, offsets say {n_p}")
        if n_f and np.any(np.diff(self.offsets) < 2):
            raise ValueError("every flight needs at least 2 points")

    @classmethod
    def from_points(cls, *, flight_id, callsign, aircraft_type, offsets, lat_deg, lon_deg, altitude_m, time_s,
                    source: str = "", dropped: dict[str, int] | None = None) -> "FlightPlans":
        """Plans from a reader's raw CSR points, cleaned the way every reader must clean them.

        Times must not decrease within a flight (readers check or repair that first). A point
        whose time equals the previous point's in the same flight would make a zero-duration
        segment, which has no speed: it is merged into that previous point (the first one is
        kept), and ``dropped["repeated_time_points"]`` counts such points (points, not
        flights). Flights then left with fewer than 2 points are dropped and counted in
        ``dropped["too_few_points"]``. Both keys are always present.
        """
        offsets = np.asarray(offsets, dtype=np.int64)
        time_s = np.asarray(time_s, dtype=np.float64)
        n_points = len(time_s)
        flight_of_point = np.repeat(np.arange(len(offsets) - 1), np.diff(offsets))
        keep = np.ones(n_points, dtype=bool)
        keep[1:] = (time_s[1:] != time_s[:-1]) | (flight_of_point[1:] != flight_of_point[:-1])
        n_repeated = n_points - int(np.count_nonzero(keep))
        lengths = np.bincount(flight_of_point[keep], minlength=len(offsets) - 1)
        long_enough = lengths >= 2
        keep &= long_enough[flight_of_point]
        dropped = dict(dropped or {})
        dropped["repeated_time_points"] = dropped.get("repeated_time_points", 0) + n_repeated
        dropped["too_few_points"] = dropped.get("too_few_points", 0) + int(np.count_nonzero(~long_enough))
        return cls(
            flight_id=np.asarray(flight_id)[long_enough],
            callsign=np.asarray(callsign)[long_enough],
            aircraft_type=np.asarray(aircraft_type)[long_enough],
            offsets=np.concatenate(([0], np.cumsum(lengths[long_enough]))).astype(np.int64),
            lat_deg=np.asarray(lat_deg, dtype=np.float64)[keep],
            lon_deg=np.asarray(lon_deg, dtype=np.float64)[keep],
            altitude_m=np.asarray(altitude_m, dtype=np.float64)[keep],
            time_s=time_s[keep],
            source=source,
            dropped=dropped,
        )

    @property
    def n_flights(self) -> int:
        return len(self.flight_id)

    @property
    def n_points(self) -> int:
        return int(self.offsets[-1])

    @property
    def points_per_flight(self) -> np.ndarray:
        return np.diff(self.offsets)

    @property
    def first_time_s(self) -> np.ndarray:
        """[F] scheduled time of each flight's first point (its entry)."""
        return self.time_s[self.offsets[:-1]]

    @property
    def last_time_s(self) -> np.ndarray:
        """[F] scheduled time of each flight's last point (its exit)."""
        return self.time_s[self.offsets[1:] - 1]

    def segment_mask(self) -> np.ndarray:
        """[P] True where point ``p`` starts a segment (it is not its flight's last point)."""
        mask = np.ones(self.n_points, dtype=bool)
        mask[self.offsets[1:] - 1] = False
        return mask

    def segment_lengths_m(self) -> np.ndarray:
        """[P - F] great-circle length of every segment, flight after flight."""
        start = self.segment_mask()
        lat, lon = np.radians(self.lat_deg), np.radians(self.lon_deg)
        i = np.flatnonzero(start)
        return haversine_m(lat[i], lon[i], lat[i + 1], lon[i + 1])

    def segment_durations_s(self) -> np.ndarray:
        """[P - F] scheduled duration of every segment (may be 0 for repeated points)."""
        i = np.flatnonzero(self.segment_mask())
        return self.time_s[i + 1] - self.time_s[i]

    def segment_speeds_mps(self) -> np.ndarray:
        """[P - F] scheduled ground speed of every segment (m/s); NaN for zero-duration ones."""
        dur = self.segment_durations_s()
        with np.errstate(divide="ignore", invalid="ignore"):
            return np.where(dur > 0, self.segment_lengths_m() / np.where(dur > 0, dur, 1.0), np.nan)

    def select(self, flights: np.ndarray) -> "FlightPlans":
        """The plans of the given flights (indices or a boolean mask), in that order."""
        idx = np.arange(self.n_flights)[flights]
        lengths = self.points_per_flight[idx]
        offsets = np.concatenate(([0], np.cumsum(lengths))).astype(np.int64)
        pts = (np.repeat(self.offsets[idx] - offsets[:-1], lengths) + np.arange(offsets[-1])) if len(idx) else np.zeros(0, np.int64)
        return FlightPlans(
            flight_id=self.flight_id[idx],
            callsign=self.callsign[idx],
            aircraft_type=self.aircraft_type[idx],
            offsets=offsets,
            lat_deg=self.lat_deg[pts],
            lon_deg=self.lon_deg[pts],
            altitude_m=self.altitude_m[pts],
            time_s=self.time_s[pts],
            source=self.source,
            dropped=dict(self.dropped),
        )

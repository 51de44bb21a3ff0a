"""What a look at a log needs, read without decoding whole messages: each day's figures
(``logs inspect``) and one day's aircraft (``logs plot``, ``logs animate``).

:func:`~torchrl_atc.record.read_log` decodes every message whole, and a step message is
mostly observations (the neighbours' features and the grids) that neither a summary nor a
map uses: decoding them was most of ``logs inspect``'s time. These readers walk the same
recovered records (:class:`~torchrl_atc.record.recover.LogScan`, so a damaged or cut file
reads and reports as it does there) but decode only the fields they use of each step
(:func:`step_fields`), and the GeoJSON messages only to check that they decode.
"""

from __future__ import annotations

import json
import math
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from torchrl_atc.record.reading import RolloutLog, undecodable, walk, warn_damage
from torchrl_atc.record.recover import LogReport, LogScan

STEP = "torchrl_atc.Step"
"""The schema name of the step messages."""
_DECODER = json.JSONDecoder()
_SPACE = json.decoder.WHITESPACE


def step_fields(data: bytes, names) -> dict:
    """The fields ``names`` of a step message's JSON ``data``, each decoded alone. Besides its
    keys a step holds only numbers and booleans (schema ``torchrl_atc.Step``), so the text
    ``"name":`` can only be the key ``name``. Raises ``ValueError`` when one is missing or
    does not decode."""
    text = data.decode()
    out = {}
    for name in names:
        key = f'"{name}":'
        at = text.find(key)
        if at < 0:
            raise ValueError(f"the step has no {name!r}")
        out[name] = _DECODER.raw_decode(text, _SPACE.match(text, at + len(key)).end())[0]
    return out


def _conflict_column(meta: dict) -> int:
    """Where "conflict" is among the events of a step channel (its metadata names them)."""
    return json.loads(meta["events"]).index("conflict")


@dataclass
class DayFigures:
    """One recorded day's figures, as ``logs inspect`` shows them."""

    steps: int = 0
    """Step messages."""
    traffic: int = 0
    """GeoJSON messages (one per step in a whole file)."""
    flights: set = field(default_factory=set)
    conflict_aircraft_steps: int = 0
    reward: float = 0.0
    """Summed over aircraft and steps."""


@dataclass
class Glance:
    """A log as :func:`glance` read it: the run, what was lost, and each day's figures."""

    log: RolloutLog
    """The run metadata, repairs and report (its ``messages`` stay empty)."""
    channels: dict[str, int]
    """Messages recovered per topic, sorted by topic."""
    first_ns: int | None
    last_ns: int | None
    days: dict[tuple[str, int], DayFigures]
    """By (preset, scenario), in that order."""

    @property
    def report(self) -> LogReport:
        return self.log.report


def glance(path: str | Path) -> Glance:
    """Each day's figures, the messages per channel and the time span of a log, with the
    report of what was lost (as :func:`~torchrl_atc.record.read_log` gives it)."""
    scan = LogScan(path)
    log = RolloutLog({}, [], scan.report)
    channels: dict[str, int] = {}
    days: dict[tuple[str, int], DayFigures] = {}
    first = last = None
    for topic, schema, meta, message in walk(scan, log):
        try:
            if schema == STEP:
                step = step_fields(message.data, ("scenario", "flight", "reward", "events"))
                conflict = _conflict_column(meta)
            else:
                json.loads(message.data)
        except ValueError:
            undecodable(scan.report)
            continue
        channels[topic] = channels.get(topic, 0) + 1
        first = message.log_time if first is None else min(first, message.log_time)
        last = message.log_time if last is None else max(last, message.log_time)
        if schema == STEP:
            day = days.setdefault((meta["preset"], step["scenario"]), DayFigures())
            day.steps += 1
            day.flights.update(step["flight"])
            day.reward += math.fsum(step["reward"])
            day.conflict_aircraft_steps += sum(e[conflict] > 0 for e in step["events"])
        elif "preset" in meta and "scenario" in meta:
            days.setdefault((meta["preset"], int(meta["scenario"])), DayFigures()).traffic += 1
    return Glance(log, dict(sorted(channels.items())), first, last, dict(sorted(days.items())))


@dataclass
class DayTraffic:
    """One recorded day's aircraft, step by step (lists of [n] arrays, one per step, in time order)."""

    preset: str
    scenario: int
    metadata: dict
    """The log's ``run`` metadata (its ``policy``, ``source``...)."""
    time_s: np.ndarray
    """[T] the scenario's clock at each step, s since the Unix epoch (UTC)."""
    flight: list
    lat_deg: list
    lon_deg: list
    heading_deg: list
    """Degrees clockwise from north."""
    conflict: list
    """Whether each aircraft was in a loss of separation over the step."""

    def extent(self, margin_deg: float = 0.5) -> tuple[float, float, float, float]:
        """(lon_min, lon_max, lat_min, lat_max) of every position of the day, ``margin_deg`` wider."""
        lat, lon = np.concatenate(self.lat_deg), np.concatenate(self.lon_deg)
        return (float(lon.min()) - margin_deg, float(lon.max()) + margin_deg,
                float(lat.min()) - margin_deg, float(lat.max()) + margin_deg)

    def tracks(self, until: int | None = None, steps: int | None = None) -> dict[int, tuple[np.ndarray, np.ndarray]]:
        """Each flight's (lat_deg, lon_deg) positions over steps ``until - steps`` to ``until``
        (default: the whole day)."""
        until = len(self.time_s) if until is None else until + 1
        start = 0 if steps is None else max(0, until - steps - 1)
        points: dict[int, tuple[list, list]] = {}
        for t in range(start, until):
            for f, la, lo in zip(self.flight[t].tolist(), self.lat_deg[t].tolist(), self.lon_deg[t].tolist()):
                lats, lons = points.setdefault(f, ([], []))
                lats.append(la)
                lons.append(lo)
        return {f: (np.array(la), np.array(lo)) for f, (la, lo) in points.items()}


def read_day(path: str | Path, preset: str | None = None, scenario: int | None = None) -> DayTraffic:
    """The aircraft of one recorded day: that of ``preset`` and ``scenario``, or the first
    recorded (in (preset, scenario) order) of those that match. Raises ``ValueError`` naming
    the recorded days when none matches. Damage is reported as by
    :func:`~torchrl_atc.record.read_records` (a warning, at the caller)."""
    scan = LogScan(path)
    log = RolloutLog({}, [], scan.report)
    found: dict[tuple[str, int], list] = {}
    for _, schema, meta, message in walk(scan, log):
        if schema != STEP:
            continue
        day = (meta["preset"], int(meta["scenario"]))
        if preset in (None, day[0]) and scenario in (None, day[1]):
            found.setdefault(day, []).append((message.log_time, message.data, meta))
        else:
            found.setdefault(day, None)
    chosen = sorted(d for d, m in found.items() if m is not None)
    if not chosen:
        warn_damage(scan.report)
        recorded = ", ".join(f"{p}/{s}" for p, s in sorted(found)) or "none"
        raise ValueError(f"{path}: no day recorded for preset {preset} and scenario {scenario}; recorded: {recorded}")
    day = chosen[0]
    out = DayTraffic(day[0], day[1], log.metadata, np.zeros(0), [], [], [], [], [])
    times = []
    for _, data, meta in sorted(found[day], key=lambda m: m[0]):
        names = json.loads(meta["local_features"])
        try:
            step = step_fields(data, ("time_s", "flight", "local", "events"))
        except ValueError:
            undecodable(scan.report)
            continue
        local = np.array(step["local"], dtype=np.float64).reshape(len(step["flight"]), len(names))
        lat, lon, sin, cos = (local[:, names.index(n)] for n in ("lat_rad", "lon_rad", "heading_sin", "heading_cos"))
        conflict = _conflict_column(meta)
        times.append(step["time_s"])
        out.flight.append(np.array(step["flight"], dtype=np.int64))
        out.lat_deg.append(np.degrees(lat))
        out.lon_deg.append(np.degrees(lon))
        out.heading_deg.append(np.degrees(np.arctan2(sin, cos)) % 360.0)
        out.conflict.append(np.array([e[conflict] > 0 for e in step["events"]], dtype=bool))
    warn_damage(scan.report)
    out.time_s = np.array(times, dtype=np.float64)
    return out

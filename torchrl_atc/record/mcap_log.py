"""Rollout logs in MCAP (the ``mcap`` library), readable by Foxglove and back into TensorDicts.

One file per run. Its metadata record ``run`` holds the configuration, data source, seed,
policy and package versions. Each decision step of each scenario writes two JSON messages,
timestamped with the scenario's clock, on topics that name the reward preset the day was
flown under (so several presets share a file without mixing):

- ``/<preset>/traffic/<scenario>``: a ``foxglove.GeoJSON`` FeatureCollection of the airborne
  aircraft (points at lon/lat, with flight, action, reward and conflict as properties), so
  Foxglove's Map panel shows the traffic; its schema is Foxglove's own file, byte for byte
  (:data:`GEOJSON_SCHEMA`);
- ``/<preset>/step/<scenario>``: the per-aircraft data of the step, schema
  ``torchrl_atc.Step``: slot indices, flight, observation (local, neighbours, grids),
  action, reward, its terms and events, done.

Each step channel's metadata names its preset, scenario and the layout (feature, term and
event names, in :mod:`torchrl_atc.keys` order), so a file describes itself. Numbers are
written at the resolution their units need (:func:`decimals`, read from each name's unit
suffix: 0.6 m of latitude, 0.01 m/s, 1 m of distance...), not as full float reprs: that
halves the file, and every value still reads back within half a unit of its last decimal.

Messages are written in compressed chunks as the run goes and the file is flushed after
every chunk, so a killed run leaves a file that :func:`read_steps` reads up to its last
complete chunk. Reading goes past damage (:mod:`torchrl_atc.record.recover`): a damaged
chunk loses its own messages only, and :func:`~torchrl_atc.record.reading.read_log`
(:mod:`torchrl_atc.record.reading`, torch-free) reports what was lost (the other
readers warn with :class:`~torchrl_atc.record.recover.LogDamageWarning`). A file without
its footer (a killed run) reads here, but indexed readers such as Foxglove need one:
:func:`~torchrl_atc.record.recover.repair` (``torchrl-atc logs repair``) rewrites it whole.
"""

from __future__ import annotations

import json
import math
from importlib.resources import files
from pathlib import Path

import torch
from mcap.writer import CompressionType, Writer
from tensordict import TensorDict, TensorDictBase

from torchrl_atc.keys import (ACTION, ACTIONS, DONE, EVENT_VALUES, EVENTS, FLIGHT, GRID_COUNTS, GRID_SHAPE, LOCAL,
                              LOCAL_FEATURES, MASK, NEIGHBOUR_FEATURES, NEIGHBOURS, REWARD, REWARD_TERM_VALUES,
                              REWARD_TERMS)
from torchrl_atc.record.reading import read_records

UNIT_DECIMALS = {"rad": 7, "mps": 2, "mps2": 4, "m": 0, "km": 3, "s": 1, "sin": 4, "cos": 4}
"""Decimal places kept for a value, by the unit suffix of its name (see :mod:`torchrl_atc.keys`):
7 decimals of a radian are 0.6 m on the ground."""
COUNT_DECIMALS = 0
"""Names without a unit suffix are counts or flags."""
REWARD_DECIMALS = 6
"""Rewards and reward terms."""
COORDINATE_DECIMALS = 6
"""Decimal places of the GeoJSON longitudes and latitudes, in degrees (0.1 m)."""


def decimals(name: str) -> int:
    """Decimal places a recorded value named ``name`` keeps: by its unit suffix, or none for
    a count or flag (a name without ``_``)."""
    head, _, unit = name.rpartition("_")
    if not head:
        return COUNT_DECIMALS
    if unit not in UNIT_DECIMALS:
        raise ValueError(f"{name!r}: the recorder knows no unit {unit!r}; end the name with one of "
                         f"{', '.join('_' + u for u in UNIT_DECIMALS)} (see torchrl_atc.keys)")
    return UNIT_DECIMALS[unit]


def _layout_decimals(names) -> tuple[int, ...]:
    return tuple(decimals(n) for n in names)


STEP_SCHEMA = {
    "title": "torchrl_atc.Step",
    "type": "object",
    "properties": {
        "scenario": {"type": "integer", "description": "index of the scenario in its split"},
        "time_s": {"type": "number", "description": "the scenario's clock, s since the Unix epoch"},
        "slots": {"type": "integer", "description": "slots per scenario"},
        "slot": {"type": "array", "items": {"type": "integer"}},
        "flight": {"type": "array", "items": {"type": "integer"}},
        "local": {"type": "array", "description": f"[n, {len(LOCAL_FEATURES)}] {', '.join(LOCAL_FEATURES)}"},
        "neighbours": {"type": "array", "description": f"[n, N, {len(NEIGHBOUR_FEATURES)}] {', '.join(NEIGHBOUR_FEATURES)}"},
        "grids": {"type": "array", "description": f"[n, {', '.join(map(str, GRID_SHAPE))}] aircraft counts (integers), coarse and fine geohash grids"},
        "action": {"type": "array", "items": {"type": "integer"}, "description": ", ".join(f"{i} {a}" for i, a in enumerate(ACTIONS))},
        "reward": {"type": "array", "items": {"type": "number"}},
        "reward_terms": {"type": "array", "description": f"[n, {len(REWARD_TERMS)}] {', '.join(REWARD_TERMS)}"},
        "events": {"type": "array", "description": f"[n, {len(EVENTS)}] {', '.join(EVENTS)} (unweighted)"},
        "done": {"type": "array", "items": {"type": "boolean"}},
    },
    "description": "numbers keep the decimals their unit needs: " + ", ".join(f"_{u}: {d}" for u, d in UNIT_DECIMALS.items()),
}
GEOJSON_SCHEMA = (files(__package__) / "foxglove" / "GeoJSON.json").read_bytes()
"""The official ``foxglove.GeoJSON`` JSON schema, byte for byte (``@foxglove/schemas`` 2.1.0,
MIT; where it comes from: ``foxglove/README.md`` beside this module): every log's schema
record carries exactly these bytes."""
LAYOUT = {"local_features": LOCAL_FEATURES, "neighbour_features": NEIGHBOUR_FEATURES, "reward_terms": REWARD_TERMS,
          "events": EVENTS, "grid_shape": GRID_SHAPE}
"""The names each step channel's metadata records, so that a file reads back without this code's layout."""
_LAT, _LON = LOCAL_FEATURES.index("lat_rad"), LOCAL_FEATURES.index("lon_rad")
_CONFLICT = EVENTS.index("conflict")


class RolloutRecorder:
    """Writes the steps of ``ATCEnv`` rollouts to an MCAP file.

    Args:
        path: the file to write (its folder is created).
        metadata: run information (config, source, seed, policy...), stored as strings; the
            versions of the packages that made the run are added as ``versions``. Its
            ``policy`` names the days in ``logs plot`` and ``logs animate`` (the preset and
            scenario come from each channel).
        chunk_size: bytes per compressed chunk; each finished chunk is on disk.
    """

    def __init__(self, path: str | Path, metadata: dict, chunk_size: int = 256 * 1024):
        self.path = Path(path)
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self._file = open(self.path, "wb")
        self._writer = Writer(self._file, chunk_size=chunk_size, compression=CompressionType.ZSTD)
        self._writer.start(profile="", library="torchrl-atc")
        metadata = {**metadata, "versions": _versions()}
        self._writer.add_metadata("run", {k: v if isinstance(v, str) else json.dumps(v, default=str) for k, v in metadata.items()})
        self._step_schema = self._writer.register_schema("torchrl_atc.Step", "jsonschema", json.dumps(STEP_SCHEMA).encode())
        self._geo_schema = self._writer.register_schema("foxglove.GeoJSON", "jsonschema", GEOJSON_SCHEMA)
        self._channels: dict[str, int] = {}
        self._sequence = 0
        self._decimals = {"local": _layout_decimals(LOCAL_FEATURES), "neighbours": _layout_decimals(NEIGHBOUR_FEATURES),
                          "grids": (COUNT_DECIMALS,), "reward": (REWARD_DECIMALS,),
                          "reward_terms": (REWARD_DECIMALS,) * len(REWARD_TERMS), "events": _layout_decimals(EVENTS)}

    def _channel(self, topic: str, schema: int, metadata: dict[str, str]) -> int:
        if topic not in self._channels:
            self._channels[topic] = self._writer.register_channel(topic, "json", schema, metadata)
        return self._channels[topic]

    def record(self, td: TensorDictBase, preset: str) -> None:
        """Record one transition of a batch flown under the reward ``preset``: ``td`` is an
        env step's output (root observation and action, with the ``"next"`` entries)."""
        if not preset or "/" in preset:
            raise ValueError(f"preset must be a non-empty name without '/', got {preset!r}")
        if td.get(ACTION).is_floating_point():
            raise ValueError("a rollout log records the three speed actions (integers); an env with "
                             "continuous_actions=True cannot be recorded yet")
        mask = td.get(MASK)
        nxt = td.get("next")
        for b in range(mask.shape[0]):
            slot = torch.nonzero(mask[b]).squeeze(-1)
            t_ns = int(td.get("time_s")[b].item() * 1e9)
            scenario = int(td.get("scenario")[b])
            local = td.get(LOCAL)[b, slot]
            fields = {
                "local": local,
                "neighbours": td.get(NEIGHBOURS)[b, slot],
                "grids": td.get(GRID_COUNTS)[b, slot],
                "reward": nxt.get(REWARD)[b, slot, 0],
                "reward_terms": nxt.get(REWARD_TERM_VALUES)[b, slot],
                "events": nxt.get(EVENT_VALUES)[b, slot],
            }
            fields = {name: _rounded(value, self._decimals[name]) for name, value in fields.items()}
            step = {
                "scenario": scenario,
                "time_s": float(td.get("time_s")[b]),
                "slots": int(mask.shape[1]),
                "slot": slot.tolist(),
                "flight": td.get(FLIGHT)[b, slot].tolist(),
                **fields,
                "action": td.get(ACTION)[b, slot].tolist(),
                "done": nxt.get(DONE)[b, slot, 0].tolist(),
            }
            meta = {"preset": preset, "scenario": str(scenario),
                    **{k: json.dumps(v) for k, v in LAYOUT.items()},
                    "n_neighbours": str(td.get(NEIGHBOURS).shape[-2])}
            self._write(self._channel(f"/{preset}/step/{scenario}", self._step_schema, meta), t_ns, step)
            conflict = [e[_CONFLICT] > 0 for e in step["events"]]
            features = [
                {
                    "type": "Feature",
                    "geometry": {"type": "Point", "coordinates": [round(math.degrees(row[_LON]), COORDINATE_DECIMALS),
                                                                  round(math.degrees(row[_LAT]), COORDINATE_DECIMALS)]},
                    "properties": {"flight": f, "action": a, "reward": round(r, 3), "conflict": c},
                }
                for row, f, a, r, c in zip(local.tolist(), step["flight"], step["action"], step["reward"], conflict)
            ]
            geo = {"type": "FeatureCollection", "features": features}
            channel = self._channel(f"/{preset}/traffic/{scenario}", self._geo_schema, {"preset": preset, "scenario": str(scenario)})
            self._write(channel, t_ns, {"geojson": json.dumps(geo, separators=(",", ":"))})

    def _write(self, channel: int, t_ns: int, payload: dict) -> None:
        data = json.dumps(payload, separators=(",", ":")).encode()
        self._writer.add_message(channel, t_ns, data, t_ns, self._sequence)
        self._sequence += 1
        self._file.flush()  # a finished chunk reaches the disk at once

    def close(self) -> None:
        """Write the summary and close the file (a killed run skips this: still readable)."""
        if not self._file.closed:
            self._writer.finish()
            self._file.close()

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()


def _rounded(values: torch.Tensor, places: tuple[int, ...]) -> list:
    """``values`` as nested lists, its last dimension rounded to ``places`` decimals per
    column (whole numbers as ints). Rounding happens in float64, so a value's repr is as
    short as its decimals."""
    if not any(places):
        return values.round().long().tolist()
    scale = torch.tensor([10.0**d for d in places], dtype=torch.float64)
    return (torch.round(values.double() * scale) / scale).tolist()


def read_steps(path: str | Path) -> dict[tuple[str, int], list[TensorDict]]:
    """The recorded steps of each day as TensorDicts of its aircraft-transitions (one [n]
    TensorDict per step, in time order), keyed by (preset, scenario index)."""
    return steps_of(read_records(path)[1])


def steps_of(messages: list) -> dict[tuple[str, int], list[TensorDict]]:
    """:func:`read_steps` of the messages :func:`read_records` returned."""
    out: dict[tuple[str, int], list[TensorDict]] = {}
    steps = sorted((m for m in messages if m[1] == "torchrl_atc.Step"), key=lambda m: m[2])
    for _, _, _, step, meta in steps:
        n = len(step["slot"])
        layout = {k: json.loads(meta[k]) for k in LAYOUT}
        width = {k: len(v) for k, v in layout.items()}
        n_nb = int(meta["n_neighbours"])
        out.setdefault((meta["preset"], step["scenario"]), []).append(TensorDict({
            "slot": torch.tensor(step["slot"], dtype=torch.int64),
            "flight": torch.tensor(step["flight"], dtype=torch.int64),
            "local": torch.tensor(step["local"], dtype=torch.float32).reshape(n, width["local_features"]),
            "neighbours": torch.tensor(step["neighbours"], dtype=torch.float32).reshape(n, n_nb, width["neighbour_features"]),
            "grids": torch.tensor(step["grids"], dtype=torch.float32).reshape(n, *layout["grid_shape"]),
            "action": torch.tensor(step["action"], dtype=torch.int64),
            "reward": torch.tensor(step["reward"], dtype=torch.float32),
            "reward_terms": torch.tensor(step["reward_terms"], dtype=torch.float32).reshape(n, width["reward_terms"]),
            "events": torch.tensor(step["events"], dtype=torch.float32).reshape(n, width["events"]),
            "done": torch.tensor(step["done"], dtype=torch.bool),
            "time_s": torch.full((n,), step["time_s"], dtype=torch.float64),
        }, batch_size=[n]))
    return out


def _versions() -> dict[str, str]:
    """Versions of the packages a rollout depends on."""
    from importlib.metadata import PackageNotFoundError, version

    out = {}
    for package in ("torchrl-atc", "torch", "torchrl", "tensordict", "numpy", "pynng", "mcap"):
        try:
            out[package] = version(package)
        except PackageNotFoundError:
            out[package] = "not installed"
    return out


def kbsf_transitions(path: str | Path, features: str = "compact"):
    """The recorded transitions as KBSF samples (:class:`~torchrl_atc.objectives.kbsf.Transitions`):
    each aircraft's state (:data:`~torchrl_atc.modules.kbsf.FEATURE_SETS` ``features``) at a
    step, its action and reward, and its state at the next recorded step of its day (terminal
    when it left). Days of different presets never pair."""
    from torchrl_atc.modules.kbsf import FEATURE_SETS
    from torchrl_atc.objectives.kbsf import Transitions

    kbsf_features = FEATURE_SETS[features]

    parts = []
    for steps in read_steps(path).values():
        for now, nxt in zip(steps[:-1], steps[1:]):
            order = torch.argsort(nxt["flight"])
            where = torch.searchsorted(nxt["flight"][order], now["flight"]).clamp_max(len(order) - 1)
            found = (len(order) > 0) & (nxt["flight"][order][where] == now["flight"]) if len(order) else torch.zeros_like(now["done"])
            keep = found | now["done"]
            state = kbsf_features(now["local"], now["neighbours"])[keep]
            next_state = torch.zeros_like(state)
            if len(order):
                following = kbsf_features(nxt["local"], nxt["neighbours"])[order][where]
                next_state = torch.where(now["done"][keep, None], next_state, following[keep])
            parts.append(Transitions(state, now["action"][keep], now["reward"][keep].double(), next_state,
                                     now["done"][keep]))
    return Transitions.cat(parts)

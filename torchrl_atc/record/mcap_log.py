"""Rollout logs in MCAP (the ``mcap`` library), readable by Foxglove and back into TensorDicts.

One file per run. Its metadata record ``run`` holds the configuration, data source, seed,
policy and package versions. Each decision step of each scenario writes two JSON messages,
timestamped with the scenario's clock:

- ``/traffic/<scenario>``: a ``foxglove.GeoJSON`` FeatureCollection of the airborne
  aircraft (points at lon/lat, with flight, action, reward and conflict as properties), so
  Foxglove's Map panel shows the traffic;
- ``/step/<scenario>``: the per-aircraft data of the step, schema ``torchrl_atc.Step``:
  slot indices, flight, observation (local, neighbours, grids), action, reward and its terms,
  conflict, done.

Numbers are written at the resolution their units need (:data:`DECIMALS`: 0.6 m of
latitude, 0.01 m/s, 1 m of distance, 10⁻⁶ of reward...), not as full float reprs: that
halves the file, and every value still reads back within half a unit of its last decimal.

Messages are written in compressed chunks as the run goes and the file is flushed after
every chunk, so a killed run leaves a file that :func:`read_steps` reads up to its last
complete chunk.
"""

from __future__ import annotations

import json
import math
from pathlib import Path

import torch
from mcap.stream_reader import StreamReader
from mcap.writer import CompressionType, Writer
from mcap.records import Channel, Message, Metadata, Schema
from tensordict import TensorDict, TensorDictBase

A = "aircraft"
DECIMALS = {
    "local": (7, 7, 2, 4, 4, 0, 1),  # rad, rad, m/s, sin, cos, m, s
    "neighbours": (0, 2, 0),  # m, m/s, m
    "grids": (0,),  # aircraft counts
    "reward": (6,),
    "reward_terms": (6, 6, 6, 6),
}
"""Decimal places kept per column of each recorded float field."""
COORDINATE_DECIMALS = 6
"""Decimal places of the GeoJSON longitudes and latitudes, in degrees (0.1 m)."""

STEP_SCHEMA = {
    "title": "torchrl_atc.Step",
    "type": "object",
    "properties": {
        "scenario": {"type": "integer", "description": "index of the scenario in its split"},
        "time_s": {"type": "number", "description": "the scenario's clock, s since the Unix epoch"},
        "slots": {"type": "integer", "description": "slots per scenario"},
        "n_neighbours": {"type": "integer", "description": "nearest aircraft observed"},
        "slot": {"type": "array", "items": {"type": "integer"}},
        "flight": {"type": "array", "items": {"type": "integer"}},
        "local": {"type": "array", "description": "[n, 7] lat rad, lon rad, speed m/s, sin/cos heading, m to go, s late; "
                  f"decimals {DECIMALS['local']}"},
        "neighbours": {"type": "array", "description": "[n, N, 3] distance m, range rate m/s, altitude difference m; "
                       f"decimals {DECIMALS['neighbours']}"},
        "grids": {"type": "array", "description": "[n, 2, 3, 3] aircraft counts (integers)"},
        "action": {"type": "array", "items": {"type": "integer"}, "description": "0 slow down, 1 keep, 2 speed up"},
        "reward": {"type": "array", "items": {"type": "number"}, "description": f"decimals {DECIMALS['reward']}"},
        "reward_terms": {"type": "array", "description": f"[n, 4] conflict, congestion, delay, fuel; decimals {DECIMALS['reward_terms']}"},
        "conflict": {"type": "array", "items": {"type": "boolean"}},
        "done": {"type": "array", "items": {"type": "boolean"}},
    },
}
GEOJSON_SCHEMA = {
    "title": "foxglove.GeoJSON",
    "type": "object",
    "properties": {"geojson": {"type": "string", "description": "GeoJSON data"}},
}


class RolloutRecorder:
    """Writes the steps of ``ATCEnv`` rollouts to an MCAP file.

    Args:
        path: the file to write (its folder is created).
        metadata: run information (config, source, seed, policy...), stored as strings; the
            versions of the packages that made the run are added as ``versions``.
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
        self._geo_schema = self._writer.register_schema("foxglove.GeoJSON", "jsonschema", json.dumps(GEOJSON_SCHEMA).encode())
        self._channels: dict[str, int] = {}
        self._sequence = 0
        self._chunks_seen = 0

    def _channel(self, topic: str, schema: int) -> int:
        if topic not in self._channels:
            self._channels[topic] = self._writer.register_channel(topic, "json", schema)
        return self._channels[topic]

    def record(self, td: TensorDictBase) -> None:
        """Record one transition of a batch: ``td`` is an env step's output (root
        observation and action, with the ``"next"`` entries)."""
        mask = td.get((A, "mask"))
        nxt = td.get("next")
        for b in range(mask.shape[0]):
            slot = torch.nonzero(mask[b]).squeeze(-1)
            t_ns = int(td.get("time_s")[b].item() * 1e9)
            scenario = int(td.get("scenario")[b])
            local = td.get((A, "local"))[b, slot]
            fields = {
                "local": local,
                "neighbours": td.get((A, "neighbours"))[b, slot],
                "grids": td.get((A, "grids"))[b, slot],
                "reward": nxt.get((A, "reward"))[b, slot, 0],
                "reward_terms": nxt.get((A, "reward_terms"))[b, slot],
            }
            fields = {name: _rounded(value, DECIMALS[name]) for name, value in fields.items()}
            step = {
                "scenario": scenario,
                "time_s": float(td.get("time_s")[b]),
                "slots": int(mask.shape[1]),
                "n_neighbours": int(td.get((A, "neighbours")).shape[-2]),
                "slot": slot.tolist(),
                "flight": td.get((A, "flight"))[b, slot].tolist(),
                **fields,
                "action": td.get((A, "action"))[b, slot].tolist(),
                "conflict": nxt.get((A, "conflict"))[b, slot].tolist(),
                "done": nxt.get((A, "done"))[b, slot, 0].tolist(),
            }
            self._write(f"/step/{scenario}", self._step_schema, t_ns, step)
            features = [
                {
                    "type": "Feature",
                    "geometry": {"type": "Point", "coordinates": [round(math.degrees(lon), COORDINATE_DECIMALS),
                                                                  round(math.degrees(lat), COORDINATE_DECIMALS)]},
                    "properties": {"flight": f, "action": a, "reward": round(r, 3), "conflict": c},
                }
                for (lat, lon), f, a, r, c in zip(local[:, :2].tolist(), step["flight"], step["action"],
                                                  step["reward"], step["conflict"])
            ]
            geo = {"type": "FeatureCollection", "features": features}
            self._write(f"/traffic/{scenario}", self._geo_schema, t_ns, {"geojson": json.dumps(geo, separators=(",", ":"))})

    def _write(self, topic: str, schema: int, t_ns: int, payload: dict) -> None:
        data = json.dumps(payload, separators=(",", ":")).encode()
        self._writer.add_message(self._channel(topic, schema), t_ns, data, t_ns, self._sequence)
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


def _rounded(values: torch.Tensor, decimals: tuple[int, ...]) -> list:
    """``values`` as nested lists, its last dimension rounded to ``decimals`` places per
    column (whole numbers as ints). Rounding happens in float64, so a value's repr is as
    short as its decimals."""
    if not any(decimals):
        return values.round().long().tolist()
    scale = torch.tensor([10.0**d for d in decimals], dtype=torch.float64)
    return (torch.round(values.double() * scale) / scale).tolist()


def read_records(path: str | Path):
    """(metadata dict, list of (topic, schema name, log time ns, payload dict)) of a file,
    up to its last complete chunk if the run that wrote it was killed."""
    metadata, messages = {}, []
    channels, schemas = {}, {}
    with open(path, "rb") as f:
        try:
            for record in StreamReader(f, skip_magic=False).records:
                if isinstance(record, Schema):
                    schemas[record.id] = record.name
                elif isinstance(record, Channel):
                    channels[record.id] = (record.topic, schemas.get(record.schema_id, ""))
                elif isinstance(record, Metadata) and record.name == "run":
                    metadata = {k: _maybe_json(v) for k, v in record.metadata.items()}
                elif isinstance(record, Message):
                    topic, schema = channels[record.channel_id]
                    messages.append((topic, schema, record.log_time, json.loads(record.data)))
        except Exception:  # a truncated tail: keep what was complete
            pass
    return metadata, messages


def read_steps(path: str | Path) -> dict[int, list[TensorDict]]:
    """The recorded steps of each scenario as TensorDicts of its aircraft-transitions
    (one [n] TensorDict per step, in time order), keyed by scenario index."""
    _, messages = read_records(path)
    out: dict[int, list[TensorDict]] = {}
    for topic, schema, _, step in sorted((m for m in messages if m[1] == "torchrl_atc.Step"), key=lambda m: m[2]):
        n = len(step["slot"])
        out.setdefault(step["scenario"], []).append(TensorDict({
            "slot": torch.tensor(step["slot"], dtype=torch.int64),
            "flight": torch.tensor(step["flight"], dtype=torch.int64),
            "local": torch.tensor(step["local"], dtype=torch.float32).reshape(n, 7),
            "neighbours": torch.tensor(step["neighbours"], dtype=torch.float32).reshape(n, step.get("n_neighbours", 4), 3),
            "grids": torch.tensor(step["grids"], dtype=torch.float32).reshape(n, 2, 3, 3),
            "action": torch.tensor(step["action"], dtype=torch.int64),
            "reward": torch.tensor(step["reward"], dtype=torch.float32),
            "reward_terms": torch.tensor(step["reward_terms"], dtype=torch.float32).reshape(n, 4),
            "conflict": torch.tensor(step["conflict"], dtype=torch.bool),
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


def _maybe_json(value: str):
    try:
        return json.loads(value)
    except (ValueError, TypeError):
        return value


def kbsf_transitions(path: str | Path):
    """The recorded transitions as KBSF samples (:class:`~torchrl_atc.objectives.kbsf.Transitions`):
    each aircraft's state at a step, its action and reward, and its state at the next
    recorded step of its scenario (terminal when it left)."""
    from torchrl_atc.modules.kbsf import kbsf_features
    from torchrl_atc.objectives.kbsf import Transitions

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

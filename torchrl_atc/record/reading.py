"""Reading a rollout log's messages as the recorder wrote them (see
:mod:`torchrl_atc.record.mcap_log`), past damage (:mod:`torchrl_atc.record.recover`): the
walk over the recovered records that the full reader (:func:`read_log`, every payload
decoded) and the quick ones (:mod:`torchrl_atc.record.traffic`) share. No torch here, so
looking into a log imports none."""

from __future__ import annotations

import json
import warnings
from dataclasses import dataclass, field
from pathlib import Path

from mcap.records import Channel, Message, Metadata, Schema

from torchrl_atc.record.recover import LogDamageWarning, LogReport, LogScan


@dataclass
class RolloutLog:
    """A log as :func:`read_log` read it."""

    metadata: dict
    """The ``run`` metadata record, values decoded from JSON where they are JSON."""
    messages: list
    """(topic, schema name, log time ns, payload dict, channel metadata) per message, in file order."""
    report: LogReport
    """Whether the file was complete, what was skipped and lost."""
    repairs: list = field(default_factory=list)
    """The reports (:meth:`LogReport.as_dict`) of the damaged files that ``logs repair`` made
    this one from, from its ``repair`` metadata records: a repaired file is complete, but
    these say what its source had lost."""


def read_log(path: str | Path) -> RolloutLog:
    """Every recoverable message of a log, and the :class:`LogReport` of what could not be read:
    a file cut short (a killed run: no footer) reads up to its last complete chunk, a damaged
    chunk is skipped (only its messages are lost). Raises
    :class:`~torchrl_atc.record.recover.LogFormatError` (a ``ValueError``) for a file that is
    not MCAP at all."""
    scan = LogScan(path)
    log = RolloutLog({}, [], scan.report)
    for topic, schema, channel_meta, message in walk(scan, log):
        try:
            payload = json.loads(message.data)
        except ValueError:
            undecodable(scan.report)
            continue
        log.messages.append((topic, schema, message.log_time, payload, channel_meta))
    return log


def walk(scan: LogScan, log: RolloutLog):
    """The messages ``scan`` recovers, as (topic, schema name, channel metadata, ``Message``)
    with their payloads undecoded, in file order; the ``run`` and ``repair`` metadata records
    met on the way go into ``log``."""
    channels, schemas = {}, {}
    for record in scan.records():
        if isinstance(record, Message):
            yield (*channels[record.channel_id], record)
        elif isinstance(record, Channel):
            channels[record.id] = (record.topic, schemas.get(record.schema_id, ""), dict(record.metadata))
        elif isinstance(record, Schema):
            schemas[record.id] = record.name
        elif isinstance(record, Metadata) and record.name == "run":
            log.metadata = {k: maybe_json(v) for k, v in record.metadata.items()}
        elif isinstance(record, Metadata) and record.name == "repair":
            log.repairs.append(maybe_json(record.metadata.get("report", "{}")))


def undecodable(report: LogReport) -> None:
    """Count a recovered message whose payload does not decode as skipped, not read."""
    report.undecodable += 1
    report.messages -= 1


def read_records(path: str | Path):
    """(metadata dict, list of (topic, schema name, log time ns, payload dict, channel
    metadata)) of a file: :func:`read_log` without the report, which is a
    :class:`~torchrl_atc.record.recover.LogDamageWarning` when the file was cut short or damaged."""
    log = read_log(path)
    warn_damage(log.report)
    return log.metadata, log.messages


def warn_damage(report: LogReport) -> None:
    """A :class:`~torchrl_atc.record.recover.LogDamageWarning`, at the caller of the reader
    that calls this, when ``report`` says the file was cut short or damaged."""
    if not report.clean:
        warnings.warn(LogDamageWarning(report.headline()), stacklevel=3)


def maybe_json(value: str):
    """``value`` decoded from JSON where it is JSON, else as it is."""
    try:
        return json.loads(value)
    except (ValueError, TypeError):
        return value

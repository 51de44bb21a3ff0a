"""Rollout logs that can't lie: a flipped byte loses its own chunk only and says so, a cut
file reads up to its cut and says so, a file that is not MCAP is a one-line error, and
``logs repair`` makes a file indexed readers open. The log is a real recording of the
synthetic day, in small chunks so that it has many."""

import argparse
import json
import warnings

import pytest
from mcap.data_stream import ReadDataStream
from mcap.reader import make_reader
from mcap.records import Channel, Chunk, Message
from mcap.stream_reader import breakup_chunk

from torchrl_atc.cli.main import build_parser
from torchrl_atc.cli.main import main as cli
from torchrl_atc.envs import ATCEnv
from torchrl_atc.evaluation import fly_days
from torchrl_atc.modules.reference import ConstantAction
from torchrl_atc.record import (
    LogDamageWarning,
    LogFormatError,
    LogScan,
    RolloutRecorder,
    read_log,
    read_records,
    repair,
)


@pytest.fixture(scope="module")
def log(tmp_path_factory, synthetic_day):
    """(path, bytes, chunks): a complete recording in 16 KiB chunks; ``chunks`` lists each
    chunk's (offset, record length, keys of its messages) in file order, read with mcap's
    indexed reader, a message's key being (topic, log time)."""
    path = tmp_path_factory.mktemp("damage") / "run.mcap"
    env = ATCEnv(synthetic_day, split="validation", scenarios=[0, 1], num_scenarios=2, backend="inproc")
    with RolloutRecorder(path, {"policy": "speed_up", "seed": 0}, chunk_size=16 * 1024) as rec:
        fly_days(env, ConstantAction(2), seed=0, on_step=lambda td: rec.record(td, preset="medium"))
    env.close()
    chunks = []
    with open(path, "rb") as f:
        summary = make_reader(f).get_summary()
        topics = {c.id: c.topic for c in summary.channels.values()}
        for index in summary.chunk_indexes:
            f.seek(index.chunk_start_offset + 9)
            records = breakup_chunk(Chunk.read(ReadDataStream(f)), validate_crc=True)
            keys = {(topics[m.channel_id], m.log_time) for m in records if isinstance(m, Message)}
            chunks.append((index.chunk_start_offset, index.chunk_length, keys))
    assert len(chunks) >= 12 and sum(len(k) for *_, k in chunks) == summary.statistics.message_count
    return path, path.read_bytes(), chunks


def keys(log_read) -> set:
    return {(m[0], m[2]) for m in log_read.messages}


def scanned(path):
    """(message keys, report) of ``path`` as :class:`LogScan` reads it, without decoding the payloads."""
    scan, topics, out = LogScan(path), {}, set()
    for record in scan.records():
        if isinstance(record, Channel):
            topics[record.id] = record.topic
        elif isinstance(record, Message):
            out.add((topics[record.channel_id], record.log_time))
    return out, scan.report


# Where in a chunk record a byte is flipped (offsets from its opcode byte; the fields are
# opcode, length 8, start time 8, end time 8, uncompressed size 8, CRC 4, compression 4+4,
# data length 8, data), and what that costs.
FLIPS = {
    "opcode": (0, "mended"),                     # an unknown opcode, but a chunk's fields, CRC and all
    "length, low byte": (1, "mended"),           # the fields parse whole up to the next record
    "length, high byte": (6, "mended"),
    "start time": (9 + 2, "nothing"),            # covered by no CRC, used by no reader here
    "uncompressed size": (9 + 16, "nothing"),    # zstd's frame has its own
    "crc": (9 + 24, "mended"),                   # one byte off the content's CRC: the field is the damage
    "crc, two bytes": ((9 + 24, 9 + 25), "lost"),  # then the content cannot be told from the field
    "compression": (9 + 28 + 4 + 1, "lost"),
    "data length": (9 + 28 + 8 + 2, "lost"),
    "data, first byte": (9 + 28 + 8 + 8, "lost"),
    "data, middle": (None, "lost"),
    "data, last byte": (-1, "lost"),
}


@pytest.mark.parametrize("where", list(FLIPS))
def test_a_flipped_byte_loses_at_most_its_own_chunk_and_says_so(log, tmp_path, where):
    path, data, chunks = log
    every = set().union(*(k for *_, k in chunks))
    offset, length, lost = chunks[len(chunks) // 2]
    at, outcome = FLIPS[where]
    bad = bytearray(data)
    for at in (length // 2,) if at is None else at if isinstance(at, tuple) else (at,):
        bad[offset + at % length] ^= 0xFF
    (tmp_path / "flipped.mcap").write_bytes(bad)
    read = read_log(tmp_path / "flipped.mcap")
    report = read.report
    if outcome == "lost":
        assert keys(read) == every - lost  # that chunk's messages, not one more
        (damage,) = report.damage
        assert damage.offset == offset and damage.skipped == length and damage.chunk
        assert damage.messages == len(lost) and damage.exact  # counted by the message index after it
        assert report.messages_lost == len(lost) and report.lost_exact
        assert f"{len(lost)} messages lost" in report.headline()
    else:
        assert keys(read) == every
        assert report.messages_lost == 0
        if outcome == "mended":
            (damage,) = report.damage
            assert damage.skipped == 0 and damage.messages == 0 and "read whole" in damage.reason
        else:
            assert report.clean
    assert report.complete and read.metadata["policy"] == "speed_up"
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        read_records(tmp_path / "flipped.mcap")
    caught = [w.category for w in caught if issubclass(w.category, LogDamageWarning)]
    assert caught == ([] if outcome == "nothing" else [LogDamageWarning])


def test_a_flipped_byte_in_a_message_index_loses_no_message(log, tmp_path):
    path, data, chunks = log
    offset, length, _ = chunks[len(chunks) // 2]
    bad = bytearray(data)
    bad[offset + length + 9 + 2 + 1] ^= 0xFF  # the length of the entries of the first index after that chunk
    (tmp_path / "index.mcap").write_bytes(bad)
    read = read_log(tmp_path / "index.mcap")
    assert keys(read) == set().union(*(k for *_, k in chunks))
    (damage,) = read.report.damage
    assert damage.offset == offset + length and damage.record == "message index" and damage.messages == 0
    assert read.report.messages_lost == 0 and read.report.lost_exact


def test_damage_where_the_channels_were_defined(log, tmp_path):
    """The first chunk defines the schemas and channels: a complete file takes them from its
    summary, so only that chunk's messages are lost; a cut file has no summary, so the
    messages on those channels are skipped as orphans, and counted."""
    path, data, chunks = log
    every = set().union(*(k for *_, k in chunks))
    offset, length, lost = chunks[0]
    bad = bytearray(data)
    bad[offset + length // 2] ^= 0x55
    (tmp_path / "first.mcap").write_bytes(bad)
    read = read_log(tmp_path / "first.mcap")
    assert keys(read) == every - lost and read.report.messages_lost == len(lost)
    cut_at = chunks[-1][0]  # the last chunk and the summary cut away: no summary to fall back on
    (tmp_path / "first_cut.mcap").write_bytes(bad[:cut_at])
    report = read_log(tmp_path / "first_cut.mcap").report
    assert report.orphans > 0  # the channels defined in the first chunk
    assert report.messages + report.orphans == sum(len(k) for *_, k in chunks[1:-1])
    assert report.messages_lost == len(lost) + report.orphans and report.lost_exact
    assert "defined only in a damaged chunk" in report.headline()


def test_a_file_cut_anywhere_reads_up_to_its_cut(log, tmp_path):
    """Cut at many offsets (a killed writer, a partial copy): never a traceback, never taken
    for damage, exactly the messages of the chunks before the cut, more the later the cut."""
    path, data, chunks = log
    ends = [(o + n, chunk_keys) for o, n, chunk_keys in chunks]
    offsets = set(range(0, 40)) | set(range(len(data) - 120, len(data) + 1))
    offsets |= {o + d for o, n, _ in chunks[:4] + chunks[-2:] for d in (-1, 0, 1, 9, 40, n - 1, n, n + 1)}
    offsets |= set(range(40, len(data), len(data) // 60))
    previous, cut = -1, tmp_path / "cut.mcap"
    for i, k in enumerate(sorted(o for o in offsets if 0 <= o <= len(data))):
        cut.write_bytes(data[:k])
        if k < 8:
            with pytest.raises(LogFormatError, match="empty file|cut inside MCAP's 8-byte magic"):
                read_log(cut)
            continue
        found, report = scanned(cut)
        if i % 10 == 0:  # and every tenth through the whole reader, payloads decoded
            read = read_log(cut)
            assert keys(read) == found and read.report.messages == report.messages
        assert not report.damage, (k, report.describe())
        assert report.complete == (k == len(data)), k
        assert found == set().union(*(chunk_keys for end, chunk_keys in ends if end <= k)), k
        assert report.messages == len(found) >= previous
        previous = report.messages
        if not report.complete:
            assert report.cut_at is not None and "cut short" in report.headline()
    assert previous == len(set().union(*(k for *_, k in chunks)))


def test_a_tail_of_zeros_is_a_cut_and_a_tail_of_garbage_is_damage(log, tmp_path):
    """A crash can leave the space a file system gave the file unwritten (zeros): that is a cut,
    nothing lost in it; other bytes that are no record are damage whose loss is unknown."""
    path, data, chunks = log
    offset, length, _ = chunks[5]
    before = set().union(*(k for *_, k in chunks[:5]))
    (tmp_path / "zeros.mcap").write_bytes(data[:offset] + bytes(3000))
    read = read_log(tmp_path / "zeros.mcap")
    assert keys(read) == before and not read.report.damage and read.report.cut_record == "zero bytes"
    assert read.report.messages_lost == 0
    (tmp_path / "garbage.mcap").write_bytes(data[:offset] + b"no record here " * 200)
    read = read_log(tmp_path / "garbage.mcap")
    assert keys(read) == before and read.report.damage and read.report.messages_lost is None
    assert "an unknown number of messages lost" in read.report.headline()


@pytest.mark.parametrize("content", [b"", b"\x89MCA", b"hello, this is a text file\n", b"\x89PNG\r\n\x1a\n" + bytes(64),
                                     b"PK\x03\x04" + bytes(100)])
def test_a_file_that_is_not_mcap_is_a_one_line_error(tmp_path, capsys, content):
    path = tmp_path / "not_a_log.mcap"
    path.write_bytes(content)
    with pytest.raises(LogFormatError, match="not_a_log.mcap: .*not an MCAP log") as raised:
        read_log(path)
    assert isinstance(raised.value, ValueError)
    assert cli(["logs", "inspect", str(path)]) == 2
    out, err = capsys.readouterr()
    assert out == "" and err.count("\n") == 1 and str(path) in err
    assert cli(["logs", "repair", str(path), "-o", str(tmp_path / "out.mcap")]) == 2
    assert not (tmp_path / "out.mcap").exists()


def test_repair_makes_a_damaged_and_cut_file_open_in_an_indexed_reader(log, tmp_path, capsys):
    path, data, chunks = log
    every = set().union(*(k for *_, k in chunks))
    offset, length, lost = chunks[3]
    bad = bytearray(data)
    bad[offset + length // 3] ^= 0x01
    cut_at = chunks[-3][0] + chunks[-3][1] // 2  # inside a chunk, with the summary gone
    src, out = tmp_path / "broken.mcap", tmp_path / "broken.repaired.mcap"
    src.write_bytes(bad[:cut_at])
    with open(src, "rb") as f, pytest.raises(Exception):
        make_reader(f).get_summary()  # what Foxglove hits: no footer
    before = read_log(src)
    assert before.report.damage and before.report.cut_at is not None
    assert cli(["logs", "inspect", str(src), "--strict"]) == 1
    text = capsys.readouterr().out
    assert "cut short" in text and "damaged chunk" in text and f"{len(lost)} messages lost" in text
    assert cli(["logs", "repair", str(src)]) == 0  # the default OUT
    assert "wrote" in capsys.readouterr().out and out.exists()
    assert cli(["logs", "repair", str(src)]) == 2  # OUT exists: not without --force
    assert "--force" in capsys.readouterr().err
    assert cli(["logs", "repair", str(src), "-o", str(out), "--force"]) == 0
    capsys.readouterr()
    with open(out, "rb") as f:
        reader = make_reader(f)
        summary = reader.get_summary()
        indexed = [(c.topic, m.log_time, m.data) for _, c, m in reader.iter_messages()]
        assert summary.statistics.message_count == len(indexed) == before.report.messages
        assert {c.topic for c in summary.channels.values()} >= {k[0] for k in keys(before)}
        assert {m.name for m in reader.iter_metadata()} == {"run", "repair"}
    after = read_log(out)
    assert after.report.clean and after.metadata == before.metadata
    payloads = {(m[0], m[2]): m[3] for m in before.messages}
    assert {(t, ns): json.loads(d) for t, ns, d in indexed} == payloads == {(m[0], m[2]): m[3] for m in after.messages}
    assert keys(after) < every - lost
    assert after.repairs[0]["messages_lost"] == before.report.messages_lost  # the repaired file remembers
    assert cli(["logs", "inspect", str(out), "--strict", "--json"]) == 0
    assert "repaired" in json.loads(capsys.readouterr().out)
    with pytest.raises(ValueError, match="must not overwrite"):
        repair(out, out, overwrite=True)


def test_every_logs_option_has_a_help_text():
    def commands(parser):
        return next(a for a in parser._actions if isinstance(a, argparse._SubParsersAction)).choices

    commands = commands(commands(build_parser())["logs"])
    assert {"inspect", "plot", "repair"} <= set(commands)
    for name, command in commands.items():
        for action in command._actions:
            assert action.help, f"logs {name} {action.dest}"

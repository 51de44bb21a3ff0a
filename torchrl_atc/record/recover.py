"""Reading MCAP logs that were cut short or damaged, saying what was lost, and repairing them.

Why this walks the records itself rather than only calling ``mcap``'s readers:

- ``mcap.stream_reader.StreamReader`` raises at the first damaged record and cannot go on
  (the reader here used to catch that and silently drop the rest of the file: one flipped
  byte in the middle chunk lost half the messages);
- it skips a record whose opcode it does not know without a word (a flipped opcode byte
  drops a chunk silently);
- its field readers take what a read returns (a string or a chunk's data cut short passes
  as shorter) and a record's declared length only sizes the padding it skips, so it cannot
  tell where a damaged record ends, nor find where the next one starts;
- the indexed reader (``mcap.reader.make_reader``, and ``@mcap/core`` as Foxglove uses it)
  starts from the footer and summary, which a killed writer never wrote.

So :class:`LogScan` frames the records by hand, but parses each one with the library's own
``mcap.records`` readers (chunks with ``mcap.stream_reader.breakup_chunk``, their CRC
checked), and writes by hand only what the library lacks: framing bounded by each record's
declared length (:class:`_View`), the forward scan for the next valid record after a damaged
one (:meth:`LogScan._resync`), and the accounting of what was lost (:class:`LogReport`).
:func:`repair` rewrites what was recovered with ``mcap.writer.Writer``, summary and footer
included.
"""

from __future__ import annotations

import json
import os
import re
import struct
import zlib
from dataclasses import asdict, dataclass, field
from pathlib import Path

from mcap.data_stream import ReadDataStream
from mcap.exceptions import EndOfFile
from mcap.opcode import Opcode
from mcap.records import (Attachment, AttachmentIndex, Channel, Chunk, ChunkIndex, DataEnd, Footer, Header, Message,
                          MessageIndex, Metadata, MetadataIndex, Schema, Statistics, SummaryOffset)
from mcap.stream_reader import CRCValidationError, breakup_chunk

MAGIC = b"\x89MCAP0\r\n"
"""The 8 bytes an MCAP file starts and ends with."""

_READERS = {
    Opcode.HEADER: lambda s, n: Header.read(s), Opcode.FOOTER: lambda s, n: Footer.read(s),
    Opcode.SCHEMA: lambda s, n: Schema.read(s), Opcode.CHANNEL: lambda s, n: Channel.read(s),
    Opcode.MESSAGE: Message.read, Opcode.CHUNK: lambda s, n: Chunk.read(s),
    Opcode.MESSAGE_INDEX: lambda s, n: MessageIndex.read(s), Opcode.CHUNK_INDEX: lambda s, n: ChunkIndex.read(s),
    Opcode.ATTACHMENT: lambda s, n: Attachment.read(s), Opcode.ATTACHMENT_INDEX: lambda s, n: AttachmentIndex.read(s),
    Opcode.STATISTICS: lambda s, n: Statistics.read(s), Opcode.METADATA: lambda s, n: Metadata.read(s),
    Opcode.METADATA_INDEX: lambda s, n: MetadataIndex.read(s), Opcode.SUMMARY_OFFSET: lambda s, n: SummaryOffset.read(s),
    Opcode.DATA_END: lambda s, n: DataEnd.read(s),
}
_DATA = frozenset({Opcode.SCHEMA, Opcode.CHANNEL, Opcode.MESSAGE, Opcode.CHUNK, Opcode.MESSAGE_INDEX,
                   Opcode.ATTACHMENT, Opcode.METADATA, Opcode.DATA_END})
"""Records the data section may hold."""
_SUMMARY = frozenset({Opcode.SCHEMA, Opcode.CHANNEL, Opcode.STATISTICS, Opcode.CHUNK_INDEX, Opcode.ATTACHMENT_INDEX,
                      Opcode.METADATA_INDEX, Opcode.SUMMARY_OFFSET, Opcode.FOOTER})
"""Records the summary section may hold (the footer closes it)."""
_HEADER = frozenset({Opcode.HEADER})
"""The first record."""
_RESYNC = _DATA | _SUMMARY
"""Where a resynchronisation may land: any record but the header."""
_COMPRESSIONS = ("", "zstd", "lz4")
_MAX_UNCOMPRESSED = 1 << 32
"""A chunk claiming more uncompressed bytes is damaged (the writers here write 256 KiB)."""
_FOOTER_BYTES = 1 + 8 + 20


def _notes(*notes: str | None) -> str | None:
    return "; ".join(n for n in notes if n) or None


def _kind(opcode: int) -> str:
    try:
        return Opcode(opcode).name.lower().replace("_", " ")
    except ValueError:
        return f"unknown opcode 0x{opcode:02x}"


class LogFormatError(ValueError):
    """The file is not an MCAP log at all: empty, another format, or cut inside its magic."""


class LogDamageWarning(UserWarning):
    """A log was read, but it was cut short or damaged; its :class:`LogReport` says what was lost."""


class _Bad(Exception):
    """A record that does not parse, or does not belong where it is."""


@dataclass
class Damage:
    """A stretch of the file that was skipped, or a record that was read despite a damaged field."""

    offset: int
    """Where the damaged record starts."""
    skipped: int
    """Bytes skipped to the next valid record (0: the record was read whole, see ``reason``)."""
    record: str
    """What the damaged record claims to be ("chunk", "metadata", "unknown opcode 0xf9", ...)."""
    reason: str
    """Why it was rejected."""
    messages: int | None = None
    """Messages lost with it (None: unknown)."""
    exact: bool = False
    """Whether ``messages`` was counted (from the message index records that follow a chunk,
    or 0 for a record that holds none), rather than estimated from the bytes skipped."""
    chunk: bool = False
    """Whether a chunk was lost (its opcode said so, or its message index followed)."""


@dataclass
class LogReport:
    """What :class:`LogScan` found in a file: what was read, what was skipped, and whether
    indexed readers (Foxglove, ``mcap.reader.make_reader``) can open it."""

    path: str
    size: int = 0
    complete: bool = False
    """The data section, summary, footer and closing magic are all there."""
    messages: int = 0
    """Messages recovered (on a known channel, decodable)."""
    chunks: int = 0
    """Chunks read whole."""
    damage: list[Damage] = field(default_factory=list)
    cut_at: int | None = None
    """Where the readable records end when the file was cut short (no footer or closing magic)."""
    cut_record: str | None = None
    """The kind of the partial record at the end of a cut file, if the cut fell inside one."""
    cut_bytes: int = 0
    """The bytes of that partial record present."""
    cut_messages: int | None = 0
    """Messages estimated lost in that partial record (None: unknown). Messages a killed
    writer still held in memory (its unfinished chunk) never reached the file and are not
    counted here."""
    cut_in_summary: bool = False
    """The cut fell after the data section: every message was there."""
    orphans: int = 0
    """Messages skipped because their channel was defined only in a damaged chunk."""
    undecodable: int = 0
    """Messages whose payload did not decode (counted by the caller that decodes them)."""
    expected_messages: int | None = None
    """The message count of the file's own summary, when it has a sound one."""
    summary_problem: str | None = None
    """Why the summary section could not be used, when the file has a footer but a bad summary."""
    chunk_bytes: int = 0
    """Bytes of the chunks read whole (for estimates)."""

    @property
    def damaged(self) -> bool:
        return bool(self.damage or self.orphans or self.undecodable or self.summary_problem)

    @property
    def clean(self) -> bool:
        """Complete and undamaged."""
        return self.complete and not self.damaged

    @property
    def messages_lost(self) -> int | None:
        """Messages the file held that were not recovered: counted from the summary's
        statistics when the file has them, else the sum of what each damage lost (None when
        one of them is unknown)."""
        if self.expected_messages is not None and self.expected_messages >= self.messages:
            return self.expected_messages - self.messages
        parts = [d.messages for d in self.damage] + [self.cut_messages, self.orphans, self.undecodable]
        return None if None in parts else sum(parts)

    @property
    def lost_exact(self) -> bool:
        """Whether :attr:`messages_lost` is a count rather than an estimate."""
        if self.expected_messages is not None and self.expected_messages >= self.messages:
            return True
        return all(d.exact for d in self.damage) and self.cut_messages == 0

    def _lost_text(self) -> str:
        lost = self.messages_lost
        if lost is None:
            return "an unknown number of messages lost"
        return f"{'' if self.lost_exact else '~'}{lost:,} message{'s' * (lost != 1)} lost"

    def headline(self) -> str:
        """One line: complete, cut short and/or damaged, and what was recovered."""
        name = Path(self.path).name
        read = f"{self.messages:,} messages recovered from {self.chunks:,} chunks"
        if self.clean:
            return f"{name}: complete, {self.messages:,} messages in {self.chunks:,} chunks"
        parts = []
        if self.cut_at is not None:
            parts.append(f"cut short at byte {self.cut_at:,} of {self.size:,}"
                         + (" after its data section" if self.cut_in_summary else "")
                         + (" (inside its closing magic)" if self.cut_record == "closing magic"
                            else " (no footer: the writer did not close it)"))
        skipped = [d for d in self.damage if d.skipped]
        if skipped:
            chunks = sum(d.chunk for d in skipped)
            parts.append(f"damaged: {len(skipped)} stretch{'es' * (len(skipped) != 1)} of "
                         f"{sum(d.skipped for d in skipped):,} bytes skipped"
                         + (f" ({chunks} chunk{'s' * (chunks != 1)})" if chunks else ""))
        mended = len(self.damage) - len(skipped)
        if mended:
            parts.append(f"{mended} record{'s' * (mended != 1)} with a damaged length, opcode or CRC field, read whole")
        if self.orphans:
            parts.append(f"{self.orphans:,} messages on channels defined only in a damaged chunk")
        if self.undecodable:
            parts.append(f"{self.undecodable:,} messages that do not decode")
        if self.summary_problem:
            parts.append(f"summary unusable ({self.summary_problem})")
        tail = "" if self.complete else "; indexed readers (Foxglove) need `torchrl-atc logs repair`"
        return f"{name}: {'; '.join(parts)}; {read}, {self._lost_text()}{tail}"

    def describe(self) -> list[str]:
        """A line per problem (none for a clean file)."""
        lines = []
        for d in self.damage:
            where = f"bytes {d.offset:,}-{d.offset + d.skipped:,} ({d.skipped:,} bytes skipped)" if d.skipped else \
                f"byte {d.offset:,} (nothing skipped)"
            if d.messages is None:
                lost = "messages lost: unknown"
            elif d.exact:
                lost = f"{d.messages:,} messages lost" + (" (counted by the message index after it)" if d.chunk else "")
            elif d.chunk:
                lost = f"at least {d.messages:,} messages lost (part of the message index after it is damaged too)"
            else:
                lost = f"~{d.messages:,} messages lost (estimated from its size)"
            lines.append(f"damaged {d.record} at {where}: {d.reason}; {lost}")
        if self.cut_at is not None:
            what = "the file ends between two records" if not self.cut_record else \
                f"the file ends with {self.cut_bytes:,} bytes that are no MCAP record" if self.cut_record == "unreadable" \
                else f"the file ends with {self.cut_bytes:,} zero bytes, never written" if self.cut_record == "zero bytes" \
                else f"the file ends {self.cut_bytes:,} bytes into its {self.cut_record}" \
                if self.cut_record == "closing magic" else f"the file ends {self.cut_bytes:,} bytes into a {self.cut_record} record"
            lost = "" if not self.cut_bytes else (
                "; messages in it: unknown" if self.cut_messages is None else
                f"; ~{self.cut_messages:,} messages in it lost" if self.cut_messages else "; no messages in it")
            lines.append(f"cut short at byte {self.cut_at:,}: {what}{lost}"
                         + ("" if self.cut_in_summary else "; messages a killed writer still held were never written"))
        if self.orphans:
            lines.append(f"{self.orphans:,} messages skipped: their channel was defined only in a damaged chunk")
        if self.undecodable:
            lines.append(f"{self.undecodable:,} messages skipped: their payload does not decode")
        if self.summary_problem:
            lines.append(f"summary section unusable: {self.summary_problem} (the data section was read instead)")
        return lines

    def as_dict(self) -> dict:
        out = {k: v for k, v in asdict(self).items() if k not in ("chunk_bytes",)}
        out.update(clean=self.clean, messages_lost=self.messages_lost, lost_exact=self.lost_exact,
                   headline=self.headline(), problems=self.describe())
        return out


class _View:
    """A stream over one record's bytes that raises at a short read. ``mcap``'s field readers
    take whatever a read returns, so without this a string or a chunk's data cut short by a
    damaged length would pass as a shorter one."""

    __slots__ = ("_mv", "_at")

    def __init__(self, mv: memoryview):
        self._mv, self._at = mv, 0

    def read(self, n: int) -> bytes:
        out = self._mv[self._at:self._at + n]
        if len(out) != n:
            raise EndOfFile()
        self._at += n
        return out.tobytes()


def check_magic(path: str | Path, head: bytes, size: int) -> None:
    """Raise :class:`LogFormatError` unless ``head`` (a file's first bytes) is MCAP's magic."""
    if size == 0:
        raise LogFormatError(f"{path}: empty file (0 bytes), not an MCAP log")
    if head[:8] != MAGIC:
        if len(head) < 8 and MAGIC.startswith(head):
            raise LogFormatError(f"{path}: {size} bytes, cut inside MCAP's 8-byte magic: not an MCAP log")
        raise LogFormatError(f"{path}: not an MCAP log (it starts with {head[:8]!r}, an MCAP file with {MAGIC!r})")


class LogScan:
    """The records of an MCAP file in order, read past damage, and what was found (:attr:`report`).

    :meth:`records` yields the header, schemas, channels, messages, metadata and attachments
    of the data section (chunks broken up into their records); a message whose channel the
    damage took is resolved from the summary when the file has one, else skipped (counted as
    an orphan). Raises :class:`LogFormatError` for a file that is not MCAP at all.

    On a record that does not parse (CRC, compression, framing, an opcode that has no place
    there), the scan goes on at the first later offset where a whole valid record starts,
    found by scanning forward (:meth:`_resync`); when none does, the file was cut there. The
    message index records a writer puts after each chunk count the messages a skipped chunk
    held. A record whose declared length is wrong but whose fields parse whole to a valid
    next record is read (a flipped length byte loses nothing).
    """

    def __init__(self, path: str | Path):
        self.path = str(path)
        self.report = LogReport(self.path)
        self.header: Header | None = None
        self.schemas: dict[int, Schema] = {}
        self.channels: dict[int, Channel] = {}
        self._summary_schemas: dict[int, Schema] = {}
        self._summary_channels: dict[int, Channel] = {}
        self._cut_declared: int | None = None
        self._unknown: list[Damage] = []  # damages whose messages cannot be estimated
        self._crc_note: str | None = None  # set by _check when a chunk's CRC field, not its content, is damaged

    # -- framing --------------------------------------------------------------------------

    def _parse(self, pos: int, stop: int, opcode: int | None = None):
        """The record at ``pos`` parsed from at most the bytes before ``stop`` (as an ``opcode``
        record, by default the one it says): (record, its end)."""
        opcode = self._buf[pos] if opcode is None else opcode
        reader = _READERS.get(opcode)
        if reader is None:
            raise _Bad(f"{_kind(opcode)}, not an MCAP record")
        (length,) = struct.unpack_from("<Q", self._buf, pos + 1)
        view = _View(self._mv[pos + 9:stop])
        stream = ReadDataStream(view)
        try:
            record = reader(stream, length)
        except (EndOfFile, struct.error, UnicodeDecodeError, ValueError, OverflowError, MemoryError) as exc:
            raise _Bad(f"its fields do not parse ({type(exc).__name__})") from None
        return record, pos + 9 + stream.count

    def _check(self, record, opcode: int):
        """Raise :class:`_Bad` for a parsed record that cannot be sound; a chunk's records, CRC
        checked (:attr:`_crc_note` then says whether its CRC field was the damage)."""
        self._crc_note = None
        if opcode == Opcode.CHUNK:
            if record.compression not in _COMPRESSIONS:
                raise _Bad(f"unknown compression {record.compression[:20]!r}")
            if record.uncompressed_size > _MAX_UNCOMPRESSED:
                raise _Bad(f"implausible uncompressed size {record.uncompressed_size:,}")
            try:
                return breakup_chunk(record, validate_crc=True)
            except CRCValidationError as exc:
                # A damaged CRC field differs from the content's CRC in the damaged byte only; damaged
                # content gives an unrelated CRC, which agrees with the stored one in three of its four
                # bytes by chance once in 4 million. So one byte off: the field is the damage.
                if sum(b != 0 for b in (exc.expected ^ exc.actual).to_bytes(4, "little")) != 1:
                    raise _Bad("its CRC fails") from None
                self._crc_note = (f"its CRC field is damaged (0x{exc.expected:08x}, one byte off the CRC of its "
                                  f"content, 0x{exc.actual:08x}), its content read whole")
                return breakup_chunk(record, validate_crc=False)
            except Exception as exc:  # the decompressor's or a record reader's error: the chunk is lost all the same
                name = type(exc).__name__
                raise _Bad(f"it does not decompress ({name})" if "zstd" in name.lower() or "lz4" in name.lower()
                           or "LZ4" in str(exc) else f"its records do not read ({name})") from None
        if opcode == Opcode.MESSAGE and record.channel_id not in self.channels and \
                record.channel_id not in self._summary_channels:
            raise _Bad(f"a message on channel {record.channel_id}, which no channel record defines")
        return None

    def _record_at(self, pos: int, allowed: frozenset):
        """(record, end, chunk records or None, opcode, note) of a valid record at ``pos``, or
        :class:`_Bad`. ``note`` says when the record's declared length or opcode was wrong but
        its fields read whole (``opcode`` is then what it was read as)."""
        buf, size = self._buf, self._size
        opcode = buf[pos]
        if opcode not in _READERS and Opcode.CHUNK in allowed:
            found = self._as_chunk(pos)
            if found is not None:  # the opcode byte is the damage
                record, end = found
                inner, crc = self._check(record, Opcode.CHUNK), self._crc_note
                return record, end, inner, Opcode.CHUNK, _notes(
                    f"its opcode (0x{opcode:02x}) is damaged, but its fields read whole as a chunk's", crc)
        if opcode not in allowed:
            where = "before the data section" if allowed is _HEADER else \
                "in the summary section" if allowed is _SUMMARY else "in the data section"
            raise _Bad(f"a {_kind(opcode)} record {where}" if opcode in _READERS else f"{_kind(opcode)}")
        (length,) = struct.unpack_from("<Q", buf, pos + 1)
        end = pos + 9 + length
        problem = None
        if end > size:
            problem = f"its length ({length:,}) runs past the end of the file"
        else:
            try:
                record, used = self._parse(pos, end)
            except _Bad as bad:
                problem = str(bad)
            else:
                inner, crc = self._check(record, opcode), self._crc_note
                if used == end or self._starts_record(end):
                    return record, end, inner, opcode, _notes(crc)  # whole, or followed by padding
                problem = f"its fields end {end - used:,} bytes before its declared length"
        if opcode == Opcode.MESSAGE:  # a message's data runs to its declared end: nothing to mend
            raise _Bad(problem)
        try:  # the length field itself may be the damage: parse the fields unbounded
            record, used = self._parse(pos, size)
        except _Bad:
            raise _Bad(problem) from None
        if used == end or not self._starts_record(used):
            raise _Bad(problem)
        inner, crc = self._check(record, opcode), self._crc_note
        return record, used, inner, opcode, _notes(
            f"its declared length ({length:,}) is wrong, but its fields read whole ({used - pos - 9:,} bytes)", crc)

    def _as_chunk(self, pos: int):
        """(chunk, end) when the record at ``pos``, whatever its opcode, has a chunk's fields
        exactly to its declared end, else None."""
        (length,) = struct.unpack_from("<Q", self._buf, pos + 1)
        end = pos + 9 + length
        if end > self._size:
            return None
        try:
            record, used = self._parse(pos, end, Opcode.CHUNK)
        except _Bad:
            return None
        return (record, end) if used == end and record.compression in _COMPRESSIONS else None

    def _starts_record(self, p: int) -> bool:
        """Whether a whole valid record starts at ``p``, followed by the end of the file or the
        plausible start of another (its opcode known, its length within the file or cut by its end)."""
        if p >= self._size or self._buf[p] not in _RESYNC:
            return False
        try:
            _, end = self._record_at_strict(p)
        except _Bad:
            return False
        return end == self._size or self._plausible(end)

    def _record_at_strict(self, p: int):
        opcode = self._buf[p]
        if self._size - p < 9:
            raise _Bad("cut")
        (length,) = struct.unpack_from("<Q", self._buf, p + 1)
        end = p + 9 + length
        if end > self._size:
            raise _Bad("past the end")
        record, used = self._parse(p, end)
        if used != end:
            raise _Bad("padding")
        self._check(record, opcode)
        return record, end

    def _plausible(self, p: int, opcodes: frozenset = _RESYNC) -> bool:
        if self._buf[p] not in opcodes:
            return False
        if self._size - p < 9:
            return True  # a record header cut by the end of the file
        (length,) = struct.unpack_from("<Q", self._buf, p + 1)
        return length < max(self._size, 1 << 32)  # a cut record is longer than what is left, but not absurdly

    def _resync(self, pos: int) -> int | None:
        """The first offset after ``pos`` where a whole valid record starts, or None. Candidates
        are found with one regular expression (a record opcode followed by a length small enough
        for the file: its high bytes zero), so a scan through random compressed bytes is quick;
        each is then parsed and checked (a chunk's CRC) like any record, and must be followed by
        the end of the file or another plausible record."""
        for m in self._candidates.finditer(self._buf, pos + 1):
            if self._starts_record(m.start()):
                return m.start()
        return None

    # -- the summary ----------------------------------------------------------------------

    def _read_summary(self) -> None:
        """Schemas, channels and statistics of a complete file's summary section, when its CRC holds."""
        buf, size, r = self._buf, self._size, self.report
        fpos = size - 8 - _FOOTER_BYTES
        if fpos < 8 or buf[size - 8:] != MAGIC or buf[fpos] != Opcode.FOOTER:
            return
        try:
            footer, _ = self._parse(fpos, fpos + _FOOTER_BYTES)
        except _Bad:
            return
        start = footer.summary_start
        if start == 0:
            return
        if not 8 < start <= fpos:
            r.summary_problem = f"the footer's summary offset {start:,} is outside the file"
            return
        if footer.summary_crc:
            crc = zlib.crc32(self._mv[start:fpos + 1 + 8 + 8 + 8])
            if crc != footer.summary_crc:
                r.summary_problem = "its CRC fails"
                return
        pos = start
        while pos < fpos:
            try:
                record, pos = self._record_at_strict(pos)
            except _Bad as bad:
                r.summary_problem = f"a record at byte {pos:,} does not parse ({bad})"
                return
            if isinstance(record, Schema):
                self._summary_schemas[record.id] = record
            elif isinstance(record, Channel):
                self._summary_channels[record.id] = record
            elif isinstance(record, Statistics):
                r.expected_messages = record.message_count

    # -- the walk -------------------------------------------------------------------------

    def records(self):
        """The data section's records, in file order (see the class docstring)."""
        with open(self.path, "rb") as f:
            data = f.read()
        check_magic(self.path, data[:8], len(data))
        self._buf, self._mv, self._size = data, memoryview(data), len(data)
        self.report.size = self._size
        low = max(1, (self._size.bit_length() + 7) // 8)
        opcodes = b"".join(re.escape(bytes([o])) for o in sorted(_RESYNC))
        self._candidates = re.compile(b"[" + opcodes + b"](?=.{%d}\x00{%d})" % (low, 8 - low), re.DOTALL)
        self._read_summary()
        try:
            yield from self._walk()
            self._finish()
        finally:
            self._buf = self._mv = None

    def _walk(self):
        r, size = self.report, self._size
        pos, allowed = 8, _HEADER
        lost_to: Damage | None = None  # the damage that the message index records right after belong to
        short: list[Damage] = []  # damages whose message index was damaged too: counted as a lower bound
        while True:
            if size - pos < 9:  # the end of the file, or a record header cut by it, before the footer
                if lost_to is not None:  # the index of a skipped chunk may go on past the cut
                    short.append(lost_to)
                    lost_to.exact = False
                self._cut(pos, allowed)
                return
            opcode = self._buf[pos]
            try:
                record, end, inner, opcode, note = self._record_at(pos, allowed)
            except _Bad as bad:
                nxt = self._resync(pos)
                if nxt is None:
                    if lost_to is not None:  # cut inside the index of a skipped chunk: it counted too few
                        short.append(lost_to)
                        lost_to.exact = False
                    self._cut(pos, allowed)
                    return
                (length,) = struct.unpack_from("<Q", self._buf, pos + 1)
                own = nxt == pos + 9 + length  # the skip ends where the damaged record said it did
                holds_none = opcode in _READERS and opcode not in (Opcode.CHUNK, Opcode.MESSAGE) and own
                chunk = opcode == Opcode.CHUNK or opcode not in _READERS and self._as_chunk(pos) is not None
                damage = Damage(pos, nxt - pos, _kind(opcode), str(bad), messages=0 if holds_none else None,
                                exact=holds_none, chunk=chunk)
                r.damage.append(damage)
                if not own:  # the skip may have taken index records with it: what the rest count is a lower bound
                    short.append(damage)
                if lost_to is not None:  # the message index of a skipped chunk is damaged too: it counts too few
                    lost_to.exact = False
                    short.append(lost_to)
                    if opcode == Opcode.MESSAGE_INDEX:
                        damage = lost_to  # the index records after this one still count that chunk's messages
                # the message index records right after count its messages, if it was a chunk
                lost_to = damage if chunk or damage is lost_to else None
                allowed = _SUMMARY if self._buf[nxt] in _SUMMARY - _DATA else _DATA
                pos = nxt
                continue
            if note:
                r.damage.append(Damage(pos, 0, _kind(opcode), note, messages=0, exact=True))
            start, pos = pos, end
            if opcode == Opcode.MESSAGE_INDEX:
                if lost_to is not None:  # the index of a chunk that was skipped: it counts what was lost
                    lost_to.messages = (lost_to.messages or 0) + len(record.records)
                    lost_to.chunk = True
                    lost_to.exact = not any(d is lost_to for d in short)
                continue
            lost_to = None
            if opcode == Opcode.HEADER:
                self.header = record
                allowed = _DATA
                yield record
            elif opcode == Opcode.CHUNK:
                r.chunks += 1
                r.chunk_bytes += end - start
                yield from self._resolved(inner)
            elif opcode == Opcode.DATA_END:
                allowed = _SUMMARY
            elif opcode == Opcode.FOOTER:
                tail = self._buf[end:end + 8]
                if tail == MAGIC:
                    r.complete = True
                else:
                    self._cut(end, _SUMMARY, partial=len(tail), kind="closing magic")
                return
            elif allowed is _DATA:
                yield from self._resolved((record,))

    def _resolved(self, records):
        """``records`` with the schemas and channels of their messages first; a message whose
        channel is unknown is taken from the summary, or skipped as an orphan."""
        for record in records:
            if isinstance(record, Message):
                if record.channel_id not in self.channels:
                    channel = self._summary_channels.get(record.channel_id)
                    if channel is None:
                        self.report.orphans += 1
                        continue
                    if channel.schema_id and channel.schema_id not in self.schemas and \
                            channel.schema_id in self._summary_schemas:
                        self.schemas[channel.schema_id] = self._summary_schemas[channel.schema_id]
                        yield self.schemas[channel.schema_id]
                    self.channels[channel.id] = channel
                    yield channel
                self.report.messages += 1
            elif isinstance(record, Channel):
                self.channels[record.id] = record
            elif isinstance(record, Schema):
                self.schemas[record.id] = record
            yield record

    def _cut(self, pos: int, allowed, partial: int | None = None, kind: str | None = None) -> None:
        """The file ends at ``pos`` without its footer: record what the partial record there held."""
        r = self.report
        r.cut_at = pos
        r.cut_in_summary = allowed is _SUMMARY
        r.cut_bytes = self._size - pos if partial is None else partial
        if not r.cut_bytes:
            return
        opcode = self._buf[pos] if pos < self._size else None
        r.cut_record = kind or (_kind(opcode) if opcode is not None else None)
        if kind is None and not self._plausible(pos, _RESYNC | _HEADER):  # not a record a writer was cut in
            r.cut_messages = 0
            if not self._buf[pos:].strip(b"\0"):  # space a file system gave the file but nothing was written to
                r.cut_record = "zero bytes"
                return
            r.cut_record = "unreadable"  # damage: what it held is unknown
            r.damage.append(Damage(pos, r.cut_bytes, _kind(opcode), "the bytes to the end of the file are no "
                                   "MCAP record", messages=None, chunk=False))
            self._unknown.append(r.damage[-1])
            return
        if opcode == Opcode.CHUNK and not r.cut_in_summary:
            declared = struct.unpack_from("<Q", self._buf, pos + 1)[0] if self._size - pos >= 9 else None
            if declared is not None and declared < self._size * 4:
                r.cut_messages, self._cut_declared = None, declared + 9  # estimated in _finish
            else:
                r.cut_messages = None
        elif r.cut_in_summary or opcode in (Opcode.MESSAGE_INDEX, Opcode.DATA_END, Opcode.METADATA, Opcode.SCHEMA,
                                            Opcode.CHANNEL):
            r.cut_messages = 0
        else:
            r.cut_messages = None

    def _finish(self) -> None:
        """Estimate the messages of skipped stretches that no message index counted, now that
        every whole chunk gives the rate; and of the partial chunk a cut file ends with."""
        r = self.report
        for d in r.damage:
            if d.messages is None and not any(d is u for u in self._unknown):
                d.messages = self._estimate(d.skipped)
        if self._cut_declared is not None:
            r.cut_messages = self._estimate(self._cut_declared)

    def _estimate(self, nbytes: int) -> int | None:
        """Messages in ``nbytes`` of chunks, at the rate of the chunks read whole."""
        r = self.report
        if not r.chunk_bytes:
            return None
        return round(nbytes * r.messages / r.chunk_bytes)


def repair(src: str | Path, dst: str | Path, chunk_size: int = 256 * 1024, overwrite: bool = False) -> dict:
    """Rewrite every record :class:`LogScan` recovers from ``src`` (header, schemas, channels,
    messages, metadata, attachments) into a complete MCAP file ``dst``, with summary and
    footer, so indexed readers open it. Adds a ``repair`` metadata record that says what was
    lost. Written to a temporary file first, then moved into place. Returns the read
    :class:`LogReport` (``report``) and the counts written."""
    from mcap.reader import make_reader
    from mcap.writer import CompressionType, Writer

    src, dst = Path(src), Path(dst)
    if dst.exists():
        if src.exists() and os.path.samefile(src, dst):
            raise ValueError(f"{dst}: the repaired file must not overwrite the file it is read from")
        if not overwrite:
            raise ValueError(f"{dst} exists (pass --force to overwrite it)")
    scan = LogScan(src)
    counts = {"messages": 0, "schemas": 0, "channels": 0, "metadata": 0, "attachments": 0}
    schema_ids: dict[int, int] = {}
    channel_ids: dict[int, int] = {}
    tmp = dst.with_name(dst.name + ".part")
    dst.parent.mkdir(parents=True, exist_ok=True)
    try:
        with open(tmp, "wb") as f:
            writer = Writer(f, chunk_size=chunk_size, compression=CompressionType.ZSTD)
            started = False
            for record in scan.records():
                if not started:
                    header = record if isinstance(record, Header) else Header("", "torchrl-atc (repaired)")
                    writer.start(profile=header.profile, library=header.library)
                    started = True
                if isinstance(record, Schema) and record.id not in schema_ids:
                    schema_ids[record.id] = writer.register_schema(record.name, record.encoding, record.data)
                    counts["schemas"] += 1
                elif isinstance(record, Channel) and record.id not in channel_ids:
                    channel_ids[record.id] = writer.register_channel(record.topic, record.message_encoding,
                                                                     schema_ids.get(record.schema_id, 0),
                                                                     dict(record.metadata))
                    counts["channels"] += 1
                elif isinstance(record, Message):
                    writer.add_message(channel_ids[record.channel_id], record.log_time, record.data,
                                       record.publish_time, record.sequence)
                    counts["messages"] += 1
                elif isinstance(record, Metadata):
                    writer.add_metadata(record.name, dict(record.metadata))
                    counts["metadata"] += 1
                elif isinstance(record, Attachment):
                    writer.add_attachment(record.create_time, record.log_time, record.name, record.media_type,
                                          record.data)
                    counts["attachments"] += 1
            if not started:
                writer.start(profile="", library="torchrl-atc (repaired)")
            report = scan.report
            writer.add_metadata("repair", {"source": str(src), "source_bytes": str(report.size),
                                           "report": json.dumps(report.as_dict(), default=str)})
            writer.finish()
        with open(tmp, "rb") as f:  # what indexed readers see: the summary must count every message written
            stats = make_reader(f).get_summary().statistics
        if stats.message_count != counts["messages"]:
            raise RuntimeError(f"{tmp}: the rewritten summary counts {stats.message_count} messages, "
                               f"{counts['messages']} were written")
        os.replace(tmp, dst)
    finally:
        if tmp.exists():
            tmp.unlink()
    return {"report": scan.report, "out": str(dst), **counts}

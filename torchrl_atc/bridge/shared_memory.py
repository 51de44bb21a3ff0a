"""Replies through shared memory, for a client on the server's own machine (ipc).

A STEP reply of 16 ELSA scenarios is 0.52 MB, one of all of Europe 0.32 MB. Through NNG's ipc
transport a message that size costs 1-3 ms (an echo server with 1 MB replies and 2 ms of work
a request paid 1.8 ms a round trip on the 2-core development machine, 0.4 ms for 60 KB): the
socket's buffer takes a piece of it at a time, and every piece wakes NNG's threads on both
sides. So a client whose server shares its machine asks, in CONFIGURE, for its session's
replies by shared memory:

1. The server makes the session's POSIX shared memory segment and names it in the CONFIGURE
   reply (``"shared_memory_segment": NAME``). The client maps it; where it cannot (another machine's
   or container's ``/dev/shm``), it says nothing and every reply stays inline.
2. Every later request of the client says which segment it has mapped (meta
   ``shared_memory_mapped``). The first one that names the session's segment confirms it:
   the server unlinks the name at once (both sides keep their mappings) and from then on
   writes each reply frame that carries arrays, the very frame it would send
   (:func:`~torchrl_atc.bridge.protocol.encode`'s layout) but with its meta left out, into
   the segment, sending over NNG a small frame of the same kind with that meta and where:
   ``{"shared_memory": {"name": NAME, "bytes": N, "layout": ID}}``. A reply of the same kind
   and arrays (names in the same order, dtypes, shapes) as the last, every one a C-ordered
   native little-endian ndarray, writes only their data, into the heads already there, and
   keeps the ``layout`` ID.
3. The client copies the frame out of the segment (one memcpy) and decodes it as if it had
   come over the socket, or, for the layout it decoded last, makes its arrays at the offsets
   it found then. The next request is only sent after that copy, and the server only
   writes while it answers a request, so one segment per session is enough.

A frame that does not fit gets a bigger segment (a new name, unlinked in turn once the client
names it); errors always travel inline; a segment that cannot be made or filled (no
``/dev/shm``, or a full one: its pages are allocated up front, so a full tmpfs is an
``OSError`` here, not a SIGBUS on the first write) makes the session inline for good.
**A name lives in ``/dev/shm`` only until the client's next request**, so whichever process is
killed later leaves nothing behind. Before that, the server unlinks what is still named when
the session ends or it exits, and, if it is killed alone, its ``multiprocessing`` resource
tracker does. Segments come from the standard library
(:class:`multiprocessing.shared_memory.SharedMemory`).
"""

from __future__ import annotations

import os
import re
from multiprocessing import resource_tracker
from multiprocessing.shared_memory import SharedMemory

import numpy as np

from torchrl_atc.bridge import protocol as P

MIN_SEGMENT_BYTES = 2**20
"""The first segment of a session: a regional day's replies at batch 1 fit (~33 KB) and
batch 16's (~0.5 MB); bigger ones grow it."""

_NAME = re.compile(r"[A-Za-z0-9_.-]{1,200}")
_MADE_HERE: set[str] = set()  # segments this process created (an in-process client must not unregister them)


class ReplyArena:
    """The server's side: one session's segment. Raises ``OSError`` if none can be made."""

    def __init__(self):
        self._segment = _make(MIN_SEGMENT_BYTES)
        self._named, self.confirmed, self._ended = True, False, False
        self._layout = 0  # counts the frames written whole: the id of the heads now in the segment
        self._key, self._offsets, self._size = None, (), 0

    @property
    def name(self) -> str:
        return self._segment.name

    def acknowledge(self, mapped) -> None:
        """The client says it has mapped segment ``mapped``: if it is this one, replies may go
        through it, and its name leaves ``/dev/shm``."""
        if isinstance(mapped, str) and not self._ended and mapped == self._segment.name:
            self.confirmed = True
            self.unlink()

    def pointer_frame(self, reply: P.Message) -> bytes:
        """Write ``reply``'s frame into the segment (grown if needed) and return the frame that
        points to it. Raises ``OSError`` if no bigger segment can be made.

        The frame in the segment has no meta: ``reply``'s meta travels in the pointer frame.
        A reply of the same kind and arrays (names in the same order, dtypes, shapes) as the
        last one has the same frame but for the arrays' data, so only the data is written,
        into the heads already there, where every array is a C-ordered ndarray of a wire
        dtype (:data:`~torchrl_atc.bridge.protocol.WIRE_DTYPES`, written as it is); others are
        written whole each time. The pointer's ``layout`` says which heads those are (it
        changes whenever a frame is written whole), so that the client may skip decoding them
        again (:meth:`ReplyReader.message`). A STEP reply is ~17 arrays, every step: this
        saves working out and writing ~50 pieces for ~17 copies."""
        try:
            key = (reply.kind, *[(name, a.dtype, a.shape, a.flags.c_contiguous) for name, a in reply.arrays.items()])
        except AttributeError:  # not every array an ndarray: the whole frame, as P.encode makes it
            key = None
        if key is not None and key == self._key:
            buf = self._segment.buf
            for offset, a in zip(self._offsets, reply.arrays.values()):
                if a.nbytes:
                    buf[offset:offset + a.nbytes] = memoryview(a).cast("B")
        else:
            parts, size, offsets = P.frame_parts(P.Message(reply.kind, {}, reply.arrays))
            self._key = None  # the heads are being overwritten
            if self._segment.size < size:
                self._grow(size)
            buf, pos = self._segment.buf, 0
            for part in parts:
                n = memoryview(part).nbytes
                buf[pos:pos + n] = part
                pos += n
            # only native little-endian C-ordered arrays are written as they are (frame_parts converts others)
            same = key is not None and all(a.dtype in P.WIRE_DTYPES and a.flags.c_contiguous for a in reply.arrays.values())
            self._key, self._offsets, self._size = key if same else None, offsets, size
            self._layout += 1
        pointer = {"name": self._segment.name, "bytes": self._size, "layout": self._layout}
        return P.encode(P.Message(reply.kind, reply.meta | {"shared_memory": pointer}))

    def _grow(self, size: int) -> None:
        if self._ended:  # the session ended while this request ran: nothing new to leak
            raise OSError("the session has ended")
        bigger = _make(1 << (size + size // 4 - 1).bit_length())
        self.unlink()
        self._segment.close()
        self._segment, self._named = bigger, True

    def unlink(self) -> None:
        """Remove the segment's name (a process that maps it keeps its mapping); a name already
        gone (removed from outside) is no error."""
        if self._named:
            self._named = False
            _unlink(self._segment)

    def end(self) -> None:
        """No more replies through it; its name goes now (safe while a request still writes)."""
        self._ended = True
        self.unlink()

    def close(self) -> None:
        """Unmap the segment (after :meth:`end`, once no request writes into it)."""
        self._segment.close()


class ReplyReader:
    """The client's side: the segment its server named, mapped until another replaces it."""

    def __init__(self):
        self._segment: SharedMemory | None = None
        self._layout_key: tuple | None = None  # (segment, layout id, bytes, header) of the heads decoded last
        self._layout: tuple = ()  # their kind, and each array's (name, dtype, shape, offset)

    @property
    def mapped(self) -> str | None:
        """The name of the segment this client has mapped (every request says it)."""
        return None if self._segment is None else self._segment.name

    def attach(self, name) -> None:
        """Map segment ``name``; raises :class:`~torchrl_atc.bridge.protocol.ProtocolError` if it
        is not a segment name or cannot be mapped here."""
        if not isinstance(name, str) or not _NAME.fullmatch(name):
            raise P.ProtocolError(f"a shared-memory segment name is 1-200 letters, digits, '_', '.' or '-', "
                                  f"got {str(name)[:80]!r}")
        if self._segment is not None and self._segment.name == name:
            return
        self.close()
        self._segment = _attach(name)

    def frame(self, pointer) -> bytearray:
        """A private copy of the frame ``pointer`` (a pointer frame's ``shared_memory``) names."""
        if not isinstance(pointer, dict) or not isinstance(pointer.get("bytes"), int) or isinstance(pointer["bytes"], bool):
            raise P.ProtocolError(f"a shared-memory reply needs a name and a whole byte count, got {str(pointer)[:200]}")
        self.attach(pointer.get("name"))
        size = pointer["bytes"]
        if not 0 <= size <= self._segment.size:
            raise P.ProtocolError(f"a shared-memory reply of {size} bytes does not fit its "
                                  f"{self._segment.size}-byte segment {self._segment.name}")
        return bytearray(self._segment.buf[:size])

    def message(self, pointer) -> P.Message:
        """The reply ``pointer`` names, decoded from a private copy (:meth:`frame`).

        A frame of the heads already decoded from this segment (the same ``layout`` id, size
        and header) is not decoded again: its arrays are made at the offsets found then, which
        that decoding validated against a frame of this size. The reply's meta is the pointer
        frame's: the segment's frame has none."""
        frame = self.frame(pointer)
        layout = pointer.get("layout")
        if type(layout) is not int:
            raise P.ProtocolError(f"a shared-memory reply needs a whole layout id, got {str(layout)[:80]}")
        key = (self._segment.name, layout, len(frame), bytes(frame[:P.HEADER_BYTES]))
        if key == self._layout_key:
            kind, slots = self._layout
            return P.Message(kind, {}, {name: np.ndarray(shape, dtype, frame, offset)
                                        for name, dtype, shape, offset in slots})
        msg = P.decode(frame)
        self._layout_key, self._layout = key, (msg.kind, P.array_slots(msg, frame))
        return msg

    def close(self) -> None:
        self._layout_key = None
        if self._segment is not None:
            self._segment.close()
            self._segment = None


def _make(size: int) -> SharedMemory:
    """A new segment of ``size`` bytes whose pages are already allocated: on a full tmpfs,
    writing into a segment that ``ftruncate`` only sized kills the process with SIGBUS."""
    segment = SharedMemory(create=True, size=size)
    try:
        os.posix_fallocate(segment._fd, 0, segment.size)  # the standard library keeps the fd only here
    except OSError:
        segment.close()
        _unlink(segment)
        raise
    _MADE_HERE.add(segment.name)
    return segment


def _unlink(segment: SharedMemory) -> None:
    _MADE_HERE.discard(segment.name)
    try:
        segment.unlink()  # also unregisters it from the resource tracker
    except FileNotFoundError:  # removed from outside (a /dev/shm cleaner, logind's RemoveIPC)
        resource_tracker.unregister(segment._name, "shared_memory")


def _attach(name: str) -> SharedMemory:
    """Map the server's segment ``name`` without taking it over: before Python 3.13 attaching
    registers it with this process's resource tracker, which would unlink it (and warn) when
    this process exits (CPython gh-82300), so it is unregistered at once, unless this process
    made it (a server in-process)."""
    try:
        try:
            return SharedMemory(name=name, track=False)  # Python >= 3.13
        except TypeError:
            segment = SharedMemory(name=name)
    except FileNotFoundError:
        raise P.ProtocolError(f"the server's shared-memory segment {name} does not exist on this machine") from None
    except (OSError, ValueError) as exc:  # e.g. an empty segment: mmap refuses it
        raise P.ProtocolError(f"the server's shared-memory segment {name} cannot be mapped: {exc}") from None
    if name not in _MADE_HERE:
        resource_tracker.unregister(segment._name, "shared_memory")  # the name as registered, with its "/"
    return segment

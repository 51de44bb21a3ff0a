"""Replies through shared memory, for a client on the server's own machine (ipc).

A STEP reply of 16 ELSA scenarios is about 1 MB, one of all of Europe 0.6 MB. Through NNG's
ipc transport such a message costs 1.8-3 ms (measured: an echo server with 1 MB replies, 2 ms of
work a request, on the 2-core development machine), more than the TorchRL layer of the step
does: the socket's buffer takes a fraction of it at a time, and every fraction wakes NNG's
threads on both sides. So a client whose server shares its machine asks, in CONFIGURE, for
its session's replies by shared memory. The server then writes each reply frame that
carries arrays, the very frame it would send (:func:`~torchrl_atc.bridge.protocol.encode`'s
layout), into a POSIX shared memory segment of that session, and sends over NNG a small frame
of the same kind whose meta says where: ``{"shared_memory": {"name": ..., "bytes": n}}``.
The client copies the frame out of the segment (one memcpy) and decodes it as if it had
come over the socket. The next request is only sent after that copy, and the server only
writes during a request, so one segment per session is enough.

A segment grows (a new one, with a new name) when a frame does not fit; errors always travel
inline. **A segment's name lives one step:** every later request of the client says which
segment it has mapped (meta ``shared_memory_mapped``), and the server then unlinks that name,
both sides keeping their mappings. So nothing is left in ``/dev/shm`` whichever process is
killed, except in the one step after a segment is made; for that step the server's
``multiprocessing`` resource tracker unlinks it if the server dies, and the server unlinks
what is still named when a session ends or it exits. Segments come from the standard library
(:class:`multiprocessing.shared_memory.SharedMemory`).
"""

from __future__ import annotations

from multiprocessing import resource_tracker
from multiprocessing.shared_memory import SharedMemory

from torchrl_atc.bridge import protocol as P

MIN_SEGMENT_BYTES = 2**20
"""The smallest segment: the replies of a regional day at batch 1 fit (~60 KB)."""


class ReplyArena:
    """The server's side: one session's segment, written with each reply."""

    def __init__(self):
        self._segment: SharedMemory | None = None
        self._named = False  # its name is still in /dev/shm

    def pointer_frame(self, reply: P.Message, mapped: str | None = None) -> bytes:
        """Write ``reply``'s frame into the segment (grown if needed) and return the frame
        that points to it. ``mapped``: the segment the client says it has mapped (its name is
        unlinked now if it is this one). Raises ``OSError`` if no segment can be made (the
        caller then sends ``reply`` inline)."""
        if self._named and mapped == self._segment.name:
            self._unlink()
        parts, size = P.frame_parts(reply)
        if self._segment is None or self._segment.size < size:
            self._grow(size)
        buf, pos = self._segment.buf, 0
        for part in parts:
            n = memoryview(part).nbytes
            buf[pos:pos + n] = part
            pos += n
        return P.encode(P.Message(reply.kind, {"shared_memory": {"name": self._segment.name, "bytes": size}}))

    def _grow(self, size: int) -> None:
        bigger = SharedMemory(create=True, size=max(MIN_SEGMENT_BYTES, 1 << (size + size // 4 - 1).bit_length()))
        self.release()
        self._segment, self._named = bigger, True

    @property
    def name(self) -> str | None:
        """The segment's name while it is still in ``/dev/shm``, else None."""
        return self._segment.name if self._named else None

    def _unlink(self) -> None:
        self._segment.unlink()  # also unregisters it from the resource tracker
        self._named = False

    def release(self) -> None:
        """Drop the segment, unlinking its name if it is still there (a client that maps it
        keeps its mapping)."""
        if self._segment is not None:
            if self._named:
                self._unlink()
            self._segment.close()
            self._segment = None


class ReplyReader:
    """The client's side: the segment its server last named, mapped until it changes."""

    def __init__(self):
        self._segment: SharedMemory | None = None

    @property
    def mapped(self) -> str | None:
        """The name of the segment this client has mapped (every request says it)."""
        return None if self._segment is None else self._segment.name

    def frame(self, pointer: dict) -> bytearray:
        """A private copy of the frame ``pointer`` (a pointer frame's ``shared_memory``) names."""
        try:
            name, size = str(pointer["name"]), int(pointer["bytes"])
        except (KeyError, TypeError, ValueError):
            raise P.ProtocolError(f"a shared-memory reply needs a name and a byte count, got {pointer!r}") from None
        if self._segment is None or self._segment.name != name:
            self.close()
            self._segment = _attach(name)
        if not 0 <= size <= self._segment.size:
            raise P.ProtocolError(f"a shared-memory reply of {size} bytes does not fit its "
                                  f"{self._segment.size}-byte segment {name}")
        return bytearray(self._segment.buf[:size])

    def close(self) -> None:
        if self._segment is not None:
            self._segment.close()
            self._segment = None


def _attach(name: str) -> SharedMemory:
    """Map the server's segment ``name`` without taking it over: before Python 3.13 attaching
    registers it with this process's resource tracker, which would unlink it (and warn) when
    this process exits (CPython gh-82300), so it is unregistered at once."""
    try:
        try:
            return SharedMemory(name=name, track=False)  # Python >= 3.13
        except TypeError:
            segment = SharedMemory(name=name)
    except FileNotFoundError:
        raise P.ProtocolError(f"the server's shared-memory segment {name} does not exist on this machine") from None
    resource_tracker.unregister(segment._name, "shared_memory")  # the name as registered, with its "/"
    return segment

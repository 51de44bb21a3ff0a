"""The wire format between the simulator server and its clients (version 4). Never pickle.

A frame is one NNG message::

    header   "<4sHHII"  magic b"TATC", protocol version, message kind, meta length, array count
    meta     UTF-8 JSON object (scalars and names: configuration, shapes of nothing big)
    arrays   for each: "<HBB" name length, dtype code, ndim; ndim × "<Q" shape; the name
             (UTF-8); zero padding to a multiple of 8; the raw little-endian data

Arrays are decoded without copying (``np.frombuffer`` on the received message). Every frame
is validated before use: magic, version, known kind, lengths that add up exactly to the
frame, known dtypes, shapes within limits. A bad frame raises :class:`ProtocolError`,
which the server answers with an ``ERROR`` frame and then goes on serving.

Requests and their replies (a reply has the request's kind | ``REPLY``):

    HELLO      -> server name, version, limits and open sessions (a client's first message)
    CONFIGURE  meta: settings (source, split, scenarios, batch, reward, seed, options...)
               -> day, layout and "session", the id of a new session; with meta "session"
               it reconfigures that one
    SEED       meta: seed -> the order in which scenarios are drawn restarts from it
    RESET      arrays: which [B] bool (optional) -> the observation of the whole batch
    STEP       arrays: action [B, S] int8 (float32 with continuous_actions) -> the transition and the next observation
               (the arrays of a reply: :mod:`torchrl_atc.sim.session`)
    LOOKAHEAD  -> global next-step reward of each slot's three actions [B, S, 3]
    CLOSE      -> the session ends
    SHUTDOWN   meta: owner (the token of whoever started the server) -> replies, then exits
    ERROR      meta: message, type and bases (the exception's class and its built-in
               bases, so a client raises the same kind of error), state (a reply only)

SEED, RESET, STEP, LOOKAHEAD and CLOSE carry the CONFIGURE reply's ``session`` in their
meta: each client has its own session, and a session id is only known to its client. A
server that has a shared secret (always, over tcp) takes no request whose meta lacks
``secret``.

A client on the server's machine may add ``"shared_memory": true`` to a CONFIGURE's meta;
a server that can make a POSIX shared memory segment for the session names it in the reply
(``"shared_memory_segment"``). Every later request of the client names the segment it has
mapped (meta ``shared_memory_mapped``); once that is the session's, replies that carry arrays
may come as a *pointer frame*: the reply's kind, no arrays, the reply's meta and beside it
``"shared_memory": {"name": SEGMENT, "bytes": N, "layout": ID}``, the reply's arrays being
the frame (the format above, with empty meta) in the first N bytes of SEGMENT, valid until
the client's next request (:mod:`torchrl_atc.bridge.shared_memory`). ``layout`` changes
whenever the server writes the frame whole; while it stays, the frame's heads (everything
but the arrays' data) are those of the last frame of that id and size, so a client may reuse
what it decoded of them. A client that cannot map the segment, or a server that cannot make
one, keeps every reply inline; a server that does not know the field ignores it.

Version 4: a pointer frame carries the reply's meta and a ``layout``, and the frame in the
segment has empty meta, where version 3 put the meta in the segment; a client of version 3
would have lost it silently, so it is refused at its first frame (:class:`VersionMismatch`).
Version 3: RESET and STEP replies carry each slot's features as one array, ``observation``
[B, S, L+N·K+G], where version 2 sent ``local``, ``neighbours`` and ``grids``.
"""

from __future__ import annotations

import json
import math
import struct
from dataclasses import dataclass, field

import numpy as np

MAGIC = b"TATC"
VERSION = 4
HELLO, CONFIGURE, SEED, RESET, STEP, LOOKAHEAD, SHUTDOWN, CLOSE, ERROR = 1, 2, 3, 4, 5, 6, 7, 8, 15
REPLY = 0x80
KIND_NAMES = {
    HELLO: "HELLO", CONFIGURE: "CONFIGURE", SEED: "SEED", RESET: "RESET", STEP: "STEP",
    LOOKAHEAD: "LOOKAHEAD", SHUTDOWN: "SHUTDOWN", CLOSE: "CLOSE", ERROR: "ERROR",
}
SESSION_KINDS = frozenset({SEED, RESET, STEP, LOOKAHEAD, CLOSE})
"""Requests that act on one session and name it."""

MAX_FRAME_BYTES = 256 * 2**20
MAX_META_BYTES = 2**20
MAX_ARRAYS = 64
MAX_NDIM = 6

_HEADER = struct.Struct("<4sHHII")
HEADER_BYTES = _HEADER.size
"""The fixed header's length: magic, version, kind, meta length and array count."""
_ARRAY_HEAD = struct.Struct("<HBB")
_DTYPES = [np.dtype(d) for d in ("<i1", "<i2", "<i4", "<i8", "<u1", "<f4", "<f8", "|b1")]
_DTYPE_CODE = {d: i for i, d in enumerate(_DTYPES)}
WIRE_DTYPES = frozenset(_DTYPES)
"""The dtypes a frame carries as they are (another byte order is converted, others refused)."""
_ARRAY_HEADS = [struct.Struct(f"<HBB{n}Q") for n in range(MAX_NDIM + 1)]  # an array's head and shape
_PADDING = [b"\0" * n for n in range(8)]


class ProtocolError(ValueError):
    """A frame that does not follow the protocol (truncated, oversized, unknown, ...)."""


class VersionMismatch(ProtocolError):
    """The peer speaks another protocol version."""


class RemoteError(Exception):
    """The server answered a request with an ERROR frame.

    What a client raises is a subclass that also derives from the server's exception's
    built-in base (:func:`remote_error`): a ``ValueError`` on the server is a ``ValueError``
    here too, so code that catches it in-process catches it across the bridge."""

    remote_type: str = "Exception"

    def __reduce__(self):
        # the classes remote_error makes are no module's attributes, which pickle looks up: rebuilt
        # through it, the error crosses a process pool (a training or an evaluation in a worker)
        base = next((c.__name__ for c in type(self).__mro__ if _BUILTIN_ERRORS.get(c.__name__) is c), "RuntimeError")
        return _rebuilt, (base, str(self), self.remote_type)


_BUILTIN_ERRORS = {cls.__name__: cls for cls in (
    ValueError, TypeError, KeyError, IndexError, LookupError, PermissionError, FileNotFoundError, OSError,
    MemoryError, NotImplementedError, RuntimeError)}
_REMOTE_CLASSES: dict[str, type] = {}


def builtin_bases(exc: BaseException) -> list[str]:
    """The names of the built-in exception classes ``exc`` is an instance of, most specific first."""
    return [cls.__name__ for cls in type(exc).__mro__ if _BUILTIN_ERRORS.get(cls.__name__) is cls]


def remote_error(meta: dict, prefix: str = "") -> RemoteError:
    """The exception a client raises for an ERROR frame's ``meta``: a :class:`RemoteError` that is
    also the first built-in class named in its ``bases`` (``RuntimeError`` when none is known)."""
    base = next((_BUILTIN_ERRORS[name] for name in meta.get("bases", ()) if name in _BUILTIN_ERRORS), RuntimeError)
    message = str(meta.get("message", "?"))
    if message.startswith(f"{base.__name__}: "):  # the type is the exception's own now
        message = message[len(base.__name__) + 2:]
    if meta.get("state"):
        message += f" (session {meta['state']})"
    return _rebuilt(base.__name__, prefix + message, str(meta.get("type", base.__name__)))


def _rebuilt(base: str, message: str, remote_type: str) -> RemoteError:
    """The :class:`RemoteError` that is also the built-in ``base``, with its message as given."""
    cls = _REMOTE_CLASSES.get(base)
    if cls is None:
        cls = _REMOTE_CLASSES[base] = type(f"Remote{base}", (RemoteError, _BUILTIN_ERRORS[base]), {"__module__": __name__})
    exc = cls(message)
    exc.remote_type = remote_type
    return exc


@dataclass
class Message:
    """A decoded frame: its kind, its JSON meta and its named arrays."""

    kind: int
    meta: dict = field(default_factory=dict)
    arrays: dict[str, np.ndarray] = field(default_factory=dict)

    @property
    def name(self) -> str:
        base = KIND_NAMES.get(self.kind & ~REPLY, f"kind {self.kind}")
        return base + (" reply" if self.kind & REPLY and self.kind != ERROR else "")


def encode(msg: Message) -> bytes:
    """The frame of ``msg`` (arrays are converted to little-endian, C order)."""
    return b"".join(frame_parts(msg)[0])


def frame_parts(msg: Message) -> tuple[list, int, list[int]]:
    """The pieces of ``msg``'s frame, in order, its size in bytes, and where each array's data
    starts in it: what :func:`encode` joins, or what
    :class:`~torchrl_atc.bridge.shared_memory.ReplyArena` writes into shared memory (and, at
    those offsets, the data alone of a next reply of the same heads). An array's piece is a
    byte view of it, not a copy.

    A STEP reply carries about twenty arrays, each step: the loop here is kept to a few
    C-level calls per array (a compiled header per dimension count, the array's own buffer)."""
    meta = json.dumps(msg.meta, separators=(",", ":")).encode()
    if len(meta) > MAX_META_BYTES:
        raise ProtocolError(f"meta of {len(meta)} bytes exceeds {MAX_META_BYTES}")
    if len(msg.arrays) > MAX_ARRAYS:
        raise ProtocolError(f"{len(msg.arrays)} arrays exceed {MAX_ARRAYS}")
    parts = [_HEADER.pack(MAGIC, VERSION, msg.kind, len(meta), len(msg.arrays)), meta]
    size, offsets = _HEADER.size + len(meta), []
    for name, array in msg.arrays.items():
        a = np.asarray(array)
        code = _DTYPE_CODE.get(a.dtype)
        if code is None and a.dtype.byteorder == ">":  # the same values, little-endian
            code = _DTYPE_CODE.get(a.dtype.newbyteorder("<"))
            a = a if code is None else a.astype(_DTYPES[code])
        if code is None:
            raise ProtocolError(f"array {name!r} has unsupported dtype {a.dtype}")
        if a.ndim > MAX_NDIM:
            raise ProtocolError(f"array {name!r} has {a.ndim} dimensions, more than {MAX_NDIM}")
        if not a.flags.c_contiguous:
            a = np.ascontiguousarray(a)
        name_b = name.encode()
        head = _ARRAY_HEADS[a.ndim].pack(len(name_b), code, a.ndim, *a.shape) + name_b
        size += len(head)
        pad = -size % 8
        data = memoryview(a).cast("B") if a.size else b""
        parts += [head, _PADDING[pad], data]
        offsets.append(size + pad)
        size += pad + a.nbytes
    if size > MAX_FRAME_BYTES:
        raise ProtocolError(f"frame of {size} bytes exceeds {MAX_FRAME_BYTES}")
    return parts, size, offsets


def array_slots(msg: Message, frame) -> tuple[tuple, ...]:
    """Each array of ``msg``, decoded from ``frame``, as (name, dtype, shape, offset in
    ``frame``): what makes the same arrays from another frame of the same heads."""
    base = np.frombuffer(frame, np.uint8).ctypes.data
    return tuple((name, a.dtype, a.shape, a.ctypes.data - base) for name, a in msg.arrays.items())


def decode(frame: bytes | bytearray | memoryview, max_bytes: int = MAX_FRAME_BYTES) -> Message:
    """The message in ``frame``, validated; raises :class:`ProtocolError` on any defect.

    The arrays view ``frame``'s memory: writable if it is a bytearray, read-only else."""
    buf = memoryview(frame)
    end = len(buf)
    if end > max_bytes:
        raise ProtocolError(f"frame of {end} bytes exceeds the limit of {max_bytes}")
    if end < _HEADER.size:
        raise ProtocolError(f"frame of {end} bytes is shorter than the {_HEADER.size}-byte header")
    magic, version, kind, meta_len, n_arrays = _HEADER.unpack_from(buf, 0)
    if magic != MAGIC:
        raise ProtocolError(f"bad magic {bytes(magic)!r}, expected {MAGIC!r}")
    if version != VERSION:
        raise VersionMismatch(f"peer speaks protocol version {version}, this side speaks {VERSION}")
    if kind & ~REPLY not in KIND_NAMES:
        raise ProtocolError(f"unknown message kind {kind}")
    if meta_len > MAX_META_BYTES or n_arrays > MAX_ARRAYS:
        raise ProtocolError(f"meta of {meta_len} bytes or {n_arrays} arrays exceed the limits")
    pos = _HEADER.size
    if pos + meta_len > end:
        raise ProtocolError("frame truncated inside its meta")
    try:
        meta = json.loads(str(buf[pos : pos + meta_len], "utf-8")) if meta_len else {}
    except (ValueError, RecursionError) as exc:  # bad UTF-8 or JSON, or past Python's int-digit / nesting limits
        raise ProtocolError(f"meta is not UTF-8 JSON: {exc}") from None
    if not isinstance(meta, dict):
        raise ProtocolError("meta must be a JSON object")
    pos += meta_len
    arrays = {}
    for index in range(n_arrays):
        if pos + _ARRAY_HEAD.size > end:
            raise ProtocolError(f"frame truncated in the header of array {index}")
        name_len, code, ndim = _ARRAY_HEAD.unpack_from(buf, pos)
        if code >= len(_DTYPES) or ndim > MAX_NDIM:
            raise ProtocolError(f"array {index} has dtype code {code} or {ndim} dimensions, not allowed")
        name_at = pos + _ARRAY_HEAD.size + 8 * ndim
        if name_at + name_len > end:
            raise ProtocolError(f"frame truncated in the header of array {index}")
        shape = _ARRAY_HEADS[ndim].unpack_from(buf, pos)[3:]
        try:
            name = str(buf[name_at : name_at + name_len], "utf-8")
        except UnicodeDecodeError:
            raise ProtocolError(f"array {index} has a name that is not UTF-8") from None
        if name in arrays:
            raise ProtocolError(f"array {name!r} appears twice")
        pos = name_at + name_len
        pos += -pos % 8
        dtype = _DTYPES[code]
        nbytes = math.prod(shape) * dtype.itemsize
        if nbytes > end - pos:
            raise ProtocolError(f"array {name!r} of shape {shape} runs past the end of the frame")
        try:
            arrays[name] = np.ndarray(shape, dtype, buf, pos)
        except (ValueError, TypeError):  # no elements, but a dimension numpy cannot hold (e.g. (0, 2**63))
            raise ProtocolError(f"array {name!r} has an impossible shape {shape}") from None
        pos += nbytes
    if pos != end:
        raise ProtocolError(f"{end - pos} stray bytes after the last array")
    return Message(kind, meta, arrays)


MAX_ERROR_CHARS = 10_000


def error(message: str, exc: BaseException | None = None, state: str | None = None) -> bytes:
    """An ERROR frame carrying ``message`` (cut to :data:`MAX_ERROR_CHARS` characters: a message
    that quotes a peer's input must not make the frame exceed the meta limit), the class of
    ``exc`` and its built-in bases, and the ``state`` the request left its session in."""
    if len(message) > MAX_ERROR_CHARS:
        message = message[:MAX_ERROR_CHARS] + f"... ({len(message) - MAX_ERROR_CHARS} more characters)"
    meta = {"message": message}
    if exc is not None:
        meta |= {"type": type(exc).__name__, "bases": builtin_bases(exc)}
    if state is not None:
        meta["state"] = state
    return encode(Message(ERROR, meta))

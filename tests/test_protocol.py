"""The wire format of the bridge: exact round trips, and a ProtocolError for every malformed frame."""

import struct

import numpy as np
import pytest

from torchrl_atc.bridge import protocol as P
from torchrl_atc.bridge.protocol import Message, ProtocolError, VersionMismatch, decode, encode

DTYPES = ["int8", "int16", "int32", "int64", "uint8", "float32", "float64", "bool"]
SHAPES = [(), (0,), (3, 0, 2), (7,), (2, 3), (2, 1, 3, 1, 2, 2)]
HEADER = struct.Struct("<4sHHII")


def sample(dtype: str, shape: tuple, rng: np.random.Generator) -> np.ndarray:
    """Values of ``dtype`` that span its range (extremes, NaN, infinities and -0.0 for floats)."""
    dt = np.dtype(dtype)
    n = int(np.prod(shape))
    if dt.kind == "b":
        flat = rng.integers(0, 2, n).astype(bool)
    elif dt.kind in "iu":
        info = np.iinfo(dt)
        flat = rng.integers(info.min, info.max, n, dtype=dt, endpoint=True)
        flat[: min(n, 2)] = [info.min, info.max][: min(n, 2)]
    else:
        flat = (rng.standard_normal(n) * 1e3).astype(dt)
        special = np.array([np.nan, np.inf, -np.inf, -0.0, np.finfo(dt).max, np.finfo(dt).tiny], dtype=dt)
        flat[: min(n, len(special))] = special[: min(n, len(special))]
    return flat.reshape(shape)


def same(decoded: np.ndarray, original: np.ndarray) -> None:
    """Same shape, the little-endian form of the same dtype, and bit-for-bit the same values."""
    original = np.asarray(original)
    little = original.dtype.newbyteorder("<") if original.dtype.byteorder == ">" else original.dtype
    assert decoded.shape == original.shape
    assert decoded.dtype == little
    assert decoded.tobytes() == np.ascontiguousarray(original, dtype=little).tobytes()


def small_frame() -> bytes:
    """A valid frame with meta, a 0-d array, an empty one and one that needs padding."""
    return encode(Message(P.STEP, {"a": 1, "b": [True, None]}, {
        "x": np.array(3, dtype=np.int16),
        "empty": np.zeros((2, 0), dtype=np.float64),
        "act": np.array([[0, 1, 2]], dtype=np.int8),
    }))


def raw_frame(meta: bytes = b"{}", arrays: bytes = b"", n_arrays: int = 0, *, magic=P.MAGIC, version=P.VERSION,
              kind=P.HELLO, meta_len: int | None = None) -> bytes:
    """A frame assembled by hand (for the defects ``encode`` refuses to make)."""
    meta_len = len(meta) if meta_len is None else meta_len
    return HEADER.pack(magic, version, kind, meta_len, n_arrays) + meta + arrays


def raw_array(name: bytes, code: int, shape: tuple, data: bytes, *, offset: int) -> bytes:
    """One array block starting at byte ``offset`` of its frame (padding included)."""
    head = struct.pack("<HBB", len(name), code, len(shape)) + struct.pack(f"<{len(shape)}Q", *shape) + name
    return head + b"\0" * (-(offset + len(head)) % 8) + data


def malformed(frame, match: str, max_bytes: int = P.MAX_FRAME_BYTES) -> ProtocolError:
    with pytest.raises(ProtocolError, match=match) as info:
        decode(frame, max_bytes)
    assert str(info.value)
    return info.value


# ----------------------------------------------------------------- round trips
@pytest.mark.parametrize("dtype", DTYPES)
def test_round_trip_of_every_dtype_and_shape(dtype):
    rng = np.random.default_rng(abs(hash(dtype)) % 2**32)
    arrays = {f"a{i}": sample(dtype, shape, rng) for i, shape in enumerate(SHAPES)}
    msg = decode(encode(Message(P.RESET | P.REPLY, {"dtype": dtype}, arrays)))
    assert msg.kind == P.RESET | P.REPLY and msg.meta == {"dtype": dtype}
    assert list(msg.arrays) == list(arrays)
    for name, array in arrays.items():
        same(msg.arrays[name], array)


def test_round_trip_of_many_arrays_of_mixed_dtypes_keeps_alignment():
    rng = np.random.default_rng(0)
    arrays = {}
    for i in range(P.MAX_ARRAYS):
        dtype = DTYPES[i % len(DTYPES)]
        arrays[f"{dtype}/{i}"] = sample(dtype, (i % 5, 1 + i % 3), rng)
    frame = encode(Message(P.STEP, {}, arrays))
    base = np.frombuffer(frame, dtype=np.uint8).ctypes.data
    msg = decode(frame)
    for name, array in arrays.items():
        same(msg.arrays[name], array)
        assert (msg.arrays[name].ctypes.data - base) % 8 == 0  # data starts on an 8-byte boundary of the frame


def test_round_trip_of_non_contiguous_and_big_endian_inputs():
    base = np.arange(60, dtype=np.float64).reshape(3, 4, 5)
    arrays = {
        "strided": base[:, ::2, 1::2],
        "transposed": base.T,
        "fortran": np.asfortranarray(base),
        "reversed": np.arange(10, dtype=np.int32)[::-1],
        "broadcast": np.broadcast_to(np.int64(7), (3, 2)),
        "be_i2": np.array([[-2, 300], [32767, -32768]], dtype=">i2"),
        "be_i4": np.arange(-5, 5, dtype=">i4"),
        "be_i8": np.array([2**62, -(2**62), 1], dtype=">i8"),
        "be_f4": np.array([1.5, -0.0, np.inf], dtype=">f4"),
        "be_f8": np.array([np.pi, np.nan, -1e300], dtype=">f8")[::-1],
        "be_scalar": np.array(2.5, dtype=">f8"),
    }
    assert not arrays["strided"].flags.c_contiguous and not arrays["transposed"].flags.c_contiguous
    msg = decode(encode(Message(P.STEP, {}, arrays)))
    for name, array in arrays.items():
        same(msg.arrays[name], array)
        assert msg.arrays[name].dtype.byteorder in "=|<"
    assert msg.arrays["be_i4"].tolist() == list(range(-5, 5))


def test_round_trip_of_meta_and_names():
    meta = {"source": "elsa", "unicode": "Zürich ✈ 東京 \U0001F600", "nested": {"a": [1, 2.5, None, True, {"b": []}]},
            "big": 2**62, "neg": -1.25e-300, "empty": {}, "": ""}
    arrays = {"": np.array([1], dtype=np.uint8), "ünï/çødé": np.array([True, False])}
    msg = decode(encode(Message(P.CONFIGURE, meta, arrays)))
    assert msg.kind == P.CONFIGURE and msg.meta == meta
    same(msg.arrays[""], arrays[""])
    same(msg.arrays["ünï/çødé"], arrays["ünï/çødé"])
    empty = decode(encode(Message(P.HELLO)))
    assert empty.kind == P.HELLO and empty.meta == {} and empty.arrays == {}


@pytest.mark.parametrize("kind", sorted(P.KIND_NAMES))
def test_every_kind_and_its_reply_round_trip(kind):
    for k in (kind, kind | P.REPLY):
        assert decode(encode(Message(k))).kind == k


def test_encoding_is_deterministic_and_decoding_re_encodes_the_same_frame():
    frame = small_frame()
    assert encode(decode(frame)) == frame
    assert encode(decode(bytearray(frame))) == frame


def test_decode_of_bytearray_gives_writable_arrays_and_bytes_read_only_ones():
    frame = small_frame()
    writable = decode(bytearray(frame))
    for array in writable.arrays.values():
        assert array.flags.writeable
    writable.arrays["act"][0, 0] = 5
    assert writable.arrays["act"][0, 0] == 5
    readonly = decode(frame)
    assert not readonly.arrays["act"].flags.writeable
    with pytest.raises(ValueError):
        readonly.arrays["act"][0, 0] = 5
    assert decode(memoryview(frame)).arrays["act"].tolist() == [[0, 1, 2]]


def test_max_ndim_and_limits_on_encode():
    six = np.zeros((1,) * P.MAX_NDIM, dtype=np.int8)
    assert decode(encode(Message(P.STEP, {}, {"a": six}))).arrays["a"].shape == six.shape
    with pytest.raises(ProtocolError, match="dimensions"):
        encode(Message(P.STEP, {}, {"a": np.zeros((1,) * (P.MAX_NDIM + 1), dtype=np.int8)}))
    with pytest.raises(ProtocolError, match="arrays exceed"):
        encode(Message(P.STEP, {}, {str(i): np.zeros(1) for i in range(P.MAX_ARRAYS + 1)}))
    with pytest.raises(ProtocolError, match="meta of"):
        encode(Message(P.STEP, {"x": "a" * P.MAX_META_BYTES}))


@pytest.mark.parametrize("array", [
    np.zeros(3, dtype=np.complex64), np.zeros(3, dtype=np.complex128), np.array([1, "a", None], dtype=object),
    np.zeros(3, dtype=np.float16), np.zeros(3, dtype=np.uint16), np.zeros(3, dtype=np.uint64),
    np.array(["ab", "c"]), np.zeros(2, dtype=[("a", "<i4"), ("b", "<f8")]), np.zeros(2, dtype="datetime64[s]"),
    np.zeros(2, dtype=">c16"),
], ids=lambda a: str(a.dtype))
def test_encoding_an_unsupported_dtype_raises(array):
    with pytest.raises(ProtocolError, match="unsupported dtype"):
        encode(Message(P.STEP, {}, {"bad": array}))


# ------------------------------------------------------------ malformed frames
def test_every_truncation_of_a_valid_frame_is_refused():
    frame = small_frame()
    assert decode(frame).arrays["act"].tolist() == [[0, 1, 2]]
    for cut in range(len(frame)):
        for buf in (frame[:cut], bytearray(frame[:cut])):
            malformed(buf, r"shorter than the 16-byte header|truncated|runs past the end")


def test_header_defects():
    frame = bytearray(small_frame())
    bad = bytearray(frame)
    bad[:4] = b"TATD"
    malformed(bytes(bad), r"bad magic b'TATD'")
    malformed(b"\0" * 16, "bad magic")
    for kind in (0, 9, 14, 16, 0x7F, P.REPLY, P.REPLY | 9, 0xFFFF):
        bad = bytearray(frame)
        struct.pack_into("<H", bad, 6, kind)
        malformed(bytes(bad), f"unknown message kind {kind}")
    malformed(raw_frame(meta_len=P.MAX_META_BYTES + 1), "exceed the limits")
    malformed(raw_frame(n_arrays=P.MAX_ARRAYS + 1), "exceed the limits")
    malformed(raw_frame(meta_len=100), "truncated inside its meta")


@pytest.mark.parametrize("version", [0, 1, 2, 3, 5, 0xFFFF])  # 3: meta in the segment; 2: no observation array
def test_another_version_raises_version_mismatch(version):
    bad = bytearray(small_frame())
    struct.pack_into("<H", bad, 4, version)
    with pytest.raises(VersionMismatch, match=rf"version {version}\b.*speaks {P.VERSION}"):
        decode(bytes(bad))
    assert issubclass(VersionMismatch, ProtocolError)
    reply = bytearray(encode(Message(P.HELLO | P.REPLY, {"protocol": version})))
    struct.pack_into("<H", reply, 4, version)
    with pytest.raises(VersionMismatch):
        decode(reply)


def test_array_defects():
    off = HEADER.size + 2  # after "{}"
    good = raw_frame(arrays=raw_array(b"a", 0, (2,), b"\1\2", offset=off), n_arrays=1)
    assert decode(good).arrays["a"].tolist() == [1, 2]
    for code in (len(DTYPES), 200, 255):
        malformed(raw_frame(arrays=raw_array(b"a", code, (2,), b"\1\2", offset=off), n_arrays=1), f"dtype code {code}")
    malformed(raw_frame(arrays=raw_array(b"a", 0, (1,) * (P.MAX_NDIM + 1), b"\1", offset=off), n_arrays=1),
              f"{P.MAX_NDIM + 1} dimensions")
    malformed(raw_frame(arrays=raw_array(b"a", 0, (3,), b"\1\2", offset=off), n_arrays=1), "runs past the end")
    malformed(raw_frame(arrays=raw_array(b"a", 3, (2, 2**40), b"\0" * 16, offset=off), n_arrays=1),
              "runs past the end")
    malformed(raw_frame(arrays=raw_array(b"a", 3, (2**63, 2**63), b"", offset=off), n_arrays=1), "runs past the end")
    malformed(raw_frame(arrays=raw_array(b"\xff\xfe", 0, (1,), b"\1", offset=off), n_arrays=1), "not UTF-8")
    malformed(raw_frame(arrays=raw_array(b"a", 0, (1,), b"\1", offset=off), n_arrays=2), "truncated in the header")
    twice = raw_array(b"a", 0, (2,), b"\1\2", offset=off)
    malformed(raw_frame(arrays=twice + raw_array(b"a", 0, (2,), b"\3\4", offset=off + len(twice)), n_arrays=2),
              "array 'a' appears twice")
    # a name longer than the frame
    head = struct.pack("<HBB", 60000, 0, 1) + struct.pack("<Q", 1)
    malformed(raw_frame(arrays=head + b"ab", n_arrays=1), "truncated in the header")


def test_impossible_shapes_with_no_elements_are_refused():
    """A zero-length dimension makes any other dimension 'fit' in no bytes; numpy cannot hold them."""
    off = HEADER.size + 2
    for shape in [(0, 2**64 - 1), (2**63, 0), (0,) + (2**62,) * 5]:
        malformed(raw_frame(arrays=raw_array(b"a", 0, shape, b"", offset=off), n_arrays=1), "shape")
    ok = decode(raw_frame(arrays=raw_array(b"a", 0, (0, 5), b"", offset=off), n_arrays=1))
    assert ok.arrays["a"].shape == (0, 5)


def test_stray_trailing_bytes_are_refused():
    frame = small_frame()
    for extra in (b"\0", b"\0" * 8, b"junk"):
        malformed(frame + extra, rf"{len(extra)} stray bytes")
    malformed(raw_frame() + b"x", "1 stray bytes")


@pytest.mark.parametrize("meta", [b"{not json", b"\xff\xfe", b'{"a": 1', b"{'a': 1}", b"{}{}", b"\x00"])
def test_meta_that_is_not_json(meta):
    malformed(raw_frame(meta), "not UTF-8 JSON")


@pytest.mark.parametrize("meta", [b"[1, 2]", b"3", b'"text"', b"null", b"true", b"[]"])
def test_meta_that_is_not_an_object(meta):
    malformed(raw_frame(meta), "must be a JSON object")


def test_meta_that_python_cannot_parse_is_still_a_protocol_error():
    # valid JSON, but past Python's limits: a 5000-digit integer, and arrays nested 100k deep
    malformed(raw_frame(b'{"a": ' + b"1" * 5000 + b"}"), "not UTF-8 JSON")
    malformed(raw_frame(b'{"a": ' + b"[" * 100_000 + b"]" * 100_000 + b"}"), "not UTF-8 JSON")


def test_frame_over_max_bytes():
    frame = small_frame()
    assert decode(frame, max_bytes=len(frame)).kind == P.STEP
    malformed(frame, f"frame of {len(frame)} bytes exceeds the limit of {len(frame) - 1}", max_bytes=len(frame) - 1)
    malformed(b"x" * 100, "exceeds the limit", max_bytes=10)


def test_random_garbage_never_raises_anything_but_protocol_errors():
    rng = np.random.default_rng(2024)
    frame = small_frame()
    for _ in range(2000):
        choice = rng.integers(3)
        if choice == 0:
            buf = rng.integers(0, 256, rng.integers(0, 64), dtype=np.uint8).tobytes()
        elif choice == 1:  # the header is right, the rest is noise
            buf = P.MAGIC + struct.pack("<H", P.VERSION) + rng.integers(0, 256, rng.integers(0, 64), dtype=np.uint8).tobytes()
        else:  # a few bit flips anywhere in a valid frame
            b = bytearray(frame)
            for pos in rng.integers(0, len(b) * 8, rng.integers(1, 4)):
                b[pos // 8] ^= 1 << (pos % 8)
            buf = bytes(b)
        try:
            decode(buf)
        except ProtocolError as exc:
            assert str(exc)


def test_error_frames_carry_their_message():
    msg = decode(P.error("boom: ✈"))
    assert msg.kind == P.ERROR and msg.meta == {"message": "boom: ✈"} and msg.name == "ERROR"
    assert Message(P.STEP | P.REPLY).name == "STEP reply" and Message(P.HELLO).name == "HELLO"


def test_error_frames_of_huge_messages_stay_within_the_limits():
    """An error message built from a peer's input (a repr of a huge string) must still encode."""
    text = "\U0001F600" * 200_000  # 12 bytes each once JSON-escaped: far over MAX_META_BYTES
    msg = decode(P.error(text))
    assert msg.kind == P.ERROR
    assert msg.meta["message"].startswith("\U0001F600" * 100)

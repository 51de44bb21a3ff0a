"""Replies through shared memory (``torchrl_atc.bridge.shared_memory``): the same arrays as
in-process, private copies, a name in /dev/shm only until the client's next request, inline
replies wherever a segment cannot be made or mapped, and nothing left behind."""

import os
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from torchrl_atc.bridge import protocol as P
from torchrl_atc.bridge import shared_memory
from torchrl_atc.bridge.client import SimClient, spawn
from torchrl_atc.bridge.server import Server, _Open
from torchrl_atc.bridge.shared_memory import ReplyArena, ReplyReader
from torchrl_atc.sim.session import Session

from processes import wait_until

SHM = Path("/dev/shm")
pytestmark = pytest.mark.skipif(not SHM.is_dir(), reason="no POSIX shared memory (/dev/shm) here")


@pytest.fixture
def settings(synthetic_day):
    return {"source": synthetic_day, "split": "test", "batch": 2, "scenarios": [0, 1]}


def segments() -> set[str]:
    return {p.name for p in SHM.glob("psm_*")}


def test_spawned_replies_come_through_shared_memory_and_equal_the_sessions(settings):
    local, remote = Session(), spawn(timeout_s=60.0)
    try:
        local.configure(settings)
        remote.configure(settings)
        name = remote._replies.mapped
        assert remote.shared_memory and name is not None and (SHM / name).exists()
        pairs = [(local.reset(), remote.reset())]
        assert not (SHM / name).exists(), "the segment's name outlived the request that confirmed it"
        rng = np.random.default_rng(0)
        for _ in range(12):
            action = rng.integers(0, 3, (2, local.n_slots)).astype(np.int8)
            pairs.append((local.step(action), remote.step(action)))
        pairs.append((local.lookahead(), remote.lookahead()))
        assert remote._replies.mapped == name  # no growth for a small day
        for step, (mine, theirs) in enumerate(pairs):  # every reply intact: later ones wrote into the segment too
            assert mine.keys() == theirs.keys()
            for key in mine:
                assert np.array_equal(mine[key], theirs[key]), (step, key)
                assert theirs[key].flags.writeable
        assert remote.timings["shared_memory_replies"] == len(pairs)
        assert remote.timings["server_s"] > 0  # the replies' meta (handle_s) came with their pointers
    finally:
        remote.close()


def test_tcp_clients_and_clients_told_not_to_get_every_reply_inline(settings, standalone_server, monkeypatch):
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    secret = "a-secret-of-the-tests-0123456789"
    url, _ = standalone_server(f"tcp://127.0.0.1:{port}", env=dict(os.environ, TORCHRL_ATC_SECRET=secret))
    over_tcp = SimClient(url, secret=secret, connect_timeout_s=60.0)  # before the variable: tcp never asks
    monkeypatch.setenv("TORCHRL_ATC_SHARED_MEMORY", "0")
    for client in (over_tcp, spawn(timeout_s=60.0)):
        try:
            assert not client.shared_memory
            client.configure(settings)
            client.step(np.ones_like(client.reset()["mask"], dtype=np.int8))
            assert client.timings["shared_memory_replies"] == 0 and client._replies.mapped is None
        finally:
            client.close()


def test_a_segment_grows_for_a_bigger_frame_and_no_old_name_stays():
    before = segments()
    arena, reader = ReplyArena(), ReplyReader()
    try:
        reader.attach(arena.name)
        first = arena.name
        arena.acknowledge(reader.mapped)
        assert arena.confirmed and not (SHM / first).exists()
        small = P.Message(P.STEP | P.REPLY, {"handle_s": 0.1}, {"x": np.arange(10, dtype=np.float32)})
        big = P.Message(P.STEP | P.REPLY, {}, {"x": np.arange(2**19, dtype=np.float64)})  # 4 MiB > the first segment
        pointer = P.decode(arena.pointer_frame(small))
        assert pointer.arrays == {} and pointer.kind == P.STEP | P.REPLY
        assert pointer.meta["handle_s"] == 0.1  # the meta travels inline, the arrays in the segment
        got = P.decode(reader.frame(pointer.meta["shared_memory"]))
        assert got.meta == {} and np.array_equal(got.arrays["x"], small.arrays["x"])
        pointer = P.decode(arena.pointer_frame(big))
        assert pointer.meta["shared_memory"]["name"] != first
        assert np.array_equal(P.decode(reader.frame(pointer.meta["shared_memory"])).arrays["x"], big.arrays["x"])
        assert (SHM / reader.mapped).exists()  # until the next request names it
        with pytest.raises(P.ProtocolError, match="does not fit"):
            reader.frame({"name": reader.mapped, "bytes": 2**40})
    finally:
        arena.end()
        arena.close()
        reader.close()
    unconfirmed = ReplyArena()  # grows while its first name is still there: that name goes too
    unconfirmed.pointer_frame(P.Message(P.STEP | P.REPLY, {}, {"x": np.zeros(2**19)}))
    unconfirmed.end()
    unconfirmed.close()
    assert segments() <= before


def test_replies_of_one_layout_write_and_decode_only_their_data(monkeypatch):
    arena, reader = ReplyArena(), ReplyReader()
    decoded = []
    real_decode = P.decode
    monkeypatch.setattr(shared_memory.P, "decode", lambda frame: decoded.append(1) or real_decode(frame))

    def reply(x, flags, kind=P.STEP | P.REPLY):
        return P.Message(kind, {"handle_s": float(x.flat[0])}, {"x": x, "flags": flags, "none": np.zeros((0, 3))})

    def sent(msg):
        pointer = real_decode(arena.pointer_frame(msg)).meta["shared_memory"]
        return pointer["layout"], reader.message(pointer)

    try:
        reader.attach(arena.name)
        arena.acknowledge(reader.mapped)
        rng = np.random.default_rng(0)
        layouts = []
        for step in range(4):  # one layout: the heads written and decoded once, the data every time
            msg = reply(rng.normal(size=(2, 5)).astype(np.float32), rng.random(7) < 0.5)
            layout, got = sent(msg)
            layouts.append(layout)
            assert got.kind == msg.kind and got.arrays.keys() == msg.arrays.keys()
            for key in msg.arrays:
                assert np.array_equal(got.arrays[key], msg.arrays[key]) and got.arrays[key].flags.writeable
                assert got.arrays[key].dtype == msg.arrays[key].dtype
        assert len(set(layouts)) == 1 and len(decoded) == 1
        other = [  # a new shape, kind or byte order: the frame is written whole, under a new id
            reply(np.ones((3, 5), np.float32), np.ones(7, bool)),
            reply(np.ones((3, 5), np.float32), np.ones(7, bool), kind=P.RESET | P.REPLY),
            reply(np.arange(10, dtype=">f8").reshape(2, 5), np.ones(7, bool)),
            reply(np.arange(10, dtype=">f8").reshape(2, 5), np.zeros(7, bool)),  # big-endian: never reused
            reply(np.ones((5, 2), np.float32).T, np.ones(7, bool)),  # not C-ordered: never reused
            reply(np.zeros((5, 2), np.float32).T, np.ones(7, bool)),
            P.Message(P.STEP | P.REPLY, {}, {"flags": np.ones(7, bool), "x": np.ones((2, 5), np.float32),
                                             "none": np.zeros((0, 3))}),  # the same arrays in another order
            reply(np.ones((2, 5), np.float32), np.ones(7, bool)),
        ]
        for msg in other:
            layout, got = sent(msg)
            assert layout not in layouts
            layouts.append(layout)
            assert got.kind == msg.kind
            for key in msg.arrays:
                assert np.array_equal(got.arrays[key], msg.arrays[key])
        assert len(decoded) == 1 + len(other)
        unlaid = dict(real_decode(arena.pointer_frame(other[-1])).meta["shared_memory"])
        for layout in (None, "1", True, 1.0):  # without a whole layout id the heads cannot be trusted
            unlaid["layout"] = layout
            with pytest.raises(P.ProtocolError, match="whole layout id"):
                reader.message(unlaid)
        pointer = real_decode(arena.pointer_frame(other[-1])).meta["shared_memory"]
        pointer["bytes"] -= 8  # not the size of the layout decoded: decoded in full (and refused)
        with pytest.raises(P.ProtocolError, match="truncated|runs past"):
            reader.message(pointer)
    finally:
        arena.end()
        arena.close()
        reader.close()


@pytest.mark.parametrize("pointer, error", [
    ({"name": "psm_no_such_segment", "bytes": 8}, "does not exist on this machine"),
    ({"bytes": 8}, "segment name is 1-200 letters"),
    ({"name": 12, "bytes": 8}, "segment name is 1-200 letters"),
    ({"name": "../etc", "bytes": 8}, "segment name is 1-200 letters"),
    ({"name": "psm_x", "bytes": float("inf")}, "whole byte count"),
    ({"name": "psm_x", "bytes": True}, "whole byte count"),
    (["psm_x", 8], "whole byte count"),
])
def test_a_malformed_pointer_is_a_protocol_error(pointer, error):
    with pytest.raises(P.ProtocolError, match=error):
        ReplyReader().frame(pointer)


def test_a_client_that_did_not_ask_refuses_a_pointer_frame(settings):
    remote = spawn(timeout_s=60.0)
    try:
        remote.shared_memory = False
        remote.configure(settings)
        real = remote._sock.recv

        def pointer_instead(*args, **kwargs):
            real(*args, **kwargs)
            return P.encode(P.Message(P.RESET | P.REPLY, {"shared_memory": {"name": "psm_x", "bytes": 8}}))

        remote._sock.recv = pointer_instead
        with pytest.raises(P.ProtocolError, match="did not set up"):
            remote.reset()
    finally:
        remote._sock.recv = real
        remote.close()


def test_where_no_segment_can_be_made_or_grown_replies_are_inline(settings, monkeypatch):
    def full(*args):
        raise OSError(28, "No space left on device")

    server = Server()
    configure = P.encode(P.Message(P.CONFIGURE, {"settings": settings, "shared_memory": True}))
    with monkeypatch.context() as m:
        m.setattr(shared_memory.os, "posix_fallocate", full)
        layout = P.decode(server.handle(configure)[0]).meta
    assert "shared_memory_segment" not in layout
    reply = P.decode(server.handle(P.encode(P.Message(P.RESET, {"session": layout["session"]})))[0])
    assert reply.kind == P.RESET | P.REPLY and "mask" in reply.arrays
    server.end_all()

    entry = _Open(None, shared_memory=True)  # a segment, confirmed; then a frame too big for it on a full /dev/shm
    entry.acknowledge(entry.arena.name)
    monkeypatch.setattr(shared_memory.os, "posix_fallocate", full)
    big = P.Message(P.STEP | P.REPLY, {}, {"x": np.zeros(2**19)})
    assert P.decode(entry.reply(big)).arrays["x"].shape == (2**19,)
    assert entry.arena is None  # inline from now on
    entry.end()


def test_a_name_removed_from_outside_breaks_nothing(settings):
    server, reader = Server(), ReplyReader()
    configure = P.encode(P.Message(P.CONFIGURE, {"settings": settings, "shared_memory": True}))
    layout = P.decode(server.handle(configure)[0]).meta
    reader.attach(layout["shared_memory_segment"])
    os.unlink(SHM / layout["shared_memory_segment"])  # a /dev/shm cleaner, systemd-logind's RemoveIPC
    request = {"session": layout["session"], "shared_memory_mapped": reader.mapped}
    for _ in range(2):
        pointer = P.decode(server.handle(P.encode(P.Message(P.RESET, request)))[0])
        assert "mask" in P.decode(reader.frame(pointer.meta["shared_memory"])).arrays
    assert server.expire(now=time.monotonic() + 2 * server.limits.idle_timeout_s) == [layout["session"]]
    server.end_all()
    reader.close()


LIFECYCLE = """
import sys, numpy as np
from pathlib import Path
from torchrl_atc.bridge import spawn
for reset in (False, True):
    client = spawn(timeout_s=60.0)
    client.configure({{"source": {day!r}, "split": "test", "batch": 1}})
    name = client._replies.mapped
    if reset:
        client.reset()
    client.close()
    assert not (Path("/dev/shm") / name).exists(), name
"""


def test_closing_leaves_no_segment_and_nothing_on_stderr(synthetic_day):
    done = subprocess.run([sys.executable, "-c", LIFECYCLE.format(day=synthetic_day)], stdin=subprocess.DEVNULL,
                          capture_output=True, text=True, timeout=120)
    assert done.returncode == 0 and done.stderr == "", done.stderr[-2000:]


def test_a_killed_server_leaves_no_segment(settings):
    """Killed while its segment is still named (before the client's first request after
    CONFIGURE): its resource tracker unlinks it."""
    remote = spawn(timeout_s=60.0)
    try:
        remote.configure(settings)
        name = remote._replies.mapped
        assert (SHM / name).exists()
        os.kill(remote.process.pid, signal.SIGKILL)
        assert wait_until(lambda: not (SHM / name).exists(), timeout_s=20), f"{name} outlived its server"
    finally:
        remote.close()

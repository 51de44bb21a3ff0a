"""Replies through shared memory (``torchrl_atc.bridge.shared_memory``): the same arrays as
in-process, private copies, a name in /dev/shm for one step only, and inline replies where
no segment can be made."""

import os
import signal
from pathlib import Path

import numpy as np
import pytest

from torchrl_atc.bridge import protocol as P
from torchrl_atc.bridge import shared_memory
from torchrl_atc.bridge.client import spawn
from torchrl_atc.bridge.server import Server
from torchrl_atc.bridge.shared_memory import ReplyArena, ReplyReader
from torchrl_atc.sim.session import Session

from processes import wait_until

SHM = Path("/dev/shm")
pytestmark = pytest.mark.skipif(not SHM.is_dir(), reason="no POSIX shared memory (/dev/shm) here")


@pytest.fixture
def settings(synthetic_day):
    return {"source": synthetic_day, "split": "test", "batch": 2, "scenarios": [0, 1]}


def test_spawned_replies_come_through_shared_memory_and_equal_the_sessions(settings):
    local, remote = Session(), spawn(timeout_s=60.0)
    try:
        local.configure(settings)
        remote.configure(settings)
        assert remote.shared_memory
        pairs = [(local.reset(), remote.reset())]
        name = remote._replies.mapped
        assert name is not None and (SHM / name).exists()  # named until the next request says it is mapped
        rng = np.random.default_rng(0)
        for _ in range(12):
            action = rng.integers(0, 3, (2, local.n_slots)).astype(np.int8)
            pairs.append((local.step(action), remote.step(action)))
        assert not (SHM / name).exists(), "the segment's name outlived the step after it was made"
        assert remote._replies.mapped == name  # still mapped, no growth for a small day
        for step, (mine, theirs) in enumerate(pairs):  # every reply intact: later ones wrote into the segment too
            assert mine.keys() == theirs.keys()
            for key in mine:
                assert np.array_equal(mine[key], theirs[key]), (step, key)
                assert theirs[key].flags.writeable
        assert remote.timings["shared_memory_replies"] == len(pairs)
    finally:
        remote.close()


def test_a_client_that_does_not_ask_gets_every_reply_inline(settings):
    remote = spawn(timeout_s=60.0)
    try:
        remote.shared_memory = False
        remote.configure(settings)
        remote.reset()
        remote.step(np.ones((2, remote.reset()["mask"].shape[1]), dtype=np.int8))
        assert remote.timings["shared_memory_replies"] == 0 and remote._replies.mapped is None
    finally:
        remote.close()


def test_a_segment_grows_for_a_bigger_frame_and_the_old_name_goes():
    arena, reader = ReplyArena(), ReplyReader()
    try:
        small = P.Message(P.STEP | P.REPLY, {"handle_s": 0.1}, {"x": np.arange(10, dtype=np.float32)})
        big = P.Message(P.STEP | P.REPLY, {}, {"x": np.arange(2**19, dtype=np.float64)})  # 4 MiB > the first segment
        first = P.decode(arena.pointer_frame(small))
        assert first.arrays == {} and first.kind == P.STEP | P.REPLY
        got = P.decode(reader.frame(first.meta["shared_memory"]))
        assert got.meta == small.meta and np.array_equal(got.arrays["x"], small.arrays["x"])
        old = reader.mapped
        second = P.decode(arena.pointer_frame(big, mapped=old))
        assert not (SHM / old).exists()
        assert second.meta["shared_memory"]["name"] != old
        assert np.array_equal(P.decode(reader.frame(second.meta["shared_memory"])).arrays["x"], big.arrays["x"])
        assert (SHM / reader.mapped).exists()
        with pytest.raises(P.ProtocolError, match="does not fit"):
            reader.frame({"name": reader.mapped, "bytes": 2**40})
    finally:
        arena.release()
        reader.close()
    with pytest.raises(P.ProtocolError, match="does not exist on this machine"):
        ReplyReader().frame({"name": "psm_no_such_segment", "bytes": 8})
    with pytest.raises(P.ProtocolError, match="needs a name and a byte count"):
        ReplyReader().frame({"bytes": 8})


def test_a_server_that_cannot_make_a_segment_answers_inline(settings, monkeypatch):
    def no_shm(*args, **kwargs):
        raise OSError(28, "No space left on device")

    monkeypatch.setattr(shared_memory, "SharedMemory", no_shm)
    server = Server()
    configure = P.encode(P.Message(P.CONFIGURE, {"settings": settings, "shared_memory": True}))
    layout = P.decode(server.handle(configure)[0]).meta
    for _ in range(2):
        reply = P.decode(server.handle(P.encode(P.Message(P.RESET, {"session": layout["session"]})))[0])
        assert reply.kind == P.RESET | P.REPLY and "shared_memory" not in reply.meta and "mask" in reply.arrays
    server.end_all()


def test_a_killed_server_leaves_no_segment(settings):
    """Killed in the one step where its segment is still named: its resource tracker unlinks it."""
    remote = spawn(timeout_s=60.0)
    try:
        remote.configure(settings)
        remote.reset()
        name = remote._replies.mapped
        assert (SHM / name).exists()
        os.kill(remote.process.pid, signal.SIGKILL)
        assert wait_until(lambda: not (SHM / name).exists(), timeout_s=20), f"{name} outlived its server"
    finally:
        remote.close()

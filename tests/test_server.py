"""The simulator server as a real process on real sockets: it answers every frame, survives
garbage, dies with its parent, stops cleanly on signals, and clients notice when it is gone.

Every wait here is bounded, and every process a test starts is stopped by a fixture even when
the test fails. Only ipc and loopback addresses are used.
"""

import os
import re
import select
import shutil
import signal
import stat
import struct
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path

import numpy as np
import pynng
import pytest

from torchrl_atc.bridge import protocol as P
from torchrl_atc.bridge import urls
from torchrl_atc.bridge.client import ServerUnavailable, SimClient, spawn
from torchrl_atc.bridge.protocol import Message, VersionMismatch, decode, encode
from torchrl_atc.bridge.server import Limits, Server
from torchrl_atc.keys import KEEP
from torchrl_atc.sim.session import Session

from processes import exited, wait_until

MAX_FRAME_MB = 1
LIMIT = MAX_FRAME_MB * 2**20
REPLY_TIMEOUT_MS = 10_000


# --------------------------------------------------------------------- helpers
def frame_with(frame: bytes, *, version: int | None = None, kind: int | None = None) -> bytes:
    """``frame`` with its header's version or kind replaced."""
    b = bytearray(frame)
    if version is not None:
        struct.pack_into("<H", b, 4, version)
    if kind is not None:
        struct.pack_into("<H", b, 6, kind)
    return bytes(b)


def raw(kind: int, meta: bytes) -> bytes:
    """A frame with hand-written meta bytes and no arrays."""
    return struct.pack("<4sHHII", P.MAGIC, P.VERSION, kind, len(meta), 0) + meta


class Servers:
    """Starts ``sim serve`` processes and guarantees they are gone at the end of the test.

    They serve the synthetic day's directory and know ``OWNER`` as their owner's token."""

    def __init__(self, tmp_path: Path, allow_dir: str):
        self.tmp_path, self.allow_dir = tmp_path, allow_dir
        self.procs: list[subprocess.Popen] = []
        self.logs: list[Path] = []
        self.foreign: list[int] = []  # pids of our grandchildren, to kill (not reap) if they linger

    def start(self, url: str, *args: str) -> subprocess.Popen:
        log = self.tmp_path / f"server{len(self.procs)}.log"
        with open(log, "wb") as err:
            proc = subprocess.Popen(
                [sys.executable, "-m", "torchrl_atc.bridge.server", "--listen", url, "--allow-dir", self.allow_dir,
                 *args],
                stdin=subprocess.DEVNULL, stdout=subprocess.DEVNULL, stderr=err,
                env=dict(os.environ, TORCHRL_ATC_OWNER_TOKEN=OWNER),
            )
        self.procs.append(proc)
        self.logs.append(log)
        return proc

    def log(self) -> str:
        return "\n".join(f"--- {p.name}:\n{p.read_text(errors='replace')}" for p in self.logs if p.exists())

    def cleanup(self) -> None:
        for proc in self.procs:
            if proc.poll() is None:
                proc.kill()
            try:
                proc.wait(timeout=10)
            except subprocess.TimeoutExpired:
                pass
        for pid in self.foreign:
            if not exited(pid):
                try:
                    os.kill(pid, signal.SIGKILL)
                except ProcessLookupError:
                    pass


OWNER = "owner-token-of-the-tests"


@pytest.fixture
def servers(tmp_path, synthetic_day):
    s = Servers(tmp_path, str(Path(synthetic_day).parent))
    yield s
    s.cleanup()


@pytest.fixture
def settings(synthetic_day):
    """A CONFIGURE's settings: one test scenario of the synthetic day."""
    return {"source": synthetic_day, "split": "test", "batch": 1}


@pytest.fixture
def sock_url(tmp_path):
    path = tmp_path / "s.sock"
    assert len(str(path)) < 100, f"{path} is too long for an ipc socket"
    return f"ipc://{path}"


@pytest.fixture
def req(request):
    """Raw REQ sockets that are closed at the end of the test."""
    socks = []

    def make(url: str, timeout_ms: int = REPLY_TIMEOUT_MS) -> pynng.Req0:
        sock = pynng.Req0(resend_time=-1, recv_timeout=timeout_ms, send_timeout=timeout_ms)
        sock.dial(url, block=False)
        socks.append(sock)
        return sock

    yield make
    for sock in socks:
        sock.close()


@pytest.fixture
def clients():
    """SimClients that are closed at the end of the test (which stops the servers they spawned)."""
    made = []
    yield made
    for client in made:
        try:
            client.close()
        except Exception:
            if client.process is not None and client.process.poll() is None:
                client.process.kill()
                client.process.wait(timeout=10)


def exchange(sock: pynng.Req0, frame: bytes, servers: Servers | None = None, what: str = "") -> Message:
    try:
        sock.send(frame)
        return decode(sock.recv())
    except pynng.NNGException as exc:
        alive = [p.poll() for p in servers.procs] if servers else "?"
        pytest.fail(f"no reply to {what or 'a frame'} of {len(frame)} bytes: {exc!r} (server exit codes {alive})\n"
                    f"{servers.log() if servers else ''}")


def start_and_hello(servers: Servers, req, url: str, *args: str):
    """A standalone server at ``url`` and its HELLO reply (waits for it to come up)."""
    proc = servers.start(url, "--max-frame-mb", str(MAX_FRAME_MB), *args)
    sock = req(url, timeout_ms=60_000)
    reply = exchange(sock, encode(Message(P.HELLO)), servers, "HELLO")
    sock.recv_timeout = sock.send_timeout = REPLY_TIMEOUT_MS
    return proc, sock, reply


# ------------------------------------------------------------ a live server
def test_server_answers_hello_and_its_socket_is_private(servers, req, sock_url):
    proc, sock, reply = start_and_hello(servers, req, sock_url)
    assert reply.kind == P.HELLO | P.REPLY
    assert reply.meta["protocol"] == P.VERSION
    assert reply.meta["server"] == "torchrl-atc" and reply.meta["pid"] == proc.pid
    mode = os.stat(urls.ipc_path(sock_url)).st_mode
    assert stat.S_ISSOCK(mode) and stat.S_IMODE(mode) == 0o600


def fuzz_frames(rng: np.random.Generator, n_slots: int | None, settings: dict, sid: str | None = None):
    """(what, frame, pattern) triples that must all be answered with an ERROR.

    ``n_slots`` None: no session is open yet (any well-formed STEP, RESET, SEED or LOOKAHEAD
    names none, so bit flips that leave the kind alone must still fail). Else session ``sid``
    is configured and reset, and only frames that are wrong in any state are made, plus
    STEPs and RESETs of the wrong shapes in that session."""
    action = np.ones((1, n_slots or 5), dtype=np.int8)
    valid = [
        encode(Message(P.STEP, {}, {"action": action})),
        encode(Message(P.RESET, {}, {"which": np.ones(1, dtype=bool)})),
        encode(Message(P.CONFIGURE, {"settings": settings})),
        encode(Message(P.SEED, {"seed": 3})),
        encode(Message(P.HELLO, {"x": list(range(20))}, {"a": np.arange(12, dtype=np.float64).reshape(3, 4)})),
    ]
    out_of_order = [
        (encode(Message(P.STEP, {}, {"action": action})), "CONFIGURE first"),
        (encode(Message(P.RESET)), "CONFIGURE first"),
        (encode(Message(P.RESET, {}, {"which": np.ones(1, dtype=bool)})), "CONFIGURE first"),
        (encode(Message(P.LOOKAHEAD)), "CONFIGURE first"),
        (encode(Message(P.SEED, {"seed": 1})), "CONFIGURE first"),
        (encode(Message(P.STEP, {"session": "0" * 32}, {"action": action})), "not open on this server"),
    ]
    bad_settings = [
        ({**settings, "bogus": 1}, "unknown session settings"),
        ({**settings, "source": "no-such-source"}, "unknown source"),
        ({**settings, "batch": -1}, "batch must be between 1 and"),
        ({**settings, "batch": 0}, "batch must be between 1 and"),
        ({**settings, "split": "nope"}, "unknown split"),
        ({**settings, "options": {"warp": 9}}, "unknown simulator options"),
        ({**settings, "scenarios": [10**6]}, "scenarios must be indices"),
        ({**settings, "reward": "nope"}, "unknown reward preset"),
        ([1, 2, 3], "Error"),
        ("settings", "Error"),
    ]
    header_garbage = [
        (b"", "shorter than the 16-byte header"),
        (frame_with(valid[0], version=P.VERSION + 1), rf"version {P.VERSION + 1}\b.*speaks {P.VERSION}"),
        (frame_with(valid[0], version=0), "version 0"),
        (raw(P.SEED, b'{"seed": ' + b"9" * 5000 + b"}"), "not UTF-8 JSON"),
        (raw(P.SEED, b'{"seed": ' + b"[" * 50_000 + b"]" * 50_000 + b"}"), "not UTF-8 JSON"),
        # an error message quoting this must still fit in a frame (3x larger once JSON-escaped)
        (raw(P.SEED, ('{"seed": "' + "\U0001F600" * 200_000 + '"}').encode()), "CONFIGURE first"),
        (raw(P.CONFIGURE, ('{"settings": {' + ",".join(f'"é{i:06d}": 0' for i in range(60_000)) + "}}").encode()),
         "unknown session settings"),
    ]
    wrong_shapes = []
    if n_slots is not None:
        own = {"session": sid}
        for shape in [(), (1,), (n_slots,), (1, n_slots + 1), (1, n_slots - 1), (2, n_slots), (1, n_slots, 1), (0, 0)]:
            wrong_shapes.append((encode(Message(P.STEP, own, {"action": np.ones(shape, dtype=np.int8)})),
                                 f"action must have shape .*got {shape}".replace("(", r"\(").replace(")", r"\)")))
        wrong_shapes += [
            (encode(Message(P.STEP, own)), "needs an 'action' array"),
            (encode(Message(P.STEP, own, {"actions": action})), "needs an 'action' array"),
            (encode(Message(P.STEP, own, {"action": np.full_like(action, 3)})), "actions must be 0"),
            (encode(Message(P.STEP, own, {"action": np.full_like(action, -1)})), "actions must be 0"),
            (encode(Message(P.RESET, own, {"which": np.ones(3, dtype=bool)})), "'which' must have 1 entries"),
            (encode(Message(P.SEED, own | {"seed": "abc"})), "seed must be a whole number"),
            (encode(Message(P.SEED, own | {"seed": 1.5})), "seed must be a whole number"),
            (encode(Message(P.SEED, own)), "needs a 'seed' field"),
        ]

    def truncated():
        frame = valid[rng.integers(len(valid))]
        return "truncated frame", frame[: rng.integers(len(frame))], None

    def random_bytes():
        return "random bytes", rng.integers(0, 256, rng.integers(0, 300), dtype=np.uint8).tobytes(), None

    def bit_flips():  # anything but the kind field: whatever results is out of order or malformed
        frame = bytearray(valid[rng.choice([0, 1, 3])])
        for _ in range(rng.integers(1, 4)):
            pos = rng.integers(len(frame) * 8)
            while pos // 8 in (6, 7):
                pos = rng.integers(len(frame) * 8)
            frame[pos // 8] ^= 1 << (pos % 8)
        return "bit flips", bytes(frame), None

    def reply_kind():
        kind = int(rng.choice(sorted(P.KIND_NAMES)))
        frame = encode(Message(kind | P.REPLY, {"protocol": 1}))
        return f"{P.KIND_NAMES[kind]} reply", frame, "not a .*reply|not a ERROR"

    def error_request():
        return "ERROR request", P.error("hi"), "does not take ERROR"

    def oversized():
        size = int(rng.integers(LIMIT + 1, int(1.9 * LIMIT)))
        n = size - len(encode(Message(P.STEP, {}, {"action": np.zeros(0, dtype=np.int8)})))
        frame = encode(Message(P.STEP, {}, {"action": np.zeros(n, dtype=np.int8)}))
        assert LIMIT < len(frame) < 2 * LIMIT
        return "oversized frame", frame, f"frame of {len(frame)} bytes exceeds the limit of {LIMIT}"

    def pick(items, what):
        def make():
            frame, pattern = items[rng.integers(len(items))]
            return what, frame, pattern
        return make

    def bad_configure():
        bad, pattern = bad_settings[rng.integers(len(bad_settings))]
        return f"CONFIGURE {bad}", encode(Message(P.CONFIGURE, {"settings": bad})), pattern

    makers = [truncated, random_bytes, reply_kind, error_request, bad_configure, pick(header_garbage, "header garbage")]
    weights = [6, 6, 2, 1, 2, 1]
    if n_slots is None:
        makers += [bit_flips, pick(out_of_order, "out of order")]
        weights += [6, 2]
    else:
        makers.append(pick(wrong_shapes, "wrong shape"))
        weights.append(4)
    p = np.asarray(weights, dtype=float) / sum(weights)
    while True:
        if rng.random() < 0.03:
            yield oversized()
        else:
            yield makers[rng.choice(len(makers), p=p)]()


def check_error(reply: Message, what: str, pattern: str | None) -> None:
    assert reply.kind == P.ERROR, f"{what}: got a {reply.name}, expected an ERROR"
    message = reply.meta.get("message", "")
    assert message, f"{what}: an ERROR without a message"
    if pattern is not None:
        assert re.search(pattern, message), f"{what}: {message[:300]!r} does not match {pattern!r}"


def test_fuzzed_frames_all_get_errors_and_the_server_lives_on(servers, req, sock_url, settings):
    proc, sock, _ = start_and_hello(servers, req, sock_url)
    rng = np.random.default_rng(20240611)
    counts: dict[str, int] = {}
    start = time.perf_counter()

    def send_all(frames, n):
        for i, (what, frame, pattern) in zip(range(n), frames):
            key = what.split(" {")[0].split(" [")[0]
            counts[key] = counts.get(key, 0) + 1
            check_error(exchange(sock, frame, servers, what), what, pattern)
            if i % 25 == 0:
                assert proc.poll() is None, f"the server died after {what}\n{servers.log()}"

    # unconfigured: garbage, out-of-order requests, bad settings, bit flips
    send_all(fuzz_frames(rng, None, settings), 200)
    # configured and reset through the same raw socket, then wrong shapes among more garbage
    layout = exchange(sock, encode(Message(P.CONFIGURE, {"settings": settings})), servers, "CONFIGURE")
    assert layout.kind == P.CONFIGURE | P.REPLY, layout.meta
    n_slots, own = layout.meta["slots"], {"session": layout.meta["session"]}
    reset = exchange(sock, encode(Message(P.RESET, own)), servers, "RESET")
    assert reset.kind == P.RESET | P.REPLY and reset.arrays["mask"].shape == (1, n_slots)
    keep = encode(Message(P.STEP, own, {"action": np.full((1, n_slots), KEEP, np.int8)}))
    for _ in range(100):  # until aircraft are in the sky, so that actions out of range are checked
        if reset.arrays["mask"].any():
            break
        reset = exchange(sock, keep, servers, "STEP")
        assert reset.kind == P.STEP | P.REPLY, reset.meta
    assert reset.arrays["mask"].any()
    send_all(fuzz_frames(rng, n_slots, settings, own["session"]), 100)
    # the session survived all that: a good STEP still goes through on the raw socket
    good = exchange(sock, encode(Message(P.STEP, own, {"action": np.full((1, n_slots), KEEP, np.int8)})), servers)
    assert good.kind == P.STEP | P.REPLY and good.arrays["reward"].shape == (1, n_slots)
    elapsed = time.perf_counter() - start
    assert proc.poll() is None, servers.log()
    assert sum(counts.values()) == 300
    for what in ("truncated frame", "random bytes", "bit flips", "oversized frame", "CONFIGURE", "out of order",
                 "wrong shape", "header garbage"):
        assert any(k.startswith(what) for k in counts), (what, counts)
    sock.close()

    # a well-behaved client on a new connection: configure, reset and step
    client = SimClient(sock_url, timeout_s=30.0)
    try:
        layout = client.configure(settings)
        obs = client.reset()
        assert obs["mask"].shape == (1, layout["slots"]) and obs["flight"].shape == (1, layout["slots"])
        out = client.step(np.full((1, layout["slots"]), KEEP, dtype=np.int8))
        assert out["reward"].shape == (1, layout["slots"]) and np.isfinite(out["reward"]).all()
        assert out["time_s"][0] > obs["time_s"][0]
    finally:
        client.close()
    assert proc.poll() is None
    assert elapsed < 30, f"300 fuzz frames took {elapsed:.1f} s"


def test_frames_over_twice_the_limit_are_dropped_by_the_socket_not_the_server(servers, req, sock_url):
    """Documented behaviour: the transport drops them (no reply); the server goes on serving."""
    proc, sock, _ = start_and_hello(servers, req, sock_url)
    sock.recv_timeout = 1000
    sock.send(b"\0" * (2 * LIMIT + 1024))
    with pytest.raises((pynng.Timeout, pynng.ConnectionReset)):  # the server's end closes that connection
        sock.recv()
    assert proc.poll() is None
    fresh = req(sock_url)
    assert exchange(fresh, encode(Message(P.HELLO)), servers).kind == P.HELLO | P.REPLY


def test_handle_in_process_answers_malformed_frames_with_errors():
    server = Server(Limits(max_frame_bytes=LIMIT), owner=OWNER)
    seed = encode(Message(P.SEED, {"seed": 1}))
    cases = [
        (b"", "shorter"),
        (b"TATC" + b"\xff" * 40, "version"),
        (b"XXXX" + b"\0" * 12, "bad magic"),
        (seed[:-1], "truncated|not UTF-8 JSON"),
        (seed + b"\0", "stray bytes"),
        (frame_with(seed, version=P.VERSION + 1), f"version {P.VERSION + 1}"),
        (frame_with(seed, kind=99), "unknown message kind 99"),
        (encode(Message(P.STEP | P.REPLY)), "not a STEP reply"),
        (P.error("x"), "does not take ERROR"),
        (seed, "CONFIGURE first"),
        (encode(Message(P.STEP, {"session": "abc"}, {"action": np.zeros((1, 3), np.int8)})), "not open"),
        (encode(Message(P.STEP, {"session": ["abc"]})), "session ids are short strings"),
        (encode(Message(P.CONFIGURE, {"settings": {"batch": -1}})), "batch must be between 1 and"),
        (encode(Message(P.CONFIGURE, {"settings": {"slots": 0}})), "slots must be a whole number"),
        (encode(Message(P.CONFIGURE, {"settings": {"slots": 2.5}})), "slots must be a whole number"),
        (encode(Message(P.CONFIGURE, {"settings": [1]})), "must be a JSON object"),
        (encode(Message(P.SHUTDOWN)), "SHUTDOWN needs the token"),
        (encode(Message(P.SHUTDOWN, {"owner": "guess"})), "SHUTDOWN needs the token"),
        (raw(P.SEED, b'{"seed": ' + b"[" * 100_000 + b"]" * 100_000 + b"}"), "JSON"),
        (raw(P.SEED, ('{"seed": "' + "\U0001F600" * 200_000 + '"}').encode()), "CONFIGURE first"),
    ]
    for frame, pattern in cases:
        reply, stop = server.handle(frame)
        assert stop is False
        check_error(decode(reply), repr(frame[:20]), pattern)
        assert len(reply) < P.MAX_META_BYTES
    reply, stop = Server(Limits(max_frame_bytes=10)).handle(encode(Message(P.HELLO)))  # over this server's limit
    assert not stop
    check_error(decode(reply), "HELLO over the limit", "exceeds the limit of 10")
    reply, stop = server.handle(encode(Message(P.HELLO)))
    assert decode(reply).kind == P.HELLO | P.REPLY and not stop
    reply, stop = server.handle(encode(Message(P.SHUTDOWN, {"owner": OWNER})))
    assert decode(reply).kind == P.SHUTDOWN | P.REPLY and stop


def test_actions_that_are_not_whole_numbers_are_refused_not_truncated(settings):
    session = Session()
    session.configure({**settings, "scenarios": [0]})
    keep = np.ones((1, session.n_slots), dtype=np.int8)
    out = session.reset()
    while not out["mask"].any():  # until the first aircraft is airborne
        out = session.step(keep)
    with pytest.raises(ValueError, match="actions must be integers 0, 1 or 2 .*continuous_actions=True.*, got dtype "
                                         "float32"):
        session.step(np.full((1, session.n_slots), 1.7, dtype=np.float32))
    with pytest.raises(ValueError, match="0 \\(slow down\\), 1 \\(keep\\) or 2"):
        session.step(np.full((1, session.n_slots), 3, dtype=np.int8))
    session.step(keep)  # the session is still usable


# ------------------------------------------------------------ ending servers
def test_dead_server_raises_server_unavailable_with_its_exit_code_at_once(clients, settings):
    """The client's timeout is long; it learns of the death from the child process, not the socket."""
    client = spawn(timeout_s=60.0)
    clients.append(client)
    layout = client.configure(settings)
    client.reset()
    assert client.server["pid"] == client.process.pid
    os.kill(client.process.pid, signal.SIGKILL)
    start = time.monotonic()
    with pytest.raises(ServerUnavailable) as info:
        client.step(np.full((1, layout["slots"]), KEEP, dtype=np.int8))
    took = time.monotonic() - start
    assert took < 1.0, f"ServerUnavailable after {took:.1f} s"
    message = str(info.value)
    assert "exited with code -9" in message and str(client.process.pid) in message, message
    with pytest.raises(ServerUnavailable):  # and again, not a hang, on the next request
        client.lookahead()


PARENT = """
import sys, time
from torchrl_atc.bridge import spawn
client = spawn(timeout_s=30.0)
print(client.server["pid"], client.url, flush=True)
time.sleep(120)
"""


def test_spawned_server_dies_with_its_parent(servers, tmp_path):
    with open(tmp_path / "parent.log", "wb") as err:
        parent = subprocess.Popen([sys.executable, "-c", PARENT], stdin=subprocess.DEVNULL, stdout=subprocess.PIPE,
                                  stderr=err, env=dict(os.environ))
    servers.procs.append(parent)
    servers.logs.append(tmp_path / "parent.log")
    ready, _, _ = select.select([parent.stdout], [], [], 60)
    assert ready, f"the parent printed nothing in 60 s\n{servers.log()}"
    line = parent.stdout.readline().decode().split()
    assert len(line) == 2, f"unexpected parent output {line}\n{servers.log()}"
    pid, url = int(line[0]), line[1]
    servers.foreign.append(pid)
    sock_dir = Path(urls.ipc_path(url)).parent
    try:
        assert not exited(pid), "the server is not running"
        parent.kill()
        parent.wait(timeout=10)
        assert wait_until(lambda: exited(pid), 5.0), f"server {pid} outlived its parent by 5 s"
        # it stopped cleanly, removing its socket file and the private directory the dead parent could not
        assert wait_until(lambda: not sock_dir.exists(), 2.0), list(sock_dir.iterdir())
    finally:
        parent.stdout.close()
        if sock_dir.name.startswith("torchrl-atc-") and sock_dir.parent == Path(tempfile.gettempdir()):
            shutil.rmtree(sock_dir, ignore_errors=True)  # the dead parent could not remove it


@pytest.mark.parametrize("sig", [signal.SIGTERM, signal.SIGINT], ids=["SIGTERM", "SIGINT"])
def test_signal_stops_a_standalone_server_cleanly(servers, req, sock_url, sig):
    proc, _, _ = start_and_hello(servers, req, sock_url)
    path = Path(urls.ipc_path(sock_url))
    assert path.exists()
    start = time.monotonic()
    proc.send_signal(sig)
    assert proc.wait(timeout=5) == 0, servers.log()
    assert time.monotonic() - start < 2.5
    assert not path.exists(), "the server left its socket file behind"


def test_a_server_stopped_while_it_answers_exits_cleanly(servers, req, tmp_path):
    """SIGTERM while four clients keep sending HELLOs: the workers leave before the socket
    closes (closing it under a context's send hung or panicked the server in 6 of 20 tries)."""
    for attempt in range(6):
        url = f"ipc://{tmp_path}/busy{attempt}.sock"
        proc, _, _ = start_and_hello(servers, req, url)
        socks, stop = [req(url) for _ in range(4)], threading.Event()

        def hammer(sock):
            while not stop.is_set():
                try:
                    sock.send(encode(Message(P.HELLO)))
                    sock.recv()
                except pynng.NNGException:
                    return

        threads = [threading.Thread(target=hammer, args=(sock,)) for sock in socks]
        for thread in threads:
            thread.start()
        time.sleep(0.05 + 0.01 * attempt)
        proc.send_signal(signal.SIGTERM)
        try:
            code = proc.wait(timeout=10)
        finally:
            stop.set()
            for sock in socks:
                sock.close()
            for thread in threads:
                thread.join(timeout=10)
        assert code == 0 and "panic" not in servers.log(), f"attempt {attempt}: exit code {code}\n{servers.log()}"


def test_shutdown_request_stops_the_server_only_with_the_owners_token(servers, req, sock_url):
    proc, sock, _ = start_and_hello(servers, req, sock_url)
    for meta in ({}, {"owner": "guess"}, {"owner": OWNER[:-1]}, {"owner": 1}):
        check_error(exchange(sock, encode(Message(P.SHUTDOWN, meta)), servers), f"SHUTDOWN {meta}", "PermissionError")
    assert proc.poll() is None
    assert exchange(sock, encode(Message(P.SHUTDOWN, {"owner": OWNER})), servers).kind == P.SHUTDOWN | P.REPLY
    assert proc.wait(timeout=5) == 0
    assert not Path(urls.ipc_path(sock_url)).exists()


def test_a_server_a_user_starts_says_where_it_listens_and_nothing_else(servers, req, sock_url):
    proc, sock, _ = start_and_hello(servers, req, sock_url)
    assert exchange(sock, encode(Message(P.SHUTDOWN, {"owner": OWNER})), servers).kind == P.SHUTDOWN | P.REPLY
    assert proc.wait(timeout=5) == 0
    # one line, and no traceback of a context closed after its socket on the way out
    assert servers.logs[0].read_text() == f"torchrl-atc simulator serving at {sock_url} (pid {proc.pid})\n"


def test_spawned_environments_leave_stderr_empty(synthetic_day):
    code = (f"from torchrl_atc.envs import ATCEnv\n"
            f"for _ in range(3):\n"
            f"    env = ATCEnv({synthetic_day!r}, split='test', num_scenarios=2, backend='spawn')\n"
            f"    env.rand_step(env.reset())\n"
            f"    env.close()\n")
    done = subprocess.run([sys.executable, "-c", code], stdin=subprocess.DEVNULL, capture_output=True, text=True,
                          timeout=120)
    assert done.returncode == 0 and done.stderr == "", done.stderr[-2000:]


def test_closing_a_client_keeps_the_directory_of_an_explicit_ipc_address(clients, tmp_path):
    """Only the private directory that ``spawn`` made itself may be removed on close."""
    keep = tmp_path / "mine"
    keep.mkdir()
    (keep / "precious.txt").write_text("do not delete")
    client = spawn(f"ipc://{keep / 's.sock'}", timeout_s=30.0)
    clients.append(client)
    client.close()
    assert client.process.poll() is not None
    assert (keep / "precious.txt").read_text() == "do not delete"
    private = spawn(timeout_s=30.0)
    clients.append(private)
    sock_dir = Path(urls.ipc_path(private.url)).parent
    assert sock_dir.is_dir()
    private.close()
    assert not sock_dir.exists()


# ------------------------------------------------------------ versions
def test_server_answers_another_version_with_an_error_naming_both(servers, req, sock_url):
    proc, sock, _ = start_and_hello(servers, req, sock_url)
    other = P.VERSION + 1
    for frame in (frame_with(encode(Message(P.HELLO)), version=other),
                  frame_with(encode(Message(P.STEP, {}, {"action": np.zeros((1, 2), np.int8)})), version=other)):
        reply = exchange(sock, frame, servers)
        check_error(reply, f"version {other}", rf"VersionMismatch: .*version {other}\b.*speaks {P.VERSION}\b")
    assert exchange(sock, encode(Message(P.HELLO)), servers).kind == P.HELLO | P.REPLY
    assert proc.poll() is None


def test_client_refuses_a_reply_of_another_version(sock_url):
    reply = frame_with(encode(Message(P.HELLO | P.REPLY, {"protocol": P.VERSION + 1, "pid": 1})), version=P.VERSION + 1)
    with pytest.raises(VersionMismatch, match=rf"version {P.VERSION + 1}\b.*speaks {P.VERSION}\b"):
        decode(bytearray(reply))
    # a fake server of the next version, on a real socket
    served = []
    with pynng.Rep0(recv_timeout=20_000, send_timeout=5_000) as rep:
        rep.listen(sock_url)

        def serve_one():
            try:
                served.append(rep.recv())
                rep.send(reply)
            except pynng.NNGException as exc:
                served.append(exc)

        thread = threading.Thread(target=serve_one, daemon=True)
        thread.start()
        with pytest.raises(VersionMismatch, match=f"version {P.VERSION + 1}"):
            SimClient(sock_url, timeout_s=10.0)
        thread.join(timeout=10)
    assert not thread.is_alive()
    assert decode(served[0]).kind == P.HELLO


# ------------------------------------------------------------ addresses
def test_listen_url():
    assert urls.listen_url("tcp://:5555") == "tcp://127.0.0.1:5555"
    assert urls.listen_url("tcp://5555") == "tcp://127.0.0.1:5555"
    assert urls.listen_url("tcp://0.0.0.0:5555") == "tcp://0.0.0.0:5555"
    assert urls.listen_url("tcp://127.0.0.2:80") == "tcp://127.0.0.2:80"
    assert urls.listen_url("tcp://localhost:6000") == "tcp://localhost:6000"
    assert urls.listen_url("ipc:///tmp/x.sock") == "ipc:///tmp/x.sock"
    for bad in ("http://x", "tcp://localhost", "tcp://host:", "tcp://", "inproc://a", "", "5555"):
        with pytest.raises(ValueError):
            urls.listen_url(bad)
    assert urls.ipc_path("ipc:///tmp/x.sock") == "/tmp/x.sock" and urls.ipc_path("tcp://:1") is None


def test_default_address_is_a_private_ipc_socket():
    made = [urls.listen_url(None), urls.listen_url(None)]
    try:
        assert made[0] != made[1]
        for url in made:
            assert url.startswith("ipc://")
            path = Path(urls.ipc_path(url))
            assert path.parent.is_dir() and not path.exists()
            assert list(path.parent.iterdir()) == []
            assert stat.S_IMODE(path.parent.stat().st_mode) == 0o700
    finally:
        for url in made:
            shutil.rmtree(Path(urls.ipc_path(url)).parent, ignore_errors=True)

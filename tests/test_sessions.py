"""A server shared by clients that must not see each other, and requests that must not lie.

The probes of the reliability table in the README: two clients on one server each get their
solo rollout; nonsense settings are each refused with a message that names the field; a big
request is refused before anything is allocated; a failed STEP changes nothing; a dead
server is noticed at once and no private directory outlives its parent; errors keep their
type across the bridge; tcp needs the shared secret; sources stay inside the served
directories. Real processes on real sockets (ipc, and tcp on loopback only), every wait bounded.
"""

import math
import os
import pickle
import shutil
import signal
import socket
import subprocess
import sys
import tempfile
import threading
import time
import tracemalloc
from pathlib import Path

import numpy as np
import pytest

from torchrl_atc.bridge import protocol as P
from torchrl_atc.bridge.client import SimClient, spawn
from torchrl_atc.bridge.server import Limits, Server, ServerFullError, UnknownSessionError
from torchrl_atc.keys import KEEP, N_ACTIONS
from torchrl_atc.sim.config import SimConfig
from torchrl_atc.sim.session import MemoryLimitError, Session
from torchrl_atc.sim.slots import SlotsExhaustedError

from processes import exited, wait_until

SECRET = "a-shared-secret-for-tests-only"


def solo_rollout(settings: dict, seed: int, steps: int) -> list[dict]:
    """What one session alone produces: the replies to RESET and ``steps`` seeded random STEPs."""
    session = Session()
    session.configure(settings)
    return drive(session, seed, steps)


def drive(session, seed: int, steps: int, between=None) -> list[dict]:
    rng = np.random.default_rng(seed)
    out = [session.reset()]
    for _ in range(steps):
        if between is not None:
            between()
        action = rng.integers(0, N_ACTIONS, out[-1]["mask"].shape).astype(np.int8)
        out.append(session.step(action))
    return out


def same(a: list[dict], b: list[dict]) -> bool:
    return len(a) == len(b) and all(x.keys() == y.keys() and all(np.array_equal(x[k], y[k]) for k in x)
                                    for x, y in zip(a, b))


# ------------------------------------------------------------ one session per client
def test_clients_of_one_server_each_get_exactly_their_solo_rollout(standalone_server, synthetic_day):
    """Three clients step in lockstep on one server; two of them with the very same settings."""
    settings = [{"source": synthetic_day, "split": "test", "batch": 2, "seed": s} for s in (0, 0, 3)]
    url, _ = standalone_server()
    clients = [SimClient(url, timeout_s=30.0, connect_timeout_s=60.0) for _ in settings]
    try:
        for client, s in zip(clients, settings):
            client.configure(s)
        assert len({c.session for c in clients}) == 3
        rng = [np.random.default_rng(i) for i in range(3)]
        got = [[c.reset()] for c in clients]
        for _ in range(40):
            for i, client in enumerate(clients):  # interleaved: each request between the others'
                action = rng[i].integers(0, N_ACTIONS, got[i][-1]["mask"].shape).astype(np.int8)
                got[i].append(client.step(action))
        for i in range(3):
            assert same(got[i], solo_rollout(settings[i], i, 40)), f"client {i} saw another client's steps"
        assert got[0][-1]["mask"].any(), "no aircraft flew: the comparison proves nothing"
    finally:
        for client in clients:
            client.close()


def test_session_cap_memory_budget_idle_expiry_and_stale_ids(synthetic_day):
    settings = {"source": synthetic_day, "split": "test"}
    one = Session()
    need = one.configure(settings)["estimated_bytes"]
    server = Server(Limits(max_sessions=2, max_memory_bytes=int(2.5 * need), idle_timeout_s=5.0))
    a = server.configure(None, settings)["session"]
    b = server.configure(None, settings)["session"]
    with pytest.raises(ServerFullError, match="maximum of 2 sessions"):
        server.configure(None, settings)
    with pytest.raises(MemoryLimitError, match="needs about"):  # a bigger layout for b does not fit beside a
        server.configure(b, settings | {"batch": 64})
    server.close(b)
    with pytest.raises(UnknownSessionError, match="was closed by its client"):
        server.configure(b, settings)
    c = server.configure(None, settings)["session"]
    assert server.expire(time.monotonic() + 1.0) == []
    assert sorted(server.expire(time.monotonic() + 10.0)) == sorted([a, c])
    reply = P.decode(server.handle(P.encode(P.Message(P.RESET, {"session": a})))[0])
    assert reply.kind == P.ERROR and "expired after 5 s without a request" in reply.meta["message"]
    assert reply.meta["bases"] == ["LookupError"]
    reply = P.decode(server.handle(P.encode(P.Message(P.RESET, {"session": "f" * 32})))[0])
    assert "is not open on this server" in reply.meta["message"]


def test_a_heavy_request_does_not_hold_up_another_clients_hello(standalone_server, data_dir):
    """Parsing the Europe day takes seconds; a HELLO meanwhile is answered at once."""
    url, _ = standalone_server()
    heavy, light = SimClient(url, timeout_s=120.0, connect_timeout_s=60.0), SimClient(url, timeout_s=10.0)
    done, took = threading.Event(), []

    def configure():
        start = time.perf_counter()
        heavy.configure({"source": "so6", "batch": 2})
        took.append(time.perf_counter() - start)
        done.set()
    try:
        worker = threading.Thread(target=configure)
        worker.start()
        time.sleep(0.3)
        waits = []
        while not done.is_set() and len(waits) < 50:
            start = time.perf_counter()
            light.request(P.HELLO)
            waits.append(time.perf_counter() - start)
            time.sleep(0.05)
        worker.join(timeout=120)
        assert done.is_set()
        assert len(waits) >= 3, "the heavy request was too quick to test anything"
        # a HELLO held behind the CONFIGURE would wait for the rest of it: the first starts 0.3 s in, so over
        # 80 % of a 2 s parse. A ratio, so a loaded machine does not fail it; half, because stretches of the
        # parse that hold the GIL delayed one HELLO by 0.58 s of a 2.23 s CONFIGURE on 2 cores (CI, 2026-12-22)
        assert max(waits) < 0.5 * took[0], (f"HELLO waited {max(waits):.2f} s behind another session's "
                                            f"CONFIGURE of {took[0]:.2f} s")
    finally:
        heavy.close()
        light.close()


# ------------------------------------------------------------ validation at the door
def nonsense_settings(source: str) -> list[tuple[dict, str]]:
    """(settings, a word the error must name) for every field a client can set."""
    base = {"source": source, "split": "test"}
    cases = []
    for name, value in vars(SimConfig()).items():
        if name == "reward":
            continue
        if isinstance(value, bool):
            bad = ["no", "true", 1, 0, None, [True]]
        elif isinstance(value, int):
            bad = [1.5, "4", True, None, -(10**12), 10**12, [1]]
        else:
            bad = [math.nan, math.inf, -math.inf, "1", True, None, -1e300, 1e300]
        cases += [(base | {"options": {name: v}}, name) for v in bad]
    for name in ("conflict", "congestion", "delay_per_km", "fuel_per_mps2"):
        cases += [(base | {"reward": {name: v}}, name) for v in (math.nan, math.inf, "x", True, None)]
    cases += [(base | {"reward": {"fuel_centre": v}}, "fuel_centre") for v in (3, "median", None)]
    cases += [(base | {"reward": v}, "reward") for v in (5, "extreme", None, [1])]
    session_fields = {
        "batch": [0, -1, 1.5, "2", True, 10**9, None],
        "seed": [1.5, "1", -1, True, 2**70, None],
        "scenarios": [[0, 0], [1.5], "0", [True], [-1], [10**9], [], 7],
        "slots": [0, -5, 2.5, "3", True, 10**9],
        "split": [5, "nope", None],
        "source": [5, "", "x" * 5000, "no-such-source"],
        "lookahead": ["yes", 1, None],
        "plan_horizon": [-1, 11, 2.5, "3", True],
        "plan_coordinated": ["no", 0],
        "plan_base": ["fast", "", 1, None],
        "options": [[], "x", {"warp": 9}],
        "data_dir": [5, ""],
        "bogus": [1],
    }
    for name, values in session_fields.items():
        word = {"source": "source", "split": "split", "bogus": "unknown session settings", "options": "options",
                "reward": "reward"}.get(name, name)
        for v in values:
            w = "unknown simulator options" if v == {"warp": 9} else word
            cases.append((base | {name: v}, w))
    cases += [(base | {"source": "so6:atlantis"}, "region"), (base | {"source": "elsa:italy"}, "region")]
    return cases


def test_every_nonsense_configure_is_refused_and_names_its_field(synthetic_day, standalone_server):
    cases = nonsense_settings(synthetic_day)
    assert len(cases) >= 150
    silent = []
    for settings, word in cases:
        try:
            Session().configure(settings)
        except (ValueError, PermissionError, LookupError) as exc:
            assert word in str(exc), f"{settings}: {exc}"
        else:
            silent.append(settings)
    assert silent == [], f"{len(silent)} of {len(cases)} nonsense settings ran silently: {silent[:3]}"
    # across the bridge: the same refusal, with the same built-in type
    url, _ = standalone_server()
    client = SimClient(url, timeout_s=30.0, connect_timeout_s=60.0)
    try:
        for settings, word in cases[::7]:
            with pytest.raises(ValueError) as info:
                client.configure(settings)
            assert isinstance(info.value, P.RemoteError) and word in str(info.value), str(info.value)
        assert client.session is None  # no refused CONFIGURE opened a session
    finally:
        client.close()


def test_a_big_request_is_refused_before_anything_is_allocated(data_dir):
    tiny = [{"source": "elsa", "batch": 20_000}, {"source": "elsa", "batch": 4096},
            {"source": "elsa", "batch": 64, "plan_horizon": 10},
            {"source": "elsa", "scenarios": [0] * 100_000}, {"source": "elsa", "options": {"substep_s": 1e-6}}]
    Session().configure({"source": "elsa", "split": "test"})  # the day is parsed and cached outside the measurement
    for settings in tiny:
        assert len(P.encode(P.Message(P.CONFIGURE, {"settings": settings}))) <= 1024 or "scenarios" in settings
        session = Session(max_bytes=2**30)
        tracemalloc.start()
        try:
            with pytest.raises(ValueError, match="needs about|distinct|substep_s|batch must be between"):
                session.configure(settings)
            peak = tracemalloc.get_traced_memory()[1]
        finally:
            tracemalloc.stop()
        assert peak < 64 * 2**20, f"{settings}: {peak / 2**20:.0f} MiB allocated before refusing"
        assert session.config is None


@pytest.mark.parametrize("settings", [
    {"batch": 2},
    pytest.param({"batch": 1, "options": {"substep_s": 10.0, "n_neighbours": 16}}, marks=pytest.mark.slow),
    pytest.param({"batch": 1, "options": {"prediction_steps": 6, "prediction_samples_per_step": 5}, "lookahead": True},
                 marks=pytest.mark.slow),
    {"batch": 1, "plan_horizon": 2},
    pytest.param({"batch": 1, "plan_horizon": 5, "plan_base": "speed_up"}, marks=pytest.mark.slow),
], ids=["default", "fine-substeps", "long-prediction", "planner", "planner-over-speed-up"])
def test_the_memory_estimate_bounds_the_measured_peak_of_a_whole_day(data_dir, settings):
    session = Session()
    layout = session.configure({"source": "elsa", "split": "test", **settings})
    keep = np.full((layout["batch"], layout["slots"]), KEEP, dtype=np.int8)
    tracemalloc.start()
    try:
        out = session.reset()
        while not out["done"].all():
            out = session.step(keep)
        peak = tracemalloc.get_traced_memory()[1]
    finally:
        tracemalloc.stop()
    assert peak <= layout["estimated_bytes"], f"peak {peak / 2**20:.1f} MiB over the estimate"
    assert peak >= layout["estimated_bytes"] / 20, "the estimate is too loose to be a useful limit"


# ------------------------------------------------------------ atomic steps
def test_a_failed_step_changes_nothing_and_the_next_one_succeeds(synthetic_day):
    settings = {"source": synthetic_day, "split": "test", "scenarios": [0]}
    solo = solo_rollout(settings, 0, 60)
    session = Session()
    session.configure(settings)
    bad = [np.full((1, session.n_slots), 3, np.int8), np.full((1, session.n_slots), 1.5, np.float32),
           np.zeros((1, session.n_slots + 1), np.int8)]

    def a_bad_step():
        if session._result.observation.ids.size:
            with pytest.raises(ValueError):
                session.step(bad[int(session.sim.steps[0]) % len(bad)])

    assert same(drive(session, 0, 60, between=a_bad_step), solo)


def test_running_out_of_slots_undoes_the_step_and_says_so(synthetic_day, standalone_server):
    settings = {"source": synthetic_day, "split": "test", "scenarios": [0], "slots": 2}
    session = Session()
    session.configure(settings)
    keep = np.full((1, 2), KEEP, np.int8)
    out = session.reset()
    with pytest.raises(SlotsExhaustedError, match="the step was not applied"):
        for _ in range(200):
            before = session.sim.snapshot(every_array=True), out
            out = session.step(keep)
    state, out = before
    after = session.sim.snapshot(every_array=True)
    for name, value in state.items():
        assert np.array_equal(value, after[name]) if isinstance(value, np.ndarray) else value == after[name], name
    assert "unchanged" in session.describe()
    with pytest.raises(SlotsExhaustedError):  # the same step still needs the same slots
        session.step(keep)
    assert session.reset()["mask"].shape == (1, 2)  # and a RESET gives a fresh scenario
    # over the bridge: a RuntimeError that says where the session is
    url, _ = standalone_server()
    client = SimClient(url, timeout_s=30.0, connect_timeout_s=60.0)
    try:
        client.configure(settings)
        client.reset()
        with pytest.raises(RuntimeError, match=r"not applied.*\(session unchanged: 1 scenario of .test. at step \d+\)") as info:
            for _ in range(200):
                client.step(keep)
        assert isinstance(info.value, P.RemoteError) and info.value.remote_type == "SlotsExhaustedError"
        assert client.reset()["mask"].shape == (1, 2)
    finally:
        client.close()


# ------------------------------------------------------------ life cycle
PARENT = """
import time
from torchrl_atc.bridge import spawn
client = spawn(timeout_s=30.0)
print(client.server["pid"], client.url, flush=True)
time.sleep(120)
"""


def test_no_private_directory_outlives_ten_killed_parents():
    parents = [subprocess.Popen([sys.executable, "-c", PARENT], stdin=subprocess.DEVNULL, stdout=subprocess.PIPE,
                                stderr=subprocess.DEVNULL) for _ in range(10)]
    servers, dirs = [], []
    try:
        for parent in parents:
            line = parent.stdout.readline().decode().split()
            assert len(line) == 2, f"a parent printed {line}"
            servers.append(int(line[0]))
            dirs.append(Path(line[1][len("ipc://"):]).parent)
        assert all(d.is_dir() for d in dirs)
        for parent in parents:
            parent.send_signal(signal.SIGKILL)
        for parent in parents:
            parent.wait(timeout=10)
        assert wait_until(lambda: all(exited(pid) for pid in servers), 5.0), "a server outlived its parent"
        left = [d for d in dirs if d.exists()]
        assert wait_until(lambda: not any(d.exists() for d in dirs), 2.0), f"{len(left)} of 10 directories left"
    finally:
        for proc in parents:
            if proc.poll() is None:
                proc.kill()
            proc.stdout.close()
        for pid in servers:
            if not exited(pid):
                os.kill(pid, signal.SIGKILL)
        for d in dirs:
            if d.parent == Path(tempfile.gettempdir()) and d.name.startswith("torchrl-atc-"):
                shutil.rmtree(d, ignore_errors=True)


def test_a_server_survives_the_thread_that_spawned_it(synthetic_day):
    """Spawned servers are tied to the parent process, not to the thread that created them."""
    made = []
    thread = threading.Thread(target=lambda: made.append(spawn(timeout_s=30.0)))
    thread.start()
    thread.join(timeout=120)
    client = made[0]
    try:
        time.sleep(0.5)
        assert client.process.poll() is None
        assert client.configure({"source": synthetic_day, "split": "test"})["slots"] >= 1
    finally:
        client.close()


def test_errors_keep_their_type_and_message_across_the_bridge(synthetic_day):
    from torchrl_atc.envs import ATCEnv

    for backend in ("inproc", "spawn"):
        with pytest.raises(ValueError, match="unknown reward preset 'extreme'"):
            ATCEnv(synthetic_day, split="test", reward="extreme", backend=backend)
        with pytest.raises(ValueError, match="unknown split 'nope'"):
            ATCEnv(synthetic_day, split="nope", backend=backend)
    # and across a process pool (a training or an evaluation in a worker): pickled whole
    with pytest.raises(ValueError) as caught:
        ATCEnv(synthetic_day, split="nope", backend="spawn")
    again = pickle.loads(pickle.dumps(caught.value))
    assert type(again) is type(caught.value) and isinstance(again, P.RemoteError)
    assert (str(again), again.remote_type) == (str(caught.value), caught.value.remote_type)


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def test_tcp_needs_the_shared_secret_before_anything_else(standalone_server, monkeypatch):
    url = f"tcp://127.0.0.1:{free_port()}"
    env = {k: v for k, v in os.environ.items() if not k.startswith("TORCHRL_ATC_SECRET")}
    _, proc = standalone_server(url, env=env)
    assert proc.wait(timeout=30) == 2
    lines = proc.stderr.read().decode().strip().splitlines()
    assert len(lines) == 1 and "needs a shared secret" in lines[0], lines
    url = f"tcp://127.0.0.1:{free_port()}"
    standalone_server(url, env=env | {"TORCHRL_ATC_SECRET": SECRET})
    monkeypatch.delenv("TORCHRL_ATC_SECRET", raising=False)
    monkeypatch.delenv("TORCHRL_ATC_SECRET_FILE", raising=False)
    with pytest.raises(PermissionError, match="needs its shared secret"):
        SimClient(url, timeout_s=10.0, connect_timeout_s=60.0)
    with pytest.raises(PermissionError, match="needs its shared secret"):
        SimClient(url, timeout_s=10.0, secret=SECRET[:-1] + "?")
    monkeypatch.setenv("TORCHRL_ATC_SECRET", SECRET)
    client = SimClient(url, timeout_s=10.0)
    try:
        assert client.server["protocol"] == P.VERSION
    finally:
        client.close()


def test_sources_outside_the_served_directories_are_refused_alike(tmp_path, synthetic_day):
    served, outside = tmp_path / "served", tmp_path / "outside"
    served.mkdir()
    outside.mkdir()
    secret = outside / "secret.dat"
    secret.write_text("1\tNflights\nthe first line of a private file\n")
    (served / "link.dat").symlink_to(secret)
    session = Session(roots=[served, Path(synthetic_day).parent])
    messages = []
    for source in (str(secret), str(outside / "absent.dat"), str(served / "link.dat"), str(served / ".." / "outside" / "secret.dat")):
        with pytest.raises(PermissionError, match="outside the data directories") as info:
            session.configure({"source": source, "split": "test"})
        assert "private file" not in str(info.value)
        messages.append(str(info.value).replace(source, "SOURCE"))
    assert len(set(messages)) == 1, "the refusal says whether a file exists"
    with pytest.raises(PermissionError, match="may not name one"):
        session.configure({"source": "elsa", "data_dir": str(outside)})
    assert session.configure({"source": synthetic_day, "split": "test"})["slots"] >= 1


@pytest.mark.parametrize("argv", [
    ["-m", "torchrl_atc", "train", "ppo", "--reward", "extreme", "--source", "SYNTHETIC"],
    ["-m", "torchrl_atc.recipes.ppo", "--reward", "extreme", "--source", "SYNTHETIC"],
    ["-m", "torchrl_atc", "evaluate", "--episodes", "0"],
], ids=["recipe-over-the-bridge", "recipe-module", "cli"])
def test_a_users_mistake_is_one_line_and_exit_status_2(argv, synthetic_day):
    repo = Path(__file__).resolve().parents[1]
    argv = [synthetic_day if a == "SYNTHETIC" else a for a in argv]
    done = subprocess.run([sys.executable, *argv], cwd=repo, capture_output=True, text=True, timeout=300,
                          env={k: v for k, v in os.environ.items() if k != "TORCHRL_ATC_TRACEBACK"})
    lines = done.stderr.strip().splitlines()
    assert done.returncode == 2 and len(lines) == 1 and ": error: " in lines[0], done.stderr[-2000:]

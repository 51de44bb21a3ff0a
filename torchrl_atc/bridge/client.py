"""Client side of the bridge: talk to a simulator server, or spawn one as a child process.

:class:`SimClient` has the same methods as :class:`~torchrl_atc.sim.session.Session`
(``configure``, ``seed``, ``reset``, ``step``, ``lookahead``), so an environment does not
care which one it holds. Every request waits at most ``timeout_s``; a server that died or
stopped answering raises :class:`ServerUnavailable` (with the child's exit code when we
spawned it), never a hang.
"""

from __future__ import annotations

import os
import shutil
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pynng

from torchrl_atc.bridge import protocol as P
from torchrl_atc.bridge.urls import ipc_path, listen_url


class ServerUnavailable(RuntimeError):
    """The simulator server did not answer in time (dead, hung or never started)."""


class SimClient:
    """A REQ socket to one simulator server.

    Args:
        url: the server's address.
        timeout_s: how long one request may take (a whole-day RESET of many scenarios
            included).
        process: the server's process when this client spawned it (its exit code then goes
            into errors, and :meth:`close` stops it).
        connect_timeout_s: how long the first exchange may wait for the server to come up.
    """

    def __init__(self, url: str, *, timeout_s: float = 60.0, process: subprocess.Popen | None = None,
                 connect_timeout_s: float | None = None):
        self.url, self.process = url, process
        self._private_dir: Path | None = None  # the directory spawn() made for the socket, removed on close
        self.timings = {"requests": 0, "encode_s": 0.0, "socket_s": 0.0, "decode_s": 0.0, "server_s": 0.0}
        # no automatic resend: a slow STEP must not be applied twice
        self._sock = pynng.Req0(resend_time=-1, recv_max_size=2 * P.MAX_FRAME_BYTES)
        self._sock.dial(url, block=False)
        self.set_timeout(connect_timeout_s or timeout_s)
        self.server = self.request(P.HELLO).meta
        self.set_timeout(timeout_s)

    def set_timeout(self, timeout_s: float) -> None:
        """How long each request may take from now on (seconds)."""
        self.timeout_s = timeout_s
        self._sock.recv_timeout = self._sock.send_timeout = int(timeout_s * 1000)

    # --------------------------------------------------------- session methods
    def configure(self, settings: dict) -> dict:
        return self.request(P.CONFIGURE, {"settings": settings}).meta

    def seed(self, seed: int) -> None:
        self.request(P.SEED, {"seed": int(seed)})

    def reset(self, which: np.ndarray | None = None) -> dict:
        arrays = {} if which is None else {"which": np.asarray(which, dtype=bool)}
        return self.request(P.RESET, arrays=arrays).arrays

    def step(self, action: np.ndarray) -> dict:
        return self.request(P.STEP, arrays={"action": np.asarray(action, dtype=np.int8)}).arrays

    def lookahead(self) -> dict:
        return self.request(P.LOOKAHEAD).arrays

    # ---------------------------------------------------------------- plumbing
    def request(self, kind: int, meta: dict | None = None, arrays: dict | None = None) -> P.Message:
        """Send one request and return its reply; errors of the server are raised here.

        :attr:`timings` adds up where the time goes: encoding, the socket round trip
        (which includes the server's work, ``server_s``) and decoding."""
        t0 = time.perf_counter()
        frame = P.encode(P.Message(kind, meta or {}, arrays or {}))
        t1 = time.perf_counter()
        try:
            self._sock.send(frame)
            frame = self._sock.recv()
        except pynng.Timeout:
            raise ServerUnavailable(self._why_silent()) from None
        except pynng.NNGException as exc:  # the peer went away: reset, refused, closed...
            raise ServerUnavailable(f"{self._why_silent(waited=False)} ({exc})") from None
        t2 = time.perf_counter()
        reply = P.decode(bytearray(frame))  # a writable copy: arrays go on into torch
        t = self.timings
        t["requests"] += 1
        t["encode_s"] += t1 - t0
        t["socket_s"] += t2 - t1
        t["decode_s"] += time.perf_counter() - t2
        t["server_s"] += reply.meta.get("handle_s", 0.0)
        if reply.kind == P.ERROR:
            raise P.RemoteError(f"simulator server at {self.url}: {reply.meta.get('message', '?')}")
        if reply.kind != kind | P.REPLY:
            raise P.ProtocolError(f"expected a {P.KIND_NAMES[kind]} reply, got a {reply.name}")
        return reply

    def _why_silent(self, waited: bool = True) -> str:
        waited = (
            f"no answer from the simulator server at {self.url} within {self.timeout_s:g} s"
            if waited
            else f"lost the connection to the simulator server at {self.url}"
        )
        if self.process is not None:
            try:  # a dying child takes a moment to be reaped
                self.process.wait(timeout=0.5)
            except subprocess.TimeoutExpired:
                pass
        if self.process is not None and self.process.poll() is not None:
            return f"{waited}: the server process {self.process.pid} exited with code {self.process.returncode}"
        return waited

    def close(self) -> None:
        """Close the socket; stop and reap the server if this client spawned it."""
        if self.process is not None and self.process.poll() is None:
            try:
                self.set_timeout(2.0)
                self.request(P.SHUTDOWN)
            except (ServerUnavailable, P.ProtocolError, P.RemoteError):
                pass
            try:
                self.process.wait(timeout=5)
            except subprocess.TimeoutExpired:
                self.process.kill()
                self.process.wait()
        self._sock.close()
        if self._private_dir is not None:
            shutil.rmtree(self._private_dir, ignore_errors=True)


def spawn(url: str | None = None, *, timeout_s: float = 60.0, startup_timeout_s: float = 120.0) -> SimClient:
    """Start a server as a child process (dies with this process) and connect to it."""
    private = url is None
    url = listen_url(url)
    cmd = [sys.executable, "-m", "torchrl_atc.bridge.server", "--listen", url, "--parent-pid", str(os.getpid())]
    process = subprocess.Popen(cmd, stdin=subprocess.DEVNULL, stdout=subprocess.DEVNULL)
    try:
        client = SimClient(url, timeout_s=timeout_s, process=process, connect_timeout_s=startup_timeout_s)
    except ServerUnavailable as exc:
        process.kill()
        process.wait()
        if private:
            shutil.rmtree(Path(ipc_path(url)).parent, ignore_errors=True)
        raise ServerUnavailable(f"the spawned simulator server did not start: {exc}") from None
    if private:  # only a directory we made ourselves is ours to remove
        client._private_dir = Path(ipc_path(url)).parent
    return client

"""Client side of the bridge: talk to a simulator server, or spawn one as a child process.

:class:`SimClient` has the same methods as :class:`~torchrl_atc.sim.session.Session`
(``configure``, ``seed``, ``reset``, ``step``, ``lookahead``), so an environment does not
care which one it holds; it opens its own session on the server at ``configure`` and closes
it on :meth:`~SimClient.close`. Errors of the server are raised as the same built-in type
(:func:`~torchrl_atc.bridge.protocol.remote_error`). Every request waits at most
``timeout_s``; a server that stopped answering raises :class:`ServerUnavailable`, and a
spawned server that died does so at once (a watcher thread sees the child exit), never a hang.
"""

from __future__ import annotations

import os
import shutil
import subprocess
import sys
import threading
import time
from pathlib import Path

import numpy as np
import pynng

from torchrl_atc.bridge import auth
from torchrl_atc.bridge import protocol as P
from torchrl_atc.bridge.shared_memory import ReplyReader
from torchrl_atc.bridge.urls import ipc_path, listen_url


SHARED_MEMORY_ENV = "TORCHRL_ATC_SHARED_MEMORY"
"""``0``: no client asks for replies through shared memory (every ipc client does by default)."""


class ServerUnavailable(RuntimeError):
    """The simulator server did not answer in time (dead, hung or never started)."""


class SimClient:
    """A REQ socket to one simulator server, and this client's session on it.

    Args:
        url: the server's address.
        timeout_s: how long one request may take (a whole-day RESET of many scenarios
            included).
        process: the server's process when this client spawned it (its exit ends any
            waiting request at once, its exit code goes into errors, and :meth:`close`
            stops it).
        connect_timeout_s: how long the first exchange may wait for the server to come up.
        secret: the server's shared secret (default: :func:`~torchrl_atc.bridge.auth.load_secret`).
        owner: the token that lets :meth:`close` SHUTDOWN a server this client started.
        shared_memory: ask that the session's replies come through shared memory
            (:mod:`~torchrl_atc.bridge.shared_memory`); default: over ipc, where the server is
            on this machine, unless ``$TORCHRL_ATC_SHARED_MEMORY`` is ``0``. Replies stay inline
            where the server's segment cannot be mapped here.
    """

    def __init__(self, url: str, *, timeout_s: float = 60.0, process: subprocess.Popen | None = None,
                 connect_timeout_s: float | None = None, secret: str | None = None, owner: str | None = None,
                 shared_memory: bool | None = None):
        self.url, self.process, self.owner = url, process, owner
        if shared_memory is None:
            shared_memory = url.startswith("ipc://") and os.environ.get(SHARED_MEMORY_ENV, "1") != "0"
        self.shared_memory = shared_memory
        self._replies = ReplyReader()
        self.secret = secret if secret is not None else auth.load_secret()
        self.session: str | None = None
        self._private_dir: Path | None = None  # the directory spawn() made for the socket, removed on close
        self.timings = {"requests": 0, "shared_memory_replies": 0, "encode_s": 0.0, "socket_s": 0.0, "decode_s": 0.0,
                        "server_s": 0.0}
        # no automatic resend: a slow STEP must not be applied twice
        self._sock = pynng.Req0(resend_time=-1, recv_max_size=2 * P.MAX_FRAME_BYTES)
        self._closed = False
        if process is not None:
            threading.Thread(target=self._watch, daemon=True, name=f"watch server {process.pid}").start()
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
        """Open this client's session (or reconfigure it) and return its layout."""
        meta = {"settings": settings, "shared_memory": self.shared_memory} | ({"session": self.session} if self.session else {})
        layout = self.request(P.CONFIGURE, meta).meta
        self.session = layout["session"]
        if self.shared_memory and "shared_memory_segment" in layout:
            try:
                self._replies.attach(layout.pop("shared_memory_segment"))  # the next request confirms it
            except P.ProtocolError:  # not this machine's /dev/shm (another container): replies stay inline
                pass
        return layout

    def seed(self, seed: int) -> None:
        self.request(P.SEED, {"seed": seed})

    def reset(self, which: np.ndarray | None = None) -> dict:
        arrays = {} if which is None else {"which": np.asarray(which, dtype=bool)}
        return self.request(P.RESET, arrays=arrays).arrays

    def step(self, action: np.ndarray) -> dict:
        action = np.asarray(action)  # floats: continuous actions (SimConfig.continuous_actions), else 0, 1, 2
        action = action.astype(np.float32 if action.dtype.kind == "f" else np.int8)
        return self.request(P.STEP, arrays={"action": action}).arrays

    def lookahead(self) -> dict:
        return self.request(P.LOOKAHEAD).arrays

    # ---------------------------------------------------------------- plumbing
    def request(self, kind: int, meta: dict | None = None, arrays: dict | None = None) -> P.Message:
        """Send one request and return its reply; errors of the server are raised here.

        The request carries the shared secret and, for a session's request, the session id.
        :attr:`timings` adds up where the time goes: encoding, the socket round trip
        (which includes the server's work, ``server_s``) and decoding (with the copy out of
        shared memory, for a reply that came that way)."""
        meta = dict(meta or {})
        if self.secret is not None:
            meta["secret"] = self.secret
        if kind in P.SESSION_KINDS and self.session is not None:
            meta["session"] = self.session
            if self._replies.mapped is not None:  # read: the server may unlink its name
                meta["shared_memory_mapped"] = self._replies.mapped
        t0 = time.perf_counter()
        frame = P.encode(P.Message(kind, meta, arrays or {}))
        t1 = time.perf_counter()
        try:
            self._sock.send(frame)
            frame = self._sock.recv()
        except pynng.Timeout:
            raise ServerUnavailable(self._why_silent()) from None
        except pynng.NNGException as exc:  # the peer went away, or the watcher closed us: reset, closed...
            raise ServerUnavailable(f"{self._why_silent(waited=False)} ({exc})") from None
        t2 = time.perf_counter()
        reply = P.decode(bytearray(frame))  # a writable copy: arrays go on into torch
        t = self.timings
        pointer = reply.meta.get("shared_memory") if reply.kind != P.ERROR else None
        if pointer is not None:
            if self._replies.mapped is None:
                raise P.ProtocolError(f"a {reply.name} came through shared memory, which this client did not set up")
            meta = {k: v for k, v in reply.meta.items() if k != "shared_memory"}  # the reply's, beside the pointer
            reply = self._replies.message(pointer)
            reply.meta = meta
            t["shared_memory_replies"] += 1
        t["requests"] += 1
        t["encode_s"] += t1 - t0
        t["socket_s"] += t2 - t1
        t["decode_s"] += time.perf_counter() - t2
        t["server_s"] += reply.meta.get("handle_s", 0.0)
        if reply.kind == P.ERROR:
            where = "the simulator server" if self._private_dir else f"the simulator server at {self.url}"
            raise P.remote_error(reply.meta, f"{where}: ")
        if reply.kind != kind | P.REPLY:
            raise P.ProtocolError(f"expected a {P.KIND_NAMES[kind]} reply, got a {reply.name}")
        return reply

    def _watch(self) -> None:
        """Wait for the spawned server to exit; if it dies while we use it, close the socket so
        that a request waiting for its reply fails now instead of after ``timeout_s``."""
        self.process.wait()
        if not self._closed:
            self._sock.close()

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
        """End the session; stop and reap the server if this client spawned it."""
        if self._closed:
            return
        self._closed = True
        quick = (ServerUnavailable, P.ProtocolError, P.RemoteError)
        if self.process is not None and self.process.poll() is None:
            try:
                self.set_timeout(2.0)
                self.request(P.SHUTDOWN, {"owner": self.owner})
            except quick:
                pass
            try:
                self.process.wait(timeout=5)
            except subprocess.TimeoutExpired:
                self.process.kill()
                self.process.wait()
        elif self.process is None and self.session is not None:
            try:
                self.set_timeout(2.0)
                self.request(P.CLOSE)
            except quick:
                pass
        self.session = None
        self._sock.close()
        self._replies.close()
        if self._private_dir is not None:
            shutil.rmtree(self._private_dir, ignore_errors=True)


def spawn(url: str | None = None, *, timeout_s: float = 60.0, startup_timeout_s: float = 120.0) -> SimClient:
    """Start a server as a child process and connect to it.

    The child exits when this process does (it watches its parent), is stopped by
    :meth:`SimClient.close` with an owner token only this client knows, and, at its default
    private ipc address, serves any file of this user and removes its private directory on
    every exit. Over tcp it gets this process's shared secret, or a fresh one."""
    private = url is None
    url = listen_url(url)
    owner = auth.new_token()
    env = dict(os.environ, **{auth.OWNER_ENV: owner})
    secret = auth.load_secret()
    if url.startswith("tcp://") and secret is None:
        secret = env[auth.SECRET_ENV] = auth.new_token()
    cmd = [sys.executable, "-m", "torchrl_atc.bridge.server", "--listen", url, "--parent-pid", str(os.getpid()),
           "--quiet"]
    if private:
        cmd += ["--allow-any-path", "--idle-timeout-s", "0", "--max-sessions", "1",
                "--private-dir", str(Path(ipc_path(url)).parent)]
    process = subprocess.Popen(cmd, stdin=subprocess.DEVNULL, stdout=subprocess.DEVNULL, env=env)
    try:
        client = SimClient(url, timeout_s=timeout_s, process=process, connect_timeout_s=startup_timeout_s,
                           secret=secret, owner=owner)
    except ServerUnavailable as exc:
        process.kill()
        process.wait()
        if private:
            shutil.rmtree(Path(ipc_path(url)).parent, ignore_errors=True)
        raise ServerUnavailable(f"the spawned simulator server did not start: {exc}") from None
    if private:  # only a directory we made ourselves is ours to remove
        client._private_dir = Path(ipc_path(url)).parent
    return client

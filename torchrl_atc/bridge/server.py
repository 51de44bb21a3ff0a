"""The simulator server: a :class:`~torchrl_atc.bridge.service.SimService` behind an NNG REP socket.

``torchrl-atc sim serve --listen URL`` runs one. It answers every frame, a malformed one
with an ERROR frame, and goes on serving; it polls its socket with a short timeout so that
SIGTERM, SIGINT, a SHUTDOWN request or the death of the process that spawned it
(``parent_pid``) end it cleanly, removing its ipc socket file.
"""

from __future__ import annotations

import os
import signal
import sys
import time
from pathlib import Path

import pynng

from torchrl_atc.bridge import protocol as P
from torchrl_atc.bridge.service import SimService
from torchrl_atc.bridge.urls import ipc_path, listen_url

POLL_MS = 200


def handle(service: SimService, frame: bytes, max_frame_bytes: int = P.MAX_FRAME_BYTES) -> tuple[bytes, bool]:
    """The reply frame to one request frame, and whether the server should stop."""
    start = time.perf_counter()
    try:
        msg = P.decode(frame, max_frame_bytes)
        if msg.kind & P.REPLY:
            raise P.ProtocolError(f"a server takes requests, not a {msg.name}")
        kind = msg.kind
        meta, arrays = {}, {}
        if kind == P.HELLO:
            from torchrl_atc import __version__

            meta = {"server": "torchrl-atc", "version": __version__, "protocol": P.VERSION, "pid": os.getpid()}
        elif kind == P.CONFIGURE:
            meta = service.configure(msg.meta.get("settings", {}))
        elif kind == P.SEED:
            service.seed(_field(msg.meta, "seed", int))
        elif kind == P.RESET:
            arrays = service.reset(msg.arrays.get("which"))
        elif kind == P.STEP:
            if "action" not in msg.arrays:
                raise P.ProtocolError("STEP needs an 'action' array")
            arrays = service.step(msg.arrays["action"])
        elif kind == P.LOOKAHEAD:
            arrays = service.lookahead()
        elif kind == P.SHUTDOWN:
            return P.encode(P.Message(P.SHUTDOWN | P.REPLY)), True
        else:
            raise P.ProtocolError(f"a server does not take {msg.name} requests")
        meta["handle_s"] = time.perf_counter() - start  # lets clients split server from transport time
        return P.encode(P.Message(kind | P.REPLY, meta, arrays)), False
    except Exception as exc:  # any failure of one request is that request's answer
        return P.error(f"{type(exc).__name__}: {exc}"), False


def _field(meta: dict, name: str, kind: type):
    if name not in meta:
        raise P.ProtocolError(f"the request needs a {name!r} field")
    try:
        return kind(meta[name])
    except (TypeError, ValueError):
        raise P.ProtocolError(f"field {name!r} must be {kind.__name__}, got {meta[name]!r}") from None


def _die_with_parent(parent_pid: int) -> None:
    """Ask Linux to SIGTERM this process when its parent dies (no orphans after kill -9)."""
    if sys.platform.startswith("linux"):
        import ctypes

        libc = ctypes.CDLL("libc.so.6", use_errno=True)
        libc.prctl(1, signal.SIGTERM)  # PR_SET_PDEATHSIG
    if os.getppid() != parent_pid:  # the parent died before we asked
        sys.exit(0)


def serve(url: str, *, parent_pid: int | None = None, max_frame_bytes: int = P.MAX_FRAME_BYTES,
          ready_file: str | None = None) -> None:
    """Serve one session at ``url`` until told to stop."""
    if parent_pid is not None:
        _die_with_parent(parent_pid)
    stop = []
    for sig in (signal.SIGTERM, signal.SIGINT):
        signal.signal(sig, lambda *_: stop.append(True))
    url = listen_url(url)
    service = SimService()
    sock_path = ipc_path(url)
    with pynng.Rep0(recv_max_size=2 * max_frame_bytes) as sock:
        sock.recv_timeout = POLL_MS
        sock.send_timeout = 10_000
        sock.listen(url)
        if sock_path is not None:
            os.chmod(sock_path, 0o600)
        if ready_file:
            Path(ready_file).write_text(url)
        print(f"torchrl-atc simulator serving at {url} (pid {os.getpid()})", file=sys.stderr, flush=True)
        try:
            while not stop:
                if parent_pid is not None and os.getppid() != parent_pid:
                    break
                try:
                    frame = sock.recv_msg().bytes  # not recv(): pynng 0.9's recv() fails on an empty message
                except pynng.Timeout:
                    continue
                reply, shutdown = handle(service, frame, max_frame_bytes)
                try:
                    sock.send(reply)
                except pynng.Timeout:
                    print("torchrl-atc simulator: a reply could not be sent in time", file=sys.stderr)
                if shutdown:
                    time.sleep(0.05)  # let the reply leave before the socket closes
                    break
        finally:
            if sock_path is not None and os.path.exists(sock_path):
                os.unlink(sock_path)

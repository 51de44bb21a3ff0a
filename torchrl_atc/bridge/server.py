"""The simulator server: a :class:`~torchrl_atc.sim.session.Session` behind an NNG REP socket.

``python -m torchrl_atc.bridge.server --listen URL`` (or ``torchrl-atc sim serve``) runs one.
It answers every frame, a malformed one with an ERROR frame, and goes on serving; it polls
its socket with a short timeout so that SIGTERM, SIGINT, a SHUTDOWN request or the death of
the process that spawned it (``parent_pid``) end it cleanly, removing its ipc socket file.
Data paths in a CONFIGURE are resolved here, on the server's machine.
"""

from __future__ import annotations

import argparse
import os
import signal
import sys
import time
from pathlib import Path

import pynng

from torchrl_atc.bridge import protocol as P
from torchrl_atc.bridge.urls import ipc_path, listen_url
from torchrl_atc.sim.session import Session

POLL_MS = 200


def handle(session: Session, frame: bytes, max_frame_bytes: int = P.MAX_FRAME_BYTES) -> tuple[bytes, bool]:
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
            meta = session.configure(msg.meta.get("settings", {}))
        elif kind == P.SEED:
            session.seed(_field(msg.meta, "seed", int))
        elif kind == P.RESET:
            arrays = session.reset(msg.arrays.get("which"))
        elif kind == P.STEP:
            if "action" not in msg.arrays:
                raise P.ProtocolError("STEP needs an 'action' array")
            arrays = session.step(msg.arrays["action"])
        elif kind == P.LOOKAHEAD:
            arrays = session.lookahead()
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
    session = Session()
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
                reply, shutdown = handle(session, frame, max_frame_bytes)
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


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """The server's options (shared with ``torchrl-atc sim serve``)."""
    parser.add_argument(
        "--listen",
        default=None,
        help="ipc://PATH or tcp://HOST:PORT (tcp://:PORT binds 127.0.0.1); default: a private ipc socket",
    )
    parser.add_argument("--parent-pid", type=int, default=None, help="exit when this process dies (set by spawners)")
    parser.add_argument("--max-frame-mb", type=float, default=256.0, help="largest request frame accepted (MiB)")


def run(args: argparse.Namespace) -> int:
    """Serve with parsed :func:`add_arguments` options."""
    serve(args.listen, parent_pid=args.parent_pid, max_frame_bytes=int(args.max_frame_mb * 2**20))
    return 0


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m torchrl_atc.bridge.server", description="Serve a simulator session over NNG.")
    add_arguments(parser)
    return run(parser.parse_args(argv))


if __name__ == "__main__":
    sys.exit(main())

"""The simulator server: one :class:`~torchrl_atc.sim.session.Session` per client behind an NNG
REP socket.

``python -m torchrl_atc.bridge.server --listen URL`` (or ``torchrl-atc sim serve``) runs one.
A client's CONFIGURE opens a session and gets its id back; every later request names it, so
clients never see each other's scenarios. Sessions are capped in number and in (estimated)
memory, and expire when idle. Requests are served by a pool of threads, one NNG context each,
so a heavy RESET of one session does not hold up another's small requests.

Every frame gets an answer, a malformed or refused one an ERROR frame that names the error's
type, and the server goes on serving. SIGTERM, SIGINT, a SHUTDOWN carrying the owner's token
or the death of the process that spawned it (``--parent-pid``) end it cleanly, removing its
ipc socket file and its private directory (``--private-dir``). Data paths in a CONFIGURE are
resolved here, on the server's machine, and only inside the directories it serves.
"""

from __future__ import annotations

import argparse
import os
import shutil
import signal
import sys
import threading
import time
from collections import OrderedDict
from dataclasses import dataclass, field
from pathlib import Path

import pynng

from torchrl_atc.bridge import auth
from torchrl_atc.bridge import protocol as P
from torchrl_atc.bridge.shared_memory import ReplyArena
from torchrl_atc.bridge.urls import ipc_path, listen_url
from torchrl_atc.data.paths import data_dir
from torchrl_atc.sim.session import Session

POLL_S = 0.2


def default_memory_bytes() -> int:
    """A quarter of this machine's physical memory (4 GiB where it cannot be read)."""
    try:
        return os.sysconf("SC_PHYS_PAGES") * os.sysconf("SC_PAGE_SIZE") // 4
    except (ValueError, OSError, AttributeError):
        return 4 * 2**30


@dataclass(frozen=True)
class Limits:
    """What one server grants its clients, all together."""

    max_sessions: int = 8
    """Sessions open at once; a CONFIGURE for a new one beyond this is refused."""
    max_memory_bytes: int = field(default_factory=default_memory_bytes)
    """Estimated peak memory (:func:`~torchrl_atc.sim.session.estimate_bytes`) of all sessions
    together; a configuration that does not fit is refused before anything is allocated."""
    idle_timeout_s: float = 3600.0
    """A session unused this long is closed (0: never; what a private spawned server uses)."""
    max_frame_bytes: int = P.MAX_FRAME_BYTES
    """Largest request frame, and largest reply a session layout may produce."""


class UnknownSessionError(LookupError):
    """A request names no session this server holds (never opened, closed or expired)."""


class ServerFullError(RuntimeError):
    """The server already holds its maximum number of sessions."""


class _Open:
    """A session in the table: the session, its lock (one request at a time), its last use
    and, when its client asked for it and a segment could be made, the shared memory its
    replies go through once the client has mapped it."""

    def __init__(self, session: Session, shared_memory: bool = False):
        self.session, self.lock, self.last_used = session, threading.Lock(), time.monotonic()
        self.arena = None
        if shared_memory:
            try:
                self.arena = ReplyArena()
            except OSError:  # no /dev/shm, or a full one: inline
                pass

    def acknowledge(self, mapped) -> None:
        """A request of the client names the segment it has mapped (held under :attr:`lock`)."""
        if self.arena is not None:
            self.arena.acknowledge(mapped)

    def reply(self, msg: P.Message) -> bytes:
        """The frame answering with ``msg`` (under :attr:`lock`): a pointer to it in shared
        memory once the client has mapped the segment and where ``msg`` carries arrays,
        inline otherwise, and inline for good if a bigger segment cannot be made."""
        arena = self.arena
        if arena is not None and arena.confirmed and msg.arrays:
            try:
                return arena.pointer_frame(msg)
            except OSError:
                self.arena = None
                arena.end()
                arena.close()
        return P.encode(msg)

    def end(self) -> None:
        """Free what the session holds outside Python's memory: its segment's name at once
        (even while a request runs: that one answers inline if it must grow), its mapping once
        no request writes into it (left to the process's exit if one is stuck)."""
        arena, self.arena = self.arena, None
        if arena is None:
            return
        arena.end()
        if self.lock.acquire(timeout=1.0):
            try:
                arena.close()
            finally:
                self.lock.release()


class Server:
    """The sessions of one server and the answer to every request frame (no sockets here).

    Args:
        limits: what the server grants.
        secret: when set, every request must carry it (meta ``secret``).
        owner: the token a SHUTDOWN must carry (None: SHUTDOWN is refused).
        roots: directories source files may resolve into (None: any file).
    """

    def __init__(self, limits: Limits | None = None, *, secret: str | None = None, owner: str | None = None,
                 roots: list[Path] | None = None):
        self.limits = limits or Limits()
        self.secret, self.owner, self.roots = secret, owner, roots
        self._sessions: dict[str, _Open] = {}
        self._ended: OrderedDict[str, str] = OrderedDict()  # id -> why, for a clear error on a stale id
        self._table = threading.Lock()  # guards the two dicts, held only briefly
        self._configuring = threading.Lock()  # one CONFIGURE at a time: the memory budget stays true

    # ------------------------------------------------------------------ requests
    def handle(self, frame: bytes) -> tuple[bytes, bool]:
        """The reply frame to one request frame, and whether the server should stop."""
        start = time.perf_counter()
        state = None
        try:
            msg = P.decode(frame, self.limits.max_frame_bytes)
            if msg.kind & P.REPLY:
                raise P.ProtocolError(f"a server takes requests, not a {msg.name}")
            if self.secret is not None and not auth.matches(msg.meta.get("secret"), self.secret):
                raise PermissionError("this server needs its shared secret in every request: set "
                                      f"${auth.SECRET_ENV} or ${auth.SECRET_FILE_ENV} on the client")
            kind, meta, arrays = msg.kind, {}, {}
            if kind == P.HELLO:
                meta = self.hello()
            elif kind == P.SHUTDOWN:
                if self.owner is None or not auth.matches(msg.meta.get("owner"), self.owner):
                    raise PermissionError("SHUTDOWN needs the token of whoever started this server "
                                          "(stop a server you started by hand with a signal)")
                return P.encode(P.Message(P.SHUTDOWN | P.REPLY)), True
            elif kind == P.CONFIGURE:
                meta = self.configure(msg.meta.get("session"), msg.meta.get("settings", {}),
                                      shared_memory=msg.meta.get("shared_memory") is True)
            elif kind in P.SESSION_KINDS:
                sid = msg.meta.get("session")
                if kind == P.CLOSE:
                    self.close(sid)
                else:
                    entry = self._lookup(sid)
                    with entry.lock:
                        entry.acknowledge(msg.meta.get("shared_memory_mapped"))
                        try:
                            arrays = self._session_request(entry.session, msg)
                        except Exception:
                            state = entry.session.describe()
                            raise
                        entry.last_used = time.monotonic()
                        meta["handle_s"] = time.perf_counter() - start
                        return entry.reply(P.Message(kind | P.REPLY, meta, arrays)), False
            else:
                raise P.ProtocolError(f"a server does not take {msg.name} requests")
            meta["handle_s"] = time.perf_counter() - start  # lets clients split server from transport time
            return P.encode(P.Message(kind | P.REPLY, meta, arrays)), False
        except Exception as exc:  # any failure of one request is that request's answer
            return P.error(f"{type(exc).__name__}: {exc}", exc, state), False

    def hello(self) -> dict:
        from torchrl_atc import __version__

        with self._table:
            used = sum(e.session.estimated_bytes for e in self._sessions.values())
            n_open = len(self._sessions)
        lim = self.limits
        return {"server": "torchrl-atc", "version": __version__, "protocol": P.VERSION, "pid": os.getpid(),
                "sessions": n_open, "max_sessions": lim.max_sessions, "memory_bytes": used,
                "max_memory_bytes": lim.max_memory_bytes, "idle_timeout_s": lim.idle_timeout_s}

    def configure(self, sid, settings, shared_memory: bool = False) -> dict:
        """Open a session (``sid`` None) or reconfigure ``sid``; refused beyond the limits.
        ``shared_memory``: a new session's replies may go through shared memory (its client is
        on this machine): the reply names the segment to map
        (:mod:`~torchrl_atc.bridge.shared_memory`)."""
        with self._configuring:
            entry = None if sid is None else self._lookup(sid)
            with self._table:
                if entry is None and len(self._sessions) >= self.limits.max_sessions:
                    raise ServerFullError(f"this server holds its maximum of {self.limits.max_sessions} sessions; "
                                      f"close one (or wait for idle ones to expire) and try again")
                others = sum(e.session.estimated_bytes for e in self._sessions.values() if e is not entry)
            budget = self.limits.max_memory_bytes - others
            if entry is None:
                session = Session(self.roots, max_bytes=budget, max_reply_bytes=self.limits.max_frame_bytes)
                layout = session.configure(settings)
                sid, entry = auth.new_token(), _Open(session, shared_memory)
                with self._table:
                    self._sessions[sid] = entry
            else:
                with entry.lock:
                    entry.session.max_bytes = budget
                    layout = entry.session.configure(settings)
                    entry.last_used = time.monotonic()
        segment = {} if entry.arena is None else {"shared_memory_segment": entry.arena.name}
        return layout | {"session": sid} | segment

    def close(self, sid, why: str = "closed by its client") -> None:
        """End session ``sid`` (its memory is freed once no request holds it)."""
        with self._table:
            entry = self._sessions.pop(self._known(sid), None)
            if entry is not None:
                self._remember(sid, why)
        if entry is not None:
            _end(entry)

    def expire(self, now: float | None = None) -> list[str]:
        """Close the sessions idle longer than the limit (not those serving a request)."""
        timeout = self.limits.idle_timeout_s
        if timeout <= 0:
            return []
        now = time.monotonic() if now is None else now
        with self._table:
            stale = [sid for sid, e in self._sessions.items() if now - e.last_used > timeout and not e.lock.locked()]
            ended = [self._sessions.pop(sid) for sid in stale]
            for sid in stale:
                self._remember(sid, f"expired after {timeout:g} s without a request")
        for entry in ended:
            _end(entry)
        return stale

    def end_all(self) -> None:
        """End every session (the server is stopping)."""
        with self._table:
            ended = list(self._sessions.values())
            self._sessions.clear()
        for entry in ended:
            _end(entry)

    # ----------------------------------------------------------------- internals
    @staticmethod
    def _session_request(session: Session, msg: P.Message) -> dict:
        if msg.kind == P.SEED:
            if "seed" not in msg.meta:
                raise P.ProtocolError("the request needs a 'seed' field")
            session.seed(msg.meta["seed"])
            return {}
        if msg.kind == P.RESET:
            return session.reset(msg.arrays.get("which"))
        if msg.kind == P.STEP:
            if "action" not in msg.arrays:
                raise P.ProtocolError("STEP needs an 'action' array")
            return session.step(msg.arrays["action"])
        return session.lookahead()

    def _known(self, sid) -> str:
        if sid is None:
            raise UnknownSessionError("the request names no session: send CONFIGURE first and carry the "
                                      "'session' id of its reply")
        if not isinstance(sid, str) or len(sid) > 64:
            raise UnknownSessionError(f"session ids are short strings, got {str(sid)[:80]!r}")
        return sid

    def _lookup(self, sid) -> _Open:
        sid = self._known(sid)
        with self._table:
            entry = self._sessions.get(sid)
            why = self._ended.get(sid)
        if entry is None:
            raise UnknownSessionError(
                f"session {sid[:8]}... was {why}; CONFIGURE a new one" if why else
                f"session {sid[:8]}... is not open on this server (never opened here, or the server restarted); "
                "CONFIGURE a new one")
        return entry

    def _remember(self, sid: str, why: str) -> None:
        self._ended[sid] = why
        while len(self._ended) > 4096:
            self._ended.popitem(last=False)


def _end(entry: _Open) -> None:
    """End one session's resources; a failure there is printed, never raised: the server and
    the other sessions go on (or go on shutting down)."""
    try:
        entry.end()
    except Exception as exc:
        print(f"torchrl-atc simulator: ending a session failed: {type(exc).__name__}: {exc}", file=sys.stderr)


def serve(url: str | None, *, limits: Limits | None = None, parent_pid: int | None = None,
          ready_file: str | None = None, secret: str | None = None, owner: str | None = None,
          roots: list[Path] | None = None, private_dir: str | None = None, quiet: bool = False) -> None:
    """Serve sessions at ``url`` until told to stop (see the module docstring): a server
    process's main loop, which ends the process itself when NNG's socket will not close."""
    stop = threading.Event()
    if parent_pid is not None and os.getppid() != parent_pid:  # the parent died before we started
        return
    for sig in (signal.SIGTERM, signal.SIGINT):
        signal.signal(sig, lambda *_: stop.set())
    url = listen_url(url)
    if url.startswith("tcp://") and secret is None:
        raise ValueError(f"serving over tcp needs a shared secret: set ${auth.SECRET_ENV}, "
                         f"${auth.SECRET_FILE_ENV} or --secret-file")
    server = Server(limits, secret=secret, owner=owner, roots=roots)
    sock_path = ipc_path(url)
    # every context inherits the receive timeout: an idle worker wakes each POLL_S to see whether
    # the server stops, so the socket is only closed once no worker uses it (NNG panics when a
    # socket closes under a context's send, which a stopping server under load did)
    sock = pynng.Rep0(recv_max_size=2 * server.limits.max_frame_bytes, recv_timeout=int(POLL_S * 1000))
    workers = []
    try:
        sock.listen(url)
        if sock_path is not None:
            os.chmod(sock_path, 0o600)
        for _ in range(server.limits.max_sessions + 2):  # every session busy, and still room for HELLO
            worker = threading.Thread(target=_answer, args=(sock.new_context(), server, stop), daemon=True)
            worker.start()
            workers.append(worker)
        if ready_file:
            Path(ready_file).write_text(url)
        if not quiet:
            print(f"torchrl-atc simulator serving at {url} (pid {os.getpid()})", file=sys.stderr, flush=True)
        while not stop.wait(POLL_S):
            if parent_pid is not None and os.getppid() != parent_pid:
                break
            server.expire()
    finally:
        stop.set()
        for worker in workers:  # each leaves within POLL_S, or once its request is answered
            worker.join(timeout=2.0)
        server.end_all()  # unlinks the sessions' shared memory
        if sock_path is not None and os.path.exists(sock_path):
            os.unlink(sock_path)
        if private_dir:
            shutil.rmtree(private_dir, ignore_errors=True)
        # last, and bounded: nng_close itself hung in about 1 of 30 stops while clients kept
        # sending (the workers gone). Then the process leaves at once, everything above done:
        # pynng's atexit handler (nng_fini) would wait for that close for ever (it did, in about
        # 1 of 40 stops under load), and the OS frees the socket anyway
        closing = threading.Thread(target=sock.close, daemon=True)
        closing.start()
        closing.join(timeout=2.0)
        if closing.is_alive():
            failed = sys.exc_info()[1]
            if failed is not None:
                print(f"torchrl-atc simulator: {type(failed).__name__}: {failed}", file=sys.stderr)
            sys.stdout.flush()
            sys.stderr.flush()
            os._exit(1 if failed is not None else 0)


def _answer(ctx: pynng.Context, server: Server, stop: threading.Event) -> None:
    """One worker: receive a request on its context, answer it, until the server stops (seen
    at the latest one receive timeout later) or its socket closes; its context is closed on the
    way out, whichever way it leaves (not in a ``__del__`` after the socket is gone, which
    prints a traceback on stderr)."""
    try:
        while not stop.is_set():
            try:
                frame = ctx.recv_msg().bytes  # not recv(): pynng 0.9's recv() fails on an empty message
            except pynng.Timeout:
                continue
            except pynng.NNGException:  # Closed
                return
            reply, shutdown = server.handle(frame)
            try:
                ctx.send(reply)
            except pynng.NNGException:
                if stop.is_set():
                    return
                print("torchrl-atc simulator: a reply could not be sent", file=sys.stderr)
            if shutdown:
                time.sleep(0.05)  # let the reply leave before the socket closes
                stop.set()
    finally:
        try:
            ctx.close()
        except pynng.NNGException:
            pass


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """The server's options (shared with ``torchrl-atc sim serve``)."""
    defaults = Limits()
    parser.add_argument(
        "--listen",
        default=None,
        help="ipc://PATH or tcp://HOST:PORT (tcp://:PORT binds 127.0.0.1; tcp needs a shared secret); "
             "default: a private ipc socket",
    )
    parser.add_argument("--secret-file", default=None,
                        help=f"file holding the shared secret clients must send (default: ${auth.SECRET_FILE_ENV}, "
                             f"else ${auth.SECRET_ENV}; required over tcp)")
    parser.add_argument("--allow-dir", action="append", default=[], metavar="DIR",
                        help="also serve source files under DIR (repeatable; default: only the data directory)")
    parser.add_argument("--allow-any-path", action="store_true",
                        help="serve any file a client names (what spawn() uses for its private socket)")
    parser.add_argument("--max-sessions", type=int, default=defaults.max_sessions,
                        help="sessions open at once (default: %(default)s)")
    parser.add_argument("--max-memory-mb", type=float, default=defaults.max_memory_bytes / 2**20,
                        help="estimated memory of all sessions together, MiB (default: a quarter of RAM, "
                             "%(default).0f here)")
    parser.add_argument("--idle-timeout-s", type=float, default=defaults.idle_timeout_s,
                        help="close sessions idle this long, seconds; 0: never (default: %(default)g)")
    parser.add_argument("--max-frame-mb", type=float, default=P.MAX_FRAME_BYTES / 2**20,
                        help="largest request frame accepted, MiB (default: %(default)g)")
    parser.add_argument("--parent-pid", type=int, default=None,
                        help="exit when this process dies (set by spawners; default: run until stopped)")
    parser.add_argument("--private-dir", default=None,
                        help="a directory this server removes when it exits (set by spawners: its socket's; "
                             "default: none)")
    parser.add_argument("--quiet", action="store_true", help="do not print the address on start")


def run(args: argparse.Namespace) -> int:
    """Serve with parsed :func:`add_arguments` options."""
    if args.max_sessions < 1 or args.max_memory_mb <= 0 or args.max_frame_mb <= 0 or args.idle_timeout_s < 0:
        raise ValueError("--max-sessions, --max-memory-mb and --max-frame-mb must be positive, "
                         "--idle-timeout-s at least 0")
    limits = Limits(max_sessions=args.max_sessions, max_memory_bytes=int(args.max_memory_mb * 2**20),
                    idle_timeout_s=args.idle_timeout_s, max_frame_bytes=int(args.max_frame_mb * 2**20))
    roots = None if args.allow_any_path else [data_dir(), *map(Path, args.allow_dir)]
    owner = os.environ.pop(auth.OWNER_ENV, None)  # not inherited by anything this process starts
    serve(args.listen, limits=limits, parent_pid=args.parent_pid, secret=auth.load_secret(args.secret_file),
          owner=owner, roots=roots, private_dir=args.private_dir, quiet=args.quiet)
    return 0


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m torchrl_atc.bridge.server",
                                     description="Serve simulator sessions over NNG.")
    add_arguments(parser)
    args = parser.parse_args(argv)
    try:
        return run(args)
    except (ValueError, OSError) as exc:
        print(f"{parser.prog}: error: {exc}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())

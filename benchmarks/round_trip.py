"""What one request-reply between two processes costs on this machine, beside the work it
waits for: ``python benchmarks/round_trip.py`` prints JSON.

A child process answers each request after working (spinning) ``--work-ms``, as a simulator
server does; the parent works ``--client-ms`` between requests, as an environment does. Two
transports carry the same 200-byte messages:

- ``nng``: pynng's REQ/REP over ipc, the server's side on a context in a thread, as in
  ``torchrl_atc.bridge.server``;
- ``pipes``: two named pipes and blocking reads, one wake-up a side: the least any
  transport that sleeps while it waits can cost here.

For each: the round trip's overhead (its time less the server's work, median of the rounds)
and the context switches of both processes a round trip (``/proc``). Not a ``torchrl-atc
bench`` command: it measures the machine and NNG, not the project (benchmarks/README.md).
"""

import argparse
import contextlib
import json
import os
import statistics
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path

import pynng

MESSAGE = b"x" * 200


def spin(seconds: float) -> None:
    end = time.perf_counter() + seconds
    while time.perf_counter() < end:
        pass


def switches(pid: int) -> int:
    """Voluntary and involuntary context switches of every thread of process ``pid``."""
    total = 0
    for status in Path(f"/proc/{pid}/task").glob("*/status"):
        for line in status.read_text().splitlines():
            if "ctxt_switches" in line:
                total += int(line.split()[1])
    return total


def serve(transport: str, where: str, work_s: float) -> None:
    """The child: answer every request after ``work_s`` of work, until killed."""
    if transport == "nng":
        sock = pynng.Rep0()
        sock.listen(where)

        def answer(ctx):
            while True:
                message = ctx.recv_msg().bytes
                spin(work_s)
                ctx.send(message)

        threading.Thread(target=answer, args=(sock.new_context(),), daemon=True).start()
        threading.Event().wait()
    requests, replies = os.open(f"{where}/requests", os.O_RDONLY), os.open(f"{where}/replies", os.O_WRONLY)
    while os.read(requests, len(MESSAGE)):
        spin(work_s)
        os.write(replies, MESSAGE)


def measure(transport: str, args, scratch: str) -> dict:
    where = f"ipc://{scratch}/nng.ipc" if transport == "nng" else scratch
    if transport == "pipes":
        for name in ("requests", "replies"):
            os.mkfifo(f"{scratch}/{name}", 0o600)
    server = subprocess.Popen([sys.executable, __file__, "--serve", transport, where, str(args.work_ms / 1000)])
    with contextlib.ExitStack() as opened:
        opened.callback(server.wait)
        opened.callback(server.kill)
        if transport == "nng":
            sock = opened.enter_context(pynng.Req0(resend_time=-1))
            sock.dial(where, block=False)  # connects once the child listens; the first send waits

            def request():
                sock.send(MESSAGE)
                sock.recv()
        else:
            requests, replies = os.open(f"{where}/requests", os.O_WRONLY), os.open(f"{where}/replies", os.O_RDONLY)
            opened.callback(os.close, requests)
            opened.callback(os.close, replies)

            def request():
                os.write(requests, MESSAGE)
                os.read(replies, len(MESSAGE))
        for _ in range(50):
            request()
        overheads, per_round = [], []
        for _ in range(args.rounds):
            before = switches(os.getpid()) + switches(server.pid)
            waited = 0.0
            for _ in range(args.requests):
                spin(args.client_ms / 1000)
                start = time.perf_counter()
                request()
                waited += time.perf_counter() - start
            per_round.append((switches(os.getpid()) + switches(server.pid) - before) / args.requests)
            overheads.append(waited / args.requests - args.work_ms / 1000)
    return {"overhead_us": statistics.median(overheads) * 1e6, "context_switches": statistics.median(per_round)}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--work-ms", type=float, default=3.0,
                        help="the server's work a request, ms (default: %(default)s, a batch-1 ELSA step)")
    parser.add_argument("--client-ms", type=float, default=0.6,
                        help="the client's work between requests, ms (default: %(default)s)")
    parser.add_argument("--requests", type=int, default=300, help="requests a round (default: %(default)s)")
    parser.add_argument("--rounds", type=int, default=5, help="rounds a transport (default: %(default)s)")
    parser.add_argument("--serve", nargs=3, help=argparse.SUPPRESS)
    args = parser.parse_args()
    if args.serve:
        transport, where, work_s = args.serve
        serve(transport, where, float(work_s))
        return
    figures = {"work_ms": args.work_ms, "client_ms": args.client_ms}
    for transport in ("nng", "pipes"):
        with tempfile.TemporaryDirectory() as scratch:
            figures[transport] = measure(transport, args, scratch)
    print(json.dumps(figures))


if __name__ == "__main__":
    main()

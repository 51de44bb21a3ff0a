"""Work in processes of their own: what ``paper --jobs`` and ``evaluate --jobs`` run at once.

Each job is a spawned process (a fresh interpreter: no forked torch or NNG state) with one
torch thread: two jobs share the 2 cores of a small machine, and networks this small gain
nothing from more. A job's trainings and days are seeded, so what it returns does not depend
on where it ran.

Each worker's progress bars keep a terminal line of their own (tqdm's ``position``: the
worker's number, from 1; line 0 is the parent's, which flies a method of ``evaluate`` beside
them) and are cleared when they end instead of left on the screen (a bar left there is
redrawn where the cursor is and ends with a newline, over another's line); all write under
one lock, so two trainings at once show two bars instead of overwriting each other.
"""

from __future__ import annotations

import multiprocessing
import sys
from concurrent.futures import FIRST_COMPLETED, Future, ProcessPoolExecutor, wait
from functools import partialmethod

import torch
from tqdm import tqdm


class Jobs:
    """At most ``n`` calls at once, each in a process of its own; with ``n`` 1 no process:
    :meth:`submit` makes the call there and then. Either way it returns a
    :class:`concurrent.futures.Future` (a failure is its exception, raised by ``result``)."""

    def __init__(self, n: int):
        if n < 1:
            raise ValueError(f"jobs must be at least 1, got {n}")
        self.n = n
        self._pool = None
        if n > 1:
            spawn = multiprocessing.get_context("spawn")
            bar_lock = spawn.RLock()
            tqdm.set_lock(bar_lock)  # the parent's bars too
            self._pool = ProcessPoolExecutor(max_workers=n, mp_context=spawn, initializer=_start_worker,
                                             initargs=(spawn.Value("i", 1), bar_lock))

    def submit(self, fn, *args) -> Future:
        if self._pool is not None:
            return self._pool.submit(fn, *args)
        future = Future()
        try:
            future.set_result(fn(*args))
        except Exception as exc:
            future.set_exception(exc)
        return future

    def __enter__(self) -> "Jobs":
        return self

    def __exit__(self, *exc) -> None:
        if self._pool is not None:  # waits for the calls running; those not started are dropped
            self._pool.shutdown(cancel_futures=True)


def _start_worker(count, bar_lock) -> None:
    """A worker's set-up: one torch thread, and the next free line for its progress bars,
    cleared when they end."""
    torch.set_num_threads(1)
    with count.get_lock():
        line, count.value = count.value, count.value + 1
    # tqdm's documented way to change a default everywhere (its TQDM_POSITION variable is read
    # when tqdm is imported, before this runs); a bar given its own arguments keeps them
    tqdm.__init__ = partialmethod(tqdm.__init__, position=line, leave=False)
    tqdm.set_lock(bar_lock)


def run_all(tasks: dict, n: int) -> dict:
    """Every task of ``tasks`` (name: (function, its argument, the names of the tasks listed
    before it that it needs)), at most ``n`` at once, each started as soon as those it needs
    have finished, in the order given; returns each one's result by name. A failure starts
    nothing more: it is said on stderr at once and raised once the tasks running have ended
    (a training's run is then complete, usable as it is)."""
    names = list(tasks)
    for i, (name, (_, _, needs)) in enumerate(tasks.items()):  # so that every wait ends
        if missing := [n for n in needs if n not in names[:i]]:
            raise ValueError(f"{name!r} needs {', '.join(missing)}, which "
                             f"{'is' if len(missing) == 1 else 'are'} not listed before it")
    done, running, waiting = {}, {}, dict(tasks)
    with Jobs(n) as jobs:
        while waiting or running:
            for name, (fn, arg, needs) in list(waiting.items()):
                if len(running) < n and all(need in done for need in needs):
                    running[jobs.submit(fn, arg)] = name
                    del waiting[name]
            finished, _ = wait(running, return_when=FIRST_COMPLETED)
            for future in finished:
                name = running.pop(future)
                if future.exception() is not None:
                    print(f"{name} failed: {future.exception()}; waiting for "
                          f"{', '.join(running.values()) or 'nothing'} to end", file=sys.stderr)
                    raise future.exception()
                done[name] = future.result()
    return done

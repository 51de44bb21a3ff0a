"""Padded agent slots: the fixed-size layout that learning code sees (numpy only).

Each scenario has ``n_slots`` slots. An aircraft takes a free slot when it first appears
and keeps it until it leaves. A slot freed during a step is not given to an aircraft that
appears in that same step: its transition still carries the leaver's reward and done, and
one slot never carries two aircraft in one transition (so GAE never mixes two aircraft).
It is free again from the next step on. Running out of slots is an error, never a drop.
"""

from __future__ import annotations

import numpy as np


class SlotsExhaustedError(RuntimeError):
    """More aircraft are airborne in a scenario than it has slots."""


class SlotMap:
    """Which aircraft sits in which slot, for a batch of B scenarios of F flights."""

    def __init__(self, n_scenarios: int, n_flights: int, n_slots: int):
        self.n_scenarios, self.n_flights, self.n_slots = n_scenarios, n_flights, n_slots
        self.slot_of = np.full(n_scenarios * n_flights, -1, dtype=np.int64)  # by global id
        self.owner = np.full((n_scenarios, n_slots), -1, dtype=np.int64)  # global id or -1

    def snapshot(self) -> tuple[np.ndarray, np.ndarray]:
        """Copies of who sits where, for :meth:`restore`."""
        return self.slot_of.copy(), self.owner.copy()

    def restore(self, state: tuple[np.ndarray, np.ndarray]) -> None:
        self.slot_of, self.owner = state

    def release_scenarios(self, scenarios: np.ndarray) -> None:
        """Empty every slot of these scenarios (they are being reset)."""
        held = self.owner[scenarios]
        self.slot_of[held[held >= 0]] = -1
        self.owner[scenarios] = -1

    def place(self, ids: np.ndarray, leaving: np.ndarray | None = None) -> np.ndarray:
        """Slots [N] of the aircraft ``ids`` (global ids, sorted, the current agents):
        those already seated keep theirs, the others take free slots of their scenario.

        ``leaving``: ids that left during the step just done. Their slots are released
        only after the newcomers are seated, so a newcomer never takes one of them.
        """
        slots = self.slot_of[ids]
        new = ids[slots < 0]
        if len(new):
            scenario = new // self.n_flights
            # numpy's methods, not its functions: this runs at every step (~1.5 µs less a call)
            free = (self.owner < 0).ravel().nonzero()[0]  # b·S + slot, sorted: by scenario, then slot
            # the k-th newcomer of a scenario takes that scenario's k-th free slot
            rank = np.arange(len(new)) - scenario.searchsorted(scenario)
            row_start = scenario * self.n_slots
            at = free.searchsorted(row_start) + rank
            chosen = free.take(at, mode="clip") if len(free) else at
            short = (at >= len(free)) | (chosen // self.n_slots != scenario)
            if np.count_nonzero(short):
                b = int(scenario[short][0])
                need = int(np.sum(scenario == b)) + int(np.sum(self.owner[b] >= 0))
                raise SlotsExhaustedError(
                    f"scenario {b} needs {need} aircraft slots but has {self.n_slots}; "
                    f"create the environment with more slots (slots=...)"
                )
            chosen -= row_start
            self.owner[scenario, chosen] = new
            self.slot_of[new] = chosen
            slots = self.slot_of[ids]
        if leaving is not None and len(leaving):
            left_slots = self.slot_of[leaving]
            self.owner[leaving // self.n_flights, left_slots] = -1
            self.slot_of[leaving] = -1
        return slots


def slots_needed(sched_first_s: np.ndarray, sched_last_s: np.ndarray, mean_speed_mps: np.ndarray,
                 shifts_s: np.ndarray, step_s: float, max_speed_offset_mps: float) -> int:
    """Slots enough for every scenario of ``shifts_s`` [N, F], whatever the policy does.

    An aircraft holds a slot during every step in which it is airborne at some instant
    (that covers the step its slot is held after it leaves); its flight lasts at most its
    scheduled duration stretched by flying its whole route at the slowest allowed speed.
    The count is the most such aircraft in one scenario and one step.
    """
    shifts = np.atleast_2d(shifts_s)
    slowest = np.maximum(mean_speed_mps - max_speed_offset_mps, 1.0)
    longest = (sched_last_s - sched_first_s) * mean_speed_mps / slowest
    entry = sched_first_s[None, :] + shifts
    first = np.floor(entry / step_s).astype(np.int64)
    last = np.floor((entry + longest[None, :]) / step_s).astype(np.int64)
    origin = first.min()
    first, last = first - origin, last - origin
    n_bins = int(last.max()) + 2
    rows = np.arange(len(shifts))[:, None] * n_bins
    delta = np.bincount((rows + first).ravel(), minlength=len(shifts) * n_bins)
    delta -= np.bincount((rows + last + 1).ravel(), minlength=len(shifts) * n_bins)
    return int(np.cumsum(delta.reshape(len(shifts), n_bins), axis=1).max(initial=0))

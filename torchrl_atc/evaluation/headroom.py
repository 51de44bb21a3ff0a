"""How much of the problem speed control can solve at all: the losses of separation that no
speed choice prevents.

A pair of aircraft that loses separation in a step under the schedule is *unavoidable* there
when it still does whatever speeds both fly. Each aircraft's position along its route at
any instant lies between two extremes: "speed up" at every decision since it entered, and
"slow down" at every decision. The pair's conflict region, in the plane of the two
along-track displacements, is close to convex (a band, for straight relative motion), so a
pair that conflicts at all four corners (both ahead, both behind, one ahead and the other
behind) conflicts everywhere in between: that is the test. An aircraft-step in loss of
separation is unavoidable when one of its conflicting pairs is. The count is an estimate
(routes turn, and a step is 4 minutes long), and a lower bound of what any policy, learned or
planned, must leave: no policy's losses of separation can fall below it.

Which aircraft sits at which corner only matters pair by pair (an aircraft's motion does not
depend on the others'), so a few whole-day runs cover every pair: everyone ahead, everyone
behind, and for each bit of the flight index, ahead where it is set and behind where not,
and the reverse (two flights differ in some bit).
"""

from __future__ import annotations

import numpy as np

from torchrl_atc.data.flightplan import FlightPlans
from torchrl_atc.keys import KEEP, SLOW_DOWN, SPEED_UP
from torchrl_atc.sim import SimConfig, Simulator


def _fly(sim: Simulator, shifts: np.ndarray, ahead: np.ndarray | None):
    """Pair-steps that lost separation, as keys ``(t·N + i)·N + j``, and the agents' conflict
    aircraft-steps ``(t, id)``, flying everyone on schedule (``ahead`` None) or at an
    extreme: speed up where ``ahead[flight]``, slow down elsewhere."""
    n = sim.n_flights * len(shifts)
    result = sim.reset(shifts)
    pairs, agents = [], []
    t = 0
    while not (result.done | result.truncated).all():
        obs = result.observation
        if ahead is None:
            action = np.full(len(obs.ids), KEEP)
        else:
            action = np.where(ahead[obs.flight], SPEED_UP, SLOW_DOWN)
        result = sim.step(action)
        lost = result.lost_pairs
        pairs.append((t * n + lost[:, 0]) * n + lost[:, 1])
        tr = result.transition
        agents.append(np.stack((np.full(int(tr.conflict.sum()), t), tr.ids[tr.conflict]), axis=1))
        t += 1
    return np.concatenate(pairs), np.concatenate(agents)


def unavoidable_conflicts(plans: FlightPlans, shifts_s: np.ndarray, config: SimConfig | None = None,
                          progress: str | None = None) -> dict:
    """Per scenario of ``shifts_s`` [B, F]: the schedule's losses of separation
    (aircraft-steps, as evaluation counts them), the unavoidable ones among them, and which
    aircraft-steps those are. ``progress``: the description of a bar over the whole-day runs
    (on stderr), none when None."""
    from torchrl_atc.progress import progress_bar

    sim = Simulator(plans, config or SimConfig())
    sim.observing = False  # the runs only need who is where, not what each aircraft sees
    shifts = np.atleast_2d(shifts_s)
    n_f, n_b = plans.n_flights, len(shifts)
    n = n_f * n_b
    flights = np.arange(n_f)
    bits = max(1, int(np.ceil(np.log2(n_f))))
    bar = progress_bar(total=3 + 2 * bits, desc=progress, unit="day run", disable=progress is None)

    def fly(ahead: np.ndarray | None):
        flown = _fly(sim, shifts, ahead)
        bar.update()
        return flown

    keys, agents = fly(None)
    t, rest = np.divmod(keys, n * n)
    i, j = np.divmod(rest, n)
    unavoidable = np.isin(keys, fly(np.ones(n_f, dtype=bool))[0])
    unavoidable &= np.isin(keys, fly(np.zeros(n_f, dtype=bool))[0])
    lowest = (i % n_f) ^ (j % n_f)
    lowest = np.log2(lowest & -lowest).astype(np.int64)  # a bit in which the two flights differ
    for bit in range(bits):
        pick = lowest == bit
        if not pick.any():
            bar.update(2)  # no pair differs first in this bit: its two runs are not needed
            continue
        mixed = np.ones(pick.sum(), dtype=bool)
        for flip in (False, True):
            ahead = ((flights >> bit) & 1).astype(bool) ^ flip
            mixed &= np.isin(keys[pick], fly(ahead)[0])
        unavoidable[np.flatnonzero(pick)] &= mixed
    bar.close()
    # an agent's conflict aircraft-step is unavoidable when one of its pairs is
    hard = np.unique(np.concatenate(((t * n + i)[unavoidable], (t * n + j)[unavoidable])))
    agent_keys = agents[:, 0] * n + agents[:, 1]
    scenario = agents[:, 1] // n_f
    is_hard = np.isin(agent_keys, hard)
    return {
        "losses_of_separation": np.bincount(scenario, minlength=n_b).tolist(),
        "unavoidable": np.bincount(scenario[is_hard], minlength=n_b).tolist(),
        "unavoidable_steps": agents[is_hard],  # [U, 2]: (step since reset, global id scenario·F + flight)
    }

"""The simulator: a batch of B scenarios of one day, stepped together (numpy only).

Every aircraft of every scenario has a global id ``scenario·F + flight``. An aircraft is
*waiting* until its entry time (its first scheduled time plus the scenario's shift),
*active* while it flies its route, and *left* once it reached its last point; at every
step
waiting + active + left = F in each scenario. Aircraft active at a decision instant are the
agents: each chooses slow down / keep / speed up, which moves its persistent speed offset by
−δ, 0, +δ. The reward of the step that follows goes to exactly those agents.

The schedule that defines lateness is the real one: a scenario's shift delays (or
advances) the departure, not the schedule (the paper's "random delay ... around the
aircraft's (true) departure time"), so a late aircraft can recover by speeding up.

No global state: a :class:`Simulator` is a plain object, many can live in one process.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from torchrl_atc.data.flightplan import FlightPlans
from torchrl_atc.geodesy import EARTH_RADIUS_M
from torchrl_atc.keys import EVENTS, KEEP, N_ACTIONS
from torchrl_atc.sim import reward
from torchrl_atc.sim.config import SimConfig
from torchrl_atc.sim.kinematics import Trajectory, fly, speed_mps
from torchrl_atc.sim.observations import Kinematic, Observation, observe
from torchrl_atc.sim.prediction import predict
from torchrl_atc.sim.proximity import ScenarioTree, chord_m, levels_apart, norm, separation_lost

WAITING, ACTIVE, LEFT = 0, 1, 2


@dataclass
class Transition:
    """What the agents of the previous decision instant got for their actions.

    Aligned with the previous :class:`Observation`'s ``ids`` (the agents that acted).
    """

    ids: np.ndarray  # [A] int64
    reward: np.ndarray  # [A] float64, the sum of the terms
    terms: np.ndarray  # [A, 4] float64 weighted terms, in keys.REWARD_TERMS order
    events: np.ndarray  # [A, 4] float64 unweighted events, in keys.EVENTS order
    mean_speed_mps: np.ndarray  # [A] flown during the step
    left: np.ndarray  # [A] bool, reached its last point during the step

    @property
    def conflict(self) -> np.ndarray:
        """[A] bool, lost separation with someone during the step."""
        return self.events[:, EVENTS.index("conflict")] > 0

    @property
    def congested(self) -> np.ndarray:
        """[A] bool, more than N_c others within R_c at the step's end."""
        return self.events[:, EVENTS.index("congested")] > 0

    @property
    def delay_km(self) -> np.ndarray:
        """[A] distance behind the schedule at the step's end."""
        return self.events[:, EVENTS.index("delay_km")]


@dataclass
class StepResult:
    """The state of the batch at one decision instant."""

    steps: np.ndarray  # [B] decision steps since each scenario's reset
    time_s: np.ndarray  # [B] each scenario's clock, seconds since the Unix epoch
    observation: Observation  # the agents of this instant
    transition: Transition | None  # None right after reset
    waiting: np.ndarray  # [B] per scenario
    active: np.ndarray  # [B]
    left: np.ndarray  # [B]
    conflict_pairs: np.ndarray  # [B] pairs that lost separation during the last step
    lost_pairs: np.ndarray  # [P, 2] those pairs' global ids (smaller first); entering aircraft included
    done: np.ndarray  # [B] every flight of the scenario has left
    truncated: np.ndarray  # [B] the horizon cap ended the scenario first


class Simulator:
    """Steps a batch of scenarios of one day of flight plans.

    Args:
        plans: the day, e.g. from :func:`torchrl_atc.data.load_source`.
        config: simulator and reward settings (the paper's values by default).
    """

    def __init__(self, plans: FlightPlans, config: SimConfig | None = None):
        from torchrl_atc.sim.routes import Routes

        self.config = config or SimConfig()
        self.routes = Routes(plans)
        self.n_flights = plans.n_flights
        self.observing = True
        """False: steps return the agents' ids but no observation features (faster: what what-if
        rollouts on a :meth:`fork` need, which only count rewards)."""
        self._clock_offset_s: np.ndarray | None = None

    # ------------------------------------------------------------------ episode
    def reset(self, shifts_s: np.ndarray, scenarios: np.ndarray | None = None) -> StepResult:
        """Start scenarios from their entry-time shifts (seconds).

        Without ``scenarios``: a new batch of B = len(shifts_s) scenarios (``shifts_s`` [B, F]
        or [F]). With ``scenarios`` (indices or a [B] bool mask into the current batch):
        restart only those, with ``shifts_s`` [len(scenarios), F], while the others go on.
        Every scenario keeps its own clock, starting on the 4-minute grid just before its
        first entry.
        """
        shifts = np.atleast_2d(np.asarray(shifts_s, dtype=np.float64))
        if shifts.shape[1] != self.n_flights:
            raise ValueError(f"shifts have {shifts.shape[1]} flights, the day has {self.n_flights}")
        n_f = self.n_flights
        if scenarios is None:
            n_b = len(shifts)
            self.n_scenarios = n_b
            self.flight_of = np.tile(np.arange(n_f), n_b)
            self.scenario_of = np.repeat(np.arange(n_b), n_f)
            self.entry_s = np.zeros(n_b * n_f)
            self.dist_m = np.zeros(n_b * n_f)
            self.seg = np.zeros(n_b * n_f, dtype=np.int64)
            self.offset_mps = np.zeros(n_b * n_f)
            self.status = np.zeros(n_b * n_f, dtype=np.int8)
            self._clock_offset_s = np.zeros(n_b)
            self._steps = np.zeros(n_b, dtype=np.int64)
            self._clock_s = 0.0
            chosen = np.arange(n_b)
        else:
            chosen = np.arange(self.n_scenarios)[np.asarray(scenarios)]
            if len(chosen) != len(shifts):
                raise ValueError(f"{len(chosen)} scenarios to reset but {len(shifts)} rows of shifts")
        ids = (chosen[:, None] * n_f + np.arange(n_f)).ravel()
        entry = (self.routes.sched_first_s[None, :] + shifts).reshape(len(chosen), n_f)
        step = self.config.step_s
        start = np.floor(entry.min(axis=1, initial=np.inf) / step) * step if n_f else np.zeros(len(chosen))
        self._clock_offset_s[chosen] = start - self._clock_s
        self._steps[chosen] = 0
        self.entry_s[ids] = entry.ravel()
        self.dist_m[ids] = 0.0
        self.seg[ids] = self.routes.first_point[self.flight_of[ids]]
        self.offset_mps[ids] = 0.0
        # entry times on the shared clock: an aircraft is admitted once its key <= clock
        key = self.entry_s - self._clock_offset_s[self.scenario_of]
        self._order = np.argsort(key, kind="stable")
        self._key_sorted = key[self._order]
        self._admitted = int(np.searchsorted(self._key_sorted, self._clock_s, side="right"))
        self.status[ids] = np.where(key[ids] <= self._clock_s, ACTIVE, WAITING)
        self.active_ids = np.flatnonzero(self.status == ACTIVE)
        obs, _ = self._observe()
        return self._result(obs, None, np.zeros((0, 2), dtype=np.int64))

    def fork(self, rows: np.ndarray) -> "Simulator":
        """A new simulator whose scenario k is a copy of this one's scenario ``rows[k]`` in its
        current state (a scenario may be copied many times): what-if rollouts that leave this
        simulator untouched. The day's routes are shared, read-only. The copy does not build
        observations (:attr:`observing`; set it to True to have them)."""
        rows = np.asarray(rows, dtype=np.int64)
        n_f, n_b = self.n_flights, len(rows)
        ids = (rows[:, None] * n_f + np.arange(n_f)).ravel()
        new = object.__new__(Simulator)
        new.config, new.routes, new.n_flights = self.config, self.routes, n_f
        new.observing = False
        new.n_scenarios = n_b
        new.flight_of = np.tile(np.arange(n_f), n_b)
        new.scenario_of = np.repeat(np.arange(n_b), n_f)
        for name in ("entry_s", "dist_m", "seg", "offset_mps", "status"):
            setattr(new, name, getattr(self, name)[ids].copy())
        new._clock_offset_s, new._steps, new._clock_s = self._clock_offset_s[rows].copy(), self._steps[rows].copy(), self._clock_s
        key = new.entry_s - new._clock_offset_s[new.scenario_of]
        new._order = np.argsort(key, kind="stable")
        new._key_sorted = key[new._order]
        new._admitted = int(np.searchsorted(new._key_sorted, new._clock_s, side="right"))
        new.active_ids = np.flatnonzero(new.status == ACTIVE)
        new._ended = (self._ended[0][rows].copy(), self._ended[1][rows].copy())
        return new

    _WRITTEN_IN_PLACE = ("dist_m", "seg", "status", "_steps")
    """The state arrays :meth:`step` writes into; it replaces the others (and the scalars)."""

    def snapshot(self, every_array: bool = False) -> dict:
        """The episode state as it is now; :meth:`restore` puts it back (a session undoes a
        request that failed after the simulator moved). Enough for undoing a :meth:`step`, a
        copy of four [B·F] arrays; ``every_array`` copies all, for undoing a partial reset."""
        state = dict(vars(self))
        copied = [name for name, value in state.items() if isinstance(value, np.ndarray)] if every_array \
            else self._WRITTEN_IN_PLACE
        for name in copied:
            state[name] = state[name].copy()
        return state

    def restore(self, state: dict) -> None:
        """Return to a :meth:`snapshot` (taken since the last reset)."""
        self.__dict__.update(state)

    def kinematics(self) -> tuple[np.ndarray, Kinematic]:
        """(ids, where they are and how they move) of the aircraft airborne now."""
        ids = self.active_ids
        seg, dist = self.seg[ids], self.dist_m[ids]
        unit, alt = self.routes.position(seg, dist)
        return ids, self._kinematic(ids, unit, alt)

    @property
    def steps(self) -> np.ndarray:
        """[B] decision steps since each scenario's reset."""
        return self._steps

    @property
    def ended(self) -> tuple[np.ndarray, np.ndarray]:
        """([B] every flight has left, [B] the horizon cap ended it first), as of the last step."""
        return self._ended

    @property
    def time_s(self) -> np.ndarray:
        """[B] each scenario's current time, seconds since the Unix epoch."""
        if self._clock_offset_s is None:
            raise RuntimeError("call reset() first")
        return self._clock_s + self._clock_offset_s

    def step(self, actions: np.ndarray) -> StepResult:
        """Apply one action per current agent (aligned with the last observation's ids)
        and advance every scenario by one decision step."""
        done, truncated = self._ended  # as of the last result
        if truncated.any():
            raise RuntimeError(f"scenarios {np.flatnonzero(truncated).tolist()} reached the horizon cap; reset them")
        if done.all():
            raise RuntimeError("every scenario of the batch has ended (all flights left); call reset()")
        agents = self.active_ids
        offset = self._offsets_after(np.asarray(actions), agents)
        present = np.concatenate((agents, self._entering()))
        traj = self._fly(present, offset[present])
        conflict, lost_pairs = self._conflicts(present, traj)
        n_a = len(agents)
        own = self._own_events(agents, traj.head(n_a))

        self.offset_mps = offset
        self.dist_m[present] = traj.dist_m
        self.seg[present] = traj.seg
        self.status[present] = np.where(traj.left, LEFT, ACTIVE)
        self.active_ids = np.sort(present[~traj.left], kind="stable")
        self._admitted += len(present) - len(agents)
        self._clock_s += self.config.step_s
        self._steps += ~done

        stay = np.flatnonzero(~traj.left)
        stay = stay[np.argsort(present[stay])]  # in active_ids order
        end = traj.unit_at(-1)
        obs, within_rc = self._observe(end[stay], traj.altitude_m[stay, -1])
        congested = np.zeros(n_a, dtype=bool)
        still = ~traj.left[:n_a]
        within = within_rc[np.searchsorted(self.active_ids, agents[still])]
        congested[still] = reward.congested(within, self.config.congestion_threshold)
        events = reward.events(conflict[:n_a], congested, own)
        terms = reward.terms(events, reward.weights(self.config.reward))
        transition = Transition(
            ids=agents,
            reward=terms.sum(axis=1),
            terms=terms,
            events=events,
            mean_speed_mps=traj.mean_speed_mps[:n_a],
            left=traj.left[:n_a],
        )
        return self._result(obs, transition, lost_pairs)

    # --------------------------------------------------------------- look-ahead
    def lookahead(self) -> np.ndarray:
        """Global reward of the next step for each agent and each of its actions, the
        others keeping their speed: [A, 3], aligned with the current observation's ids.

        "Global" is the summed reward of all agents of the agent's scenario. Only what an
        agent's choice can change is recomputed: its own delay and fuel, the conflict
        flags of itself and its partners, the congestion flags of itself and of the
        aircraft near the congestion radius; all vectorised over agents and pairs. This
        method finds the pairs whose status a deviation may change (the physics);
        :mod:`torchrl_atc.sim.reward` turns their changes into rewards.
        """
        cfg = self.config
        agents = self.active_ids
        n_a = len(agents)
        present = np.concatenate((agents, self._entering()))
        n = len(present)
        sc = self.scenario_of[present]
        trajs = []
        for action in range(N_ACTIONS):
            off = self.offset_mps.copy()
            off[agents] = self._offsets_after(np.full(n_a, action), agents)[agents]
            trajs.append(self._fly(present, off[present]))
        keep = trajs[KEEP]
        w = reward.weights(cfg.reward)

        # conflicts: the keep pairs, then each agent's deviation against the others' keep;
        # a deviation moves an aircraft at most δ·step along its route
        spread = cfg.speed_step_mps * cfg.step_s
        ci, cj = self._candidate_pairs(keep, sc, extra_m=spread)
        k_keep = self._pair_lost(keep, ci, keep, cj)
        n_conf = np.bincount(ci, k_keep, n) + np.bincount(cj, k_keep, n)
        flag_keep = n_conf > 0
        x, y = np.concatenate((ci, cj)), np.concatenate((cj, ci))
        kxy = np.concatenate((k_keep, k_keep))
        sel = x < n_a
        x, y, kxy = x[sel], y[sel], kxy[sel]
        y_agent = y < n_a

        # congestion at the step's end, from the end positions
        end = [t.unit_at(-1) for t in trajs]
        up = [~t.left for t in trajs]
        tree = ScenarioTree(end[KEEP], sc)
        gi, gj = tree.pairs(cfg.congestion_radius_m + spread + 1.0)
        rc = chord_m(cfg.congestion_radius_m)
        in_keep = up[KEEP][gi] & up[KEEP][gj] & (_chord(end[KEEP][gi], end[KEEP][gj]) <= rc)
        count_keep = np.bincount(gi, in_keep, n) + np.bincount(gj, in_keep, n)
        cong_keep = up[KEEP] & reward.congested(count_keep, cfg.congestion_threshold)
        gx, gy = np.concatenate((gi, gj)), np.concatenate((gj, gi))
        gsel = gx < n_a
        gx, gy = gx[gsel], gy[gsel]
        in_xy = np.concatenate((in_keep, in_keep))[gsel]
        gy_agent = gy < n_a

        own_keep = self._own_events(agents, keep.head(n_a))
        base = reward.terms(reward.events(flag_keep[:n_a], cong_keep[:n_a], own_keep), w).sum(axis=1)
        total_keep = np.bincount(sc[:n_a], base, self.n_scenarios)
        out = np.empty((n_a, N_ACTIONS))
        for action, traj in enumerate(trajs):
            if action == KEEP:
                out[:, action] = total_keep[sc[:n_a]]
                continue
            k_new = self._pair_lost(traj, x, keep, y)
            d_conf = reward.flagged_change(x, y, y_agent, kxy, k_new, n_conf, flag_keep, 0, n_a)
            in_new = up[action][gx] & up[KEEP][gy] & (_chord(end[action][gx], end[KEEP][gy]) <= rc)
            d_cong = reward.flagged_change(gx, gy, gy_agent, in_xy, in_new, count_keep, cong_keep,
                                           cfg.congestion_threshold, n_a, up_new=up[action], up_keep=up[KEEP])
            own = self._own_events(agents, traj.head(n_a))
            out[:, action] = reward.deviation_reward(total_keep[sc[:n_a]], w, d_conf, d_cong, own, own_keep)
        return out

    # ---------------------------------------------------------------- internals
    def _offsets_after(self, actions: np.ndarray, agents: np.ndarray) -> np.ndarray:
        """The speed offsets after ``actions``: integers 0, 1, 2 (−δ, 0, +δ), or, with
        ``SimConfig.continuous_actions``, floats in [−1, 1] (that many δ)."""
        if actions.shape != agents.shape:
            raise ValueError(f"expected {agents.shape[0]} actions (one per agent), got shape {actions.shape}")
        cfg = self.config
        if actions.dtype.kind == "f" and cfg.continuous_actions:
            if actions.size and not (np.isfinite(actions).all() and np.abs(actions).max() <= 1.0):
                raise ValueError("continuous actions must be finite numbers in [-1, 1] (speed steps), got "
                                 f"{actions[~(np.abs(actions) <= 1.0)][:3].tolist()}")
            change = actions.astype(np.float64) * cfg.speed_step_mps
        else:
            if actions.dtype.kind not in "iu":  # a float 1.7 would be truncated to "keep" unseen
                raise ValueError(f"actions must be integers 0, 1 or 2 (floats in [-1, 1] need "
                                 f"SimConfig(continuous_actions=True)), got dtype {actions.dtype}")
            if actions.size and (actions.min() < 0 or actions.max() >= N_ACTIONS):
                raise ValueError("actions must be 0 (slow down), 1 (keep) or 2 (speed up)")
            change = (actions - KEEP) * cfg.speed_step_mps
        offset = self.offset_mps.copy()
        offset[agents] = np.clip(offset[agents] + change, -cfg.max_speed_offset_mps, cfg.max_speed_offset_mps)
        return offset

    def _entering(self) -> np.ndarray:
        """Ids of the aircraft that enter during the coming step (entry in (t, t + step])."""
        upto = int(np.searchsorted(self._key_sorted, self._clock_s + self.config.step_s, side="right"))
        return self._order[self._admitted : upto]

    def _t0(self, ids: np.ndarray) -> np.ndarray:
        """[N] the current time of the scenario of each aircraft."""
        return self._clock_s + self._clock_offset_s[self.scenario_of[ids]]

    def _fly(self, ids: np.ndarray, offset: np.ndarray) -> Trajectory:
        cfg = self.config
        return fly(self.routes, self.flight_of[ids], self.dist_m[ids], self.seg[ids], offset, self.entry_s[ids],
                   self._t0(ids), cfg.step_s, cfg.substeps)

    def _candidate_pairs(self, traj: Trajectory, scenario: np.ndarray, extra_m: float = 0.0):
        """Pairs that may come within R_s during the step: closer than R_s at mid-step plus
        twice the distance anyone flies in half a step (an exact bound), plus ``extra_m``."""
        cfg = self.config
        reach = traj.max_speed_mps * cfg.step_s / 2
        tree = ScenarioTree(traj.unit_at(cfg.substeps // 2), scenario)
        return tree.pairs(cfg.separation_m + 2 * reach + extra_m + 1.0)

    def _pair_lost(self, ta: Trajectory, i: np.ndarray, tb: Trajectory, j: np.ndarray) -> np.ndarray:
        """Loss of separation of pairs (``ta[i]``, ``tb[j]``) during the step, bool [M]."""
        cfg = self.config
        vertical = cfg.vertical_separation_m if cfg.vertical_rule else None
        lost = np.zeros(len(i), dtype=bool)
        if vertical is not None:
            maybe = np.flatnonzero(~levels_apart(ta.altitude_m[i], tb.altitude_m[j], vertical))
            i, j = i[maybe], j[maybe]
        else:
            maybe = slice(None)
        if len(i):
            if ta is tb:  # both ends in one pass
                both = ta.sample_units(np.concatenate((i, j)))
                unit_i, unit_j = both[:len(i)], both[len(i):]
            else:
                unit_i, unit_j = ta.sample_units(i), tb.sample_units(j)
            lost[maybe] = separation_lost(
                unit_i,
                ta.altitude_m[i],
                (ta.start_s[i], ta.end_s[i]),
                unit_j,
                tb.altitude_m[j],
                (tb.start_s[j], tb.end_s[j]),
                ta.t0_s[i],
                cfg.substep_s,
                cfg.separation_m,
                vertical,
            )
        return lost

    def _conflicts(self, present: np.ndarray, traj: Trajectory):
        """Per present aircraft: lost separation during the step; the pairs that lost it
        (global ids [P, 2], smaller first)."""
        sc = self.scenario_of[present]
        i, j = self._candidate_pairs(traj, sc)
        lost = self._pair_lost(traj, i, traj, j)
        n = len(present)
        flag = (np.bincount(i, lost, n) + np.bincount(j, lost, n)) > 0
        pairs = np.stack((present[i[lost]], present[j[lost]]), axis=1)
        return flag, np.sort(pairs, axis=1)

    def _own_events(self, ids: np.ndarray, traj: Trajectory) -> np.ndarray:
        """The own-flight events of ``ids`` over the step ``traj`` (see :func:`reward.own_events`)."""
        return reward.own_events(self.routes, self.flight_of[ids], self.dist_m[ids], self.seg[ids], traj,
                                 self.config.step_s, self.config.reward)

    def _observe(self, unit: np.ndarray | None = None, alt: np.ndarray | None = None):
        """Observation of the active aircraft, and how many others are within R_c of each.

        ``unit``/``alt``: their positions when the caller already has them."""
        cfg = self.config
        ids = self.active_ids
        flight, sc = self.flight_of[ids], self.scenario_of[ids]
        seg, dist = self.seg[ids], self.dist_m[ids]
        if unit is None:
            unit, alt = self.routes.position(seg, dist)
        tree = ScenarioTree(unit, sc)
        within = reward.others_within(*tree.pairs(cfg.congestion_radius_m), len(ids))
        if not self.observing:
            return Observation.empty(ids, sc, flight), within
        kin = self._kinematic(ids, unit, alt)
        prediction = predict(self, cfg.prediction_steps, cfg.prediction_samples_per_step)
        obs = observe(
            ids,
            sc,
            flight,
            kin,
            self.routes.total_dist_m[flight] - dist,
            self._t0(ids) - self.routes.scheduled_time(seg, dist),
            tree,
            cfg.n_neighbours,
            cfg.neighbourhood_radius_m,
            (cfg.geohash_coarse, cfg.geohash_fine),
            cfg.speed_step_mps,
            prediction,
        )
        return obs, within

    def _kinematic(self, ids: np.ndarray, unit: np.ndarray, alt: np.ndarray) -> Kinematic:
        seg = self.seg[ids]
        speed = speed_mps(self.routes, seg, self.offset_mps[ids])
        return Kinematic(unit, alt, self.routes.direction(unit, seg) * speed[:, None], speed, self.offset_mps[ids])

    def _result(self, obs: Observation, transition: Transition | None, lost_pairs: np.ndarray) -> StepResult:
        counts = np.bincount(self.scenario_of * 3 + self.status, minlength=3 * self.n_scenarios).reshape(-1, 3)
        done = counts[:, LEFT] == self.n_flights
        truncated = ~done & (self._steps >= self.config.max_steps)
        self._ended = (done, truncated)
        return StepResult(
            steps=self._steps.copy(),
            time_s=self.time_s,
            observation=obs,
            transition=transition,
            waiting=counts[:, WAITING],
            active=counts[:, ACTIVE],
            left=counts[:, LEFT],
            conflict_pairs=np.bincount(self.scenario_of[lost_pairs[:, 0]], minlength=self.n_scenarios),
            lost_pairs=lost_pairs,
            done=done,
            truncated=truncated,
        )


def _chord(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    return norm(a - b) * EARTH_RADIUS_M


__all__ = ["Simulator", "StepResult", "Transition", "WAITING", "ACTIVE", "LEFT"]

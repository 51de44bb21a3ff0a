"""A simulator session: the fixed-size view of a simulator that learning code steps.

The session loads a day, draws scenarios of a split in a seeded order, steps a batch of them
and lays the aircraft out in padded slots (:class:`~torchrl_atc.sim.slots.SlotMap`). Every
request takes and returns plain numpy arrays and JSON-able dicts, so a server only adds
(de)serialisation around it (:mod:`torchrl_atc.bridge`), and an environment in this process
and one across the NNG bridge give identical results.

Array names and shapes (B scenarios, S slots, N neighbours, float32 unless said; feature
orders as in :mod:`torchrl_atc.keys`):

    reset/step:  observation [B,S,L+N·K+G]: each slot's local features (L =
                 len(LOCAL_FEATURES)), its N neighbours' (K = len(NEIGHBOUR_FEATURES), one
                 neighbour after the other) and its grids (G = prod(GRID_SHAPE)), in that
                 order, one row a slot (what a deep policy reads, built once, here);
                 mask [B,S] bool, flight [B,S] int64 (-1 in empty
                 slots), scenario [B] int64 (index in the split), time_s [B] float64,
                 done/terminated/truncated [B] bool, waiting/active/left [B] int64
    step only:   reward [B,S], reward_terms [B,S,len(REWARD_TERMS)], events
                 [B,S,len(EVENTS)], agent_done [B,S] bool, agent_terminated [B,S] bool,
                 conflict_pairs [B] int64
    lookahead:   value [B,S,N_ACTIONS] float64 (also as "lookahead" in every reset/step
                 reply when the session is configured with lookahead=True: one round trip
                 less)
    plan:        [B,S] int64, the receding-horizon planner's action of each agent, in every
                 reset/step reply when configured with plan_horizon > 0
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from contextlib import contextmanager
from dataclasses import asdict, dataclass, field, fields, replace
from pathlib import Path

import numpy as np

from torchrl_atc.data import ScenarioSet, default_source, load_source
from torchrl_atc.data.sources import source_file
from torchrl_atc.data.scenarios import SPLITS
from torchrl_atc.keys import ACTIONS, EVENTS, GRID_SHAPE, KEEP, LOCAL_FEATURES, N_ACTIONS, NEIGHBOUR_FEATURES, REWARD_TERMS
from torchrl_atc.sim.config import SimConfig, check_fields, is_whole
from torchrl_atc.sim.planning import plan
from torchrl_atc.sim.simulator import Simulator
from torchrl_atc.sim.slots import SlotMap, SlotsExhaustedError, slots_needed

MAX_BATCH = 4096
"""Scenarios one session steps at once."""
MAX_SLOTS = 20_000
"""Aircraft slots per scenario: Europe's busiest instant holds about 1,100 aircraft above FL245."""
MAX_PLAN_HORIZON = 10
"""Steps the planner looks ahead (its cost grows with the horizon: ~40 KB per slot and step)."""
SESSION_RANGES = {"batch": (1, MAX_BATCH), "seed": (0, 2**63 - 1), "plan_horizon": (0, MAX_PLAN_HORIZON)}


class MemoryLimitError(ValueError):
    """A configuration would need more memory than the session may use."""


@dataclass(frozen=True)
class SessionConfig:
    """What a client asks a session for (all JSON-able). Paths are the session's side's:
    a server resolves the data directory and the default source on its own machine.

    Every field is type- and range-checked on construction (see :data:`SESSION_RANGES`,
    :data:`MAX_SLOTS`), so a bad value fails here with its name, on either side of a bridge."""

    source: str | None = None  # default: elsa when its file is in the data dir, else so6:italy
    data_dir: str | None = None  # default: the session side's $TORCHRL_ATC_DATA or user cache
    split: str = "train"
    scenarios: list[int] | None = None  # distinct indices into the split; default all of it
    batch: int = 1  # scenarios stepped at once
    reward: str | dict = "medium"  # a REWARD_PRESETS name, or RewardWeights fields
    seed: int = 0  # order in which scenarios are drawn
    slots: int | None = None  # default: enough for every scenario of every split of the day
    options: dict = field(default_factory=dict)  # SimConfig fields to override
    lookahead: bool = False  # every reset/step reply also carries the look-ahead
    plan_horizon: int = 0  # > 0: every reset/step reply also carries the planner's actions (sim.planning)
    plan_coordinated: bool = True  # the planner coordinates the agents that may meet
    plan_base: str = "keep"  # the action the planner's deviations are weighed against (an ACTIONS name)

    def __post_init__(self):
        check_fields(self, SESSION_RANGES)
        for name in ("source", "data_dir"):
            value = getattr(self, name)
            if value is not None and not (isinstance(value, str) and 0 < len(value) <= 4096):
                raise ValueError(f"SessionConfig.{name} must be a non-empty string or null, got {value!r:.80}")
        if self.slots is not None and not (is_whole(self.slots) and 1 <= self.slots <= MAX_SLOTS):
            raise ValueError(f"slots must be a whole number from 1 to {MAX_SLOTS} (or null for enough), "
                             f"got {self.slots!r}")
        if self.scenarios is not None:
            if not isinstance(self.scenarios, (list, tuple)) or not all(is_whole(i) for i in self.scenarios):
                raise ValueError(f"scenarios must be a list of whole numbers (indices into the split), "
                                 f"got {self.scenarios!r:.80}")
            if len(set(self.scenarios)) != len(self.scenarios):
                raise ValueError("scenarios must be distinct indices into the split (the seeded order "
                                 "already repeats the pool)")
        if not isinstance(self.reward, (str, dict)):
            raise ValueError(f"reward must be a preset name or a dict of weights, got {self.reward!r:.80}")
        if self.plan_base not in ACTIONS:
            raise ValueError(f"plan_base must be one of {list(ACTIONS)}, got {self.plan_base!r:.80}")
        if not isinstance(self.options, dict):
            raise ValueError(f"options must be a dict of simulator settings, got {self.options!r:.80}")

    @classmethod
    def from_dict(cls, values: dict) -> "SessionConfig":
        if not isinstance(values, dict):
            raise ValueError(f"session settings must be a JSON object, got {type(values).__name__}")
        known = {f.name for f in fields(cls)}
        unknown = set(values) - known
        if unknown:
            raise ValueError(f"unknown session settings {sorted(unknown)}; known: {sorted(known)}")
        return cls(**values)

    def sim_config(self) -> SimConfig:
        """The simulator settings this asks for (checked by :class:`SimConfig`)."""
        known = {f.name for f in fields(SimConfig)} - {"reward"}
        bad = set(self.options) - known
        if bad:
            raise ValueError(f"unknown simulator options {sorted(bad)}; known: {sorted(known)}")
        return replace(SimConfig(), **self.options).with_reward(self.reward)


def estimate_bytes(cfg: SessionConfig, sim_config: SimConfig, n_flights: int, n_slots: int) -> int:
    """A conservative estimate of a session's peak memory (bytes), from its layout.

    Measured on the ELSA day (tracemalloc peaks over whole days): a scenario costs about
    0.7 KB per flight of the day, and each slot ~12 KB at the defaults, most of it the
    predicted trajectories (~1 KB per predicted sample) and, with the planner, ~30 KB per
    step of its horizon. The coefficients here are 1.2-2x those: whole days of the ELSA day
    peak at a fifth to a ninth of the estimate (the fixed 8 MiB dominates small batches),
    at about half with the planner (tests/test_sessions.py checks the bound)."""
    samples = sim_config.prediction_steps * sim_config.prediction_samples_per_step
    per_slot = 1024 * (8 + 1.2 * samples + 0.1 * (sim_config.substeps + sim_config.n_neighbours)
                       + 40 * cfg.plan_horizon)
    per_scenario = 1024 * n_flights + n_slots * per_slot
    return int(8 * 2**20 + cfg.batch * per_scenario)


def reply_bytes(cfg: SessionConfig, sim_config: SimConfig, n_slots: int) -> int:
    """Bytes of the largest reply (a STEP's arrays), to refuse a layout no frame can carry."""
    per_slot = (len(LOCAL_FEATURES) + sim_config.n_neighbours * len(NEIGHBOUR_FEATURES) + int(np.prod(GRID_SHAPE))
                + len(REWARD_TERMS) + len(EVENTS) + 3 * N_ACTIONS)
    return cfg.batch * n_slots * (4 * per_slot + 8 * 4)


class Session:
    """A simulator session (no global state: a process may hold many).

    Args:
        roots: when given, the only directories a source file may resolve into (symlinks
            followed), and a client may not name a data directory: what a server that others
            can reach sets. None (in this process): any file of the user.
        max_bytes: the most memory a configuration may need (:func:`estimate_bytes`); a
            larger one is refused before anything is allocated.
        max_reply_bytes: the largest reply a layout may produce (a server's frame limit).
    """

    def __init__(self, roots: Sequence[str | Path] | None = None, max_bytes: int | None = None,
                 max_reply_bytes: int | None = None):
        self.roots = None if roots is None else [Path(r).resolve() for r in roots]
        self.max_bytes, self.max_reply_bytes = max_bytes, max_reply_bytes
        self.config: SessionConfig | None = None
        self.estimated_bytes = 0
        self._result = None

    # ----------------------------------------------------------------- requests
    def configure(self, settings: dict) -> dict:
        """Load the day and set the session up; returns the layout the client needs.

        Everything is checked before the session changes: a refused CONFIGURE leaves the
        session as it was (configured or not)."""
        cfg = SessionConfig.from_dict(settings)
        sim_config = cfg.sim_config()
        source = cfg.source or default_source(cfg.data_dir)
        self._check_source(source, cfg.data_dir)
        plans = load_source(source, cfg.data_dir)
        scenarios = ScenarioSet.of_split(plans, cfg.split)
        pool = np.arange(len(scenarios)) if cfg.scenarios is None else np.asarray(cfg.scenarios, dtype=np.int64)
        if len(pool) == 0 or pool.min() < 0 or pool.max() >= len(scenarios):
            raise ValueError(f"scenarios must be indices into the {cfg.split!r} split (0..{len(scenarios) - 1})")
        sim = Simulator(plans, sim_config)
        n_slots = cfg.slots or self._slots_for(sim, plans)
        if n_slots > MAX_SLOTS:
            raise ValueError(f"the day needs {n_slots} slots, more than the limit of {MAX_SLOTS}")
        need = estimate_bytes(cfg, sim_config, plans.n_flights, n_slots)
        if self.max_bytes is not None and need > self.max_bytes:
            raise MemoryLimitError(
                f"this configuration needs about {need / 2**20:,.0f} MiB ({cfg.batch} scenarios of "
                f"{plans.n_flights} flights in {n_slots} slots), more than the {self.max_bytes / 2**20:,.0f} MiB "
                f"this session may use: ask for a smaller batch")
        frame = reply_bytes(cfg, sim_config, n_slots)
        if self.max_reply_bytes is not None and frame > self.max_reply_bytes:
            raise MemoryLimitError(f"a STEP reply of this layout would be {frame / 2**20:,.0f} MiB, more than the "
                                   f"{self.max_reply_bytes / 2**20:,.0f} MiB frame limit: ask for a smaller batch")
        self.config, self.sim, self.scenarios, self.pool = cfg, sim, scenarios, pool
        self.n_slots, self.estimated_bytes = n_slots, need
        self.seed(cfg.seed)
        self._result = None
        return {
            "source": plans.source,
            "flights": plans.n_flights,
            "batch": cfg.batch,
            "slots": n_slots,
            "local_features": list(LOCAL_FEATURES),
            "neighbour_features": list(NEIGHBOUR_FEATURES),
            "n_neighbours": sim_config.n_neighbours,
            "grid_shape": list(GRID_SHAPE),
            "reward_terms": list(REWARD_TERMS),
            "events": list(EVENTS),
            "sim_config": asdict(sim_config),
            "estimated_bytes": need,
            "extent_deg": [float(plans.lon_deg.min()), float(plans.lon_deg.max()),  # lon, lat box of the
                           float(plans.lat_deg.min()), float(plans.lat_deg.max())],  # day's flight plans
        }

    def seed(self, seed: int) -> None:
        """Restart the seeded order in which scenarios of the pool are drawn."""
        self._require_config()
        lo, hi = SESSION_RANGES["seed"]
        if not is_whole(seed) or not lo <= seed <= hi:
            raise ValueError(f"seed must be a whole number from {lo} to {hi}, got {seed!r}")
        self._rng = np.random.default_rng(int(seed))
        self._queue: list[int] = []

    def reset(self, which: np.ndarray | None = None) -> dict:
        """Start fresh scenarios in every row, or only in the rows where ``which`` is True."""
        self._require_config()
        cfg = self.config
        if which is not None:
            which = np.asarray(which, dtype=bool).reshape(-1)
            if which.shape != (cfg.batch,):
                raise ValueError(f"'which' must have {cfg.batch} entries, got {which.shape}")
        with self._atomic("reset"):
            if self._result is None or which is None or which.all():
                self.scenario_index = self._draw(cfg.batch)
                self.slot_map = SlotMap(cfg.batch, self.sim.n_flights, self.n_slots)
                result = self.sim.reset(self.scenarios.shifts_batch(self.scenario_index))
            else:
                rows = np.flatnonzero(which)
                if len(rows) == 0:
                    return self._pack(self._result)
                drawn = self._draw(len(rows))
                self.scenario_index[rows] = drawn
                self.slot_map.release_scenarios(rows)
                result = self.sim.reset(self.scenarios.shifts_batch(drawn), scenarios=rows)
            out = self._pack(result)
        self._result = result
        return out

    def step(self, action: np.ndarray) -> dict:
        """Apply the actions in the agents' slots ([B, S]; other slots are ignored)."""
        if self._result is None:
            raise RuntimeError("send RESET before STEP")
        action = np.asarray(action)
        if action.shape != (self.config.batch, self.n_slots):
            raise ValueError(f"action must have shape {(self.config.batch, self.n_slots)}, got {action.shape}")
        obs = self._result.observation
        agent_slots = self.slot_map.slot_of[obs.ids]
        with self._atomic("step"):
            result = self.sim.step(action[obs.scenario, agent_slots])
            tr = result.transition
            scenario, slots = tr.ids // self.sim.n_flights, self.slot_map.slot_of[tr.ids]
            out = self._pack(result, leaving=tr.ids[tr.left])
        self._result = result
        shape = (self.config.batch, self.n_slots)
        reward = np.zeros(shape, dtype=np.float32)
        terms = np.zeros((*shape, len(REWARD_TERMS)), dtype=np.float32)
        events = np.zeros((*shape, len(EVENTS)), dtype=np.float32)
        terminated = np.zeros(shape, dtype=bool)
        reward[scenario, slots] = tr.reward
        terms[scenario, slots] = tr.terms
        events[scenario, slots] = tr.events
        terminated[scenario, slots] = tr.left
        agent_done = terminated.copy()
        agent_done[scenario, slots] |= result.truncated[scenario]
        out.update(
            reward=reward, reward_terms=terms, events=events, agent_done=agent_done,
            agent_terminated=terminated, conflict_pairs=result.conflict_pairs,
        )
        return out

    def lookahead(self) -> dict:
        """Global next-step reward of each agent's three actions, others keeping speed."""
        if self._result is None:
            raise RuntimeError("send RESET before LOOKAHEAD")
        obs = self._result.observation
        value = np.zeros((self.config.batch, self.n_slots, N_ACTIONS))
        value[obs.scenario, self.slot_map.slot_of[obs.ids]] = self.sim.lookahead()
        return {"value": value}

    def describe(self) -> str:
        """Where the session is, in words (what an error reply says it left the session in)."""
        if self.config is None:
            return "not configured"
        n = self.config.batch
        what = f"{n} scenario{'s' if n > 1 else ''} of {self.config.split!r}"
        if self._result is None:
            return f"configured ({what}), not reset"
        steps = self.sim.steps
        at = f"step {int(steps[0])}" if len(set(steps.tolist())) == 1 else f"steps {int(steps.min())}-{int(steps.max())}"
        return f"unchanged: {what} at {at}"

    # ---------------------------------------------------------------- internals
    @contextmanager
    def _atomic(self, what: str):
        """Undo everything the block changed if it raises: a RESET or STEP happens whole or
        not at all, and after an error the session is exactly where it was."""
        started, draws = self._result is not None, what == "reset"  # only a reset draws scenarios
        saved = dict(vars(self))
        sim = self.sim.snapshot(every_array=draws)
        slots = self.slot_map.snapshot() if started else None
        if draws:
            index = self.scenario_index.copy() if started else None
            queue, rng = list(self._queue), self._rng.bit_generator.state
        try:
            yield
        except Exception as exc:
            self.__dict__.update(saved)
            self.sim.restore(sim)
            if started:
                self.slot_map.restore(slots)
            if draws:
                if started:
                    self.scenario_index = index
                self._queue, self._rng.bit_generator.state = queue, rng
            if isinstance(exc, SlotsExhaustedError):
                raise SlotsExhaustedError(f"{exc}; the {what} was not applied (the session is where it was)") from None
            raise

    def _check_source(self, source: str, data_dir: str | None) -> None:
        """Refuse, before opening anything, a source outside :attr:`roots` (the same message
        whether the file exists or not, so that a client learns nothing about other paths)."""
        if self.roots is None:
            return
        if data_dir is not None:
            raise PermissionError("this server reads its own data directory: a client may not name one (data_dir)")
        path = source_file(source).resolve()
        if not any(path.is_relative_to(root) for root in self.roots):
            raise PermissionError(f"source {source!r} is outside the data directories this server serves "
                                  f"(a server started with --allow-dir DIR also serves DIR)")

    def _slots_for(self, sim: Simulator, plans, chunk: int = 64) -> int:
        """:func:`slots_needed` over every scenario of every split of the day, a few
        scenarios at a time (bounded memory): the slot count depends on the day and the
        simulator settings only, so a policy built for train's layout also fits validation
        and test (a ``MultiAgentMLP`` has one input per slot)."""
        r, cfg = sim.routes, sim.config
        return max(
            slots_needed(r.sched_first_s, r.sched_last_s, r.mean_speed_mps,
                         scenarios.shifts_batch(np.arange(i, min(i + chunk, len(scenarios)))),
                         cfg.step_s, cfg.max_speed_offset_mps)
            for scenarios in (ScenarioSet.of_split(plans, split) for split in SPLITS)
            for i in range(0, len(scenarios), chunk)
        )

    def _require_config(self) -> None:
        if self.config is None:
            raise RuntimeError("send CONFIGURE first")

    def _draw(self, n: int) -> np.ndarray:
        """The next ``n`` scenario indices: the pool in seeded random order, over and over."""
        while len(self._queue) < n:
            self._queue.extend(self._rng.permutation(self.pool).tolist())
        drawn, self._queue = self._queue[:n], self._queue[n:]
        return np.asarray(drawn, dtype=np.int64)

    def _pack(self, result, leaving: np.ndarray | None = None) -> dict:
        """The observation of the whole batch in padded slots, plus the root flags.

        The agents' features are joined into rows first ([A, L+N·K+G], A airborne) and
        scattered into the slots once: one buffer, where three (local, neighbours, grids)
        and their concatenation by the environment cost ~15 µs more a step at batch 1."""
        obs = result.observation
        slots = self.slot_map.place(obs.ids, leaving)
        shape = (self.config.batch, self.n_slots)
        n = len(obs.ids)
        rows = np.concatenate([obs.local, obs.neighbours.reshape(n, math.prod(obs.neighbours.shape[1:])),
                               obs.grids.reshape(n, math.prod(obs.grids.shape[1:]))], axis=1)
        observation = np.zeros((*shape, rows.shape[1]), dtype=np.float32)
        mask = np.zeros(shape, dtype=bool)
        flight = np.full(shape, -1, dtype=np.int64)
        where = (obs.scenario, slots)
        observation[where] = rows
        mask[where] = True
        flight[where] = obs.flight
        extra = {}
        if self.config.lookahead:
            extra["lookahead"] = np.zeros((*shape, N_ACTIONS))
            extra["lookahead"][where] = self.sim.lookahead()
        if self.config.plan_horizon > 0:
            extra["plan"] = np.full(shape, KEEP, dtype=np.int64)
            extra["plan"][where] = plan(self.sim, self.config.plan_horizon, coordinate=self.config.plan_coordinated,
                                         base=ACTIONS.index(self.config.plan_base))
        return extra | {
            "observation": observation, "mask": mask, "flight": flight,
            "scenario": self.scenario_index.copy(), "time_s": result.time_s,
            "done": result.done | result.truncated, "terminated": result.done, "truncated": result.truncated,
            "waiting": result.waiting, "active": result.active, "left": result.left,
        }

"""A simulator session: the fixed-size view of a simulator that learning code steps.

The session loads a day, draws scenarios of a split in a seeded order, steps a batch of them
and lays the aircraft out in padded slots (:class:`~torchrl_atc.sim.slots.SlotMap`). Every
request takes and returns plain numpy arrays and JSON-able dicts, so a server only adds
(de)serialisation around it (:mod:`torchrl_atc.bridge`), and an environment in this process
and one across the NNG bridge give identical results.

Array names and shapes (B scenarios, S slots, N neighbours, float32 unless said; feature
orders as in :mod:`torchrl_atc.keys`):

    reset/step:  local [B,S,len(LOCAL_FEATURES)], neighbours [B,S,N,len(NEIGHBOUR_FEATURES)],
                 grids [B,S,*GRID_SHAPE], mask [B,S] bool, flight [B,S] int64 (-1 in empty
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

from dataclasses import asdict, dataclass, field, fields, replace

import numpy as np

from torchrl_atc.data import ScenarioSet, default_source, load_source
from torchrl_atc.keys import EVENTS, GRID_SHAPE, KEEP, LOCAL_FEATURES, N_ACTIONS, NEIGHBOUR_FEATURES, REWARD_TERMS
from torchrl_atc.sim.config import SimConfig
from torchrl_atc.sim.planning import plan
from torchrl_atc.sim.simulator import Simulator
from torchrl_atc.sim.slots import SlotMap, slots_needed


@dataclass(frozen=True)
class SessionConfig:
    """What a client asks a session for (all JSON-able). Paths are the session's side's:
    a server resolves the data directory and the default source on its own machine."""

    source: str | None = None  # default: elsa when its file is in the data dir, else so6:italy
    data_dir: str | None = None  # default: the session side's $TORCHRL_ATC_DATA or user cache
    split: str = "train"
    scenarios: list[int] | None = None  # indices into the split; default all of it
    batch: int = 1  # scenarios stepped at once
    reward: str | dict = "medium"  # a REWARD_PRESETS name, or RewardWeights fields
    seed: int = 0  # order in which scenarios are drawn
    slots: int | None = None  # default: enough for every scenario of the pool
    options: dict = field(default_factory=dict)  # SimConfig fields to override
    lookahead: bool = False  # every reset/step reply also carries the look-ahead
    plan_horizon: int = 0  # > 0: every reset/step reply also carries the planner's actions (sim.planning)
    plan_coordinated: bool = True  # the planner coordinates the agents that may meet

    @classmethod
    def from_dict(cls, values: dict) -> "SessionConfig":
        known = {f.name for f in fields(cls)}
        unknown = set(values) - known
        if unknown:
            raise ValueError(f"unknown session settings {sorted(unknown)}; known: {sorted(known)}")
        return cls(**values)


class Session:
    """A simulator session (no global state: a process may hold many)."""

    def __init__(self):
        self.config: SessionConfig | None = None
        self._result = None

    # ----------------------------------------------------------------- requests
    def configure(self, settings: dict) -> dict:
        """Load the day and set the session up; returns the layout the client needs."""
        cfg = SessionConfig.from_dict(settings)
        if cfg.batch < 1:
            raise ValueError(f"batch must be at least 1, got {cfg.batch}")
        if cfg.slots is not None and (not isinstance(cfg.slots, int) or cfg.slots < 1):
            raise ValueError(f"slots must be a whole number of at least 1 (or null for enough), got {cfg.slots!r}")
        sim_fields = {f.name for f in fields(SimConfig)} - {"reward"}
        bad = set(cfg.options) - sim_fields
        if bad:
            raise ValueError(f"unknown simulator options {sorted(bad)}; known: {sorted(sim_fields)}")
        sim_config = replace(SimConfig(), **cfg.options).with_reward(cfg.reward)
        plans = load_source(cfg.source or default_source(cfg.data_dir), cfg.data_dir)
        scenarios = ScenarioSet.of_split(plans, cfg.split)
        pool = np.arange(len(scenarios)) if cfg.scenarios is None else np.asarray(cfg.scenarios, dtype=np.int64)
        if len(pool) == 0 or pool.min() < 0 or pool.max() >= len(scenarios):
            raise ValueError(f"scenarios must be indices into the {cfg.split!r} split (0..{len(scenarios) - 1})")
        sim = Simulator(plans, sim_config)
        routes = sim.routes
        n_slots = cfg.slots or slots_needed(
            routes.sched_first_s, routes.sched_last_s, routes.mean_speed_mps,
            scenarios.shifts_batch(pool), sim_config.step_s, sim_config.max_speed_offset_mps,
        )
        self.config, self.sim, self.scenarios, self.pool = cfg, sim, scenarios, pool
        self.n_slots = n_slots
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
        }

    def seed(self, seed: int) -> None:
        """Restart the seeded order in which scenarios of the pool are drawn."""
        self._require_config()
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
        if self._result is None or which is None or which.all():
            rows = np.arange(cfg.batch)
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
        self._result = result
        return self._pack(result)

    def step(self, action: np.ndarray) -> dict:
        """Apply the actions in the agents' slots ([B, S]; other slots are ignored)."""
        if self._result is None:
            raise RuntimeError("send RESET before STEP")
        action = np.asarray(action)
        if action.shape != (self.config.batch, self.n_slots):
            raise ValueError(f"action must have shape {(self.config.batch, self.n_slots)}, got {action.shape}")
        obs = self._result.observation
        agent_slots = self.slot_map.slot_of[obs.ids]
        result = self.sim.step(action[obs.scenario, agent_slots])
        tr = result.transition
        scenario, slots = tr.ids // self.sim.n_flights, self.slot_map.slot_of[tr.ids]
        out = self._pack(result, leaving=tr.ids[tr.left])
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
        self._result = result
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

    # ---------------------------------------------------------------- internals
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
        """The observation of the whole batch in padded slots, plus the root flags."""
        obs = result.observation
        slots = self.slot_map.place(obs.ids, leaving)
        shape = (self.config.batch, self.n_slots)
        local = np.zeros((*shape, *obs.local.shape[1:]), dtype=np.float32)
        neighbours = np.zeros((*shape, *obs.neighbours.shape[1:]), dtype=np.float32)
        grids = np.zeros((*shape, *obs.grids.shape[1:]), dtype=np.float32)
        mask = np.zeros(shape, dtype=bool)
        flight = np.full(shape, -1, dtype=np.int64)
        where = (obs.scenario, slots)
        local[where], neighbours[where], grids[where] = obs.local, obs.neighbours, obs.grids
        mask[where] = True
        flight[where] = obs.flight
        extra = {}
        if self.config.lookahead:
            extra["lookahead"] = np.zeros((*shape, N_ACTIONS))
            extra["lookahead"][where] = self.sim.lookahead()
        if self.config.plan_horizon > 0:
            extra["plan"] = np.full(shape, KEEP, dtype=np.int64)
            extra["plan"][where] = plan(self.sim, self.config.plan_horizon, coordinate=self.config.plan_coordinated)
        return extra | {
            "local": local, "neighbours": neighbours, "grids": grids, "mask": mask, "flight": flight,
            "scenario": self.scenario_index.copy(), "time_s": result.time_s,
            "done": result.done | result.truncated, "terminated": result.done, "truncated": result.truncated,
            "waiting": result.waiting, "active": result.active, "left": result.left,
        }

"""``ATCEnv``: the air traffic simulator as a multi-agent TorchRL environment.

Layout, by TorchRL's multi-agent conventions (the VMAS / PettingZoo wrappers'): one group,
``"aircraft"``, of ``n_agents`` slots (``group_map``). B = ``num_scenarios``, S = slots,
N observed neighbours; names and orders in :mod:`torchrl_atc.keys`::

    ("aircraft", "observation")  [B, S, L+N·K+18] local, neighbours and grids, flattened in
                                                 that order: what a deep policy reads (in
                                                 a step's or reset's output on the CPU, the
                                                 three below view its memory)
    ("aircraft", "local")        [B, S, L]       own state (keys.LOCAL_FEATURES), SI units
    ("aircraft", "neighbours")   [B, S, N, K]    N nearest (keys.NEIGHBOUR_FEATURES)
    ("aircraft", "grids")        [B, S, 2, 3, 3] aircraft counts, coarse and fine geohash grids
    ("aircraft", "mask")         [B, S]          True where a slot holds an airborne aircraft
    ("aircraft", "flight")       [B, S]          the slot's flight index in the day, -1 if empty
    ("aircraft", "info", "reward_terms") [B, S, 4] the reward's terms, weighted (keys.REWARD_TERMS)
    ("aircraft", "info", "events")       [B, S, 4] what they weigh, unweighted (keys.EVENTS):
                                                 lost separation, congested, km late, (v − v0)²
    ("aircraft", "action")       [B, S]          0 slow down, 1 keep, 2 speed up (keys.ACTIONS)
    ("aircraft", "reward")       [B, S, 1]       the slot's aircraft's reward for the step
    ("aircraft", "done"/"terminated"/"truncated") [B, S, 1]  the aircraft left / the horizon
                                                 cap ended its scenario while it flew
    "done"/"terminated"/"truncated"   [B, 1]     the scenario's day is over / capped
    "scenario" [B], "time_s" [B, 1]              which scenario of the split, its clock

**Slots.** A slot keeps its aircraft from entry to exit and never carries two aircraft in one
transition; padded slots hold zeros. The slot count depends on the day and the simulator
settings only, not on the split or the scenarios asked for: a ``MultiAgentMLP`` built on
train fits validation and test. Per-slot sums over an episode mix the slot's successive
aircraft: :class:`~torchrl_atc.envs.transforms.AircraftReturn` is the per-aircraft return.

**Horizon.** An episode is one day, from the first entry to the last exit: about 340 steps
of 240 s on the ELSA day. ``max_steps`` caps it (default 360 steps, 24 h at 240 s); a capped
scenario is ``truncated``, and so is every aircraft then in the air. A recipe that collects
100 steps per batch sees no episode end unless it passes ``max_steps=100``.

Finished scenarios are reset one by one (TorchRL's partial reset), each drawing the next
scenario of the split in a seeded order.

Backends: ``"spawn"`` starts a private simulator server process (ipc) and talks to it over
NNG; ``"connect"`` talks to a running ``torchrl-atc sim serve`` at ``url``; ``"inproc"``
runs the session in this process (for debugging and to measure the bridge). All three give
the same observations, rewards and seeds.
"""

from __future__ import annotations

from dataclasses import asdict
from pathlib import Path

import numpy as np
import torch
from tensordict import TensorDict, TensorDictBase
from torchrl.data import Bounded, Categorical, Composite, Unbounded
from torchrl.envs import EnvBase

from torchrl_atc.keys import GROUP, N_ACTIONS
from torchrl_atc.sim.session import SessionConfig

BACKENDS = ("spawn", "connect", "inproc")
ROOT_KEYS = ("done", "terminated", "truncated", "scenario", "time_s", "next")
"""Keys at the root of the env's TensorDicts, which a group may not be named."""
FOCUS_DEG = 4.0
"""The width and height of the map around one aircraft (``render(agent_index_focus=...)``), in degrees."""
_CPU = torch.device("cpu")


def open_session(backend: str, url: str | None, timeout_s: float):
    """A simulator session: in this process, or a client of a (spawned) server."""
    if backend == "inproc":
        from torchrl_atc.sim.session import Session

        return Session()
    if backend == "spawn":
        from torchrl_atc.bridge.client import spawn

        return spawn(url, timeout_s=timeout_s)
    if backend == "connect":
        if url is None:
            raise ValueError("backend='connect' needs the server's url=")
        from torchrl_atc.bridge.client import SimClient

        return SimClient(url, timeout_s=timeout_s)
    raise ValueError(f"unknown backend {backend!r}; choose from {BACKENDS}")


class ATCEnv(EnvBase):
    """En-route air traffic control on a real day, B scenarios at once.

    Args:
        source: ``elsa``, ``so6``, ``so6:REGION`` or a file (default: ELSA when its file is
            in the simulator side's data directory, else ``so6:italy``).
        split: scenario split to draw from (``train``, ``validation``, ``test``).
        scenarios: indices into the split to draw from (default: all of it).
        num_scenarios: B, scenarios stepped at once.
        reward: reward preset (``high``, ``medium``, ``low``, ``conflict_only``), or a dict
            of :class:`~torchrl_atc.sim.RewardWeights` fields, e.g. ``{"fuel_per_mps2": -0.04}``.
        backend: ``spawn`` (default), ``connect`` or ``inproc``.
        url: server address for ``connect``; for ``spawn``, where the child listens.
        seed: seed of the order in which scenarios are drawn.
        slots: slots per scenario (default: enough for every scenario of every split of
            the day, the same for train, validation and test).
        max_steps: the horizon cap in steps (default: the simulator's, 360); a shortcut for
            ``sim_options={"max_steps": ...}``.
        sim_options: :class:`~torchrl_atc.sim.SimConfig` fields to override.
        lookahead: also observe ("aircraft", "lookahead") [B, S, 3], each slot's global
            next-step reward for its three actions with the others keeping their speed
            (what local search needs; the simulator sends it with every observation).
        plan_horizon: > 0: also observe ("aircraft", "plan") [B, S], the receding-horizon
            planner's action for each slot, looking this many steps ahead
            (:mod:`torchrl_atc.sim.planning`; a reference that reads the simulator's future).
        plan_coordinated: whether that planner lets only one of two aircraft that may meet
            deviate.
        plan_base: the action (a :data:`~torchrl_atc.keys.ACTIONS` name) of the plan the
            planner weighs its deviations against, and that it expects of the others.
        timeout_s: the longest one request to the simulator may take.
        data_dir: the data directory on the simulator's side (default: there,
            ``$TORCHRL_ATC_DATA`` or the user cache).
        continuous_actions: False (default): ("aircraft", "action") [B, S] is one of the paper's
            three actions, an integer. True: [B, S, 1], a float in [−1, 1], the speed change in
            speed steps δ (−1, 0, +1 fly as slow down, keep, speed up), as VMAS's flag of the
            same name: what TorchRL's TanhNormal actors output (``SimConfig.continuous_actions``).
        group: the name of the agents' group in ``group_map`` and in every key (default
            ``keys.GROUP``, "aircraft", which this package's policies and transforms read;
            ``"agents"`` for TorchRL's multi-agent recipes, which name VMAS's group so).
    """

    def __init__(
        self,
        source: str | None = None,
        *,
        split: str = "train",
        scenarios: list[int] | None = None,
        num_scenarios: int = 1,
        reward: str | dict = "medium",
        backend: str = "spawn",
        url: str | None = None,
        seed: int = 0,
        slots: int | None = None,
        max_steps: int | None = None,
        sim_options: dict | None = None,
        lookahead: bool = False,
        plan_horizon: int = 0,
        plan_coordinated: bool = True,
        plan_base: str = "keep",
        timeout_s: float = 60.0,
        data_dir: str | Path | None = None,
        device: str | torch.device = "cpu",
        continuous_actions: bool = False,
        group: str = GROUP,
    ):
        super().__init__(batch_size=torch.Size([num_scenarios]), device=device)
        if not isinstance(group, str) or not group.isidentifier() or group in ROOT_KEYS:
            raise ValueError(f"group must be a name (an identifier, not one of {', '.join(ROOT_KEYS)}), got {group!r}")
        self.group = group
        self.session_config = SessionConfig(
            source=source,
            data_dir=None if data_dir is None else str(data_dir),
            split=split,
            scenarios=None if scenarios is None else [int(i) for i in scenarios],
            batch=int(num_scenarios),
            reward=reward,
            seed=int(seed),
            slots=slots,
            options=dict(sim_options or {}) | ({} if max_steps is None else {"max_steps": max_steps})
            | ({"continuous_actions": True} if continuous_actions else {}),
            lookahead=bool(lookahead),
            plan_horizon=int(plan_horizon),
            plan_coordinated=bool(plan_coordinated),
            plan_base=plan_base,
        )
        self.backend = backend
        self.with_lookahead = lookahead
        self._session = open_session(backend, url, timeout_s)
        try:
            self.layout = self._session.configure(asdict(self.session_config))
        except Exception:
            self._close_session()
            raise
        self.n_slots = self.n_agents = self.layout["slots"]
        self.group_map = {group: [f"{group}_{i}" for i in range(self.n_agents)]}
        self.max_steps = self.layout["sim_config"]["max_steps"]
        self.continuous_actions = bool(self.layout["sim_config"].get("continuous_actions", False))
        self._reply: tuple[dict, bool] | None = None  # the last reset's or step's reply, and which it was
        self._make_specs()

    # ------------------------------------------------------------------ specs
    def _make_specs(self) -> None:
        b, s = self.batch_size[0], self.n_slots
        layout = self.layout
        n_nb = layout["n_neighbours"]
        n_local, n_nb_feat = len(layout["local_features"]), len(layout["neighbour_features"])
        flag = dict(n=2, dtype=torch.bool, device=self.device)
        n_grid = int(np.prod(layout["grid_shape"]))
        # where an observation row holds the neighbours (local before, grids after), for _to_tensordict
        self._neighbours_at, self._neighbours_shape = slice(n_local, n_local + n_nb * n_nb_feat), (n_nb, n_nb_feat)
        group = Composite(
            observation=Unbounded((b, s, n_local + n_nb * n_nb_feat + n_grid), device=self.device),
            local=Unbounded((b, s, n_local), device=self.device),
            neighbours=Unbounded((b, s, n_nb, n_nb_feat), device=self.device),
            grids=Unbounded((b, s, *layout["grid_shape"]), device=self.device),
            mask=Categorical(shape=(b, s), **flag),
            flight=Unbounded((b, s), dtype=torch.int64, device=self.device),
            info=Composite(
                reward_terms=Unbounded((b, s, len(layout["reward_terms"])), device=self.device),
                events=Unbounded((b, s, len(layout["events"])), device=self.device),
                shape=(b, s),
                device=self.device,
            ),
            shape=(b, s),
            device=self.device,
        )
        if self.with_lookahead:
            group["lookahead"] = Unbounded((b, s, N_ACTIONS), dtype=torch.float64, device=self.device)
        if self.session_config.plan_horizon > 0:
            group["plan"] = Categorical(N_ACTIONS, shape=(b, s), device=self.device)
        self.observation_spec = Composite(
            {self.group: group},
            scenario=Unbounded((b,), dtype=torch.int64, device=self.device),
            time_s=Unbounded((b, 1), dtype=torch.float64, device=self.device),
            shape=(b,),
            device=self.device,
        )
        if self.continuous_actions:
            action = Bounded(-1.0, 1.0, shape=(b, s, 1), dtype=torch.float32, device=self.device)
        else:
            action = Categorical(N_ACTIONS, shape=(b, s), device=self.device)
        self.action_spec = Composite({self.group: Composite(action=action, shape=(b, s))}, shape=(b,))
        self.reward_spec = Composite(
            {self.group: Composite(reward=Unbounded((b, s, 1), device=self.device), shape=(b, s))},
            shape=(b,),
        )
        self.done_spec = Composite(
            {
                "done": Categorical(shape=(b, 1), **flag),
                "terminated": Categorical(shape=(b, 1), **flag),
                "truncated": Categorical(shape=(b, 1), **flag),
                self.group: Composite(
                    done=Categorical(shape=(b, s, 1), **flag),
                    terminated=Categorical(shape=(b, s, 1), **flag),
                    truncated=Categorical(shape=(b, s, 1), **flag),
                    shape=(b, s),
                ),
            },
            shape=(b,),
        )

    # --------------------------------------------------------------- episodes
    def _reset(self, tensordict: TensorDictBase | None = None, **kwargs) -> TensorDictBase:
        which = None
        if tensordict is not None and "_reset" in tensordict.keys():
            which = tensordict.get("_reset").reshape(-1).cpu().numpy()
        elif tensordict is not None and self._reply is not None:
            # only aircraft-level "_reset" signals (aircraft that left): nothing to restart
            # (a copy: the last step's output views the same reply, and a user may edit either)
            return self._to_tensordict(*self._reply).exclude((self.group, "reward")).clone().update(self._no_agent_done())
        out = self._session.reset(which)
        self._reply = out, False
        return self._to_tensordict(out, step=False)

    def _step(self, tensordict: TensorDictBase) -> TensorDictBase:
        action = tensordict.get((self.group, "action")).cpu().numpy()
        if self.continuous_actions:
            action = action.reshape(action.shape[:2]).astype(np.float32)
        else:
            action = action.astype(np.int8)
        out = self._session.step(action)
        self._reply = out, True  # kept as numpy: an output TensorDict is only rebuilt when asked for
        return self._to_tensordict(out, step=True)

    def _set_seed(self, seed: int | None) -> None:
        if seed is not None:
            self._session.seed(int(seed))

    def render(self, mode: str = "rgb_array", scenario: int | None = None, size_px: tuple[int, int] = (800, 600), *,
               env_index: int | None = None, agent_index_focus: int | None = None):
        """The traffic of one scenario, as last observed, on a map of the day's airspace
        (coastlines and borders; :func:`torchrl_atc.maps.traffic_rgb_array`): a [H, W, 3]
        uint8 array. Aircraft that lost separation in the last step are red.

        ``env_index`` and ``agent_index_focus`` are VMAS's names, which TorchRL's recipes pass:
        ``env_index`` is ``scenario`` (default 0); ``agent_index_focus``, a slot, centres the map
        on that slot's aircraft, :data:`FOCUS_DEG` wide (None: the whole airspace)."""
        if mode != "rgb_array":
            raise ValueError(f"ATCEnv renders mode='rgb_array' only (no screen), got {mode!r}")
        if scenario is not None and env_index is not None and scenario != env_index:
            raise ValueError(f"scenario={scenario} and env_index={env_index} name two scenarios: give one")
        scenario = scenario if scenario is not None else env_index or 0
        if self._reply is None:
            raise RuntimeError("reset the environment before rendering it")
        from torchrl_atc.maps import clock, traffic_rgb_array

        last = self._to_tensordict(*self._reply)
        group = last[self.group][scenario]
        extent = self.layout["extent_deg"]
        if agent_index_focus is not None:
            if not 0 <= agent_index_focus < self.n_slots or not bool(group["mask"][agent_index_focus]):
                raise ValueError(f"agent_index_focus={agent_index_focus}: slot holds no airborne aircraft in scenario "
                                 f"{scenario} (slots 0..{self.n_slots - 1}; see ({self.group!r}, 'mask'))")
            own = group["local"][agent_index_focus].double()
            lat, lon = (float(torch.rad2deg(own[self.layout["local_features"].index(n)])) for n in ("lat_rad", "lon_rad"))
            extent = (lon - FOCUS_DEG / 2, lon + FOCUS_DEG / 2, lat - FOCUS_DEG / 2, lat + FOCUS_DEG / 2)
        mask, local = group["mask"], group["local"][group["mask"]].double()
        column = {name: i for i, name in enumerate(self.layout["local_features"])}
        heading = torch.atan2(local[:, column["heading_sin"]], local[:, column["heading_cos"]])
        conflict = group["info", "events"][mask][:, self.layout["events"].index("conflict")] > 0
        title = (f"{self.layout['source']} · {self.session_config.split} scenario {int(last['scenario'][scenario])}"
                 f" · {clock(last['time_s'][scenario])} UTC · {int(mask.sum())} aircraft")
        return traffic_rgb_array(torch.rad2deg(local[:, column["lat_rad"]]).numpy(),
                                 torch.rad2deg(local[:, column["lon_rad"]]).numpy(), conflict.numpy(),
                                 heading_deg=torch.rad2deg(heading).numpy(), title=title,
                                 extent=extent, size_px=size_px)

    def lookahead(self) -> torch.Tensor:
        """[B, S, N_ACTIONS] each slot's global next-step reward for each of its actions."""
        return torch.as_tensor(self._session.lookahead()["value"], device=self.device)

    # -------------------------------------------------------------- internals
    def _to_tensordict(self, out: dict, step: bool) -> TensorDictBase:
        """The session's reply as the environment's output TensorDict, in one pass.

        Every array is shaped in numpy (views, no copies) and wrapped by ``torch.from_numpy``:
        ``local``, ``neighbours`` and ``grids`` are views of ``observation``'s memory (the
        session sends the flat rows only), so an in-place change of one shows in the other;
        the TensorDicts are built with ``TensorDict._new_unsafe``, without tensordict's
        per-entry validation (what TorchRL's own gym and brax wrappers do). The layout is
        fixed by the specs, and tests/test_env.py checks what that validation would: every
        entry's leading dims and device, and the specs. On another device than the CPU the whole TensorDict moves at once."""
        b, s = self.batch_size[0], self.n_slots
        t = torch.from_numpy
        column = (b, s, 1)
        flat, nb = out["observation"], self._neighbours_at  # local, neighbours, grids: views of it
        if step:
            done, terminated = out["agent_done"].reshape(column), out["agent_terminated"].reshape(column)
            truncated, terms, events = done & ~terminated, out["reward_terms"], out["events"]
        else:
            done, terminated, truncated = (np.zeros(column, dtype=bool) for _ in range(3))  # three tensors, as a step's
            terms = np.zeros((b, s, len(self.layout["reward_terms"])), dtype=np.float32)
            events = np.zeros((b, s, len(self.layout["events"])), dtype=np.float32)
        group = {
            "observation": t(flat),
            "local": t(flat[..., :nb.start]),
            "neighbours": t(flat[..., nb].reshape(b, s, *self._neighbours_shape)),
            "grids": t(flat[..., nb.stop:].reshape(b, s, *self.layout["grid_shape"])),
            "mask": t(out["mask"]),
            "flight": t(out["flight"]),
            "info": TensorDict._new_unsafe({"reward_terms": t(terms), "events": t(events)},
                                           batch_size=torch.Size((b, s)), device=_CPU),
            "done": t(done),
            "terminated": t(terminated),
            "truncated": t(truncated),
        }
        if step:
            group["reward"] = t(out["reward"].reshape(column))
        if self.with_lookahead:
            group["lookahead"] = t(out["lookahead"])
        if self.session_config.plan_horizon > 0:
            group["plan"] = t(out["plan"])
        td = TensorDict._new_unsafe(
            {
                self.group: TensorDict._new_unsafe(group, batch_size=torch.Size((b, s)), device=_CPU),
                "scenario": t(out["scenario"]),
                "time_s": t(out["time_s"].reshape(b, 1)),
                "done": t(out["done"].reshape(b, 1)),
                "terminated": t(out["terminated"].reshape(b, 1)),
                "truncated": t(out["truncated"].reshape(b, 1)),
            },
            batch_size=self.batch_size,
            device=_CPU,
        )
        return td if self.device == _CPU else td.to(self.device, non_blocking=True)

    @classmethod
    def _complete_done(cls, done_spec: Composite, data: TensorDictBase) -> TensorDictBase:
        """Nothing to complete: every output of this environment (a step's, a reset's, an
        aircraft-only reset's) carries all six done entries at their specs' shapes.

        TorchRL calls this after every ``_step`` and ``_reset`` (``EnvBase.step`` and
        ``reset``, ``TransformedEnv`` on its base) to add missing done keys and reshape the
        present ones; walking the nested done spec to find nothing missing cost 57 µs a
        step, a tenth of what the environment adds to its simulator at batch 1.
        tests/test_env.py checks that TorchRL's own completion leaves every kind of output
        unchanged."""
        return data

    def _no_agent_done(self) -> TensorDict:
        b, s = self.batch_size[0], self.n_slots
        zeros = torch.zeros(b, s, 1, dtype=torch.bool, device=self.device)
        return TensorDict({self.group: {"done": zeros, "terminated": zeros.clone(), "truncated": zeros.clone()}},
                          batch_size=(b,))

    def __reduce__(self):
        raise TypeError(
            "an ATCEnv holds a live simulator session and is never pickled; give worker "
            "processes a function that creates one, e.g. functools.partial(ATCEnv, 'elsa', backend='spawn')"
        )

    def _close_session(self) -> None:
        session, self._session = getattr(self, "_session", None), None
        if session is not None and hasattr(session, "close"):
            session.close()

    def close(self, *, raise_if_closed: bool = True) -> None:
        self._close_session()
        super().close(raise_if_closed=raise_if_closed)

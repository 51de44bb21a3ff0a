"""A receding-horizon planner: an estimate of what speed control can achieve when it looks
further than the next step (numpy only).

At each decision instant every agent weighs a few speed plans over the next ``horizon``
steps (:func:`plans`: each action at every step, or once and then the base action) against
the base plan, the base action at every step, the others following the base too, by flying
them on copies of the simulator
(:meth:`~torchrl_atc.sim.simulator.Simulator.fork`): exact kinematics, conflicts and rewards,
entering aircraft included. The base is "keep" (the scheduled speeds) unless asked otherwise:
with base "speed up" the planner improves on the constant policy that the learned ones mostly
follow in low fuel. A plan's value is the agent's own reward over the horizon plus the
conflict terms of the aircraft it may meet. Agents that may meet, or meet
the same aircraft, are given different copies (a distance-2 colouring of who may meet whom),
so one copy evaluates many agents at once without their deviations mixing. Each agent then
takes the first action of its best plan, unless a neighbour with a larger gain deviates too
(only one of two aircraft that may meet changes its plan in a step). Every step re-plans.

It is a reference, not a learner: it reads the simulator's future, which no policy sees.
Congestion is counted for the agent itself only.
"""

from __future__ import annotations

import numpy as np
from scipy import sparse

from torchrl_atc.geodesy import EARTH_RADIUS_M
from torchrl_atc.keys import ACTIONS, EVENTS, KEEP, N_ACTIONS
from torchrl_atc.sim.proximity import ScenarioTree
from torchrl_atc.sim.simulator import Simulator

HORIZON = 5
"""Choice: the planner looks 5 steps (20 min) ahead: far enough to resolve the conflicts a
few speed steps can still move apart, near enough that "the others follow the base" (keep
their speed, by default) stays a fair guess."""


def plans(base: int = KEEP) -> tuple[tuple[str, ...], np.ndarray, np.ndarray]:
    """(names, first actions, later actions) of the speed plans weighed against ``base`` (an
    action): each action at every step, and each other action once, then ``base``; ordered
    by (first, later) action, from slowing down to speeding up. With base "keep": slow down at
    every step, once, keep, speed up once, at every step."""
    pairs = sorted({(a, a) for a in range(N_ACTIONS)} | {(a, base) for a in range(N_ACTIONS)})
    names = tuple(f"{ACTIONS[a]}_" + ("each_step" if a == b else "once") for a, b in pairs)
    first, later = np.array(pairs).T
    return names, first, later


PLANS = plans()[0]
"""The speed plans every agent weighs with the default base, "keep"."""
_CONFLICT = EVENTS.index("conflict")


def _may_meet(sim: Simulator, horizon_s: float, margin_m: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(agent ids, pairs i < j of agent indices) that may lose separation within
    ``horizon_s``: their straight relative motion passes within R_s + ``margin_m``, at
    levels less than the vertical minimum plus 1000 m apart."""
    cfg = sim.config
    ids, kin = sim.kinematics()
    reach = 2.0 * (float(kin.speed_mps.max(initial=0.0)) * horizon_s) + cfg.separation_m + margin_m
    i, j = ScenarioTree(kin.unit, sim.scenario_of[ids]).pairs(reach)
    rel_pos = (kin.unit[j] - kin.unit[i]) * EARTH_RADIUS_M
    rel_vel = kin.velocity_mps[j] - kin.velocity_mps[i]
    t = np.clip(-np.einsum("pd,pd->p", rel_pos, rel_vel) / np.maximum(np.einsum("pd,pd->p", rel_vel, rel_vel), 1e-9),
                0.0, horizon_s)
    miss = np.linalg.norm(rel_pos + rel_vel * t[:, None], axis=1)
    level = np.abs(kin.altitude_m[j] - kin.altitude_m[i]) < cfg.vertical_separation_m + 1000.0
    keep = (miss < cfg.separation_m + margin_m) & level
    return ids, i[keep], j[keep]


def _colour(n: int, i: np.ndarray, j: np.ndarray, rng: np.random.Generator) -> np.ndarray:
    """[n] colours such that no two nodes within two hops of each other share one (rounds of
    Luby's independent sets with random priorities, vectorised over nodes)."""
    adjacency = sparse.coo_matrix((np.ones(2 * len(i)), (np.concatenate((i, j)), np.concatenate((j, i)))), shape=(n, n))
    adjacency = adjacency.tocsr()
    two_hops = ((adjacency + adjacency @ adjacency) > 0).tocsr()
    two_hops.setdiag(False)
    two_hops.eliminate_zeros()
    priority = rng.permutation(n) + 1.0
    colour = np.full(n, -1)
    c = 0
    while (colour < 0).any():
        open_ = colour < 0
        weight = two_hops.multiply(sparse.csr_matrix((priority * open_)[None, :])).tocsr()
        rival = np.asarray(weight.max(axis=1).todense()).ravel()
        winners = open_ & (priority > rival)
        colour[winners] = c
        c += 1
    return colour


def plan(sim: Simulator, horizon: int = HORIZON, seed: int = 0, coordinate: bool = True,
         base: int = KEEP) -> np.ndarray:
    """[A] the planner's action for each current agent (aligned with the last observation's
    ids), from ``horizon`` steps of look-ahead. ``coordinate``: of two agents that may meet,
    only the one with the larger gain deviates; without, each takes its own best plan (as
    good on the ELSA day, and what a policy that sees only its own state can learn).
    ``base``: the action of the plan that deviations are weighed against, and of the others."""
    if base not in range(N_ACTIONS):
        raise ValueError(f"base must be an action ({', '.join(f'{i}: {a}' for i, a in enumerate(ACTIONS))}), got {base!r}")
    cfg = sim.config
    n_f = sim.n_flights
    agents = sim.active_ids
    if len(agents) == 0:
        return np.zeros(0, dtype=np.int64)
    horizon = int(min(horizon, cfg.max_steps - sim.steps.max()))
    if horizon < 1:
        return np.full(len(agents), base)
    _, first, later = plans(base)
    reference = int(np.flatnonzero((first == base) & (later == base))[0])  # the base at every step
    # how far two agents' tracks can move apart within the horizon: one deviating from the base by
    # up to one speed step a step, and each moving from its present speed under a base other than keep
    ramp = cfg.speed_step_mps * cfg.step_s * horizon * (horizon + 1) / 2  # a ramp's along-track reach
    spread = ramp * (1 + (base != KEEP))
    ids, i, j = _may_meet(sim, horizon * cfg.step_s, spread + cfg.separation_m)
    assert np.array_equal(ids, agents)
    rng = np.random.default_rng(seed)
    colour = _colour(len(agents), i, j, rng)
    scenario = sim.scenario_of[agents]

    # copies: per scenario one where everyone follows the base, and per colour and other plan one
    # where the agents of that colour follow the plan
    n_colours = int(colour.max()) + 1
    deviating = [p for p in range(len(first)) if p != reference]
    present = np.zeros((sim.n_scenarios, n_colours), dtype=bool)
    present[scenario, colour] = True
    s_idx, c_idx = np.nonzero(present)
    rows = np.concatenate((np.arange(sim.n_scenarios), np.repeat(s_idx, len(deviating))))
    copy_colour = np.concatenate((np.full(sim.n_scenarios, -1), np.repeat(c_idx, len(deviating))))
    copy_plan = np.concatenate((np.full(sim.n_scenarios, reference), np.tile(deviating, len(s_idx))))
    copy_of = np.full((sim.n_scenarios, n_colours, len(first)), -1)
    copy_of[:, :, reference] = np.arange(sim.n_scenarios)[:, None]
    copy_of[rows[sim.n_scenarios:], copy_colour[sim.n_scenarios:], copy_plan[sim.n_scenarios:]] = \
        np.arange(sim.n_scenarios, len(rows))

    fork = sim.fork(rows)
    colour_of = np.full(sim.n_scenarios * n_f, -1)
    colour_of[agents] = colour
    own = np.zeros(len(rows) * n_f)
    conflict = np.zeros(len(rows) * n_f)
    for h in range(horizon):
        if fork.ended[0].all():
            break
        x = fork.active_ids
        k, f = np.divmod(x, n_f)
        follows = colour_of[rows[k] * n_f + f] == copy_colour[k]
        plan_action = (first if h == 0 else later)[copy_plan[k]]
        tr = fork.step(np.where(follows & (copy_colour[k] >= 0), plan_action, base)).transition
        own[tr.ids] += tr.reward
        conflict[tr.ids] += tr.terms[:, _CONFLICT]

    # value of each agent's plans: its own reward, and the conflicts of those it may meet
    f_agent = agents % n_f
    copies = copy_of[scenario, colour]  # [A, plans]
    value = own[copies * n_f + f_agent[:, None]]
    for a, b in ((i, j), (j, i)):
        np.add.at(value, a, conflict[copies[a] * n_f + f_agent[b][:, None]])
    gain = value - value[:, [reference]]
    best = gain.argmax(axis=1)
    best_gain = gain[np.arange(len(agents)), best]
    best = np.where(best_gain > 1e-9, best, reference)
    # of two agents that may meet, only the one with the larger gain changes its plan (if coordinated)
    wants = best != reference
    score = np.where(wants, best_gain, -np.inf)
    rival = np.full(len(agents), -np.inf)
    np.maximum.at(rival, i, np.where(wants[j], score[j], -np.inf))
    np.maximum.at(rival, j, np.where(wants[i], score[i], -np.inf))
    if coordinate:
        best = np.where(wants & (score > rival), best, reference)
    return first[best].astype(np.int64)


__all__ = ["PLANS", "plan", "plans"]

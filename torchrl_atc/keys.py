"""The contract between the layers: names, keys and layout sizes, defined once (imports nothing).

Every layer reads these instead of spelling a name or an index itself: the simulator builds
its observation in :data:`LOCAL_FEATURES` / :data:`NEIGHBOUR_FEATURES` order, the
environment declares its specs from them, and evaluation, recording and the tests find a
feature by its name. Adding a feature is adding its name here and computing it in
:mod:`torchrl_atc.sim.observations`; everything else follows.

Units: every feature and event name ends with its unit (``_m``, ``_km``, ``_s``, ``_mps``,
``_mps2`` for (m/s)², ``_rad``), or with ``_sin`` / ``_cos`` for a ratio without one; a
name without a suffix is a count or a flag (0/1).
"""

GROUP = "aircraft"
"""The TensorDict group of per-aircraft entries (TorchRL's multi-agent convention)."""

# ----------------------------------------------------------------- actions
ACTIONS = ("slow_down", "keep", "speed_up")
"""What each action index does to an aircraft's speed: −δ, 0, +δ."""
SLOW_DOWN, KEEP, SPEED_UP = range(len(ACTIONS))
N_ACTIONS = len(ACTIONS)

# ------------------------------------------------------------ observations
LOCAL_FEATURES = (
    "lat_rad",
    "lon_rad",
    "speed_mps",
    "speed_offset_mps",  # speed minus the schedule's on this stretch: what fuel costs, within ± the band
    "heading_sin",  # heading as the sine and cosine of its angle from north, clockwise
    "heading_cos",
    "distance_to_go_m",
    "lateness_s",  # now minus the scheduled time of the current position: > 0 is late
    # predicted from flight plans (sim.prediction): the closest pass to anyone within the horizon...
    "predicted_miss_m",
    "predicted_miss_s",  # ...when it comes
    "predicted_miss_faster_m",  # ...and what it would be a speed step faster
    "predicted_miss_slower_m",  # ...or slower
)
"""The aircraft's own state, one value each."""
NEIGHBOUR_FEATURES = (
    "distance_m",
    "range_rate_mps",  # > 0: moving apart
    "altitude_diff_m",  # the neighbour's altitude minus the ownship's
    "along_m",  # where the neighbour is, in the ownship's frame: ahead along its heading...
    "across_m",  # ...and to its right
    "closest_approach_s",  # when the two would be closest, both flying on as now (0 if moving apart)
    "closest_approach_m",  # how close, horizontally, they would then be
    "closest_approach_faster_m",  # ...if the ownship flew one speed step (δ) faster
    "closest_approach_slower_m",  # ...or one speed step slower
)
"""Per observed neighbour (the N nearest within the neighbourhood radius; N is a simulator
setting, ``SimConfig.n_neighbours``): where it is and where it is going relative to the
ownship, the features a conflict-detection function is built on."""
PAPER_LOCAL_FEATURES = ("lat_rad", "lon_rad", "speed_mps", "heading_sin", "heading_cos", "distance_to_go_m",
                        "lateness_s")
PAPER_NEIGHBOUR_FEATURES = ("distance_m", "range_rate_mps", "altitude_diff_m")
"""The paper's state (Ghosh et al. 2020): the subsets of the two above that it observes, for
the ablations that measure what the others add."""
GRIDS = ("coarse", "fine")
"""The geohash grids of aircraft counts around each aircraft, each GRID_SIDE × GRID_SIDE."""
GRID_SIDE = 3
GRID_SHAPE = (len(GRIDS), GRID_SIDE, GRID_SIDE)

# ------------------------------------------------------------------ reward
REWARD_TERMS = ("conflict", "congestion", "delay", "fuel")
"""The reward's terms, in the order they are kept apart; each is its weight times the event
of the same position in :data:`EVENTS`."""
EVENTS = ("conflict", "congested", "delay_km", "fuel_mps2")
"""What happened to an aircraft in a step, unweighted: lost separation (flag), more than
N_c others within R_c at the step's end (flag), distance behind schedule at the step's
end (km), squared deviation of its mean speed from the fuel-optimal one ((m/s)²)."""

# ------------------------------------------------------------- TensorDict keys
LOCAL = (GROUP, "local")  # [..., len(LOCAL_FEATURES)]
NEIGHBOURS = (GROUP, "neighbours")  # [..., N, len(NEIGHBOUR_FEATURES)]
GRID_COUNTS = (GROUP, "grids")  # [..., *GRID_SHAPE]
MASK = (GROUP, "mask")  # True where a slot holds an airborne aircraft
FLIGHT = (GROUP, "flight")  # the slot's flight index in the day, -1 if empty
LOOKAHEAD = (GROUP, "lookahead")  # [..., N_ACTIONS] global next-step reward per action
PLAN = (GROUP, "plan")  # the receding-horizon planner's action
ACTION = (GROUP, "action")
REWARD = (GROUP, "reward")  # [..., 1]
INFO = (GROUP, "info")  # what happened, for loggers and evaluation; policies do not read it
REWARD_TERM_VALUES = (*INFO, "reward_terms")  # [..., len(REWARD_TERMS)], weighted
EVENT_VALUES = (*INFO, "events")  # [..., len(EVENTS)], unweighted
DONE = (GROUP, "done")
TERMINATED = (GROUP, "terminated")  # the aircraft left the airspace
TRUNCATED = (GROUP, "truncated")  # the horizon cap ended its scenario while it flew
OBSERVATION = (GROUP, "observation")  # the flat vector that deep policies read: local, neighbours, grids
EPISODE_REWARD = (GROUP, "episode_reward")  # envs.transforms.AircraftReturn: the return so far of the slot's aircraft

LOCAL_SIZE, NEIGHBOUR_SIZE = len(LOCAL_FEATURES), len(NEIGHBOUR_FEATURES)

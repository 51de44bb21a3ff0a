"""``torchrl-atc bench ...``: speed figures as JSON (the scripts in ``benchmarks/`` call these).

Figures are medians over ``--repeat`` runs after one warm-up, and every comparison is a
ratio measured in the same process, since the machines are shared and noisy.
"""

from __future__ import annotations

import statistics
import time
from dataclasses import replace

import numpy as np

from torchrl_atc.cli.common import add_json, add_reward, add_sim_options, add_source, emit
from torchrl_atc.cli.sim_cmd import config_from, scenario_shifts
from torchrl_atc.data import data_dir, load_source
from torchrl_atc.keys import GROUP, MASK, N_ACTIONS
from torchrl_atc.sim import Simulator
from torchrl_atc.sim.rollout import rollout


def register(groups) -> None:
    parser = groups.add_parser("bench", help="measure speed (JSON figures)")
    cmds = parser.add_subparsers(dest="command", required=True)
    p = cmds.add_parser("sim", help="a whole day in-process with the baseline, observations and rewards included, "
                                    "with the conflict probe and without")
    add_source(p, default="elsa")
    add_sim_options(p)
    p.add_argument("--batch", type=int, default=1,
                   help="scenarios stepped at once (test split; 1 = the real day; default: %(default)s)")
    p.add_argument("--repeat", type=int, default=3,
                   help="timed rounds after one warm-up, each a day with the probe and one without (and the "
                        "first day alone with --batch); medians are reported (default: %(default)s)")
    add_json(p)
    p.set_defaults(func=_sim)

    p = cmds.add_parser("env", help="a whole day through ATCEnv with a random policy: the simulator alone, inproc and NNG")
    add_source(p, default="elsa")
    add_reward(p)
    p.add_argument("--batch", type=int, default=1,
                   help="scenarios stepped at once: the first N of the test split, every day (default: %(default)s)")
    p.add_argument("--repeat", type=int, default=3,
                   help="timed rounds after one warm-up, each a day of the simulator alone, inproc and NNG; "
                        "medians are reported (default: %(default)s)")
    add_json(p)
    p.set_defaults(func=_env)

    p = cmds.add_parser("train", help="PPO training throughput: collection and updates per worker count and backend, "
                                      "the learner on CPU and CUDA, and where scaling saturates")
    add_source(p, default="elsa")
    p.add_argument("--frames", type=int, default=1_920, help="environment steps per measurement (default: %(default)s)")
    p.add_argument("--backend", choices=("local", "ray"), default="local",
                   help="collectors as local processes or Ray actors (default: %(default)s)")
    p.add_argument("--workers", default="1,2", help="comma-separated worker counts (default: %(default)s)")
    p.add_argument("--ray-address", default=None, help="--backend ray: an existing cluster (default: a local one)")
    p.add_argument("--devices", default="cpu", help="comma-separated learner devices to compare, of cpu, cuda; "
                                                   "cuda is skipped without one (default: %(default)s)")
    add_json(p)
    p.set_defaults(func=_train)

    p = cmds.add_parser("kbsf", help="KBSF fit time and memory (k-means, kernels, policy iteration) after sampling")
    add_source(p, default="elsa")
    p.add_argument("--samples", type=int, default=600_000,
                   help="random-policy aircraft transitions to fit on (default: %(default)s, the paper's)")
    p.add_argument("--states", type=int, default=1000,
                   help="representative states, by k-means (default: %(default)s, the paper's)")
    p.add_argument("--width", type=float, default=3.0, help="kernel width, standardised units (default: %(default)s)")
    add_json(p)
    p.set_defaults(func=_kbsf)


def _sim(args) -> int:
    """A day (or a batch of test days) with the conflict probe on and off, and with ``--batch``
    > 1 the first of those days alone too: one day of each in turn per round, so that the
    machine's drift between rounds falls on both sides of every ratio (medians of each
    round's own)."""
    root = data_dir(args.data_dir)
    t = time.perf_counter()
    plans = load_source(args.source, root)
    load_s = time.perf_counter() - t
    on = config_from(args)
    off = replace(on, prediction_steps=0)
    shifts = scenario_shifts(plans, "day" if args.batch == 1 else "test", args.batch)
    days = {"on": (on, shifts), "off": (off, shifts)}
    if args.batch > 1:
        days |= {"batch1_on": (on, shifts[:1]), "batch1_off": (off, shifts[:1])}
    sims = {name: Simulator(plans, cfg) for name, (cfg, _) in days.items()}
    flown = {name: rollout(sims[name], days[name][1]) for name in days}  # warm-up: first-touch allocations, JIT cache
    seconds = {name: [] for name in days}
    for _ in range(args.repeat):
        for name in days:
            seconds[name].append(rollout(sims[name], days[name][1]).seconds)
    median = {name: statistics.median(s) for name, s in seconds.items()}

    def per_round(a: str, b: str) -> float:
        return statistics.median(x / y for x, y in zip(seconds[a], seconds[b]))

    steps = flown["on"].aircraft_steps
    figures = {
        "source": plans.source,
        "flights": plans.n_flights,
        "batch": args.batch,
        "load_seconds": load_s,
        "day_seconds": median["on"],
        "day_seconds_min": min(seconds["on"]),
        "steps": flown["on"].steps,
        "aircraft_steps": steps,
        "aircraft_steps_per_s": steps / median["on"],
        "conflict_aircraft_steps": flown["on"].conflict_aircraft_steps,
        "unfinished_aircraft": flown["on"].unfinished,
        "day_seconds_without_prediction": median["off"],
        "with_over_without_prediction": per_round("on", "off"),
        "prediction_share": 1.0 - 1.0 / per_round("on", "off"),
    }
    if args.batch > 1:
        single = flown["batch1_on"].aircraft_steps
        figures |= {
            "batch1_day_seconds": median["batch1_on"],
            "batch1_aircraft_steps_per_s": single / median["batch1_on"],
            "batch1_with_over_without_prediction": per_round("batch1_on", "batch1_off"),
            # aircraft-steps/s of the batch over those of its first day alone, per round
            "speedup_vs_batch1": per_round("batch1_on", "on") * steps / single,
            "speedup_vs_batch1_without_prediction": per_round("batch1_off", "off") * steps / single,
        }
    emit(figures, args.json)
    return 0


def _env_day(env) -> tuple[float, int, int]:
    """One day through ``env``: reset, then random actions until every scenario of the batch
    has ended once. Returns seconds, steps and aircraft-steps.

    The actions are uniform over the action spec's categories, drawn by ``torch.randint`` in
    its shape, what ``EnvBase.rand_step`` draws without its walk through the whole spec (~0.1
    ms a step) and the leaf's own ``rand`` (~6 µs more than the draw): the simulator alone gets a plain
    numpy draw, so both sides pay only for a draw, not for TorchRL's spec machinery.

    Each step is what TorchRL's own loops do per step (``EnvBase.rollout`` and the data
    collectors): ``env.step``, then the environment's cached ``_StepMDP``, which moves
    ``"next"`` to the root knowing the keys (the free function ``step_mdp`` works them out
    again at every call, ~50 µs more a step here)."""
    import torch

    torch.manual_seed(0)
    step_mdp = env._step_mdp
    action = env.full_action_spec[GROUP, "action"]
    n, shape = action.space.n, action.shape
    start = time.perf_counter()
    td = env.reset()
    ended = torch.zeros(env.batch_size, dtype=torch.bool)
    steps = agent_steps = 0
    while not ended.all():
        agent_steps += int(td.get(MASK).sum())
        td.set((GROUP, "action"), torch.randint(n, shape))
        td = env.step(td)
        ended |= td.get(("next", "done")).reshape(-1)
        td = step_mdp(td)
        steps += 1
    return time.perf_counter() - start, steps, agent_steps


def _raw_day(session) -> tuple[float, int, int]:
    """The same day on the simulator alone (an in-process environment's, whose every reset
    draws the same scenarios): seeded random actions, the same horizon."""
    rng = np.random.default_rng(0)
    shifts = session.scenarios.shifts_batch(session.scenario_index)
    summary = rollout(session.sim, shifts, lambda obs, sim: rng.integers(0, N_ACTIONS, len(obs.ids)))
    return summary.seconds, summary.steps, summary.aircraft_steps


def _env(args) -> int:
    """The simulator alone, ATCEnv in-process and ATCEnv over NNG on the same scenarios (the
    first ``--batch`` of the test split, every day), one day of each in turn per round, so
    that a change of the machine's load falls on all three alike. The ratios of aircraft-steps/s
    (``ratio``: NNG / in-process, ``inproc_over_raw``, ``nng_over_raw``) are medians of each
    round's own, with their range (``*_range``); the day seconds are medians over the rounds."""
    from torchrl_atc.envs import ATCEnv

    envs = {backend: ATCEnv(args.source, split="test", scenarios=list(range(args.batch)), num_scenarios=args.batch,
                            reward=args.reward, backend=backend, data_dir=args.data_dir)
            for backend in ("inproc", "spawn")}
    days = {
        "inproc": lambda: _env_day(envs["inproc"]),
        "raw": lambda: _raw_day(envs["inproc"]._session),  # after an inproc day: its scenarios are drawn
        "nng": lambda: _env_day(envs["spawn"]),
    }
    client = envs["spawn"]._session
    runs = {name: [] for name in days}
    for round_ in range(args.repeat + 1):  # the first is a warm-up
        if round_ == 1:
            client.timings.update(dict.fromkeys(client.timings, 0))
        for name, day in days.items():
            runs[name].append(day())
    t = dict(client.timings)  # before closing: SHUTDOWN is a request too
    for env in envs.values():
        env.close()
    figures = {"source": args.source, "batch": args.batch, "steps": runs["inproc"][0][1]}
    for name, timed in runs.items():
        seconds = statistics.median(r[0] for r in timed[1:])
        figures[f"{name}_day_seconds"] = seconds
        figures[f"{name}_steps_per_s"] = timed[1][1] / seconds
        figures[f"{name}_aircraft_steps_per_s"] = timed[1][2] / seconds
    per_day = {k: t[k] / args.repeat for k in ("server_s", "encode_s", "decode_s", "socket_s")}
    figures["nng_seconds_per_day"] = {
        "server_simulator": per_day["server_s"],
        "encode": per_day["encode_s"],
        "decode": per_day["decode_s"],
        "socket_transport": per_day["socket_s"] - per_day["server_s"],
        "tensordict_and_torchrl": figures["nng_day_seconds"] - per_day["socket_s"] - per_day["encode_s"]
                                  - per_day["decode_s"],
    }
    for key, (fast, slow) in {"ratio": ("nng", "inproc"), "inproc_over_raw": ("inproc", "raw"),
                              "nng_over_raw": ("nng", "raw")}.items():
        # each round's own ratio: the days of a round are flown back to back, so a change of
        # the machine's speed between rounds falls on both sides of it
        rounds = [(agents_a / seconds_a) / (agents_b / seconds_b)  # aircraft-steps/s, (seconds, steps, aircraft-steps) a day
                  for (seconds_a, _, agents_a), (seconds_b, _, agents_b) in zip(runs[fast][1:], runs[slow][1:])]
        figures[key], figures[f"{key}_range"] = statistics.median(rounds), [min(rounds), max(rounds)]
    emit(figures, args.json)
    return 0


def _train_run(source: str, frames: int, **settings) -> tuple[dict, int]:
    """A short run of the PPO recipe: (its summary, its epochs)."""
    import contextlib
    import logging
    import sys
    import tempfile

    from torchrl_atc.recipes import ppo

    logging.getLogger("torchrl").setLevel(logging.WARNING)  # its INFO lines go to stdout: the JSON's
    with tempfile.TemporaryDirectory() as runs, contextlib.redirect_stdout(sys.stderr):  # stdout: the JSON only
        cfg = ppo.Config(source=source, frames=frames, steps_per_batch=40, scenarios_per_env=4, epochs=4,
                         validation_scenarios=1, runs=runs, **settings)
        return ppo.train(cfg), cfg.epochs


def _train(args) -> int:
    """Collection and update aircraft-steps/s per worker count, measured by short runs of the
    PPO recipe in this process; and the model of many hosts from them: with W workers, an
    iteration takes batch / (W·c) to collect (c: one worker's rate, scaling perfectly at best)
    and batch·epochs / u to learn (u: the update rate), so aircraft-steps/s trained are
    1 / (1 / (W·c) + epochs / u), which the learner caps at u / epochs; half of that cap is
    reached at W = u / (epochs·c)."""
    import torch

    workers = [int(w) for w in args.workers.split(",")]
    figures = {"source": args.source, "frames": args.frames, "backend": args.backend, "workers": workers}
    for n in workers:
        s, epochs = _train_run(args.source, args.frames, workers=n, backend=args.backend, ray_address=args.ray_address,
                               device="cpu")
        figures[f"workers{n}"] = {
            "collect_aircraft_steps_per_s": s["aircraft_steps"] / s["collect_seconds"],
            "update_aircraft_steps_per_s": s["aircraft_steps"] * epochs / s["update_seconds"],
            "collect_seconds": s["collect_seconds"], "update_seconds": s["update_seconds"],
        }
    one = figures[f"workers{workers[0]}"]
    for n in workers[1:]:
        figures[f"collect_ratio_{n}_over_{workers[0]}"] = (figures[f"workers{n}"]["collect_aircraft_steps_per_s"]
                                                           / one["collect_aircraft_steps_per_s"])
    per_worker = one["collect_aircraft_steps_per_s"] / workers[0]
    update = statistics.median(figures[f"workers{n}"]["update_aircraft_steps_per_s"] for n in workers)
    figures["model"] = {
        "per_worker_collect_aircraft_steps_per_s": per_worker,
        "learner_cap_aircraft_steps_per_s": update / epochs,
        "workers_at_half_the_cap": update / (epochs * per_worker),
        "trained_aircraft_steps_per_s": {w: 1 / (1 / (w * per_worker) + epochs / update) for w in (1, 2, 4, 8, 16, 32, 64)},
    }
    for device in args.devices.split(","):
        if device == "cuda" and not torch.cuda.is_available():
            figures["cuda"] = None
            continue
        if device == "cpu" and args.backend == "local" and 1 in workers:  # that run is this one: not again
            figures["cpu_update_aircraft_steps_per_s"] = figures["workers1"]["update_aircraft_steps_per_s"]
            continue
        s, epochs = _train_run(args.source, args.frames, workers=1, device=device)
        figures[f"{device}_update_aircraft_steps_per_s"] = s["aircraft_steps"] * epochs / s["update_seconds"]
    if "cuda_update_aircraft_steps_per_s" in figures:
        figures["update_ratio_cuda_over_cpu"] = (figures["cuda_update_aircraft_steps_per_s"]
                                                 / figures["cpu_update_aircraft_steps_per_s"])
    emit(figures, args.json)
    return 0


def _kbsf(args) -> int:
    import resource
    from functools import partial

    from torchrl_atc.envs import ATCEnv
    from torchrl_atc.objectives.kbsf import KBSFModel, collect_transitions

    start = time.perf_counter()
    make_env = partial(ATCEnv, args.source, split="train", num_scenarios=16, backend="inproc", data_dir=args.data_dir)
    samples = collect_transitions(make_env, args.samples)
    sample_s = time.perf_counter() - start
    start = time.perf_counter()
    fit = KBSFModel(samples, n_states=args.states).fit(args.width)
    emit({
        "samples": len(samples),
        "states": args.states,
        "width": args.width,
        "sampling_seconds": sample_s,
        "fit_seconds": time.perf_counter() - start,
        "kmeans_seconds": fit.kmeans_seconds,
        "kernel_seconds": fit.kernel_seconds,
        "solve_seconds": fit.solve_seconds,
        "policy_iterations": fit.iterations,
        "peak_rss_mb": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024,
    }, args.json)
    return 0

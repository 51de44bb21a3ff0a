"""``torchrl-atc bench ...``: speed figures as JSON (the scripts in ``benchmarks/`` call these).

Figures are medians over ``--repeat`` runs after one warm-up, and every comparison is a
ratio measured in the same process, since the machines are shared and noisy.
"""

from __future__ import annotations

import statistics
import time

import numpy as np

from torchrl_atc.cli.common import add_json, add_reward, add_sim_options, add_source, emit
from torchrl_atc.cli.sim_cmd import config_from, scenario_shifts
from torchrl_atc.data import data_dir, load_source
from torchrl_atc.keys import MASK
from torchrl_atc.sim import Simulator
from torchrl_atc.sim.rollout import rollout


def register(groups) -> None:
    parser = groups.add_parser("bench", help="measure speed (JSON figures)")
    cmds = parser.add_subparsers(dest="command", required=True)
    p = cmds.add_parser("sim", help="a whole day in-process with the baseline, observations and rewards included")
    add_source(p, default="elsa")
    add_sim_options(p)
    p.add_argument("--batch", type=int, default=1,
                   help="scenarios stepped at once (test split; 1 = the real day; default: %(default)s)")
    p.add_argument("--repeat", type=int, default=3,
                   help="timed runs after one warm-up; the median is reported (default: %(default)s)")
    add_json(p)
    p.set_defaults(func=_sim)

    p = cmds.add_parser("env", help="a whole day through ATCEnv with a random policy: inproc against NNG")
    add_source(p, default="elsa")
    add_reward(p)
    p.add_argument("--batch", type=int, default=1, help="scenarios per environment (test split; default: %(default)s)")
    p.add_argument("--repeat", type=int, default=3,
                   help="timed days per backend after one warm-up; the median is reported (default: %(default)s)")
    add_json(p)
    p.set_defaults(func=_env)

    p = cmds.add_parser("kbsf", help="KBSF fit time and memory (k-means, kernels, policy iteration) after sampling")
    add_source(p, default="elsa")
    p.add_argument("--samples", type=int, default=600_000,
                   help="random-policy aircraft transitions to fit on (default: %(default)s, the paper's)")
    p.add_argument("--states", type=int, default=1000,
                   help="representative states, by k-means (default: %(default)s, the paper's)")
    p.add_argument("--width", type=float, default=3.0, help="kernel width, standardised units (default: %(default)s)")
    add_json(p)
    p.set_defaults(func=_kbsf)


def _time_day(sim: Simulator, shifts: np.ndarray, repeat: int):
    rollout(sim, shifts)  # warm-up: first-touch allocations, lazy imports
    runs = [rollout(sim, shifts) for _ in range(repeat)]
    seconds = [r.seconds for r in runs]
    return runs[0], statistics.median(seconds), min(seconds)


def _sim(args) -> int:
    root = data_dir(args.data_dir)
    t = time.perf_counter()
    plans = load_source(args.source, root)
    load_s = time.perf_counter() - t
    sim = Simulator(plans, config_from(args))
    shifts = scenario_shifts(plans, "day" if args.batch == 1 else "test", args.batch)
    summary, median_s, min_s = _time_day(sim, shifts, args.repeat)
    figures = {
        "source": plans.source,
        "flights": plans.n_flights,
        "batch": args.batch,
        "load_seconds": load_s,
        "day_seconds": median_s,
        "day_seconds_min": min_s,
        "steps": summary.steps,
        "aircraft_steps": summary.aircraft_steps,
        "aircraft_steps_per_s": summary.aircraft_steps / median_s,
        "conflict_aircraft_steps": summary.conflict_aircraft_steps,
        "unfinished_aircraft": summary.unfinished,
    }
    if args.batch > 1:
        single, single_s, _ = _time_day(sim, shifts[:1], args.repeat)
        figures["batch1_day_seconds"] = single_s
        figures["batch1_aircraft_steps_per_s"] = single.aircraft_steps / single_s
        figures["speedup_vs_batch1"] = figures["aircraft_steps_per_s"] / figures["batch1_aircraft_steps_per_s"]
    emit(figures, args.json)
    return 0


def _env_day(env, repeat: int):
    """Median seconds of one day: reset, then random actions (EnvBase.rand_step) until every
    scenario of the batch has ended once; also the step and aircraft-step counts."""
    import torch
    from torchrl.envs.utils import step_mdp

    def day():
        torch.manual_seed(0)
        start = time.perf_counter()
        td = env.reset()
        ended = torch.zeros(env.batch_size, dtype=torch.bool)
        steps = agent_steps = 0
        while not ended.all():
            agent_steps += int(td.get(MASK).sum())
            td = env.rand_step(td)
            ended |= td.get(("next", "done")).reshape(-1)
            td = step_mdp(td)
            steps += 1
        return time.perf_counter() - start, steps, agent_steps

    day()  # warm-up
    runs = [day() for _ in range(repeat)]
    return statistics.median(r[0] for r in runs), runs[0][1], runs[0][2]


def _env(args) -> int:
    from torchrl_atc.envs import ATCEnv

    figures = {"source": args.source, "batch": args.batch}
    for backend in ("inproc", "spawn"):
        env = ATCEnv(args.source, split="test", num_scenarios=args.batch, reward=args.reward,
                     backend=backend, data_dir=args.data_dir)
        session = env._session
        if backend == "spawn":
            session.timings.update(dict.fromkeys(session.timings, 0))
        seconds, steps, agent_steps = _env_day(env, args.repeat)
        name = "nng" if backend == "spawn" else "inproc"
        figures[f"{name}_day_seconds"] = seconds
        figures[f"{name}_steps_per_s"] = steps / seconds
        figures[f"{name}_aircraft_steps_per_s"] = agent_steps / seconds
        if backend == "spawn":
            t = session.timings
            days = args.repeat + 1
            figures["nng_seconds_per_day"] = {
                "server_simulator": t["server_s"] / days,
                "encode": t["encode_s"] / days,
                "decode": t["decode_s"] / days,
                "socket_transport": (t["socket_s"] - t["server_s"]) / days,
                "tensordict_and_torchrl": seconds - (t["socket_s"] + t["encode_s"] + t["decode_s"]) / days,
            }
        env.close()
    figures["steps"] = steps
    figures["ratio"] = figures["nng_steps_per_s"] / figures["inproc_steps_per_s"]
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

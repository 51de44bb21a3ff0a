"""``torchrl-atc sim run``: simulate scenarios of a real day with the scheduled baseline."""

from __future__ import annotations

from torchrl_atc.bridge import server
from torchrl_atc.cli.common import add_json, add_sim_options, add_source, emit
from torchrl_atc.data import ScenarioSet, data_dir, default_source, load_source
from torchrl_atc.sim import SimConfig, Simulator
from torchrl_atc.sim.rollout import rollout


def register(groups) -> None:
    parser = groups.add_parser("sim", help="run the simulator")
    cmds = parser.add_subparsers(dest="command", required=True)
    p = cmds.add_parser("run", help="fly scenarios on schedule (the paper's baseline) and sum up")
    add_source(p)
    add_sim_options(p)
    p.add_argument("--split", default="test",
                   help="scenario split: train, validation, test, or 'day' for the unshifted day (default: %(default)s)")
    p.add_argument("--scenarios", type=int, default=1,
                   help="how many scenarios of the split, simulated as one batch (default: %(default)s)")
    add_json(p)
    p.set_defaults(func=_run)

    p = cmds.add_parser("serve", help="serve simulator sessions over NNG (the bridge a TorchRL env talks to)")
    server.add_arguments(p)
    p.set_defaults(func=server.run)


def config_from(args) -> SimConfig:
    """The simulator config that the shared simulator options (see ``add_sim_options``) ask for."""
    return SimConfig(vertical_rule=not args.horizontal_only, max_steps=args.max_steps).with_reward(args.reward)


def scenario_shifts(plans, split: str, n: int):
    """[n, F] entry shifts: the first ``n`` scenarios of ``split``, or the real day itself."""
    import numpy as np

    if split == "day":
        return np.zeros((n, plans.n_flights))
    return ScenarioSet.of_split(plans, split).shifts_batch(np.arange(n))


def _run(args) -> int:
    root = data_dir(args.data_dir)
    plans = load_source(args.source or default_source(root), root)
    sim = Simulator(plans, config_from(args))
    summary = rollout(sim, scenario_shifts(plans, args.split, args.scenarios))
    emit({"source": plans.source, "split": args.split, "reward_preset": args.reward, **summary.as_dict()}, args.json)
    return 0

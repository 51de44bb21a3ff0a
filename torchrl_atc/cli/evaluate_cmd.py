"""``torchrl-atc evaluate``: every method on held-out scenarios, as a table, JSON and figures."""

from __future__ import annotations

import json
from pathlib import Path


def register(groups) -> None:
    from torchrl_atc.evaluation.registry import METHODS, PAPER_METHODS

    p = groups.add_parser("evaluate", help="compare methods on held-out scenarios (table, JSON, figures)")
    p.add_argument("--methods", default=",".join(PAPER_METHODS),
                   help=f"comma-separated, of {', '.join(METHODS)} (default: %(default)s, the paper's table)")
    p.add_argument("--reward", default="high,medium,low", help="comma-separated reward presets (default: %(default)s)")
    p.add_argument("--split", default="test", help="scenario split (default: %(default)s)")
    p.add_argument("--episodes", type=int, default=30, help="scenarios of the split, flown at once (default: %(default)s)")
    p.add_argument("--runs", default="logs", help="where torchrl-atc train wrote its runs: kbsf/, ppo/, ddmarl/, ensemble/ (default: %(default)s)")
    p.add_argument("--out", default="logs/evaluation", help="where the table, JSON and figures go (default: %(default)s)")
    p.add_argument("--source", default=None, help="traffic (default: elsa when its file is in the data dir, else so6:italy)")
    p.add_argument("--seed", type=int, default=0, help="seed of the policies and scenario order (default: %(default)s)")
    p.add_argument("--record", default=None, metavar="FILE",
                   help="also write one method's days to this MCAP file (default: none)")
    p.add_argument("--record-method", default=None, help="the method --record logs (default: the last of --methods)")
    p.add_argument("--jobs", type=int, default=2,
                   help="methods flown at once, each in a process of its own (one torch thread) with its own "
                        "simulator server, beside the recorded one here; the results do not depend on it "
                        "(default: %(default)s; 1: one after the other in this process)")
    p.add_argument("--json", action="store_true", help="print the results as JSON instead of the Markdown table")
    p.set_defaults(func=_evaluate)


def _evaluate(args) -> int:
    from torchrl_atc.data import default_source, load_source
    from torchrl_atc.evaluation.compare import evaluate
    from torchrl_atc.evaluation.registry import check
    from torchrl_atc.evaluation.report import markdown, write
    from torchrl_atc.record import RolloutRecorder

    methods, presets = args.methods.split(","), args.reward.split(",")
    if args.record_method and not args.record:
        raise ValueError("--record-method names the method that --record FILE logs: give --record too")
    recorder, record = None, args.record_method or methods[-1]
    if args.jobs < 1:
        raise ValueError(f"--jobs must be at least 1, got {args.jobs}")
    check(methods, presets, args.runs, args.split, args.episodes, record if args.record else None)
    if args.record:  # the day's flights: logs inspect divides by them as evaluate does (reward per aircraft)
        source = args.source or default_source()
        recorder = RolloutRecorder(args.record, {"policy": record, "split": args.split, "seed": args.seed,
                                                 "episodes": args.episodes, "presets": presets, "source": source,
                                                 "flights": load_source(source).n_flights})
    try:
        results = evaluate(methods, presets, args.split, args.episodes, args.runs, args.source, args.seed,
                           recorder, record, jobs=args.jobs)
    finally:
        if recorder is not None:
            recorder.close()
    written = write(results, args.out, runs=args.runs) + ([Path(args.record)] if args.record else [])
    print(json.dumps(results, indent=2) if args.json else markdown(results))
    print(f"flew {results['source']}; wrote " + ", ".join(str(p) for p in written))
    return 0

"""``torchrl-atc evaluate``: every method on held-out scenarios, as a table, JSON and figures."""

from __future__ import annotations

import json


def register(groups) -> None:
    p = groups.add_parser("evaluate", help="compare methods on held-out scenarios (table, JSON, figures)")
    p.add_argument("--methods", default="baseline,local_search,kbsf,ppo,ddmarl,ensemble")
    p.add_argument("--fuel", default="high,medium,low", help="reward presets")
    p.add_argument("--split", default="test")
    p.add_argument("--episodes", type=int, default=30, help="scenarios of the split, flown at once")
    p.add_argument("--checkpoints", default="logs", help="where the recipes wrote kbsf/, ppo/, ddmarl/, ensemble/")
    p.add_argument("--out", default="logs/evaluation")
    p.add_argument("--source", default=None)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--record", default=None, help="also write the last method's rollouts to this MCAP file")
    p.add_argument("--json", action="store_true", help="print the results as JSON")
    p.set_defaults(func=_evaluate)


def _evaluate(args) -> int:
    from torchrl_atc.evaluation.compare import METHODS, evaluate, markdown, write
    from torchrl_atc.record import RolloutRecorder

    methods = args.methods.split(",")
    unknown = set(methods) - set(METHODS)
    if unknown:
        raise ValueError(f"unknown methods {sorted(unknown)}; choose from {', '.join(METHODS)}")
    recorder = None
    if args.record:
        recorder = RolloutRecorder(args.record, {"policy": methods[-1], "split": args.split, "seed": args.seed,
                                                 "episodes": args.episodes, "presets": args.fuel})
    try:
        results = evaluate(methods, args.fuel.split(","), args.split, args.episodes, args.checkpoints,
                           args.source, args.seed, recorder)
    finally:
        if recorder is not None:
            recorder.close()
    written = write(results, args.out, checkpoints=args.checkpoints)
    print(json.dumps(results, indent=2) if args.json else markdown(results))
    print("wrote " + ", ".join(str(p) for p in written))
    return 0

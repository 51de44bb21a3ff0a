"""``torchrl-atc logs inspect FILE``, ``logs plot FILE`` and ``logs repair FILE``: look into an MCAP
rollout log, and rewrite one that was cut short or damaged into a complete file."""

from __future__ import annotations

import json
import math
from collections import Counter
from datetime import datetime, timezone

from torchrl_atc.cli.common import emit


def register(groups) -> None:
    parser = groups.add_parser("logs", help="inspect, plot and repair MCAP rollout logs")
    cmds = parser.add_subparsers(dest="command", required=True)
    p = cmds.add_parser("inspect", help="time span, flights, channels, messages, conflicts, reward per aircraft; "
                                        "whether the file is complete, cut short or damaged, and what was recovered")
    p.add_argument("file", help="the MCAP rollout log")
    p.add_argument("--json", action="store_true", help="print the summary as JSON")
    p.add_argument("--strict", action="store_true",
                   help="exit with status 1 when the file was cut short or damaged (it is still summarised)")
    p.set_defaults(func=_inspect)
    p = cmds.add_parser("plot", help="the tracks on a map as PNG, conflicts marked")
    p.add_argument("file", help="the MCAP rollout log")
    p.add_argument("--out", default=None, help="PNG path (default: next to the log)")
    p.add_argument("--preset", default=None, help="the reward preset of the day to plot (default: the first recorded)")
    p.add_argument("--scenario", type=int, default=None, help="the scenario to plot (default: the first recorded)")
    p.set_defaults(func=_plot)
    p = cmds.add_parser("repair", help="rewrite a log that was cut short (a killed run) or damaged into a complete "
                                       "MCAP file, summary and footer included, that indexed readers (Foxglove) open")
    p.add_argument("file", help="the MCAP rollout log to read (never changed)")
    p.add_argument("-o", "--out", default=None,
                   help="the repaired file to write (default: FILE with .repaired.mcap for its suffix)")
    p.add_argument("--force", action="store_true", help="overwrite OUT if it exists")
    p.add_argument("--json", action="store_true", help="print what was read and written as JSON")
    p.set_defaults(func=_repair)


def summarise(path: str) -> dict:
    """What ``logs inspect`` prints, as a dict; ``integrity`` is the reader's
    :class:`~torchrl_atc.record.LogReport` (complete, cut short, damaged, messages lost)."""
    from torchrl_atc.keys import EVENTS
    from torchrl_atc.record import read_log

    log = read_log(path)
    messages = log.messages
    times = [m[2] for m in messages]
    days: dict[tuple[str, int], dict] = {}
    conflict_of: dict[str | None, int] = {}  # the index of "conflict" in a channel's event names
    for _, schema, _, step, meta in messages:  # from the payloads: building TensorDicts (steps_of) cost a third more
        if schema != "torchrl_atc.Step":
            continue
        day = days.setdefault((meta["preset"], step["scenario"]), {"steps": 0, "flights": set(), "reward": 0.0,
                                                                     "conflicts": 0})
        layout = meta.get("events")
        if layout not in conflict_of:
            conflict_of[layout] = json.loads(layout).index("conflict") if layout else EVENTS.index("conflict")
        conflict = conflict_of[layout]
        day["steps"] += 1
        day["flights"].update(step["flight"])
        day["reward"] += math.fsum(step["reward"])
        day["conflicts"] += sum(e[conflict] > 0 for e in step["events"])
    per_scenario = {f"{preset}/{scenario}": {"steps": d["steps"], "flights": len(d["flights"]),
                                             "conflict_aircraft_steps": int(d["conflicts"]),
                                             "reward_per_flight_seen": d["reward"] / max(len(d["flights"]), 1)}
                    for (preset, scenario), d in sorted(days.items())}
    iso = lambda ns: datetime.fromtimestamp(ns / 1e9, tz=timezone.utc).isoformat()  # noqa: E731
    report = log.report
    return {
        "file": path,
        "log": report.headline(),
        **({"repaired": [r.get("headline", "") for r in log.repairs]} if log.repairs else {}),
        "run": {k: log.metadata[k] for k in ("policy", "source", "seed") if k in log.metadata},
        "first_time": iso(min(times)) if times else None,
        "last_time": iso(max(times)) if times else None,
        "channels": dict(sorted(Counter(m[0] for m in messages).items())),
        "messages": len(messages),
        "scenarios": per_scenario,
        "integrity": report.as_dict(),
    }


def _inspect(args) -> int:
    summary = summarise(args.file)
    clean = summary["integrity"]["clean"]
    if args.json:
        emit(summary, True)
    else:
        problems = summary.pop("integrity")["problems"]
        emit(summary, False)
        for line in problems:
            print(f"  {line}")
    return 1 if args.strict and not clean else 0


def _repair(args) -> int:
    from torchrl_atc.record import repair

    out = args.out or (args.file[:-5] if args.file.endswith(".mcap") else args.file) + ".repaired.mcap"
    result = repair(args.file, out, overwrite=args.force)
    report = result.pop("report")
    if args.json:
        emit({**result, "read": report.as_dict()}, True)
        return 0
    print(report.headline())
    for line in report.describe():
        print(f"  {line}")
    print(f"wrote {out}: {result['messages']:,} messages, {result['schemas']} schemas, {result['channels']} channels, "
          f"{result['metadata']} metadata and {result['attachments']} attachment records, a 'repair' metadata record "
          f"of what was lost, the summary and the footer")
    return 0


def _plot(args) -> int:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import torch

    from torchrl_atc.keys import EVENTS, LOCAL_FEATURES
    from torchrl_atc.record import read_steps

    steps = read_steps(args.file)
    if not steps:
        raise ValueError(f"{args.file}: no recorded steps to plot")
    days = sorted(d for d in steps if args.preset in (None, d[0]) and args.scenario in (None, d[1]))
    if not days:
        raise ValueError(f"{args.file}: no day recorded for preset {args.preset} and scenario {args.scenario}; "
                         f"recorded: {', '.join(f'{p}/{s}' for p, s in sorted(steps))}")
    preset, scenario = days[0]
    lat_i, lon_i, conflict_i = LOCAL_FEATURES.index("lat_rad"), LOCAL_FEATURES.index("lon_rad"), EVENTS.index("conflict")
    tracks: dict[int, list] = {}
    conflicts = []
    for st in steps[(preset, scenario)]:
        lat, lon = torch.rad2deg(st["local"][:, lat_i]), torch.rad2deg(st["local"][:, lon_i])
        lost = (st["events"][:, conflict_i] > 0).tolist()
        for f, la, lo, c in zip(st["flight"].tolist(), lat.tolist(), lon.tolist(), lost):
            tracks.setdefault(f, []).append((lo, la))
            if c:
                conflicts.append((lo, la))
    fig, ax = plt.subplots(figsize=(9, 9))
    for points in tracks.values():
        xs, ys = zip(*points)
        ax.plot(xs, ys, lw=0.5, color="tab:blue", alpha=0.5)
    if conflicts:
        xs, ys = zip(*conflicts)
        ax.scatter(xs, ys, s=12, color="tab:red", label=f"loss of separation ({len(conflicts)} aircraft-steps)", zorder=3)
        ax.legend(loc="upper right")
    ax.set_xlabel("longitude (°)")
    ax.set_ylabel("latitude (°)")
    mean_lat = torch.tensor([p[1] for t in tracks.values() for p in t]).mean()
    ax.set_aspect(1.0 / max(0.2, float(torch.cos(torch.deg2rad(mean_lat)))))  # degrees east are shorter
    ax.set_title(f"{len(tracks)} flights, {preset} fuel, scenario {scenario}")
    out = args.out or str(args.file).rsplit(".", 1)[0] + f"_{preset}_scenario{scenario}.png"
    fig.savefig(out, dpi=120, bbox_inches="tight")
    print(f"wrote {out}")
    return 0

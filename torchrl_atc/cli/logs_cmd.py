"""``torchrl-atc logs inspect FILE``, ``logs plot FILE``, ``logs animate FILE`` and ``logs repair
FILE``: look into an MCAP rollout log, see its days on a map, and rewrite one that was cut
short or damaged into a complete file."""

from __future__ import annotations

from collections import Counter
from datetime import datetime, timezone

from torchrl_atc.cli.common import emit


def register(groups) -> None:
    parser = groups.add_parser("logs", help="inspect, plot, animate and repair MCAP rollout logs")
    cmds = parser.add_subparsers(dest="command", required=True)
    p = cmds.add_parser("inspect", help="time span, channels, messages, and per day (in order): steps, flights, "
                                        "conflicts, reward per aircraft; whether the file is complete, cut short or "
                                        "damaged, and what was recovered")
    p.add_argument("file", help="the MCAP rollout log")
    p.add_argument("--json", action="store_true", help="print the summary as JSON")
    p.add_argument("--strict", action="store_true",
                   help="exit with status 1 when the file was cut short or damaged (it is still summarised)")
    p.set_defaults(func=_inspect)
    p = cmds.add_parser("plot", help="a day's tracks on a map (coastlines, borders) as PNG, conflicts marked, "
                                     "titled with the policy, preset, scenario and time of day")
    p.add_argument("file", help="the MCAP rollout log")
    p.add_argument("--out", "-o", default=None, help="PNG path (default: next to the log)")
    _add_day(p)
    p.set_defaults(func=_plot)
    p = cmds.add_parser("animate", help="a day step by step on a map as a GIF: aircraft, their recent tracks, "
                                        "those in a loss of separation in red, the time of day")
    p.add_argument("file", help="the MCAP rollout log")
    p.add_argument("--out", "-o", default=None, help="GIF path (default: next to the log)")
    _add_day(p)
    p.add_argument("--fps", type=float, default=8.0, help="frames per second (default: %(default)s)")
    p.add_argument("--every", type=int, default=1,
                   help="a frame every N recorded steps (default: %(default)s, every 4-min step)")
    p.set_defaults(func=_animate)
    p = cmds.add_parser("repair", help="rewrite a log that was cut short (a killed run) or damaged into a complete "
                                       "MCAP file, summary and footer included, that indexed readers (Foxglove) open")
    p.add_argument("file", help="the MCAP rollout log to read (never changed)")
    p.add_argument("-o", "--out", default=None,
                   help="the repaired file to write (default: FILE with .repaired.mcap for its suffix)")
    p.add_argument("--force", action="store_true", help="overwrite OUT if it exists")
    p.add_argument("--json", action="store_true", help="print what was read and written as JSON")
    p.set_defaults(func=_repair)


def _add_day(p) -> None:
    p.add_argument("--preset", default=None, help="the reward preset of the day (default: the first recorded)")
    p.add_argument("--scenario", type=int, default=None, help="the scenario (default: the first recorded)")


def per_aircraft(reward: float, flights: int | None, seen: int) -> dict:
    """A day's reward per aircraft as ``evaluate`` (and the paper) defines it: the day's total
    over every flight of the day (``flights``, which the log's metadata records); a log written
    without it gives the reward per flight it saw, named so."""
    if flights:
        return {"reward_per_aircraft": reward / flights}
    return {"reward_per_flight_seen": reward / max(seen, 1)}


def summarise(path: str) -> dict:
    """What ``logs inspect`` prints, as a dict; ``scenarios`` in (preset, scenario) order;
    ``integrity`` is the reader's :class:`~torchrl_atc.record.LogReport` (complete, cut short,
    damaged, messages lost)."""
    from torchrl_atc.record.traffic import glance

    seen = glance(path)
    log, report = seen.log, seen.report
    flights = int(log.metadata["flights"]) if "flights" in log.metadata else None
    iso = lambda ns: datetime.fromtimestamp(ns / 1e9, tz=timezone.utc).isoformat()  # noqa: E731
    return {
        "file": path,
        "log": report.headline(),
        **({"repaired": [r.get("headline", "") for r in log.repairs]} if log.repairs else {}),
        "run": {k: log.metadata[k] for k in ("policy", "source", "seed", "flights") if k in log.metadata},
        "first_time": iso(seen.first_ns) if seen.first_ns is not None else None,
        "last_time": iso(seen.last_ns) if seen.last_ns is not None else None,
        "channels": seen.channels,
        "messages": sum(seen.channels.values()),
        "scenarios": {f"{preset}/{scenario}": {"steps": d.steps, "traffic_messages": d.traffic,
                                               "flights": len(d.flights),
                                               "conflict_aircraft_steps": int(d.conflict_aircraft_steps),
                                               **per_aircraft(d.reward, flights, len(d.flights))}
                      for (preset, scenario), d in seen.days.items()},
        "integrity": report.as_dict(),
    }


SCENARIO_COLUMNS = (("day", "{}"), ("steps", "{:,}"), ("traffic", "{:,}"), ("flights", "{:,}"),
                    ("conflict aircraft-steps", "{:,}"), ("reward per aircraft", "{:,.2f}"))
"""The columns of ``logs inspect``'s table of days, with their formats."""


def scenario_table(scenarios: dict) -> list[str]:
    """The days of :func:`summarise` as the lines of a table: a header, then a row per day in order."""
    columns = list(SCENARIO_COLUMNS)
    if any("reward_per_flight_seen" in figures for figures in scenarios.values()):  # a log without "flights"
        columns[-1] = ("reward per flight seen", columns[-1][1])
    rows = [[fmt.format(v) for (_, fmt), v in zip(columns, (name, *figures.values()))]
            for name, figures in scenarios.items()]
    widths = [max([len(title)] + [len(r[i]) for r in rows]) for i, (title, _) in enumerate(columns)]
    line = lambda cells: "  ".join(c.ljust(w) if i == 0 else c.rjust(w)  # noqa: E731
                                   for i, (c, w) in enumerate(zip(cells, widths))).rstrip()
    return [line([title for title, _ in columns])] + [line(r) for r in rows]


def _inspect(args) -> int:
    summary = summarise(args.file)
    clean = summary["integrity"]["clean"]
    if args.json:
        emit(summary, True)
        return 1 if args.strict and not clean else 0
    problems = summary.pop("integrity")["problems"]
    scenarios = summary.pop("scenarios")
    channels = summary.pop("channels")
    summary["run"] = ", ".join(f"{k} {v}" for k, v in summary["run"].items()) or "(no run metadata)"
    kinds = Counter(topic.split("/")[2] if topic.count("/") == 3 else topic for topic in channels)  # /preset/kind/day
    summary["channels"] = f"{len(channels)} ({', '.join(f'{n} {k}' for k, n in kinds.items())})" if channels else "0"
    summary["messages"] = f"{summary['messages']:,}"
    emit(summary, False)
    for line in problems:
        print(f"  {line}")
    print(f"\n{len(scenarios)} day{'s' * (len(scenarios) != 1)} recorded:")
    for line in scenario_table(scenarios):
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


def _default_out(args, day, suffix: str) -> str:
    return args.out or str(args.file).rsplit(".", 1)[0] + f"_{day.preset}_scenario{day.scenario}.{suffix}"


def _plot(args) -> int:
    from torchrl_atc.record.figures import plot_day
    from torchrl_atc.record.traffic import read_day

    day = read_day(args.file, args.preset, args.scenario)
    out = _default_out(args, day, "png")
    plot_day(day, out)
    print(f"wrote {out}")
    return 0


def _animate(args) -> int:
    from torchrl_atc.record.figures import animate_day
    from torchrl_atc.record.traffic import read_day

    day = read_day(args.file, args.preset, args.scenario)
    out = _default_out(args, day, "gif")
    frames = animate_day(day, out, fps=args.fps, every=args.every)
    print(f"wrote {out}: {frames} frames at {args.fps:g} fps, {day.preset}/{day.scenario}")
    return 0

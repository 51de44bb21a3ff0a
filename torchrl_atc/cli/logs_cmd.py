"""``torchrl-atc logs inspect FILE`` and ``torchrl-atc logs plot FILE``: look into an MCAP rollout log."""

from __future__ import annotations

from collections import Counter
from datetime import datetime, timezone

from torchrl_atc.cli.common import emit


def register(groups) -> None:
    parser = groups.add_parser("logs", help="inspect and plot MCAP rollout logs")
    cmds = parser.add_subparsers(dest="command", required=True)
    p = cmds.add_parser("inspect", help="time span, flights, channels, messages, conflicts, reward per aircraft")
    p.add_argument("file")
    p.add_argument("--json", action="store_true")
    p.set_defaults(func=_inspect)
    p = cmds.add_parser("plot", help="the tracks on a map as PNG, conflicts marked")
    p.add_argument("file")
    p.add_argument("--out", default=None, help="PNG path (default: next to the log)")
    p.add_argument("--preset", default=None, help="the reward preset of the day to plot (default: the first recorded)")
    p.add_argument("--scenario", type=int, default=None, help="the scenario to plot (default: the first recorded)")
    p.set_defaults(func=_plot)


def summarise(path: str) -> dict:
    """What ``logs inspect`` prints, as a dict."""
    from torchrl_atc.keys import EVENTS
    from torchrl_atc.record import read_records, steps_of

    metadata, messages = read_records(path)
    times = [m[2] for m in messages]
    per_scenario = {}
    for (preset, scenario), seq in sorted(steps_of(messages).items()):
        flights = set()
        reward = conflicts = 0.0
        for st in seq:
            flights.update(st["flight"].tolist())
            reward += st["reward"].sum().item()
            conflicts += (st["events"][:, EVENTS.index("conflict")] > 0).sum().item()
        per_scenario[f"{preset}/{scenario}"] = {"steps": len(seq), "flights": len(flights),
                                                "conflict_aircraft_steps": int(conflicts),
                                                "reward_per_flight_seen": reward / max(len(flights), 1)}
    iso = lambda ns: datetime.fromtimestamp(ns / 1e9, tz=timezone.utc).isoformat()  # noqa: E731
    return {
        "file": path,
        "run": {k: metadata[k] for k in ("policy", "source", "seed") if k in metadata},
        "first_time": iso(min(times)) if times else None,
        "last_time": iso(max(times)) if times else None,
        "channels": dict(sorted(Counter(m[0] for m in messages).items())),
        "messages": len(messages),
        "scenarios": per_scenario,
    }


def _inspect(args) -> int:
    emit(summarise(args.file), args.json)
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

"""Small pieces the command modules share: options that mean the same everywhere, and output."""

from __future__ import annotations

import argparse
import json


def add_source(parser: argparse.ArgumentParser, default: str | None = None) -> None:
    parser.add_argument(
        "--source",
        default=default,
        help="elsa, so6, so6:REGION (italy, iberia, box:LATMIN,LATMAX,LONMIN,LONMAX) or a file path"
        + (" (default: %(default)s)" if default else " (default: elsa when its file is in the data dir, else so6:italy)"),
    )


def add_reward(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--reward", default="medium",
                        help="reward preset: high, medium, low or conflict_only (default: %(default)s)")


def add_json(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--json", action="store_true", help="print one JSON object instead of aligned lines")


def add_sim_options(parser: argparse.ArgumentParser) -> None:
    add_reward(parser)
    parser.add_argument(
        "--max-steps",
        type=int,
        default=360,
        help="horizon cap in 4-min steps (default 360 = 24 h; so6 days with overnight flights need ~450)",
    )
    parser.add_argument(
        "--horizontal-only",
        action="store_true",
        help="count losses of separation horizontally only (the paper's literal reading)",
    )


def emit(figures: dict, as_json: bool) -> None:
    """Print ``figures`` as one JSON object, or as aligned ``key: value`` lines."""
    if as_json:
        print(json.dumps(figures, indent=2, default=str))
        return
    def shown(value):
        if isinstance(value, float):
            return f"{value:,.4g}" if abs(value) < 1e4 else f"{value:,.0f}"
        if isinstance(value, list):
            return "[" + ", ".join(str(shown(v)) for v in value) + "]"
        if isinstance(value, dict):
            return "{" + ", ".join(f"{k}: {shown(v)}" for k, v in value.items()) + "}"
        return value

    width = max((len(k) for k in figures), default=0)
    for key, value in figures.items():
        print(f"{key:<{width}}  {shown(value)}")

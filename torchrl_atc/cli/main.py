"""The ``torchrl-atc`` command: one entry point over data, simulator, training, evaluation and benchmarks.

Each command group lives in its own module (``data_cmd``, ``sim_cmd``, ``train_cmd``,
``evaluate_cmd``, ``bench``, ``demo``, ``logs_cmd``) and registers its sub-commands here; a
command is a function of its parsed arguments that returns the process exit code. Building
the parser imports nothing heavy (no torch): ``torchrl-atc --help`` answers at once. The
commands that run a recipe (``train``, ``paper``) get every argument after their name.
"""

from __future__ import annotations

import argparse
import os
import sys

from torchrl_atc import __version__
from torchrl_atc.cli import bench, data_cmd, demo, evaluate_cmd, logs_cmd, sim_cmd, train_cmd
from torchrl_atc.console.errors import exit_code
from torchrl_atc.console.options import Parser, plain


def build_parser() -> argparse.ArgumentParser:
    parser = Parser(prog="torchrl-atc", description=plain(__doc__.splitlines()[0]))
    parser.add_argument("--version", action="version", version=f"%(prog)s {__version__}",
                        help="print the version and exit")
    parser.add_argument(
        "--data-dir", default=None, help="where the real data lives (default: $TORCHRL_ATC_DATA or a user cache dir)"
    )
    groups = parser.add_subparsers(dest="group", required=True)
    for module in (demo, data_cmd, sim_cmd, train_cmd, evaluate_cmd, bench, logs_cmd):
        module.register(groups)
    return parser


def main(argv: list[str] | None = None) -> int:
    # TorchRL logs INFO lines of its own (each replay buffer's storage): hidden from our commands,
    # and from the processes they start, unless RL_LOGGING_LEVEL asks for them
    os.environ.setdefault("RL_LOGGING_LEVEL", "WARNING")
    parser = build_parser()
    args, forwarded = parser.parse_known_args(argv)
    # the command's own name prefixes its errors, as its parser's do: "torchrl-atc train ppo: error: ..."
    command = getattr(args, "prog", None) or " ".join(
        filter(None, (parser.prog, args.group, getattr(args, "command", None))))
    if forwarded and not getattr(args, "forward", False):
        parser.exit(2, f"{command}: error: unrecognized arguments: {' '.join(forwarded)} (see {command} --help)\n")
    args.forwarded = forwarded
    return exit_code(command, args.func, args)


if __name__ == "__main__":
    sys.exit(main())

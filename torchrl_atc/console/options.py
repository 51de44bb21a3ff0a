"""Command-line options generated from a config dataclass: the one config style of the recipes.

Each field of the dataclass becomes ``--field-name`` with its help text (``option(default,
"help")``), its type and its default shown; a budget preset (``--quick``) sets several fields
at once, and options given explicitly win over it::

    @dataclass
    class Config:
        frames: int = option(40_000, "environment steps to train on")

    cfg = parse(Config, argv, presets={"quick": ({"frames": 4_800}, "a one-minute run")})

A caller may fix fields (``fixed={"method": "ddmarl"}``): they are set, and not offered as
options; ``torchrl-atc train ddmarl`` is the PPO recipe with its method fixed so.
"""

from __future__ import annotations

import argparse
import dataclasses
import re
import types
import typing
from typing import Any


def option(default: Any, help: str, *, choices: tuple | None = None, at_least: float | None = None,
           above: float | None = None, at_most: float | None = None):
    """A dataclass field with a help text, and its allowed values or the bounds of a number (of
    each number of a list: ``at_least`` and ``at_most`` inclusive, ``above`` exclusive), which
    the command line checks before any work; lists get a fresh copy per instance."""
    metadata = {"help": help, "choices": choices, "bounds": (at_least, above, at_most)}
    if isinstance(default, (list, dict)):
        return dataclasses.field(default_factory=lambda: type(default)(default), metadata=metadata)
    return dataclasses.field(default=default, metadata=metadata)


def _kind(annotation) -> tuple[type, bool]:
    """(the scalar type of a field, whether it is a list of them); ``X | None`` reads as X."""
    origin = typing.get_origin(annotation)
    if origin in (typing.Union, types.UnionType):
        args = [a for a in typing.get_args(annotation) if a is not type(None)]
        return _kind(args[0])
    if origin is list:
        return typing.get_args(annotation)[0], True
    return annotation, False


def _scalar(kind: type, bounds: tuple = (None, None, None)):
    """``kind`` of a command-line word, refused outside ``bounds`` (at_least, above, at_most)."""
    at_least, above, at_most = bounds
    words = [f"{word} {bound:g}" for word, bound in zip(("at least", "above", "at most"), bounds) if bound is not None]

    def convert(text: str):
        value = kind(text)
        if ((at_least is not None and value < at_least) or (above is not None and value <= above)
                or (at_most is not None and value > at_most)):
            raise argparse.ArgumentTypeError(f"{text.strip()} is not {' and '.join(words)}")
        return value
    convert.__name__ = kind.__name__  # argparse's "invalid int value: 'x'" names it
    return convert


def _list_of(convert):
    def convert_list(text: str) -> list:
        try:
            return [convert(item) for item in text.split(",") if item.strip()]
        except ValueError:
            raise argparse.ArgumentTypeError(f"{text!r} is not a comma-separated list of {convert.__name__}") from None
    return convert_list


class Parser(argparse.ArgumentParser):
    """An argument parser whose mistakes are one line, ``PROG: error: MESSAGE (see PROG --help)``,
    like every other error a user can fix (:mod:`torchrl_atc.console.errors`); its sub-commands'
    parsers are of the same kind."""

    def error(self, message: str):
        self.exit(2, f"{self.prog}: error: {message} (see {self.prog} --help)\n")


def plain(text: str | None) -> str | None:
    """A docstring as a terminal shows it: reST's ``literals`` and :role:`targets` as plain words
    (``:class:`~a.b.C``` reads ``C``)."""
    if text is None:
        return None
    text = re.sub(r":[a-z]+:`~?([^`]+)`", lambda m: m.group(1).rsplit(".", 1)[-1] if "~" in m.group(0)
                  else m.group(1), text)
    return text.replace("``", "")


def parser_for(cls, description: str | None = None, presets: dict[str, tuple[dict, str]] | None = None,
               parser: argparse.ArgumentParser | None = None, prog: str | None = None,
               fixed: dict | None = None) -> argparse.ArgumentParser:
    """An argument parser with one option per field of ``cls`` (but those ``fixed``) and one flag
    per preset; ``description`` is shown as plain text (:func:`plain`)."""
    parser = parser or Parser(prog=prog, description=plain(description),
                              formatter_class=argparse.RawDescriptionHelpFormatter)
    hints = typing.get_type_hints(cls)
    for f in dataclasses.fields(cls):
        if f.name in (fixed or {}):
            continue
        kind, many = _kind(hints[f.name])
        default = f.default if f.default is not dataclasses.MISSING else f.default_factory()
        shown = ",".join(map(str, default)) if many else default
        text = f.metadata.get("help")
        if not text:
            raise TypeError(f"{cls.__name__}.{f.name} has no help text: declare it with option(default, help)")
        if "default" not in text:
            text += f" (default: {shown})"
        text = text.replace("%", "%%")
        kw = dict(default=argparse.SUPPRESS, help=text)
        name = "--" + f.name.replace("_", "-")
        if kind is bool:
            parser.add_argument(name, action=argparse.BooleanOptionalAction, **kw)
            continue
        if f.metadata.get("choices"):
            kw["choices"] = f.metadata["choices"]
        convert = _scalar(kind, f.metadata.get("bounds", (None, None, None)))
        parser.add_argument(name, type=_list_of(convert) if many else convert, metavar=kind.__name__.upper(), **kw)
    for preset, (values, text) in (presets or {}).items():
        settings = ", ".join(f"{k}={v}" for k, v in values.items())
        parser.add_argument(f"--{preset}", action="store_true",
                            help=f"{text} ({settings}); explicit options win".replace("%", "%%"))
    return parser


def parse(cls, argv: list[str] | None = None, description: str | None = None,
          presets: dict[str, tuple[dict, str]] | None = None, prog: str | None = None, fixed: dict | None = None):
    """An instance of ``cls`` from the command line ``argv`` (see :func:`parser_for`)."""
    args = vars(parser_for(cls, description, presets, prog=prog, fixed=fixed).parse_args(argv))
    values: dict = {}
    for preset, (preset_values, _) in (presets or {}).items():
        if args.pop(preset, False):
            values.update(preset_values)
    values.update(args)
    return cls(**values | (fixed or {}))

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


def option(default: Any, help: str, *, choices: tuple | None = None):
    """A dataclass field with a help text (and allowed values); lists get a fresh copy per instance."""
    metadata = {"help": help, "choices": choices}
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


def _list_of(kind: type):
    def convert(text: str) -> list:
        try:
            return [kind(item) for item in text.split(",") if item.strip()]
        except ValueError:
            raise argparse.ArgumentTypeError(f"{text!r} is not a comma-separated list of {kind.__name__}") from None
    return convert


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
    parser = parser or argparse.ArgumentParser(prog=prog, description=plain(description),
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
        parser.add_argument(name, type=_list_of(kind) if many else kind, metavar=kind.__name__.upper(), **kw)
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

"""The ``torchrl-atc`` command explains itself: every option of every command and recipe has a
help text and shows its default, the recipes train from the installed package, and the
parser is built without importing torch."""

import argparse
import importlib
import os
import pkgutil
import re
import shutil
import subprocess
import sys
import zipfile
from pathlib import Path

import pytest

from torchrl_atc import recipes
from torchrl_atc.cli.main import build_parser, main
from torchrl_atc.console.options import parser_for, plain

REPO = Path(__file__).resolve().parents[1]


def recipe_parser(module, prog: str | None = None, fixed: dict | None = None) -> argparse.ArgumentParser:
    """The parser a recipe's ``main`` builds."""
    return parser_for(module.Config, module.__doc__, getattr(module, "PRESETS", None), prog=prog, fixed=fixed)


def parsers(parser: argparse.ArgumentParser, path: str = "torchrl-atc"):
    """(command, parser) of ``parser`` and of every sub-command under it; a command that runs a
    recipe (``train ppo``, ``paper``) stands for the recipe's parser."""
    yield path, parser
    for action in parser._actions:
        if isinstance(action, argparse._SubParsersAction):
            for name, sub in action.choices.items():
                if sub.get_default("forward"):
                    module = importlib.import_module(f"torchrl_atc.recipes.{sub.get_default('recipe')}")
                    sub = recipe_parser(module, sub.get_default("prog"), sub.get_default("fixed"))
                yield from parsers(sub, f"{path} {name}")


def every_parser():
    yield from parsers(build_parser())
    for info in pkgutil.iter_modules(recipes.__path__):
        module = importlib.import_module(f"torchrl_atc.recipes.{info.name}")
        if not hasattr(module, "main"):
            continue  # configs: the recipes' settings
        yield f"python -m {module.__name__}", recipe_parser(module)


def test_every_option_of_every_command_and_recipe_has_help_and_shows_its_default():
    wrong, seen = [], set()
    for command, parser in every_parser():
        seen.add(command)
        text = parser.format_help()
        if "``" in text or re.search(r":[a-z]+:`", text):
            wrong.append(f"{command}: reST markup in its help")
        for action in parser._actions:
            if isinstance(action, (argparse._HelpAction, argparse._SubParsersAction)):
                continue
            name = f"{command} {'/'.join(action.option_strings) or action.dest}"
            if not action.help or action.help == argparse.SUPPRESS:
                wrong.append(f"{name}: no help")
            elif action.option_strings and action.nargs != 0 and "default" not in action.help:
                wrong.append(f"{name}: its help does not show the default")  # flags are off by default
    assert not wrong, "\n".join(wrong)
    assert {"torchrl-atc train ppo", "torchrl-atc train ensemble", "torchrl-atc paper", "torchrl-atc sim serve",
            "python -m torchrl_atc.recipes.learning_ablations"} <= seen


def test_an_option_without_help_is_refused_when_its_parser_is_built():
    from dataclasses import dataclass, field

    @dataclass
    class Config:
        frames: int = field(default=1)

    with pytest.raises(TypeError, match="Config.frames has no help text"):
        parser_for(Config)


def test_train_and_paper_show_the_recipes_own_options(capsys):
    with pytest.raises(SystemExit) as exit_:
        main(["train", "ddmarl", "--help"])
    text = " ".join(capsys.readouterr().out.split())
    assert exit_.value.code == 0 and text.startswith("usage: torchrl-atc train ddmarl ")
    assert "--minibatch-of STR what a minibatch samples" in text and "--quick a smoke-test budget" in text
    assert "--method STR" not in text  # the sub-command fixed it
    with pytest.raises(SystemExit):
        main(["paper", "--help"])
    text = " ".join(capsys.readouterr().out.split())
    assert text.startswith("usage: torchrl-atc paper ") and "--ppo-frames INT" in text
    assert "``" not in text and "torchrl-atc paper --quick" in text  # the recipe's docstring, as plain text


def test_a_train_sub_command_fixes_the_recipes_method(monkeypatch):
    from torchrl_atc.recipes import ppo

    seen = []
    monkeypatch.setattr(ppo, "train", seen.append)
    assert main(["train", "ensemble", "--frames", "320", "--reward", "low"]) == 0
    assert (seen[0].method, seen[0].frames, seen[0].reward) == ("ensemble", 320, "low")
    with pytest.raises(SystemExit) as exit_:
        main(["train", "ensemble", "--method", "ppo"])  # not an option of a fixed method
    assert exit_.value.code == 2


@pytest.mark.parametrize("argv, message", [
    (["sim", "run", "--frames", "3"], "torchrl-atc sim run: error: unrecognized arguments: --frames 3 "
                                      "(see torchrl-atc sim run --help)"),
    (["train"], "torchrl-atc train: error: the following arguments are required: METHOD"),
    (["sim", "run", "--scenarios", "x"], "torchrl-atc sim run: error: argument --scenarios: invalid int value: 'x'"),
    (["train", "ppo", "--epochs", "0"], "torchrl-atc train ppo: error: argument --epochs: 0 is not at least 1"),
    (["train", "ppo", "--gamma", "1.5"], "argument --gamma: 1.5 is not above 0 and at most 1"),
    (["train", "kbsf", "--widths", "1,-2"], "torchrl-atc train kbsf: error: argument --widths: -2 is not above 0"),
    (["train", "kbsf", "--validation-scenarios", "101"], "argument --validation-scenarios: 101 is not at least 1 and "
                                                         "at most 100"),
    (["train", "ddmarl", "--reward", "hgih"], "argument --reward: invalid choice: 'hgih'"),
    (["train", "ensemble_taught", "--confidences", "0.9,1"], "torchrl-atc train ensemble_taught: error: argument "
                                                             "--confidences: 1 is not above 0 and at most 0.9999"),
    (["paper", "--episodes", "31"], "torchrl-atc paper: error: argument --episodes: 31 is not at least 1 and at most 30"),
])
def test_a_mistake_on_the_command_line_is_one_line_and_status_2(argv, message, capsys):
    with pytest.raises(SystemExit) as exit_:
        main(argv)
    err = capsys.readouterr().err
    assert exit_.value.code == 2 and err.count("\n") == 1 and message in err, err


def test_plain_turns_rest_into_what_a_terminal_shows():
    assert plain("``torchrl-atc train`` and :class:`~torchrl_atc.training.checkpoint.RunDir`, "
                 ":func:`torchrl_atc.evaluation.fly_days`") == (
        "torchrl-atc train and RunDir, torchrl_atc.evaluation.fly_days")


def test_the_parser_is_built_without_importing_torch():
    code = ("import sys; from torchrl_atc.cli.main import build_parser; build_parser().format_help(); "
            "print(sorted(m for m in ('torch', 'tensordict', 'torchrl', 'torchrl_atc.recipes') if m in sys.modules))")
    done = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=60, cwd=REPO)
    assert done.returncode == 0, done.stderr
    assert done.stdout.strip() == "[]"


def test_a_wheel_of_the_tree_holds_the_recipes_and_the_command(tmp_path):
    tree = tmp_path / "tree"
    tree.mkdir()
    for name in ("pyproject.toml", "README.md", "LICENSE"):
        shutil.copy(REPO / name, tree / name)
    shutil.copytree(REPO / "torchrl_atc", tree / "torchrl_atc", ignore=shutil.ignore_patterns("__pycache__"))
    done = subprocess.run([sys.executable, "-m", "pip", "wheel", "--no-deps", "--no-build-isolation", "-q",
                           "-w", str(tmp_path / "dist"), str(tree)], capture_output=True, text=True, timeout=120)
    assert done.returncode == 0, done.stderr[-2000:]
    (wheel,) = (tmp_path / "dist").glob("torchrl_atc-*.whl")
    names = set(zipfile.ZipFile(wheel).namelist())
    expected = {f"torchrl_atc/recipes/{info.name}.py" for info in pkgutil.iter_modules(recipes.__path__)}
    assert len(expected) == 8 and expected | {"torchrl_atc/recipes/__init__.py"} <= names
    entry_points = next(n for n in names if n.endswith(".dist-info/entry_points.txt"))
    assert "torchrl-atc = torchrl_atc.cli.main:main" in zipfile.ZipFile(wheel).read(entry_points).decode()


def test_bench_env_flies_the_same_days_alone_inproc_and_over_nng(synthetic_day, capsys):
    # the figures a speed claim rests on: all three fly days of the same length (the same
    # scenarios and horizon), and the NNG day's split adds up to it
    import json

    assert main(["bench", "env", "--source", synthetic_day, "--batch", "2", "--repeat", "1", "--json"]) == 0
    figures = json.loads(capsys.readouterr().out)
    for name in ("raw", "inproc", "nng"):
        assert figures[f"{name}_steps_per_s"] * figures[f"{name}_day_seconds"] == pytest.approx(figures["steps"])
    split = figures["nng_seconds_per_day"]
    assert split["server_simulator"] > 0 and sum(split.values()) == pytest.approx(figures["nng_day_seconds"])
    for ratio in ("ratio", "inproc_over_raw", "nng_over_raw"):  # one round: its own ratio, its range that one
        assert figures[ratio] > 0 and figures[f"{ratio}_range"] == [figures[ratio]] * 2
    assert figures["ratio"] == pytest.approx(figures["nng_steps_per_s"] / figures["inproc_steps_per_s"])


def test_bench_sim_times_the_probe_on_and_off_and_a_batch_against_its_first_day(synthetic_day, capsys):
    # the figures issue 28's targets are read from: the day with the conflict probe and without,
    # the probe's share, and a batch's aircraft-steps/s over those of its first day alone
    import json

    assert main(["bench", "sim", "--source", synthetic_day, "--batch", "2", "--repeat", "1", "--json"]) == 0
    f = json.loads(capsys.readouterr().out)
    assert f["aircraft_steps_per_s"] * f["day_seconds"] == pytest.approx(f["aircraft_steps"])
    assert f["with_over_without_prediction"] == pytest.approx(f["day_seconds"] / f["day_seconds_without_prediction"])
    assert f["prediction_share"] == pytest.approx(1 - f["day_seconds_without_prediction"] / f["day_seconds"])
    assert f["speedup_vs_batch1"] == pytest.approx(f["aircraft_steps_per_s"] / f["batch1_aircraft_steps_per_s"])
    assert f["speedup_vs_batch1_without_prediction"] > 0 and f["batch1_with_over_without_prediction"] > 0


@pytest.mark.parametrize("argv", [["train", "ppo", "--help"], ["train", "kbsf", "--widths", "x"], ["paper", "--help"],
                                  ["train", "ensemble_taught", "--source", "so6:atlantis"],
                                  ["train", "ddmarl", "--source", "nowhere.dat"]])
def test_a_recipe_answers_help_and_refuses_mistakes_before_torch_is_imported(argv, tmp_path):
    code = ("import sys; from torchrl_atc.cli.main import main\n"
            f"try: main({argv!r})\nexcept SystemExit: pass\n"
            "print(sorted(m for m in ('torch', 'tensordict', 'torchrl') if m in sys.modules), file=sys.stderr)")
    done = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=60, cwd=REPO,
                          env={**os.environ, "TORCHRL_ATC_DATA": str(tmp_path)})
    assert done.returncode == 0 and done.stderr.strip().endswith("[]"), done.stderr
    assert ("usage: " in done.stdout) if "--help" in argv else (f"torchrl-atc {' '.join(argv[:2])}: error: " in done.stderr)


def test_the_recipes_settings_offer_exactly_what_the_lower_layers_implement():
    from torchrl_atc.modules.kbsf import FEATURE_SETS as KBSF_FEATURE_SETS
    from torchrl_atc.objectives.kbsf import width_grid
    from torchrl_atc.recipes import arbiter, configs
    from torchrl_atc.sim.config import REWARD_PRESETS
    from torchrl_atc.sim.planning import HORIZON
    from torchrl_atc.training import methods
    from torchrl_atc.training.devices import DEVICES
    from torchrl_atc.training.metrics import LOGGERS

    assert configs.REWARD_PRESETS == tuple(REWARD_PRESETS)
    assert configs.PPO_METHODS == methods.PPO_METHODS and configs.PPO_FEATURE_SETS == tuple(methods.FEATURE_SETS)
    assert configs.KBSF_FEATURE_SETS == tuple(KBSF_FEATURE_SETS)
    assert configs.LOGGERS == tuple(LOGGERS) and configs.DEVICES == DEVICES
    assert configs.PAPER_WIDTHS == width_grid().tolist() and configs.PLANNER_HORIZON == HORIZON
    assert arbiter.NAME == "ensemble_taught" and arbiter.Config is configs.ArbiterConfig

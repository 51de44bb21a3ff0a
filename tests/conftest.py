"""Test configuration: the real data is read from ``../shared/data`` unless the user says otherwise."""

import os
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]
os.environ.setdefault("TORCHRL_ATC_DATA", str((REPO.parent / "shared" / "data").resolve()))


@pytest.fixture(scope="session")
def data_dir() -> Path:
    path = Path(os.environ["TORCHRL_ATC_DATA"])
    if not (path / "elsa" / "M1_example.dat").exists():
        pytest.fail(f"the real data is missing: expected it under {path} (set TORCHRL_ATC_DATA)")
    return path


def load_recipe(name: str):
    """A recipe script as a module (recipes are scripts, not a package)."""
    import importlib.util
    import sys

    spec = importlib.util.spec_from_file_location(f"recipe_{name}", REPO / "recipes" / f"{name}.py")
    module = importlib.util.module_from_spec(spec)
    sys.modules[spec.name] = module  # dataclasses look their module up there
    spec.loader.exec_module(module)
    return module


@pytest.fixture(scope="session")
def trained(tmp_path_factory):
    """Quick runs of the recipes, laid out as they write logs/: kbsf/, ppo/, ensemble/."""
    root = tmp_path_factory.mktemp("trained")
    summaries = {
        "kbsf": load_recipe("kbsf").main(["--quick", "--out", str(root / "kbsf")]),
        "ppo": load_recipe("ppo").main(["--quick", "--out", str(root / "ppo")]),
    }
    summaries["ensemble"] = load_recipe("ensemble").main([
        "--quick", "--kbsf", str(root / "kbsf" / "medium" / "kbsf.pt"),
        "--deep", str(root / "ppo" / "medium" / "checkpoint.pt"), "--out", str(root / "ensemble"),
    ])
    return root, summaries


@pytest.fixture(scope="session")
def quick_run(trained):
    """(the ppo recipe, its output folder, its summary)."""
    root, summaries = trained
    return load_recipe("ppo"), root / "ppo", summaries["ppo"]


@pytest.fixture(scope="session")
def quick_ensemble(trained):
    """(the KBSF policy, the deep MARL checkpoint, the ensemble's summary)."""
    root, summaries = trained
    return root / "kbsf" / "medium" / "kbsf.pt", root / "ppo" / "medium" / "checkpoint.pt", summaries["ensemble"]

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

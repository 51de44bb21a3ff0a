"""Test configuration.

The real data is read from ``../shared/data`` unless ``$TORCHRL_ATC_DATA`` says otherwise;
tests of the environment, the bridge and the training loop's mechanics run on a small
synthetic day instead (:func:`synthetic_day`), so they need no data directory.
"""

import os
import subprocess
import sys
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


@pytest.fixture(scope="session")
def synthetic_day(tmp_path_factory) -> str:
    """A source spec (an ELSA M1 file) of 80 crossing flights over 6 hours (synthetic.crossing_day)."""
    from synthetic import crossing_day, write_m1

    return write_m1(crossing_day(), tmp_path_factory.mktemp("day") / "crossing.dat")


@pytest.fixture
def standalone_server(tmp_path, synthetic_day):
    """``start(url=None, *options, env=None) -> (url, process)``: a ``sim serve`` process that
    serves the synthetic day's directory (a private ipc socket unless ``url``); each is
    stopped at the end of the test. Its stderr is a pipe, for tests of its messages."""
    procs = []

    def start(url: str | None = None, *args: str, env: dict | None = None) -> tuple[str, subprocess.Popen]:
        url = url or f"ipc://{tmp_path}/s{len(procs)}.sock"
        proc = subprocess.Popen(
            [sys.executable, "-m", "torchrl_atc.bridge.server", "--listen", url, "--allow-dir",
             str(Path(synthetic_day).parent), "--quiet", *args],
            stdin=subprocess.DEVNULL, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, env=env or dict(os.environ))
        procs.append(proc)
        return url, proc

    yield start
    for proc in procs:
        if proc.poll() is None:
            proc.kill()
        proc.wait(timeout=10)
        proc.stderr.close()


@pytest.fixture(scope="session")
def paper_quick(tmp_path_factory, data_dir):
    """The README's main command, ``torchrl-atc paper --quick`` (what ``make demo`` runs), run
    once: (its out folder, its results.json, what it printed). Its runs (kbsf/, ppo/, ddmarl/,
    ensemble/, ensemble_taught/ of medium fuel) are the quick runs every test of a trained method reads."""
    import contextlib
    import io
    import json

    from torchrl_atc.cli.main import main

    out = tmp_path_factory.mktemp("paper")
    printed = io.StringIO()
    with contextlib.redirect_stdout(printed):
        assert main(["paper", "--quick", "--out", str(out)]) == 0
    return out, json.loads((out / "results.json").read_text()), printed.getvalue()


@pytest.fixture(scope="session")
def trained(paper_quick):
    """The quick runs, laid out as the recipes write logs/ (kbsf/, ppo/, ddmarl/, ensemble/,
    ensemble_taught/), and each run's summary.json by method."""
    import json

    from torchrl_atc.training.checkpoint import RunDir

    out, _, _ = paper_quick
    return out, {method: json.loads(RunDir(out, method, "medium").summary.read_text())
                 for method in ("kbsf", "ppo", "ddmarl", "ensemble", "ensemble_taught")}

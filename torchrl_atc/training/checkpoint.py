"""Where a training run keeps its files, and the one way they are written and read.

A run of one method on one reward preset lives in ``<root>/<method>/<preset>/``
(:class:`RunDir`): ``checkpoint.pt`` for the PPO-trained methods, ``kbsf.pt`` and
``grid.json`` for KBSF, ``summary.json``, and TorchRL's logger output under ``<method>/``.
Recipes write there, and evaluation, the ensemble and the training curves read from there
through the same object, so the layout is defined here only.

Every file is tensors and plain values (``torch.load(weights_only=True)``), written
atomically: a run killed mid-write leaves the previous file, never half of one.
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch
from torchrl.envs import ObservationNorm


@dataclass(frozen=True)
class RunDir:
    """The folder of one training run: ``<root>/<method>/<preset>/``."""

    root: Path
    method: str
    preset: str

    def __post_init__(self):
        object.__setattr__(self, "root", Path(self.root))

    @property
    def path(self) -> Path:
        return self.root / self.method / self.preset

    @property
    def checkpoint(self) -> Path:
        """A PPO-trained method's models, optimiser, observation norms and counters."""
        return self.path / "checkpoint.pt"

    @property
    def policy(self) -> Path:
        """KBSF's fitted policy (:class:`~torchrl_atc.modules.kbsf.KBSFPolicy` state)."""
        return self.path / "kbsf.pt"

    @property
    def grid(self) -> Path:
        """KBSF's kernel-width search: each width's validation score."""
        return self.path / "grid.json"

    @property
    def summary(self) -> Path:
        return self.path / "summary.json"

    def create(self) -> "RunDir":
        self.path.mkdir(parents=True, exist_ok=True)
        return self

    def logger(self, kind: str = "csv"):
        """A TorchRL logger writing under this run: one of
        :data:`~torchrl_atc.training.metrics.LOGGERS`, through
        :func:`torchrl.record.loggers.get_logger` (an error first if its package is missing)."""
        from torchrl.record.loggers import get_logger

        from torchrl_atc.training.metrics import check_logger

        check_logger(kind)
        return get_logger(kind, logger_name=str(self.path), experiment_name=self.method)

    def scalars(self, name: str) -> np.ndarray | None:
        """[n, 2] (step, value) rows that the CSV logger wrote for ``name``, or None."""
        path = self.path / self.method / "scalars" / f"{name}.csv"
        return np.loadtxt(path, delimiter=",", ndmin=2) if path.exists() else None

    def write_summary(self, summary: dict) -> None:
        self.summary.write_text(json.dumps(summary, indent=2))


def train_command(method: str, preset: str, path: Path) -> str:
    """The command that writes ``path``, a run file of ``method`` on ``preset``; a file outside
    the layout of :class:`RunDir` (a sub-policy an ensemble was given) is only named."""
    if path.parent.name != preset or path.parent.parent.name != method:
        return f"a {method} run's file, outside the runs layout"
    return f"torchrl-atc train {method} --reward {preset} --runs {path.parents[2]}"


def require_runs(files: list[tuple[Path, str, str]]) -> None:
    """Raise one error naming every missing one of ``files`` ((path, the method whose run
    writes it, its preset), in the order to train them), each with the command that writes it."""
    missing = dict.fromkeys(f"{path} ({train_command(method, preset, Path(path))})"
                            for path, method, preset in files if not Path(path).is_file())
    if missing:
        raise FileNotFoundError(f"missing trained runs, to train in this order: {'; '.join(missing)}")


def save(state: dict, path: str | Path) -> None:
    """Write ``state`` (tensors and plain values only) to ``path`` atomically."""
    path = Path(path)
    tmp = path.with_name(path.name + ".tmp")
    torch.save(state, tmp)
    tmp.replace(path)


def load(path: str | Path) -> dict:
    """A state written by :func:`save` (nothing is unpickled but tensors and plain values)."""
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"no checkpoint at {path}: train the method first (its recipe writes it there)")
    return torch.load(path, weights_only=True, map_location="cpu")  # a GPU run's checkpoint loads anywhere


def norms_state(norms: list[ObservationNorm]) -> list[dict]:
    """The observation norms of a run as transform state dicts, for :func:`save`."""
    return [norm.state_dict() for norm in norms]


def norms_from_state(states: list[dict], keys: list[tuple]) -> list[ObservationNorm]:
    """The observation norms :func:`norms_state` saved, on ``(in_key, out_key)`` pairs."""
    if len(states) != len(keys):
        raise ValueError(f"the checkpoint has {len(states)} observation norms, the method needs {len(keys)}")
    norms = []
    for state, (in_key, out_key) in zip(states, keys):
        norm = ObservationNorm(loc=state["loc"].clone(), scale=state["scale"].clone(), in_keys=[in_key],
                               out_keys=[out_key], standard_normal=True)
        norm.load_state_dict(state)
        norms.append(norm)
    return norms

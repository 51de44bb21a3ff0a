"""Where a learner runs: ``--device auto|cpu|cuda`` of the training recipes."""

from __future__ import annotations

import torch

DEVICES = ("auto", "cpu", "cuda")


def learner_device(name: str) -> torch.device:
    """``auto``: the first CUDA device when one is present, else the CPU; ``cuda`` without
    one is a one-line error (before any work)."""
    if name not in DEVICES:
        raise ValueError(f"device must be one of {', '.join(DEVICES)}, got {name!r}")
    if name == "auto":
        return torch.device("cuda" if torch.cuda.is_available() else "cpu")
    if name == "cuda" and not torch.cuda.is_available():
        raise ValueError("--device cuda: this machine has no CUDA device torch can use "
                         f"(torch {torch.__version__}); use --device cpu or auto")
    return torch.device(name)

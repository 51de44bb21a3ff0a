"""TorchRL's Ray collector over simulator servers on tcp (needs the optional ``ray`` extra)."""

import importlib.util
import runpy
import sys

import pytest

pytestmark = [
    pytest.mark.slow,
    pytest.mark.skipif(importlib.util.find_spec("ray") is None, reason="ray is not installed (pip install -e '.[ray]')"),
]


def test_ray_collector_recipe_collects_from_two_tcp_servers(capsys, monkeypatch):
    monkeypatch.setattr(sys, "argv", ["collect_ray.py", "--workers", "2", "--frames", "100", "--frames-per-batch", "50"])
    with pytest.raises(SystemExit) as exit_:
        runpy.run_path("recipes/collect_ray.py", run_name="__main__")
    assert exit_.value.code == 0
    out = capsys.readouterr().out
    assert "100 steps" in out and "from 2 servers" in out

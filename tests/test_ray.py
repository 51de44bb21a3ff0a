"""TorchRL's Ray collector over simulator servers on tcp (needs the optional ``ray`` extra)."""

import importlib.util

import pytest

pytestmark = [
    pytest.mark.slow,
    pytest.mark.skipif(importlib.util.find_spec("ray") is None, reason="ray is not installed (pip install -e '.[ray]')"),
]


def test_ray_collector_recipe_collects_from_two_tcp_servers(capsys):
    from torchrl_atc.recipes import collect_ray

    assert collect_ray.main(["--workers", "2", "--frames", "100", "--frames-per-batch", "50"]) == 0
    out = capsys.readouterr().out
    assert "100 steps" in out and "from 2 servers" in out

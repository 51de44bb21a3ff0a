"""``training.jobs``: what ``paper --jobs`` and ``evaluate --jobs`` run at once."""

import os

import pytest

from torchrl_atc.training.jobs import run_all


def test_tasks_run_two_at_once_each_after_those_it_needs(tmp_path, capsys):
    from jobs_tasks import task as fn

    def task(name, needs=(), fail=False, seconds=0.5):
        return fn, (tmp_path, name, needs, fail, seconds), needs

    done = run_all({"ppo": task("ppo"), "kbsf": task("kbsf"), "ddmarl": task("ddmarl"),
                    "ensemble": task("ensemble", ("kbsf", "ppo"))}, 2)
    assert {name: d["name"] for name, d in done.items()} == {n: n for n in ("ppo", "kbsf", "ddmarl", "ensemble")}
    assert len({d["pid"] for d in done.values()} - {os.getpid()}) == 2  # two processes of their own
    assert {d["threads"] for d in done.values()} == {1}  # one torch thread each
    lines = {d["pid"]: d["line"] for d in done.values()}
    assert sorted(lines.values()) == [(1, False), (2, False)]  # each worker's bars on a line of their
    # own (0 is this process's) and cleared when they end
    # a failure starts nothing more, lets the one running end, and is raised here, said at once
    with pytest.raises(RuntimeError, match="^broken: failed$"):
        run_all({"broken": task("broken", fail=True), "running": task("running", seconds=3),
                 "queued": task("queued")}, 2)
    assert (tmp_path / "running").exists() and not (tmp_path / "queued").exists()
    assert "broken failed: broken: failed; waiting for running to end\n" in capsys.readouterr().err
    with pytest.raises(ValueError, match="^'a' needs b, which is not listed before it$"):
        run_all({"a": task("a", ("b",)), "b": task("b")}, 2)  # never waits for ever
    # one at a time: in this process, in the order given, and a failure is raised the same way
    assert [d["pid"] for d in run_all({"c": task("c"), "d": task("d", ("c",))}, 1).values()] == [os.getpid()] * 2
    with pytest.raises(RuntimeError, match="^alone: failed$"):
        run_all({"alone": task("alone", fail=True), "after": task("after")}, 1)
    assert not (tmp_path / "after").exists()
    with pytest.raises(ValueError, match="^jobs must be at least 1, got 0$"):
        run_all({"c": task("c")}, 0)

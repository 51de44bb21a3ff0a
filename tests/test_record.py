"""MCAP rollout logs: round trip, Foxglove's schemas, a killed writer, inspect and plot."""

import json
import signal
import subprocess
import sys
import time

import pytest
import torch
import torchrl

from torchrl_atc.cli.logs_cmd import summarise
from torchrl_atc.cli.main import main as cli
from torchrl_atc.envs import ATCEnv
from torchrl_atc.evaluation import fly_days
from torchrl_atc.modules.reference import LocalSearch
from torchrl_atc.record import RolloutRecorder, kbsf_transitions, read_records, read_steps
from torchrl_atc.record.mcap_log import DECIMALS


@pytest.fixture(scope="module")
def recorded(tmp_path_factory):
    path = tmp_path_factory.mktemp("rec") / "run.mcap"
    env = ATCEnv("elsa", split="validation", scenarios=[0, 1], num_scenarios=2, backend="inproc", lookahead=True)
    with RolloutRecorder(path, {"policy": "local_search", "seed": 0, "source": env.layout["source"]}) as rec:
        scores = fly_days(env, LocalSearch(), seed=0, recorder=rec)
    env.close()
    return path, scores


def test_a_recorded_rollout_reads_back(recorded):
    path, scores = recorded
    metadata, messages = read_records(path)
    assert metadata["policy"] == "local_search" and metadata["seed"] == 0
    assert metadata["versions"]["torchrl"] == torchrl.__version__
    assert {m[1] for m in messages} == {"torchrl_atc.Step", "foxglove.GeoJSON"}
    steps = read_steps(path)
    assert sorted(steps) == scores.scenario.tolist()
    for b, scenario in enumerate(scores.scenario.tolist()):
        seq = steps[scenario]
        assert sum(len(st) for st in seq) == scores.aircraft_steps[b]
        assert sum(st["reward"].double().sum() for st in seq) == pytest.approx(scores.reward[b].item(), rel=1e-6)
        assert sum(int(st["conflict"].sum()) for st in seq) == scores.conflicts[b]
        actions = torch.bincount(torch.cat([st["action"] for st in seq]), minlength=3)
        assert torch.equal(actions, scores.actions[b])
    collections = [json.loads(m[3]["geojson"]) for m in messages if m[1] == "foxglove.GeoJSON"]
    assert all(g["type"] == "FeatureCollection" for g in collections)
    geo = next(g for g in collections if g["features"])
    lon, lat = geo["features"][0]["geometry"]["coordinates"]
    assert 5 < lon < 21 and 35 < lat < 49  # the Rome ACC, in degrees


def test_recorded_numbers_keep_their_stated_resolution(tmp_path):
    env = ATCEnv("elsa", split="validation", scenarios=[0], backend="inproc")
    td = env.reset()
    for _ in range(120):  # into the busy hours
        td = env.rand_step(td)["next"]
    td = env.rand_step(td)
    env.close()
    with RolloutRecorder(tmp_path / "one.mcap", {}) as rec:
        rec.record(td)
    (step,) = read_steps(tmp_path / "one.mcap")[0]
    slot = step["slot"]
    assert len(slot) > 10  # enough aircraft airborne to mean something
    for name, value in (("local", td["aircraft", "local"][0, slot]), ("neighbours", td["aircraft", "neighbours"][0, slot]),
                        ("reward_terms", td["next", "aircraft", "reward_terms"][0, slot])):
        half_unit = 0.5 * 10.0 ** -torch.tensor(DECIMALS[name], dtype=torch.float64)
        error = (step[name].double() - value.double()).abs()
        assert (error <= half_unit + 1e-6 * value.double().abs()).all(), name
    assert torch.equal(step["grids"], td["aircraft", "grids"][0, slot])


def test_recorded_transitions_feed_kbsf(recorded):
    path, scores = recorded
    samples = kbsf_transitions(path)
    last = sum(len(seq[-1]) for seq in read_steps(path).values())
    assert len(samples) == scores.aircraft_steps.sum() - last  # every step but each day's last
    assert samples.state.shape[1] == 7 + 4 * 3 and samples.terminal.any()
    assert (samples.next_state[samples.terminal] == 0).all()


def test_inspect_and_plot(recorded, tmp_path, capsys):
    path, scores = recorded
    summary = summarise(str(path))
    assert summary["messages"] == 2 * sum(s["steps"] for s in summary["scenarios"].values())
    assert summary["first_time"].startswith("2010-05-0")
    assert cli(["logs", "inspect", str(path), "--json"]) == 0
    assert json.loads(capsys.readouterr().out)["run"]["policy"] == "local_search"
    png = tmp_path / "tracks.png"
    assert cli(["logs", "plot", str(path), "--out", str(png)]) == 0
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n" and png.stat().st_size > 10_000


WRITER = """
import sys, time
from torchrl_atc.envs import ATCEnv
from torchrl_atc.record import RolloutRecorder
env = ATCEnv("elsa", split="validation", scenarios=[0], backend="inproc")
rec = RolloutRecorder(sys.argv[1], {"policy": "random"}, chunk_size=16 * 1024)
td = env.reset()
for step in range(10_000):
    td = env.rand_step(td)
    rec.record(td)
    td = td["next"]
    if step == 120:
        print("ready", flush=True)
"""


def test_a_killed_writer_leaves_a_readable_file(tmp_path):
    path = tmp_path / "killed.mcap"
    proc = subprocess.Popen([sys.executable, "-c", WRITER, str(path)], stdout=subprocess.PIPE, text=True)
    try:
        assert proc.stdout.readline().strip() == "ready"
        time.sleep(0.5)
    finally:
        proc.send_signal(signal.SIGKILL)
        proc.wait(timeout=10)
    steps = read_steps(path)[0]
    assert len(steps) >= 100  # everything up to the last complete chunk
    times = [st["time_s"][0].item() for st in steps if len(st)]
    assert times == sorted(times)

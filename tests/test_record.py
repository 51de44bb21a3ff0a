"""MCAP rollout logs: round trip, Foxglove's schemas, presets on their own topics, a killed
writer, inspect, plot and animate."""

import hashlib
import json
import signal
import subprocess
import sys
import time

import numpy as np
import pytest
import torch
import torchrl
from mcap.reader import make_reader
from PIL import Image
from pixels import share

from torchrl_atc.cli.logs_cmd import summarise
from torchrl_atc.cli.main import main as cli
from torchrl_atc.envs import ATCEnv
from torchrl_atc.evaluation import fly_days
from torchrl_atc.keys import (ACTIONS, EVENTS, GRID_COUNTS, LOCAL, LOCAL_FEATURES, NEIGHBOUR_FEATURES, NEIGHBOURS,
                              REWARD_TERM_VALUES)
from torchrl_atc.maps import CONFLICT, LAND, SEA
from torchrl_atc.modules.kbsf import KBSF_FEATURES
from torchrl_atc.modules.reference import ConstantAction, LocalSearch
from torchrl_atc.record import LogDamageWarning, RolloutRecorder, kbsf_transitions, read_log, read_records, read_steps
from torchrl_atc.record.figures import day_title
from torchrl_atc.record.mcap_log import GEOJSON_SCHEMA, decimals
from torchrl_atc.record.traffic import read_day


@pytest.fixture(scope="module")
def recorded(tmp_path_factory, synthetic_day):
    """Local search's days of two validation scenarios, recorded under "medium"."""
    path = tmp_path_factory.mktemp("rec") / "run.mcap"
    env = ATCEnv(synthetic_day, split="validation", scenarios=[0, 1], num_scenarios=2, backend="inproc", lookahead=True)
    with RolloutRecorder(path, {"policy": "local_search", "seed": 0, "source": env.layout["source"],
                                "flights": env.layout["flights"]}) as rec:
        scores = fly_days(env, LocalSearch(), seed=0, on_step=lambda td: rec.record(td, preset="medium"))
    env.close()
    return path, scores


def test_a_recorded_rollout_reads_back(recorded):
    path, scores = recorded
    metadata, messages = read_records(path)
    assert metadata["policy"] == "local_search" and metadata["seed"] == 0
    assert metadata["versions"]["torchrl"] == torchrl.__version__
    assert {m[1] for m in messages} == {"torchrl_atc.Step", "foxglove.GeoJSON"}
    steps = read_steps(path)
    assert sorted(steps) == [("medium", s) for s in scores.scenario.tolist()]
    conflict = EVENTS.index("conflict")
    for b, scenario in enumerate(scores.scenario.tolist()):
        seq = steps["medium", scenario]
        assert sum(len(st) for st in seq) == scores.aircraft_steps[b]
        assert sum(st["reward"].double().sum() for st in seq) == pytest.approx(scores.reward[b].item(), rel=1e-6)
        assert sum(int(st["events"][:, conflict].sum()) for st in seq) == scores.event("conflict")[b] > 0
        actions = torch.bincount(torch.cat([st["action"] for st in seq]), minlength=len(ACTIONS))
        assert torch.equal(actions, scores.actions[b])
    collections = [json.loads(m[3]["geojson"]) for m in messages if m[1] == "foxglove.GeoJSON"]
    assert all(g["type"] == "FeatureCollection" for g in collections)
    geo = next(g for g in collections if g["features"])
    lon, lat = geo["features"][0]["geometry"]["coordinates"]
    assert 5 < lon < 15 and 39 < lat < 47  # the synthetic day's box around 43°N 10°E, in degrees
    assert sum(f["properties"]["conflict"] for g in collections for f in g["features"]) == scores.event("conflict").sum()


FOXGLOVE_GEOJSON_SHA256 = "abb4c1e7ef3a3a656df58e97d61c56aa9c21a821c208efac1bc7bee00950ae1b"
"""sha256 of schemas/jsonschema/GeoJSON.json as @foxglove/schemas 2.1.0 publishes it (see
torchrl_atc/record/foxglove/README.md)."""


def test_logs_embed_foxglove_s_own_geojson_schema_byte_for_byte(recorded):
    path, _ = recorded
    assert hashlib.sha256(GEOJSON_SCHEMA).hexdigest() == FOXGLOVE_GEOJSON_SHA256
    assert json.loads(GEOJSON_SCHEMA)["title"] == "foxglove.GeoJSON"
    with open(path, "rb") as f:
        schemas = {s.name: s for s in make_reader(f).get_summary().schemas.values()}
    assert schemas["foxglove.GeoJSON"].encoding == "jsonschema"
    assert schemas["foxglove.GeoJSON"].data == GEOJSON_SCHEMA


def test_every_recorded_name_has_a_resolution_from_its_unit():
    assert [decimals(n) for n in ("lat_rad", "speed_mps", "distance_m", "lateness_s", "heading_sin", "conflict")] == [
        7, 2, 0, 1, 4, 0]
    for name in (*LOCAL_FEATURES, *NEIGHBOUR_FEATURES, *EVENTS):
        decimals(name)  # every declared name ends with a unit the recorder knows, or is a count
    with pytest.raises(ValueError, match="'bearing_deg'.*knows no unit 'deg'"):
        decimals("bearing_deg")


def test_recorded_numbers_keep_their_stated_resolution(tmp_path, synthetic_day):
    env = ATCEnv(synthetic_day, split="validation", scenarios=[0], backend="inproc")
    td = env.reset()
    for _ in range(40):  # into the busy hours
        td = env.rand_step(td)["next"]
    td = env.rand_step(td)
    env.close()
    with RolloutRecorder(tmp_path / "one.mcap", {}) as rec:
        rec.record(td, preset="medium")
    (step,) = read_steps(tmp_path / "one.mcap")["medium", 0]
    slot = step["slot"]
    assert len(slot) >= 3  # enough aircraft airborne to mean something
    for name, value, names in (("local", td[LOCAL][0, slot], LOCAL_FEATURES),
                               ("neighbours", td[NEIGHBOURS][0, slot], NEIGHBOUR_FEATURES),
                               ("reward_terms", td["next", *REWARD_TERM_VALUES][0, slot], None)):
        places = [decimals(n) for n in names] if names else [6] * value.shape[-1]
        half_unit = 0.5 * 10.0 ** -torch.tensor(places, dtype=torch.float64)
        error = (step[name].double() - value.double()).abs()
        assert (error <= half_unit + 1e-6 * value.double().abs()).all(), name
    assert torch.equal(step["grids"], td[GRID_COUNTS][0, slot])


def test_two_presets_never_share_a_topic_and_read_back_apart(tmp_path, synthetic_day):
    path = tmp_path / "presets.mcap"
    days = {}
    with RolloutRecorder(path, {"policy": "speed_up"}) as rec:
        for preset in ("high", "low"):
            env = ATCEnv(synthetic_day, split="test", scenarios=[0], backend="inproc", reward=preset)
            days[preset] = fly_days(env, ConstantAction(2), seed=0, on_step=lambda td, p=preset: rec.record(td, p))
            env.close()
    _, messages = read_records(path)
    topics = {p: {m[0] for m in messages if m[4]["preset"] == p} for p in days}
    assert topics["high"] and topics["low"] and not topics["high"] & topics["low"]
    assert topics["high"] == {"/high/step/0", "/high/traffic/0"}
    steps = read_steps(path)
    assert sorted(steps) == [("high", 0), ("low", 0)]
    for preset, scores in days.items():  # each day reads back whole and alone: its own reward
        total = sum(st["reward"].double().sum() for st in steps[preset, 0])
        assert total == pytest.approx(scores.reward[0].item(), rel=1e-6)
    assert days["high"].reward[0] < days["low"].reward[0]  # fuel is dearer in "high": the days differ
    # KBSF transitions pair states within one day: as many as both days' transitions but each day's last step
    samples = kbsf_transitions(path)
    assert len(samples) == sum(s.aircraft_steps.sum() for s in days.values()) - sum(len(steps[d][-1]) for d in steps)


def test_recorded_transitions_feed_kbsf(recorded):
    path, scores = recorded
    samples = kbsf_transitions(path)
    last = sum(len(seq[-1]) for seq in read_steps(path).values())
    assert len(samples) == scores.aircraft_steps.sum() - last  # every step but each day's last
    assert samples.state.shape[1] == len(KBSF_FEATURES) and samples.terminal.any()
    assert (samples.next_state[samples.terminal] == 0).all()


def test_inspect_and_plot(recorded, tmp_path, capsys):
    path, scores = recorded
    summary = summarise(str(path))
    assert summary["messages"] == 2 * sum(s["steps"] for s in summary["scenarios"].values())
    assert summary["log"].startswith("run.mcap: complete, ") and summary["integrity"]["clean"]
    steps = read_steps(path)
    for scenario, day in summary["scenarios"].items():  # the figures of the payloads, as the TensorDicts give them
        preset, index = scenario.split("/")
        seq = steps[preset, int(index)]
        assert day["steps"] == len(seq)
        assert day["flights"] == len(set(torch.cat([st["flight"] for st in seq]).tolist()))
        assert day["conflict_aircraft_steps"] == sum(int((st["events"][:, EVENTS.index("conflict")] > 0).sum())
                                                     for st in seq)
        reward = sum(st["reward"].double().sum().item() for st in seq)
        assert day["reward_per_aircraft"] == pytest.approx(scores.per_aircraft(int(summary["run"]["flights"]))[
            scores.scenario.tolist().index(int(index))].item(), rel=1e-6)  # evaluate's figure, not one of its own
        assert day["flights"] <= int(summary["run"]["flights"])
    assert summary["first_time"].startswith("2010-05-0")
    assert sorted(summary["scenarios"]) == [f"medium/{s}" for s in sorted(scores.scenario.tolist())]
    assert cli(["logs", "inspect", str(path), "--json"]) == 0
    assert json.loads(capsys.readouterr().out)["run"]["policy"] == "local_search"
    png = tmp_path / "tracks.png"
    assert cli(["logs", "plot", str(path), "--out", str(png)]) == 0
    with Image.open(png) as im:
        img = np.asarray(im.convert("RGB"))
    assert share(img, LAND) > 0.1 and share(img, SEA) > 0.1 and share(img, CONFLICT) > 0  # a map, conflicts marked
    assert cli(["logs", "plot", str(path), "--preset", "low"]) == 2  # a preset that was not recorded
    assert "no day recorded for preset low" in capsys.readouterr().err


@pytest.fixture(scope="module")
def unordered(tmp_path_factory, synthetic_day):
    """A short log of days recorded out of order (scenarios 10 and 2 under "medium", then 0
    under "high"), 50 steps each, without run metadata (as an old log may be)."""
    path = tmp_path_factory.mktemp("unordered") / "days.mcap"
    with RolloutRecorder(path, {}) as rec:
        for preset, scenarios in (("medium", [10, 2]), ("high", [0])):
            env = ATCEnv(synthetic_day, split="validation", scenarios=scenarios, num_scenarios=len(scenarios),
                         backend="inproc", reward=preset)
            td = env.reset()
            for _ in range(50):  # into the busy hours
                td = env.rand_step(td)
                rec.record(td, preset)
                td = td["next"]
            env.close()
    return path


def test_inspect_lists_the_days_in_order_as_a_table(unordered, capsys):
    assert list(summarise(str(unordered))["scenarios"]) == ["high/0", "medium/2", "medium/10"]
    assert cli(["logs", "inspect", str(unordered)]) == 0
    out = capsys.readouterr().out
    assert "channels    6 (3 step, 3 traffic)" in out and "run         (no run metadata)" in out
    lines = out[out.index("3 days recorded:"):].splitlines()[1:]
    assert lines[0].split() == ["day", "steps", "traffic", "flights", "conflict", "aircraft-steps", "reward", "per",
                                "flight", "seen"]  # no day's flight count in its metadata: not evaluate's figure
    assert [line.split()[0] for line in lines[1:]] == ["high/0", "medium/2", "medium/10"]
    assert [line.split()[1:3] for line in lines[1:]] == [["50", "50"]] * 3
    assert cli(["logs", "inspect", str(unordered), "--json"]) == 0
    assert list(json.loads(capsys.readouterr().out)["scenarios"]) == ["high/0", "medium/2", "medium/10"]


LOOK = """
import sys
from torchrl_atc.cli.logs_cmd import summarise
from torchrl_atc.record.figures import plot_day
from torchrl_atc.record.traffic import read_day
summarise(sys.argv[1])
plot_day(read_day(sys.argv[1]), sys.argv[2])
print(sorted(m for m in ("torch", "tensordict", "torchrl") if m in sys.modules))
"""


def test_looking_into_a_log_imports_no_torch(unordered, tmp_path):
    # logs inspect and plot then start in a fraction of torch's import time
    out = subprocess.run([sys.executable, "-c", LOOK, str(unordered), str(tmp_path / "day.png")], check=True,
                         capture_output=True, text=True).stdout
    assert out.strip() == "[]"


def test_a_day_reads_back_for_its_map(recorded, unordered):
    path, scores = recorded
    steps = read_steps(path)
    day = read_day(path, scenario=int(scores.scenario[1]))
    assert (day.preset, day.metadata["policy"]) == ("medium", "local_search")
    seq = steps["medium", day.scenario]
    assert len(day.time_s) == len(seq) and np.all(np.diff(day.time_s) > 0)
    lat, lon = LOCAL_FEATURES.index("lat_rad"), LOCAL_FEATURES.index("lon_rad")
    for t in (0, len(seq) // 2):
        assert np.array_equal(day.flight[t], seq[t]["flight"].numpy())
        assert np.allclose(day.lat_deg[t], np.degrees(seq[t]["local"][:, lat].double().numpy()), atol=1e-5)
        assert np.allclose(day.lon_deg[t], np.degrees(seq[t]["local"][:, lon].double().numpy()), atol=1e-5)
    conflicts = sum(int(c.sum()) for c in day.conflict)
    assert conflicts == int(scores.event("conflict")[1]) > 0
    assert np.all((0 <= np.concatenate(day.heading_deg)) & (np.concatenate(day.heading_deg) < 360))
    assert day_title(day) == f"local_search · medium preset · scenario {day.scenario}"
    assert day_title(read_day(unordered)) == "unknown policy · high preset · scenario 0"  # no policy recorded
    with pytest.raises(ValueError, match="no day recorded for preset low.*recorded: medium/"):
        read_day(path, preset="low")


def test_animate_writes_a_frame_per_step_on_the_map(unordered, tmp_path, capsys):
    gif = tmp_path / "day.gif"
    assert cli(["logs", "animate", str(unordered), "--scenario", "10", "-o", str(gif), "--every", "7"]) == 0
    assert f"wrote {gif}: 8 frames" in capsys.readouterr().out  # steps 0, 7, ..., 49
    with Image.open(gif) as im:
        assert im.n_frames == 8 and im.size == (720, 600)
        frames = []
        for i in (0, 7):
            im.seek(i)
            frames.append(np.asarray(im.convert("RGB")))
    for frame in frames:
        assert share(frame, LAND) > 0.1 and share(frame, SEA) > 0.1
    assert (frames[0] != frames[1]).any(axis=-1).sum() > 100  # the aircraft moved, the clock went on


WRITER = """
import sys, time
from torchrl_atc.envs import ATCEnv
from torchrl_atc.record import RolloutRecorder
env = ATCEnv(sys.argv[2], split="validation", scenarios=[0], backend="inproc")
rec = RolloutRecorder(sys.argv[1], {"policy": "random"}, chunk_size=8 * 1024)
td = env.reset()
for step in range(80):  # most of the day, then the writer waits to be killed, its file unfinished
    td = env.rand_step(td)
    rec.record(td, "medium")
    td = td["next"]
print("ready", flush=True)
time.sleep(120)
"""


def test_a_killed_writer_leaves_a_readable_file_that_repair_completes(tmp_path, synthetic_day, capsys):
    path = tmp_path / "killed.mcap"
    proc = subprocess.Popen([sys.executable, "-c", WRITER, str(path), synthetic_day], stdout=subprocess.PIPE, text=True)
    try:
        assert proc.stdout.readline().strip() == "ready"
        time.sleep(0.5)
    finally:
        proc.send_signal(signal.SIGKILL)
        proc.wait(timeout=10)
        proc.stdout.close()
    with pytest.warns(LogDamageWarning, match="killed.mcap: cut short"):
        steps = read_steps(path)["medium", 0]
    assert len(steps) >= 60  # everything up to the last complete chunk
    times = [st["time_s"][0].item() for st in steps if len(st)]
    assert times == sorted(times)
    read = read_log(path)
    report = read.report
    assert not report.complete and not report.damage and report.cut_at == path.stat().st_size
    assert report.messages == len(read.messages) and report.messages_lost == 0
    assert sum(m[1] == "torchrl_atc.Step" for m in read.messages) == len(steps)
    with open(path, "rb") as f, pytest.raises(Exception):
        make_reader(f).get_summary()  # no footer: what an indexed reader (Foxglove) cannot open
    assert cli(["logs", "inspect", str(path), "--strict"]) == 1
    assert "cut short at byte" in capsys.readouterr().out
    out = tmp_path / "whole.mcap"
    assert cli(["logs", "repair", str(path), "-o", str(out)]) == 0
    assert f"wrote {out}: {report.messages:,} messages" in capsys.readouterr().out
    with open(out, "rb") as f:
        reader = make_reader(f)
        assert reader.get_summary().statistics.message_count == report.messages
        assert sum(1 for _ in reader.iter_messages()) == report.messages
        assert {c.topic for c in reader.get_summary().channels.values()} == {"/medium/step/0", "/medium/traffic/0"}
    repaired = read_log(out)
    assert repaired.report.clean and repaired.metadata == read.metadata
    assert sorted(repaired.messages, key=lambda m: (m[0], m[2])) == sorted(read.messages, key=lambda m: (m[0], m[2]))

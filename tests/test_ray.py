"""PPO trained over a Ray cluster of two nodes, and TorchRL's Ray collector recipe (needs the
optional ``ray`` extra, which CI installs)."""

import importlib.util

import pytest

pytestmark = pytest.mark.skipif(importlib.util.find_spec("ray") is None,
                                reason="ray is not installed (pip install -e '.[ray]')")


@pytest.fixture
def two_nodes():
    """A local Ray cluster of two nodes of one CPU each: the two collector actors (one CPU
    each) must run on different nodes."""
    import ray
    from ray.cluster_utils import Cluster

    cluster = Cluster(initialize_head=True, head_node_args={"num_cpus": 1, "include_dashboard": False})
    cluster.add_node(num_cpus=1)
    cluster.wait_for_nodes()
    yield cluster
    ray.shutdown()
    cluster.shutdown()


def test_ppo_trains_on_two_ray_nodes_with_the_workers_weights_synchronised(two_nodes, synthetic_day, tmp_path):
    import os

    import ray

    from torchrl_atc.bridge import auth
    from torchrl_atc.recipes import ppo
    from torchrl_atc.training import checkpoint
    from torchrl_atc.training.checkpoint import RunDir

    cfg = ppo.Config(source=synthetic_day, runs=str(tmp_path), backend="ray", workers=2, ray_address=two_nodes.address,
                     frames=480, steps_per_batch=40, scenarios_per_env=3, epochs=1, validation_scenarios=1)
    secrets = {name: os.environ.get(name) for name in (auth.SECRET_ENV, auth.SECRET_FILE_ENV)}
    summary = ppo.train(cfg)
    # the local servers' fresh secret went to them and to the workers only
    assert {name: os.environ.get(name) for name in secrets} == secrets
    assert len([n for n in ray.nodes() if n["Alive"]]) == 2
    assert summary["iterations"] == 2 and summary["frames"] == 480  # each batch: 2 workers × 3 scenarios × 40 steps
    # after every update both workers held exactly the learner's (changed) weights
    assert summary["ray"]["weights_in_sync"] == [True, True]
    assert summary["aircraft_steps"] > 0 and len(summary["ray"]["servers"]) == 2
    assert checkpoint.load(RunDir(tmp_path, "ppo", "medium").checkpoint)["iteration"] == 2
    # a second run in the same Ray session, with servers of another fresh secret, trains too
    again = ppo.train(ppo.Config(**{**cfg.__dict__, "runs": str(tmp_path / "again"), "frames": 240}))
    assert again["ray"]["weights_in_sync"] == [True]


def test_a_ray_run_names_one_server_per_worker(synthetic_day, tmp_path):
    from torchrl_atc.recipes import ppo

    with pytest.raises(ValueError, match="2 servers for 3 workers"):
        ppo.train(ppo.Config(source=synthetic_day, runs=str(tmp_path), backend="ray", workers=3,
                             servers=["tcp://127.0.0.1:1", "tcp://127.0.0.1:2"]))


@pytest.mark.slow
def test_ray_collector_recipe_collects_from_two_tcp_servers(capsys):
    from torchrl_atc.recipes import collect_ray

    assert collect_ray.main(["--workers", "2", "--frames", "100", "--frames-per-batch", "50"]) == 0
    out = capsys.readouterr().out
    assert "100 steps" in out and "from 2 servers" in out

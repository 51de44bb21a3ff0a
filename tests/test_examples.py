"""examples/: TorchRL's multi-agent PPO recipe adapted to ATCEnv, and KBSF on CartPole, train for real."""

import math
import runpy
from pathlib import Path

import pytest
import torch

EXAMPLES = Path(__file__).resolve().parents[1] / "examples"


@pytest.mark.parametrize("variant", [[], ["--ippo"]], ids=["mappo", "ippo"])
def test_mappo_ippo_example_trains_and_logs(synthetic_day, tmp_path, variant):
    main = runpy.run_path(str(EXAMPLES / "mappo_ippo.py"))["main"]
    args = ["--source", synthetic_day, "--iters", "3", "--num-scenarios", "2", "--frames-per-batch", "60",
            "--max-steps", "30", "--minibatch-size", "20", "--epochs", "2", "--log-dir", str(tmp_path), *variant]
    torch.manual_seed(0)
    out = main(args)
    history = out["history"]
    assert len(history) == 3
    assert all(math.isfinite(row["eval/reward_per_aircraft"]) and row["eval/reward_per_aircraft"] < 0 for row in history)
    assert all(math.isfinite(row["train/loss_critic"]) and row["train/grad_norm"] > 0 for row in history)
    logged = list(tmp_path.rglob("reward_per_aircraft.csv"))
    assert {p.parent.name for p in logged} == {"train", "eval"}
    assert all(len(p.read_text().splitlines()) == 3 for p in logged)  # one row per iteration


def test_kbsf_learns_cartpole_through_torchrls_gym_env():
    # KBSF's modules on an env that is not ATCEnv: only their keys change (examples/kbsf_cartpole.py)
    main = runpy.run_path(str(EXAMPLES / "kbsf_cartpole.py"))["main"]
    out = main(["--samples", "10000", "--states", "200", "--episodes", "5", "--seed", "0"])
    scores = out["scores"]
    assert max(v for k, v in scores.items() if k != "random") > 3 * scores["random"]  # random: ~22 steps up
    make_env = runpy.run_path(str(EXAMPLES / "kbsf_cartpole.py"))["make_env"]
    env = make_env(7)
    rollout = env.rollout(50, out["policy"])  # a TensorDictModule that writes the action's index
    assert rollout["action"].dtype == torch.int64 and set(rollout["action"].tolist()) <= {0, 1}
    env.close()


def _q_network(env, annealing_steps: int):
    """TorchRL's value-based multi-agent recipes' Q-network over ("agents", "observation") (shared
    parameters, greedy values and actions by QValueModule) and its ε-greedy explorer."""
    from tensordict.nn import TensorDictModule, TensorDictSequential
    from torch import nn
    from torchrl.modules import EGreedyModule, MultiAgentMLP, QValueModule, SafeSequential

    net = MultiAgentMLP(n_agent_inputs=env.observation_spec["agents", "observation"].shape[-1],
                        n_agent_outputs=env.full_action_spec["agents", "action"].space.n, n_agents=env.n_agents,
                        centralised=False, share_params=True, depth=2, num_cells=64, activation_class=nn.Tanh)
    module = TensorDictModule(net, in_keys=[("agents", "observation")], out_keys=[("agents", "action_value")])
    value_module = QValueModule(action_value_key=("agents", "action_value"),
                                out_keys=[env.action_key, ("agents", "action_value"), ("agents", "chosen_action_value")],
                                spec=env.full_action_spec_unbatched, action_space=None)
    qnet = SafeSequential(module, value_module)
    explore = TensorDictSequential(qnet, EGreedyModule(eps_init=0.3, eps_end=0, annealing_num_steps=annealing_steps,
                                                       action_key=env.action_key, spec=env.full_action_spec_unbatched))
    return qnet, explore


def _train_q(env, explore, loss_module, total_frames: int, prepare=None) -> list[float]:
    """The recipes' loop: batches of 60 frames into a replay buffer (``prepare`` edits each first),
    3 minibatches of 20 per batch, a soft target update after each, ε annealed per batch; the losses."""
    from torchrl.collectors import Collector
    from torchrl.data import LazyTensorStorage, SamplerWithoutReplacement, TensorDictReplayBuffer
    from torchrl.objectives import SoftUpdate, ValueEstimators

    loss_module.make_value_estimator(ValueEstimators.TD0, gamma=0.99)
    updater = SoftUpdate(loss_module, eps=0.95)
    optim = torch.optim.Adam(loss_module.parameters(), 1e-3)
    collector = Collector(env, explore, frames_per_batch=60, total_frames=total_frames,
                          auto_register_policy_transforms=False)
    buffer = TensorDictReplayBuffer(storage=LazyTensorStorage(60), sampler=SamplerWithoutReplacement(), batch_size=20)
    losses = []
    for data in collector:
        if prepare is not None:
            prepare(data)
        buffer.extend(data.reshape(-1))
        for _ in range(3):
            loss = loss_module(buffer.sample())["loss"]
            loss.backward()
            optim.step()
            optim.zero_grad()
            updater.step()
            losses.append(loss.item())
        explore[1].step(frames=data.numel())
        collector.update_policy_weights_()
    collector.shutdown()
    env.close()
    return losses


def test_torchrls_value_based_marl_pieces_train_on_atcenv(synthetic_day):
    # TorchRL's IQL (sota-implementations/multiagent/iql.py) built from its public pieces on
    # ATCEnv(group="agents"): the same keys as on VMAS; only the recipe's DoneTransform goes
    # (ATCEnv's per-aircraft done keys are already there). DQNLoss has no mask: padded slots,
    # all zeros, are fitted too, towards the zero reward they get
    from torchrl.objectives import DQNLoss

    from torchrl_atc.envs import ATCEnv

    torch.manual_seed(0)
    env = ATCEnv(synthetic_day, split="train", num_scenarios=2, max_steps=30, backend="inproc", group="agents")
    qnet, explore = _q_network(env, annealing_steps=120)
    loss_module = DQNLoss(qnet, delay_value=True)
    loss_module.set_keys(action_value=("agents", "action_value"), action=env.action_key,
                         value=("agents", "chosen_action_value"), reward=env.reward_key, done=("agents", "done"),
                         terminated=("agents", "terminated"))
    losses = _train_q(env, explore, loss_module, total_frames=180)
    assert len(losses) == 9 and all(math.isfinite(v) and v > 0 for v in losses)


def test_torchrls_continuous_mappo_pieces_train_on_atcenv(synthetic_day):
    # TorchRL's MAPPO recipe as published, continuous: a TanhNormal actor over ATCEnv's bounded
    # speed change (continuous_actions=True), keys under "agents"; the recipe's DoneTransform goes
    # (ATCEnv has per-aircraft done keys) and the loss masks the padded slots
    from tensordict.nn import TensorDictModule
    from tensordict.nn.distributions import NormalParamExtractor
    from torch import nn
    from torchrl.collectors import Collector
    from torchrl.envs.utils import check_env_specs
    from torchrl.modules import MultiAgentMLP, ProbabilisticActor, TanhNormal, ValueOperator
    from torchrl.objectives import ClipPPOLoss, ValueEstimators

    from torchrl_atc.envs import ATCEnv

    torch.manual_seed(0)
    env = ATCEnv(synthetic_day, split="train", num_scenarios=2, max_steps=30, continuous_actions=True, group="agents")
    check_env_specs(env)  # over the spawned server: float actions cross the bridge
    width = env.full_action_spec[env.action_key].shape[-1]  # the recipe's env.action_spec.shape[-1] (a leaf there)
    assert width == 1 and env.full_action_spec["agents", "action"].space.high.max() == 1
    actor_net = nn.Sequential(
        MultiAgentMLP(n_agent_inputs=env.observation_spec["agents", "observation"].shape[-1],
                      n_agent_outputs=2 * width, n_agents=env.n_agents, centralised=False,
                      share_params=True, depth=2, num_cells=64, activation_class=nn.Tanh),
        NormalParamExtractor())
    policy = ProbabilisticActor(
        TensorDictModule(actor_net, in_keys=[("agents", "observation")], out_keys=[("agents", "loc"), ("agents", "scale")]),
        spec=env.full_action_spec_unbatched, in_keys=[("agents", "loc"), ("agents", "scale")], out_keys=[env.action_key],
        distribution_class=TanhNormal, return_log_prob=True,
        distribution_kwargs={"low": env.full_action_spec_unbatched["agents", "action"].space.low,
                             "high": env.full_action_spec_unbatched["agents", "action"].space.high})
    critic = ValueOperator(MultiAgentMLP(n_agent_inputs=env.observation_spec["agents", "observation"].shape[-1],
                                         n_agent_outputs=1, n_agents=env.n_agents, centralised=True, share_params=True,
                                         depth=2, num_cells=64, activation_class=nn.Tanh),
                           in_keys=[("agents", "observation")])
    loss = ClipPPOLoss(actor_network=policy, critic_network=critic, clip_epsilon=0.2, normalize_advantage=False)
    loss.set_keys(reward=env.reward_key, action=env.action_key, done=("agents", "done"),
                  terminated=("agents", "terminated"))
    loss.loss_mask_key = ("agents", "mask")
    loss.make_value_estimator(ValueEstimators.GAE, gamma=0.99, lmbda=0.9)
    optim = torch.optim.Adam(loss.parameters(), 3e-4)
    collector = Collector(env, policy, frames_per_batch=60, total_frames=120, auto_register_policy_transforms=False)
    seen = []
    for data in collector:
        with torch.no_grad():
            loss.value_estimator(data, params=loss.critic_network_params, target_params=loss.target_critic_network_params)
        values = loss(data.reshape(-1))
        total = values["loss_objective"] + values["loss_critic"] + values["loss_entropy"]
        total.backward()
        optim.step()
        optim.zero_grad()
        actions = data["agents", "action"][data["agents", "mask"]]
        seen.append((total.item(), actions.abs().max().item(), actions.std().item()))
        collector.update_policy_weights_()
    collector.shutdown()
    env.close()
    assert all(math.isfinite(t) and 0 < peak <= 1 and spread > 0 for t, peak, spread in seen)  # real, bounded changes


@pytest.mark.parametrize("mixer_type", ["qmix", "vdn"])
def test_torchrls_qmix_vdn_recipe_runs_on_atcenv_as_published(synthetic_day, mixer_type):
    # TorchRL's qmix_vdn.py (sota-implementations/multiagent/) line for line but Hydra, with
    # ATCEnv(group="agents") in VmasEnv's place: a team value over the slots, mixed from the
    # agents' chosen values, trained on the root reward and done (no per-aircraft keys needed)
    from tensordict.nn import TensorDictModule
    from torchrl.envs import RewardSum, TransformedEnv
    from torchrl.modules import QMixer, VDNMixer
    from torchrl.objectives import QMixerLoss

    from torchrl_atc.envs import ATCEnv

    torch.manual_seed(0)
    env = ATCEnv(synthetic_day, split="train", num_scenarios=2, max_steps=30, backend="inproc", group="agents")
    env = TransformedEnv(env, RewardSum(in_keys=[env.reward_key], out_keys=[("agents", "episode_reward")]))
    qnet, explore = _q_network(env, annealing_steps=60)
    if mixer_type == "qmix":
        mixer = TensorDictModule(QMixer(state_shape=env.observation_spec_unbatched["agents", "observation"].shape,
                                        mixing_embed_dim=32, n_agents=env.n_agents, device="cpu"),
                                 in_keys=[("agents", "chosen_action_value"), ("agents", "observation")],
                                 out_keys=["chosen_action_value"])
    else:
        mixer = TensorDictModule(VDNMixer(n_agents=env.n_agents, device="cpu"),
                                 in_keys=[("agents", "chosen_action_value")], out_keys=["chosen_action_value"])
    loss_module = QMixerLoss(qnet, mixer, delay_value=True)
    loss_module.set_keys(action_value=("agents", "action_value"), local_value=("agents", "chosen_action_value"),
                         global_value="chosen_action_value", action=env.action_key)

    def team_reward(data):  # the recipe's: the agents' mean reward and return, at the root
        data.set(("next", "reward"), data.get(("next", env.reward_key)).mean(-2))
        del data["next", env.reward_key]
        data.set(("next", "episode_reward"), data.get(("next", "agents", "episode_reward")).mean(-2))
        del data["next", "agents", "episode_reward"]

    losses = _train_q(env, explore, loss_module, total_frames=120, prepare=team_reward)
    assert len(losses) == 6 and all(math.isfinite(v) and v > 0 for v in losses)

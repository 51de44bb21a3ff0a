"""MAPPO / IPPO on ``ATCEnv``, in the shape of TorchRL's multi-agent recipes.

TorchRL's ``sota-implementations/multiagent/mappo_ippo.py`` trains VMAS scenarios; this is the
same loop over real air traffic, written with the same parts (``MultiAgentMLP``,
``ProbabilisticActor``, ``ValueOperator``, ``Collector``, a replay buffer sampled without
replacement, ``ClipPPOLoss`` with GAE) and nothing of this project's own training code. What
differs from the VMAS recipe is what differs between the environments (the README lists it):

- the actions are discrete (slow down / keep / speed up): a categorical policy;
- a scenario holds padded slots that no aircraft occupies: the loss skips them through its
  ``loss_mask_key``, and ``AircraftReturn`` sums rewards per aircraft, not per slot;
- ``ATCEnv`` has per-aircraft done / terminated / truncated, so no done transform is needed;
- a day lasts about 340 steps, so ``--max-steps`` caps each scenario for short batches.

Run it::

    python examples/mappo_ippo.py --iters 20            # MAPPO (centralised critic)
    python examples/mappo_ippo.py --iters 20 --ippo     # IPPO
"""

from __future__ import annotations

import argparse
import time

import torch
from tensordict.nn import TensorDictModule
from torch import nn
from torchrl.collectors import Collector
from torchrl.data import LazyTensorStorage, TensorDictReplayBuffer
from torchrl.data.replay_buffers.samplers import SamplerWithoutReplacement
from torchrl.envs import TransformedEnv
from torchrl.envs.utils import ExplorationType, set_exploration_type
from torchrl.modules import MultiAgentMLP, ProbabilisticActor, ValueOperator
from torchrl.objectives import ClipPPOLoss, ValueEstimators
from torchrl.record.loggers import get_logger

from torchrl_atc.envs import ATCEnv
from torchrl_atc.envs.transforms import AircraftReturn, aircraft_returns


def parse_args(argv=None) -> argparse.Namespace:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0],
                                formatter_class=argparse.ArgumentDefaultsHelpFormatter)
    p.add_argument("--source", default=None, help="the day: elsa, so6, so6:REGION or a file (default: elsa if present)")
    p.add_argument("--reward", default="medium", help="reward preset: high, medium, low")
    p.add_argument("--num-scenarios", type=int, default=4, help="scenarios stepped at once")
    p.add_argument("--max-steps", type=int, default=100, help="each scenario is cut after this many 240 s steps")
    p.add_argument("--frames-per-batch", type=int, default=400, help="environment steps (all scenarios) per iteration")
    p.add_argument("--iters", type=int, default=10, help="training iterations")
    p.add_argument("--epochs", type=int, default=4, help="passes over each batch")
    p.add_argument("--minibatch-size", type=int, default=50, help="environment steps per minibatch")
    p.add_argument("--lr", type=float, default=3e-4, help="Adam learning rate")
    p.add_argument("--max-grad-norm", type=float, default=1.0, help="gradient clipping")
    p.add_argument("--clip-epsilon", type=float, default=0.2, help="PPO clip")
    p.add_argument("--entropy-coef", type=float, default=0.01, help="entropy bonus")
    p.add_argument("--gamma", type=float, default=0.99, help="discount per step")
    p.add_argument("--lmbda", type=float, default=0.95, help="GAE lambda")
    p.add_argument("--ippo", action="store_true", help="IPPO: each aircraft's critic sees only its own observation")
    p.add_argument("--eval-scenarios", type=int, default=2, help="validation scenarios flown after each iteration")
    p.add_argument("--logger", default="csv", help="torchrl logger backend: csv, tensorboard, wandb, mlflow")
    p.add_argument("--log-dir", default="logs/examples", help="where the logger writes")
    p.add_argument("--seed", type=int, default=0, help="seed of torch and of the scenario order")
    return p.parse_args(argv)


def make_env(args, split: str, num_scenarios: int) -> TransformedEnv:
    env = ATCEnv(args.source, split=split, num_scenarios=num_scenarios, reward=args.reward,
                 max_steps=args.max_steps, seed=args.seed)
    return TransformedEnv(env, AircraftReturn())


def main(argv=None) -> dict:
    args = parse_args(argv)
    torch.manual_seed(args.seed)
    env = make_env(args, "train", args.num_scenarios)
    env_test = make_env(args, "validation", args.eval_scenarios)
    group, n_agents = "aircraft", env.n_agents  # one group: env.group_map
    obs_dim = env.observation_spec[group, "observation"].shape[-1]
    n_actions = env.full_action_spec[env.action_key].space.n

    # Policy: the same network for every aircraft, from its own observation
    actor_net = MultiAgentMLP(n_agent_inputs=obs_dim, n_agent_outputs=n_actions, n_agents=n_agents,
                              centralised=False, share_params=True, depth=2, num_cells=256, activation_class=nn.Tanh)
    policy = ProbabilisticActor(
        TensorDictModule(actor_net, in_keys=[(group, "observation")], out_keys=[(group, "logits")]),
        in_keys={"logits": (group, "logits")},
        out_keys=[env.action_key],
        distribution_class=torch.distributions.Categorical,
        return_log_prob=True,
        log_prob_key=(group, "action_log_prob"),
    )

    # Critic: centralised over every slot of the scenario (MAPPO) or per aircraft (IPPO)
    critic_net = MultiAgentMLP(n_agent_inputs=obs_dim, n_agent_outputs=1, n_agents=n_agents,
                               centralised=not args.ippo, share_params=True, depth=2, num_cells=256,
                               activation_class=nn.Tanh)
    critic = ValueOperator(critic_net, in_keys=[(group, "observation")], out_keys=[(group, "state_value")])

    collector = Collector(env, policy, frames_per_batch=args.frames_per_batch,
                          total_frames=args.frames_per_batch * args.iters, auto_register_policy_transforms=False)
    replay_buffer = TensorDictReplayBuffer(storage=LazyTensorStorage(args.frames_per_batch),
                                           sampler=SamplerWithoutReplacement(), batch_size=args.minibatch_size)

    loss_module = ClipPPOLoss(actor_network=policy, critic_network=critic, clip_epsilon=args.clip_epsilon,
                              entropy_coeff=args.entropy_coef, normalize_advantage=False)
    loss_module.set_keys(reward=env.reward_key, action=env.action_key, sample_log_prob=(group, "action_log_prob"),
                         value=(group, "state_value"), advantage=(group, "advantage"),
                         value_target=(group, "value_target"), done=(group, "done"), terminated=(group, "terminated"))
    loss_module.loss_mask_key = (group, "mask")  # padded slots hold no aircraft: not in the loss
    loss_module.make_value_estimator(ValueEstimators.GAE, gamma=args.gamma, lmbda=args.lmbda)
    optim = torch.optim.Adam(loss_module.parameters(), args.lr)

    logger = get_logger(args.logger, logger_name=args.log_dir,
                        experiment_name=("IPPO" if args.ippo else "MAPPO") + f"-seed{args.seed}")
    history = []
    start = time.time()
    for i, data in enumerate(collector):
        with torch.no_grad():
            loss_module.value_estimator(data, params=loss_module.critic_network_params,
                                        target_params=loss_module.target_critic_network_params)
        replay_buffer.extend(data.reshape(-1))
        for _ in range(args.epochs):
            for _ in range(args.frames_per_batch // args.minibatch_size):
                loss_vals = loss_module(replay_buffer.sample())
                loss = loss_vals["loss_objective"] + loss_vals["loss_critic"] + loss_vals["loss_entropy"]
                loss.backward()
                grad_norm = torch.nn.utils.clip_grad_norm_(loss_module.parameters(), args.max_grad_norm)
                optim.step()
                optim.zero_grad()
        collector.update_policy_weights_()

        env_test.set_seed(args.seed)  # the same validation scenarios at every iteration
        with torch.no_grad(), set_exploration_type(ExplorationType.DETERMINISTIC):
            rollout = env_test.rollout(args.max_steps, policy=policy, break_when_any_done=False)
        returns, train_returns = aircraft_returns(rollout), aircraft_returns(data)
        row = {
            "train/reward_per_aircraft": train_returns.mean().item() if train_returns.numel() else float("nan"),
            "eval/reward_per_aircraft": returns.mean().item() if returns.numel() else float("nan"),
            "train/loss_objective": loss_vals["loss_objective"].item(),
            "train/loss_critic": loss_vals["loss_critic"].item(),
            "train/entropy": loss_vals["entropy"].item(),
            "train/grad_norm": grad_norm.item(),
            "time_s": time.time() - start,
        }
        for name, value in row.items():
            logger.log_scalar(name, value, step=i)
        history.append(row)
        print(f"iteration {i}: eval reward per aircraft {row['eval/reward_per_aircraft']:.1f} "
              f"({len(returns)} aircraft), {row['time_s']:.0f} s")
    collector.shutdown()
    env.close()
    env_test.close()
    return {"history": history, "policy": policy}


if __name__ == "__main__":
    main()

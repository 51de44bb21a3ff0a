"""The recipes' settings: one dataclass per recipe, its ``--quick`` budget, and the choices it
offers, apart from the recipes so that the command line reads, checks and explains them before
torch is imported (``torchrl-atc train ppo --help`` and a refused option answer at once).

Each field is an option of its recipe (:func:`~torchrl_atc.console.options.option`: default,
help, allowed values or bounds). The choices are the names of what the lower layers implement
(reward presets, feature sets, loggers, devices); ``tests/test_cli.py`` checks that they name
exactly those, since importing the implementations here would import torch.
"""

from __future__ import annotations

import ast
import importlib.util
from dataclasses import dataclass

from torchrl_atc.console.options import option
from torchrl_atc.data.scenarios import SPLITS

REWARD_PRESETS = ("high", "medium", "low", "conflict_only")
"""The reward presets (:data:`torchrl_atc.sim.config.REWARD_PRESETS`)."""
PPO_METHODS = ("ppo", "ddmarl", "ensemble")
"""The methods the PPO recipe trains (:data:`torchrl_atc.training.methods.PPO_METHODS`)."""
PPO_FEATURE_SETS = ("all", "straight", "paper")
"""The observations of ppo (:data:`torchrl_atc.training.methods.FEATURE_SETS`)."""
KBSF_FEATURE_SETS = ("compact", "raw")
"""The states KBSF works on (:data:`torchrl_atc.modules.kbsf.FEATURE_SETS`)."""
LOGGERS = ("csv", "tensorboard", "wandb", "mlflow")
"""TorchRL's loggers a run can write to (:data:`torchrl_atc.training.metrics.LOGGERS`)."""
DEVICES = ("auto", "cpu", "cuda")
"""Where a learner runs (:data:`torchrl_atc.training.devices.DEVICES`)."""
PAPER_WIDTHS = [10.0 ** e for e in range(-3, 4)]
"""The paper's grid of KBSF kernel widths, 0.001 to 1000 (:func:`torchrl_atc.objectives.kbsf.width_grid`)."""
PLANNER_HORIZON = 5
"""The planner's look-ahead in steps (:data:`torchrl_atc.sim.planning.HORIZON`)."""
ARBITER_NAME = "ensemble_taught"
"""The run name and table row of the ensemble whose arbitrator the planner teaches."""


@dataclass
class KBSFConfig:
    """KBSF settings; the paper's budget by default."""

    source: str | None = option(None, "traffic: elsa, so6, so6:REGION or a file "
                                      "(default: elsa when its file is in the data dir, else so6:italy)")
    reward: str = option("medium", "reward preset: high, medium, low or conflict_only", choices=REWARD_PRESETS)
    runs: str = option("logs", "folder of the runs: this one goes to <runs>/kbsf/<reward>/")
    samples: int = option(600_000, "random-policy aircraft transitions to fit on (the paper's)", at_least=1)
    states: int = option(1000, "representative states, by k-means (the paper's)", at_least=1)
    widths: list[float] = option(PAPER_WIDTHS, "kernel widths to search, in standardised units "
                                                        "(the paper's grid from 0.001 to 1000)", above=0)
    validation_scenarios: int = option(4, "validation scenarios that score each width", at_least=1,
                                     at_most=SPLITS["validation"][1])
    collect_scenarios: int = option(16, "scenarios stepped at once while collecting", at_least=1)
    features: str = option("compact", "the state KBSF works on: compact (lateness, speed offset, distance to go "
                                      "and the predicted closest pass) or raw (the paper's local and neighbour features)",
                           choices=KBSF_FEATURE_SETS)
    behaviour: str = option("random", "the policy that samples transitions: random, or speed_up / local_search "
                                      "with a random action at --epsilon of the aircraft-steps",
                            choices=("random", "speed_up", "local_search"))
    epsilon: float = option(0.5, "share of random actions of a speed_up or local_search behaviour", at_least=0,
                           at_most=1)
    seed: int = option(0, "seed of everything random")
    logger: str = option("csv", "TorchRL logger (get_logger): csv, or tensorboard, wandb, mlflow with their "
                                "package installed", choices=LOGGERS)


KBSF_QUICK = dict(samples=40_000, states=150, widths=[1.0, 3.0, 10.0], validation_scenarios=2, collect_scenarios=8)
"""The budget of ``--quick``: 20 s on the ELSA day, 28 s on so6:italy (wall, 2-core dev VM; ``benchmarks/quick.py``)."""
KBSF_PRESETS = {"quick": (KBSF_QUICK, "a smoke-test budget: 20 s on the ELSA day, 28 s on so6:italy (2 cores)")}


@dataclass
class PPOConfig:
    """Training settings; the paper's where it gives them (lr, clip, γ, minibatch)."""

    method: str = option("ppo", "what to train: ppo (the paper's deep MARL), ddmarl (Brittain & Wei) or "
                                "ensemble (the arbitrator over KBSF and ppo)", choices=PPO_METHODS)
    source: str | None = option(None, "traffic: elsa, so6, so6:REGION or a file "
                                      "(default: elsa when its file is in the data dir, else so6:italy)")
    reward: str = option("medium", "reward preset: high, medium, low or conflict_only", choices=REWARD_PRESETS)
    runs: str = option("logs", "folder of the runs: this one goes to <runs>/<method>/<reward>/")
    kbsf: str | None = option(None, "ensemble: the KBSF policy (default: <runs>/kbsf/<reward>/kbsf.pt)")
    deep: str | None = option(None, "ensemble: the deep MARL checkpoint (default: <runs>/ppo/<reward>/checkpoint.pt)")
    features: str = option("all", "ppo's observation: all features; straight (without the closest passes predicted "
                                  "along the flight plans); paper (the paper's state)",
                           choices=PPO_FEATURE_SETS)
    scenarios_per_env: int = option(4, "scenarios each environment steps at once", at_least=1)
    workers: int = option(1, "collector workers, each with its own simulator server", at_least=1)
    backend: str = option("local", "where the collectors run: local (processes of this machine, each spawning "
                                   "its server) or ray (TorchRL's RayCollector: Ray actors on the cluster's nodes, "
                                   "each connecting to a server over tcp; weights pushed after each update)",
                          choices=("local", "ray"))
    servers: list[str] = option([], "--backend ray: comma-separated tcp:// server addresses, one per worker "
                                    "(default: start --workers servers on this machine)")
    ray_address: str | None = option(None, "--backend ray: an existing cluster ('auto', ray://HOST:10001; "
                                           "default: start a local one)")
    steps_per_batch: int = option(60, "environment steps per scenario per iteration", at_least=1)
    frames: int = option(40_000, "environment steps (scenario-steps) to train on", at_least=1)
    epochs: int = option(4, "passes over each batch", at_least=1)
    minibatch: int = option(128, "transitions per minibatch (the paper's 128, in units of --minibatch-of)", at_least=1)
    minibatch_of: str = option("aircraft", "what a minibatch samples: aircraft (one aircraft's transition each, as "
                                           "RLlib counts agent steps) or steps (environment steps, every slot)",
                               choices=("aircraft", "steps"))
    lr: float = option(5e-4, "Adam learning rate (the paper's)", above=0)
    clip: float = option(0.3, "PPO clip ε (the paper's)", above=0)
    gamma: float = option(0.99, "discount (the paper's)", above=0, at_most=1)
    lmbda: float = option(0.95, "GAE λ (a choice: the usual value)", at_least=0, at_most=1)
    entropy: float = option(0.01, "entropy bonus coefficient", at_least=0)
    arbiter_where_differ: bool = option(False, "ensemble: the arbitrator's policy loss and entropy bonus only on the "
                                               "aircraft-steps where KBSF and ppo propose different actions (where "
                                               "they agree its choice changes nothing); its critic still learns from "
                                               "every aircraft")
    arbiter_kbsf_prior: float = option(0.5, "ensemble: the arbitrator's initial probability of choosing KBSF, "
                                            "through the bias of its output layer (0.5: no preference)",
                                       above=0, at_most=0.999)
    reward_scale: float = option(0.01, "factor on rewards for the critic (rewards are hundreds per step)", above=0)
    validation_scenarios: int = option(4, "validation scenarios flown after training", at_least=1,
                                     at_most=SPLITS["validation"][1])
    seed: int = option(0, "seed of everything random")
    threads: int = option(1, "torch threads of the learner: the simulator servers run in processes of their own, "
                             "and small networks gain nothing from more", at_least=1)
    device: str = option("auto", "where the learner (policy, critic, loss, minibatches) runs: auto (cuda when "
                                 "present), cpu or cuda; the environments and the collector's copy of the "
                                 "policy stay on the CPU, and each batch crosses once", choices=DEVICES)
    logger: str = option("csv", "TorchRL logger (get_logger): csv, or tensorboard, wandb, mlflow with their "
                                "package installed", choices=LOGGERS)
    resume: bool = option(False, "continue from the run's checkpoint")


PPO_QUICK = dict(frames=2_400, steps_per_batch=40, scenarios_per_env=4, epochs=2, validation_scenarios=2)
"""The budget of ``--quick``: 43-53 s on the ELSA day, 51-73 s on so6:italy for ppo, ddmarl and
ensemble (wall, 2-core dev VM; ``benchmarks/quick.py``). 3,200 steps and 3 epochs took 75-86 s of
CPU on so6:italy and gained ppo 3 points more there (``docs/results/quick/``)."""
PPO_PRESETS = {"quick": (PPO_QUICK, "a smoke-test budget: under a minute on the ELSA day, 51-73 s on so6:italy "
                                    "(2 cores)")}


@dataclass
class ArbiterConfig:
    """Teaching settings."""

    source: str | None = option(None, "traffic: elsa, so6, so6:REGION or a file "
                                      "(default: elsa when its file is in the data dir, else so6:italy)")
    reward: str = option("medium", "reward preset: high, medium, low or conflict_only", choices=REWARD_PRESETS)
    runs: str = option("logs", f"folder of the runs: this one goes to <runs>/{ARBITER_NAME}/<reward>/")
    kbsf: str | None = option(None, "the KBSF policy (default: <runs>/kbsf/<reward>/kbsf.pt)")
    deep: str | None = option(None, "the deep MARL checkpoint (default: <runs>/ppo/<reward>/checkpoint.pt)")
    rounds: int = option(4, "DAgger rounds: round 0 flies with the teacher arbitrating, later ones with the "
                            "arbitrator learnt so far", at_least=1)
    days: int = option(8, "training scenarios flown per round (whole days, at once; new ones every round, "
                          "drawn by --seed)",
                       at_least=1)
    horizon: int = option(PLANNER_HORIZON, "the teacher's look-ahead in steps (4 min each)", at_least=1)
    epochs: int = option(20, "passes over every row so far after each round", at_least=1)
    minibatch: int = option(512, "rows (aircraft-steps) per gradient step", at_least=1)
    lr: float = option(1e-3, "Adam learning rate", above=0)
    confidences: list[float] = option([0.5, 0.9, 0.97, 0.99, 0.995, 0.999],
                                      "the τ to pick from on validation, comma-separated: deep MARL acts where "
                                      "the arbitrator gives it a probability above τ", above=0, at_most=0.9999)
    validation_scenarios: int = option(8, "validation scenarios that pick τ", at_least=1,
                                       at_most=SPLITS["validation"][1])
    seed: int = option(0, "seed of everything random")
    threads: int = option(1, "torch threads (the simulator servers run in processes of their own)", at_least=1)
    logger: str = option("csv", "TorchRL logger (get_logger): csv, or tensorboard, wandb, mlflow with their "
                                "package installed", choices=LOGGERS)


ARBITER_QUICK = dict(rounds=2, days=1, epochs=10, confidences=[0.5, 0.99], validation_scenarios=2)
"""The budget of ``--quick``: 51-60 s on the ELSA day, 92-98 s on so6:italy (wall, 2-core dev VM; ``benchmarks/quick.py``)."""
ARBITER_PRESETS = {"quick": (ARBITER_QUICK, "a smoke-test budget: about a minute on the ELSA day, 1.6 min on "
                                            "so6:italy (2 cores)")}


@dataclass
class PaperConfig:
    """The pipeline's settings: the full plan by default."""

    presets: list[str] = option(["high", "medium", "low"], "fuel presets, comma-separated")
    episodes: int = option(30, "test scenarios every method flies (the paper's 30)", at_least=1,
                           at_most=SPLITS["test"][1])
    ppo_frames: int | None = option(None, "environment steps of each PPO-trained method (default: the recipe's)",
                                     at_least=1)
    out: str = option("logs/paper", "where the runs, the table, the figures and the rollouts go")
    data_dir: str | None = option(None, "the data directory (default: $TORCHRL_ATC_DATA or the user cache)")
    seed: int = option(0, "seed of everything random")
    quick: bool = option(False, "medium fuel, the recipes' quick budgets and 4 test scenarios (the README's main command)")
    jobs: int = option(2, "trainings, then evaluations, run at once, each in a process of its own with its own "
                          "simulator server (the ensembles wait for the KBSF and ppo runs they arbitrate); every run "
                          "is seeded, so the results do not depend on it; 1: one after the other in this process",
                       at_least=1)


PAPER_QUICK = dict(presets=["medium"], episodes=4)
"""What ``--quick`` changes here; each recipe's own ``QUICK`` sets its budget."""
PAPER_QUICK_LEAVES_OUT = ("planner", "planner_speed_up")
"""References ``--quick`` does not fly: the planners are the slowest rows of the table (on so6:italy's
4 test days the first took over two minutes); the learned methods and the baselines stay."""
QUICK_MINUTES = {"elsa": 2.7, "so6:italy": 4.5}
"""How long ``torchrl-atc paper --quick`` took (wall, after install, numba's cache warm) by source, on
the 2-core AMD EPYC development VM: what the run announces at its start."""


RECIPES = {
    "kbsf": (KBSFConfig, KBSF_PRESETS),
    "ppo": (PPOConfig, PPO_PRESETS),
    "arbiter": (ArbiterConfig, ARBITER_PRESETS),
    "paper": (PaperConfig, {}),
}
"""recipe module (``torchrl_atc.recipes.NAME``) → (its settings, its budget presets)."""


def description(recipe: str) -> str | None:
    """The docstring of ``torchrl_atc.recipes.<recipe>``, its ``--help`` text, read from its source
    without importing it (the recipes import torch)."""
    spec = importlib.util.find_spec(f"torchrl_atc.recipes.{recipe}")
    with open(spec.origin, encoding="utf-8") as source:
        return ast.get_docstring(ast.parse(source.read()))

"""The methods that evaluation compares, by name: how to fly each one on held-out scenarios.

Each entry builds the environment a method needs and its policy for a :class:`Target` (a
reward preset, scenarios of a split, and the folder of training runs). Trained methods are
read from their runs as the recipes write them (:class:`~torchrl_atc.training.checkpoint.RunDir`):
``kbsf/<preset>/kbsf.pt`` and ``<ppo|ddmarl|ensemble>/<preset>/checkpoint.pt``. A new policy
is one entry here.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Callable

from torchrl_atc.keys import SLOW_DOWN, SPEED_UP

if TYPE_CHECKING:  # the module itself imports no torch: the command line reads its names
    from tensordict.nn import TensorDictModuleBase
    from torchrl.envs import EnvBase

    from torchrl_atc.envs import ATCEnv
    from torchrl_atc.training.checkpoint import RunDir


@dataclass(frozen=True)
class Target:
    """Where a method is evaluated."""

    preset: str  # reward preset
    split: str
    scenarios: tuple[int, ...]  # indices into the split, flown at once
    runs: Path  # where the training recipes wrote their runs
    source: str | None = None  # the simulator side's default day when None

    def env(self, **observe) -> ATCEnv:
        """An environment over the target's scenarios (``observe``: ``lookahead=True`` or
        ``plan_horizon=H`` for the references that need them)."""
        from torchrl_atc.envs import ATCEnv

        return ATCEnv(self.source, split=self.split, scenarios=list(self.scenarios), num_scenarios=len(self.scenarios),
                      reward=self.preset, backend="spawn", timeout_s=600.0, **observe)

    def run(self, method: str) -> RunDir:
        from torchrl_atc.training.checkpoint import RunDir

        return RunDir(self.runs, method, self.preset)


def _constant(action: int):
    def build(target: Target):
        from torchrl_atc.modules.reference import ConstantAction

        return target.env(), ConstantAction(action)
    return build


def _baseline(target: Target):
    from torchrl_atc.modules.reference import ScheduledBaseline

    return target.env(), ScheduledBaseline()


def _local_search(target: Target):
    from torchrl_atc.modules.reference import LocalSearch

    return target.env(lookahead=True), LocalSearch()


def _planner(base: str):
    def build(target: Target):
        from torchrl_atc.modules.reference import FollowPlan
        from torchrl_atc.sim.planning import HORIZON

        return target.env(plan_horizon=HORIZON, plan_base=base), FollowPlan()
    return build


def _kbsf(target: Target):
    from torchrl_atc.modules.kbsf import KBSFPolicy

    return target.env(), KBSFPolicy.load(target.run("kbsf").policy)


def _trained(name: str):
    """The run ``name`` of a trained method, rebuilt as :data:`BUILT_AS` says."""
    def build(target: Target):
        from torchrl_atc.training import methods

        run = target.run(name)
        built = methods.build(BUILT_AS.get(name, name), target.runs, target.preset, **methods.parts_of(run))
        settings = methods.EnvSettings(source=target.source, reward=target.preset)
        return methods.load_trained(settings, built, run, target.split, list(target.scenarios))
    return build


METHODS: dict[str, Callable[[Target], tuple[EnvBase, TensorDictModuleBase]]] = {
    "baseline": _baseline,
    "local_search": _local_search,
    "speed_up": _constant(SPEED_UP),
    "slow_down": _constant(SLOW_DOWN),
    "planner": _planner("keep"),
    "planner_speed_up": _planner("speed_up"),  # the planner's deviations weighed against "speed up" every step
    "kbsf": _kbsf,
    "ppo": _trained("ppo"),
    "ddmarl": _trained("ddmarl"),
    "ensemble": _trained("ensemble"),
    "ensemble_taught": _trained("ensemble_taught"),  # the arbitrator taught by the planner
}
"""name → (target → (environment, policy))."""

PAPER_METHODS = ("baseline", "local_search", "kbsf", "ppo", "ddmarl", "ensemble")
"""The paper's table, in its order: what ``torchrl-atc evaluate`` flies by default."""
TABLE_METHODS = ("baseline", "speed_up", "slow_down", "local_search", "planner", "planner_speed_up", "kbsf", "ppo",
                 "ddmarl", "ensemble", "ensemble_taught")
"""What the paper recipe (``torchrl-atc paper``) flies: the paper's methods, and the references that say what is
possible: the constant policies, and the planners that read the simulator's future (over the scheduled speeds,
and over "speed up")."""
PAIRED = (("ensemble", "kbsf"), ("ensemble", "ppo"), ("ensemble", "speed_up"), ("kbsf", "speed_up"),
          ("ppo", "speed_up"), ("ppo", "ddmarl"), ("planner_speed_up", "kbsf"), ("ensemble_taught", "kbsf"),
          ("ensemble_taught", "ppo"), ("ensemble_taught", "ensemble"))
"""The paired comparisons that reports give, where both methods were flown."""


BUILT_AS = {"ensemble_taught": "ensemble"}
"""Runs whose checkpoint holds another method's models (``training.methods.build``'s name):
the taught arbitrator's run is an ensemble's, only trained otherwise."""
TRAINED_BY = {"kbsf": "kbsf", "ppo": "ppo", "ddmarl": "ppo", "ensemble": "ppo", "ensemble_taught": "arbiter"}
"""The methods that need a training run, in the order they are trained (the ensembles need
the kbsf and ppo runs), and the recipe of each: ``torchrl-atc train METHOD`` runs it."""


def run_files(method: str, runs: Path, preset: str) -> list[tuple[Path, str]]:
    """(file, the method whose training writes it) of every training run ``method`` needs to be
    evaluated (none for untrained ones): an ensemble's sub-policies are those its run recorded,
    else the same preset's runs."""
    from torchrl_atc.training.checkpoint import RunDir
    from torchrl_atc.training.methods import parts_of

    if method == "kbsf":
        return [(RunDir(runs, "kbsf", preset).policy, "kbsf")]
    if BUILT_AS.get(method, method) == "ensemble":
        run = RunDir(runs, method, preset)
        parts = parts_of(run)
        return [(Path(parts.get("kbsf_policy", RunDir(runs, "kbsf", preset).policy)), "kbsf"),
                (Path(parts.get("deep_checkpoint", RunDir(runs, "ppo", preset).checkpoint)), "ppo"),
                (run.checkpoint, method)]
    if method in ("ppo", "ddmarl"):
        return [(RunDir(runs, method, preset).checkpoint, method)]
    return []


def check_target(presets: list[str], split: str, episodes: int) -> None:
    """Raise one error for an unknown reward preset or split, or more episodes than the split has."""
    from torchrl_atc.data.scenarios import SPLITS
    from torchrl_atc.sim.config import REWARD_PRESETS

    unknown = [p for p in presets if p not in REWARD_PRESETS]
    if unknown:
        raise ValueError(f"unknown reward presets {', '.join(unknown)}; choose from {', '.join(REWARD_PRESETS)}")
    if split not in SPLITS:
        raise ValueError(f"unknown split {split!r}; choose from {', '.join(SPLITS)}")
    if not 1 <= episodes <= SPLITS[split][1]:
        raise ValueError(f"episodes must be 1 to {SPLITS[split][1]} (the scenarios of {split}), got {episodes}")


def check(methods: list[str], presets: list[str], runs: Path, split: str = "test", episodes: int = 1,
          record: str | None = None) -> None:
    """Raise one error, before anything is flown, for an unknown method, preset or split, a
    method to ``record`` that is not flown, or missing run files: every one of them, each with
    the command that writes it, in the order they are to be trained."""
    unknown = [m for m in methods if m not in METHODS]
    if unknown:
        raise ValueError(f"unknown methods {', '.join(unknown)}; choose from {', '.join(METHODS)}")
    check_target(presets, split, episodes)
    if record is not None and record not in methods:
        raise ValueError(f"the method to record must be one of those flown ({', '.join(methods)}), not {record!r}")
    from torchrl_atc.training.checkpoint import require_runs

    needed = [(path, trainer, preset) for m in methods for preset in presets
              for path, trainer in run_files(m, Path(runs), preset)]
    order = list(TRAINED_BY)
    require_runs(sorted(needed, key=lambda f: (order.index(f[1]), presets.index(f[2]), str(f[0]))))

"""The ensemble's arbitrator taught by the look-ahead planner instead of trained by PPO (our
addition to the paper's Algorithm 2).

    torchrl-atc train ensemble_taught --reward low   # after train kbsf and train ppo
    torchrl-atc train ensemble_taught --quick        # about a minute on the ELSA day

``torchrl-atc train ensemble_taught`` runs this recipe as ``python -m torchrl_atc.recipes.arbiter``.

Why: the PPO arbitrator (``torchrl-atc train ensemble``) learns from day-long returns in which
one choice of one aircraft is a small part of the noise, and it ends below KBSF in medium and
low fuel (``docs/results/paper``). Where the two proposals differ, the receding-horizon
planner over "speed up" (:mod:`torchrl_atc.sim.planning`) says which one is better by flying
both on copies of the simulator; arbitrating by it gains +11.9 ± 1.3 per aircraft over KBSF on
8 low test scenarios (``docs/results/ensemble_taught``). It reads the simulator's future, so
it is a teacher only: the arbitrator learns to predict its choice from what it sees itself
(the KBSF state and both proposals), by DAgger (Ross, Gordon & Bagnell, 2011):

1. round 0 flies ``--days`` training days with the teacher arbitrating, every later round
   with the arbitrator learnt so far; the teacher labels each aircraft-step where the
   proposals differ and it takes one of them (:func:`~torchrl_atc.modules.ensemble.teacher_targets`);
2. after each round the arbitrator (the PPO recipe's network: 2×256, tanh) is fitted by
   cross-entropy on every row so far;
3. it hands an aircraft to deep MARL only where it is confident the teacher would: where its
   probability of deep MARL exceeds τ, picked on validation scenarios among ``--confidences``
   as KBSF picks its width (the bias of its output layer carries τ,
   :func:`~torchrl_atc.modules.ensemble.prefer_kbsf`). An imitation's mistakes cost more than
   its agreements gain: without the confidence (τ = 0.5) it is below KBSF.

The result is an ordinary ensemble checkpoint, flown by evaluation as ``ensemble_taught``.
Outputs in <runs>/ensemble_taught/<reward>/: checkpoint.pt (after every round), the logger's
files (per round: rows so far, the share of this round's labels that name deep MARL, the
last epoch's mean loss and the accuracy on every row so far, and the arbitrator's agreement
with the teacher on the days it flew itself, before it fits them), summary.json.

Later rounds fly the arbitrator without its confidence (τ = 0.5, not yet picked), so they visit
more of deep MARL's states than the deployed arbitrator will: a choice, not tuned.
"""

from __future__ import annotations

import copy
import json
import sys
import time
from dataclasses import asdict

import torch
from torchrl.envs.utils import ExplorationType, set_exploration_type

from torchrl_atc.console.errors import exit_code
from torchrl_atc.console.options import parse
from torchrl_atc.data.scenarios import SPLITS
from torchrl_atc.evaluation import add_gains, fly_days, score
from torchrl_atc.evaluation.scoring import paired
from torchrl_atc.keys import ACTIONS, SPEED_UP
from torchrl_atc.modules import ensemble
from torchrl_atc.modules.kbsf import KBSFPolicy
from torchrl_atc.modules.reference import ScheduledBaseline
from torchrl_atc.progress import progress_bar
from torchrl_atc.recipes.configs import ARBITER_NAME as NAME, ARBITER_PRESETS as PRESETS, ArbiterConfig as Config
from torchrl_atc.training import checkpoint, methods
from torchrl_atc.training.checkpoint import RunDir

PROG = "python -m torchrl_atc.recipes.arbiter"
TEACHER_BASE = ACTIONS[SPEED_UP]
"""The teacher weighs its plans against "speed up" every step: the constant KBSF mostly follows."""
NORM_SCENARIOS = 4
"""Training scenarios of the random-policy rollouts that fit the KBSF state's observation norm
(the PPO recipe's default ``--scenarios-per-env``, so both ensembles normalise alike)."""


def train(cfg: Config) -> dict:
    """Teach the arbitrator over the KBSF and deep MARL runs of ``cfg.reward``; returns the summary."""
    if cfg.rounds * cfg.days > SPLITS["train"][1]:
        raise ValueError(f"--rounds × --days = {cfg.rounds * cfg.days} training scenarios, more than the "
                         f"{SPLITS['train'][1]} of the training split")
    method = methods.build("ensemble", cfg.runs, cfg.reward, cfg.kbsf, cfg.deep)
    run = RunDir(cfg.runs, NAME, cfg.reward).create()
    logger = run.logger(cfg.logger)
    torch.set_num_threads(cfg.threads)
    torch.manual_seed(cfg.seed)
    settings = methods.EnvSettings(source=cfg.source, reward=cfg.reward)
    norms = methods.fit_norms(settings, method, NORM_SCENARIOS, cfg.seed)
    probe = methods.make_env(settings, method, "train", 1, cfg.seed, norms)
    models = method.make_models(probe)
    n_flights = probe.base_env.layout["flights"]
    probe.close()
    net = models.actor.module[0].module  # the arbitrator's logits over (KBSF, deep MARL)
    kbsf, deep = models.frozen["kbsf"], models.frozen["deep"]
    taught = methods.ensemble_policy(kbsf, deep, ensemble.PlannerArbiter())

    start = time.perf_counter()
    days_of = torch.randperm(SPLITS["train"][1], generator=torch.Generator().manual_seed(cfg.seed))
    days_of = days_of[:cfg.rounds * cfg.days].view(cfg.rounds, cfg.days).tolist()  # the seed picks the days
    inputs, targets, history, first_row = [], [], [], 0
    for r in range(cfg.rounds):
        # Fly new training days, the teacher labelling every choice that matters
        agreed = []

        def label(td):
            where, target = ensemble.teacher_targets(td)
            inputs.append(td.get(methods.ARBITER_OBSERVATION)[where])
            targets.append(target[where])
            agreed.append(td.get(ensemble.ARBITER_ACTION)[where] == target[where])

        env = methods.make_env(settings, method, "train", cfg.days, cfg.seed + r, norms,
                               scenarios=days_of[r],
                               plan_horizon=cfg.horizon, plan_base=TEACHER_BASE)
        with torch.no_grad(), set_exploration_type(ExplorationType.DETERMINISTIC):
            days = fly_days(env, taught if r == 0 else models.policy, seed=cfg.seed + r, on_step=label,
                            progress=f"round {r} ({'teacher' if r == 0 else 'arbitrator'}) days")
        env.close()

        # Fit the arbitrator to every row so far: the network goes on from the last round, Adam starts afresh
        labelled_deep = torch.cat(targets[first_row:]).double().mean().item()  # this round's days only
        first_row = len(targets)
        x, y = torch.cat(inputs), torch.cat(targets)
        if len(x) == 0:
            raise ValueError(f"round {r}: the teacher labelled no aircraft-step (KBSF and deep MARL never proposed "
                             f"different actions that it chose between): nothing to learn from")
        optim = torch.optim.Adam(net.parameters(), lr=cfg.lr)
        order = torch.Generator().manual_seed(cfg.seed + r)
        for _ in progress_bar(range(cfg.epochs), desc=f"round {r} epochs", leave=False):
            total = 0.0
            for rows in torch.randperm(len(x), generator=order).split(cfg.minibatch):
                loss = torch.nn.functional.cross_entropy(net(x[rows]), y[rows])
                optim.zero_grad()
                loss.backward()
                optim.step()
                total += loss.item() * len(rows)
        with torch.no_grad():
            accuracy = (net(x).argmax(-1) == y).double().mean().item()
        row = {"rows": len(x), "labelled_deep_share": labelled_deep, "fit_loss": total / len(x),
               "fit_accuracy": accuracy, "day_reward_per_aircraft": days.per_aircraft(n_flights).mean().item(),
               "minutes": (time.perf_counter() - start) / 60}
        if r > 0:  # on days it flew itself, before it saw their labels
            row["teacher_agreement"] = torch.cat(agreed).double().mean().item()
        history.append(row)
        for name, value in row.items():
            logger.log_scalar(name, value, step=r + 1)
        checkpoint.save(_state(models, norms, cfg, method, r + 1, None), run.checkpoint)
        print(f"round {r}: " + ", ".join(f"{k} {v:.3g}" for k, v in row.items()))

    # Pick the confidence on validation scenarios; KBSF alone and the baseline beside it
    env = methods.make_env(settings, method, "validation", cfg.validation_scenarios, cfg.seed, norms,
                           scenarios=list(range(cfg.validation_scenarios)))
    learnt = copy.deepcopy(models.actor.state_dict())
    validation = {}
    with torch.no_grad(), set_exploration_type(ExplorationType.DETERMINISTIC):
        validation["baseline"] = score(fly_days(env, ScheduledBaseline(), seed=cfg.seed), n_flights)
        validation["kbsf"] = score(fly_days(env, KBSFPolicy.load(method.parts["kbsf_policy"]), seed=cfg.seed),
                                   n_flights)
        for tau in cfg.confidences:
            models.actor.load_state_dict(learnt)
            ensemble.prefer_kbsf(models.actor, tau)
            validation[f"confidence {tau:g}"] = score(fly_days(env, models.policy, seed=cfg.seed,
                                                               progress=f"validation, confidence {tau:g}"), n_flights)
    env.close()
    add_gains(validation)
    best = max(cfg.confidences, key=lambda tau: validation[f"confidence {tau:g}"]["reward_per_aircraft"])
    models.actor.load_state_dict(learnt)
    ensemble.prefer_kbsf(models.actor, best)
    checkpoint.save(_state(models, norms, cfg, method, cfg.rounds, best), run.checkpoint)

    summary = {"method": NAME, "config": asdict(cfg), "rounds": history, "confidence": best,
               "minutes": (time.perf_counter() - start) / 60, "checkpoint": str(run.checkpoint),
               "validation": validation | {NAME: validation[f"confidence {best:g}"]},
               "validation_vs_kbsf": {name: paired(validation, name, "kbsf") for name in validation
                                      if name.startswith("confidence")}}
    run.write_summary(summary)
    print(json.dumps({name: round(row["reward_per_aircraft"], 1) for name, row in validation.items()}))
    print(f"confidence {best:g}; checkpoint, logs and summary in {run.path}/")
    return summary


def _state(models: methods.Models, norms: list, cfg: Config, method: methods.Method, rounds: int,
           confidence: float | None) -> dict:
    """The checkpoint: an ensemble's (evaluation loads its actor and norms), with the rounds
    done and the confidence the actor's bias carries (None: not picked yet, τ = 0.5)."""
    return {"actor": models.actor.state_dict(), "norms": checkpoint.norms_state(norms), "rounds": rounds,
            "confidence": confidence, "config": asdict(cfg), "method": "ensemble", "parts": method.parts}


def main(argv: list[str] | None = None, prog: str = PROG, **fixed) -> int:
    """Teach with the settings of the command line ``argv``."""
    train(parse(Config, argv, __doc__, PRESETS, prog=prog, fixed=fixed))
    return 0


if __name__ == "__main__":
    sys.exit(exit_code(PROG, main))

"""The paper's whole pipeline on its own day, and its results table next to the paper's.

    torchrl-atc paper              # every fuel preset, the full budgets (≤ 3 h on 2 cores)
    torchrl-atc paper --quick      # the README's main command (make demo): a few minutes, medium fuel
    torchrl-atc paper --ppo-frames 80000 --presets medium   # a bigger PPO budget, one preset
    torchrl-atc paper --jobs 1     # one training at a time (default: two at once, in processes of their own)

``torchrl-atc paper`` runs this recipe as ``python -m torchrl_atc.recipes.paper``. For each
fuel preset: KBSF (the recipe ``kbsf``), shared PPO, DD-MARL and the ensemble over the
first two (the recipe ``ppo`` with each method), and the ensemble whose arbitrator the planner
teaches (the recipe ``arbiter``), ``--jobs`` of them at once, each ensemble once the KBSF and
PPO runs it arbitrates have finished; then every method, the baseline, local
search and the references (the constant policies, the two planners, which `--quick` leaves out) on the test scenarios,
with the unavoidable losses of separation and paired comparisons. Writes <out>/: the runs (kbsf/, ppo/, ddmarl/, ensemble/, ensemble_taught/), results.md (with the paper's gains beside
ours, the command and the time it took), results.json, test_rewards.png,
action_distribution.png, training_curves.png (read from the runs' logs), and rollouts.mcap
(the ensemble's test days; open it in Foxglove, Map panel on /medium/traffic/0, or run
``torchrl-atc logs inspect`` / ``logs plot`` on it).
"""

from __future__ import annotations

import sys
import time
from dataclasses import asdict, replace
from pathlib import Path

from torchrl_atc.console.errors import exit_code
from torchrl_atc.console.options import parse
from torchrl_atc.data import ensure_default_source, load_source
from torchrl_atc.evaluation.compare import evaluate
from torchrl_atc.evaluation.registry import TABLE_METHODS, check_target
from torchrl_atc.evaluation.report import markdown, write
from torchrl_atc.recipes import arbiter, configs, kbsf, ppo  # the sibling recipes and their settings
from torchrl_atc.recipes.configs import PaperConfig as Config
from torchrl_atc.record import RolloutRecorder
from torchrl_atc.training.jobs import run_all

PROG = "python -m torchrl_atc.recipes.paper"

PAPER_GAINS = {
    "high": {"local_search": 5.5, "ppo": 3.6, "ensemble": 3.6, "ddmarl": 0.0},
    "medium": {"ddmarl": 6.2, "local_search": 8.9, "ppo": 7.0, "kbsf": 9.2, "ensemble": 12.1},
    "low": {"ddmarl": 10.3, "local_search": 10.1, "ppo": 11.3, "kbsf": 18.3, "ensemble": 18.8},
}
"""Gains over the baseline reported by Ghosh et al. (2020), in percent."""


def plan_line(cfg: Config, source: str) -> str:
    """What the run will do, and how long it took where it was measured (:data:`~torchrl_atc.recipes.configs.QUICK_MINUTES`)."""
    trainings = ", ".join(_trainings(cfg, cfg.presets[0], source, Path(cfg.out)))
    flown = [m for m in TABLE_METHODS if not (cfg.quick and m in configs.PAPER_QUICK_LEAVES_OUT)]
    took = configs.QUICK_MINUTES.get(source) if cfg.quick else None
    how_long = (f"about {took:g} min on 2 idle cores" if took else
                "no time measured for this source" if cfg.quick else "hours: 77 min per preset on the ELSA day, 2 cores")
    return (f"traffic: {source}; trains {trainings} for {', '.join(cfg.presets)} fuel"
            f"{' on quick budgets' if cfg.quick else ''}, then flies {len(flown)} methods on {cfg.episodes} test "
            f"scenarios ({how_long})")


def run(cfg: Config, command: str) -> dict:
    """Train every method of every preset, evaluate them all on the test scenarios, report."""
    if cfg.quick:
        cfg = replace(cfg, **configs.PAPER_QUICK)
    check_target(cfg.presets, "test", cfg.episodes)  # before hours of training, not after
    start = time.perf_counter()
    source = ensure_default_source(cfg.data_dir)
    print(plan_line(cfg, source), flush=True)
    out = Path(cfg.out)
    per_preset = {preset: _trainings(cfg, preset, source, out) for preset in cfg.presets}
    done = run_all({f"{preset} {name}": (recipe, settings, tuple(f"{preset} {n}" for n in needs))  # one queue
                    for preset, own in per_preset.items() for name, (recipe, settings, needs) in own.items()}, cfg.jobs)
    training = {preset: {name: done[f"{preset} {name}"] for name in own} for preset, own in per_preset.items()}
    plan = asdict(cfg)
    with RolloutRecorder(out / "rollouts.mcap", {"policy": "ensemble", "split": "test", "source": source,
                                                 "flights": load_source(source).n_flights,
                                                 "seed": cfg.seed, "plan": plan}) as recorder:
        methods = [m for m in TABLE_METHODS if not (cfg.quick and m in configs.PAPER_QUICK_LEAVES_OUT)]
        results = evaluate(methods, cfg.presets, "test", cfg.episodes, out, source, cfg.seed,
                           recorder, record="ensemble", jobs=cfg.jobs)
    minutes = (time.perf_counter() - start) / 60
    results["command"], results["minutes"], results["source"] = command, minutes, source
    written = write(results, out, PAPER_GAINS, runs=out)
    md = out / "results.md"
    md.write_text(f"`{command}` on {source}: {minutes:.1f} min.\n\n" + md.read_text())
    print(markdown(results, PAPER_GAINS))
    print(f"{minutes:.1f} min; wrote {', '.join(str(p) for p in written)} and {out / 'rollouts.mcap'}")
    print(f"open {out / 'rollouts.mcap'} in Foxglove (Map panel, topic /{cfg.presets[0]}/traffic/0), or run "
          f"`torchrl-atc logs inspect {out / 'rollouts.mcap'}` / `torchrl-atc logs plot ...`")
    return results | {"training": training}  # each run's summary (its own summary.json holds it too)


def _trainings(cfg: Config, preset: str, source: str, out: Path) -> dict:
    """One preset's trainings, in the order they run one at a time: name: (recipe, its
    settings, the trainings it reads: each ensemble the KBSF and ppo runs it arbitrates)."""
    common = dict(source=source, reward=preset, runs=str(out), seed=cfg.seed)
    budget = dict(configs.PPO_QUICK if cfg.quick else {}) | ({"frames": cfg.ppo_frames} if cfg.ppo_frames else {})
    return {
        "kbsf": (kbsf.fit, kbsf.Config(**common, **(configs.KBSF_QUICK if cfg.quick else {})), ()),
        "ppo": (ppo.train, ppo.Config(method="ppo", **common, **budget), ()),
        "ddmarl": (ppo.train, ppo.Config(method="ddmarl", **common, **budget), ()),
        "ensemble": (ppo.train, ppo.Config(method="ensemble", **common, **budget), ("kbsf", "ppo")),
        arbiter.NAME: (arbiter.train, arbiter.Config(**common, **(configs.ARBITER_QUICK if cfg.quick else {})),
                       ("kbsf", "ppo")),
    }


def main(argv: list[str] | None = None, prog: str = PROG) -> int:
    """Run the pipeline with the settings of the command line ``argv`` (results.md names it)."""
    argv = sys.argv[1:] if argv is None else argv
    run(parse(Config, argv, __doc__, prog=prog), " ".join([prog, *argv]))
    return 0


if __name__ == "__main__":
    sys.exit(exit_code(PROG, main))

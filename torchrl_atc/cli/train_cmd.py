"""``torchrl-atc train {kbsf,ppo,ddmarl,ensemble,ensemble_taught}`` and ``torchrl-atc paper``: the recipes,
run from the installed package.

Everything after the command goes to the recipe's own parser (``torchrl-atc train ppo
--help`` lists its options), so each option is defined once, in the recipe's config. The
command line is read and checked with the recipes' settings (:mod:`torchrl_atc.recipes.configs`,
torch-free) before a recipe is imported, so ``--help`` and every refused option answer at once.
"""

from __future__ import annotations

import importlib
import os

from torchrl_atc.data.paths import ENV_VAR

TRAIN = {
    "kbsf": ("kbsf", {}, "KBSF: random-policy transitions, k-means states, a kernel MDP per width"),
    "ppo": ("ppo", {"method": "ppo"}, "shared PPO over every aircraft (the paper's deep MARL)"),
    "ddmarl": ("ppo", {"method": "ddmarl"}, "Brittain & Wei's DD-MARL: shared PPO over the ownship and intruders"),
    "ensemble": ("ppo", {"method": "ensemble"}, "the paper's ensemble: a PPO arbitrator over the kbsf and ppo runs"),
    "ensemble_taught": ("arbiter", {}, "the ensemble with its arbitrator taught by the look-ahead planner (DAgger)"),
}
"""sub-command → (recipe, the settings it fixes, help)."""


def register(groups) -> None:
    parser = groups.add_parser("train", help="train a method with its recipe (torchrl-atc train METHOD --help)",
                               description="Train a method with its recipe; every option after METHOD is the "
                                           "recipe's (torchrl-atc train METHOD --help lists them).")
    methods = parser.add_subparsers(dest="method", required=True, metavar="METHOD")
    for name, (recipe, fixed, text) in TRAIN.items():
        p = methods.add_parser(name, help=text, add_help=False)
        p.set_defaults(func=_run, recipe=recipe, fixed=fixed, prog=f"torchrl-atc train {name}", forward=True)
    p = groups.add_parser("paper", add_help=False,
                          help="the paper's whole pipeline: train every method, then the table (--quick: minutes)")
    p.set_defaults(func=_run, recipe="paper", fixed={}, prog="torchrl-atc paper", forward=True)


def _run(args) -> int:
    from torchrl_atc.console.options import parse
    from torchrl_atc.data.sources import check_source
    from torchrl_atc.recipes import configs

    if args.data_dir:  # the recipes, and the simulator servers they start, read the data directory from here
        os.environ[ENV_VAR] = args.data_dir
    # --help, a refused option and a bad --source answer before the recipe (and torch) is imported
    settings, presets = configs.RECIPES[args.recipe]
    cfg = parse(settings, args.forwarded, configs.description(args.recipe), presets, prog=args.prog, fixed=args.fixed)
    if getattr(cfg, "source", None):
        check_source(cfg.source)
    recipe = importlib.import_module(f"torchrl_atc.recipes.{args.recipe}")
    return recipe.main(args.forwarded, prog=args.prog, **args.fixed)

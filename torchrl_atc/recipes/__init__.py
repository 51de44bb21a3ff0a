"""The recipes: scripts a user runs and reads top to bottom, like CleanRL's or TorchRL's
sota-implementations, and the code behind ``torchrl-atc train`` and ``torchrl-atc paper``.

- :mod:`~torchrl_atc.recipes.kbsf`: KBSF, collect → fit → width search (``train kbsf``);
- :mod:`~torchrl_atc.recipes.ppo`: the PPO loop of ppo, ddmarl and the ensemble (``train ppo|ddmarl|ensemble``);
- :mod:`~torchrl_atc.recipes.arbiter`: the ensemble's arbitrator taught by the planner, DAgger (``train ensemble_taught``);
- :mod:`~torchrl_atc.recipes.paper`: the paper's whole table (``paper``);
- :mod:`~torchrl_atc.recipes.ablations`, :mod:`~torchrl_atc.recipes.learning_ablations`: the questions behind it;
- :mod:`~torchrl_atc.recipes.collect_ray`: TorchRL's Ray collector over simulator servers on several hosts;
- :mod:`~torchrl_atc.recipes.configs`: the settings of kbsf, ppo, arbiter and paper (torch-free: the command line
  checks them before a recipe is imported).

Each recipe runs as ``python -m torchrl_atc.recipes.NAME --help`` and has ``main(argv=None) -> int``;
siblings import each other as ``from torchrl_atc.recipes import kbsf``.
"""

"""The parts of PPO training that recipes share: methods, checkpoints and run folders, metrics.

- :mod:`~torchrl_atc.training.methods`: what differs between the PPO-trained methods
  (observation transforms, normalisation, networks), their environments, and reloading a
  trained one;
- :mod:`~torchrl_atc.training.checkpoint`: the run folder layout and the one save/load;
- :mod:`~torchrl_atc.training.metrics`: what the loop logs per batch and per training day.
- :mod:`~torchrl_atc.training.jobs`: trainings and evaluations in processes of their own, several at once.

The loop itself is the recipe :mod:`torchrl_atc.recipes.ppo`, readable top to bottom.
"""

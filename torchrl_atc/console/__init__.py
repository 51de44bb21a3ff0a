"""What everything a user runs shares, below both the ``torchrl-atc`` command (:mod:`torchrl_atc.cli`)
and the recipes (:mod:`torchrl_atc.recipes`): options generated from config dataclasses
(:mod:`~torchrl_atc.console.options`) and one-line errors with exit status 2
(:mod:`~torchrl_atc.console.errors`). Here, so that neither of the two imports the other to get them."""

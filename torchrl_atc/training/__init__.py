"""Training loops over ``ATCEnv`` (PPO for the learned methods)."""

"""Rollout logs: MCAP files that Foxglove opens and that read back into TensorDicts."""

from torchrl_atc.record.mcap_log import RolloutRecorder, kbsf_transitions, read_records, read_steps, steps_of

__all__ = ["RolloutRecorder", "kbsf_transitions", "read_records", "read_steps", "steps_of"]

"""Rollout logs: MCAP files that Foxglove opens and that read back into TensorDicts."""

from torchrl_atc.record.mcap_log import (RolloutLog, RolloutRecorder, kbsf_transitions, read_log, read_records,
                                         read_steps, steps_of)
from torchrl_atc.record.recover import Damage, LogDamageWarning, LogFormatError, LogReport, LogScan, repair

__all__ = ["Damage", "LogDamageWarning", "LogFormatError", "LogReport", "LogScan", "RolloutLog", "RolloutRecorder",
           "kbsf_transitions", "read_log", "read_records", "read_steps", "repair", "steps_of"]

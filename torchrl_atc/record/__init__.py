"""Rollout logs: MCAP files that Foxglove opens and that read back into TensorDicts.

Each name is imported from its module on first use (PEP 562), so that looking into a log
(``torchrl_atc.record.reading``, ``traffic``, ``figures``: ``logs inspect``, ``plot``,
``animate``) imports no torch; writing one and reading it into TensorDicts
(``mcap_log``) does.
"""

from importlib import import_module

_MODULES = {
    "mcap_log": ("RolloutRecorder", "kbsf_transitions", "read_steps", "steps_of"),
    "reading": ("RolloutLog", "read_log", "read_records"),
    "recover": ("Damage", "LogDamageWarning", "LogFormatError", "LogReport", "LogScan", "repair"),
}
_MODULE_OF = {name: module for module, names in _MODULES.items() for name in names}

__all__ = sorted(_MODULE_OF)


def __getattr__(name: str):
    if name not in _MODULE_OF:
        raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
    return getattr(import_module(f"{__name__}.{_MODULE_OF[name]}"), name)

"""The NNG bridge between a simulator server process and its clients: transport only.

:mod:`~torchrl_atc.bridge.protocol` is the wire format (versioned binary frames),
:mod:`~torchrl_atc.bridge.server` serves a :class:`~torchrl_atc.sim.session.Session` and
:mod:`~torchrl_atc.bridge.client` talks to one (or spawns it as a child process).
"""

from torchrl_atc.bridge.client import ServerUnavailable, SimClient, spawn
from torchrl_atc.bridge.protocol import ProtocolError, RemoteError, VersionMismatch

__all__ = ["ProtocolError", "RemoteError", "ServerUnavailable", "SimClient", "VersionMismatch", "spawn"]

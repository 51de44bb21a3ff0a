"""The NNG bridge between a simulator server process and its clients (versioned binary frames)."""

from torchrl_atc.bridge.client import ServerUnavailable, SimClient, spawn
from torchrl_atc.bridge.protocol import ProtocolError, RemoteError, VersionMismatch
from torchrl_atc.bridge.service import SessionConfig, SimService

__all__ = [
    "ProtocolError", "RemoteError", "ServerUnavailable", "SessionConfig", "SimClient", "SimService",
    "VersionMismatch", "spawn",
]

"""Addresses of simulator servers: private ipc sockets by default, tcp only when asked.

An ipc socket lives in a directory only its user can enter (``mkdtemp``: mode 0700) and is
itself made mode 0600 by the server. A tcp address without a host binds loopback: serving
to other machines takes naming their interface (or 0.0.0.0) explicitly.
"""

from __future__ import annotations

import tempfile
from pathlib import Path


def private_ipc_url() -> str:
    """A fresh ``ipc://`` address in a new private directory."""
    return f"ipc://{Path(tempfile.mkdtemp(prefix='torchrl-atc-')) / 'sim.sock'}"


def listen_url(url: str | None) -> str:
    """The address a server binds: ``None`` gives a private ipc socket, ``tcp://:PORT``
    (or ``tcp://PORT``) binds 127.0.0.1."""
    if url is None:
        return private_ipc_url()
    if url.startswith("ipc://"):
        return url
    if url.startswith("tcp://"):
        rest = url[len("tcp://"):]
        host, sep, port = rest.rpartition(":")
        if not sep:
            host, port = "", rest
        if not port.isdigit():
            raise ValueError(f"{url!r}: a tcp address needs a port, e.g. tcp://127.0.0.1:5555")
        return f"tcp://{host or '127.0.0.1'}:{port}"
    raise ValueError(f"{url!r}: simulator servers listen on ipc://PATH or tcp://HOST:PORT")


def ipc_path(url: str) -> str | None:
    """The socket file of an ``ipc://`` address, None for others."""
    return url[len("ipc://"):] if url.startswith("ipc://") else None

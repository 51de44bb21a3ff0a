"""Who may talk to a simulator server: a shared secret for clients, an owner token for SHUTDOWN.

A server reachable over tcp needs a shared secret: every request carries it (meta
``secret``) and the server compares it in constant time before it reads anything else.
Clients and servers find it in ``$TORCHRL_ATC_SECRET``, or in the file that
``$TORCHRL_ATC_SECRET_FILE`` (or a server's ``--secret-file``) names. NNG's tcp is not
encrypted: the secret keeps strangers on a network from driving or stopping a server, not an
eavesdropper from reading the traffic (use a private network or an SSH tunnel for that).

The owner token is made by whoever starts a server (``spawn`` does, and passes it in the
child's environment, never on its command line); only a SHUTDOWN that carries it stops the
server. A server started without one can only be stopped by a signal.
"""

from __future__ import annotations

import hmac
import os
import secrets
from pathlib import Path

SECRET_ENV = "TORCHRL_ATC_SECRET"
SECRET_FILE_ENV = "TORCHRL_ATC_SECRET_FILE"
OWNER_ENV = "TORCHRL_ATC_OWNER_TOKEN"
MIN_SECRET_CHARS = 16


def new_token() -> str:
    """A fresh random token (128 bits, hex)."""
    return secrets.token_hex(16)


def load_secret(path: str | Path | None = None) -> str | None:
    """The shared secret: the contents of ``path`` (or of ``$TORCHRL_ATC_SECRET_FILE``),
    else ``$TORCHRL_ATC_SECRET``, else None. Surrounding whitespace is ignored.

    Raises:
        ValueError: the file is unreadable, or the secret is shorter than
            :data:`MIN_SECRET_CHARS` characters (easy to guess).
    """
    path = path or os.environ.get(SECRET_FILE_ENV)
    if path:
        try:
            secret = Path(path).expanduser().read_text().strip()
        except (OSError, UnicodeDecodeError) as exc:
            raise ValueError(f"cannot read the shared secret from {path}: {exc.__class__.__name__}") from None
        where = str(path)
    else:
        secret, where = os.environ.get(SECRET_ENV, "").strip(), f"${SECRET_ENV}"
        if not secret:
            return None
    if len(secret) < MIN_SECRET_CHARS:
        raise ValueError(f"the shared secret in {where} has {len(secret)} characters; use at least "
                         f"{MIN_SECRET_CHARS} (e.g. python -c 'import secrets; print(secrets.token_hex(16))')")
    return secret


def matches(given, expected: str) -> bool:
    """Whether a request's token equals ``expected`` (constant time; non-strings never match)."""
    return isinstance(given, str) and hmac.compare_digest(given.encode(), expected.encode())

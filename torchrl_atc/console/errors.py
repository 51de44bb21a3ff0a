"""What a command does with an error a user can fix: one line on stderr and exit status 2.

Bad options, bad or missing data, refused requests of a simulator server (which keep their
built-in type across the bridge), a server that is gone: each is printed as
``PROG: error: MESSAGE`` (only its first line: a server's message can be long). Anything
else is a bug and keeps its traceback; so does everything with ``TORCHRL_ATC_TRACEBACK=1``.
"""

from __future__ import annotations

import os
import sys
from collections.abc import Callable

from torchrl_atc.bridge.client import ServerUnavailable
from torchrl_atc.bridge.protocol import RemoteError
from torchrl_atc.sim.slots import SlotsExhaustedError

USER_ERRORS = (ValueError, LookupError, OSError, RemoteError, ServerUnavailable, SlotsExhaustedError)


def exit_code(prog: str, main: Callable[..., int | None], *args) -> int:
    """``main(*args)``'s exit code (0 unless it returns an int), or 2 after one line for an error
    of :data:`USER_ERRORS`."""
    try:
        code = main(*args)
        return code if isinstance(code, int) else 0
    except USER_ERRORS as exc:
        if os.environ.get("TORCHRL_ATC_TRACEBACK"):
            raise
        message = str(exc).strip().splitlines() or [type(exc).__name__]
        print(f"{prog}: error: {message[0]}", file=sys.stderr)
        return 2

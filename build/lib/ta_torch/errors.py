"""Errors a user can fix, and the checks that raise them.

Every error a user can fix (a config value, a track, a partition, a file that does not match the run, a memory
budget) derives from ``UserError``. The ``ta-torch`` command prints such an error as one line,
``ta-torch: error: <message>``, and exits with status 2; anything else is a bug and keeps its traceback.
"""

from __future__ import annotations

import sys

PROG = "ta-torch"
USER_ERROR_STATUS = 2


class UserError(Exception):
    """An error the user can fix; its message names the key, tile or file and what would be accepted."""


class ConfigError(UserError, ValueError):
    """A config value that cannot run; the message names the key and what would be accepted."""


def check_positive_int(key: str, value, error: type[Exception] = ConfigError) -> int:
    """``value`` if it is an integer >= 1 (not a bool), else ``error`` naming ``key``."""
    if not isinstance(value, int) or isinstance(value, bool) or value < 1:
        raise error(f"{key} must be a positive integer (1, 2, ...); got {value!r}")
    return value


def check_rates(group: str, obj, error: type[Exception] = ConfigError) -> None:
    """Refuse a step size ``alpha`` outside ``(0, 1]`` and exploration rates outside ``[0, 1]``."""
    if not 0 < obj.alpha <= 1:
        raise error(f"{group}.alpha must be in (0, 1]; got {obj.alpha}")
    for key in ("epsilon_start", "epsilon_end"):
        if not 0 <= getattr(obj, key) <= 1:
            raise error(f"{group}.{key} must be in [0, 1]; got {getattr(obj, key)}")


def exit_on_user_error(fn, *args, **kwargs):
    """``fn(*args, **kwargs)``; a ``UserError`` becomes one line, ``ta-torch: error: <message>``, on stderr and exit
    status 2 (``SystemExit``, which Hydra lets through)."""
    try:
        return fn(*args, **kwargs)
    except UserError as err:
        print(f"{PROG}: error: {err}", file=sys.stderr)
        sys.exit(USER_ERROR_STATUS)

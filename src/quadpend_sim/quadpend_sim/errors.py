"""Exception base of the quadpend packages.

Every error a user can cause (a bad parameter, a bad file, a bad message) is raised as a subclass of
:class:`QuadpendError` with a one-line message that names the offending value, so command-line tools can
print ``str(error)`` and exit 1 without a traceback (:func:`reports_errors`).
"""

from __future__ import annotations

import functools
import sys
from collections.abc import Callable

#: the exit status of a command or node stopped by SIGINT/SIGTERM before its end (a shell's 128 + SIGINT)
EXIT_INTERRUPTED = 130


class QuadpendError(Exception):
    """Base class of every error the quadpend packages raise on purpose."""


class ConfigError(QuadpendError, ValueError):
    """A parameter, setting or configuration file is invalid (message names key and value)."""


class InputError(QuadpendError, ValueError):
    """A message or command carries a value that cannot be used (NaN, Inf, out of range)."""


class BagError(QuadpendError):
    """A bag is missing, corrupt, truncated or lacks the expected topics."""


class DivergenceError(QuadpendError):
    """The simulated state blew up (non-finite, swing beyond its limit)."""


def report_error(command: str, error: Exception) -> int:
    """Print ``quadpend <command>: <error>`` (one line) on stderr; returns the exit status 1."""
    print(f"quadpend {command}: {error}", file=sys.stderr)
    return 1


def reports_errors(command: str) -> Callable[[Callable[[list[str]], int]], Callable[[list[str]], int]]:
    """Decorator of a ``*_command(argv) -> int``: a QuadpendError it raises is reported
    (:func:`report_error`) and the command returns 1."""

    def decorate(function: Callable[[list[str]], int]) -> Callable[[list[str]], int]:
        @functools.wraps(function)
        def command_function(argv: list[str]) -> int:
            try:
                return function(argv)
            except QuadpendError as error:
                return report_error(command, error)

        return command_function

    return decorate

"""Exception base of the quadpend packages.

Every error a user can cause (a bad parameter, a bad file, a bad message) is raised as a subclass of
:class:`QuadpendError` with a one-line message that names the offending value, so command-line tools can
print ``str(error)`` and exit 1 without a traceback (:func:`reports_errors`).
"""

from __future__ import annotations

import functools
import os
import sys
from collections.abc import Callable
from pathlib import Path

#: the exit status of a command or node stopped by SIGINT/SIGTERM before its end (a shell's 128 + SIGINT)
EXIT_INTERRUPTED = 130
#: sim_node's exit status (and `quadpend headless`'s) for a run that went beyond its divergence limits
EXIT_DIVERGED = 3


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


class OuterLoopError(QuadpendError):
    """An outer loop (a plug-in's, typically) could not be built, raised in its step, or returned something
    other than an AttitudeSetpoint (message names the loop, the tick and what it raised or returned)."""


def check_creatable(directory: Path) -> None:
    """ConfigError (one line) unless ``directory`` could be made: its nearest existing ancestor is a directory
    this process may write. A command checks its output directory so before its work, not after."""
    target = ancestor = Path(os.path.abspath(directory))
    while not ancestor.exists() and ancestor != ancestor.parent:
        ancestor = ancestor.parent
    if not ancestor.is_dir():
        raise ConfigError(f"{directory}: cannot create the directory: {ancestor} is not a directory")
    if ancestor != target and not os.access(ancestor, os.W_OK | os.X_OK):
        raise ConfigError(f"{directory}: cannot create the directory: {ancestor} is not writable")


def make_directory(directory: Path, *, exist_ok: bool = True) -> Path:
    """``directory`` made with its parents; a ConfigError (one line) when it cannot be."""
    try:
        Path(directory).mkdir(parents=True, exist_ok=exist_ok)
    except FileExistsError:
        if not exist_ok:
            raise ConfigError(f"{directory} already exists; choose a new directory") from None
        raise ConfigError(f"{directory}: cannot create the directory: a file has its name") from None
    except OSError as error:
        raise ConfigError(f"{directory}: cannot create the directory: {error.strerror or error}") from None
    return Path(directory)


def write_whole(path: Path, text: str) -> None:
    """Write ``text`` to ``path`` through a temporary sibling replaced into place, so that a reader (or a Ctrl-C
    while writing) never leaves part of it: ``path`` holds the new text or what it held before. OSError as raised."""
    path = Path(path)
    temporary = path.with_name(f".tmp-{path.name}")
    temporary.write_text(text)
    os.replace(temporary, path)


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

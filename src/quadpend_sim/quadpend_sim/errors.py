"""Exception base of the quadpend packages.

Every error a user can cause (a bad parameter, a bad file, a bad message) is raised as a subclass of
:class:`QuadpendError` with a one-line message that names the offending value, so command-line tools can
print ``str(error)`` and exit 1 without a traceback.
"""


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

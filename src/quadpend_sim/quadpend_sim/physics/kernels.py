"""The plant's compiled kernels as the package calls them, from the build this process runs.

The kernels are written once, in :mod:`quadpend_sim.physics.numba_kernels`, and compiled two ways:

- ``aot``: ahead of time by ``colcon build`` into ``quadpend_sim.physics._plant_kernels``
  (:mod:`quadpend_sim.physics.aot`); importing this module then takes a few milliseconds (the extension and
  the digest of the sources) and loads no numba;
- ``jit``: by numba at the first call, its machine code cached on disk next to ``numba_kernels.py``.

:data:`BUILD` is chosen once, at import, by ``QUADPEND_PLANT_KERNELS``:

- ``auto`` (the default): ``aot`` when the extension is installed and was compiled from the sources installed
  beside it, else ``jit`` (with one line on stderr when the extension is there but stale or does not load);
- ``aot``: the extension, or a :class:`~quadpend_sim.errors.ConfigError` saying why it cannot be used;
- ``jit``: numba's JIT, whatever is installed.

Both builds compile the same float operations (no ``fastmath``) and give the same bits. The array layouts are
in :mod:`quadpend_sim.physics.layout`.
"""

from __future__ import annotations

import importlib
import os
import sys
from types import ModuleType

from quadpend_sim.errors import ConfigError
from quadpend_sim.physics import aot

#: the environment variable that chooses the build
BUILD_ENV = "QUADPEND_PLANT_KERNELS"
BUILDS = ("auto", "aot", "jit")


def _ahead_of_time_build() -> tuple[ModuleType | None, bool, str]:
    """The compiled extension if it is installed and current, else ``None``; whether it is installed at
    all; why it cannot be used."""
    name = f"{__package__}.{aot.EXTENSION_NAME}"
    try:
        extension = importlib.import_module(name)
    except ModuleNotFoundError as error:
        if error.name != name:
            raise
        return None, False, f"the compiled extension {aot.EXTENSION_NAME} is not installed"
    except ImportError as error:  # there, but it does not load (a damaged file, another numpy ABI)
        return None, True, f"the compiled extension {aot.EXTENSION_NAME} does not load: {error}"
    try:
        installed = aot.source_digest()
    except OSError as error:  # e.g. an install without the .py sources
        return None, True, f"the kernel sources of the compiled extension cannot be read ({error})"
    built_from = extension.source_digest()
    if built_from != installed:
        return None, True, (f"the compiled extension {aot.EXTENSION_NAME} was built from other kernel sources "
                            f"(digest {built_from:x}, installed {installed:x}); rebuild with colcon build")
    return extension, True, ""


def _load() -> tuple[ModuleType, str]:
    choice = os.environ.get(BUILD_ENV, "auto")
    if choice not in BUILDS:
        raise ConfigError(f"{BUILD_ENV} must be one of {', '.join(BUILDS)}, got {choice!r}")
    if choice != "jit":
        module, installed, why_not = _ahead_of_time_build()
        if module is not None:
            return module, "aot"
        if choice == "aot":
            raise ConfigError(f"{BUILD_ENV}=aot: {why_not}")
        if installed:
            print(f"quadpend: {why_not}; using numba's JIT", file=sys.stderr)
    from quadpend_sim.physics import numba_kernels

    return numba_kernels, "jit"


_build, BUILD = _load()

mass_matrix_entries = _build.mass_matrix_entries
bias_terms = _build.bias_terms
planar_accelerations = _build.planar_accelerations
derivative_into = _build.derivative_into
wind_forces_into = _build.wind_forces_into
rotor_inverse = _build.rotor_inverse
allocate_into = _build.allocate_into
link_forces_into = _build.link_forces_into
refresh_link_forces = _build.refresh_link_forces
plant_step = _build.plant_step


def compile_all() -> float:
    """Make every kernel ready to call, and return the seconds it took: with ``jit``, compile them or load
    them from numba's cache (about 0.6 s from the cache, numba's CPU target set-up), so that a node pays it
    before its first tick; with ``aot``, nothing to do."""
    if BUILD == "aot":
        return 0.0
    from quadpend_sim.physics import numba_kernels

    return numba_kernels.compile_all()

"""Ahead-of-time build of the plant's kernels: :mod:`quadpend_sim.physics.numba_kernels` compiled by numba's
``numba.pycc`` into the extension module ``quadpend_sim.physics._plant_kernels``.

``colcon build`` builds it (``src/quadpend_sim/setup.py`` adds :func:`plant_kernels_extension` to
``ext_modules``). A process that loads it imports neither numba nor LLVM: numba's import and its CPU target's
set-up at the first call of a cached JIT kernel cost about 1 s of a ``quadpend headless`` process
(docs/performance.md, "The plant compiled ahead of time").

The extension records :func:`source_digest` of the files it was compiled from. :mod:`quadpend_sim.physics.kernels`
uses it only when that digest is the one of the files installed beside it, so an edited kernel is never run
from a stale build; otherwise it falls back to numba's JIT.

This module imports numba only inside :func:`plant_kernels_compiler`, so reading the digest costs a hash.
"""

from __future__ import annotations

import warnings
from pathlib import Path

#: the module name of the compiled extension, inside this package
EXTENSION_NAME = "_plant_kernels"

#: the files whose content the compiled code depends on: the kernels, their layouts, the signatures below
_SOURCES = ("numba_kernels.py", "layout.py", "aot.py")

#: every kernel :mod:`quadpend_sim.physics.kernels` exposes, with the argument types its callers pass (float64
#: arrays of any layout, floats, bools). The compiled entry points convert arguments without checking them, so
#: the callers (dynamics, plant, rotors) pass float64 arrays, as they do for the JIT's single specialisation.
SIGNATURES = {
    "mass_matrix_entries": "UniTuple(f8, 7)(f8[:], f8, f8, f8, f8, f8)",
    "bias_terms": "UniTuple(f8, 4)(f8[:], f8, f8, f8, f8, f8, f8, f8)",
    "planar_accelerations": "UniTuple(f8, 4)(f8[:], f8, f8, f8, f8, f8, f8, f8, f8)",
    "derivative_into": "void(f8[:], f8[:], f8[:], f8[:], b1, f8[:])",
    "wind_forces_into": "void(f8[:], f8, f8[:])",
    "rotor_inverse": "UniTuple(f8, 4)(f8, f8, f8, f8, f8, f8, f8)",
    "allocate_into": "b1(f8[:], f8[:], f8[:], f8[:])",
    "link_forces_into": "void(f8[:], f8[:], f8[:], f8[:], f8[:])",
    "refresh_link_forces": "void(f8[:, :], f8[:])",
    "plant_step": "i8(f8[:, :], f8[:], f8[:], f8)",
}


def source_digest(directory: Path | None = None) -> int:
    """A 32-bit CRC of the kernel sources in ``directory`` (default: this package's directory).

    It tells a stale build from a current one, which a CRC does as well as a cryptographic hash, and zlib is
    loaded already where ``hashlib`` would add about 5 ms to every process."""
    import zlib

    directory = Path(__file__).parent if directory is None else directory
    digest = 0
    for name in _SOURCES:
        digest = zlib.crc32((directory / name).read_bytes(), zlib.crc32(name.encode(), digest))
    return digest


def plant_kernels_compiler():
    """A ``numba.pycc.CC`` that compiles every kernel of :data:`SIGNATURES`, plus ``source_digest()``.

    Each kernel is exported through a wrapper that calls the ``@njit`` function: pycc compiles an exported
    function's own body with Python's error model (a division by zero raises), while a called ``@njit``
    function keeps its ``error_model="numpy"`` (IEEE inf/NaN), the model of the JIT build.
    """
    with warnings.catch_warnings():
        # pycc is "pending deprecation" since numba 0.57, until numba ships its replacement; the pinned numba
        # has it; without it the package builds with the JIT only (src/quadpend_sim/setup.py)
        warnings.filterwarnings("ignore", message="The 'pycc' module is pending deprecation")
        from numba.pycc import CC

    from quadpend_sim.physics import numba_kernels as k

    compiler = CC(EXTENSION_NAME, source_module=__name__)
    digest = source_digest()
    wrappers = {
        "mass_matrix_entries": lambda c, s1, c1, s2, c2, c12: k.mass_matrix_entries(c, s1, c1, s2, c2, c12),
        "bias_terms": lambda c, s1, c1, s2, c2, s12, w1, w2: k.bias_terms(c, s1, c1, s2, c2, s12, w1, w2),
        "planar_accelerations": lambda c, th1, th2, w1, w2, qx, qz, q1, q2: k.planar_accelerations(
            c, th1, th2, w1, w2, qx, qz, q1, q2),
        "derivative_into": lambda s, u, c, wind6, has_wind, out: k.derivative_into(s, u, c, wind6, has_wind, out),
        "wind_forces_into": lambda wind_model, t_s, wind6: k.wind_forces_into(wind_model, t_s, wind6),
        "rotor_inverse": lambda u1, u2, u3, u4, b, d, arm: k.rotor_inverse(u1, u2, u3, u4, b, d, arm),
        "allocate_into": lambda rotor, command, omega_sq, applied: k.allocate_into(rotor, command, omega_sq, applied),
        "link_forces_into": lambda c, s, d, wind6, link: k.link_forces_into(c, s, d, wind6, link),
        "refresh_link_forces": lambda buf, wind_model: k.refresh_link_forces(buf, wind_model),
        "plant_step": lambda buf, wind_model, command, dt_s: k.plant_step(buf, wind_model, command, dt_s),
    }
    assert wrappers.keys() == SIGNATURES.keys()
    for name, signature in SIGNATURES.items():
        compiler.export(name, signature)(wrappers[name])
    compiler.export("source_digest", "i8()")(lambda: digest)
    return compiler


def plant_kernels_extension():
    """The setuptools extension of :func:`plant_kernels_compiler`. It depends on every file of the digest, so
    a build after an edit of any of them compiles again. Raises ``ModuleNotFoundError`` without numba.pycc and
    ``RuntimeError`` without a working C compiler (numba's toolchain check); ``src/quadpend_sim/setup.py``
    then builds the package without it, and the kernels run under numba's JIT."""
    directory = Path(__file__).parent
    return plant_kernels_compiler().distutils_extension(
        optional=True, depends=[str(directory / name) for name in _SOURCES])

"""The plant's two builds (quadpend_sim.physics.kernels): the ahead-of-time extension that colcon build
compiles and numba's JIT, from the one source ``numba_kernels.py``; which one a process runs, and that both
fly the same bits."""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
from pathlib import Path

import pytest
from conftest import paper_section

import quadpend_sim

#: every kernel through its numpy-facing caller: a plant with wind and motor lag (RK4 and Euler), the
#: allocation near saturation, and the analysis functions; prints the build and a digest of every result
_EXERCISE_EVERY_KERNEL = r"""
import hashlib, json, sys
import numpy as np
from quadpend_sim.physics import dynamics, kernels, rotors
from quadpend_sim.physics.plant import Plant
from quadpend_sim.settings.schema import PlantSettings, VehicleParams, WindSettings

vehicle, wind = json.loads(sys.argv[1])
params = VehicleParams(**vehicle).replace(motor_time_constant_s=0.03)
wind = WindSettings(**wind).replace(enabled=True, quad_mean_force_n=0.3, mass2_gust_amplitude_n=0.2)
digest = hashlib.sha256()
x0 = np.zeros(16)
x0[6], x0[7], x0[14] = 0.2, -0.1, 0.5
for settings in (PlantSettings(integrator="rk4", rk4_substeps=2), PlantSettings(integrator="euler", rk4_substeps=1)):
    plant = Plant(params, settings, x0, wind, thrust_coefficient_scale=0.97)
    for k in range(300):
        command = np.array([params.hover_thrust_n * (1.0 + 0.8 * np.sin(0.05 * k)), 0.02 * np.cos(0.1 * k),
                            0.03 * np.sin(0.07 * k), 0.001])
        result = plant.step(command, 0.01)
        digest.update(plant.state.tobytes())
        digest.update(result.applied_inputs.tobytes())
        digest.update(np.array(result.saturated, dtype=float).tobytes())
    forces = result.link_forces
    digest.update(np.concatenate([forces.link1_on_quad_n, forces.link2_on_mass2_n]).tobytes())
state = plant.state
digest.update(dynamics.planar_mass_matrix(0.3, -0.2, params).tobytes())
digest.update(dynamics.planar_bias_forces(0.3, -0.2, 1.0, -2.0, params).tobytes())
digest.update(dynamics.state_derivative(state, command, params, plant.wind_forces(1.5)).tobytes())
digest.update(dynamics.planar_state_derivative(state[[0, 2, 6, 7, 8, 10, 14, 15]], 12.0, 0.1, 0.05,
                                               params).tobytes())
digest.update(rotors.rotor_speeds_sq_from_inputs(command, params).tobytes())
allocation = rotors.RotorAllocator(params, 1.0).allocate(command * 5.0)
digest.update(np.concatenate([allocation.rotor_speeds_sq, allocation.applied_inputs, [allocation.saturated]]).tobytes())
print(json.dumps([kernels.BUILD, "numba" in sys.modules, float(state[0]), digest.hexdigest()]))
"""


def _run(code: str, *args: str, build: str | None = None, env: dict | None = None,
         timeout: float = 170) -> subprocess.CompletedProcess:
    env = dict(os.environ if env is None else env)
    env.pop("QUADPEND_PLANT_KERNELS", None)
    if build is not None:
        env["QUADPEND_PLANT_KERNELS"] = build
    return subprocess.run([sys.executable, "-c", code, *args], capture_output=True, text=True, env=env,
                          timeout=timeout)


def test_the_built_workspace_runs_the_plant_ahead_of_time_compiled_without_numba():
    """colcon build compiles the kernels (bootstrap.sh requires the C compiler it needs), so a process
    imports neither numba nor llvmlite."""
    done = _run("import json, sys; from quadpend_sim.physics import kernels; "
                "print(json.dumps([kernels.BUILD, sorted(m for m in ('numba', 'llvmlite') if m in sys.modules)]))")
    assert done.returncode == 0, done.stderr
    assert json.loads(done.stdout) == ["aot", []]
    assert done.stderr == ""


def test_the_ahead_of_time_and_the_jit_build_give_the_same_bits(params):
    """The same float operations in both builds (no fastmath): every kernel, through the plant and the
    analysis functions, with wind, motor lag, RK4 and Euler, rotor saturation and model mismatch."""
    settings = json.dumps([paper_section("/**")["vehicle"], paper_section("sim_node")["wind"]])
    results = {}
    for build in ("aot", "jit"):
        done = _run(_EXERCISE_EVERY_KERNEL, settings, build=build)
        assert done.returncode == 0, done.stderr
        results[build] = json.loads(done.stdout.strip().splitlines()[-1])
    assert results["aot"][:2] == ["aot", False]
    assert results["jit"][:2] == ["jit", True]
    assert abs(results["aot"][2]) > 0.01  # the vehicle moved: the digest covers a real flight
    assert results["aot"][2:] == results["jit"][2:]


_DIVIDE_BY_ZERO = ("import json, numpy as np; from quadpend_sim.physics import kernels, layout; "
                   "out = np.zeros(16); consts = np.zeros(layout.CONSTANTS_SIZE); "
                   "kernels.derivative_into(np.zeros(16), np.array([1.0, 0.1, 0.1, 0.1]), consts, np.zeros(6), "
                   "False, out); print(json.dumps([kernels.BUILD, int(np.isfinite(out).sum())]))")


@pytest.mark.parametrize("build", ["aot", "jit"])
def test_a_division_by_zero_in_a_kernel_gives_ieee_inf_or_nan_in_both_builds(build):
    """numpy's error model in both builds: a degenerate vehicle (zero masses and inertias) makes the
    derivative non-finite, which the plant reports as a divergence, instead of raising ZeroDivisionError
    from compiled code (the ahead-of-time build compiles an exported function's own body with Python's model,
    hence the wrappers in quadpend_sim.physics.aot)."""
    done = _run(_DIVIDE_BY_ZERO, build=build)
    assert done.returncode == 0, done.stderr
    reported_build, finite = json.loads(done.stdout)
    assert reported_build == build
    assert finite < 16


@pytest.fixture
def copied_package(tmp_path) -> Path:
    """A copy of the installed quadpend_sim package (with its compiled extension), first on PYTHONPATH."""
    installed = Path(quadpend_sim.__file__).parent
    shutil.copytree(installed, tmp_path / "quadpend_sim", ignore=shutil.ignore_patterns("__pycache__"))
    return tmp_path


def _env_first(path: Path) -> dict:
    return dict(os.environ, PYTHONPATH=os.pathsep.join([str(path), os.environ.get("PYTHONPATH", "")]))


_WHICH_BUILD = ("import quadpend_sim.errors as e\n"
                "try:\n"
                "    from quadpend_sim.physics import kernels\n"
                "    print(kernels.BUILD)\n"
                "except e.ConfigError as error:\n"
                "    print('error:', error)\n")


@pytest.mark.parametrize("edited", ["numba_kernels.py", "layout.py", "aot.py"])
def test_an_extension_built_from_other_kernel_sources_is_never_run(copied_package, edited):
    """An edited kernel source, layout or signature (a symlink install, a hand edit) makes the compiled
    extension stale: the default falls back to the JIT with one line on stderr, and
    ``QUADPEND_PLANT_KERNELS=aot`` refuses in one line."""
    source = copied_package / "quadpend_sim" / "physics" / edited
    assert list(source.parent.glob("_plant_kernels.*")), "the copy has the compiled extension"
    env = _env_first(copied_package)
    assert _run(_WHICH_BUILD, env=env).stdout.strip() == "aot"
    source.write_text(source.read_text() + "\n# edited after the build\n")
    stale = _run(_WHICH_BUILD, env=env)
    assert stale.returncode == 0, stale.stderr
    assert stale.stdout.strip() == "jit"
    lines = stale.stderr.strip().splitlines()
    assert len(lines) == 1
    assert "built from other kernel sources" in lines[0] and "rebuild with colcon build" in lines[0]
    assert lines[0].endswith("using numba's JIT")
    refused = _run(_WHICH_BUILD, build="aot", env=env)
    assert refused.stdout.startswith("error: QUADPEND_PLANT_KERNELS=aot: the compiled extension _plant_kernels "
                                     "was built from other kernel sources")


def test_the_digest_covers_every_module_of_the_package_that_the_kernels_import():
    """numba freezes the globals a kernel reads (the layout's indices) into its machine code, so every
    quadpend_sim module that numba_kernels.py imports must be in the digest."""
    import ast

    from quadpend_sim.physics import aot

    source = Path(aot.__file__).with_name("numba_kernels.py")
    imported = {node.module for node in ast.walk(ast.parse(source.read_text()))
                if isinstance(node, ast.ImportFrom) and node.module and node.module.startswith("quadpend_sim")}
    assert imported == {"quadpend_sim.physics.layout"}
    assert {module.rsplit(".", 1)[1] + ".py" for module in imported} <= set(aot._SOURCES)
    assert {"numba_kernels.py", "aot.py"} <= set(aot._SOURCES)


def test_an_extension_that_does_not_load_falls_back_to_the_jit_with_one_line(copied_package):
    for extension in (copied_package / "quadpend_sim" / "physics").glob("_plant_kernels.*"):
        extension.write_bytes(b"\0" * 64)
    env = _env_first(copied_package)
    damaged = _run(_WHICH_BUILD, env=env)
    assert damaged.stdout.strip() == "jit"
    lines = damaged.stderr.strip().splitlines()
    assert len(lines) == 1 and "the compiled extension _plant_kernels does not load" in lines[0]
    refused = _run(_WHICH_BUILD, build="aot", env=env)
    assert refused.stdout.startswith("error: QUADPEND_PLANT_KERNELS=aot: the compiled extension _plant_kernels "
                                     "does not load")


def test_without_the_extension_the_jit_runs_quietly_and_aot_says_it_is_missing(copied_package):
    for extension in (copied_package / "quadpend_sim" / "physics").glob("_plant_kernels.*"):
        extension.unlink()
    env = _env_first(copied_package)
    fallback = _run(_WHICH_BUILD, env=env)
    assert (fallback.stdout.strip(), fallback.stderr) == ("jit", "")
    refused = _run(_WHICH_BUILD, build="aot", env=env)
    assert refused.stdout.startswith("error: QUADPEND_PLANT_KERNELS=aot: the compiled extension _plant_kernels "
                                     "is not installed")


def test_a_bad_build_choice_is_one_line_that_names_it():
    done = _run(_WHICH_BUILD, build="fast")
    assert done.stdout.strip() == "error: QUADPEND_PLANT_KERNELS must be one of auto, aot, jit, got 'fast'"


def test_a_build_compiles_the_extension_again_after_an_edit_of_any_file_of_its_digest():
    """setuptools relinks an extension only when a file it depends on is newer than it: every file of the
    digest must be among them, or the build would keep a stale extension that the JIT then replaces. (In a
    subprocess: building the extension object patches setuptools' build_ext.)"""
    probe = ("import json; from pathlib import Path; from quadpend_sim.physics import aot; "
             "e = aot.plant_kernels_extension(); "
             "print(json.dumps([e.name, e.optional, sorted(Path(p).name for p in e.depends "
             "if Path(p).parent == Path(aot.__file__).parent), sorted(aot._SOURCES)]))")
    done = _run(probe)
    assert done.returncode == 0, done.stderr
    name, optional, depends, sources = json.loads(done.stdout.strip().splitlines()[-1])
    assert (name, optional) == ("quadpend_sim.physics._plant_kernels", True)
    assert set(sources) <= set(depends)

"""The experiment engine: spec expansion, sweeps (local pool and Ray) against headless runs, resume after
SIGKILL, failure rows, the plant-only model mismatch, and a tuning smoke study."""

from __future__ import annotations

import json
import os
import shlex
import signal
import socket
import subprocess
import sys
import threading
import time
from pathlib import Path

import numpy as np
import pyarrow.dataset as ds
import pytest
import yaml

from quadpend_control.controllers.outer_loop import MPCOuterLoop
from quadpend_control.experiments import cli as experiments_cli
from quadpend_control.experiments import spec as specs
from quadpend_control.experiments.sweep import run_plan
from quadpend_control.experiments.worker import run_layers
from quadpend_control.runner import headless
from quadpend_sim.errors import ConfigError
from quadpend_sim.settings import config

# Short runs keep the suite fast; every comparison below is exact, so the length does not matter.
SHORT = "duration_s=3.0"
CONFIG_DIR = Path(__file__).resolve().parents[1] / "config"
# the only columns that differ between two flights of a run: wall-clock times
VOLATILE = {"wall_time_s", "finished_utc", *specs.TIMING_METRICS}


def write_spec(tmp_path: Path, name: str, body: dict) -> Path:
    path = tmp_path / f"{name}.yaml"
    path.write_text(yaml.safe_dump({"name": name, **body}, sort_keys=False))
    return path


def plan_of(path: Path) -> specs.Plan:
    return specs.expand(specs.load_spec(path, specs.SweepSpec), path)


def parts(directory: Path) -> list[Path]:
    """The Parquet parts a sweep has written so far."""
    return sorted((directory / "runs").glob("part-*.parquet")) if (directory / "runs").is_dir() else []


def rows(directory: Path) -> list[dict]:
    table = ds.dataset(str(directory / "runs"), format="parquet").to_table()
    return sorted(table.to_pylist(), key=lambda r: r["run_id"])


EIGHT_RUNS = {
    "set": [SHORT, "sim_node.noise.position_std_m=0.001"],
    "outer": ["pd", "mpc"],
    "grid": {"trajectory_node.motion_duration_s": [8.0, 12.0]},
    "monte_carlo": {"samples": 2, "seed": 11, "seed_keys": ["sim_node.noise.seed"],
                    "factors": {"sim_node.plant_overrides.mass2_scale":
                                {"distribution": "uniform", "low": 0.8, "high": 1.2}}},
}


# ------------------------------------------------------------------------------------------ expansion

def test_expansion_is_grid_times_samples_times_outer_with_deterministic_distinct_seeds(tmp_path):
    path = write_spec(tmp_path, "expand", {
        "set": [SHORT], "outer": ["pd", "mpc"],
        "grid": {"trajectory_node.motion_duration_s": [8, 12, 20],
                 "mpc_node.input_weights": [[1, 1e2, 1e2], [1, 1e4, 1e4]]},
        "monte_carlo": {"samples": 5, "seed": 7, "seed_keys": ["sim_node.noise.seed"], "factors": {
            "vehicle.mass1_kg": {"distribution": "normal", "mean": 0.3, "std": 0.01},
            "mpc_node.state_weights[3]": {"distribution": "log_uniform", "low": 10, "high": 1000},
            "sim_node.plant_overrides.link1_length_scale":
                {"distribution": "uniform", "low": 0.8, "high": 1.2}}}})
    plan = plan_of(path)
    assert len(plan.tasks) == 2 * 3 * 2 * 5
    assert len({t.config_hash for t in plan.tasks}) == len(plan.tasks)
    again = plan_of(path)
    assert [(t.run_id, t.seed, t.overrides) for t in again.tasks] == \
        [(t.run_id, t.seed, t.overrides) for t in plan.tasks]
    seeds = {t.sample: t.seed for t in plan.tasks}
    assert len(set(seeds.values())) == 5, "every Monte-Carlo sample has its own seed"
    for task in plan.tasks:
        assert task.seed == seeds[task.sample], "a sample keeps its seed across grid points and outer loops"
        assert config.node_parameters(task.layers, "sim_node")["noise.seed"] == task.seed
        weights = config.node_parameters(task.layers, "mpc_node")["state_weights"]
        assert 10 <= weights[3] < 1000 and weights[3] == task.factors["mpc_node.state_weights[3]"]
        assert 0.8 <= task.factors["sim_node.plant_overrides.link1_length_scale"] < 1.2
    # the draws of a sample are the same for every grid point and outer loop (paired comparisons)
    draws = {(t.sample, t.factors["vehicle.mass1_kg"]) for t in plan.tasks}
    assert len(draws) == 5
    # another seed gives other draws and other seeds
    body = yaml.safe_load(path.read_text())
    body["name"], body["monte_carlo"]["seed"] = "expand2", 8
    path2 = write_spec(tmp_path, "expand2", body)
    assert {t.seed for t in plan_of(path2).tasks}.isdisjoint(seeds.values())


@pytest.mark.parametrize("body, expected", [
    ({"outer": ["mpc"], "colour": "red"}, ["unknown key 'colour'"]),
    ({"grid": {"mpc_node.input_weight": [[1, 2, 3]]}}, ["grid", "mpc_node.input_weight", "did you mean"]),
    ({"monte_carlo": {"samples": 2, "factors": {"trajectory_node.time_law":
                                                {"distribution": "uniform", "low": 0, "high": 1}}}},
     ["trajectory_node.time_law", "not a numeric key"]),
    ({"monte_carlo": {"samples": 2, "factors": {
        "vehicle.mass1_kg": {"distribution": "uniform", "low": 1, "high": 0}}}},
     ["monte_carlo.factors.vehicle.mass1_kg", "high must be > low"]),
    ({"monte_carlo": {"samples": 2, "factors": {"vehicle.mass1_kg": {"distribution": "gamma", "shape": 2}}}},
     ["monte_carlo.factors.vehicle.mass1_kg", "gamma"]),
    ({"grid": {"trajectory_node.motion_duration_s": list(range(1, 101))}, "max_runs": 150},
     ["200 runs", "max_runs = 150"]),
    ({"grid": {"trajectory_node.motion_duration_s": ["fast"]}},
     ["the run {'trajectory_node.motion_duration_s': 'fast'}: ", "motion_duration_s must be a float, got 'fast'"]),
    ({"grid": {"mpc_node.input_weights[5]": [1.0]}}, ["input_weights[5]", "index 5 outside 0..2"]),
    # values of the right type that one run's settings refuse: the grid's, and a draw's
    ({"grid": {"trajectory_node.motion_duration_s": [8.0, -5.0]}},
     ["the run ", "'trajectory_node.motion_duration_s': -5.0", "motion_duration_s must be > 0, got -5.0"]),
    ({"set": ["tick_s=-0.01"]}, ["tick_s", "-0.01"]),
    ({"monte_carlo": {"samples": 3, "seed": 1, "factors": {
        "vehicle.mass2_kg": {"distribution": "uniform", "low": -1.0, "high": -0.5}}}},
     ["the run sample 0 ", "vehicle.mass2_kg must be > 0"]),
])
def test_bad_spec_fails_before_any_run_with_one_line(tmp_path, capsys, body, expected):
    path = write_spec(tmp_path, "bad", body)
    out = tmp_path / "out"
    assert experiments_cli.sweep_command([str(path), "--out", str(out)]) == 1
    err = capsys.readouterr().err
    assert err.startswith("quadpend sweep: ") and err.count("\n") == 1, err
    for text in expected:
        assert text in err, err
    assert "set" in body or "--set" not in err, err  # a factor's bad value is not named as a --set
    assert not out.exists(), "nothing may start for a bad spec"


def test_grid_cap_is_configurable_on_the_command_line(tmp_path, capsys):
    path = write_spec(tmp_path, "cap", {"outer": ["pd"],
                                        "grid": {"trajectory_node.motion_duration_s": [8, 12, 20]}})
    assert experiments_cli.sweep_command([str(path), "--out", str(tmp_path / "o"), "--max-runs", "2"]) == 1
    assert "3 runs, more than max_runs = 2" in capsys.readouterr().err
    for bad in ("0", "-1"):
        assert experiments_cli.sweep_command([str(path), "--out", str(tmp_path / "o"), "--max-runs", bad]) == 1
        assert capsys.readouterr().err == f"quadpend sweep: --max-runs must be >= 1, got {bad}\n"
    assert not (tmp_path / "o").exists()


def test_ray_address_that_does_not_answer_fails_fast(tmp_path, capsys):
    with socket.socket() as probe:  # a port nothing listens on
        probe.bind(("127.0.0.1", 0))
        port = probe.getsockname()[1]
    path = write_spec(tmp_path, "ray", {"set": [SHORT], "outer": ["pd"]})
    code = experiments_cli.sweep_command([str(path), "--out", str(tmp_path / "o"), "--backend", "ray",
                                          "--address", f"127.0.0.1:{port}"])
    err = capsys.readouterr().err
    assert code == 1 and err.count("\n") == 1 and f"Ray does not answer at 127.0.0.1:{port}" in err, err
    assert not (tmp_path / "o" / "runs").exists() or not list((tmp_path / "o" / "runs").iterdir())


@pytest.mark.parametrize("address, fragment", [
    ("ray://[::1", "expected HOST:PORT, ray://HOST:PORT or auto"),
    ("auto", "Could not find any running Ray instance"),  # no `ray start` on this machine
])
def test_a_malformed_or_absent_ray_address_is_one_line(tmp_path, address, fragment):
    # in a process of its own: this one must not import ray before a local instance is started (it reads the
    # setting that binds it to the loopback address at import)
    env = {key: value for key, value in os.environ.items() if key != "RAY_ADDRESS"}
    path = write_spec(tmp_path, "ray", {"set": [SHORT], "outer": ["pd"]})
    done = subprocess.run(["quadpend", "sweep", str(path), "--out", str(tmp_path / "o"), "--backend", "ray",
                           "--address", address], env=env, capture_output=True, text=True, timeout=120)
    assert done.returncode == 1 and done.stderr.count("\n") == 1, done.stderr
    assert f"quadpend sweep: --address {address!r}: {fragment}" in done.stderr, done.stderr


def test_a_driver_that_joins_a_ray_cluster_flies_as_many_runs_at_once_as_the_cluster_has_cpus(tmp_path):
    """RayBackend.workers, a tuning batch: one run per CPU of the cluster it joined (here a one-machine cluster
    started with `ray start --num-cpus 3` on a 2-core machine), not this machine's core count; --workers wins."""
    import tempfile

    with socket.socket() as probe:
        probe.bind(("127.0.0.1", 0))
        port = probe.getsockname()[1]
    ray_dir = Path(tempfile.mkdtemp(prefix="qpray"))  # short: Ray's socket paths live under it
    token = ray_dir / "token"
    token.write_text("0" * 64 + "\n")
    env = {**{k: v for k, v in os.environ.items() if k != "RAY_ADDRESS"}, "RAY_AUTH_TOKEN_PATH": str(token),
           "RAY_ENABLE_WINDOWS_OR_OSX_CLUSTER": "0"}
    started = subprocess.run(["ray", "start", "--head", "--node-ip-address=127.0.0.1", f"--port={port}",
                              "--num-cpus=3", "--include-dashboard=false", "--disable-usage-stats",
                              f"--temp-dir={ray_dir / 'r'}"], env=env, capture_output=True, text=True, timeout=120)
    try:
        assert started.returncode == 0, started.stderr
        probe = ("import sys; from quadpend_control.experiments.backends import RayBackend\n"
                 "for workers in (None, 2):\n"
                 f"    backend = RayBackend(workers, address='127.0.0.1:{port}')\n"
                 "    print(backend.workers); backend.close()\n")
        done = subprocess.run([sys.executable, "-c", probe], env=env, capture_output=True, text=True, timeout=120)
        assert done.returncode == 0, done.stderr
        assert done.stdout.split() == ["3", "2"]
    finally:
        subprocess.run(["ray", "stop", "--force"], env=env, capture_output=True, timeout=120)


# ------------------------------------------------------------------------------------------ sweeps

def test_local_sweep_rows_equal_separate_headless_runs_replayed_by_sweep_show(tmp_path, capsys):
    path = write_spec(tmp_path, "eight", EIGHT_RUNS)
    out = tmp_path / "out"
    assert experiments_cli.sweep_command([str(path), "--out", str(out), "--workers", "2"]) == 0
    table = rows(out)
    assert len(table) == 8 and {r["status"] for r in table} == {"ok"}
    assert len({r["config_hash"] for r in table}) == 8
    capsys.readouterr()
    for row in table:
        assert experiments_cli.sweep_command(["show", str(out), row["run_id"]]) == 0
        command = capsys.readouterr().out.strip()
        result = subprocess.run(shlex.split(command), capture_output=True, text=True, timeout=120)
        assert result.returncode == 0, result.stderr
        metrics = json.loads(result.stdout)
        assert metrics["outer"] == row["outer"]
        for name in set(specs.METRICS) - VOLATILE:
            assert row[name] == metrics[name], \
                f"{row['run_id']} {name}: sweep {row[name]!r} != headless {metrics[name]!r}"
        assert all(isinstance(row[name], float) for name in specs.TIMING_METRICS if row["outer"] == "mpc")
        assert row["sim_node.plant_overrides.mass2_scale"] != 1.0
        assert row["software_version"].startswith("0.1.0")


def test_ray_sweep_gives_the_same_rows_as_the_local_pool(tmp_path):
    path = write_spec(tmp_path, "eight", EIGHT_RUNS)
    plan = plan_of(path)
    run_plan(plan, tmp_path / "local", "local", workers=2)
    summary = run_plan(plan, tmp_path / "ray", "ray", workers=2)
    assert (summary.ok, summary.failed) == (8, 0)
    local, ray = rows(tmp_path / "local"), rows(tmp_path / "ray")
    def strip(table: list[dict]) -> list[dict]:
        return [{k: v for k, v in r.items() if k not in VOLATILE} for r in table]

    assert strip(ray) == strip(local)


def test_local_ray_instance_has_no_dashboard_and_listens_on_localhost_only():
    from quadpend_control.experiments.backends import RayBackend

    backend = RayBackend(workers=1)
    try:
        assert backend.context.address_info["gcs_address"].startswith("127.0.0.1:")
        assert backend.context.address_info["node_ip_address"] == "127.0.0.1"
        assert not backend.context.dashboard_url
    finally:
        backend.close()
        backend.close()  # safe twice


def _group_alive(pgid: int) -> bool:
    try:
        os.killpg(pgid, 0)
    except ProcessLookupError:
        return False
    return True


#: runs of the interrupted sweeps below: enough that a kill lands mid-sweep (a 2 s PD-PD run takes milliseconds)
INTERRUPTED_SAMPLES = 400


def test_sweep_killed_with_sigkill_resumes_to_a_complete_table_without_duplicates(tmp_path):
    path = write_spec(tmp_path, "resume", {
        "set": ["duration_s=2.0"], "outer": ["pd"],
        "monte_carlo": {"samples": INTERRUPTED_SAMPLES, "seed": 5, "factors": {
            "sim_node.plant_overrides.mass1_scale": {"distribution": "uniform", "low": 0.8, "high": 1.2}}}})
    out = tmp_path / "out"
    plan = plan_of(path)
    env = dict(os.environ)
    command = ["quadpend", "sweep", str(path), "--out", str(out), "--workers", "2", "--flush-every", "0.1"]

    for kill_after_parts in (1, 3):  # two kills at different moments, each mid-sweep
        before = len(parts(out))
        proc = subprocess.Popen(command, env=env, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL,
                                start_new_session=True)
        deadline = time.monotonic() + 120
        while len(parts(out)) < before + kill_after_parts and proc.poll() is None \
                and time.monotonic() < deadline:
            time.sleep(0.02)
        assert proc.poll() is None, "the sweep ended before it could be killed; make it longer"
        os.killpg(proc.pid, signal.SIGKILL)  # the sweep and its pool workers, mid-run
        proc.wait(timeout=30)
        # the workers hold DIR's lock (inherited) until the kernel has ended them too, which a loaded
        # machine can leave for after the parent is reaped: resume once the whole group is gone
        gone_by = time.monotonic() + 30
        while _group_alive(proc.pid):
            assert time.monotonic() < gone_by, "the killed sweep's workers did not end"
            time.sleep(0.02)
        done = rows(out)
        assert 0 < len(done) < len(plan.tasks)
        assert len({r["config_hash"] for r in done}) == len(done)
    summary = run_plan(plan, out, "local", workers=2)
    table = rows(out)
    assert summary.skipped == len(done) and summary.ok + summary.failed == len(plan.tasks) - len(done)
    assert sorted(r["config_hash"] for r in table) == sorted(t.config_hash for t in plan.tasks)
    assert not list((out / "runs").glob(".tmp-*"))
    again = run_plan(plan, out, "local", workers=2)
    assert again.skipped == len(plan.tasks) and again.ok + again.failed == 0
    assert len(rows(out)) == len(plan.tasks)


def test_ctrl_c_stops_the_sweep_and_its_workers_and_keeps_every_finished_run(tmp_path):
    path = write_spec(tmp_path, "interrupt", {
        "set": ["duration_s=2.0"], "outer": ["pd"],
        "monte_carlo": {"samples": INTERRUPTED_SAMPLES, "seed": 6, "factors": {
            "sim_node.plant_overrides.mass2_scale": {"distribution": "uniform", "low": 0.8, "high": 1.2}}}})
    out = tmp_path / "out"
    proc = subprocess.Popen(["quadpend", "sweep", str(path), "--out", str(out), "--workers", "2",
                             "--flush-every", "0.1"], stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                            text=True, start_new_session=True)
    deadline = time.monotonic() + 120
    while not parts(out):
        assert proc.poll() is None and time.monotonic() < deadline, "the sweep ended before Ctrl-C"
        time.sleep(0.02)
    os.killpg(proc.pid, signal.SIGINT)  # what a terminal's Ctrl-C does: the whole foreground group
    stdout, _ = proc.communicate(timeout=60)
    assert proc.returncode == 130 and "interrupted, rerun the same command to resume" in stdout, stdout
    with pytest.raises(ProcessLookupError):
        os.killpg(proc.pid, 0)  # no pool worker outlives the sweep
    kept = rows(out)
    flown = int(stdout.split(" runs flown")[0].rsplit(" ", 1)[-1])
    assert 0 < len(kept) == flown < INTERRUPTED_SAMPLES, "every run reported finished is in the table"
    summary = run_plan(plan_of(path), out, "local", workers=2)
    assert summary.skipped == len(kept) and len(rows(out)) == INTERRUPTED_SAMPLES


_LONG_SOLVE_MAX_ITER = 1_200_000
_solve_started = None  # a fork context's Event, set before the pool forks its worker


def _a_solve_that_never_converges() -> tuple[str, int]:
    """In a pool worker: an OSQP solve that runs all its iterations unless a SIGINT interrupts it (about 2 s)."""
    from conftest import paper_section
    from test_mpc import DT_MPC_S, OSQP_EVERY_SOLVE, N, _mpc

    from quadpend_control.controllers.linearize import discretize_zoh, linearize_hover
    from quadpend_sim.settings.schema import VehicleParams

    params = VehicleParams(**paper_section("/**")["vehicle"])
    model = discretize_zoh(*linearize_hover(params), DT_MPC_S)
    mpc = _mpc(params, model, osqp={**OSQP_EVERY_SOLVE, "eps_abs": 1e-300, "eps_rel": 0.0,
                                    "max_iter": _LONG_SOLVE_MAX_ITER})
    _solve_started.set()
    result = mpc.solve(np.full(8, 0.1), np.ones((N + 1, 8)))
    return result.status, result.iterations


def test_a_sigint_to_a_sweep_worker_leaves_its_osqp_solve_alone():
    """The local pool's workers ignore Ctrl-C (the parent stops the pool and keeps finished runs). OSQP installs
    its own SIGINT handler while it solves, so an ignored SIGINT that landed in a solve still interrupted it and
    the run flew on with a fallback plan; the workers block the signal too, and the solve runs to its end."""
    import multiprocessing

    from quadpend_control.experiments.backends import LocalPool

    global _solve_started
    _solve_started = multiprocessing.get_context("fork").Event()
    pool = LocalPool(workers=1)
    try:
        pending = pool._pool.apply_async(_a_solve_that_never_converges)
        assert _solve_started.wait(60), "the worker did not start its solve"
        time.sleep(0.1)
        for worker in pool._pool._pool:
            for _ in range(5):
                os.kill(worker.pid, signal.SIGINT)
                time.sleep(0.02)
        status, iterations = pending.get(timeout=120)
    finally:
        pool.close()
    assert (status, iterations) == ("maximum iterations reached", _LONG_SOLVE_MAX_ITER)


def test_a_resume_after_the_configuration_changed_says_that_the_old_runs_are_not_in_the_plan(tmp_path):
    """A run's identity is its resolved configuration, so the same spec after a change of the defaults (here an
    overlay's changed duration) flies every run again: the sweep says how many runs in DIR its plan does not hold."""
    import io

    from rich.console import Console

    path = write_spec(tmp_path, "changed", {"set": [SHORT], "outer": ["pd"]})
    out = tmp_path / "out"
    first = run_plan(plan_of(path), out, "local", workers=1, console=Console(file=io.StringIO()))
    assert first.ok == 1
    same = io.StringIO()
    assert run_plan(plan_of(path), out, "local", workers=1, console=Console(file=same)).skipped == 1
    assert "not in this plan" not in same.getvalue()
    write_spec(tmp_path, "changed", {"set": [SHORT, "trajectory_node.motion_duration_s=11.0"], "outer": ["pd"]})
    changed = io.StringIO()
    summary = run_plan(plan_of(path), out, "local", workers=1, console=Console(file=changed, width=300))
    assert (summary.skipped, summary.ok) == (0, 1) and len(rows(out)) == 2
    assert f"{out} holds 1 runs that are not in this plan" in changed.getvalue(), changed.getvalue()


def test_diverging_and_invalid_runs_give_failure_rows_and_the_sweep_goes_on(tmp_path):
    path = write_spec(tmp_path, "fail", {"set": [SHORT], "outer": ["pd"], "grid": {
        "pd_attitude_node.law": ["acceleration", "literal"],
        "sim_node.plant_overrides.mass1_scale": [1.0, 40.0]}})
    out = tmp_path / "out"
    summary = run_plan(plan_of(path), out, "local", workers=2)
    assert (summary.ok, summary.failed) == (1, 3)
    by_key = {(r["pd_attitude_node.law"], r["sim_node.plant_overrides.mass1_scale"]): r for r in rows(out)}
    assert by_key[("acceleration", 1.0)]["status"] == "ok" and by_key[("acceleration", 1.0)]["reason"] == ""
    diverged = by_key[("literal", 1.0)]
    assert (diverged["status"] == "diverged" and "beyond the limit" in diverged["reason"]) or \
        "consecutive ticks" in diverged["reason"], diverged["reason"]
    for law in ("acceleration", "literal"):
        invalid = by_key[(law, 40.0)]
        assert invalid["status"] == "error" and "cannot hover" in invalid["reason"]
        assert "\n" not in invalid["reason"] and invalid["max_abs_theta2_rad"] is None


# ------------------------------------------------------------------------------------------ mismatch

def test_plant_overrides_change_the_plant_but_not_the_controllers_model():
    nominal = config.load_config((), [SHORT])
    changed = config.apply_overrides(nominal, ["sim_node.plant_overrides.mass2_scale=1.2",
                                               "sim_node.plant_overrides.link1_length_scale=0.8",
                                               "sim_node.plant_overrides.inertia_scale=1.1",
                                               "sim_node.plant_overrides.extra_motor_time_constant_s=0.02"])
    base, perturbed = headless.build_stack(nominal, "mpc"), headless.build_stack(changed, "mpc")
    plant = perturbed.sim.vehicle
    assert plant.mass2_kg == pytest.approx(0.36) and plant.link1_length_m == pytest.approx(0.4)
    assert plant.inertia_yy_kg_m2 == pytest.approx(5.5e-3)
    assert plant.motor_time_constant_s == pytest.approx(0.02)
    assert base.sim.vehicle.mass2_kg == 0.3
    # the controllers keep the nominal vehicle: the MPC linearisation and the inner loop are unchanged
    assert isinstance(perturbed.outer, MPCOuterLoop)
    for nominal_matrix, perturbed_matrix in zip(base.outer.model, perturbed.outer.model, strict=True):
        np.testing.assert_array_equal(nominal_matrix, perturbed_matrix)
    assert perturbed.outer.params == base.outer.params == perturbed.inner.params
    # ... and the flight differs because the plant does
    assert run_layers("mpc", changed).metrics["max_abs_theta2_rad"] != run_layers("mpc", nominal).metrics[
        "max_abs_theta2_rad"]


def test_plant_overrides_reject_bad_factors_with_one_line():
    with pytest.raises(ConfigError, match=r"plant_overrides.mass1_scale must be a finite number > 0, got -1"):
        headless.build_stack(config.load_config((), ["sim_node.plant_overrides.mass1_scale=-1.0"]), "pd")


WEAKER_ROTORS = "sim_node.plant_overrides.thrust_coefficient_scale=0.9"


def test_thrust_coefficient_override_changes_the_rotors_but_not_the_controllers_model():
    nominal = config.load_config((), [SHORT])
    changed = config.apply_overrides(nominal, [WEAKER_ROTORS])
    base, perturbed = headless.build_stack(nominal, "mpc"), headless.build_stack(changed, "mpc")
    # the plant allocates with the nominal vehicle (b and per-rotor limit); only its rotors are weaker
    assert perturbed.sim.vehicle == base.sim.vehicle
    assert base.sim.plant.thrust_coefficient_scale == 1.0
    assert perturbed.sim.plant.thrust_coefficient_scale == 0.9
    for nominal_matrix, perturbed_matrix in zip(base.outer.model, perturbed.outer.model, strict=True):
        np.testing.assert_array_equal(nominal_matrix, perturbed_matrix)
    assert perturbed.outer.params == base.outer.params == perturbed.inner.params
    # the log's applied inputs are what the rotors gave: 0.9 x the commanded U1..U3 on every unclipped tick
    # (applied_inputs[k + 1] is the allocation of command[k]), U4 from the unchanged drag coefficient
    log = headless.run(headless.build_stack(changed, "swingfree"))
    unclipped = ~log.saturated[1:]
    applied, command = log.applied_inputs[1:][unclipped], log.command[unclipped]
    assert unclipped.sum() > 250
    np.testing.assert_allclose(applied[:, 0], 0.9 * command[:, 0], rtol=1e-12)
    np.testing.assert_allclose(applied[:, 1:3], 0.9 * command[:, 1:3], rtol=0, atol=1e-12)
    np.testing.assert_allclose(applied[:, 3], command[:, 3], rtol=0, atol=1e-12)
    nominal_log = headless.run(headless.build_stack(nominal, "swingfree"))
    assert np.abs(log.state[:, 2] - nominal_log.state[:, 2]).max() > 1e-3  # the flight differs


def test_plant_overrides_reject_rotors_too_weak_to_hover_with_one_line():
    def build(scale: str):
        return headless.build_stack(
            config.load_config((), [f"sim_node.plant_overrides.thrust_coefficient_scale={scale}"]), "pd")

    # at the nominal per-rotor speed limit 0.7 x b gives 0.7 x 20 N
    with pytest.raises(ConfigError, match=r"^plant_overrides: the perturbed plant is invalid at "
                       r"plant_overrides.thrust_coefficient_scale = 0.7: cannot hover: limit 14 N < required "
                       r"15.696 N \(vehicle.max_thrust_n\)$"):
        build("0.7")
    for bad in ("0.0", "-1.0", "nan"):
        with pytest.raises(ConfigError, match=r"plant_overrides.thrust_coefficient_scale must be a finite "
                           r"number > 0, got"):
            build(bad)
    assert build("0.8").sim.plant.thrust_coefficient_scale == 0.8  # 0.8 x 20 N = 16 N >= 15.696 N


def test_the_integral_loop_flies_rotors_with_a_ten_percent_weaker_thrust_coefficient():
    """The swing-free loop's z integral carries the missing tenth of the thrust: it flies the paper's
    transport with the same swing and arrival; at the default 1 m/s^2 limit the integral stops short of the
    g/9 it needs (a 2.4 cm sag at the apex), and with room it settles at exactly g (1/0.9 - 1)."""
    def fly(*overrides: str, duration_s: float = 20.0):
        layers = config.load_config((), [f"duration_s={duration_s}", *overrides])
        stack = headless.build_stack(layers, "swingfree")
        log = headless.run(stack)
        return log, headless.metrics(log, stack.trajectory), stack.outer.integral_accel_m_s2()

    _, nominal, _ = fly()
    log, weaker, integral = fly(WEAKER_ROTORS)
    assert log.diverged is None and weaker.arrival_time_s is not None and weaker.arrival_time_s < 13.0
    assert weaker.max_abs_theta2_rad < 1.1 * nominal.max_abs_theta2_rad
    assert weaker.path_rmse_m > 10 * nominal.path_rmse_m  # the flight changed
    assert integral[1] == 1.0 and 0.01 < weaker.final_position_error_m < 0.05  # clamped: a steady sag
    _, roomy, integral = fly(WEAKER_ROTORS, "swingfree_node.integral_limit_m_s2=2.0", duration_s=32.0)
    g = config.node_parameters(config.load_config(), "sim_node")["vehicle.gravity_m_s2"]
    assert integral[1] == pytest.approx(g * (1 / 0.9 - 1), rel=1e-3)
    assert roomy.final_position_error_m < 1e-3


def test_sim_node_declares_the_plant_overrides_and_its_plant_flies_them():
    from quadpend_sim.settings.schema import PlantOverrides, SimNodeParameters

    assert SimNodeParameters.model_fields["plant_overrides"].annotation is PlantOverrides
    declared = {f"plant_overrides.{name}" for name in PlantOverrides.model_fields}
    params = config.node_parameters(config.load_config(), "sim_node")
    assert declared == {k for k in params if k.startswith("plant_overrides.")}
    params["plant_overrides.mass2_scale"] = 1.2
    settings = SimNodeParameters.from_params(params)
    assert settings.plant_vehicle.mass2_kg == pytest.approx(1.2 * settings.vehicle.mass2_kg)
    assert settings.vehicle.mass2_kg == 0.3  # the nominal vehicle the controllers are built from


# ------------------------------------------------------------------------------------------ report, tune

def test_report_has_every_section_and_figure(tmp_path):
    path = write_spec(tmp_path, "eight", EIGHT_RUNS)
    out = tmp_path / "out"
    run_plan(plan_of(path), out, "local", workers=2)
    assert experiments_cli.sweep_command(["report", str(out)]) == 0
    report = (out / "report.md").read_text()
    for heading in ("## Outcome per outer loop", "## Distributions", "## Success rate per factor level",
                    "## Swing vs tracking", "## Sensitivity"):
        assert heading in report
    for figure in ("distribution_all", "distribution_trajectory_node.motion_duration_s",
                   "distribution_sim_node.plant_overrides.mass2_scale",
                   "success_rate", "pareto", "sensitivity"):
        assert (out / "figures" / f"{figure}.png").stat().st_size > 1000
        assert f"figures/{figure}.png" in report
    assert "| PD-PD | 4 | 4 | 0 | 0 | 100.0 % |" in report


def test_two_specs_in_one_directory_keep_their_overlays_factors_figures_and_report_axes(tmp_path, capsys):
    """Factors that end alike get a figure each; a spec whose metrics omit the report's axes still records them;
    `sweep show` names each run's own overlays when a second spec with other overlays shares the directory."""
    noisy, literal = (str(CONFIG_DIR / name) for name in ("noisy_sensors.yaml", "paper_literal.yaml"))
    body = {"set": ["duration_s=0.5"], "outer": ["pd"], "metrics": ["final_position_error_m"],
            "grid": {"sim_node.noise.seed": [0, 1], "sim_node.wind.seed": [1, 2]}}
    first = write_spec(tmp_path, "seeds", {"overlays": [noisy], **body})
    second = write_spec(tmp_path, "literal", {"overlays": [literal], **body})
    out = tmp_path / "out"
    for spec in (first, second):
        assert experiments_cli.sweep_command([str(spec), "--out", str(out), "--workers", "1"]) == 0
    table = rows(out)
    assert len(table) == 8 and all(row["path_rmse_m"] is not None for row in table)
    first_ids = {task.run_id for task in plan_of(first).tasks}
    capsys.readouterr()
    for row in table:
        assert experiments_cli.sweep_command(["show", str(out), row["run_id"]]) == 0
        command = shlex.split(capsys.readouterr().out)
        overlay = command[command.index("--config") + 1]
        assert overlay == (noisy if row["run_id"] in first_ids else literal), (row, command)
    # the report of the first spec alone: its two seed factors, one figure each
    alone = tmp_path / "alone"
    assert experiments_cli.sweep_command([str(first), "--out", str(alone), "--workers", "1"]) == 0
    assert experiments_cli.sweep_command(["report", str(alone)]) == 0
    report = (alone / "report.md").read_text()
    for factor in ("sim_node.noise.seed", "sim_node.wind.seed"):
        assert (alone / "figures" / f"distribution_{factor}.png").stat().st_size > 1000
        assert f"figures/distribution_{factor}.png" in report


def test_tune_smoke_study_writes_an_overlay_that_quadpend_accepts(tmp_path, capsys):
    path = write_spec(tmp_path, "tune", {
        "set": [SHORT], "outer": "mpc", "trials": 4, "seed": 3,
        "parameters": {"mpc_node.input_weights[1]": {"low": 10.0, "high": 10000.0, "log": True},
                       "mpc_node.state_weights[3]": {"low": 10.0, "high": 1000.0}}})
    out = tmp_path / "study"
    assert experiments_cli.tune_command([str(path), "--out", str(out), "--workers", "2"]) == 0
    assert "4 trials in the study" in capsys.readouterr().out
    overlay = out / "best.yaml"
    layers = config.load_config([overlay], [SHORT])
    weights = config.node_parameters(layers, "mpc_node")
    assert 10.0 <= weights["input_weights"][1] <= 10000.0 and weights["input_weights"][0] == 1.0
    assert 10.0 <= weights["state_weights"][3] <= 1000.0
    pareto = (out / "pareto.csv").read_text().splitlines()
    assert pareto[0].startswith("trial,mpc_node.input_weights[1]") and len(pareto) >= 2
    # the overlay flies: quadpend headless --config best.yaml
    result = subprocess.run(["quadpend", "headless", "--outer", "mpc", "--json", "--config", str(overlay),
                             "--set", SHORT], capture_output=True, text=True, timeout=120)
    assert result.returncode == 0, result.stderr
    # the study persists in DIR/study.db: a second invocation adds trials to it
    more = ["--workers", "2", "--trials", "2"]
    assert experiments_cli.tune_command([str(path), "--out", str(out), *more]) == 0
    assert "6 trials in the study" in capsys.readouterr().out
    import optuna

    study = optuna.load_study(study_name="tune", storage=f"sqlite:///{out / 'study.db'}")
    points = [tuple(sorted(trial.params.items())) for trial in study.trials]
    assert len(set(points)) == 6, points  # the second invocation drew new points, not the first two again
    # the same study name and --out with other ranges (or keys, objectives, base configuration): refused
    other = write_spec(tmp_path, "tune", {
        "set": [SHORT], "outer": "mpc", "trials": 1,
        "parameters": {"mpc_node.input_weights[1]": {"low": 10.0, "high": 100.0}}})
    assert experiments_cli.tune_command([str(other), "--out", str(out), *more]) == 1
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "study 'tune' in 'sqlite:///" in err, err
    assert "was made by a spec with other parameters; give this spec another name or --out" in err
    assert len(optuna.load_study(study_name="tune", storage=f"sqlite:///{out / 'study.db'}").trials) == 6


def test_a_tune_killed_with_sigkill_leaves_trials_the_next_invocation_fails_once_their_heartbeat_is_stale(
        tmp_path, capsys):
    """A trial in flight records a heartbeat from the moment it is asked; after a kill -9 its trial stays RUNNING
    until a later invocation finds the heartbeat older than the grace period and fails it (and says so). A RUNNING
    trial whose heartbeat is fresh (another machine's, alive) is left alone."""
    import sqlite3

    import optuna
    from sqlalchemy.exc import OperationalError

    from quadpend_control.experiments.tune import HEARTBEAT_GRACE_S

    path = write_spec(tmp_path, "tune", {
        "set": ["duration_s=600.0"], "outer": "pd", "trials": 4, "seed": 3,
        "parameters": {"pd_position_node.kp1": {"low": 0.2, "high": 0.3}}})
    out = tmp_path / "study"
    storage = f"sqlite:///{out / 'study.db'}"
    proc = subprocess.Popen(["quadpend", "tune", str(path), "--out", str(out), "--workers", "1"],
                            stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, start_new_session=True)

    def running() -> list[optuna.trial.FrozenTrial]:
        if not (out / "study.db").exists():
            return []
        try:
            study = optuna.load_study(study_name="tune", storage=storage)
        except (KeyError, ValueError, RuntimeError, OperationalError):  # not created yet, or being created
            return []
        return study.get_trials(states=(optuna.trial.TrialState.RUNNING,))

    deadline = time.monotonic() + 120
    # in flight: its configuration is recorded (after the ask and its heartbeat) and its run is on its way
    while (not any("overrides" in t.user_attrs for t in running()) and proc.poll() is None
           and time.monotonic() < deadline):
        time.sleep(0.05)
    assert proc.poll() is None, proc.stderr.read().decode()
    os.killpg(proc.pid, signal.SIGKILL)  # mid-trial: a 600 s run is in flight
    proc.wait(timeout=30)
    (killed,) = running()
    with sqlite3.connect(out / "study.db") as db:
        beats = dict(db.execute("SELECT trial_id, heartbeat FROM trial_heartbeats").fetchall())
        assert killed._trial_id in beats  # recorded at the ask, before the heartbeat thread's first beat
        # the killed invocation's heartbeat goes stale; a second RUNNING trial beats as if alive elsewhere
        db.execute("UPDATE trial_heartbeats SET heartbeat = datetime('now', ?) WHERE trial_id = ?",
                   (f"-{HEARTBEAT_GRACE_S + 5} seconds", killed._trial_id))
    alive = optuna.load_study(study_name="tune", storage=storage).ask()
    beating = threading.Event()

    def beat() -> None:  # another machine's invocation, alive: its trial beats all along
        beats = optuna.storages.RDBStorage(storage, heartbeat_interval=5)
        while not beating.wait(1.0):
            beats.record_heartbeat(alive._trial_id)

    optuna.storages.RDBStorage(storage, heartbeat_interval=5).record_heartbeat(alive._trial_id)
    beater = threading.Thread(target=beat, daemon=True)
    beater.start()
    try:
        assert experiments_cli.tune_command([str(path), "--out", str(out), "--workers", "1", "--trials", "1"]) == 0
    finally:
        beating.set()
        beater.join()
    printed = capsys.readouterr().out
    assert (f"failed trial(s) {killed.number}, left RUNNING by an invocation that stopped without telling them "
            f"(no heartbeat for {HEARTBEAT_GRACE_S} s)") in printed, printed
    states = {t.number: t.state for t in optuna.load_study(study_name="tune", storage=storage).trials}
    assert states[killed.number] == optuna.trial.TrialState.FAIL
    assert states[alive.number] == optuna.trial.TrialState.RUNNING


def test_ctrl_c_of_a_tune_fails_every_trial_in_flight_and_writes_the_front_of_the_completed_ones(tmp_path):
    """A terminal's Ctrl-C (SIGINT to the whole group) at three moments of a tune: no trial stays RUNNING (the
    ask, and a tell with the trial's removal from those in flight, are never cut in two), the completed trials'
    front is written, and the line says it was interrupted, exit 130."""
    import optuna
    from sqlalchemy.exc import OperationalError

    path = write_spec(tmp_path, "tune", {
        "set": ["duration_s=2.0"], "outer": "pd", "trials": 400, "seed": 3,
        "parameters": {"pd_position_node.kp1": {"low": 0.2, "high": 0.3}}})
    out = tmp_path / "study"
    storage = f"sqlite:///{out / 'study.db'}"

    def states() -> dict[str, int]:
        if not (out / "study.db").exists():
            return {}
        try:
            trials = optuna.load_study(study_name="tune", storage=storage).trials
        except (KeyError, ValueError, RuntimeError, OperationalError):  # not created yet, or being created
            return {}
        return {state: sum(t.state.name == state for t in trials) for state in ("COMPLETE", "RUNNING", "FAIL")}

    completed = 0
    for more in (2, 5, 9):  # each interrupt after that many more completed trials
        proc = subprocess.Popen(["quadpend", "tune", str(path), "--out", str(out), "--workers", "2"],
                                stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, start_new_session=True)
        deadline = time.monotonic() + 120
        while states().get("COMPLETE", 0) < completed + more and proc.poll() is None and time.monotonic() < deadline:
            time.sleep(0.01)
        assert proc.poll() is None, "the tune ended before it could be interrupted; give it more trials"
        os.killpg(proc.pid, signal.SIGINT)
        stdout, stderr = proc.communicate(timeout=60)
        assert proc.returncode == 130, stderr
        now = states()
        assert now["RUNNING"] == 0, now
        completed = now["COMPLETE"]
        assert stdout.startswith(f"quadpend tune: interrupted; {completed} trials in the study, "), stdout
        assert stdout.rstrip().endswith("; rerun the same command to add trials"), stdout
        assert len((out / "pareto.csv").read_text().splitlines()) >= 2 and (out / "best.yaml").is_file()


def test_a_study_s_record_of_its_spec_is_compared_field_by_field_and_any_other_record_refused():
    """The ranges compare as distributions (not as Optuna's JSON text); a record with a field this version does
    not write, or no dict at all, is refused with one line, not a traceback."""
    import optuna

    from quadpend_control.experiments import tune

    ranges = {"k": optuna.distributions.FloatDistribution(1.0, 2.0)}
    ours = {"config": "c", "outer": "mpc", "parameters": {"k": '{"name": "FloatDistribution", "attributes": '
                                                              '{"log": false, "high": 2.0, "low": 1.0, "step": null}}'},
            "objectives": ["path_rmse_m"]}
    assert tune._same("parameters", ours["parameters"],
                      {"k": optuna.distributions.distribution_to_json(ranges["k"])})
    for theirs, fragment in [({**ours, "seed": 3}, "other fields"), ("old", "no record of the spec"),
                             ({**ours, "outer": "pd"}, "other outer")]:
        study = optuna.create_study(directions=["minimize"])
        study.set_user_attr("spec", theirs)
        study.add_trial(optuna.trial.create_trial(params={}, distributions={}, values=[1.0]))
        with pytest.raises(ConfigError, match=fragment):
            tune._claim(study, "memory", ours)
    study = optuna.create_study(directions=["minimize"])
    study.set_user_attr("spec", ours)
    tune._claim(study, "memory", ours)  # the same spec: taken


def test_tune_draws_integers_for_an_integer_key(tmp_path, capsys):
    import optuna

    spec = {"set": ["duration_s=0.5"], "outer": "pd", "trials": 2, "objectives": ["path_rmse_m"],
            "parameters": {"sim_node.plant.rk4_substeps": {"low": 1, "high": 3}}}
    path = write_spec(tmp_path, "ints", spec)
    assert experiments_cli.tune_command([str(path), "--out", str(tmp_path / "s"), "--workers", "1"]) == 0
    study = optuna.load_study(study_name="ints", storage=f"sqlite:///{tmp_path / 's' / 'study.db'}")
    assert {trial.state for trial in study.trials} == {optuna.trial.TrialState.COMPLETE}
    assert all(trial.params["sim_node.plant.rk4_substeps"] in (1, 2, 3) for trial in study.trials)
    capsys.readouterr()
    path = write_spec(tmp_path, "halves", {**spec, "parameters": {
        "sim_node.plant.rk4_substeps": {"low": 1, "high": 2.5}}})
    assert experiments_cli.tune_command([str(path), "--out", str(tmp_path / "h")]) == 1
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "'sim_node.plant.rk4_substeps' is an integer key: low and high must be" in err


@pytest.mark.parametrize("command, body, fragment", [
    ("tune", {"parameters": {"vehicle.mass2_kg": {"low": 0.1, "high": ".inf"}}},
     "parameters.vehicle.mass2_kg.high: Input should be a finite number"),
    ("tune", {"parameters": {"vehicle.mass2_kg": {"low": 0.1, "high": 1.0}}, "objectives": []},
     "objectives: List should have at least 1 item"),
    ("tune", {"parameters": {"vehicle.mass2_kg": {"low": 0.1, "high": 1.0}},
              "objectives": ["path_rmse_m", "max_abs_theta2_rad", "path_rmse_m"]},
     "objectives: names 'path_rmse_m' more than once"),
    ("sweep", {"monte_carlo": {"samples": 2, "factors": {"vehicle.mass2_kg": {
        "distribution": "uniform", "low": 0.1, "high": ".inf"}}}}, "Input should be a finite number"),
    ("sweep", {"monte_carlo": {"samples": 2, "factors": {"sim_node.plant.rk4_substeps": {
        "distribution": "uniform", "low": 1, "high": 3}}}},
     "'sim_node.plant.rk4_substeps' is an integer key (its value is 1) and a distribution draws real numbers"),
])
def test_bad_ranges_are_one_line_before_any_run(tmp_path, capsys, command, body, fragment):
    text = yaml.safe_dump({"name": "bad", **body}, sort_keys=False).replace("'.inf'", ".inf")
    path = tmp_path / "bad.yaml"
    path.write_text(text)
    run = experiments_cli.tune_command if command == "tune" else experiments_cli.sweep_command
    assert run([str(path), "--out", str(tmp_path / "out")]) == 1
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and fragment in err, err
    assert not (tmp_path / "out" / "runs").exists()


def test_tune_rejects_a_non_numeric_parameter(tmp_path, capsys):
    path = write_spec(tmp_path, "tune", {"parameters": {"trajectory_node.time_law": {"low": 0, "high": 1}}})
    assert experiments_cli.tune_command([str(path), "--out", str(tmp_path / "s")]) == 1
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "'trajectory_node.time_law' is not a numeric key" in err


@pytest.mark.parametrize("interrupted_at", ["after the rename", "while writing"])
def test_a_flush_interrupted_by_ctrl_c_writes_each_row_once(tmp_path, monkeypatch, interrupted_at):
    """Ctrl-C during a flush: once the part is renamed into place its rows are not written again by the next
    flush, and before that they stay buffered for it; either way each row is in the table once, and the
    summary counts read back from the table agree."""
    from quadpend_control.experiments import store as store_module
    from quadpend_control.experiments.store import ResultStore, row
    from quadpend_control.experiments.worker import RunOutcome

    plan = plan_of(write_spec(tmp_path, "flush", {"set": [SHORT], "outer": ["pd", "mpc"]}))
    store = ResultStore(tmp_path / "out", plan)
    try:
        for task, status in zip(plan.tasks, ("ok", "diverged"), strict=True):
            store.append(row(task, RunOutcome(status, "", {}, 0.1), plan.metrics, "test"))
        real_replace, real_write = os.replace, store_module.pq.write_table

        def replace_then_interrupt(source, target):
            real_replace(source, target)
            raise KeyboardInterrupt

        def interrupt_writing(*args, **kwargs):
            raise KeyboardInterrupt

        if interrupted_at == "after the rename":
            monkeypatch.setattr(store_module.os, "replace", replace_then_interrupt)
        else:
            monkeypatch.setattr(store_module.pq, "write_table", interrupt_writing)
        with pytest.raises(KeyboardInterrupt):
            store.flush()
        monkeypatch.setattr(store_module.os, "replace", real_replace)
        monkeypatch.setattr(store_module.pq, "write_table", real_write)
        store.flush()
        assert sorted(r["config_hash"] for r in rows(tmp_path / "out")) == sorted(t.config_hash for t in plan.tasks)
        assert store.status_counts(excluding=set()) == (1, 1)
        assert store.status_counts(excluding={plan.tasks[0].config_hash}) == (0, 1)
    finally:
        store.close()


@pytest.mark.parametrize("storage, fragment", [
    ("bogus://x", "Can't load plugin: sqlalchemy.dialects:bogus"),
    ("sqlite:////nonexistent-quadpend-dir/x.db", "unable to open database file"),
])
def test_a_storage_optuna_cannot_open_is_one_line(tmp_path, capsys, storage, fragment):
    path = write_spec(tmp_path, "tune", {"parameters": {"vehicle.mass2_kg": {"low": 0.2, "high": 0.4}}})
    assert experiments_cli.tune_command([str(path), "--out", str(tmp_path / "s"), "--storage", storage]) == 1
    err = capsys.readouterr().err
    assert err.startswith(f"quadpend tune: --storage {storage!r}: ") and err.count("\n") == 1, err
    assert fragment in err, err

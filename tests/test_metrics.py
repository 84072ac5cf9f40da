"""Tests of quadpend_sim.metrics on synthetic runs whose metrics are known in closed form."""

from __future__ import annotations

import dataclasses
import json
import math
import re

import numpy as np
import pytest

from quadpend_sim.errors import InputError
from quadpend_sim.metrics import (
    PAPER_MAX_THETA2_MPC_PD_RAD,
    PAPER_MAX_THETA2_PD_PD_RAD,
    RunMetrics,
    compute_metrics,
    format_metrics_table,
    swing_ratio,
)
from quadpend_sim.reference.trajectory import ParabolaTrajectory, TrajectorySettings

A, B = 2.0, -0.066
APEX_X = A / (2 * abs(B))
OFFSET_M = 0.2  # normal offset of the synthetic flight from the path, < the radius of curvature 7.58 m


@pytest.fixture(scope="module")
def path() -> ParabolaTrajectory:
    return ParabolaTrajectory(TrajectorySettings(
        parabola_linear_coeff=A, parabola_quadratic_coeff=B, time_law="trapezoid", start_x_m=0.0,
        end_x_m=APEX_X, motion_start_s=0.0, motion_duration_s=12.0, ramp_time_s=0.25))


def synthetic_run(path: ParabolaTrajectory, theta2_amplitude: float = 0.5) -> dict:
    """A 32 s run at 0.01 s that flies the reference shifted by OFFSET_M along the path's normal."""
    t = np.round(np.arange(3201) * 0.01, 10)
    pos, _, _ = path.sample_many(t)
    u = pos[:, 0]
    slope = A + 2 * B * u
    nx, nz = -slope / np.hypot(1, slope), 1 / np.hypot(1, slope)
    x = u + OFFSET_M * nx
    z = pos[:, 2] + OFFSET_M * nz
    theta2 = theta2_amplitude * np.sin(2 * np.pi * t / 8.0) * np.exp(-t / 10.0)
    thrust = 15.7 + np.where((t > 0.5) & (t < 0.8), 10.0, 0.0)
    saturated = thrust > 20.0
    t1z = -5.886 + np.where(t < 2.0, -3.0, 0.1 * np.sin(t))  # a spike inside the first 3 s
    return dict(time_s=t, x_m=x, z_m=z, pitch_rad=-0.3 * np.sin(t), theta1_rad=0.2 * np.cos(t),
                theta2_rad=theta2, thrust_n=np.minimum(thrust, 20.0), saturated=saturated, t1z_n=t1z,
                x_ref_m=pos[:, 0], z_ref_m=pos[:, 2], path=path)


def test_metrics_of_a_known_run(path):
    run = synthetic_run(path)
    m = compute_metrics(**run, mpc_solve_time_s=[1e-3, np.nan, 3e-3])
    t = run["time_s"]
    assert m.num_ticks == 3201 and m.duration_s == pytest.approx(32.0)
    assert m.max_abs_theta2_rad == pytest.approx(np.max(np.abs(run["theta2_rad"])), rel=0)
    assert m.max_abs_theta1_rad == pytest.approx(0.2, rel=1e-12)
    # every tick is OFFSET_M from both its reference point and (along the normal) from the parabola;
    # the ticks before the first in-range x (x < 0 while the normal points back) are excluded
    assert m.path_rmse_m == pytest.approx(OFFSET_M, rel=1e-9)
    assert m.tracking_rmse_m == pytest.approx(OFFSET_M, rel=1e-9)
    assert m.final_position_error_m == pytest.approx(OFFSET_M, rel=1e-9)
    assert m.max_abs_pitch_rad == pytest.approx(0.3, rel=1e-6)
    assert m.max_abs_pitch_deg == pytest.approx(math.degrees(m.max_abs_pitch_rad), rel=1e-15)
    assert m.max_thrust_n == 20.0
    assert m.saturated_share == pytest.approx(np.count_nonzero((t > 0.5) & (t < 0.8)) / t.size, rel=0)
    after = t >= 3.0
    assert m.t1z_min_after_transient_n == pytest.approx(np.min(-5.886 + 0.1 * np.sin(t[after])), rel=1e-12)
    assert m.t1z_max_after_transient_n == pytest.approx(np.max(-5.886 + 0.1 * np.sin(t[after])), rel=1e-12)
    last = t >= 29.0
    assert m.final_max_abs_theta2_rad == pytest.approx(np.max(np.abs(run["theta2_rad"][last])), rel=0)
    assert m.mpc_solve_time_mean_s == pytest.approx(2e-3) and m.mpc_solve_time_max_s == 3e-3


def test_path_error_counts_every_tick_against_the_planned_segment(path):
    run = synthetic_run(path)
    # the first 100 ticks far behind the start (x < 0): every tick counts, measured to the start point
    run["x_m"] = run["x_m"].copy()
    run["z_m"] = run["z_m"].copy()
    run["x_m"][:100] = -50.0
    run["z_m"][:100] = 0.0
    m = compute_metrics(**run)
    expected = np.concatenate([np.full(100, 50.0), np.full(3101, OFFSET_M)])
    assert m.path_rmse_m == pytest.approx(np.sqrt(np.mean(expected**2)), rel=1e-9)
    assert m.max_path_error_m == pytest.approx(50.0, rel=1e-12)
    assert m.tracking_rmse_m > 5.0


def test_segment_distance_beyond_the_end_is_to_the_end_point(path):
    end_z = float(path.path_z(APEX_X))
    # past the apex, on the parabola itself: 0 to the whole parabola, but the segment ends at the apex
    x = np.array([APEX_X + 3.0, APEX_X, 5.0])
    z = np.array([float(path.path_z(APEX_X + 3.0)), end_z + 0.1, float(path.path_z(5.0))])
    seg = path.distance_to_segment_many(x, z)
    assert seg[0] == pytest.approx(np.hypot(3.0, z[0] - end_z), rel=1e-12)
    assert path.distance_to_path_many(x, z)[0] == pytest.approx(0.0, abs=1e-9)
    assert seg[1] == pytest.approx(0.1, rel=1e-9) and seg[2] == pytest.approx(0.0, abs=1e-9)
    # inside the range the segment and the whole parabola agree
    rng = np.random.default_rng(3)
    u = rng.uniform(1.0, APEX_X - 1.0, 200)
    px, pz = u + rng.normal(0, 0.05, 200), path.path_z(u) + rng.normal(0, 0.05, 200)
    np.testing.assert_allclose(path.distance_to_segment_many(px, pz), path.distance_to_path_many(px, pz),
                               rtol=1e-9, atol=1e-12)


def test_arrival_time_and_motion_window(path):
    run = synthetic_run(path)
    t = run["time_s"]
    end_z = float(path.path_z(APEX_X))
    # on the path, reaching the end point at t = 12 s (the trapezoid reference) and staying there
    run["x_m"], run["z_m"] = run["x_ref_m"].copy(), run["z_ref_m"].copy()
    m = compute_metrics(**run)
    inside = np.hypot(run["x_m"] - APEX_X, run["z_m"] - end_z) <= 0.05
    first = t[np.flatnonzero(~inside)[-1] + 1]
    assert m.arrival_time_s == pytest.approx(first) and 11.5 < m.arrival_time_s <= 12.0
    assert m.path_rmse_m == pytest.approx(0.0, abs=1e-9) and m.tracking_rmse_motion_m == pytest.approx(0.0)
    # a deviation during the motion weighs more in the motion average than in the whole-run one
    run["z_m"][300:400] += 0.3
    m = compute_metrics(**run)
    assert m.path_rmse_motion_m > m.path_rmse_m > 0.0
    # not at the end point when the run ends: no arrival
    run["x_m"][-1] += 1.0
    assert compute_metrics(**run).arrival_time_s is None


def test_windows_and_missing_solve_times(path):
    run = synthetic_run(path)
    m = compute_metrics(**run)
    assert m.mpc_solve_time_mean_s is None and m.mpc_solve_time_max_s is None
    short = {k: (v[:200] if isinstance(v, np.ndarray) else v) for k, v in run.items()}  # 2 s only
    m = compute_metrics(**short)
    assert m.t1z_min_after_transient_n is None and m.t1z_max_after_transient_n is None
    assert m.final_max_abs_theta2_rad == m.max_abs_theta2_rad  # the last 3 s cover the whole run


def test_to_dict_is_json_ready_and_complete(path):
    m = compute_metrics(**synthetic_run(path))
    d = m.to_dict()
    assert list(d) == [f.name for f in dataclasses.fields(RunMetrics)]
    assert json.loads(json.dumps(d)) == d


@pytest.mark.parametrize("name", ["x_m", "theta2_rad", "saturated", "z_ref_m"])
def test_length_mismatch_names_the_array(path, name):
    run = synthetic_run(path)
    run[name] = run[name][:-1]
    with pytest.raises(InputError, match=name):
        compute_metrics(**run)


def test_non_finite_and_bad_time_rejected(path):
    run = synthetic_run(path)
    run["theta2_rad"] = run["theta2_rad"].copy()
    run["theta2_rad"][17] = np.nan
    with pytest.raises(InputError, match=r"theta2_rad\[17\]"):
        compute_metrics(**run)
    run = synthetic_run(path)
    run["time_s"] = run["time_s"][::-1].copy()
    with pytest.raises(InputError, match="non-decreasing"):
        compute_metrics(**run)
    empty = {k: (v[:0] if isinstance(v, np.ndarray) else v) for k, v in synthetic_run(path).items()}
    with pytest.raises(InputError, match="empty"):
        compute_metrics(**empty)


def table_cells(row: str) -> list[str]:
    """Cells of a Markdown table row; escaped pipes (\\|) stay inside a cell."""
    return [c.strip() for c in re.split(r"(?<!\\)\|", row.strip())[1:-1]]


def test_swing_ratio_and_table(path):
    pd_pd = compute_metrics(**synthetic_run(path, theta2_amplitude=0.9))
    mpc_pd = compute_metrics(**synthetic_run(path, theta2_amplitude=0.3), mpc_solve_time_s=[2e-3])
    assert swing_ratio(pd_pd, mpc_pd) == pytest.approx(3.0, rel=1e-12)
    table = format_metrics_table({"pd_pd": pd_pd, "mpc_pd": mpc_pd}, include_paper=True)
    lines = table.splitlines()
    assert lines[0] == "| metric | pd_pd | mpc_pd | paper PD-PD | paper MPC-PD |"
    theta2_row = next(line for line in lines if line.startswith("| max \\|θ2\\| (rad)"))
    cells = table_cells(theta2_row)
    assert cells[1:] == [f"{pd_pd.max_abs_theta2_rad:.3f}", f"{mpc_pd.max_abs_theta2_rad:.3f}",
                         f"{PAPER_MAX_THETA2_PD_PD_RAD:.2f}", f"{PAPER_MAX_THETA2_MPC_PD_RAD:.2f}"]
    solve_row = next(line for line in lines if "solve time, mean" in line)
    assert table_cells(solve_row)[1:3] == ["—", "2.00"]
    assert "ratio pd_pd / mpc_pd: 3.00" in table and "= 2.65" in table
    # every table row has as many cells as the header
    rows = [line for line in lines if line.startswith("|")]
    assert {len(table_cells(line)) for line in rows} == {5}
    plain = format_metrics_table({"only": mpc_pd})
    assert "paper PD-PD" not in plain and "max |θ2| ratio" not in plain
    assert plain.splitlines()[0] == "| metric | only |"
    with pytest.raises(InputError):
        format_metrics_table({})

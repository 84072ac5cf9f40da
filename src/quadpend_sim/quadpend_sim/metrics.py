"""Scalar metrics of one run, and the side-by-side comparison table (paper Section 4.2).

Used by the headless runner and by the bag analysis alike: per-tick arrays in, numbers out. The headline
number is the paper's: the maximum swing of the lower pendulum mass, max |θ2| (Figures 7-8: 0.61 rad under
PD-PD, 0.23 rad under MPC-PD, reported as a "three fold reduction"; note 0.61 / 0.23 = 2.65).
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import asdict, dataclass

import numpy as np

from quadpend_sim.errors import InputError
from quadpend_sim.reference.trajectory import ParabolaTrajectory

#: Section 4.2, Figure 8: max θ2 under PD-PD (rad).
PAPER_MAX_THETA2_PD_PD_RAD = 0.61
#: Section 4.2, Figure 7: max θ2 under MPC-PD (rad).
PAPER_MAX_THETA2_MPC_PD_RAD = 0.23
#: Abstract and Section 4.2: "a three fold reduction" of the maximum swing.
PAPER_CLAIMED_SWING_RATIO = 3.0

#: Window after the start excluded from the T1z range (s): the start-up transient.
TRANSIENT_S = 3.0
#: Window at the end over which the residual swing is measured (s).
FINAL_WINDOW_S = 3.0
#: Radius around the end point inside which the vehicle counts as arrived (m).
ARRIVAL_RADIUS_M = 0.05


@dataclass(frozen=True)
class RunMetrics:
    """Summary numbers of one run; ``None`` where the input had no data (no MPC, empty window)."""

    num_ticks: int
    duration_s: float
    max_abs_theta1_rad: float
    max_abs_theta2_rad: float
    path_rmse_m: float
    path_rmse_motion_m: float
    max_path_error_m: float
    parabola_rmse_m: float
    tracking_rmse_m: float
    tracking_rmse_motion_m: float
    arrival_time_s: float | None
    max_abs_pitch_rad: float
    max_abs_pitch_deg: float
    max_thrust_n: float
    saturated_share: float
    saturated_share_motion: float
    t1z_min_after_transient_n: float | None
    t1z_max_after_transient_n: float | None
    final_max_abs_theta2_rad: float
    final_position_error_m: float
    mpc_solve_time_mean_s: float | None
    mpc_solve_time_p99_s: float | None
    mpc_solve_time_max_s: float | None

    def to_dict(self) -> dict[str, float | int | None]:
        """Plain-Python dict (JSON-serialisable), keys = field names."""
        return asdict(self)


def _series(name: str, values, length: int | None) -> np.ndarray:
    array = np.asarray(values, dtype=float).reshape(-1)
    if length is not None and array.size != length:
        raise InputError(f"{name} has {array.size} samples, expected {length} (one per tick)")
    bad = np.flatnonzero(~np.isfinite(array))
    if bad.size:
        raise InputError(f"{name}[{bad[0]}] is not finite: {array[bad[0]]!r}")
    return array


def compute_metrics(*, time_s, x_m, z_m, pitch_rad, theta1_rad, theta2_rad, thrust_n, saturated, t1z_n,
                    x_ref_m, z_ref_m, path: ParabolaTrajectory, mpc_solve_time_s=None,
                    transient_s: float = TRANSIENT_S, final_window_s: float = FINAL_WINDOW_S) -> RunMetrics:
    """Metrics of one run from its per-tick time series.

    Parameters
    ----------
    time_s : array_like, shape (n,)
        Tick times (s), non-decreasing.
    x_m, z_m : array_like, shape (n,)
        Quadrotor position in the X-Z plane (m).
    pitch_rad, theta1_rad, theta2_rad : array_like, shape (n,)
        Quadrotor pitch θ and pendulum angles θ1, θ2 from the downward vertical (rad, paper Eq. 1).
    thrust_n : array_like, shape (n,)
        Collective thrust U1 applied after saturation (N).
    saturated : array_like of bool, shape (n,)
        Whether the thrust command was clipped on that tick.
    t1z_n : array_like, shape (n,)
        z component of the force of link 1 on m1 (N): the paper's Fig. 9 sign, about +(m1 + m2) g at hover;
        the force on the quadrotor (Eq. 4's T1) is its negative.
    x_ref_m, z_ref_m : array_like, shape (n,)
        Reference point of each tick (m).
    path : ParabolaTrajectory
        The planned path: distances for the path RMSE and its x range.
    mpc_solve_time_s : array_like, optional
        Wall time of each MPC solve (s), any length; NaN entries (ticks without a solve) are ignored.
    transient_s, final_window_s : float
        The T1z range ignores the first ``transient_s``; the final swing covers the last ``final_window_s``.

    Returns
    -------
    RunMetrics
        ``path_rmse_m`` is the RMS distance to the planned segment (start point to end point of the
        parabola, :meth:`ParabolaTrajectory.distance_to_segment_many`) over every tick, the same samples
        for every controller; ``parabola_rmse_m`` the RMS distance to the whole parabola over every tick;
        ``tracking_rmse_m`` the RMS of ‖p(t) − p_d(t)‖ in X-Z (time tracking of the reference) over every
        tick. ``arrival_time_s`` is the first tick time from which the vehicle stays within
        :data:`ARRIVAL_RADIUS_M` of the end point to the end of the run (None if it is not there at the
        end). The ``*_motion`` figures average over the motion only: from the reference's
        ``motion_start_s`` to the arrival (to the end of the run if it never arrives), so they do not
        dilute with the length of the hover that follows.
    """
    t = _series("time_s", time_s, None)
    n = t.size
    if n == 0:
        raise InputError("time_s is empty: a run needs at least one tick")
    if np.any(np.diff(t) < 0.0):
        drop = int(np.argmax(np.diff(t) < 0.0)) + 1
        raise InputError(f"time_s must be non-decreasing, first drop at index {drop}")
    x = _series("x_m", x_m, n)
    z = _series("z_m", z_m, n)
    pitch = _series("pitch_rad", pitch_rad, n)
    theta1 = _series("theta1_rad", theta1_rad, n)
    theta2 = _series("theta2_rad", theta2_rad, n)
    thrust = _series("thrust_n", thrust_n, n)
    sat = _series("saturated", saturated, n)
    t1z = _series("t1z_n", t1z_n, n)
    x_ref = _series("x_ref_m", x_ref_m, n)
    z_ref = _series("z_ref_m", z_ref_m, n)

    distance = path.distance_to_segment_many(x, z)
    parabola = path.distance_to_path_many(x, z)
    error2 = (x - x_ref) ** 2 + (z - z_ref) ** 2
    end_x = path.settings.end_x_m
    away = np.hypot(x - end_x, z - float(path.path_z(end_x))) > ARRIVAL_RADIUS_M
    arrival = None
    if not away[-1]:
        outside = np.flatnonzero(away)
        arrival = float(t[outside[-1] + 1] if outside.size else t[0])
    motion = (t >= path.settings.motion_start_s) & (t <= (t[-1] if arrival is None else arrival))
    if not np.any(motion):
        motion = np.ones(n, dtype=bool)

    after = t >= t[0] + transient_s
    final = t >= t[-1] - final_window_s
    abs_theta2 = np.abs(theta2)
    max_pitch = float(np.max(np.abs(pitch)))

    solve_mean = solve_p99 = solve_max = None
    if mpc_solve_time_s is not None:
        solves = np.asarray(mpc_solve_time_s, dtype=float).reshape(-1)
        solves = solves[~np.isnan(solves)]
        if solves.size:
            solve_mean = float(np.mean(solves))
            solve_p99 = float(np.percentile(solves, 99))
            solve_max = float(np.max(solves))

    return RunMetrics(
        num_ticks=int(n),
        duration_s=float(t[-1] - t[0]),
        max_abs_theta1_rad=float(np.max(np.abs(theta1))),
        max_abs_theta2_rad=float(np.max(abs_theta2)),
        path_rmse_m=float(np.sqrt(np.mean(distance * distance))),
        path_rmse_motion_m=float(np.sqrt(np.mean(distance[motion] ** 2))),
        max_path_error_m=float(np.max(distance)),
        parabola_rmse_m=float(np.sqrt(np.mean(parabola * parabola))),
        tracking_rmse_m=float(np.sqrt(np.mean(error2))),
        tracking_rmse_motion_m=float(np.sqrt(np.mean(error2[motion]))),
        arrival_time_s=arrival,
        max_abs_pitch_rad=max_pitch,
        max_abs_pitch_deg=math.degrees(max_pitch),
        max_thrust_n=float(np.max(thrust)),
        saturated_share=float(np.mean(sat != 0.0)),
        saturated_share_motion=float(np.mean(sat[motion] != 0.0)),
        t1z_min_after_transient_n=float(np.min(t1z[after])) if np.any(after) else None,
        t1z_max_after_transient_n=float(np.max(t1z[after])) if np.any(after) else None,
        final_max_abs_theta2_rad=float(np.max(abs_theta2[final])),
        final_position_error_m=float(math.sqrt(error2[-1])),
        mpc_solve_time_mean_s=solve_mean,
        mpc_solve_time_p99_s=solve_p99,
        mpc_solve_time_max_s=solve_max,
    )


def swing_ratio(pd_pd: RunMetrics, mpc_pd: RunMetrics) -> float:
    """max |θ2| under PD-PD over max |θ2| under MPC-PD (the paper's "three fold reduction"; paper: 2.65)."""
    if mpc_pd.max_abs_theta2_rad == 0.0:
        return math.inf
    return pd_pd.max_abs_theta2_rad / mpc_pd.max_abs_theta2_rad


# (field, row label, format) of the comparison table, in order.
_ROWS: Sequence[tuple[str, str, str]] = (
    ("max_abs_theta2_rad", "max \\|θ2\\| (rad)", "{:.3f}"),
    ("max_abs_theta1_rad", "max \\|θ1\\| (rad)", "{:.3f}"),
    ("final_max_abs_theta2_rad", "max \\|θ2\\|, last 3 s (rad)", "{:.3f}"),
    ("path_rmse_m", "path RMSE, distance to the planned segment, every tick (m)", "{:.4f}"),
    ("path_rmse_motion_m", "path RMSE, over the motion (m)", "{:.4f}"),
    ("max_path_error_m", "max distance to the planned segment (m)", "{:.4f}"),
    ("parabola_rmse_m", "RMS distance to the whole parabola, every tick (m)", "{:.4f}"),
    ("tracking_rmse_m", "time-tracking RMSE, ‖p − p_d‖ in XZ, every tick (m)", "{:.4f}"),
    ("tracking_rmse_motion_m", "time-tracking RMSE, over the motion (m)", "{:.4f}"),
    ("arrival_time_s", f"arrival: within {ARRIVAL_RADIUS_M:g} m of the end point from (s)", "{:.2f}"),
    ("final_position_error_m", "final position error (m)", "{:.4f}"),
    ("max_abs_pitch_rad", "max \\|pitch\\| (rad)", "{:.3f}"),
    ("max_abs_pitch_deg", "max \\|pitch\\| (deg)", "{:.1f}"),
    ("max_thrust_n", "max thrust (N)", "{:.2f}"),
    ("saturated_share", "saturated ticks (share of the run)", "{:.3f}"),
    ("saturated_share_motion", "saturated ticks (share of the motion)", "{:.3f}"),
    ("t1z_min_after_transient_n", "min T1z after 3 s (N)", "{:.2f}"),
    ("t1z_max_after_transient_n", "max T1z after 3 s (N)", "{:.2f}"),
    ("mpc_solve_time_mean_s", "MPC solve time, mean (ms)", "ms"),
    ("mpc_solve_time_p99_s", "MPC solve time, p99 (ms)", "ms"),
    ("mpc_solve_time_max_s", "MPC solve time, max (ms)", "ms"),
    ("duration_s", "duration (s)", "{:.2f}"),
    ("num_ticks", "ticks", "{:d}"),
)

#: The paper's numbers for the optional reference columns (Section 4.2; Fig. 9 for T1z, Sec. 4.1 for thrust).
PAPER_COLUMNS: Mapping[str, Mapping[str, str]] = {
    "paper PD-PD": {"max_abs_theta2_rad": f"{PAPER_MAX_THETA2_PD_PD_RAD:.2f}",
                    "max_thrust_n": "≤ 20 (limit)"},
    "paper MPC-PD": {"max_abs_theta2_rad": f"{PAPER_MAX_THETA2_MPC_PD_RAD:.2f}",
                     "max_thrust_n": "≤ 20 (limit)",
                     "t1z_min_after_transient_n": "\\|T1z\\| ≈ 6 (Fig. 9)",
                     "t1z_max_after_transient_n": "\\|T1z\\| ≈ 6 (Fig. 9)"},
}


def _cell(value, fmt: str) -> str:
    if value is None:
        return "—"
    if fmt == "ms":
        return f"{1e3 * value:.2f}"
    return fmt.format(value)


def format_metrics_table(runs: Mapping[str, RunMetrics], *, include_paper: bool = False,
                         ratio_names: tuple[str, str] | None = ("pd_pd", "mpc_pd")) -> str:
    """Markdown table of several runs side by side (one column per run, one row per metric).

    Parameters
    ----------
    runs : mapping of str to RunMetrics
        Column name -> metrics, in column order.
    include_paper : bool
        Append the paper's reference columns (:data:`PAPER_COLUMNS`; "—" where the paper gives no number).
    ratio_names : (str, str) or None
        Names of the PD-PD and the MPC-PD run; when both are in ``runs`` a line with the swing ratio
        (:func:`swing_ratio`) follows the table, next to the paper's.
    """
    if not runs:
        raise InputError("format_metrics_table needs at least one run")
    columns = list(runs)
    paper = dict(PAPER_COLUMNS) if include_paper else {}
    header = ["metric", *columns, *paper]
    lines = ["| " + " | ".join(header) + " |",
             "|---|" + "---:|" * (len(header) - 1)]
    for name, label, fmt in _ROWS:
        cells = [_cell(getattr(runs[c], name), fmt) for c in columns]
        cells += [values.get(name, "—") for values in paper.values()]
        lines.append("| " + " | ".join([label, *cells]) + " |")
    table = "\n".join(lines) + "\n"
    if ratio_names is not None and all(name in runs for name in ratio_names):
        pd_name, mpc_name = ratio_names
        ratio = swing_ratio(runs[pd_name], runs[mpc_name])
        paper_ratio = PAPER_MAX_THETA2_PD_PD_RAD / PAPER_MAX_THETA2_MPC_PD_RAD
        table += (f"\nmax |θ2| ratio {pd_name} / {mpc_name}: {ratio:.2f} (paper: "
                  f"{PAPER_MAX_THETA2_PD_PD_RAD:.2f} / {PAPER_MAX_THETA2_MPC_PD_RAD:.2f} = "
                  f"{paper_ratio:.2f}, reported as a three fold reduction)\n")
    return table

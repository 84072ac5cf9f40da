"""Metrics, figures, report and animation of recorded runs (pure: numpy + matplotlib's Agg canvas).

:func:`analyze` reads each bag (:func:`quadpend_sim.bag.reader.read_run`), computes the paper's metrics
(:mod:`quadpend_sim.metrics`) with the planned path of the run's own configuration (stored in the bag),
and writes into a new directory:

- per run, PNG figures in the paper's layout: planned vs flown path in X-Z (Figs. 5-6), θ2(t) (Figs. 7-8),
  the link-1 force on m1 (Fig. 9: T1x, T1z; T1z ≈ +(m1 + m2) g at hover), pitch with the ±10° bounds of
  Eqs. 16-17 (Fig. 10), θ1(t), thrust with the saturation limit, and for MPC runs the solve time;
- ``report.md`` (tables with the paper's numbers beside ours, the figures), ``metrics.json``, ``metrics.csv``;
- ``animation.gif``: quadrotor, links, masses and planned path, one panel per run, subsampled in time.

Figures are drawn on :class:`matplotlib.figure.Figure` with an Agg canvas (no pyplot, no global backend).
"""

from __future__ import annotations

import csv
import dataclasses
import datetime as _dt
import json
import math
import tempfile
from collections.abc import Sequence
from pathlib import Path

import numpy as np
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure

from quadpend_sim.bag.figures import Curve, FigureSpec, HLine, file_stem, render_png
from quadpend_sim.bag.reader import RunData, read_run
from quadpend_sim.errors import BagError, ConfigError, InputError, QuadpendError, check_creatable, make_directory
from quadpend_sim.metrics import (
    PAPER_MAX_THETA2_MPC_PD_RAD,
    PAPER_MAX_THETA2_PD_PD_RAD,
    RunMetrics,
    compute_metrics,
    format_metrics_table,
    swing_ratio,
)
from quadpend_sim.reference.trajectory import ParabolaTrajectory
from quadpend_sim.settings import config
from quadpend_sim.settings.schema import TrajectoryNodeParameters

MPC_PD = "MPC-PD"
PD_PD = "PD-PD"
SWING_FREE = "swing-free"
#: Eqs. 16-17 (paper): roll and pitch references within ±10°.
PAPER_TILT_BOUND_RAD = math.radians(10.0)
#: Paper's max θ2 per controller (Figs. 7-8).
PAPER_MAX_THETA2 = {PD_PD: PAPER_MAX_THETA2_PD_PD_RAD, MPC_PD: PAPER_MAX_THETA2_MPC_PD_RAD}
#: Animation: paced in simulated time, ANIMATION_SPEED × real time at ANIMATION_FPS frames per second (one
#: frame per 0.2 s of flight), faster only when it would exceed ANIMATION_MAX_FRAMES.
ANIMATION_SPEED = 2.0
ANIMATION_FPS = 10
ANIMATION_MAX_FRAMES = 300
#: The swing has settled when |θ1|, |θ2| and the speeds stay below these after the motion (rad, m/s); the
#: animation ends ANIMATION_SETTLE_MARGIN_S later.
ANIMATION_SETTLED_RAD = 0.02
ANIMATION_SETTLED_M_S = 0.05
ANIMATION_SETTLE_MARGIN_S = 1.0


@dataclasses.dataclass(frozen=True)
class _RunContext:
    """One run prepared for the metrics and the plots (state and reference joined on the tick)."""

    label: str
    data: RunData
    controller: str
    trajectory: ParabolaTrajectory
    max_thrust_n: float
    arm_length_m: float
    pitch_bounds_rad: tuple[float, float]
    time_s: np.ndarray
    state: np.ndarray  # (n, 16)
    reference_m: np.ndarray  # (n, 3)
    rows: np.ndarray  # indices into data.state of the joined ticks
    notes: tuple[str, ...]


def _title(run) -> str:
    return run.label if run.label == run.controller else f"{run.label} ({run.controller})"


def _first_per_tick(ticks: np.ndarray) -> np.ndarray:
    """Indices of the first message of each tick, in tick order."""
    _, first = np.unique(ticks, return_index=True)
    return first


def _layers_from_run(data: RunData) -> tuple[config.Layers, str | None]:
    """The run's configuration from its run info; else config/paper.yaml, with a note saying so."""
    text = data.config_yaml
    if text:
        with tempfile.TemporaryDirectory(prefix="quadpend-analysis-") as tmp:
            path = Path(tmp) / "run_config.yaml"
            path.write_text(text)
            try:
                layers = config.load_layers([path])
                if "trajectory_node" in layers:
                    TrajectoryNodeParameters.from_params(config.node_parameters(layers, "trajectory_node"))
                    return layers, None
                reason = "has no trajectory_node section"
            except ConfigError as error:
                reason = f"is not usable ({str(error).split(': ', 1)[-1]})"
    else:
        reason = "is missing"
    return (
        config.load_layers([config.default_config_path()]),
        f"the run's configuration {reason}; the planned path and limits are config/paper.yaml's",
    )


def _parameter(layers: config.Layers, key: str, default_layers: config.Layers):
    for source in (layers, default_layers):
        for section in (config.SHARED, "sim_node", "mpc_node", "trajectory_node"):
            if key in source.get(section, {}):
                return source[section][key]
    raise ConfigError(f"parameter {key} not found in the run's configuration")


#: the sections of a run's configuration that are not its outer loop's: the graph's other nodes
#: (quadpend_control.runner.graph names them; this package cannot import it) and the shared section
_NOT_OUTER = {config.SHARED, "trajectory_node", "sim_node", "pd_attitude_node", "recorder_node", "foxglove_bridge_node"}
_CONTROLLERS = {"mpc_node": MPC_PD, "pd_position_node": PD_PD, "swingfree_node": SWING_FREE}


def _controller(data: RunData, layers: config.Layers | None) -> str:
    """The run's controller: named by the one outer-loop section of its own configuration (``layers``; a
    plug-in's section name for a plug-in), else MPC-PD when the bag has MPC diagnostics and PD-PD otherwise."""
    outer = [section for section in layers or () if section not in _NOT_OUTER]
    if len(outer) == 1:
        return _CONTROLLERS.get(outer[0], outer[0])
    return MPC_PD if data.has_mpc else PD_PD


def _ended_early(data: RunData, layers: config.Layers) -> list[str]:
    """A note when the recorded states stop before the run's last tick (``duration_s / tick_s``): a node died,
    the run diverged or was stopped, so the metrics cover only part of the run."""
    sim = config.node_parameters(layers, "sim_node")
    if "duration_s" not in sim or "tick_s" not in sim or data.state.tick.size == 0:
        return []
    final = round(float(sim["duration_s"]) / float(sim["tick_s"]))
    last = int(data.state.tick.max())
    if last >= final:
        return []
    return [f"the run ended early: its last state is tick {last} ({last * float(sim['tick_s']):.2f} s) of "
            f"{final} ({float(sim['duration_s']):g} s); the metrics cover that part only"]


def _prepare(label: str, data: RunData, default_layers: config.Layers) -> _RunContext:
    layers, note = _layers_from_run(data)
    notes = [note] if note else []
    if not data.closed_cleanly:
        notes.append(f"{data.path} was not closed cleanly; analysed up to its last complete chunk")
    if data.stray_messages:
        left_out = ", ".join(f"{count} on {topic}" for topic, count in data.stray_messages.items())
        notes.append(f"{data.path}: left out messages of a tick beyond any run, from outside it ({left_out})")
    trajectory = ParabolaTrajectory(
        TrajectoryNodeParameters.from_params(config.node_parameters(layers, "trajectory_node"))
    )
    controller = _controller(data, layers if note is None else None)
    if note is None:
        notes.extend(_ended_early(data, layers))
    max_thrust = float(_parameter(layers, "vehicle.max_thrust_n", default_layers))
    arm_length = float(_parameter(layers, "vehicle.arm_length_m", default_layers))
    bounds = tuple(float(v) for v in _parameter(layers, "pitch_bounds_rad", default_layers))

    s_rows = _first_per_tick(data.state.tick)
    r_rows = _first_per_tick(data.reference.tick)
    common, s_idx, r_idx = np.intersect1d(
        data.state.tick[s_rows], data.reference.tick[r_rows], assume_unique=True, return_indices=True
    )
    if common.size == 0:
        raise BagError(f"{data.path}: state and reference share no tick")
    rows = s_rows[s_idx]
    dropped = data.state.tick.size - rows.size
    if dropped:
        notes.append(
            f"{dropped} state message(s) without a reference of the same tick (or repeated ticks) "
            "left out of the metrics"
        )
    return _RunContext(
        label,
        data,
        controller,
        trajectory,
        max_thrust,
        arm_length,
        (bounds[0], bounds[1]),
        data.state.stamp_s[rows],
        data.state.state[rows],
        data.reference.position_m[r_rows[r_idx]],
        rows,
        tuple(notes),
    )


def _metrics(run: _RunContext) -> RunMetrics:
    st = run.data.state
    solves = run.data.mpc.solve_time_s if run.data.has_mpc else None
    return compute_metrics(
        time_s=run.time_s,
        x_m=run.state[:, 0],
        z_m=run.state[:, 2],
        pitch_rad=run.state[:, 4],
        theta1_rad=run.state[:, 6],
        theta2_rad=run.state[:, 7],
        thrust_n=st.applied_inputs[run.rows, 0],
        saturated=st.saturated[run.rows],
        t1z_n=st.link1_force_on_mass1_n[run.rows, 2],
        x_ref_m=run.reference_m[:, 0],
        z_ref_m=run.reference_m[:, 2],
        path=run.trajectory,
        mpc_solve_time_s=solves,
    )


# ----------------------------------------------------------------------------------------- figures


def _planned_path(run: _RunContext) -> np.ndarray:
    """The recorded planned_path if the bag has it, else the configured path."""
    if run.data.planned_path_m is not None and len(run.data.planned_path_m) >= 2:
        return run.data.planned_path_m
    return run.trajectory.planned_path(400)


def _path_spec(run: _RunContext) -> FigureSpec:
    st = run.data.state
    planned = _planned_path(run)
    return FigureSpec(
        "path_xz", f"{_title(run)}: path in X–Z (paper Figs. 5–6)", "x (m)", "z (m)",
        (Curve(planned[:, 0], planned[:, 2], f"planned path {run.trajectory.equation}", "gray", "dash"),
         Curve(run.state[:, 0], run.state[:, 2], "flown (quadrotor)", "blue"),
         Curve(st.mass2_position_m[run.rows, 0], st.mass2_position_m[run.rows, 2], "m2", "orange", width=0.8)),
        equal_aspect=True, size_in=(6.0, 5.0), legend_loc="lower right")


def _theta2_spec(run: _RunContext) -> FigureSpec:
    paper = PAPER_MAX_THETA2.get(run.controller)  # the paper has no swing-free loop
    return FigureSpec(
        "theta2", f"{_title(run)}: lower link angle θ2 (paper Figs. 7–8)", "t (s)", "θ2 (rad)",
        (Curve(run.time_s, run.state[:, 7], "θ2"),),
        () if paper is None else
        (HLine(paper, f"paper max {paper:.2f} rad", "red", "dot"), HLine(-paper, None, "red", "dot")))


def _t1_spec(run: _RunContext) -> FigureSpec:
    force = run.data.state.link1_force_on_mass1_n[run.rows]
    return FigureSpec(
        "t1", f"{_title(run)}: link-1 force on m1 (paper Fig. 9)", "t (s)", "force (N)",
        (Curve(run.time_s, force[:, 2], "T1z"), Curve(run.time_s, force[:, 0], "T1x", "green")))


def _pitch_spec(run: _RunContext) -> FigureSpec:
    curves = [Curve(run.time_s, np.degrees(run.state[:, 4]), "pitch θ")]
    sp = run.data.setpoint
    if sp.tick.size:
        curves.append(Curve(sp.stamp_s, np.degrees(sp.pitch_rad), "pitch reference", "purple", width=0.8,
                            alpha=0.7))
    lo, hi = (math.degrees(b) for b in run.pitch_bounds_rad)
    return FigureSpec(
        "pitch", f"{_title(run)}: pitch with the ±10° bounds (paper Fig. 10, Eqs. 16–17)", "t (s)",
        "pitch (deg)", tuple(curves), (HLine(hi, f"MPC bounds {lo:.0f}°/{hi:.0f}°"), HLine(lo, None)))


def _theta1_spec(run: _RunContext) -> FigureSpec:
    return FigureSpec("theta1", f"{_title(run)}: upper link angle θ1", "t (s)", "θ1 (rad)",
                      (Curve(run.time_s, run.state[:, 6]),))


def _thrust_spec(run: _RunContext) -> FigureSpec:
    curves = []
    inputs = run.data.inputs
    if inputs.tick.size:
        curves.append(Curve(inputs.stamp_s, inputs.inputs[:, 0], "U1 commanded", "gray", width=0.8))
    curves.append(Curve(run.time_s, run.data.state.applied_inputs[run.rows, 0], "U1 applied"))
    return FigureSpec("thrust", f"{_title(run)}: collective thrust U1", "t (s)", "thrust (N)", tuple(curves),
                      (HLine(run.max_thrust_n, f"limit {run.max_thrust_n:g} N"),))


def _solve_time_spec(run: _RunContext) -> FigureSpec:
    mpc = run.data.mpc
    return FigureSpec(
        "mpc_solve_time", f"{_title(run)}: MPC solve time (QP only) per solve", "t (s)", "time (ms)",
        (Curve(mpc.stamp_s, 1e3 * mpc.solve_time_s, "solve", markers=True, width=1.0),
         Curve(mpc.stamp_s, 1e3 * mpc.step_time_s, "whole step", "gray", width=0.5)))


def _figure_specs(run: _RunContext) -> list[FigureSpec]:
    """The figures of one run, in report order (the MPC solve time only for MPC runs)."""
    specs = [_path_spec(run), _theta2_spec(run), _t1_spec(run), _pitch_spec(run), _theta1_spec(run),
             _thrust_spec(run)]
    if run.data.has_mpc:
        specs.append(_solve_time_spec(run))
    return specs


def _theta2_comparison_spec(runs: Sequence[_RunContext]) -> FigureSpec:
    colors = ["blue", "orange", "green", "red", "purple", "brown"]
    return FigureSpec("theta2_all_runs", "θ2 of all runs", "t (s)", "θ2 (rad)",
                      tuple(Curve(run.time_s, run.state[:, 7], _title(run), colors[i % len(colors)])
                            for i, run in enumerate(runs)))


def _animation_span(runs: Sequence[_RunContext]) -> tuple[float, float, float | None]:
    """(start, end, settled) simulated time the animation shows: from the first tick through the motion until
    every run has settled (after its motion, |θ1|, |θ2| <= ANIMATION_SETTLED_RAD and |ẋ|, |ż| <=
    ANIMATION_SETTLED_M_S for the rest of the run) plus ANIMATION_SETTLE_MARGIN_S; the whole run when one
    never settles (``settled`` is then None)."""
    start = min(float(run.time_s[0]) for run in runs)
    last = max(float(run.time_s[-1]) for run in runs)
    settled_times = []
    for run in runs:
        settings = run.trajectory.settings
        motion_end = settings.motion_start_s + settings.motion_duration_s
        calm = (np.all(np.abs(run.state[:, 6:8]) <= ANIMATION_SETTLED_RAD, axis=1)
                & (np.abs(run.state[:, 8]) <= ANIMATION_SETTLED_M_S)
                & (np.abs(run.state[:, 10]) <= ANIMATION_SETTLED_M_S))
        restless = np.flatnonzero(~calm | (run.time_s < motion_end))
        if restless.size and restless[-1] == run.time_s.size - 1:
            return start, last, None
        settled_times.append(float(run.time_s[restless[-1] + 1]) if restless.size else start)
    settled = max(settled_times)
    return start, min(last, settled + ANIMATION_SETTLE_MARGIN_S), settled


def animation_timing(span_s: float, speed: float, fps: int, max_frames: int) -> tuple[float, int]:
    """(speed, frames) of an animation of ``span_s`` simulated seconds at ``speed`` × real time and ``fps``
    frames per second: the speed is raised when the frames would exceed ``max_frames``."""
    frames = math.floor(span_s * fps / speed) + 1
    if frames > max_frames:
        speed = span_s * fps / (max_frames - 1)
        frames = max_frames
    return speed, max(2, frames)


def _animation(runs: Sequence[_RunContext], path: Path, frame_times: np.ndarray, fps: int) -> Path:
    """One row per run: the whole path (left) and a close-up centred on the quadrotor (right), one frame at
    each of ``frame_times`` (simulated s), played at ``fps``.

    Rendered by blitting: the axes, ticks and static lines are drawn once, each frame only restores that
    background and draws the moving artists on the Agg canvas, and Pillow writes the GIF. (matplotlib's
    ``FuncAnimation.save`` with ``PillowWriter`` redraws the whole figure twice per frame: 13.7 s for the 60
    frames of two runs here, against about 1 s this way.)
    """
    from PIL import Image

    figure = Figure(figsize=(8.0, 3.4 * len(runs)), dpi=72, layout="constrained")
    canvas = FigureCanvasAgg(figure)
    panels = []
    for i, run in enumerate(runs):
        st = run.data.state
        planned = _planned_path(run)
        m1 = st.mass1_position_m[run.rows]
        m2 = st.mass2_position_m[run.rows]
        reach = max(0.5, float(np.max(np.hypot(m2[:, 0] - run.state[:, 0], m2[:, 2] - run.state[:, 2]))))
        overview = figure.add_subplot(len(runs), 2, 2 * i + 1)
        close = figure.add_subplot(len(runs), 2, 2 * i + 2)
        xs = np.concatenate([planned[:, 0], run.state[:, 0], m2[:, 0]])
        zs = np.concatenate([planned[:, 2], run.state[:, 2], m2[:, 2]])
        overview.plot(planned[:, 0], planned[:, 2], "--", color="tab:gray", lw=1)
        overview.set(
            xlim=(xs.min() - 1, xs.max() + 1),
            ylim=(zs.min() - 1, zs.max() + 1),
            aspect="equal",
            xlabel="x (m)",
            ylabel="z (m)",
            title=_title(run),
        )
        close.set(
            xlim=(-1.3 * reach, 1.3 * reach),
            ylim=(-1.2 * reach, 0.5 * reach),
            aspect="equal",
            xlabel="x − x_quad (m)",
            ylabel="z − z_quad (m)",
            title="close-up, centred on the quadrotor",
        )
        for ax in (overview, close):
            ax.grid(True, alpha=0.3)

        def line(ax, *args, **kwargs):
            return ax.plot([], [], *args, animated=True, **kwargs)[0]

        moving = {"planned_rel": line(close, "--", color="tab:gray", lw=1)}
        for name, ax in (("overview", overview), ("close", close)):
            moving[name] = (
                line(ax, color="tab:blue", lw=1),
                line(ax, color="black", lw=3),
                line(ax, color="tab:brown", lw=1.5),
                line(ax, "o", color="tab:orange", ms=6),
            )
        moving["text"] = close.text(
            0.02, 0.97, "", transform=close.transAxes, va="top", fontsize=9, animated=True
        )
        panels.append((run, planned, m1, m2, reach, moving))

    canvas.draw()
    figure.set_layout_engine("none")
    background = canvas.copy_from_bbox(figure.bbox)
    images = []
    for t_frame in frame_times:
        canvas.restore_region(background)
        for run, planned, m1, m2, reach, moving in panels:
            k = int(np.clip(np.searchsorted(run.time_s, t_frame, side="right") - 1, 0, run.time_s.size - 1))
            x, z, pitch = run.state[k, 0], run.state[k, 2], run.state[k, 4]
            moving["planned_rel"].set_data(planned[:, 0] - x, planned[:, 2] - z)
            artists = [moving["planned_rel"]]
            for name, (ox, oz), half in (
                ("overview", (0.0, 0.0), 0.4 * reach),
                ("close", (x, z), run.arm_length_m),
            ):
                trail, arm, links, masses = moving[name]
                # body x axis in the X-Z plane for pitch θ about y: R e1 = (cos θ, -sin θ)
                dx, dz = half * math.cos(pitch), -half * math.sin(pitch)
                trail.set_data(run.state[: k + 1, 0] - ox, run.state[: k + 1, 2] - oz)
                arm.set_data([x - dx - ox, x + dx - ox], [z - dz - oz, z + dz - oz])
                links.set_data([x - ox, m1[k, 0] - ox, m2[k, 0] - ox], [z - oz, m1[k, 2] - oz, m2[k, 2] - oz])
                masses.set_data([m1[k, 0] - ox, m2[k, 0] - ox], [m1[k, 2] - oz, m2[k, 2] - oz])
                artists += [trail, arm, links, masses]
            moving["text"].set_text(
                f"t = {run.time_s[k]:5.1f} s   θ1 = {run.state[k, 6]:+.2f}   θ2 = {run.state[k, 7]:+.2f} rad"
            )
            artists.append(moving["text"])
            for artist in artists:
                artist.axes.draw_artist(artist)
        rgba = np.asarray(canvas.buffer_rgba())
        images.append(Image.fromarray(rgba[..., :3].copy()))
    palette = images[-1].quantize(colors=64)  # the last frame has every colour (full trail)
    frames_p = [image.quantize(palette=palette, dither=Image.Dither.NONE) for image in images]
    frames_p[0].save(
        path,
        save_all=True,
        append_images=frames_p[1:],
        duration=round(1000 / fps),
        loop=0,
        optimize=False,
    )
    return path


# ------------------------------------------------------------------------------------------ report


def _report(
    out_dir: Path,
    runs: Sequence[_RunContext],
    metrics: dict[str, RunMetrics],
    table: str,
    ratio: float | None,
    figures: dict[str, list[Path]],
    animation: Path | None,
    animation_caption: str,
    comparison: Path | None,
) -> Path:
    lines = [
        "# quadpend: analysis of recorded runs",
        "",
        f"Generated by `quadpend analyze` on {_dt.datetime.now().isoformat(timespec='seconds')}.",
        "",
        "## Runs",
        "",
        "| run | controller | bag | closed cleanly | ticks | recorded with |",
        "|---|---|---|---|---:|---|",
    ]
    for run in runs:
        lines.append(
            f"| {run.label} | {run.controller} | `{run.data.path}` | "
            f"{'yes' if run.data.closed_cleanly else '**no**'} | {metrics[run.label].num_ticks} | "
            f"{run.data.software_version or 'unknown'} |"
        )
    lines += [
        "",
        "## Metrics (paper's numbers beside ours)",
        "",
        table.rstrip(),
        "",
        f"The paper (Section 4.2, Figs. 7–8) reports max θ2 = {PAPER_MAX_THETA2_PD_PD_RAD:.2f} rad "
        "under PD-PD "
        f"and {PAPER_MAX_THETA2_MPC_PD_RAD:.2f} rad under MPC-PD "
        f"(ratio {PAPER_MAX_THETA2_PD_PD_RAD / PAPER_MAX_THETA2_MPC_PD_RAD:.2f}, "
        "called a three fold reduction).",
    ]
    if ratio is not None:
        lines.append(f"Ours: ratio {ratio:.2f}.")
    lines += [
        "",
        "T1 is the force of link 1 on m1 (the sign the paper plots in Fig. 9: T1z ≈ +(m1 + m2) g at "
        "hover); the state message carries the force on the quadrotor, its negative. Times are the message "
        "stamps (tick × tick_s). Metrics use the ticks that have both a state and a reference.",
        "",
    ]
    notes = [f"- {run.label}: {note}" for run in runs for note in run.notes]
    if notes:
        lines += ["## Notes", "", *notes, ""]
    lines += ["## Figures", ""]
    if comparison is not None:
        lines += [f"![θ2 of all runs]({comparison.name})", ""]
    for run in runs:
        lines += [f"### {_title(run)}", ""]
        lines += [f"![{p.stem}]({p.name})" for p in figures[run.label]]
        lines.append("")
    if animation is not None:
        lines += ["## Animation", "", f"![animation]({animation.name})", "", animation_caption, ""]
    path = out_dir / "report.md"
    path.write_text("\n".join(lines))
    return path


def analyze(
    bag_dirs,
    out_dir,
    labels: Sequence[str] | None = None,
    *,
    animation: bool = True,
    animation_speed: float = ANIMATION_SPEED,
    animation_fps: int = ANIMATION_FPS,
    animation_max_frames: int = ANIMATION_MAX_FRAMES,
) -> dict:
    """Metrics, figures, report and animation of recorded runs.

    Parameters
    ----------
    bag_dirs : sequence of path-like
        Bag directories (one run each).
    out_dir : path-like
        Directory to create; it must not exist (nothing is overwritten). Created only after every bag
        was read.
    labels : sequence of str, optional
        Names of the runs (default: the bag directory names).
    animation : bool
        Write ``animation.gif`` (also embedded in report.html).
    animation_speed : float
        Playback speed of the animation in simulated time (× real time; raised if the frames would exceed
        ``animation_max_frames``). It covers the motion and the settling (:func:`_animation_span`).
    animation_fps, animation_max_frames : int
        Frames per second of the GIF, and its most frames.

    Returns
    -------
    dict
        ``out_dir``, ``report``, ``report_html``, ``metrics_json``, ``metrics_csv``, ``figures`` (paths),
        ``animation`` (path
        or None), ``runs`` ({label: {controller, bag, closed_cleanly, metrics}}), ``table_markdown``,
        ``swing_ratio`` (PD-PD / MPC-PD max |θ2| when the runs hold one of each, else None),
        ``animation_caption`` (span and speed it shows, or "").

    Raises
    ------
    QuadpendError
        ``out_dir`` exists, labels do not match the bags; BagError for any unreadable bag.
    """
    bag_dirs = [Path(p) for p in bag_dirs]
    out_dir = Path(out_dir)
    if out_dir.exists():
        raise QuadpendError(
            f"{out_dir} already exists; refusing to overwrite (choose a new output directory)"
        )
    if not bag_dirs:
        raise InputError("analyze needs at least one bag")
    labels = [p.name for p in bag_dirs] if labels is None else [str(label) for label in labels]
    if len(labels) != len(bag_dirs):
        raise InputError(f"{len(labels)} labels for {len(bag_dirs)} bags")
    if len(set(labels)) != len(labels):
        raise InputError(f"labels must be distinct, got {labels}")
    stems: dict[str, str] = {}
    for label in labels:  # each run's figures are named by its label
        if (other := stems.setdefault(file_stem(label), label)) != label:
            raise InputError(f"labels {other!r} and {label!r} name the same figure files "
                             f"({file_stem(label)}_*.png); give the runs distinct labels")
    check_creatable(out_dir)
    for name, value in (("animation_fps", animation_fps), ("animation_max_frames", animation_max_frames)):
        if isinstance(value, bool) or not isinstance(value, int) or value < 2:
            raise InputError(f"{name} must be an int >= 2, got {value!r}")
    if isinstance(animation_speed, bool) or not isinstance(animation_speed, (int, float)) \
            or not math.isfinite(animation_speed) or animation_speed <= 0:
        raise InputError(f"animation_speed must be a finite number > 0, got {animation_speed!r}")

    default_layers = config.load_layers([config.default_config_path()])
    runs = [
        _prepare(label, read_run(path), default_layers) for label, path in zip(labels, bag_dirs, strict=True)
    ]
    metrics = {run.label: _metrics(run) for run in runs}

    pd_runs = [run.label for run in runs if run.controller == PD_PD]
    mpc_runs = [run.label for run in runs if run.controller == MPC_PD]
    ratio_names = (pd_runs[0], mpc_runs[0]) if len(pd_runs) == 1 and len(mpc_runs) == 1 else None
    table = format_metrics_table(metrics, include_paper=True, ratio_names=ratio_names)
    ratio = swing_ratio(metrics[ratio_names[0]], metrics[ratio_names[1]]) if ratio_names else None

    make_directory(out_dir, exist_ok=False)
    specs = {run.label: _figure_specs(run) for run in runs}
    figures = {label: [render_png(spec, out_dir / f"{file_stem(label)}_{spec.name}.png") for spec in run_specs]
               for label, run_specs in specs.items()}
    comparison_spec = _theta2_comparison_spec(runs) if len(runs) > 1 else None
    comparison = render_png(comparison_spec, out_dir / "theta2_all_runs.png") if comparison_spec else None
    gif, caption = None, ""
    if animation:
        start, end, settled = _animation_span(runs)
        speed, frames = animation_timing(end - start, float(animation_speed), animation_fps, animation_max_frames)
        frame_times = start + np.arange(frames) * speed / animation_fps
        gif = _animation(runs, out_dir / "animation.gif", frame_times, animation_fps)
        caption = (f"Simulated time {start:.1f}–{frame_times[-1]:.1f} s of {max(r.time_s[-1] for r in runs):.1f} s "
                   f"at {speed:.3g}× real time ({frames} frames, {animation_fps} frames/s, one every "
                   f"{speed / animation_fps:.3g} s of simulated time): "
                   + (f"the motion and the settling (swing below {ANIMATION_SETTLED_RAD} rad from "
                      f"t = {settled:.1f} s) plus {ANIMATION_SETTLE_MARGIN_S:g} s." if settled is not None
                      else "the whole run (the swing does not settle)."))

    summary_runs = {
        run.label: {
            "controller": run.controller,
            "bag": str(run.data.path),
            "closed_cleanly": run.data.closed_cleanly,
            "software_version": run.data.software_version,
            "paper_max_abs_theta2_rad": PAPER_MAX_THETA2.get(run.controller),
            "notes": list(run.notes),
            "metrics": metrics[run.label].to_dict(),
        }
        for run in runs
    }
    metrics_json = out_dir / "metrics.json"
    metrics_json.write_text(
        json.dumps(
            {
                "runs": summary_runs,
                "swing_ratio_pd_pd_over_mpc_pd": ratio,
                "paper": {
                    "max_abs_theta2_rad": PAPER_MAX_THETA2,
                    "swing_ratio": PAPER_MAX_THETA2_PD_PD_RAD / PAPER_MAX_THETA2_MPC_PD_RAD,
                },
            },
            indent=2,
            ensure_ascii=False,
        )
        + "\n"
    )
    metrics_csv = out_dir / "metrics.csv"
    fields = [f.name for f in dataclasses.fields(RunMetrics)]
    with metrics_csv.open("w", newline="") as stream:
        writer = csv.writer(stream)
        writer.writerow(["label", "controller", "bag", "closed_cleanly", *fields])
        for run in runs:
            values = metrics[run.label].to_dict()
            writer.writerow(
                [
                    run.label,
                    run.controller,
                    str(run.data.path),
                    run.data.closed_cleanly,
                    *("" if values[f] is None else values[f] for f in fields),
                ]
            )
    report = _report(out_dir, runs, metrics, table, ratio, figures, gif, caption, comparison)
    from quadpend_sim.bag.html_report import write_html_report

    report_html = write_html_report(
        out_dir / "report.html",
        runs=[(run.label, run.controller, str(run.data.path), run.data.closed_cleanly, list(run.notes))
              for run in runs],
        table_markdown=table,
        sections=[(_title(run), specs[run.label]) for run in runs]
        + ([("All runs", [comparison_spec])] if comparison_spec else []),
        animation=gif,
        animation_caption=caption,
    )
    all_figures = [p for paths in figures.values() for p in paths] + ([comparison] if comparison else [])
    return {
        "out_dir": str(out_dir),
        "report": str(report),
        "report_html": str(report_html),
        "animation_caption": caption,
        "metrics_json": str(metrics_json),
        "metrics_csv": str(metrics_csv),
        "figures": [str(p) for p in all_figures],
        "animation": str(gif) if gif else None,
        "runs": summary_runs,
        "table_markdown": table,
        "swing_ratio": ratio,
    }

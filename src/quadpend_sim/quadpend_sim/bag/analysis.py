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
import re
import tempfile
from collections.abc import Sequence
from pathlib import Path

import numpy as np
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure

from quadpend_sim.settings import config
from quadpend_sim.bag.reader import RunData, read_run
from quadpend_sim.errors import BagError, ConfigError, InputError, QuadpendError
from quadpend_sim.metrics import (
    PAPER_MAX_THETA2_MPC_PD_RAD,
    PAPER_MAX_THETA2_PD_PD_RAD,
    RunMetrics,
    compute_metrics,
    format_metrics_table,
    swing_ratio,
)
from quadpend_sim.reference.trajectory import ParabolaTrajectory
from quadpend_sim.settings.schema import TrajectoryNodeParameters

MPC_PD = "MPC-PD"
PD_PD = "PD-PD"
SWING_FREE = "swing-free"
#: Eqs. 16-17 (paper): roll and pitch references within ±10°.
PAPER_TILT_BOUND_RAD = math.radians(10.0)
#: Paper's max θ2 per controller (Figs. 7-8).
PAPER_MAX_THETA2 = {PD_PD: PAPER_MAX_THETA2_PD_PD_RAD, MPC_PD: PAPER_MAX_THETA2_MPC_PD_RAD}
#: Animation: frames and playback rate (60 frames at 10 fps: a 6 s GIF of the whole run).
ANIMATION_FRAMES = 60
ANIMATION_FPS = 10
_DPI = 100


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


def _prepare(label: str, data: RunData, default_layers: config.Layers) -> _RunContext:
    layers, note = _layers_from_run(data)
    notes = [note] if note else []
    if not data.closed_cleanly:
        notes.append(f"{data.path} was not closed cleanly; analysed up to its last complete chunk")
    trajectory = ParabolaTrajectory(
        TrajectoryNodeParameters.from_params(config.node_parameters(layers, "trajectory_node"))
    )
    # the MPC publishes diagnostics every solve; without them, a run config naming only mpc_node still
    # says MPC
    only_mpc_configured = "mpc_node" in layers and "pd_position_node" not in layers
    controller = MPC_PD if data.has_mpc or (only_mpc_configured and note is None) else PD_PD
    if "swingfree_node" in layers and not {"mpc_node", "pd_position_node"} & set(layers):
        controller = SWING_FREE  # the run's outer node (it publishes mpc/diagnostics too)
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


def _new_figure(width_in: float = 7.0, height_in: float = 3.6) -> Figure:
    figure = Figure(figsize=(width_in, height_in), dpi=_DPI, layout="constrained")
    FigureCanvasAgg(figure)
    return figure


def _save(figure: Figure, path: Path) -> Path:
    figure.savefig(path)
    return path


def _planned_path(run: _RunContext) -> np.ndarray:
    """The recorded planned_path if the bag has it, else the configured path."""
    if run.data.planned_path_m is not None and len(run.data.planned_path_m) >= 2:
        return run.data.planned_path_m
    return run.trajectory.planned_path(400)


def _figures(run: _RunContext, out_dir: Path, stem: str) -> list[Path]:
    t = run.time_s
    st = run.data.state
    label = _title(run)
    paths = []

    figure = _new_figure(6.0, 5.0)
    ax = figure.add_subplot()
    planned = _planned_path(run)
    ax.plot(planned[:, 0], planned[:, 2], "--", color="tab:gray",
            label=f"planned path {run.trajectory.equation}")
    ax.plot(run.state[:, 0], run.state[:, 2], color="tab:blue", label="flown (quadrotor)")
    ax.plot(
        st.mass2_position_m[run.rows, 0],
        st.mass2_position_m[run.rows, 2],
        color="tab:orange",
        lw=0.8,
        label="m2",
    )
    ax.set(xlabel="x (m)", ylabel="z (m)", title=f"{label}: path in X–Z (paper Figs. 5–6)", aspect="equal")
    ax.grid(True, alpha=0.3)
    ax.legend(loc="lower right")
    paths.append(_save(figure, out_dir / f"{stem}_path_xz.png"))

    def series(name: str, ylabel: str, title: str, curves, hlines=()):
        fig = _new_figure()
        axis = fig.add_subplot()
        for x, y, kwargs in curves:
            axis.plot(x, y, **kwargs)
        for value, kwargs in hlines:
            axis.axhline(value, **kwargs)
        axis.set(xlabel="t (s)", ylabel=ylabel, title=f"{label}: {title}")
        axis.grid(True, alpha=0.3)
        if any("label" in kwargs for _, _, kwargs in curves) or any("label" in k for _, k in hlines):
            axis.legend(loc="best")
        paths.append(_save(fig, out_dir / f"{stem}_{name}.png"))

    paper = PAPER_MAX_THETA2.get(run.controller)  # the paper has no swing-free loop
    series(
        "theta2",
        "θ2 (rad)",
        "lower link angle θ2 (paper Figs. 7–8)",
        [(t, run.state[:, 7], {"color": "tab:blue", "label": "θ2"})],
        [] if paper is None else [
            (paper, {"color": "tab:red", "ls": ":", "label": f"paper max {paper:.2f} rad"}),
            (-paper, {"color": "tab:red", "ls": ":"}),
        ],
    )
    force = st.link1_force_on_mass1_n[run.rows]
    series(
        "t1",
        "force (N)",
        "link-1 force on m1 (paper Fig. 9)",
        [
            (t, force[:, 2], {"color": "tab:blue", "label": "T1z"}),
            (t, force[:, 0], {"color": "tab:green", "label": "T1x"}),
        ],
    )
    pitch_curves = [(t, np.degrees(run.state[:, 4]), {"color": "tab:blue", "label": "pitch θ"})]
    sp = run.data.setpoint
    if sp.tick.size:
        pitch_curves.append(
            (
                sp.stamp_s,
                np.degrees(sp.pitch_rad),
                {"color": "tab:purple", "lw": 0.8, "alpha": 0.7, "label": "pitch reference"},
            )
        )
    lo, hi = (math.degrees(b) for b in run.pitch_bounds_rad)
    series(
        "pitch",
        "pitch (deg)",
        "pitch with the ±10° bounds (paper Fig. 10, Eqs. 16–17)",
        pitch_curves,
        [
            (hi, {"color": "tab:red", "ls": "--", "label": f"MPC bounds {lo:.0f}°/{hi:.0f}°"}),
            (lo, {"color": "tab:red", "ls": "--"}),
        ],
    )
    series("theta1", "θ1 (rad)", "upper link angle θ1", [(t, run.state[:, 6], {"color": "tab:blue"})])
    thrust_curves = [(t, st.applied_inputs[run.rows, 0], {"color": "tab:blue", "label": "U1 applied"})]
    inputs = run.data.inputs
    if inputs.tick.size:
        thrust_curves.insert(
            0,
            (inputs.stamp_s, inputs.inputs[:, 0], {"color": "tab:gray", "lw": 0.8, "label": "U1 commanded"}),
        )
    series(
        "thrust",
        "thrust (N)",
        "collective thrust U1",
        thrust_curves,
        [(run.max_thrust_n, {"color": "tab:red", "ls": "--", "label": f"limit {run.max_thrust_n:g} N"})],
    )
    if run.data.has_mpc:
        mpc = run.data.mpc
        series(
            "mpc_solve_time",
            "time (ms)",
            "MPC solve time (QP only) per solve",
            [
                (
                    mpc.stamp_s,
                    1e3 * mpc.solve_time_s,
                    {"color": "tab:blue", "marker": ".", "lw": 0.5, "label": "solve"},
                ),
                (mpc.stamp_s, 1e3 * mpc.step_time_s, {"color": "tab:gray", "lw": 0.5, "label": "whole step"}),
            ],
        )
    return paths


def _theta2_comparison(runs: Sequence[_RunContext], path: Path) -> Path:
    figure = _new_figure()
    ax = figure.add_subplot()
    for run in runs:
        ax.plot(run.time_s, run.state[:, 7], label=_title(run))
    ax.set(xlabel="t (s)", ylabel="θ2 (rad)", title="θ2 of all runs")
    ax.grid(True, alpha=0.3)
    ax.legend(loc="best")
    return _save(figure, path)


def _animation(runs: Sequence[_RunContext], path: Path, frames: int, fps: int) -> Path:
    """One row per run: the whole path (left) and a close-up centred on the quadrotor (right).

    Rendered by blitting: the axes, ticks and static lines are drawn once, each frame only restores that
    background and draws the moving artists on the Agg canvas, and Pillow writes the GIF. (matplotlib's
    ``FuncAnimation.save`` with ``PillowWriter`` redraws the whole figure twice per frame: 13.7 s for the 60
    frames of two runs here, against about 1 s this way.)
    """
    from PIL import Image

    figure = Figure(figsize=(8.0, 3.4 * len(runs)), dpi=72, layout="constrained")
    canvas = FigureCanvasAgg(figure)
    t_start = min(run.time_s[0] for run in runs)
    t_end = max(run.time_s[-1] for run in runs)
    frame_times = np.linspace(t_start, t_end, frames)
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


def _safe_stem(label: str) -> str:
    return re.sub(r"[^A-Za-z0-9_.-]+", "_", label).strip("_") or "run"


def _report(
    out_dir: Path,
    runs: Sequence[_RunContext],
    metrics: dict[str, RunMetrics],
    table: str,
    ratio: float | None,
    figures: dict[str, list[Path]],
    animation: Path | None,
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
        lines += ["## Animation", "", f"![animation]({animation.name})", ""]
    path = out_dir / "report.md"
    path.write_text("\n".join(lines))
    return path


def analyze(
    bag_dirs,
    out_dir,
    labels: Sequence[str] | None = None,
    *,
    animation: bool = True,
    animation_frames: int = ANIMATION_FRAMES,
    animation_fps: int = ANIMATION_FPS,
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
        Write ``animation.gif``.
    animation_frames, animation_fps : int
        Frames of the animation (evenly spread over the run) and its playback rate.

    Returns
    -------
    dict
        ``out_dir``, ``report``, ``metrics_json``, ``metrics_csv``, ``figures`` (paths), ``animation`` (path
        or None), ``runs`` ({label: {controller, bag, closed_cleanly, metrics}}), ``table_markdown``,
        ``swing_ratio`` (PD-PD / MPC-PD max |θ2| when the runs hold one of each, else None).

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
    if isinstance(animation_frames, bool) or not isinstance(animation_frames, int) or animation_frames < 2:
        raise InputError(f"animation_frames must be an int >= 2, got {animation_frames!r}")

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

    out_dir.mkdir(parents=True)
    figures = {run.label: _figures(run, out_dir, _safe_stem(run.label)) for run in runs}
    comparison = _theta2_comparison(runs, out_dir / "theta2_all_runs.png") if len(runs) > 1 else None
    gif = _animation(runs, out_dir / "animation.gif", animation_frames, animation_fps) if animation else None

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
    report = _report(out_dir, runs, metrics, table, ratio, figures, gif, comparison)
    all_figures = [p for paths in figures.values() for p in paths] + ([comparison] if comparison else [])
    return {
        "out_dir": str(out_dir),
        "report": str(report),
        "metrics_json": str(metrics_json),
        "metrics_csv": str(metrics_csv),
        "figures": [str(p) for p in all_figures],
        "animation": str(gif) if gif else None,
        "runs": summary_runs,
        "table_markdown": table,
        "swing_ratio": ratio,
    }

"""`quadpend demo` (the paper experiment end to end) and `quadpend results` (docs/results.md)."""

from __future__ import annotations

import argparse
import datetime as _dt
import time
from pathlib import Path

from quadpend_control.cli import config_args
from quadpend_control.runner import headless
from quadpend_sim.errors import QuadpendError, check_creatable, make_directory, reports_errors
from quadpend_sim.metrics import ARRIVAL_RADIUS_M, format_metrics_table, swing_ratio
from quadpend_sim.provenance import source_revision
from quadpend_sim.settings import config

VARIANTS = (("mpc", "MPC-PD"), ("pd", "PD-PD"))
#: The columns of docs/results.md: the paper's two controllers and the swing-free loop.
RESULT_VARIANTS = (*VARIANTS, ("swingfree", "swing-free"))

NOISY_KALMAN = ("Noisy sensors, Kalman estimate (`config/noisy_sensors.yaml`: 1 cm, 0.5° attitude and pendulum "
                "angles, 5 cm/s, 0.05 rad/s)")
NOISY_RAW = "Noisy sensors, raw measurement into the MPC (`config/noisy_sensors.yaml --set mpc_node.estimator=perfect`)"
#: rows of the Kalman-vs-raw comparison: (label, RunMetrics field, format)
ESTIMATOR_ROWS = (
    ("max \\|θ2\\| (rad)", "max_abs_theta2_rad", "{:.4f}"),
    ("path RMSE, every tick (m)", "path_rmse_m", "{:.4f}"),
    ("path RMSE, over the motion (m)", "path_rmse_motion_m", "{:.4f}"),
    ("max \\|θ2\\|, last 3 s (rad)", "final_max_abs_theta2_rad", "{:.4f}"),
    (f"arrival within {ARRIVAL_RADIUS_M:g} m of the end point (s)", "arrival_time_s", "{:.2f}"),
    ("final position error (m)", "final_position_error_m", "{:.4f}"),
    ("saturated ticks (share of the run)", "saturated_share", "{:.3f}"),
)

# The scenarios of docs/results.md: (title, overlay files, --set overrides)
SCENARIOS = (
    ("Paper scenario (`config/paper.yaml`: RK4, R = diag(1, 1e2, 1e2))", (), ()),
    ("Paper's literal MPC weights (`config/paper_literal.yaml`: R = diag(1, 1e4, 1e4))",
     ("paper_literal.yaml",), ()),
    ("Paper's explicit Euler integration at 0.01 s (`--set sim_node.plant.integrator=euler`)",
     (), ("sim_node.plant.integrator=euler",)),
    ("True state instead of the Kalman estimate (`--set mpc_node.estimator=perfect`)",
     (), ("mpc_node.estimator=perfect",)),
    ("Kalman filter measuring Eq. 8's outputs only, without their rates (`config/kalman_eq8.yaml`)",
     ("kalman_eq8.yaml",), ()),
    (NOISY_KALMAN, ("noisy_sensors.yaml",), ()),
    (NOISY_RAW, ("noisy_sensors.yaml",), ("mpc_node.estimator=perfect",)),
    ("Paper's literal Eq. 23 mass in PD-PD (`--set pd_position_node.thrust_mass=quadrotor`)",
     (), ("pd_position_node.thrust_mass=quadrotor",)),
    ("DARE terminal weight (`--set mpc_node.terminal_weight=dare`)", (), ("mpc_node.terminal_weight=dare",)),
)


def _software_version() -> str:
    """The commit docs/results.md was generated from (``-modified``: a tree with uncommitted changes, whose numbers
    are not that commit's), or the package version outside a checkout."""
    revision = source_revision()
    if revision is None:
        from quadpend_control import __version__

        return __version__
    return revision.commit + ("-modified" if revision.modified else "")


@reports_errors("demo")
def demo_command(argv: list[str]) -> int:
    """Run both variants through the lockstep graph with recording, analyse, compare with the paper."""
    from quadpend_control.runner.launcher import run_graph

    parser = argparse.ArgumentParser(prog="quadpend demo", description=demo_command.__doc__)
    parser.add_argument("--out", type=Path, default=None,
                        help="results directory (default results/<timestamp>); must not exist")
    config_args(parser)
    args = parser.parse_args(argv)
    stamp = _dt.datetime.now().strftime("%Y%m%d-%H%M%S")
    out = args.out or Path("results") / stamp
    if out.exists():
        raise QuadpendError(f"{out} already exists; choose a new --out directory")
    layers = config.load_config(args.config, args.overrides)
    make_directory(out, exist_ok=False)
    bags = []
    for outer, label in VARIANTS:
        bag = out / f"bag_{outer}"
        print(f"quadpend demo: flying {label} through the lockstep node graph, recording to {bag} ...",
              flush=True)
        started = time.monotonic()
        result = run_graph(outer, layers, record_dir=bag, run_dir=out / f"logs_{outer}",
                           echo=lambda text: print("  " + text, flush=True))
        if result.exit_code != 0:
            raise QuadpendError(f"{label} run failed: {result.message}")
        print(f"  {label} done in {time.monotonic() - started:.1f} s", flush=True)
        bags.append(bag)
    print("quadpend demo: analysing the bags (figures, report, animation) ...", flush=True)
    from quadpend_sim.bag.analysis import analyze

    summary = analyze(bags, out / "report", labels=[label for _, label in VARIANTS])
    table = summary.get("table_markdown") if isinstance(summary, dict) else None
    if table:
        print(table)
    print(f"quadpend demo: results in {out} (report: {out / 'report' / 'report.md'})")
    return 0


def estimator_comparison(sections: list[tuple[str, str, dict]]) -> str:
    """Markdown table of MPC-PD's Kalman run against its raw-measurement run under the noisy sensors."""
    runs = {title: metrics["MPC-PD"] for title, _, metrics in sections if title in (NOISY_KALMAN, NOISY_RAW)}
    kalman, raw = runs[NOISY_KALMAN], runs[NOISY_RAW]
    lines = ["| MPC-PD, config/noisy_sensors.yaml (noise seed 0) | Kalman estimate | raw measurement |",
             "|---|---:|---:|"]
    for label, field, fmt in ESTIMATOR_ROWS:
        cells = ["—" if getattr(m, field) is None else fmt.format(getattr(m, field)) for m in (kalman, raw)]
        lines.append(f"| {label} | {cells[0]} | {cells[1]} |")
    return "\n".join(lines)


def scenario_tables(config_dir: Path) -> list[tuple[str, str, dict]]:
    """Headless metrics of both variants for every scenario: (title, markdown table, raw metrics)."""
    out = []
    for title, overlays, overrides in SCENARIOS:
        layers = config.load_config([config_dir / name for name in overlays], overrides)
        runs = {}
        for outer, label in RESULT_VARIANTS:
            stack = headless.build_stack(layers, outer)
            runs[label] = headless.metrics(headless.run(stack), stack.trajectory)
        table = format_metrics_table(runs, include_paper=True)
        ratio = swing_ratio(runs["PD-PD"], runs["MPC-PD"])
        out.append((title, table + f"\n\nSwing reduction max|θ2| PD-PD / MPC-PD: **{ratio:.2f}×** "
                    "(paper: 0.61 / 0.23 = 2.65×, claimed \"three fold\")\n", runs))
    return out


@reports_errors("results")
def results_command(argv: list[str]) -> int:
    """Write docs/results.md from headless runs (which the graph reproduces exactly, see tests)."""
    parser = argparse.ArgumentParser(prog="quadpend results", description=results_command.__doc__)
    parser.add_argument("--out", type=Path, default=Path("docs/results.md"), metavar="FILE",
                        help="the markdown file to write (default docs/results.md)")
    parser.add_argument("--config-dir", type=Path, default=config.default_config_path().parent)
    args = parser.parse_args(argv)
    if args.out.is_dir():
        raise QuadpendError(f"--out {args.out}: is a directory; name the markdown file to write")
    check_creatable(args.out.parent)  # before the runs, not after
    sections = scenario_tables(args.config_dir)
    lines = [
        "# Results",
        "",
        "Generated by `quadpend results` (software " + _software_version() + ", "
        + _dt.date.today().isoformat() + "); do not edit by hand. Every number is a headless run of the",
        "named configuration; the lockstep node graph reproduces the headless states to 1e-9 at every tick",
        "(`tests/test_graph.py`), and `make demo` prints the same table from the recorded bags.",
        "",
        "T1z is the vertical force of link 1 on m1 (the paper's Fig. 9 sign, ≈ +(m1+m2)g at hover).",
        "",
        "Path error is the distance from the quadrotor to the planned segment of the parabola (start point to",
        "end point), over every tick of the run, so every controller is measured on the same 3201 samples; the",
        "\"over the motion\" rows average from the start of the motion to the arrival (settled within "
        f"{ARRIVAL_RADIUS_M:g} m of",
        "the end point for the rest of the run), so they do not dilute with the hover that follows.",
        "Time-tracking RMSE is the RMS of ‖p(t) − p_d(t)‖ in X–Z against trajectory_node's 12 s trapezoid; the",
        "swing-free loop flies its own time law along the same path (13.6 s), so its time-tracking RMSE is",
        "large by design and its path error and arrival time are the figures that matter.",
        "",
        "MPC-PD holds y through a lateral roll loop (`mpc_node.lateral.*`). Its Kalman filter measures the whole",
        "planar state, the rates too, with the Q of `config/paper.yaml` set large against R, so with exact sensors",
        "the estimate is the measurement and the Kalman run equals the true-state run. That departs from the",
        "paper's Eq. 8, which measures positions and angles only; `config/kalman_eq8.yaml` flies that filter",
        "(its section below): it infers the velocities through the hover model and swings more. The",
        "noisy-sensor overlay puts 0.5° of noise on the attitude too, and flies the controllers made for such",
        "sensors (its comments, and the section below): the inner PD takes its derivative from the rate sensors",
        "(`pd_attitude_node.derivative_source: measured_rate`, low-passed setpoint difference), and the Kalman",
        "filter runs on every measurement, driven by the measured attitude, with Q from the model's residuals",
        "(`mpc_node.kalman.rate`, `model_input`, `input_noise_std`). The swing-free loop commands its vertical",
        "thrust itself, with integral action (`swingfree_node.integral_gains_1_s3`).",
        "",
        "## Noisy sensors: Kalman estimate vs the raw measurement (MPC-PD)",
        "",
        estimator_comparison(sections),
        "",
        "Both runs fly the same noise (seed 0) and the same inner loop; only the state the MPC solves from",
        "differs. The filter's gain is what the noise does after the transient: the swing left at the apex,",
        "the arrival and the hover position. The peak swing is set by the take-off transient of the 12 s",
        "trapezoid and the path RMSE by the trailing during the motion; for both, the MPC fed the simulator's",
        "true state under the same noise sits where these two runs sit, so no estimator can beat the raw",
        "measurement there by a clear margin at these noise levels. Over five noise seeds, with that",
        "true-state bound and the estimate errors, and the choice of Q: `python benchmarks/noisy_estimators.py`",
        "(docs/noisy_estimators.md). `tests/test_swing_free.py::test_kalman_beats_the_raw_noisy_measurement`",
        "asserts the margins on this seeded run.",
        "",
        "The swing-free loop against re-timing alone and the MPC's weight sweep (swing vs path accuracy):",
        "`python benchmarks/swingfree_pareto.py` writes `docs/swingfree_pareto.md` and",
        "`docs/swingfree_pareto.png`; docs/controllers.md discusses them.",
        "",
    ]
    for title, table, _ in sections:
        lines += [f"## {title}", "", table, ""]
    make_directory(args.out.parent)
    try:
        args.out.write_text("\n".join(lines))
    except OSError as error:
        raise QuadpendError(f"--out {args.out}: cannot write it: {error.strerror or error}") from None
    print(f"quadpend results: wrote {args.out}")
    return 0

"""``quadpend sweep`` and ``quadpend tune``: argparse wrappers around the experiment engine.

``quadpend sweep SPEC.yaml --out DIR``, ``quadpend sweep show DIR RUN_ID``, ``quadpend sweep report DIR``,
``quadpend tune SPEC.yaml [--out DIR] [--storage URL]``. Each returns an exit status; a user error prints
one line ``quadpend <cmd>: <what is wrong>`` and returns 1 (quadpend_sim.errors.reports_errors); Ctrl-C
during a sweep returns 130 after keeping every finished run.
"""

from __future__ import annotations

import argparse
from pathlib import Path

from quadpend_control.experiments import spec as specs
from quadpend_control.experiments.backends import BACKENDS
from quadpend_sim.errors import EXIT_INTERRUPTED, QuadpendError, reports_errors


def _execution_args(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--backend", choices=BACKENDS, default="local",
                        help="local process pool (default) or Ray tasks")
    parser.add_argument("--address", default=None, metavar="ADDR",
                        help="Ray cluster to join (HOST:PORT, ray://HOST:PORT or auto); "
                             "default: a local instance")
    parser.add_argument("--workers", type=int, default=None, metavar="N",
                        help="worker processes / CPUs of the local Ray instance (default: one per core)")


def _parser(prog: str, description: str, positional: str, metavar: str) -> argparse.ArgumentParser:
    """The parser of ``quadpend <prog>``, with its first positional argument (a spec or a directory)."""
    parser = argparse.ArgumentParser(prog=f"quadpend {prog}", description=description)
    parser.add_argument(positional, type=Path, metavar=metavar)
    return parser


@reports_errors("sweep")
def _run_sweep(argv: list[str]) -> int:
    from quadpend_control.experiments.sweep import run_plan

    parser = _parser("sweep", (
        "Fly every run of a sweep spec (grid x Monte-Carlo x outer loops) headless and write one Parquet row "
        "per run to DIR/runs; re-running into the same DIR runs only what is missing. "
        "Also: quadpend sweep show DIR RUN_ID, quadpend sweep report DIR."), "spec", "SPEC.yaml")
    parser.add_argument("--out", type=Path, required=True, metavar="DIR", help="results directory")
    parser.add_argument("--max-runs", type=int, default=None, metavar="N",
                        help="refuse a spec that expands to more than N runs (default: the spec's max_runs)")
    parser.add_argument("--flush-every", type=float, default=5.0, metavar="S",
                        help="write finished runs to a new Parquet part at most every S seconds (default 5); "
                             "a kill -9 loses at most this much work, which a resumed sweep runs again")
    _execution_args(parser)
    args = parser.parse_args(argv)
    if not args.flush_every > 0:
        raise QuadpendError(f"--flush-every must be > 0, got {args.flush_every}")
    if args.max_runs is not None and args.max_runs < 1:
        raise QuadpendError(f"--max-runs must be >= 1, got {args.max_runs}")
    spec = specs.load_spec(args.spec, specs.SweepSpec)
    if args.max_runs is not None:
        spec = spec.model_copy(update={"max_runs": args.max_runs})
    plan = specs.expand(spec, args.spec)
    summary = run_plan(plan, args.out, args.backend, args.workers, args.address, args.flush_every)
    flown = summary.ok + summary.failed
    print(f"quadpend sweep: {flown} runs flown ({summary.ok} ok, {summary.failed} failed), "
          f"{summary.skipped} already in {args.out}, {summary.total} in the spec"
          + ("; interrupted, rerun the same command to resume" if summary.interrupted else ""))
    return EXIT_INTERRUPTED if summary.interrupted else 0


@reports_errors("sweep show")
def _show(argv: list[str]) -> int:
    from quadpend_control.experiments.store import read_plan

    parser = _parser("sweep show", "Print the quadpend headless command that replays one run of a sweep "
                     "bit for bit.", "directory", "DIR")
    parser.add_argument("run_id", metavar="RUN_ID")
    args = parser.parse_args(argv)
    plan = read_plan(args.directory)
    matches = [run_id for run_id in plan["runs"] if run_id.startswith(args.run_id)]
    if len(matches) != 1:
        what = "no run" if not matches else f"{len(matches)} runs"
        raise QuadpendError(f"{what} in {args.directory} with id {args.run_id!r}")
    run = plan["runs"][matches[0]]
    # each run's own overlays: a directory may hold the runs of several specs
    print(specs.replay_command(run["outer"], run.get("overlays", plan["overlays"]), run["overrides"]))
    return 0


@reports_errors("sweep report")
def _report(argv: list[str]) -> int:
    from quadpend_control.experiments.report import write_report

    parser = _parser("sweep report", (
        "Write DIR/report.md with figures in DIR/figures: distributions per outer loop and factor level, "
        "success rates, the swing-vs-tracking Pareto front, rank-correlation sensitivity."),
        "directory", "DIR")
    args = parser.parse_args(argv)
    print(f"quadpend sweep report: {write_report(args.directory)}")
    return 0


def sweep_command(argv: list[str]) -> int:
    """quadpend sweep SPEC --out DIR | sweep show DIR RUN_ID | sweep report DIR."""
    if argv and argv[0] == "show":
        return _show(argv[1:])
    if argv and argv[0] == "report":
        return _report(argv[1:])
    return _run_sweep(argv)


@reports_errors("tune")
def tune_command(argv: list[str]) -> int:
    """quadpend tune SPEC: Optuna multi-objective search; writes the best configuration as an overlay."""
    from quadpend_control.experiments.tune import HEARTBEAT_GRACE_S, run_study

    parser = _parser("tune", (
        "Search the spec's parameter ranges for the Pareto set of (max |theta2|, path RMSE) with Optuna; "
        "write DIR/pareto.csv and DIR/best.yaml, an overlay quadpend run --config accepts."),
        "spec", "SPEC.yaml")
    parser.add_argument("--out", type=Path, default=None, metavar="DIR",
                        help="output directory (default: tune-<spec name>)")
    parser.add_argument("--storage", default=None, metavar="URL",
                        help="Optuna RDB URL shared by several machines (default: sqlite:///DIR/study.db)")
    parser.add_argument("--trials", type=int, default=None, metavar="N",
                        help="trials to add (default: the spec's)")
    _execution_args(parser)
    args = parser.parse_args(argv)
    spec = specs.load_spec(args.spec, specs.TuneSpec)
    out = args.out or Path(f"tune-{spec.name}")
    result = run_study(spec, args.spec, out, args.storage, args.trials, args.backend, args.workers,
                       args.address)
    if result.stale_failed:
        print(f"quadpend tune: failed trial(s) {', '.join(map(str, result.stale_failed))}, left RUNNING by an "
              f"invocation that stopped without telling them (no heartbeat for {HEARTBEAT_GRACE_S} s)")
    stopped = "interrupted; " if result.interrupted else ""
    print(f"quadpend tune: {stopped}{result.trials} trials in the study, {len(result.pareto)} on the Pareto front; "
          f"best: {result.best_values}; overlay: {result.overlay_path}"
          + ("; rerun the same command to add trials" if result.interrupted else ""))
    return EXIT_INTERRUPTED if result.interrupted else 0

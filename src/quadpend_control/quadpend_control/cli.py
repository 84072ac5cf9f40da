"""The ``quadpend`` command: the user-facing entry point of the workspace.

Each subcommand is a function ``name_command(argv) -> int`` that parses its own options with argparse
(tests call the functions directly); :data:`COMMANDS` registers it as a sub-parser of ``quadpend`` by the
dotted path of that function, so a command's module (numpy, rclpy, the controllers) is imported only when
that command runs. Errors caused by the user print one line ``quadpend <cmd>: <what is wrong>`` and exit 1.
"""

from __future__ import annotations

import argparse
import importlib
import os
import signal
import sys
from collections.abc import Callable
from pathlib import Path

# name -> ("module:function" of its name_command(argv) -> int, one-line help)
COMMANDS: dict[str, tuple[str, str]] = {
    "run": ("quadpend_control.cli:run_command",
            "start the node graph (quadpend run --outer mpc|pd|swingfree|PLUGIN [--record DIR])"),
    "headless": ("quadpend_control.cli:headless_command",
                 "one run in-process, no ROS (fast; the graph's oracle)"),
    "demo": ("quadpend_control.demo:demo_command",
             "the paper experiment: both variants recorded, analysed, compared"),
    "results": ("quadpend_control.demo:results_command", "regenerate docs/results.md from headless runs"),
    "bench": ("quadpend_control.cli:bench_command",
              "benchmarks (MPC solve, headless and graph speed, real-time jitter)"),
    "analyze": ("quadpend_sim.bag.cli:analyze_command", "metrics, figures and report from bags"),
    "replay": ("quadpend_sim.bag.cli:replay_command", "republish a recorded bag with its timing"),
    "record": ("quadpend_sim.bag.cli:record_command", "record topics of a running graph to a bag"),
    "bag": ("quadpend_control.cli:bag_command",
            "bag check DIR: what a bag holds and whether it was closed cleanly"),
    "sweep": ("quadpend_control.experiments.cli:sweep_command",
              "parameter sweeps / Monte-Carlo: sweep SPEC --out DIR, sweep show DIR RUN_ID, sweep report DIR"),
    "tune": ("quadpend_control.experiments.cli:tune_command",
             "Optuna multi-objective tuning; writes the best configuration as an overlay"),
    "config": ("quadpend_control.config_cli:config_command",
               "config show [--config F] [--set K=V]: the resolved configuration; config schema: JSON Schema"),
}


def config_args(parser: argparse.ArgumentParser) -> None:
    """``--config FILE`` (repeatable overlays) and ``--set KEY=VALUE`` (repeatable overrides)."""
    parser.add_argument("--config", action="append", default=[], type=Path, metavar="FILE",
                        help="overlay YAML on top of config/paper.yaml (repeatable; e.g. config/paper_literal.yaml)")
    parser.add_argument("--set", action="append", default=[], metavar="KEY=VALUE", dest="overrides",
                        help="override one parameter: node.key=value, or key=value for a shared key")


def _layers(args, outer: str | None = None):
    """Config files, the outer loop's own defaults (a plug-in's section), then the ``--set`` overrides."""
    from quadpend_sim.settings import config

    if outer is None:
        return config.load_config(args.config, args.overrides)
    from quadpend_control.controllers import registry

    return config.load_config(args.config, args.overrides, extra_sections=registry.default_sections([outer]))


def run_command(argv: list[str]) -> int:
    """quadpend run: the node graph, one process per node (or every node in one process: --composed; the plant and
    the inner loop in one: --composed control)."""
    from quadpend_control.runner.graph import COMPOSITIONS, outer_loops
    from quadpend_control.runner.launcher import run_graph
    from quadpend_sim.errors import QuadpendError, report_error

    parser = argparse.ArgumentParser(prog="quadpend run", description=(
        "Start sim_node, trajectory_node, the outer loop (--outer: mpc_node, pd_position_node, the swing-free "
        "loop or a plug-in) and pd_attitude_node, as separate processes or composed, supervise them, and stop "
        "them all when the run ends or on Ctrl-C."))
    parser.add_argument("--composed", nargs="?", const="all", default="", choices=COMPOSITIONS,
                        help="every node of the run in one process (all, the default: same nodes, same parameters, "
                        "the same run bit for bit; in realtime the plant and the inner loop share an executor "
                        "thread of their own), or only the plant and the inner loop (control), the other nodes "
                        "in their own processes")
    parser.add_argument("--outer", default="mpc",
                        help=f"registered outer loop: {', '.join(outer_loops())} (default mpc)")
    parser.add_argument("--mode", choices=["lockstep", "realtime"], default=None,
                        help="clock mode (default: clock_mode of the config, lockstep)")
    parser.add_argument("--record", type=Path, default=None, metavar="DIR",
                        help="record every topic to a new rosbag2/MCAP bag directory DIR")
    parser.add_argument("--logs", type=Path, default=None, metavar="DIR", help="keep node logs in DIR")
    parser.add_argument("--timeout", type=float, default=None, metavar="S", help="stop the run after S wall seconds")
    parser.add_argument("--wait-subscriber", action="append", default=[], metavar="TOPIC",
                        help="lockstep: start only once one more subscriber (e.g. a visualiser) is on TOPIC")
    parser.add_argument("--foxglove", action="store_true",
                        help="add the live view: a Foxglove WebSocket server (no authentication: see --host)")
    parser.add_argument("--port", type=int, default=None,
                        help="--foxglove: TCP port (default foxglove_bridge_node.port of the config, 8765; 0 = any "
                        "free)")
    parser.add_argument("--host", default=None,
                        help="--foxglove: address to bind (default foxglove_bridge_node.host of the config, "
                        "127.0.0.1; others expose the run to the network)")
    config_args(parser)
    args = parser.parse_args(argv)
    try:
        from quadpend_control.runner.launcher import ViewerOptions

        viewer = ViewerOptions(args.host, args.port) if args.foxglove else None
        result = run_graph(args.outer, _layers(args, args.outer), args.mode, args.record, args.logs, args.timeout,
                           extra_subscribers=tuple(args.wait_subscriber), viewer=viewer, composed=args.composed)
    except QuadpendError as error:
        return report_error("run", error)
    stream = sys.stdout if result.exit_code == 0 else sys.stderr
    # no bag to name when the run was stopped before the recorder opened it
    bag = f"; bag: {result.bag_dir}" if result.bag_dir and Path(result.bag_dir).exists() else ""
    print(f"quadpend run: {result.message}{bag}", file=stream)
    return result.exit_code


def headless_command(argv: list[str]) -> int:
    """quadpend headless: one run in-process, metrics to stdout (exit 3 when the run diverged)."""
    from quadpend_control.runner.graph import outer_loops

    parser = argparse.ArgumentParser(prog="quadpend headless", description=(
        "Fly one run with the graph's algorithms in this process (no ROS) and print its metrics."))
    parser.add_argument("--outer", default="mpc",
                        help=f"registered outer loop: {', '.join(outer_loops())} (default mpc)")
    parser.add_argument("--json", action="store_true", help="print the metrics as JSON")
    config_args(parser)
    args = parser.parse_args(argv)
    import json

    from quadpend_control.runner import headless
    from quadpend_sim.errors import EXIT_DIVERGED, QuadpendError, report_error

    try:
        layers = _layers(args, args.outer)
        stack = headless.build_stack(layers, args.outer)
        log = headless.run(stack)
        metrics = headless.metrics(log, stack.trajectory)
    except QuadpendError as error:
        return report_error("headless", error)
    data = {"outer": args.outer, "wall_time_s": log.wall_time_s, "mpc_failures": log.mpc_failures,
            "estimator_resets": log.estimator_resets, "diverged": log.diverged, **metrics.to_dict()}
    if args.json:
        print(json.dumps(data, indent=2))
    else:
        for key, value in data.items():
            print(f"{key:32s} {value}")
    if log.diverged:
        print(f"quadpend headless: {log.diverged}", file=sys.stderr)
        return EXIT_DIVERGED
    return 0


def bag_command(argv: list[str]) -> int:
    """quadpend bag SUBCOMMAND: bag tools (today: check)."""
    parser = argparse.ArgumentParser(prog="quadpend bag", description=bag_command.__doc__)
    tools = parser.add_subparsers(dest="tool", metavar="SUBCOMMAND", required=True)
    tools.add_parser("check", add_help=False, help="what a bag holds and whether it was closed cleanly")
    args, rest = parser.parse_known_args(argv)
    from quadpend_sim.bag import cli as bag_cli

    return {"check": bag_cli.bag_check_command}[args.tool](rest)


def bench_command(argv: list[str]) -> int:
    """quadpend bench: runs benchmarks/bench.py of the source tree (benchmarks are not installed)."""
    import os
    import runpy

    root = Path(os.environ.get("QUADPEND_ROOT", Path.cwd()))
    script = root / "benchmarks" / "bench.py"
    if not script.is_file():
        print(f"quadpend bench: {script} not found; run from the repository (or set QUADPEND_ROOT)",
              file=sys.stderr)
        return 1
    return runpy.run_path(str(script))["bench_command"](argv)


def build_parser() -> argparse.ArgumentParser:
    """``quadpend`` with one sub-parser per registered command; each command parses its own options."""
    parser = argparse.ArgumentParser(prog="quadpend", description=(
        "quadpend: a quadrotor carrying a double pendulum, flown by MPC-PD or PD-PD through a ROS 2 node "
        "graph. `quadpend COMMAND --help` shows a command's options."))
    commands = parser.add_subparsers(dest="command", metavar="COMMAND", required=True, title="commands")
    for name, (_, text) in COMMANDS.items():
        # add_help=False: `quadpend run --help` reaches run_command, whose parser knows the options
        commands.add_parser(name, help=text, description=text, add_help=False)
    return parser


def load_command(name: str) -> Callable[[list[str]], int]:
    """The ``name_command`` function registered as ``name`` (its module is imported now, not before)."""
    module, function = COMMANDS[name][0].split(":")
    return getattr(importlib.import_module(module), function)


def main(argv: list[str] | None = None) -> int:
    from quadpend_sim.runtime import one_blas_thread_from_the_start

    one_blas_thread_from_the_start()  # before any command imports numpy
    argv = list(sys.argv[1:] if argv is None else argv)
    args, rest = build_parser().parse_known_args(argv)
    try:
        code = load_command(args.command)(rest)
        sys.stdout.flush()  # here, so that a closed pipe is met inside the try
    except BrokenPipeError:
        # the reader went away (`quadpend bag check DIR | head`): end quietly like a Unix tool; stdout goes
        # to /dev/null so that the interpreter's final flush does not report the pipe again
        os.dup2(os.open(os.devnull, os.O_WRONLY), sys.stdout.fileno())
        return 128 + signal.SIGPIPE
    except KeyboardInterrupt:  # Ctrl-C of a command without its own handling (headless, analyze, bench)
        print(f"quadpend {args.command}: interrupted", file=sys.stderr)
        return 128 + signal.SIGINT
    return code


if __name__ == "__main__":
    sys.exit(main())

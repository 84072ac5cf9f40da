"""The ``quadpend`` command: the user-facing entry point of the workspace.

Each subcommand is a function ``name_command(argv) -> int`` (argparse only wraps it; tests call the
functions). Errors caused by the user print one line ``quadpend <cmd>: <what is wrong>`` and exit 1.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

from quadpend_sim.settings import config
from quadpend_sim.errors import QuadpendError

from quadpend_control.runner import headless
from quadpend_control.runner.graph import outer_loops


def _config_args(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--config", action="append", default=[], type=Path, metavar="FILE",
                        help="overlay YAML on top of config/paper.yaml (repeatable; e.g. config/paper_literal.yaml)")
    parser.add_argument("--set", action="append", default=[], metavar="KEY=VALUE", dest="overrides",
                        help="override one parameter: node.key=value, or key=value for a shared key")


def _layers(args) -> config.Layers:
    return config.load_config(args.config, args.overrides)


def run_command(argv: list[str]) -> int:
    """quadpend run: the node graph, one process per node (or every node in one process: --composed)."""
    from quadpend_control.runner.launcher import run_graph

    parser = argparse.ArgumentParser(prog="quadpend run", description=(
        "Start sim_node, trajectory_node, the outer loop (mpc_node or pd_position_node) and pd_attitude_node "
        "as separate processes, supervise them, and stop them all when the run ends or on Ctrl-C."))
    parser.add_argument("--composed", action="store_true",
                        help="every node of the run in one process on one executor (same nodes, same parameters)")
    parser.add_argument("--outer", choices=list(outer_loops()), default="mpc", help="outer loop node (default mpc)")
    parser.add_argument("--mode", choices=["lockstep", "realtime"], default=None,
                        help="clock mode (default: clock_mode of the config, lockstep)")
    parser.add_argument("--record", type=Path, default=None, metavar="DIR",
                        help="record every topic to a new rosbag2/MCAP bag directory DIR")
    parser.add_argument("--logs", type=Path, default=None, metavar="DIR", help="keep node logs in DIR")
    parser.add_argument("--timeout", type=float, default=None, metavar="S", help="stop the run after S wall seconds")
    parser.add_argument("--wait-subscriber", action="append", default=[], metavar="TOPIC",
                        help="lockstep: start only once one more subscriber (e.g. a visualiser) is on TOPIC")
    _config_args(parser)
    args = parser.parse_args(argv)
    try:
        result = run_graph(args.outer, _layers(args), args.mode, args.record, args.logs, args.timeout,
                           extra_subscribers=tuple(args.wait_subscriber), composed=args.composed)
    except QuadpendError as error:
        print(f"quadpend run: {error}", file=sys.stderr)
        return 1
    stream = sys.stdout if result.exit_code == 0 else sys.stderr
    print(f"quadpend run: {result.message}" + (f"; bag: {result.bag_dir}" if result.bag_dir else ""), file=stream)
    return result.exit_code


def headless_command(argv: list[str]) -> int:
    """quadpend headless: one run in-process, metrics to stdout."""
    parser = argparse.ArgumentParser(prog="quadpend headless", description=(
        "Fly one run with the graph's algorithms in this process (no ROS) and print its metrics."))
    parser.add_argument("--outer", choices=list(outer_loops()), default="mpc")
    parser.add_argument("--json", action="store_true", help="print the metrics as JSON")
    _config_args(parser)
    args = parser.parse_args(argv)
    try:
        layers = _layers(args)
        stack = headless.build_stack(layers, args.outer)
        log = headless.run(stack)
        metrics = headless.metrics(log, stack.trajectory)
    except QuadpendError as error:
        print(f"quadpend headless: {error}", file=sys.stderr)
        return 1
    data = {"outer": args.outer, "wall_time_s": log.wall_time_s, "mpc_failures": log.mpc_failures,
            **metrics.to_dict()}
    if args.json:
        print(json.dumps(data, indent=2))
    else:
        for key, value in data.items():
            print(f"{key:32s} {value}")
    return 0


def _bag_cli():
    from quadpend_sim.bag import cli as bag_cli

    return bag_cli


def bag_command(argv: list[str]) -> int:
    if not argv or argv[0] != "check":
        print("quadpend bag: usage: quadpend bag check DIR", file=sys.stderr)
        return 1
    return _bag_cli().bag_check_command(argv[1:])


def _bench_command(argv: list[str]) -> int:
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


def main(argv: list[str] | None = None) -> int:
    from quadpend_control import demo

    argv = list(sys.argv[1:] if argv is None else argv)
    commands = {
        "run": (run_command, "start the node graph (quadpend run --outer mpc|pd [--record DIR])"),
        "headless": (headless_command, "one run in-process, no ROS (fast; the graph's oracle)"),
        "demo": (demo.demo_command, "the paper experiment: both variants recorded, analysed, compared"),
        "results": (demo.results_command, "regenerate docs/results.md from headless runs"),
        "bench": (_bench_command,
                  "benchmarks (MPC solve, headless and graph speed, real-time jitter)"),
        "analyze": (lambda a: _bag_cli().analyze_command(a), "metrics, figures and report from bags"),
        "replay": (lambda a: _bag_cli().replay_command(a), "republish a recorded bag with its timing"),
        "record": (lambda a: _bag_cli().record_command(a), "record topics of a running graph to a bag"),
        "bag": (bag_command, "bag check DIR: what a bag holds and whether it was closed cleanly"),
    }
    if not argv or argv[0] in ("-h", "--help", "help"):
        print("usage: quadpend COMMAND [options]\n\ncommands:")
        for name, (_, text) in commands.items():
            print(f"  {name:10s} {text}")
        return 0 if argv else 1
    name, rest = argv[0], argv[1:]
    if name not in commands:
        print(f"quadpend: unknown command {name!r} (try: {', '.join(commands)})", file=sys.stderr)
        return 1
    return commands[name][0](rest)


if __name__ == "__main__":
    sys.exit(main())

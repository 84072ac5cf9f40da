"""Command logic of ``quadpend bag check``, ``quadpend analyze``, ``quadpend replay`` and ``quadpend record``.

Each ``*_command(argv) -> int`` parses its arguments with argparse and returns the exit status: 0 on
success, 1 with one line ``quadpend <command>: <problem>`` on stderr for anything the user can fix.
"""

from __future__ import annotations

import argparse
import re
import sys
from pathlib import Path

from quadpend_sim.errors import EXIT_INTERRUPTED, QuadpendError, report_error
from quadpend_sim.settings import config


def bag_check_command(argv: list[str]) -> int:
    """quadpend bag check DIR: topics, counts, time range, and whether the bag was closed cleanly."""
    from quadpend_sim.bag.reader import check_bag

    parser = argparse.ArgumentParser(prog="quadpend bag check", description=bag_check_command.__doc__)
    parser.add_argument("bag", type=Path, help="bag directory (holds metadata.yaml and the .mcap)")
    parser.add_argument(
        "--require",
        nargs="*",
        default=["state"],
        metavar="TOPIC",
        help="topics (relative to the run's namespace) that must hold messages (default: state)",
    )
    parser.add_argument("--strict", action="store_true",
                        help="exit 1 if the bag was not closed cleanly or missed the first ticks of a stream topic")
    args = parser.parse_args(argv)
    try:
        report = check_bag(args.bag, required_topics=tuple(args.require))
    except QuadpendError as error:
        return report_error("bag check", error)
    print(report.format())
    if args.strict and not report.closed_cleanly:
        print(f"quadpend bag check: {args.bag} was not closed cleanly", file=sys.stderr)
        return 1
    if args.strict and report.late_streams:
        print(f"quadpend bag check: {args.bag}: {report.late_streams_text()}", file=sys.stderr)
        return 1
    return 0


def analyze_command(argv: list[str]) -> int:
    """quadpend analyze BAG... --out DIR: metrics, figures, report.md, metrics.json/.csv and an animation."""
    from quadpend_sim.bag.analysis import analyze

    parser = argparse.ArgumentParser(prog="quadpend analyze", description=analyze_command.__doc__)
    parser.add_argument("bags", nargs="+", type=Path, metavar="BAG", help="bag directories, one run each")
    parser.add_argument(
        "--out", type=Path, required=True, metavar="DIR", help="new output directory (must not exist)"
    )
    parser.add_argument(
        "--labels", nargs="+", default=None, metavar="NAME", help="run names (default: bag names)"
    )
    parser.add_argument("--no-animation", action="store_true", help="skip animation.gif")
    args = parser.parse_args(argv)
    try:
        summary = analyze(args.bags, args.out, labels=args.labels, animation=not args.no_animation)
    except QuadpendError as error:
        return report_error("analyze", error)
    print(summary["table_markdown"])
    print(
        f"quadpend analyze: report {summary['report']} ({len(summary['figures'])} figures"
        + (f", animation {summary['animation']}" if summary["animation"] else "")
        + ")"
    )
    return 0


def replay_command(argv: list[str]) -> int:
    """quadpend replay BAG: republish a bag with its recorded timing (and /clock), like ros2 bag play."""
    from quadpend_sim.bag.replay import replay

    parser = argparse.ArgumentParser(prog="quadpend replay", description=replay_command.__doc__)
    parser.add_argument("bag", type=Path, metavar="BAG")
    parser.add_argument("--rate", type=float, default=1.0, help="speed factor (default 1)")
    parser.add_argument(
        "--topics", nargs="+", default=None, metavar="TOPIC", help="topics to replay (default all; 'all' too)"
    )
    parser.add_argument("--start", type=float, default=0.0, metavar="S", help="skip the first S seconds")
    parser.add_argument("--loop", action="store_true", help="start over at the end, until Ctrl-C (then exit 0)")
    parser.add_argument("--no-clock", action="store_true", help="do not publish /clock")
    parser.add_argument(
        "--wait-for-subscribers",
        type=int,
        default=0,
        metavar="N",
        help="wait until every topic but /clock and the latched ones has N subscribers before starting (at most "
        "10 s)",
    )
    parser.add_argument("--foxglove", action="store_true",
                        help="serve the live view of the replay (Foxglove WebSocket, no authentication: see --host)")
    parser.add_argument("--port", type=int, default=None, help="--foxglove: TCP port (default 8765, 0 = any free)")
    parser.add_argument("--host", default=None,
                        help="--foxglove: address to bind (default 127.0.0.1; others expose the run to the network)")
    args = parser.parse_args(argv)
    if not args.foxglove and (args.port is not None or args.host is not None):
        option = "--port" if args.port is not None else "--host"
        return report_error("replay", QuadpendError(f"{option} needs --foxglove"))
    args.port = 8765 if args.port is None else args.port
    args.host = "127.0.0.1" if args.host is None else args.host
    try:
        counts = replay(
            args.bag,
            rate=args.rate,
            topics=args.topics,
            start_s=args.start,
            loop=args.loop,
            publish_clock=not args.no_clock,
            wait_for_subscribers=args.wait_for_subscribers,
            viewer=(args.host, args.port) if args.foxglove else None,
            on_viewer_ready=lambda url: print(f"quadpend replay: live view on {url} (layout "
                                              "config/foxglove/quadpend.json; no authentication)", flush=True),
        )
    except QuadpendError as error:
        return report_error("replay", error)
    except KeyboardInterrupt:
        print("quadpend replay: interrupted", file=sys.stderr)
        return EXIT_INTERRUPTED
    print(
        f"quadpend replay: published {sum(counts.values())} messages ("
        + ", ".join(f"{topic} {count}" for topic, count in counts.items())
        + ")"
    )
    return 0


#: a namespace as rcl reads one: tokens of letters, digits and '_', none starting with a digit, joined by '/'
_NAMESPACE = re.compile(r"/?([A-Za-z_][A-Za-z0-9_]*)(/[A-Za-z_][A-Za-z0-9_]*)*/?")


def record_command(argv: list[str]) -> int:
    """quadpend record --out DIR: record a running graph until Ctrl-C (recorder_node in this process)."""
    from quadpend_sim.nodes.recorder_node import main as recorder_main

    parser = argparse.ArgumentParser(prog="quadpend record", description=record_command.__doc__)
    parser.add_argument(
        "--out", type=Path, required=True, metavar="DIR", help="new bag directory (must not exist)"
    )
    parser.add_argument(
        "--topics",
        nargs="+",
        default=["all"],
        metavar="TOPIC",
        help="topics relative to the namespace, or 'all' (default)",
    )
    parser.add_argument(
        "--run-info",
        type=Path,
        default=None,
        metavar="FILE",
        help="file with the run's resolved configuration to store in the bag",
    )
    parser.add_argument("--namespace", default=None, metavar="NS", help="namespace of the run's topics")
    parser.add_argument("--use-sim-time", action="store_true", help="timestamps from /clock (lockstep runs)")
    args = parser.parse_args(argv)
    if args.namespace is not None and args.namespace.strip("/") and not _NAMESPACE.fullmatch(args.namespace):
        return report_error("record", QuadpendError(
            f"--namespace {args.namespace!r}: a ROS namespace is names of letters, digits and '_' (not starting "
            "with a digit) joined by '/'"))
    if str(args.out) in ("", "."):
        return report_error("record", QuadpendError(f"--out {str(args.out)!r}: name a new bag directory"))
    if args.out.exists():
        return report_error(
            "record",
            QuadpendError(f"{args.out} already exists; refusing to overwrite (choose a new bag directory)"),
        )
    for topic in args.topics:
        if any(c in topic for c in ",[]'\"") or not topic:
            return report_error("record", QuadpendError(f"--topics: invalid topic name {topic!r}"))
    ros_args = [
        "quadpend_record",
        "--ros-args",
        "-p",
        config.string_argument("output_dir", args.out),
        "-p",
        f"topics:=[{', '.join(args.topics)}]",
    ]
    if args.run_info is not None:
        ros_args += ["-p", config.string_argument("run_info_path", args.run_info)]
    if args.namespace:
        ros_args += ["-r", f"__ns:=/{args.namespace.strip('/')}"]
    if args.use_sim_time:
        ros_args += ["-p", "use_sim_time:=true"]
    return recorder_main(ros_args)

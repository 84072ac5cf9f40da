"""`quadpend bench`: speed of the MPC solve, the headless runner and the lockstep graph (no assertions).

Reports medians and p99 over repeated runs, and ratios measured in the same run. ``--json FILE`` writes the
raw numbers; ``--compare OLD.json`` prints new/old ratios.
"""

from __future__ import annotations

import argparse
import json
import platform
import sys
import time
from pathlib import Path

import numpy as np
from quadpend_sim import config

from quadpend_control import headless


def _stats(samples) -> dict:
    values = np.asarray(samples, dtype=float)
    return {"median": float(np.median(values)), "p99": float(np.percentile(values, 99)),
            "min": float(values.min()), "max": float(values.max()), "n": int(values.size)}


def bench_headless(repeats: int) -> dict:
    out = {}
    for name, outer, overrides in (("headless_mpc_rk4_s", "mpc", ()),
                                   ("headless_mpc_euler_s", "mpc", ("sim_node.plant.integrator=euler",)),
                                   ("headless_pd_rk4_s", "pd", ())):
        layers = config.load_config((), overrides)
        times = []
        for _ in range(repeats):
            log = headless.run(headless.build_stack(layers, outer))
            times.append(log.wall_time_s)
        out[name] = _stats(times)
    return out


def bench_mpc_solves(repeats: int) -> dict:
    """QP solve times of the paper run's MPC (warm start, as flown) and the same QPs solved cold."""
    layers = config.load_config()
    warm: list[float] = []
    for _ in range(repeats):
        log = headless.run(headless.build_stack(layers, "mpc"))
        warm.extend(log.mpc_solve_time_s[np.isfinite(log.mpc_solve_time_s)].tolist())
    cold_layers = config.apply_overrides(layers, ["mpc_node.osqp.warm_starting=false"])
    cold: list[float] = []
    for _ in range(repeats):
        log = headless.run(headless.build_stack(cold_layers, "mpc"))
        cold.extend(log.mpc_solve_time_s[np.isfinite(log.mpc_solve_time_s)].tolist())
    return {"mpc_solve_warm_s": _stats(warm), "mpc_solve_cold_s": _stats(cold)}


def bench_graph(repeats: int) -> dict:
    from quadpend_control.launcher import run_graph

    layers = config.load_config()
    times = []
    for _ in range(repeats):
        started = time.perf_counter()
        result = run_graph("mpc", layers, echo=lambda text: None)
        if result.exit_code != 0:
            raise RuntimeError(result.message)
        times.append(time.perf_counter() - started)
    return {"graph_lockstep_mpc_wall_s (incl. process start)": _stats(times)}


def bench_command(argv: list[str]) -> int:
    parser = argparse.ArgumentParser(prog="quadpend bench", description=__doc__)
    parser.add_argument("--repeats", type=int, default=5)
    parser.add_argument("--no-graph", action="store_true", help="skip the node-graph benchmark")
    parser.add_argument("--json", type=Path, default=None, metavar="FILE", help="write the raw numbers")
    parser.add_argument("--compare", type=Path, default=None, metavar="OLD", help="print ratios new / OLD")
    args = parser.parse_args(argv)
    if args.repeats < 1:
        print(f"quadpend bench: --repeats must be >= 1, got {args.repeats}", file=sys.stderr)
        return 1
    results = {"machine": {"python": platform.python_version(), "processor": platform.processor(),
                           "date": time.strftime("%Y-%m-%d")}}
    results.update(bench_mpc_solves(args.repeats))
    results.update(bench_headless(args.repeats))
    if not args.no_graph:
        results.update(bench_graph(min(args.repeats, 3)))
    for name, value in results.items():
        if name == "machine":
            continue
        print(f"{name:52s} median {value['median'] * 1e3:9.3f} ms  p99 {value['p99'] * 1e3:9.3f} ms  "
              f"min-max {value['min'] * 1e3:.3f}-{value['max'] * 1e3:.3f} ms  (n={value['n']})")
    rk4, euler = results["headless_mpc_rk4_s"]["median"], results["headless_mpc_euler_s"]["median"]
    print(f"headless MPC-PD 32 s run: {32.0 / rk4:.0f}x real time (RK4), {32.0 / euler:.0f}x (Euler plant)")
    if args.json is not None:
        args.json.write_text(json.dumps(results, indent=2))
    if args.compare is not None:
        try:
            old = json.loads(args.compare.read_text())
        except (OSError, ValueError) as error:
            print(f"quadpend bench: cannot read {args.compare}: {error}", file=sys.stderr)
            return 1
        for name, value in results.items():
            if name in old and name != "machine":
                print(f"{name:52s} new/old median {value['median'] / old[name]['median']:.3f}")
    return 0

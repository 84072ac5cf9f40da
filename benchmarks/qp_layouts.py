"""The MPC's two QP layouts (``osqp.formulation``) and its closed form (``osqp.try_unconstrained_first``) against
the exact optimum: how close each flies and what a solve costs (docs/control.md, "Why condensed"). Run:
``python benchmarks/qp_layouts.py [--out FILE]`` (writes docs/qp_layouts.md).

- **Accuracy**: for each case, headless 32 s runs with OSQP on every solve, in the sparse and the condensed layout
  to eps 1e-5 and 1e-8, and with the default (the closed form where no bound is active, OSQP condensed to 1e-8
  elsewhere), against the same case solved by OSQP in the sparse layout to eps 1e-10 (``max_iter`` 200 000) on
  every solve, the closed loop of the exact optimum: the largest difference of any state at any tick, max |θ2|,
  the mean solve time in the run, and for the default the share of its solves in closed form.
  Cases: the paper run, the nine weight pairs of docs/swingfree_pareto.md, ``terminal_weight: dare``, the paper's
  literal R, and the swing-free loop with and without wind.
- **Horizon**: the set-up time of a :class:`LinearMPC` and its warm solve time on a closed loop of 40 solves (a
  step of 8 m forward and 6 m up, the linear model as plant), for N = 10 to 200, both layouts to eps 1e-8 with OSQP
  on every solve, and the default (``auto`` with the closed form first).
- **Warm start**: the 320 QPs of the paper run replayed from a fresh MPC with and without OSQP's warm start (OSQP
  on every solve).

Times depend on the machine and its load; the file records the load average before and after.
"""

from __future__ import annotations

import argparse
import os
import sys
import time
from pathlib import Path

import numpy as np

from quadpend_control.runner import headless
from quadpend_sim.settings import config

WEIGHT_PAIRS = [(w, r) for w in (100.0, 300.0, 1000.0) for r in (30.0, 100.0, 300.0)]
#: (formulation, eps, closed form first) of each accuracy arm; the last is the default of config/paper.yaml
ARMS = (("sparse", 1e-5, False), ("condensed", 1e-5, False), ("sparse", 1e-8, False), ("condensed", 1e-8, False),
        ("auto", 1e-8, True))
EXACT = ("sparse", 1e-10, False)
HORIZONS = (10, 30, 50, 60, 100, 200)


def cases():
    """(name, outer, overlays, overrides) of every accuracy case."""
    yield "paper MPC-PD", "mpc", [], []
    for w, r in WEIGHT_PAIRS:
        yield (f"MPC-PD, θ weights {w:g}, pitch cost {r:g}", "mpc", [],
               [f"mpc_node.state_weights=[50,50,{w},{w},1,1,10,10]", f"mpc_node.input_weights=[1,{r},{r}]"])
    yield "MPC-PD, terminal_weight dare", "mpc", [], ["mpc_node.terminal_weight=dare"]
    yield "MPC-PD, literal R", "mpc", [config.default_config_path().parent / "paper_literal.yaml"], []
    yield "swing-free", "swingfree", [], []
    yield "swing-free, wind", "swingfree", [], ["sim_node.wind.enabled=true"]


def solver_overrides(node: str, formulation: str, eps: float, closed_form_first: bool) -> list[str]:
    return [f"{node}.osqp.formulation={formulation}", f"{node}.osqp.eps_abs={eps:g}", f"{node}.osqp.eps_rel={eps:g}",
            f"{node}.osqp.max_iter=200000", f"{node}.osqp.try_unconstrained_first={str(closed_form_first).lower()}"]


def arm_name(formulation: str, eps: float, closed_form_first: bool) -> str:
    return f"closed form first, else {formulation} {eps:g}" if closed_form_first else f"{formulation} {eps:g}"


def run_recording_solves(stack) -> tuple[headless.RunLog, list[tuple[np.ndarray, np.ndarray, object]]]:
    """A headless run of ``stack`` and every solve of its MPC: (x0, reference, MPCResult)."""
    solves = []
    solve = stack.outer.mpc.solve

    def recording_solve(x0, reference):
        result = solve(x0, reference)
        solves.append((np.array(x0, dtype=float), np.array(reference, dtype=float), result))
        return result

    stack.outer.mpc.solve = recording_solve
    return headless.run(stack), solves


def fly(outer: str, overlays, overrides) -> tuple[np.ndarray, float, float]:
    """The states of a headless run, its mean solve time (s) and the share of its solves in closed form."""
    from quadpend_control.controllers.mpc import CLOSED_FORM_STATUS

    log, solves = run_recording_solves(headless.build_stack(config.load_config(overlays, overrides), outer))
    times = log.mpc_solve_time_s[np.isfinite(log.mpc_solve_time_s)]
    closed_form = sum(result.status == CLOSED_FORM_STATUS for _, _, result in solves)
    return log.state, float(times.mean()), closed_form / len(solves)


def accuracy_rows() -> list[str]:
    header = ("| case | exact: max \\|θ2\\| (rad) | "
              + " | ".join(f"{arm_name(*arm)}: max state difference / max \\|θ2\\| (rad) / mean solve (µs)"
                           + (" / closed form" if arm[2] else "") for arm in ARMS)
              + " |")
    rows = [header, "|---|---:|" + "---|" * len(ARMS)]
    for name, outer, overlays, overrides in cases():
        node = "mpc_node" if outer == "mpc" else "swingfree_node"
        exact = fly(outer, overlays, overrides + solver_overrides(node, *EXACT))[0]
        cells = []
        for arm in ARMS:
            states, solve_s, closed_form = fly(outer, overlays, overrides + solver_overrides(node, *arm))
            cells.append(f"{np.abs(states - exact).max():.1e} / {np.abs(states[:, 7]).max():.4f} / {solve_s * 1e6:.0f}"
                         + (f" / {closed_form:.0%}" if arm[2] else ""))
        rows.append(f"| {name} | {np.abs(exact[:, 7]).max():.4f} | " + " | ".join(cells) + " |")
        print(rows[-1], file=sys.stderr, flush=True)
    return rows


def horizon_rows() -> list[str]:
    from quadpend_control.controllers.mpc import LinearMPC

    outer = headless.build_stack(config.load_config(), "mpc").outer  # the paper's model, weights and bounds
    a_d, b_d = outer.model
    arms = (("condensed", False), ("sparse", False), ("auto", True))
    rows = ["| N | " + " | ".join(f"{arm_name(f, 1e-8, first)}: set-up (ms) | {arm_name(f, 1e-8, first)}: warm solve, "
                                  "median / max (ms)" for f, first in arms) + " |", "|---:|" + "---:|" * 2 * len(arms)]
    for n in HORIZONS:
        cells = []
        for formulation, closed_form_first in arms:
            osqp = outer.settings.osqp.model_copy(update={"formulation": formulation,
                                                          "try_unconstrained_first": closed_form_first})
            settings = outer.settings.model_copy(update={"osqp": osqp})
            started = time.perf_counter()
            mpc = LinearMPC(a_d, b_d, n, settings, outer.params.hover_thrust_n, outer.params.max_thrust_n)
            setup_s = time.perf_counter() - started
            reference = np.zeros((n + 1, 8))
            reference[:, 0], reference[:, 1] = 8.0, 6.0
            x, solves = np.zeros(8), []
            for _ in range(40):
                result = mpc.solve(x, reference)
                solves.append(result.solve_time_s)
                x = a_d @ x + b_d @ result.first_input
            warm = np.array(solves[1:])
            cells += [f"{setup_s * 1e3:.1f}", f"{np.median(warm) * 1e3:.3f} / {warm.max() * 1e3:.3f}"]
        rows.append(f"| {n} | " + " | ".join(cells) + " |")
    return rows


def warm_start_rows() -> list[str]:
    captured = [(x0, reference) for x0, reference, _ in
                run_recording_solves(headless.build_stack(config.load_config(), "mpc"))[1]]
    rows = ["| warm start | solve, median / p99 (ms, best of 10 replays per QP) | ADMM iterations, median / max |",
            "|---|---:|---:|"]
    for warm in (True, False):
        replay_layers = config.load_config((), [f"mpc_node.osqp.warm_starting={str(warm).lower()}",
                                                "mpc_node.osqp.try_unconstrained_first=false"])
        times = np.full((10, len(captured)), np.nan)
        iterations = []
        for replay in range(10):
            mpc = headless.build_stack(replay_layers, "mpc").outer.mpc
            for i, (x0, reference) in enumerate(captured):
                result = mpc.solve(x0, reference)
                times[replay, i] = result.solve_time_s
                if replay == 0:
                    iterations.append(result.iterations)
        best = times.min(axis=0)
        rows.append(f"| {'on' if warm else 'off'} | {np.median(best) * 1e3:.3f} / {np.percentile(best, 99) * 1e3:.3f} "
                    f"| {np.median(iterations):.0f} / {max(iterations)} |")
    return rows


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", type=Path, default=Path(__file__).resolve().parents[1] / "docs" / "qp_layouts.md")
    args = parser.parse_args(argv)
    load_before = os.getloadavg()[0]
    started = time.strftime("%Y-%m-%d %H:%M UTC", time.gmtime())
    sections = [("Closed loop against the exact optimum", accuracy_rows()),
                ("Set-up and solve time against the horizon N (eps 1e-8)", horizon_rows()),
                ("Warm start, the paper run's QPs (OSQP condensed on every solve, eps 1e-8)", warm_start_rows())]
    lines = ["Generated by `python benchmarks/qp_layouts.py`; do not edit by hand.", "",
             f"Measured {started}, load average {load_before:.2f} before and {os.getloadavg()[0]:.2f} after "
             "(the times depend on the machine and its load; the differences do not).", ""]
    for title, rows in sections:
        lines += [f"## {title}", "", *rows, ""]
    args.out.write_text("\n".join(lines))
    print(f"wrote {args.out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())

"""Swing vs path accuracy on config/paper.yaml: the swing-free loop against re-timing alone and the MPC's
weight sweep (docs/controllers.md). Run: ``python benchmarks/swingfree_pareto.py [--out DIR]``.

Every row is a headless run of the paper scenario with one change:

- PD-PD and MPC-PD as configured (the paper's controllers);
- "re-timing alone": PD-PD on a minimum-jerk reference of 12 s and 13 s (``trajectory_node.time_law``), and
  PD-PD on the swing-free loop's own time law (its plan fed as the reference);
- the swing-free loop;
- MPC-PD over a sweep of its pendulum-angle weight and pitch cost (the linear MPC's own trade-off).

A second table flies PD-PD, MPC-PD, PD-PD on the swing-free time law and the swing-free loop with the
plant's pendulum masses 20 % above and below what the controllers assume, and with the wind of
config/paper.yaml switched on (``sim_node.wind.enabled=true``).
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np

from quadpend_control.runner import headless
from quadpend_sim.settings import config


class PlanAsReference:
    """The swing-free loop's planned x(t) along the path in the trajectory's ``sample`` interface."""

    def __init__(self, plan, trajectory) -> None:
        self.plan, self.trajectory = plan, trajectory

    def sample(self, t_s: float):
        row, xdd, zdd = self.plan.sample(t_s)
        return (np.array([row[0], 0.0, row[1]]), np.array([row[4], 0.0, row[5]]), np.array([xdd, 0.0, zdd]))

    def sample_many(self, times_s):
        """The headless runner samples every tick's reference at once (``reference.preview.run_preview``)."""
        samples = [self.sample(float(t)) for t in np.asarray(times_s, dtype=float).reshape(-1)]
        return tuple(np.array([sample[i] for sample in samples]).reshape(-1, 3) for i in range(3))


def fly(outer: str, overrides=(), reference_from_plan: bool = False):
    layers = config.load_config((), list(overrides))
    stack = headless.build_stack(layers, outer)
    trajectory = stack.trajectory
    if reference_from_plan:
        plan = headless.build_stack(layers, "swingfree").outer.plan
        stack.trajectory = PlanAsReference(plan, trajectory)
    log = headless.run(stack)
    return headless.metrics(log, trajectory), float(np.max(np.abs(log.state[:, 1])))


def rows():
    yield "PD-PD (paper gains, 12 s trapezoid)", fly("pd")
    yield "MPC-PD (paper scenario, 12 s trapezoid)", fly("mpc")
    for duration in (12.0, 13.0):
        yield (f"re-timing alone: PD-PD, minimum jerk {duration:g} s",
               fly("pd", ["trajectory_node.time_law=minimum_jerk", f"trajectory_node.motion_duration_s={duration}"]))
    yield "re-timing alone: PD-PD on the swing-free time law", fly("pd", reference_from_plan=True)
    yield "swing-free (config/paper.yaml)", fly("swingfree")
    for w in (100.0, 300.0, 1000.0):
        for r in (30.0, 100.0, 300.0):
            yield (f"MPC-PD sweep: θ weights {w:g}, pitch cost {r:g}",
                   fly("mpc", [f"mpc_node.state_weights=[50,50,{w},{w},1,1,10,10]",
                               f"mpc_node.input_weights=[1,{r},{r}]"]))


ROBUSTNESS_CASES = (
    ("nominal", []),
    ("payload +20 %", ["sim_node.vehicle.mass1_kg=0.36", "sim_node.vehicle.mass2_kg=0.36"]),
    ("payload -20 %", ["sim_node.vehicle.mass1_kg=0.24", "sim_node.vehicle.mass2_kg=0.24"]),
    ("wind", ["sim_node.wind.enabled=true"]),
)
ROBUSTNESS_LOOPS = (("PD-PD", "pd", False), ("MPC-PD", "mpc", False),
                    ("PD-PD on the swing-free time law", "pd", True), ("swing-free", "swingfree", False))


def robustness_table() -> str:
    lines = ["| plant | controller | max \\|θ2\\| (rad) | path RMSE, every tick (m) | arrival (s) | "
             "max \\|θ2\\|, last 3 s (rad) |", "|---|---|---:|---:|---:|---:|"]
    for case, overrides in ROBUSTNESS_CASES:
        for label, outer, plan in ROBUSTNESS_LOOPS:
            m, _ = fly(outer, overrides, reference_from_plan=plan)
            arrival = "—" if m.arrival_time_s is None else f"{m.arrival_time_s:.2f}"
            lines.append(f"| {case} | {label} | {m.max_abs_theta2_rad:.4f} | {m.path_rmse_m:.4f} | {arrival} | "
                         f"{m.final_max_abs_theta2_rad:.4f} |")
    return "\n".join(lines) + "\n"


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", type=Path, default=Path("docs"))
    args = parser.parse_args(argv)
    results = list(rows())
    lines = ["| run | max \\|θ2\\| (rad) | path RMSE, every tick (m) | path RMSE, motion (m) | "
             "arrival (s) | max \\|y\\| (m) |", "|---|---:|---:|---:|---:|---:|"]
    for name, (m, y) in results:
        arrival = "—" if m.arrival_time_s is None else f"{m.arrival_time_s:.2f}"
        lines.append(f"| {name} | {m.max_abs_theta2_rad:.4f} | {m.path_rmse_m:.4f} | {m.path_rmse_motion_m:.4f} | "
                     f"{arrival} | {y:.4f} |")
    table = "\n".join(lines) + "\n"
    print(table)
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(7, 4.5))
    for name, (m, _) in results:
        marker = "o" if "sweep" in name else "s"
        ax.scatter(m.path_rmse_m, m.max_abs_theta2_rad, marker=marker, s=25 if "sweep" in name else 60,
                   label=None if "sweep" in name else name)
    sweep = [(m.path_rmse_m, m.max_abs_theta2_rad) for name, (m, _) in results if "sweep" in name]
    ax.scatter(*zip(*sweep, strict=True), marker="o", s=25, color="grey", label="MPC-PD weight sweep")
    ax.axhline(0.06, ls="--", lw=0.8, color="k")
    ax.axvline(0.05, ls="--", lw=0.8, color="k")
    ax.set_xscale("log")
    ax.set_yscale("log")
    ax.set_xlabel("path RMSE to the planned segment, every tick (m)")
    ax.set_ylabel("max |θ2| (rad)")
    ax.legend(fontsize=7)
    fig.tight_layout()
    args.out.mkdir(parents=True, exist_ok=True)
    fig.savefig(args.out / "swingfree_pareto.png", dpi=120)
    robustness = robustness_table()
    print(robustness)
    (args.out / "swingfree_pareto.md").write_text(
        "Generated by `python benchmarks/swingfree_pareto.py`; do not edit by hand.\n\n"
        "## Swing vs path accuracy on config/paper.yaml\n\n" + table
        + "\n## Payload mismatch and wind\n\n" + robustness)
    return 0


if __name__ == "__main__":
    sys.exit(main())

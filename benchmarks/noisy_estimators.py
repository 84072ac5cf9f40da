"""Kalman estimate vs the raw noisy measurement in MPC-PD under config/noisy_sensors.yaml, over several noise
seeds, against the true state as the bound (docs/results.md, "Noisy sensors"). Run:
``python benchmarks/noisy_estimators.py [--seeds N] [--out FILE]`` (writes docs/noisy_estimators.md).

Rows, each a headless MPC-PD run of the overlay with one change:

- **Kalman**: the overlay as shipped (filter on every tick, measured attitude as input, Q = 10 × the residual);
- **raw**: ``mpc_node.estimator=perfect``, the noisy measurement straight into the MPC;
- **true state**: the MPC reads the simulator's true planar state while the inner PD, the y hold and everything
  else still read the noisy measurement: what no estimator can beat (it is not a configuration of the node
  graph, which never sees the true state);
- **exact sensors**: the overlay's controllers with the noise off;
- **Kalman, Q = s × residual**: the filter's ``process_noise_std`` at other multiples of the residual (the
  choice of the shipped Q).

The Q of the overlay comes from the one-tick residual ``x_{k+1} - A x_k - B u_k`` of the hover model (tick
discretisation, measured attitude as input) along the exact-sensor run, printed in the first table.
"""

from __future__ import annotations

import argparse
import sys
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path

import numpy as np

from quadpend_control.controllers.linearize import discretize_zoh, linearize_hover
from quadpend_control.runner import headless
from quadpend_control.settings import PLANAR_INDICES
from quadpend_sim.settings import config

OVERLAY = config.default_config_path().parent / "noisy_sensors.yaml"
NOISE_OFF = [f"sim_node.noise.{key}=0.0" for key in ("position_std_m", "attitude_std_rad", "pendulum_angle_std_rad",
                                                       "velocity_std_m_s", "body_rate_std_rad_s",
                                                       "pendulum_rate_std_rad_s")]
Q_SCALES = (0.1, 0.3, 3.0)  # relative to the shipped Q (10x the residual): 1x, 3x and 30x the residual


class TrueState:
    """Estimator interface that returns the simulator's true planar state (the bound of any estimator)."""

    nis = 0.0
    runs_every_tick = False

    def __init__(self, sim) -> None:
        self.sim = sim

    def reset(self) -> None:
        """Nothing to forget."""

    def model_input(self, commanded, measurement):
        return commanded

    def step(self, measurement, applied_input):
        return self.sim.current().state[list(PLANAR_INDICES)].copy()


def fly(job: tuple[str, int, tuple[str, ...]]) -> dict:
    """One MPC-PD run: (variant, seed, extra --set overrides) -> metrics and the estimate's RMS error."""
    variant, seed, extra = job
    overrides = [f"sim_node.noise.seed={seed}", *extra]
    if variant in ("raw", "true state"):
        overrides.append("mpc_node.estimator=perfect")
    stack = headless.build_stack(config.load_config([OVERLAY], overrides), "mpc")
    loop, sim = stack.outer, stack.sim
    if variant == "true state":
        loop.estimator = TrueState(sim)
    errors = []
    step = loop.step

    def recording_step(tick, measurement, rows, accel):
        setpoint = step(tick, measurement, rows, accel)
        if tick % loop.steps_per_solve == 0:  # the estimate the MPC solved from
            errors.append(loop.estimate - sim.current().state[list(PLANAR_INDICES)])
        return setpoint

    loop.step = recording_step
    log = headless.run(stack)
    m = headless.metrics(log, stack.trajectory)
    rms = np.sqrt(np.mean(np.square(errors), axis=0))
    return {"variant": variant, "seed": seed, "theta2": m.max_abs_theta2_rad, "path": m.path_rmse_m,
            "final": m.final_max_abs_theta2_rad, "arrival": m.arrival_time_s,
            "final_error": m.final_position_error_m, "x_err": rms[0], "v_err": rms[4], "rate_err": rms[7]}


def residual_rms() -> tuple[np.ndarray, np.ndarray]:
    """RMS one-tick residual of the hover model driven by the measured and by the commanded attitude, along the
    exact-sensor run."""
    stack = headless.build_stack(config.load_config([OVERLAY], NOISE_OFF), "mpc")
    log = headless.run(stack)
    params, tick = stack.outer.params, stack.sim_settings.tick_s
    a_d, b_d = discretize_zoh(*linearize_hover(params), tick)
    x = log.state[:, list(PLANAR_INDICES)]
    thrust = log.setpoint[:, 0] - params.hover_thrust_n
    measured = np.column_stack([thrust, log.state[:-1, 3], log.state[:-1, 4]])
    commanded = np.column_stack([thrust, log.setpoint[:, 1], log.setpoint[:, 2]])
    return tuple(np.sqrt(np.mean(np.square(x[1:] - x[:-1] @ a_d.T - u @ b_d.T), axis=0))
                 for u in (measured, commanded))


def _arrival(values) -> str:
    arrived = [v for v in values if v is not None]
    return f"{len(arrived)}/{len(values)}" + (f", median {np.median(arrived):.2f}" if arrived else "")


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seeds", type=int, default=5, help="noise seeds 0..N-1 (default 5)")
    parser.add_argument("--out", type=Path, default=Path(__file__).resolve().parents[1] / "docs" /
                        "noisy_estimators.md")
    parser.add_argument("--workers", type=int, default=2)
    args = parser.parse_args(argv)
    layers = config.load_config([OVERLAY])
    shipped_q = np.array(config.node_parameters(layers, "mpc_node")["kalman.process_noise_std"], dtype=float)
    variants = [("Kalman (shipped: Q = 10 × residual)", ()), ("raw", ()), ("true state", ()),
                ("exact sensors", tuple(NOISE_OFF))]
    variants += [(f"Kalman, Q = {10 * scale:g} × residual", (
        "mpc_node.kalman.process_noise_std=[" + ",".join(f"{q * scale:.6g}" for q in shipped_q) + "]",))
        for scale in Q_SCALES]
    jobs = [("Kalman" if name.startswith("Kalman") else name, seed, extra)
            for name, extra in variants for seed in range(args.seeds if name != "exact sensors" else 1)]
    names = [name for name, extra in variants for seed in range(args.seeds if name != "exact sensors" else 1)]
    with ProcessPoolExecutor(args.workers) as pool:
        results = list(pool.map(fly, jobs))
    residual, commanded_residual = residual_rms()
    lines = ["Generated by `python benchmarks/noisy_estimators.py`; do not edit by hand.", "",
             "## One-tick residual of the hover model at tick_s (exact-sensor run)", "",
             "| | x (m) | z (m) | θ1 (rad) | θ2 (rad) | ẋ (m/s) | ż (m/s) | θ̇1 (rad/s) | θ̇2 (rad/s) |",
             "|---|" + "---:|" * 8,
             "| RMS residual, measured attitude as input | " + " | ".join(f"{v:.2g}" for v in residual) + " |",
             "| RMS residual, commanded attitude as input | " + " | ".join(f"{v:.2g}" for v in commanded_residual)
             + " |",
             "| shipped `process_noise_std` | " + " | ".join(f"{v:.2g}" for v in shipped_q) + " |", "",
             f"## MPC-PD under config/noisy_sensors.yaml, noise seeds 0-{args.seeds - 1} (mean over the seeds)", "",
             "| MPC estimate | max \\|θ2\\| (rad) | path RMSE (m) | max \\|θ2\\|, last 3 s (rad) | final position "
             "error (m) | arrived (of runs), median arrival (s) | estimate RMS error x (m) | ẋ (m/s) | θ̇2 (rad/s) |",
             "|---|" + "---:|" * 8]
    for name, _ in variants:
        rows = [r for r, n in zip(results, names, strict=True) if n == name]
        mean = {key: float(np.mean([r[key] for r in rows])) for key in
                ("theta2", "path", "final", "final_error", "x_err", "v_err", "rate_err")}
        lines.append(f"| {name} | {mean['theta2']:.4f} | {mean['path']:.4f} | {mean['final']:.4f} | "
                     f"{mean['final_error']:.4f} | {_arrival([r['arrival'] for r in rows])} | {mean['x_err']:.4f} | "
                     f"{mean['v_err']:.4f} | {mean['rate_err']:.4f} |")
    lines += ["", "## Per seed", "",
              "| MPC estimate | seed | max \\|θ2\\| (rad) | path RMSE (m) | max \\|θ2\\|, last 3 s "
              "(rad) | arrival (s) |", "|---|---:|---:|---:|---:|---:|"]
    for r, name in zip(results, names, strict=True):
        if name in (variants[0][0], "raw", "true state"):
            arrival = "—" if r["arrival"] is None else f"{r['arrival']:.2f}"
            lines.append(f"| {name} | {r['seed']} | {r['theta2']:.4f} | {r['path']:.4f} | {r['final']:.4f} | "
                         f"{arrival} |")
    args.out.write_text("\n".join(lines) + "\n")
    print("\n".join(lines))
    return 0


if __name__ == "__main__":
    sys.exit(main())

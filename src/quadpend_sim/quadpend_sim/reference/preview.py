"""The reference preview at one tick, built one way for the trajectory node and the headless runner (no rclpy).

Both call :func:`preview_samples` with ``t_s = tick * tick_s``, so the MPC sees bit-identical references in
the node graph and in-process.
"""

from __future__ import annotations

import numpy as np

from quadpend_sim.reference.trajectory import ParabolaTrajectory


def preview_samples(trajectory: ParabolaTrajectory, t_s: float, dt_s: float, steps: int):
    """``[(time_s, position(3), velocity(3), acceleration(3)), ...]`` at ``t_s + i dt_s``, i = 0..steps."""
    samples = []
    for i in range(steps + 1):
        t = t_s + i * dt_s
        position, velocity, acceleration = trajectory.sample(t)
        samples.append((t, position, velocity, acceleration))
    return samples


def planar_rows(samples, out: np.ndarray | None = None) -> np.ndarray:
    """MPC reference rows ``[x, z, 0, 0, vx, vz, 0, 0]`` of :func:`preview_samples` output; the one builder,
    also used by the node adapter ``horizon_to_planar`` on the message. An ``out`` buffer is filled in
    columns 0, 1, 4, 5 only: its pendulum columns must be (and stay) zero."""
    rows = np.zeros((len(samples), 8)) if out is None else out
    for i, (_, position, velocity, _) in enumerate(samples):
        rows[i, 0] = position[0]
        rows[i, 1] = position[2]
        rows[i, 4] = velocity[0]
        rows[i, 5] = velocity[2]
    return rows

"""The reference preview at one tick, for the trajectory node and the headless runner (no rclpy).

Both sample the trajectory at ``t_s + i dt_s`` with ``t_s = tick * tick_s``: the node one tick at a time
(:func:`preview_samples`, ``ParabolaTrajectory.sample`` per time: for 11 times that is cheaper than one
vectorised call, numpy's per-call overhead dominating), the headless runner every tick of the run at once
(:func:`run_preview`, ``sample_many``). The two samplers agree bit for bit (tests/test_trajectory.py), so the MPC sees
bit-identical references in the node graph and in-process.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from quadpend_sim.errors import InputError
from quadpend_sim.reference.trajectory import ParabolaTrajectory


def preview_times(t_s: np.ndarray, dt_s: float, steps: int) -> np.ndarray:
    """``t_s + i dt_s``, i = 0..steps (s), of the times ``t_s`` of shape (K,): shape (K, steps + 1)."""
    return np.asarray(t_s)[:, None] + np.arange(steps + 1) * dt_s


def preview_samples(trajectory: ParabolaTrajectory, t_s: float, dt_s: float, steps: int):
    """``[(time_s, position(3), velocity(3), acceleration(3)), ...]`` at ``t_s + i dt_s``, i = 0..steps."""
    samples = []
    for i in range(steps + 1):
        t = t_s + i * dt_s  # the same float as preview_times: i converted exactly, one product, one sum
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


def fit_horizon(points: np.ndarray, dt_s: float, steps: int, want_dt_s: float) -> tuple[np.ndarray, bool]:
    """A received preview made to fit a loop that previews ``steps`` steps of ``want_dt_s``.

    ``points`` are ``(n, 10)`` rows ``[time_s, position(3), velocity(3), acceleration(3)]`` spaced ``dt_s``.
    Returns the rows and whether they were changed. The same spacing and enough points: the first ``steps + 1``
    rows, unchanged. Otherwise, as while trajectory_node and an outer loop disagree on ``horizon.*`` (between two
    ``ros2 param set`` calls), each column is interpolated linearly in time at ``time_s[0] + j want_dt_s`` and the
    last row is held past the end, so that the loop flies on the reference it can see; times that do not
    increase, or a spacing that is not a finite number > 0, are then an InputError.
    """
    if len(points) >= steps + 1 and dt_s == want_dt_s:  # every tick of a graph whose nodes agree: no checks
        return points[: steps + 1], False
    if len(points) == 0:
        return points, False  # nothing to fit; the caller rejects an empty horizon
    times = points[:, 0]
    if not (math.isfinite(dt_s) and dt_s > 0) or not np.all(np.diff(times) > 0):  # np.interp needs them so
        raise InputError(f"reference_horizon must have points in increasing time, dt_s > 0 apart; got dt_s {dt_s!r}, "
                         f"times {times[:3].tolist()}{' ...' if len(times) > 3 else ''}; rejected")
    wanted = times[0] + np.arange(steps + 1) * want_dt_s
    fitted = np.empty((steps + 1, points.shape[1]))
    fitted[:, 0] = wanted
    for column in range(1, points.shape[1]):
        fitted[:, column] = np.interp(wanted, times, points[:, column])
    return fitted, True


@dataclass
class RunPreview:
    """The references of every tick of a run, sampled at once (the headless runner's per-tick path only
    indexes them).

    Attributes
    ----------
    position : ndarray, shape (K + 1, 3)
        Reference position at ``t_k = k tick_s`` (m).
    acceleration_xz : ndarray, shape (K + 1, 2)
        ``[ẍ_d, z̈_d]`` at ``t_k`` (m/s²).
    row0 : ndarray, shape (K + 1, 8)
        The planar row ``[x, z, 0, 0, vx, vz, 0, 0]`` at ``t_k`` (row 0 of the preview).
    horizon : ndarray, shape (ceil((K + 1) / every), N + 1, 8)
        The planar rows at ``t_k + i dt_s``, i = 0..N, of the ticks k = 0, every, 2 every, ...
    """

    position: np.ndarray
    acceleration_xz: np.ndarray
    row0: np.ndarray
    horizon: np.ndarray


def _planar(position: np.ndarray, velocity: np.ndarray) -> np.ndarray:
    rows = np.zeros((*position.shape[:-1], 8))
    rows[..., 0] = position[..., 0]
    rows[..., 1] = position[..., 2]
    rows[..., 4] = velocity[..., 0]
    rows[..., 5] = velocity[..., 2]
    return rows


def run_preview(trajectory: ParabolaTrajectory, tick_s: float, final_tick: int, dt_s: float, steps: int,
                every: int) -> RunPreview:
    """:func:`preview_samples` of the ticks 0..``final_tick`` (row 0 of each; the whole horizon of every
    ``every``-th), the same floats as the per-tick calls with ``t_s = tick * tick_s``."""
    t_k = np.arange(final_tick + 1) * tick_s
    position, velocity, acceleration = trajectory.sample_many(t_k)
    horizon_times = preview_times(t_k[::every], dt_s, steps)
    h_position, h_velocity, _ = trajectory.sample_many(horizon_times.ravel())
    shape = (*horizon_times.shape, 3)
    return RunPreview(position, acceleration[:, ::2].copy(), _planar(position, velocity),
                      _planar(h_position.reshape(shape), h_velocity.reshape(shape)))

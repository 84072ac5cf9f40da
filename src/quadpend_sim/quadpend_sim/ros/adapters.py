"""Message <-> numpy adapters shared by every node (no math beyond copying fields).

Times are carried as tick indices and stamps ``tick * tick_ns`` so that a lockstep graph and the headless
runner see bit-identical values.
"""

from __future__ import annotations

import math
from collections.abc import Iterable, Sequence

import numpy as np
from builtin_interfaces.msg import Time
from geometry_msgs.msg import Point, Pose, PoseStamped, Quaternion, Vector3
from nav_msgs.msg import Path

from quadpend_msgs.msg import (
    TrajectoryPoint,
    VehicleState,
)
from quadpend_sim.errors import InputError
from quadpend_sim.reference.preview import planar_rows

# Topic names (relative, so a namespace can prefix them).
TOPIC_STATE = "state"
TOPIC_MEASUREMENT = "measurement"
TOPIC_POSE = "pose"
TOPIC_MARKERS = "markers"
TOPIC_FLOWN_PATH = "flown_path"
TOPIC_REFERENCE = "reference"
TOPIC_HORIZON = "reference_horizon"
TOPIC_PLANNED_PATH = "planned_path"
TOPIC_SETPOINT = "attitude_setpoint"
TOPIC_INPUTS = "control_inputs"
TOPIC_MPC_DIAGNOSTICS = "mpc/diagnostics"
TOPIC_MPC_PREDICTED_PATH = "mpc/predicted_path"
TOPIC_DIAGNOSTICS = "diagnostics"
# the live view's feeds: copies of state and attitude_setpoint at most viewer_feed_rate_hz (viewer/feed.py)
TOPIC_VIEWER_STATE = "viewer/state"
TOPIC_VIEWER_SETPOINT = "viewer/attitude_setpoint"
SERVICE_SAMPLE = "sample_trajectory"
WORLD_FRAME = "world"
BODY_FRAME = "base_link"


def tick_stamp(tick: int, tick_ns: int) -> Time:
    """Stamp of tick ``tick`` (exact integer nanoseconds)."""
    ns = int(tick) * int(tick_ns)
    return Time(sec=ns // 1_000_000_000, nanosec=ns % 1_000_000_000)


def stamp_seconds(stamp: Time) -> float:
    return stamp.sec + stamp.nanosec * 1e-9


def _vec(v: Vector3 | Point) -> tuple[float, float, float]:
    return (v.x, v.y, v.z)


def _set_vec(target: Vector3 | Point, values: Sequence[float]) -> None:
    target.x, target.y, target.z = float(values[0]), float(values[1]), float(values[2])


# --- VehicleState -----------------------------------------------------------------------------------

def state_to_msg(
    state: np.ndarray,
    tick: int,
    stamp: Time,
    *,
    mass1_position: Sequence[float],
    mass2_position: Sequence[float],
    link1_force_on_quadrotor: Sequence[float],
    link2_force_on_mass2: Sequence[float],
    tension1_n: float,
    tension2_n: float,
    applied_inputs: Sequence[float],
    rotor_speeds_sq: Sequence[float],
    thrust_saturated: bool,
    frame_id: str = WORLD_FRAME,
) -> VehicleState:
    """Fill a VehicleState from the 16-element state (layout in docs/architecture.md) and plant outputs."""
    msg = VehicleState()
    msg.header.stamp = stamp
    msg.header.frame_id = frame_id
    msg.tick = int(tick)
    _set_vec(msg.position, state[0:3])
    _set_vec(msg.attitude, state[3:6])
    msg.pendulum_angles = [float(state[6]), float(state[7])]
    _set_vec(msg.velocity, state[8:11])
    _set_vec(msg.body_rates, state[11:14])
    msg.pendulum_rates = [float(state[14]), float(state[15])]
    _set_vec(msg.mass1_position, mass1_position)
    _set_vec(msg.mass2_position, mass2_position)
    _set_vec(msg.link1_force_on_quadrotor, link1_force_on_quadrotor)
    _set_vec(msg.link2_force_on_mass2, link2_force_on_mass2)
    msg.tension1_n = float(tension1_n)
    msg.tension2_n = float(tension2_n)
    msg.applied_inputs = [float(u) for u in applied_inputs]
    msg.rotor_speeds_sq = [float(w) for w in rotor_speeds_sq]
    msg.thrust_saturated = bool(thrust_saturated)
    return msg


def msg_to_state(msg: VehicleState, out: np.ndarray | None = None) -> np.ndarray:
    """The 16-element state of a VehicleState message."""
    state = np.empty(16) if out is None else out
    state[0:3] = _vec(msg.position)
    state[3:6] = _vec(msg.attitude)
    state[6:8] = msg.pendulum_angles
    state[8:11] = _vec(msg.velocity)
    state[11:14] = _vec(msg.body_rates)
    state[14:16] = msg.pendulum_rates
    return state


def pose_from_state(state: np.ndarray, stamp: Time, frame_id: str = WORLD_FRAME) -> PoseStamped:
    """Quadrotor pose; quaternion of the Z-Y-X Euler angles (roll, pitch, yaw) = state[3:6]."""
    msg = PoseStamped()
    msg.header.stamp = stamp
    msg.header.frame_id = frame_id
    _set_vec(msg.pose.position, state[0:3])
    msg.pose.orientation = euler_to_quaternion(state[3], state[4], state[5])
    return msg


def euler_to_quaternion(roll: float, pitch: float, yaw: float) -> Quaternion:
    cr, sr = math.cos(roll / 2), math.sin(roll / 2)
    cp, sp = math.cos(pitch / 2), math.sin(pitch / 2)
    cy, sy = math.cos(yaw / 2), math.sin(yaw / 2)
    return Quaternion(
        w=cr * cp * cy + sr * sp * sy,
        x=sr * cp * cy - cr * sp * sy,
        y=cr * sp * cy + sr * cp * sy,
        z=cr * cp * sy - sr * sp * cy,
    )


def path_from_poses(poses: Iterable[PoseStamped], stamp: Time, frame_id: str = WORLD_FRAME) -> Path:
    """nav_msgs/Path of already built ``poses`` (sim_node's flown trail: each pose is built once, when flown)."""
    msg = Path()
    msg.header.stamp = stamp
    msg.header.frame_id = frame_id
    msg.poses = list(poses)
    return msg


def path_msg(points: np.ndarray, stamp: Time, frame_id: str = WORLD_FRAME) -> Path:
    """nav_msgs/Path through ``points`` (n x 3)."""
    msg = path_from_poses((), stamp, frame_id)
    poses = []
    for p in points:
        pose = PoseStamped()
        pose.header = msg.header
        pose.pose = Pose()
        _set_vec(pose.pose.position, p)
        pose.pose.orientation.w = 1.0
        poses.append(pose)
    msg.poses = poses
    return msg


# --- setpoints and inputs ---------------------------------------------------------------------------

def check_finite(values: Sequence[float], what: str) -> None:
    """Raise InputError naming the first non-finite value of a message."""
    for i, v in enumerate(values):
        if not math.isfinite(v):
            raise InputError(f"{what}[{i}] is {v!r}; rejected")


def checked_setpoint_fields(fields: dict) -> dict:
    """The field dict of an AttitudeSetpoint (``wire.read_setpoint``), validated finite, for
    ``quadpend_control.controllers.setpoint.AttitudeSetpoint``."""
    for name, value in fields.items():
        if name != "has_z_reference" and not math.isfinite(value):
            raise InputError(f"attitude_setpoint.{name} is {value!r}; rejected")
    fields["has_z_reference"] = bool(fields["has_z_reference"])
    return fields


# --- trajectory -------------------------------------------------------------------------------------

def trajectory_point(time_s: float, position, velocity, acceleration) -> TrajectoryPoint:
    point = TrajectoryPoint()
    point.time_s = float(time_s)
    _set_vec(point.position, position)
    _set_vec(point.velocity, velocity)
    _set_vec(point.acceleration, acceleration)
    return point


def horizon_to_planar(points: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(N+1, 8) planar reference rows [x, z, 0, 0, vx, vz, 0, 0] (built by :func:`planar_rows`, as in the
    headless runner) and the first point's (ax, az), from the ``(N+1, 10)`` point rows of a horizon
    (``wire.read_spaced_horizon``)."""
    rows = planar_rows([(p[0], p[1:4], p[4:7], None) for p in points])
    accel = points[0, [7, 9]] if len(points) else np.zeros(2)
    if not np.all(np.isfinite(rows)) or not np.all(np.isfinite(accel)):
        raise InputError("reference_horizon carries a non-finite value; rejected")
    return rows, accel


def vector3(values: Sequence[float]) -> Vector3:
    return Vector3(x=float(values[0]), y=float(values[1]), z=float(values[2]))

"""What the live view shows: Foxglove scene and plot messages of one run (pure: numpy + foxglove-sdk
messages, no rclpy).

:class:`SceneBuilder` turns one tick of the vehicle (:class:`VehicleSample`) into

- a ``foxglove.SceneUpdate`` (protobuf) in the fixed frame :data:`FIXED_FRAME` with the entities
  ``quadrotor`` (the body as a flat box with the vehicle's attitude), ``thrust`` (an arrow along body +z,
  length proportional to U1), ``pendulum`` (both links and both masses, paper Eq. 1) and, unless left out
  (``with_paths=False``: a viewer keeps the ones it has), ``planned_path`` (the parabola z = 2x - 0.066x^2 as
  published on ``planned_path``), ``flown_path`` and ``m2_path`` (the trails of the quadrotor and of m2);
- a plot sample (JSON, schema :data:`PLOT_SCHEMA`): θ1, θ2, pitch, thrust, T1 (force of link 1 on m1, the
  sign of the paper's Fig. 9) and the X-Z positions of the quadrotor and m2 (Figs. 5-6).

:func:`mpc_sample` is the plot sample of one MPC solve (solve time, schema :data:`MPC_SCHEMA`).
:class:`Outbox` queues messages for the SDK's channels and logs them in batches.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from foxglove.messages import (
    ArrowPrimitive,
    Color,
    CubePrimitive,
    LinePrimitive,
    LinePrimitiveLineType,
    Point3,
    Pose,
    Quaternion,
    SceneEntity,
    SceneUpdate,
    SpherePrimitive,
    Timestamp,
    Vector3,
)

from quadpend_sim.settings.schema import BridgeSettings

#: The world frame of every quadpend message (quadpend_sim.ros.adapters.WORLD_FRAME; a test checks they agree)
#: and the display frame the shipped layout names.
FIXED_FRAME = "world"
SCENE_TOPIC = "/quadpend/scene"
PLOT_TOPIC = "/quadpend/plot"
MPC_TOPIC = "/quadpend/mpc"

_NUMBER = {"type": "number"}
PLOT_SCHEMA = {
    "title": "quadpend.PlotSample",
    "type": "object",
    "properties": {
        "tick": {"type": "integer"},
        "time_s": _NUMBER,
        "theta1_rad": _NUMBER,
        "theta2_rad": _NUMBER,
        "pitch_rad": _NUMBER,
        "pitch_deg": _NUMBER,
        "thrust_n": _NUMBER,
        "t1x_n": _NUMBER,
        "t1z_n": _NUMBER,
        "x_m": _NUMBER,
        "z_m": _NUMBER,
        "m2_x_m": _NUMBER,
        "m2_z_m": _NUMBER,
    },
}
MPC_SCHEMA = {
    "title": "quadpend.MpcSample",
    "type": "object",
    "properties": {
        "tick": {"type": "integer"},
        "time_s": _NUMBER,
        "solve_time_ms": _NUMBER,
        "step_time_ms": _NUMBER,
        "iterations": {"type": "integer"},
    },
}

_BODY = Color(r=0.2, g=0.4, b=0.9, a=1.0)
_LINK = Color(r=0.1, g=0.1, b=0.1, a=1.0)
_MASS = Color(r=0.9, g=0.3, b=0.1, a=1.0)
_THRUST = Color(r=0.1, g=0.7, b=0.2, a=1.0)
_PLANNED = Color(r=0.5, g=0.5, b=0.5, a=1.0)
_FLOWN = Color(r=0.2, g=0.4, b=0.9, a=0.8)
_M2_TRAIL = Color(r=0.9, g=0.5, b=0.1, a=0.8)
_IDENTITY = Quaternion(w=1.0)


@dataclass(frozen=True)
class VehicleSample:
    """One tick of the vehicle as the viewer shows it (world frame, SI, rad)."""

    tick: int
    stamp_ns: int
    position_m: tuple[float, float, float]
    attitude_rad: tuple[float, float, float]  # roll, pitch, yaw (Z-Y-X)
    pendulum_rad: tuple[float, float]  # θ1, θ2
    mass1_m: tuple[float, float, float]
    mass2_m: tuple[float, float, float]
    thrust_n: float  # applied U1
    link1_force_on_quadrotor_n: tuple[float, float, float]


def quaternion_zyx(roll: float, pitch: float, yaw: float) -> tuple[float, float, float, float]:
    """(x, y, z, w) of R = Rz(yaw) Ry(pitch) Rx(roll) (docs/architecture.md conventions)."""
    cr, sr = math.cos(roll / 2), math.sin(roll / 2)
    cp, sp = math.cos(pitch / 2), math.sin(pitch / 2)
    cy, sy = math.cos(yaw / 2), math.sin(yaw / 2)
    return (sr * cp * cy - cr * sp * sy, cr * sp * cy + sr * cp * sy, cr * cp * sy - sr * sp * cy,
            cr * cp * cy + sr * sp * sy)


def thrust_direction(roll: float, pitch: float, yaw: float) -> np.ndarray:
    """World direction of body +z, R e3 (paper Eq. 4)."""
    cr, sr, cp, sp, cy, sy = (math.cos(roll), math.sin(roll), math.cos(pitch), math.sin(pitch),
                              math.cos(yaw), math.sin(yaw))
    return np.array([cy * sp * cr + sy * sr, sy * sp * cr - cy * sr, cp * cr])


def _x_axis_to(direction: np.ndarray) -> Quaternion:
    """The rotation taking +x to the unit vector ``direction`` (Foxglove arrows point along their +x)."""
    dx, dy, dz = (float(c) for c in direction)
    w = 1.0 + dx
    if w < 1e-9:  # pointing along -x: half a turn about z
        return Quaternion(z=1.0)
    # axis = e_x x direction = (0, -dz, dy), written out: numpy's cross took about half of a scene's build
    norm = math.sqrt(w * w + dz * dz + dy * dy)
    return Quaternion(x=0.0, y=-dz / norm, z=dy / norm, w=w / norm)


def _point(p) -> Point3:
    return Point3(x=float(p[0]), y=float(p[1]), z=float(p[2]))


def _timestamp(stamp_ns: int) -> Timestamp:
    sec, nsec = divmod(int(stamp_ns), 1_000_000_000)
    return Timestamp(sec, nsec)


def _line(points: list[Point3], color: Color, thickness: float) -> LinePrimitive:
    return LinePrimitive(type=LinePrimitiveLineType.LineStrip, pose=Pose(orientation=_IDENTITY),
                         thickness=thickness, scale_invariant=True, points=points, color=color)


class SceneBuilder:
    """Scene and plot messages of one run; keeps the trails and the planned path between ticks."""

    def __init__(self, settings: BridgeSettings) -> None:
        self.settings = settings
        self.planned: LinePrimitive | None = None
        self.flown: list[Point3] = []
        self.m2_trail: list[Point3] = []

    def set_planned_path(self, points_m: np.ndarray) -> None:
        """The planned path (n x 3, world frame), drawn in every later scene."""
        self.planned = _line([_point(p) for p in points_m], _PLANNED, 2.0)

    def _append(self, trail: list[Point3], point) -> None:
        trail.append(_point(point))
        if len(trail) > self.settings.trail_max_points:
            del trail[0]

    def clear_trails(self) -> None:
        """Forget the flown paths: a new run starts its own."""
        self.flown.clear()
        self.m2_trail.clear()

    def extend_trails(self, sample: VehicleSample) -> None:
        """Add ``sample`` to the flown paths of the quadrotor and of m2."""
        self._append(self.flown, sample.position_m)
        self._append(self.m2_trail, sample.mass2_m)

    def scene(self, sample: VehicleSample, with_paths: bool = True) -> SceneUpdate:
        """The scene at ``sample``, with the planned path and the trails so far unless not ``with_paths``."""
        stamp = _timestamp(sample.stamp_ns)
        x, y, z, w = quaternion_zyx(*sample.attitude_rad)
        centre = Vector3(x=sample.position_m[0], y=sample.position_m[1], z=sample.position_m[2])
        size = self.settings.body_size_m
        body = CubePrimitive(pose=Pose(position=centre, orientation=Quaternion(x=x, y=y, z=z, w=w)),
                             size=Vector3(x=size, y=size, z=0.08), color=_BODY)
        length = max(0.0, sample.thrust_n) * self.settings.thrust_arrow_m_per_n
        along_thrust = _x_axis_to(thrust_direction(*sample.attitude_rad))
        arrow = ArrowPrimitive(pose=Pose(position=centre, orientation=along_thrust),
                               shaft_length=0.8 * length, shaft_diameter=0.03, head_length=0.2 * length,
                               head_diameter=0.08, color=_THRUST)
        links = _line([_point(sample.position_m), _point(sample.mass1_m), _point(sample.mass2_m)], _LINK, 3.0)
        masses = [SpherePrimitive(pose=Pose(position=Vector3(x=p[0], y=p[1], z=p[2]), orientation=_IDENTITY),
                                  size=Vector3(x=0.12, y=0.12, z=0.12), color=_MASS)
                  for p in (sample.mass1_m, sample.mass2_m)]

        def entity(name: str, **primitives) -> SceneEntity:
            return SceneEntity(timestamp=stamp, frame_id=FIXED_FRAME, id=name, **primitives)

        entities = [
            entity("quadrotor", cubes=[body]),
            entity("thrust", arrows=[arrow]),
            entity("pendulum", lines=[links], spheres=masses),
        ]
        if not with_paths:
            return SceneUpdate(entities=entities)
        entities.append(entity("flown_path", lines=[_line(list(self.flown), _FLOWN, 2.0)]))
        entities.append(entity("m2_path", lines=[_line(list(self.m2_trail), _M2_TRAIL, 1.5)]))
        if self.planned is not None:
            entities.append(entity("planned_path", lines=[self.planned]))
        return SceneUpdate(entities=entities)


def plot_sample(sample: VehicleSample) -> dict:
    """The plot message of one tick (:data:`PLOT_SCHEMA`); T1 = force of link 1 on m1 = -(force on the
    quadrotor)."""
    force = sample.link1_force_on_quadrotor_n
    return {
        "tick": int(sample.tick),
        "time_s": sample.stamp_ns * 1e-9,
        "theta1_rad": float(sample.pendulum_rad[0]),
        "theta2_rad": float(sample.pendulum_rad[1]),
        "pitch_rad": float(sample.attitude_rad[1]),
        "pitch_deg": math.degrees(sample.attitude_rad[1]),
        "thrust_n": float(sample.thrust_n),
        "t1x_n": -float(force[0]),
        "t1z_n": -float(force[2]),
        "x_m": float(sample.position_m[0]),
        "z_m": float(sample.position_m[2]),
        "m2_x_m": float(sample.mass2_m[0]),
        "m2_z_m": float(sample.mass2_m[2]),
    }


def mpc_sample(tick: int, stamp_ns: int, solve_time_s: float, step_time_s: float, iterations: int) -> dict:
    """The plot message of one MPC solve (:data:`MPC_SCHEMA`)."""
    return {"tick": int(tick), "time_s": stamp_ns * 1e-9, "solve_time_ms": 1e3 * float(solve_time_s),
            "step_time_ms": 1e3 * float(step_time_s), "iterations": int(iterations)}


class Outbox:
    """Messages queued for Foxglove channels (anything with the SDK channels' ``log(message, log_time=)``),
    logged in order by :meth:`flush`.

    The server's sender wakes once per batch of logs instead of once per log: that wake-up, not the Python
    work, was most of the bridge's CPU per message (docs/performance.md).
    """

    def __init__(self) -> None:
        self.pending: list[tuple[object, object, int]] = []

    def put(self, channel, message, log_time_ns: int) -> None:
        self.pending.append((channel, message, log_time_ns))

    def flush(self) -> int:
        """Log every queued message; the number logged."""
        pending, self.pending = self.pending, []
        for channel, message, log_time_ns in pending:
            channel.log(message, log_time=log_time_ns)
        return len(pending)

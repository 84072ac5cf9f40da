"""The per-tick messages as serialized bytes, written and read without rclpy's message conversion.

Every tick sim_node publishes a VehicleState on ``state`` and ``measurement``, trajectory_node a
TrajectoryReference and an N + 1 point ReferenceHorizon, the outer loop an AttitudeSetpoint and
pd_attitude_node the ControlInputs; the controllers and sim_node take them. rclpy
converts a nested message field by field into and out of Python objects, which made these conversions most
of a lockstep tick (docs/performance.md, "Per-tick messages on the wire"). After their ``frame_id`` these
messages are blocks of float64, so packing the block gives the same bytes. rclpy publishes ``bytes`` as
they are, and a ``raw=True`` subscription hands them over unconverted; every other subscriber (a recorder,
``ros2 topic echo``) sees the ordinary message.

Wire format: CDR (XCDR1) little endian, encapsulation ``00 01 00 00``, which Fast DDS and Cyclone DDS use
for ROS 2 messages; alignment counts from the end of the 4-byte encapsulation header. Bytes in another
encapsulation are read through rclpy's deserializer instead.
"""

from __future__ import annotations

import struct
from typing import NamedTuple

import numpy as np

CDR_LE = b"\x00\x01\x00\x00"
_STAMP_AND_FRAME = struct.Struct("<4siII")  # encapsulation, stamp.sec, stamp.nanosec, frame_id length (+ NUL)
_TICK = struct.Struct("<Q")
_TICK_AND_DT = struct.Struct("<QdI")  # ReferenceHorizon: tick, dt_s, number of points
_NS_PER_S = 1_000_000_000

#: VehicleState: float64 fields after ``tick``, in the message's order
STATE_WIRE_FLOATS = 38
#: wire order: position, velocity, attitude, body_rates, pendulum_angles, pendulum_rates (then the plant
#: outputs); the 16-element state is position, attitude, pendulum angles, velocity, body rates, pendulum rates
STATE_FROM_WIRE = np.array([0, 1, 2, 6, 7, 8, 12, 13, 3, 4, 5, 9, 10, 11, 14, 15])
WIRE_FROM_STATE = np.argsort(STATE_FROM_WIRE)
#: where the plant outputs and some state fields lie among those floats
WIRE_POSITION, WIRE_ATTITUDE, WIRE_PENDULUM_ANGLES = slice(0, 3), slice(6, 9), slice(12, 14)
WIRE_MASS1_POSITION, WIRE_MASS2_POSITION = slice(16, 19), slice(19, 22)
WIRE_LINK1_FORCE, WIRE_LINK2_FORCE = slice(22, 25), slice(25, 28)
WIRE_TENSION1, WIRE_TENSION2 = 28, 29
WIRE_APPLIED_INPUTS, WIRE_ROTOR_SPEEDS_SQ = slice(30, 34), slice(34, 38)
#: TrajectoryPoint: time_s, position, velocity, acceleration
POINT_FLOATS = 10


# --- the header every message starts with ---------------------------------------------------------------

def _aligned(offset: int, size: int) -> int:
    """``offset`` rounded up to a multiple of ``size`` counted from the payload start (byte 4)."""
    return offset + (-(offset - 4)) % size


def _header(stamp_ns: int, frame_id: str) -> bytes:
    """Encapsulation and std_msgs/Header, zero-padded to the 8-byte alignment of the field after it."""
    frame = frame_id.encode() + b"\x00"
    head = _STAMP_AND_FRAME.pack(CDR_LE, stamp_ns // _NS_PER_S, stamp_ns % _NS_PER_S, len(frame)) + frame
    return head + b"\x00" * (_aligned(len(head), 8) - len(head))


def _body_offset(data: bytes) -> int | None:
    """Offset of the first field after the header in little-endian CDR bytes; None for other bytes."""
    if data[:4] != CDR_LE or len(data) < _STAMP_AND_FRAME.size:
        return None
    return _aligned(_STAMP_AND_FRAME.size + _STAMP_AND_FRAME.unpack_from(data)[3], 8)


def _stamp_and_frame(data: bytes) -> tuple[int, str]:
    _, sec, nanosec, frame_length = _STAMP_AND_FRAME.unpack_from(data)
    frame_id = data[_STAMP_AND_FRAME.size:_STAMP_AND_FRAME.size + frame_length - 1].decode()
    return sec * _NS_PER_S + nanosec, frame_id


def _deserialize(data: bytes, type_name: str):
    from rclpy.serialization import deserialize_message

    import quadpend_msgs.msg

    return deserialize_message(data, getattr(quadpend_msgs.msg, type_name))


def _message_stamp_ns(msg) -> int:
    """The header stamp of an rclpy message, in integer nanoseconds."""
    return msg.header.stamp.sec * _NS_PER_S + msg.header.stamp.nanosec


def _vec(v) -> list[float]:
    return [v.x, v.y, v.z]


# --- VehicleState ---------------------------------------------------------------------------------------

class WireState(NamedTuple):
    """Every field of a VehicleState, as arrays."""

    tick: int
    stamp_ns: int
    frame_id: str
    state: np.ndarray          # (16,) the state layout of docs/architecture.md
    mass1_position: np.ndarray
    mass2_position: np.ndarray
    link1_force_on_quadrotor: np.ndarray
    link2_force_on_mass2: np.ndarray
    tension1_n: float
    tension2_n: float
    applied_inputs: np.ndarray
    rotor_speeds_sq: np.ndarray
    thrust_saturated: bool


def _state_floats(state, mass1_position, mass2_position, link1_force_on_quadrotor, link2_force_on_mass2,
                  tension1_n, tension2_n, applied_inputs, rotor_speeds_sq) -> np.ndarray:
    """The :data:`STATE_WIRE_FLOATS` floats of a VehicleState after ``tick``, in the message's order."""
    floats = np.empty(STATE_WIRE_FLOATS)
    floats[:16] = state[WIRE_FROM_STATE]
    floats[WIRE_MASS1_POSITION] = mass1_position
    floats[WIRE_MASS2_POSITION] = mass2_position
    floats[WIRE_LINK1_FORCE] = link1_force_on_quadrotor
    floats[WIRE_LINK2_FORCE] = link2_force_on_mass2
    floats[WIRE_TENSION1] = tension1_n
    floats[WIRE_TENSION2] = tension2_n
    floats[WIRE_APPLIED_INPUTS] = applied_inputs
    floats[WIRE_ROTOR_SPEEDS_SQ] = rotor_speeds_sq
    return floats


def encode_state(state: np.ndarray, tick: int, stamp_ns: int, *, mass1_position, mass2_position,
                 link1_force_on_quadrotor, link2_force_on_mass2, tension1_n: float, tension2_n: float,
                 applied_inputs, rotor_speeds_sq, thrust_saturated: bool, frame_id: str) -> bytes:
    """The serialized VehicleState that ``adapters.state_to_msg`` with the same arguments would publish
    (the stamp given as integer nanoseconds)."""
    floats = _state_floats(state, mass1_position, mass2_position, link1_force_on_quadrotor, link2_force_on_mass2,
                           tension1_n, tension2_n, applied_inputs, rotor_speeds_sq)
    return b"".join((_header(stamp_ns, frame_id), _TICK.pack(int(tick)), floats.astype("<f8", copy=False).tobytes(),
                     b"\x01" if thrust_saturated else b"\x00"))


#: bytes of a VehicleState body after ``tick``: the floats and ``thrust_saturated``
_STATE_TAIL = 8 * STATE_WIRE_FLOATS + 1


def _state_offset(data: bytes) -> int | None:
    """Body offset of serialized VehicleState bytes; None for bytes in another layout.

    A VehicleState ends with a 1-byte bool, so its CDR length is not a multiple of 4. Fast DDS delivers the
    payload of another process padded to a multiple of 4 (341 bytes sent, 344 taken), without setting the
    padding count in the encapsulation options; the same process gets the bytes as published. Both are read.
    """
    offset = _body_offset(data)
    if offset is None:
        return None
    size = offset + _TICK.size + _STATE_TAIL
    if len(data) not in (size, size + (-size) % 4):
        return None
    return offset


def read_tick(data: bytes) -> int:
    """The ``tick`` of serialized VehicleState bytes."""
    offset = _state_offset(data)
    if offset is None:
        return int(_deserialize(data, "VehicleState").tick)
    return _TICK.unpack_from(data, offset)[0]


def read_state(data: bytes) -> tuple[int, np.ndarray]:
    """``(tick, state)`` of serialized VehicleState bytes; ``state`` is a new 16-element array."""
    offset = _state_offset(data)
    if offset is None:
        wire = decode_state(data)
        return wire.tick, wire.state
    floats = np.frombuffer(data, "<f8", 16, offset + _TICK.size)
    return _TICK.unpack_from(data, offset)[0], floats[STATE_FROM_WIRE].astype(float)


def decode_state(data: bytes) -> WireState:
    """Every field of serialized VehicleState bytes."""
    offset = _state_offset(data)
    if offset is None:
        return _state_from_message(_deserialize(data, "VehicleState"))
    stamp_ns, frame_id = _stamp_and_frame(data)
    floats = np.frombuffer(data, "<f8", STATE_WIRE_FLOATS, offset + _TICK.size).astype(float)
    return WireState(
        tick=_TICK.unpack_from(data, offset)[0], stamp_ns=stamp_ns, frame_id=frame_id, state=floats[STATE_FROM_WIRE],
        mass1_position=floats[WIRE_MASS1_POSITION], mass2_position=floats[WIRE_MASS2_POSITION],
        link1_force_on_quadrotor=floats[WIRE_LINK1_FORCE], link2_force_on_mass2=floats[WIRE_LINK2_FORCE],
        tension1_n=float(floats[WIRE_TENSION1]), tension2_n=float(floats[WIRE_TENSION2]),
        applied_inputs=floats[WIRE_APPLIED_INPUTS], rotor_speeds_sq=floats[WIRE_ROTOR_SPEEDS_SQ],
        thrust_saturated=data[offset + _TICK.size + _STATE_TAIL - 1] != 0)


_STATE_BODY = struct.Struct(f"<Q{STATE_WIRE_FLOATS}d")


def read_state_values(data: bytes) -> tuple[int, int, tuple[float, ...]]:
    """``(tick, stamp_ns, values)`` of serialized VehicleState bytes: ``values`` are the
    :data:`STATE_WIRE_FLOATS` floats after ``tick`` in the message's order (position, velocity, attitude,
    body_rates, pendulum_angles, pendulum_rates, mass1_position, ..., rotor_speeds_sq; the ``WIRE_*`` slices), as
    Python floats and no array: a reader of a few fields (the live view) pays for neither numpy nor a message
    object."""
    offset = _state_offset(data)
    if offset is None:
        w = decode_state(data)
        values = _state_floats(w.state, w.mass1_position, w.mass2_position, w.link1_force_on_quadrotor,
                               w.link2_force_on_mass2, w.tension1_n, w.tension2_n, w.applied_inputs,
                               w.rotor_speeds_sq)
        return w.tick, w.stamp_ns, tuple(values.tolist())
    tick, *values = _STATE_BODY.unpack_from(data, offset)
    return tick, _stamp_and_frame(data)[0], tuple(values)


def _state_from_message(msg) -> WireState:
    from quadpend_sim.ros.adapters import msg_to_state

    state = msg_to_state(msg)
    return WireState(
        tick=int(msg.tick), stamp_ns=_message_stamp_ns(msg),
        frame_id=msg.header.frame_id, state=state, mass1_position=np.array(_vec(msg.mass1_position)),
        mass2_position=np.array(_vec(msg.mass2_position)),
        link1_force_on_quadrotor=np.array(_vec(msg.link1_force_on_quadrotor)),
        link2_force_on_mass2=np.array(_vec(msg.link2_force_on_mass2)), tension1_n=float(msg.tension1_n),
        tension2_n=float(msg.tension2_n), applied_inputs=np.array(msg.applied_inputs, dtype=float),
        rotor_speeds_sq=np.array(msg.rotor_speeds_sq, dtype=float), thrust_saturated=bool(msg.thrust_saturated))


# --- TrajectoryReference and ReferenceHorizon -----------------------------------------------------------

def points_array(samples) -> np.ndarray:
    """``(n, 10)`` rows ``[time_s, position(3), velocity(3), acceleration(3)]`` of ``preview_samples`` output."""
    points = np.empty((len(samples), POINT_FLOATS))
    for row, (time_s, position, velocity, acceleration) in zip(points, samples, strict=True):
        row[0] = time_s
        row[1:4] = position
        row[4:7] = velocity
        row[7:10] = acceleration
    return points


def points_from_messages(points) -> np.ndarray:
    """The :func:`points_array` rows of TrajectoryPoint messages."""
    return np.array([[p.time_s, *_vec(p.position), *_vec(p.velocity), *_vec(p.acceleration)] for p in points],
                    dtype=float).reshape(-1, POINT_FLOATS)


def encode_reference(tick: int, stamp_ns: int, point: np.ndarray, frame_id: str) -> bytes:
    """The serialized TrajectoryReference of one ``[time_s, position, velocity, acceleration]`` row."""
    return b"".join((_header(stamp_ns, frame_id), _TICK.pack(int(tick)),
                     np.asarray(point, dtype="<f8").tobytes()))


def read_reference(data: bytes) -> tuple[int, np.ndarray]:
    """``(tick, point)`` of serialized TrajectoryReference bytes (``point`` as in :func:`points_array`)."""
    offset = _body_offset(data)
    if offset is None or len(data) != offset + _TICK.size + 8 * POINT_FLOATS:
        msg = _deserialize(data, "TrajectoryReference")
        return int(msg.tick), points_from_messages([msg.point])[0]
    point = np.frombuffer(data, "<f8", POINT_FLOATS, offset + _TICK.size).astype(float)
    return _TICK.unpack_from(data, offset)[0], point


def encode_horizon(tick: int, stamp_ns: int, dt_s: float, points: np.ndarray, frame_id: str) -> bytes:
    """The serialized ReferenceHorizon of ``(n, 10)`` point rows (:func:`points_array`)."""
    head = _header(stamp_ns, frame_id) + _TICK_AND_DT.pack(int(tick), float(dt_s), len(points))
    if len(points) == 0:  # CDR pads only before an element that follows
        return head
    return b"".join((head, b"\x00" * (_aligned(len(head), 8) - len(head)),
                     np.ascontiguousarray(points, dtype="<f8").tobytes()))


def read_spaced_horizon(data: bytes) -> tuple[int, float, np.ndarray]:
    """``(tick, dt_s, points)`` of serialized ReferenceHorizon bytes: ``points`` is a new ``(n, 10)`` array, spaced
    ``dt_s`` (s), which an outer loop checks against its own."""
    offset = _body_offset(data)
    if offset is not None and len(data) >= offset + _TICK_AND_DT.size:
        tick, dt_s, count = _TICK_AND_DT.unpack_from(data, offset)
        start = _aligned(offset + _TICK_AND_DT.size, 8)
        if len(data) == (start + 8 * POINT_FLOATS * count if count else offset + _TICK_AND_DT.size):
            points = np.frombuffer(data, "<f8", POINT_FLOATS * count, start) if count else np.empty(0)
            return tick, dt_s, points.astype(float).reshape(count, POINT_FLOATS)
    msg = _deserialize(data, "ReferenceHorizon")
    return int(msg.tick), float(msg.dt_s), points_from_messages(msg.points)


# --- ControlInputs --------------------------------------------------------------------------------------

def encode_inputs(inputs, rotor_speeds_sq, tick: int, stamp_ns: int, frame_id: str) -> bytes:
    """The serialized ControlInputs of ``U1-U4`` and the rotor speeds squared that realise them."""
    floats = np.empty(8)
    floats[:4] = inputs
    floats[4:] = rotor_speeds_sq
    return b"".join((_header(stamp_ns, frame_id), _TICK.pack(int(tick)), floats.astype("<f8", copy=False).tobytes()))


def read_inputs(data: bytes) -> tuple[int, np.ndarray]:
    """``(tick, [U1, U2, U3, U4])`` of serialized ControlInputs bytes, unchecked (sim_node's
    :class:`~quadpend_sim.guards.CommandGuard` validates them, as it does in the headless runner)."""
    offset = _body_offset(data)
    if offset is None or len(data) != offset + _TICK.size + 8 * 8:
        msg = _deserialize(data, "ControlInputs")
        values = (msg.thrust_n, msg.roll_torque_n_m, msg.pitch_torque_n_m, msg.yaw_torque_n_m)
        return int(msg.tick), np.array(values, dtype=float)
    return _TICK.unpack_from(data, offset)[0], np.frombuffer(data, "<f8", 4, offset + _TICK.size).astype(float)


# --- AttitudeSetpoint -----------------------------------------------------------------------------------

_SETPOINT_HEAD = struct.Struct("<Q4d?7x")  # tick, thrust, roll, pitch, yaw, has_z_reference (+ padding to 8)
#: AttitudeSetpoint fields after ``tick``, in the message's order
SETPOINT_FIELDS = ("thrust_n", "roll_rad", "pitch_rad", "yaw_rad", "has_z_reference", "z_ref_m", "z_rate_ref_m_s",
                   "z_accel_ref_m_s2")
_SETPOINT_TAIL = struct.Struct("<3d")


def encode_setpoint(setpoint, tick: int, stamp_ns: int, frame_id: str) -> bytes:
    """The serialized AttitudeSetpoint of a setpoint with the attributes :data:`SETPOINT_FIELDS`
    (``quadpend_control.controllers.setpoint.AttitudeSetpoint``)."""
    return b"".join((
        _header(stamp_ns, frame_id),
        _SETPOINT_HEAD.pack(int(tick), setpoint.thrust_n, setpoint.roll_rad, setpoint.pitch_rad, setpoint.yaw_rad,
                            bool(setpoint.has_z_reference)),
        _SETPOINT_TAIL.pack(setpoint.z_ref_m, setpoint.z_rate_ref_m_s, setpoint.z_accel_ref_m_s2),
    ))


def read_setpoint(data: bytes) -> tuple[int, dict]:
    """``(tick, fields)`` of serialized AttitudeSetpoint bytes: a dict of :data:`SETPOINT_FIELDS`, unchecked."""
    offset = _body_offset(data)
    if offset is None or len(data) != offset + _SETPOINT_HEAD.size + _SETPOINT_TAIL.size:
        msg = _deserialize(data, "AttitudeSetpoint")
        return int(msg.tick), {name: getattr(msg, name) for name in SETPOINT_FIELDS}
    tick, *head = _SETPOINT_HEAD.unpack_from(data, offset)
    tail = _SETPOINT_TAIL.unpack_from(data, offset + _SETPOINT_HEAD.size)
    return tick, dict(zip(SETPOINT_FIELDS, (*head, *tail), strict=True))


# --- the outer loop's solve outputs (once per solve) ----------------------------------------------------

class _CdrWriter:
    """Little-endian CDR (XCDR1) bytes, field by field, each aligned to its size from the payload start."""

    def __init__(self) -> None:
        self.parts: list[bytes] = [CDR_LE]
        self.size = len(CDR_LE)

    def _put(self, alignment: int, data: bytes) -> None:
        padding = _aligned(self.size, alignment) - self.size
        if padding:
            self.parts.append(b"\x00" * padding)
        self.parts.append(data)
        self.size += padding + len(data)

    def header(self, stamp_ns: int, frame_id: str) -> None:
        self._put(4, struct.pack("<iI", stamp_ns // _NS_PER_S, stamp_ns % _NS_PER_S))
        self.string(frame_id)

    def string(self, text: str) -> None:
        data = text.encode() + b"\x00"
        self._put(4, struct.pack("<I", len(data)) + data)

    def pack(self, alignment: int, fmt: str, *values) -> None:
        self._put(alignment, struct.pack("<" + fmt, *values))

    def doubles(self, values, sequence: bool) -> None:
        """A float64 array field, with its uint32 length first when it is a sequence (``float64[]``)."""
        data = np.ascontiguousarray(values, dtype="<f8").tobytes()
        if sequence:
            self.pack(4, "I", len(data) // 8)
        if data:  # an empty sequence is its length alone, unpadded (Fast CDR, Cyclone DDS)
            self._put(8, data)

    def getvalue(self) -> bytes:
        return b"".join(self.parts)


def encode_path(points: np.ndarray, stamp_ns: int, frame_id: str) -> bytes:
    """The serialized nav_msgs/Path through ``points`` (n x 3), each pose stamped like the path, orientation
    the identity (what ``adapters.path_msg`` builds)."""
    writer = _CdrWriter()
    writer.header(stamp_ns, frame_id)
    writer.pack(4, "I", len(points))
    for x, y, z in np.asarray(points, dtype=float):
        writer.header(stamp_ns, frame_id)
        writer.pack(8, "7d", x, y, z, 0.0, 0.0, 0.0, 1.0)
    return writer.getvalue()


_MPC_TIMES = struct.Struct("<Q2d")  # tick, solve_time_s, step_time_s
_MPC_STATUS = struct.Struct("<iI")  # solver_status_code, iterations (after the solver_status string)


def read_mpc_timing(data: bytes) -> tuple[int, int, float, float, int]:
    """``(tick, stamp_ns, solve_time_s, step_time_s, iterations)`` of serialized MpcDiagnostics bytes, read
    without its arrays (the live view's MPC plot, once per solve)."""
    offset = _body_offset(data)
    status_at = None if offset is None else _aligned(offset + _MPC_TIMES.size, 4)
    if status_at is not None and status_at + 4 <= len(data):
        tick, solve_time_s, step_time_s = _MPC_TIMES.unpack_from(data, offset)
        (status_length,) = struct.unpack_from("<I", data, status_at)
        counts_at = _aligned(status_at + 4 + status_length, 4)
        if counts_at + _MPC_STATUS.size <= len(data):
            _, iterations = _MPC_STATUS.unpack_from(data, counts_at)
            return tick, _stamp_and_frame(data)[0], solve_time_s, step_time_s, iterations
    msg = _deserialize(data, "MpcDiagnostics")
    return int(msg.tick), _message_stamp_ns(msg), msg.solve_time_s, msg.step_time_s, int(msg.iterations)


def encode_mpc_diagnostics(*, tick: int, stamp_ns: int, frame_id: str, solve_time_s: float, step_time_s: float,
                           solver_status: str, solver_status_code: int, iterations: int, cost: float,
                           used_fallback: bool, failures: int, estimator_nis: float, horizon_steps: int,
                           estimated_state, predicted_states, planned_inputs) -> bytes:
    """The serialized quadpend_msgs/MpcDiagnostics of one solve, its fields in the message's order."""
    if np.size(estimated_state) != 8:  # float64[8]: another length would shift every field after it
        raise ValueError(f"estimated_state must have 8 values, got {np.size(estimated_state)}")
    writer = _CdrWriter()
    writer.header(stamp_ns, frame_id)
    writer.pack(8, "Q2d", int(tick), solve_time_s, step_time_s)
    writer.string(solver_status)
    writer.pack(4, "iI", int(solver_status_code), int(iterations))
    writer.pack(8, "d?", cost, bool(used_fallback))
    writer.pack(4, "I", int(failures))
    writer.pack(8, "d", estimator_nis)
    writer.pack(4, "I", int(horizon_steps))
    writer.doubles(estimated_state, sequence=False)
    writer.doubles(np.ravel(predicted_states), sequence=True)
    writer.doubles(np.ravel(planned_inputs), sequence=True)
    return writer.getvalue()

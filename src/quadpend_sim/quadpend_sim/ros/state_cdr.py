"""quadpend_msgs/VehicleState as serialized bytes, written and read without rclpy's message conversion.

Every tick sim_node publishes a VehicleState on ``state`` and ``measurement``, and trajectory_node, the outer
loop and the inner loop take it. rclpy converts a nested message field by field, into and out of Python
objects: building and publishing one costs about 75 µs, taking one about 55 µs (docs/performance.md,
"VehicleState on the wire"). After its ``frame_id`` the message has a fixed size, so one header and one
block of float64 give the same bytes. rclpy publishes ``bytes`` as they are, and a ``raw=True``
subscription hands them over unconverted; every other subscriber (a recorder, ``ros2 topic echo``) sees an
ordinary VehicleState.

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
#: float64 fields after ``tick``, in the message's order
WIRE_FLOATS = 38
#: wire order: position, velocity, attitude, body_rates, pendulum_angles, pendulum_rates (then the plant
#: outputs); the 16-element state is position, attitude, pendulum angles, velocity, body rates, pendulum rates
STATE_FROM_WIRE = np.array([0, 1, 2, 6, 7, 8, 12, 13, 3, 4, 5, 9, 10, 11, 14, 15])
WIRE_FROM_STATE = np.argsort(STATE_FROM_WIRE)


class WireState(NamedTuple):
    """Every field of a VehicleState, as arrays (``outputs`` in the message's order after the state)."""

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


def _tick_offset(frame_length: int) -> int:
    """Offset of ``tick`` in the bytes: after the frame_id, aligned to 8 from the payload start (byte 4)."""
    end = _STAMP_AND_FRAME.size + frame_length
    return end + (-(end - 4)) % 8


def encode(state: np.ndarray, tick: int, stamp_ns: int, *, mass1_position, mass2_position,
           link1_force_on_quadrotor, link2_force_on_mass2, tension1_n: float, tension2_n: float, applied_inputs,
           rotor_speeds_sq, thrust_saturated: bool, frame_id: str) -> bytes:
    """The serialized VehicleState that ``adapters.state_to_msg`` with the same arguments would publish
    (the stamp given as integer nanoseconds)."""
    frame = frame_id.encode() + b"\x00"
    head = _STAMP_AND_FRAME.pack(CDR_LE, stamp_ns // 1_000_000_000, stamp_ns % 1_000_000_000, len(frame))
    padding = b"\x00" * (_tick_offset(len(frame)) - len(head) - len(frame))
    floats = np.empty(WIRE_FLOATS)
    floats[:16] = state[WIRE_FROM_STATE]
    floats[16:19] = mass1_position
    floats[19:22] = mass2_position
    floats[22:25] = link1_force_on_quadrotor
    floats[25:28] = link2_force_on_mass2
    floats[28] = tension1_n
    floats[29] = tension2_n
    floats[30:34] = applied_inputs
    floats[34:38] = rotor_speeds_sq
    return b"".join((head, frame, padding, _TICK.pack(int(tick)), floats.astype("<f8", copy=False).tobytes(),
                     b"\x01" if thrust_saturated else b"\x00"))


def _layout(data: bytes) -> tuple[int, int] | None:
    """(tick offset, frame_id length) of little-endian CDR bytes of the right size; None otherwise."""
    if data[:4] != CDR_LE or len(data) < _STAMP_AND_FRAME.size:
        return None
    frame_length = _STAMP_AND_FRAME.unpack_from(data)[3]
    offset = _tick_offset(frame_length)
    if len(data) != offset + _TICK.size + 8 * WIRE_FLOATS + 1:
        return None
    return offset, frame_length


def read_tick(data: bytes) -> int:
    """The ``tick`` of serialized VehicleState bytes."""
    layout = _layout(data)
    if layout is None:
        return int(_deserialize(data).tick)
    return _TICK.unpack_from(data, layout[0])[0]


def read_state(data: bytes) -> tuple[int, np.ndarray]:
    """``(tick, state)`` of serialized VehicleState bytes; ``state`` is a new 16-element array."""
    layout = _layout(data)
    if layout is None:
        wire = decode(data)
        return wire.tick, wire.state
    offset = layout[0]
    floats = np.frombuffer(data, "<f8", 16, offset + _TICK.size)
    return _TICK.unpack_from(data, offset)[0], floats[STATE_FROM_WIRE].astype(float)


def decode(data: bytes) -> WireState:
    """Every field of serialized VehicleState bytes."""
    layout = _layout(data)
    if layout is None:
        return _from_message(_deserialize(data))
    offset, frame_length = layout
    _, sec, nanosec, _ = _STAMP_AND_FRAME.unpack_from(data)
    frame_id = data[_STAMP_AND_FRAME.size:_STAMP_AND_FRAME.size + frame_length - 1].decode()
    floats = np.frombuffer(data, "<f8", WIRE_FLOATS, offset + _TICK.size).astype(float)
    return WireState(
        tick=_TICK.unpack_from(data, offset)[0], stamp_ns=sec * 1_000_000_000 + nanosec, frame_id=frame_id,
        state=floats[STATE_FROM_WIRE], mass1_position=floats[16:19], mass2_position=floats[19:22],
        link1_force_on_quadrotor=floats[22:25], link2_force_on_mass2=floats[25:28], tension1_n=float(floats[28]),
        tension2_n=float(floats[29]), applied_inputs=floats[30:34], rotor_speeds_sq=floats[34:38],
        thrust_saturated=data[-1] != 0)


def _deserialize(data: bytes):
    from quadpend_msgs.msg import VehicleState
    from rclpy.serialization import deserialize_message

    return deserialize_message(data, VehicleState)


def _from_message(msg) -> WireState:
    def vec(v) -> np.ndarray:
        return np.array([v.x, v.y, v.z])

    state = np.concatenate([vec(msg.position), vec(msg.attitude), msg.pendulum_angles, vec(msg.velocity),
                            vec(msg.body_rates), msg.pendulum_rates])
    return WireState(
        tick=int(msg.tick), stamp_ns=msg.header.stamp.sec * 1_000_000_000 + msg.header.stamp.nanosec,
        frame_id=msg.header.frame_id, state=state, mass1_position=vec(msg.mass1_position),
        mass2_position=vec(msg.mass2_position), link1_force_on_quadrotor=vec(msg.link1_force_on_quadrotor),
        link2_force_on_mass2=vec(msg.link2_force_on_mass2), tension1_n=float(msg.tension1_n),
        tension2_n=float(msg.tension2_n), applied_inputs=np.array(msg.applied_inputs, dtype=float),
        rotor_speeds_sq=np.array(msg.rotor_speeds_sq, dtype=float), thrust_saturated=bool(msg.thrust_saturated))

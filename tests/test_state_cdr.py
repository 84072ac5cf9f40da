"""VehicleState bytes written and read without rclpy's conversion (quadpend_sim.ros.state_cdr), checked
against rclpy's own serializer both ways."""

from __future__ import annotations

import struct

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

rclpy = pytest.importorskip("rclpy")

from quadpend_msgs.msg import VehicleState  # noqa: E402
from rclpy.serialization import deserialize_message, serialize_message  # noqa: E402

from quadpend_sim.ros import adapters as ra  # noqa: E402
from quadpend_sim.ros import state_cdr  # noqa: E402

TICK_NS = 10_000_000
finite = st.floats(allow_nan=False, allow_infinity=False, width=64)


def _fields(outputs: np.ndarray, saturated: bool, frame_id: str) -> dict:
    return dict(mass1_position=outputs[0:3], mass2_position=outputs[3:6], link1_force_on_quadrotor=outputs[6:9],
                link2_force_on_mass2=outputs[9:12], tension1_n=outputs[12], tension2_n=outputs[13],
                applied_inputs=outputs[14:18], rotor_speeds_sq=outputs[18:22], thrust_saturated=saturated,
                frame_id=frame_id)


@settings(max_examples=200, deadline=None)
@given(state=st.lists(finite, min_size=16, max_size=16), outputs=st.lists(finite, min_size=22, max_size=22),
       tick=st.integers(0, 2**31), saturated=st.booleans(),
       frame_id=st.text(st.characters(min_codepoint=33, max_codepoint=126), max_size=12))
def test_encoded_bytes_are_the_message_rclpy_would_publish_and_read_back_exactly(state, outputs, tick, saturated,
                                                                                 frame_id):
    state, outputs = np.array(state), np.array(outputs)
    fields = _fields(outputs, saturated, frame_id)
    expected = ra.state_to_msg(state, tick, ra.tick_stamp(tick, TICK_NS), **fields)
    data = state_cdr.encode(state, tick, tick * TICK_NS, **fields)
    assert deserialize_message(data, VehicleState) == expected
    rclpy_bytes = serialize_message(expected)
    assert len(data) == len(rclpy_bytes)  # the same layout (padding bytes may differ: rclpy leaves them unset)
    for raw in (data, rclpy_bytes):
        assert state_cdr.read_tick(raw) == tick
        read_tick, read = state_cdr.read_state(raw)
        assert read_tick == tick and read.tobytes() == state.tobytes()  # bit for bit, signed zeros too
        wire = state_cdr.decode(raw)
        assert (wire.tick, wire.stamp_ns, wire.frame_id, wire.thrust_saturated) == (
            tick, tick * TICK_NS, frame_id, saturated)
        np.testing.assert_array_equal(wire.state, state)
        np.testing.assert_array_equal(
            np.concatenate([wire.mass1_position, wire.mass2_position, wire.link1_force_on_quadrotor,
                            wire.link2_force_on_mass2, [wire.tension1_n, wire.tension2_n], wire.applied_inputs,
                            wire.rotor_speeds_sq]), outputs)


def test_non_finite_values_travel_unchanged_so_the_nodes_can_reject_them():
    state = np.zeros(16)
    state[2], state[7] = np.nan, -np.inf
    data = state_cdr.encode(state, 3, 3 * TICK_NS, **_fields(np.zeros(22), False, "world"))
    tick, read = state_cdr.read_state(data)
    assert tick == 3 and np.isnan(read[2]) and read[7] == -np.inf


def _big_endian(state: np.ndarray, tick: int) -> bytes:
    """A VehicleState in big-endian CDR (encapsulation 00 00), as another DDS implementation might send."""
    frame = b"world\x00"
    head = b"\x00\x00\x00\x00" + struct.pack(">iII", 0, tick * TICK_NS, len(frame)) + frame
    head += b"\x00" * ((-(len(head) - 4)) % 8)
    wire = np.zeros(38)
    wire[:16] = state[state_cdr.WIRE_FROM_STATE]
    return head + struct.pack(">Q", tick) + wire.astype(">f8").tobytes() + b"\x00"


def test_bytes_in_another_encapsulation_are_read_through_rclpy():
    state = np.arange(16, dtype=float) / 7.0
    data = _big_endian(state, 5)
    assert deserialize_message(data, VehicleState).tick == 5  # what rclpy makes of it
    assert state_cdr.read_tick(data) == 5
    tick, read = state_cdr.read_state(data)
    assert tick == 5 and read.tobytes() == state.tobytes()
    assert state_cdr.decode(data).frame_id == "world"

"""The per-tick messages written and read as bytes without rclpy's conversion (quadpend_sim.ros.wire),
checked against rclpy's own serializer both ways."""

from __future__ import annotations

import struct

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from rosutil import forbid_rclpy_deserializer

rclpy = pytest.importorskip("rclpy")

from rclpy.serialization import deserialize_message, serialize_message  # noqa: E402

from quadpend_msgs.msg import (  # noqa: E402
    AttitudeSetpoint,
    ControlInputs,
    ReferenceHorizon,
    TrajectoryPoint,
    TrajectoryReference,
    VehicleState,
)
from quadpend_sim.ros import adapters as ra  # noqa: E402
from quadpend_sim.ros import wire  # noqa: E402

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
    data = wire.encode_state(state, tick, tick * TICK_NS, **fields)
    assert deserialize_message(data, VehicleState) == expected
    rclpy_bytes = serialize_message(expected)
    assert len(data) == len(rclpy_bytes)  # the same layout (padding bytes may differ: rclpy leaves them unset)
    for raw in (data, rclpy_bytes):
        assert wire.read_tick(raw) == tick
        read_tick, read = wire.read_state(raw)
        assert read_tick == tick and read.tobytes() == state.tobytes()  # bit for bit, signed zeros too
        decoded = wire.decode_state(raw)
        assert (decoded.tick, decoded.stamp_ns, decoded.frame_id, decoded.thrust_saturated) == (
            tick, tick * TICK_NS, frame_id, saturated)
        np.testing.assert_array_equal(decoded.state, state)
        np.testing.assert_array_equal(
            np.concatenate([decoded.mass1_position, decoded.mass2_position, decoded.link1_force_on_quadrotor,
                            decoded.link2_force_on_mass2, [decoded.tension1_n, decoded.tension2_n],
                            decoded.applied_inputs,
                            decoded.rotor_speeds_sq]), outputs)
        with pytest.MonkeyPatch.context() as patch:
            forbid_rclpy_deserializer(patch)
            values_tick, values_stamp_ns, values = wire.read_state_values(raw)
        assert (values_tick, values_stamp_ns) == (tick, tick * TICK_NS)
        assert all(type(v) is float for v in values)
        assert np.array(values).tobytes() == np.concatenate([state[wire.WIRE_FROM_STATE], outputs]).tobytes()


def test_non_finite_values_travel_unchanged_so_the_nodes_can_reject_them():
    state = np.zeros(16)
    state[2], state[7] = np.nan, -np.inf
    data = wire.encode_state(state, 3, 3 * TICK_NS, **_fields(np.zeros(22), False, "world"))
    tick, read = wire.read_state(data)
    assert tick == 3 and np.isnan(read[2]) and read[7] == -np.inf


@pytest.mark.parametrize("padding", [0, 3])
@pytest.mark.parametrize("saturated", [False, True])
def test_a_vehicle_state_padded_to_a_multiple_of_4_is_read_without_rclpy(padding, saturated, monkeypatch):
    """Fast DDS hands another process the VehicleState payload (341 bytes, ending with a bool) padded to a
    multiple of 4: the padding is not part of the message, and the bool is read where it is
    (``tests/test_workspace.py`` takes such a payload from another process)."""
    state = np.arange(16, dtype=float) / 3.0
    outputs = np.arange(22, dtype=float) + 0.5
    data = wire.encode_state(state, 9, 9 * TICK_NS, **_fields(outputs, saturated, "world"))
    padded = data + b"\x00" * padding
    assert deserialize_message(padded, VehicleState).thrust_saturated == saturated  # rclpy reads it the same
    forbid_rclpy_deserializer(monkeypatch)
    assert wire.read_tick(padded) == 9
    tick, read = wire.read_state(padded)
    assert tick == 9 and read.tobytes() == state.tobytes()
    decoded = wire.decode_state(padded)
    assert decoded.thrust_saturated == saturated and decoded.tension2_n == outputs[13]
    assert wire.read_state_values(padded)[2][16 + 13] == outputs[13]


def _big_endian(state: np.ndarray, tick: int) -> bytes:
    """A VehicleState in big-endian CDR (encapsulation 00 00), as another DDS implementation might send."""
    frame = b"world\x00"
    head = b"\x00\x00\x00\x00" + struct.pack(">iII", 0, tick * TICK_NS, len(frame)) + frame
    head += b"\x00" * ((-(len(head) - 4)) % 8)
    floats = np.zeros(38)
    floats[:16] = state[wire.WIRE_FROM_STATE]
    return head + struct.pack(">Q", tick) + floats.astype(">f8").tobytes() + b"\x00"


def test_bytes_in_another_encapsulation_are_read_through_rclpy():
    state = np.arange(16, dtype=float) / 7.0
    data = _big_endian(state, 5)
    assert deserialize_message(data, VehicleState).tick == 5  # what rclpy makes of it
    assert wire.read_tick(data) == 5
    tick, read = wire.read_state(data)
    assert tick == 5 and read.tobytes() == state.tobytes()
    assert wire.decode_state(data).frame_id == "world"
    values_tick, stamp_ns, values = wire.read_state_values(data)
    assert (values_tick, stamp_ns) == (5, 5 * TICK_NS) and values[:16] == tuple(state[wire.WIRE_FROM_STATE])


def _point_message(row) -> TrajectoryPoint:
    from quadpend_sim.ros import adapters as ra

    return ra.trajectory_point(row[0], row[1:4], row[4:7], row[7:10])


@settings(max_examples=200, deadline=None)
@given(rows=st.lists(st.lists(finite, min_size=10, max_size=10), max_size=12), tick=st.integers(0, 2**31),
       dt_s=finite, frame_id=st.text(st.characters(min_codepoint=33, max_codepoint=126), max_size=12))
def test_horizon_and_reference_bytes_are_what_rclpy_would_publish_and_read_back_exactly(rows, tick, dt_s,
                                                                                        frame_id):
    points = np.array(rows, dtype=float).reshape(-1, wire.POINT_FLOATS)
    stamp_ns = tick * TICK_NS
    data = wire.encode_horizon(tick, stamp_ns, dt_s, points, frame_id)
    msg = deserialize_message(data, ReferenceHorizon)
    assert (msg.tick, msg.dt_s, msg.header.frame_id) == (tick, dt_s, frame_id)
    assert (msg.header.stamp.sec, msg.header.stamp.nanosec) == divmod(stamp_ns, 1_000_000_000)
    assert msg.points == [_point_message(row) for row in points]
    assert len(serialize_message(msg)) == len(data)
    for raw in (data, serialize_message(msg)):
        read_tick, read_dt_s, read = wire.read_spaced_horizon(raw)
        assert read_tick == tick and read.shape == points.shape and read.tobytes() == points.tobytes()
        assert read_dt_s == dt_s
    if len(points):
        data = wire.encode_reference(tick, stamp_ns, points[0], frame_id)
        msg = deserialize_message(data, TrajectoryReference)
        assert (msg.tick, msg.header.frame_id, msg.point) == (tick, frame_id, _point_message(points[0]))
        for raw in (data, serialize_message(msg)):
            read_tick, read = wire.read_reference(raw)
            assert read_tick == tick and read.tobytes() == points[0].tobytes()


def test_the_horizon_rows_of_preview_samples_are_the_samples():
    from quadpend_sim.reference.preview import preview_samples
    from quadpend_sim.reference.trajectory import ParabolaTrajectory
    from quadpend_sim.settings import config
    from quadpend_sim.settings.schema import TrajectoryNodeParameters

    settings_ = TrajectoryNodeParameters.from_params(config.node_parameters(config.load_config(), "trajectory_node"))
    samples = preview_samples(ParabolaTrajectory(settings_), 3.0, 0.1, 10)
    points = wire.points_array(samples)
    for row, (time_s, position, velocity, acceleration) in zip(points, samples, strict=True):
        assert row.tolist() == [time_s, *position, *velocity, *acceleration]


@settings(max_examples=200, deadline=None)
@given(values=st.lists(finite, min_size=8, max_size=8), tick=st.integers(0, 2**31),
       frame_id=st.text(st.characters(min_codepoint=33, max_codepoint=126), max_size=12))
def test_control_inputs_bytes_are_what_rclpy_would_publish_and_read_back_exactly(values, tick, frame_id):
    data = wire.encode_inputs(values[:4], values[4:], tick, tick * TICK_NS, frame_id)
    msg = deserialize_message(data, ControlInputs)
    assert (msg.tick, msg.header.frame_id) == (tick, frame_id)
    assert [msg.thrust_n, msg.roll_torque_n_m, msg.pitch_torque_n_m, msg.yaw_torque_n_m] == values[:4]
    assert list(msg.rotor_speeds_sq) == values[4:]
    assert len(serialize_message(msg)) == len(data)
    for raw in (data, serialize_message(msg)):
        read_tick, inputs = wire.read_inputs(raw)
        assert read_tick == tick and inputs.tolist() == values[:4]


@settings(max_examples=200, deadline=None)
@given(values=st.lists(finite, min_size=7, max_size=7), has_z=st.booleans(), tick=st.integers(0, 2**31),
       frame_id=st.text(st.characters(min_codepoint=33, max_codepoint=126), max_size=12))
def test_attitude_setpoint_bytes_are_what_rclpy_would_publish_and_read_back_exactly(values, has_z, tick, frame_id):
    from quadpend_control.controllers.setpoint import AttitudeSetpoint as Setpoint

    fields = dict(zip(("thrust_n", "roll_rad", "pitch_rad", "yaw_rad", "z_ref_m", "z_rate_ref_m_s",
                       "z_accel_ref_m_s2"), values, strict=True), has_z_reference=has_z)
    data = wire.encode_setpoint(Setpoint(**fields), tick, tick * TICK_NS, frame_id)
    msg = deserialize_message(data, AttitudeSetpoint)
    assert (msg.tick, msg.header.frame_id) == (tick, frame_id)
    assert {name: getattr(msg, name) for name in wire.SETPOINT_FIELDS} == fields
    assert len(serialize_message(msg)) == len(data)
    for raw in (data, serialize_message(msg)):
        assert wire.read_setpoint(raw) == (tick, fields)


@settings(max_examples=100, deadline=None)
@given(rows=st.integers(0, 12), seed=st.integers(0, 2**31), tick=st.integers(0, 2**31),
       frame_id=st.text(st.characters(min_codepoint=33, max_codepoint=126), max_size=12))
def test_path_bytes_are_the_path_rclpy_would_publish(rows, seed, tick, frame_id):
    """The outer loop's predicted path (mpc/predicted_path) reads back as the message adapters.path_msg builds."""
    from nav_msgs.msg import Path

    points = np.random.default_rng(seed).normal(size=(rows, 3)) * 10.0
    data = wire.encode_path(points, tick * TICK_NS, frame_id)
    expected = ra.path_msg(points, ra.tick_stamp(tick, TICK_NS), frame_id)
    assert deserialize_message(data, Path) == expected
    assert len(data) == len(serialize_message(expected))  # rclpy leaves its padding bytes unset: not compared


@settings(max_examples=100, deadline=None)
@given(steps=st.integers(0, 12), predicted_rows=st.integers(0, 13), seed=st.integers(0, 2**31),
       tick=st.integers(0, 2**31),
       status=st.text(st.characters(min_codepoint=33, max_codepoint=126), max_size=30),
       code=st.integers(-2**31, 2**31 - 1), counts=st.tuples(st.integers(0, 2**32 - 1), st.integers(0, 2**32 - 1)),
       fallback=st.booleans(), frame_id=st.text(st.characters(min_codepoint=33, max_codepoint=126), max_size=12))
def test_mpc_diagnostics_bytes_are_the_message_rclpy_would_publish(steps, predicted_rows, seed, tick, status, code,
                                                                   counts, fallback, frame_id):
    """Every field of quadpend_msgs/MpcDiagnostics, whatever the lengths of its strings and sequences (each
    changes the alignment of the fields after it; an empty sequence has no padding after its length)."""
    from quadpend_msgs.msg import MpcDiagnostics

    rng = np.random.default_rng(seed)
    solve_s, step_s, cost, nis = rng.normal(size=4)
    estimate, predicted = rng.normal(size=8), rng.normal(size=(predicted_rows, 8))
    planned = rng.normal(size=(steps, 3))
    data = wire.encode_mpc_diagnostics(
        tick=tick, stamp_ns=tick * TICK_NS, frame_id=frame_id, solve_time_s=solve_s, step_time_s=step_s,
        solver_status=status, solver_status_code=code, iterations=counts[0], cost=cost, used_fallback=fallback,
        failures=counts[1], estimator_nis=nis, horizon_steps=steps, estimated_state=estimate,
        predicted_states=predicted, planned_inputs=planned)
    expected = MpcDiagnostics(
        tick=tick, solve_time_s=solve_s, step_time_s=step_s, solver_status=status, solver_status_code=code,
        iterations=counts[0], cost=cost, used_fallback=fallback, failures=counts[1], estimator_nis=nis,
        horizon_steps=steps, estimated_state=estimate.tolist(), predicted_states=predicted.ravel().tolist(),
        planned_inputs=planned.ravel().tolist())
    expected.header.stamp = ra.tick_stamp(tick, TICK_NS)
    expected.header.frame_id = frame_id
    assert deserialize_message(data, MpcDiagnostics) == expected
    # the live view's reader, on the bytes above and on rclpy's own
    timing = (tick, tick * TICK_NS, solve_s, step_s, counts[0])
    with pytest.MonkeyPatch.context() as patch:
        forbid_rclpy_deserializer(patch)
        assert wire.read_mpc_timing(data) == timing
        assert wire.read_mpc_timing(serialize_message(expected)) == timing
    if predicted_rows and steps:  # rclpy pads an empty sequence's length (Fast CDR readers skip no padding there)
        assert len(data) == len(serialize_message(expected))  # rclpy leaves its padding bytes unset: not compared


def test_the_mpc_timing_is_read_without_rclpy_and_other_bytes_through_it(monkeypatch):
    """The live view reads every MPC solve's timing from the bytes (the arrays after it are not decoded); bytes in
    another encapsulation go through rclpy's deserializer, as the other readers' do."""
    from quadpend_msgs.msg import MpcDiagnostics

    message = MpcDiagnostics(tick=7, solve_time_s=0.0012, step_time_s=0.0031, solver_status="solved",
                             iterations=25, horizon_steps=10, predicted_states=[0.5] * 88, planned_inputs=[0.1] * 30)
    message.header.stamp = ra.tick_stamp(7, TICK_NS)
    data = serialize_message(message)
    big_endian = b"\x00\x00" + data[2:]  # encapsulation CDR_BE: no longer the layout the reader knows
    read_through_rclpy = []
    real = wire._deserialize
    monkeypatch.setattr(wire, "_deserialize", lambda raw, name: read_through_rclpy.append(name) or real(data, name))
    assert wire.read_mpc_timing(big_endian) == (7, 7 * TICK_NS, 0.0012, 0.0031, 25)
    assert read_through_rclpy == ["MpcDiagnostics"]
    forbid_rclpy_deserializer(monkeypatch)
    assert wire.read_mpc_timing(data) == (7, 7 * TICK_NS, 0.0012, 0.0031, 25)


def test_an_estimated_state_of_another_length_is_refused_rather_than_shifting_the_fields_after_it():
    with pytest.raises(ValueError, match="estimated_state must have 8 values, got 7"):
        wire.encode_mpc_diagnostics(
            tick=0, stamp_ns=0, frame_id="world", solve_time_s=0.0, step_time_s=0.0, solver_status="solved",
            solver_status_code=1, iterations=1, cost=0.0, used_fallback=False, failures=0, estimator_nis=0.0,
            horizon_steps=0, estimated_state=np.zeros(7), predicted_states=np.zeros((1, 8)),
            planned_inputs=np.zeros((0, 3)))

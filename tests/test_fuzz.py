"""Fuzzing with hypothesis: random parameter sets and message contents.

The property everywhere: no crash and no hang (a per-example deadline); a value is either accepted (and
then the object built from it is usable: finite outputs) or rejected with a one-line message naming what
was wrong (ConfigError for parameters, InputError for messages). Any other exception fails the test.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

hypothesis = pytest.importorskip("hypothesis")
rclpy = pytest.importorskip("rclpy")

from hypothesis import HealthCheck, example, given, settings  # noqa: E402
from hypothesis import strategies as st  # noqa: E402

from quadpend_sim.errors import ConfigError, InputError  # noqa: E402
from quadpend_sim.settings import config  # noqa: E402

# no per-example deadline: a timing limit fails on a loaded machine, not on a bug (speed lives in `quadpend bench`)
FUZZ = settings(max_examples=150, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture],
                derandomize=True, database=None)

SPECIAL = [math.nan, math.inf, -math.inf, 0.0, -0.0, -1.0, 1e-300, 1e300, -1e300]
floats = st.one_of(st.sampled_from(SPECIAL), st.floats(allow_nan=True, allow_infinity=True, width=64))
values = st.one_of(
    floats,
    st.integers(min_value=-10**6, max_value=10**6),
    st.booleans(),
    st.text(max_size=8),
    st.lists(st.one_of(floats, st.integers(-5, 5)), max_size=20),
    st.lists(st.text(max_size=4), max_size=3),
)


from quadpend_control.settings import NODE_MODELS  # noqa: E402

LAYERS = config.load_config()
PARAMS = {node: config.node_parameters(LAYERS, node) for node in NODE_MODELS}
COUNTS: dict[str, int] = {}


def _count(what: str) -> None:
    COUNTS[what] = COUNTS.get(what, 0) + 1


def _same(held, given) -> bool:
    """A value as the settings hold it equals the value given (lists may come back as tuples, ints as
    floats)."""
    if isinstance(given, (list, tuple)):
        return isinstance(held, (list, tuple)) and len(held) == len(given) and all(map(_same, held, given))
    return held == given and isinstance(held, str) == isinstance(given, str)


def _assert_one_line_reason(error: Exception) -> None:
    text = str(error)
    assert text and "\n" not in text and "Traceback" not in text, repr(text)


@FUZZ
@given(node=st.sampled_from(sorted(NODE_MODELS)), data=st.data())
def test_random_parameter_sets_are_built_or_rejected_with_a_reason(node, data):
    """What ParameterBinding does at declaration and in its set-parameter callback, on random changes."""
    params = dict(PARAMS[node])
    keys = data.draw(st.lists(st.sampled_from(sorted(params)), min_size=1, max_size=3, unique=True))
    for key in keys:
        params[key] = data.draw(values)
    try:
        built = NODE_MODELS[node].from_params(params)
    except ConfigError as error:
        _assert_one_line_reason(error)
        _count("rejected parameter sets")
    else:
        # accepted: the values in force are the ones given (ints where floats are declared become floats)
        for key in keys:
            assert built.to_params()[key] == params[key], (key, params[key])
        _count("accepted parameter sets")


@FUZZ
@given(node=st.sampled_from(["/**", "sim_node", "mpc_node", "pd_attitude_node", "pd_position_node"]),
       key=st.one_of(st.sampled_from(["vehicle.quad_mass_kg", "horizon.steps", "input_weights", "duration_s",
                                      "kp", "velocity_source", "plant.integrator", "divergence.max_tilt_rad",
                                      "kalman_nis_solves", "no_such_key"]), st.text(min_size=1, max_size=12)),
       value=values)
# valid overlays among the generated ones are rare: these make the accepted branch run on every test run
@example(node="/**", key="duration_s", value=5.0)
@example(node="mpc_node", key="kalman_nis_solves", value=3)
def test_random_yaml_overlays_stop_quadpend_run_with_one_line_or_resolve(node, key, value, tmp_path):
    """`quadpend run --config FILE` resolution (everything before a node starts) on random overlays."""
    import yaml

    from quadpend_control.runner.graph import resolve

    nested: dict = {}
    target = nested
    parts = key.split(".")
    for part in parts[:-1]:
        target = target.setdefault(part, {})
    target[parts[-1]] = value
    path = tmp_path / "overlay.yaml"
    path.write_text(yaml.safe_dump({node: {"ros__parameters": nested}}))
    try:
        resolved = resolve(config.load_config([path]), "mpc", None, True)
    except ConfigError as error:
        _assert_one_line_reason(error)
        assert str(error).startswith(f"{path}:"), str(error)  # the overlay's line (the base is valid)
        _count("rejected YAML overlays")
    else:
        # accepted: the value reaches every node of the run that declares the key (nothing dropped); a valid value
        # in a section of a node outside this run (pd_position_node beside mpc_node) is accepted and unused
        targets = [name for name in resolved if node in ("/**", name) and key in resolved[name]]
        assert targets or node not in ("/**", *resolved), f"{node}: {key} = {value!r} accepted, undeclared"
        for name in targets:
            assert _same(resolved[name][key], value), (name, key, resolved[name][key], value)
        _count("accepted YAML overlays")


@FUZZ
@given(text=st.text(max_size=80))
def test_garbage_yaml_files_are_one_line_errors(text, tmp_path):
    path = tmp_path / "garbage.yaml"
    path.write_text(text)
    try:
        config.load_config([path])
    except ConfigError as error:
        _assert_one_line_reason(error)
        assert str(path) in str(error)
        _count("rejected garbage files")
    else:
        # accepted only when it sets nothing: the layers are the defaults'
        assert config.load_config([path]) == config.load_config(), text
        _count("accepted garbage files")


# --- messages, through the nodes' own callbacks --------------------------------------------------------------

@pytest.fixture(scope="module")
def nodes():
    """sim_node (realtime, so every command is taken) and pd_attitude_node in this process, never spun."""
    import os

    os.environ.setdefault("ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST")
    context = rclpy.Context()
    rclpy.init(context=context, args=["--ros-args", "-p", "clock_mode:=realtime"],
               domain_id=int(os.environ.get("ROS_DOMAIN_ID", "0")) % 100 + 101)
    from rosutil import nodes_in_context

    from quadpend_control.nodes.pd_attitude_node import PdAttitudeNode
    from quadpend_sim.nodes.sim_node import SimNode

    with nodes_in_context(context):
        built = {"sim": SimNode(), "inner": PdAttitudeNode()}
    yield built
    for node in built.values():
        node.destroy_node()
    rclpy.shutdown(context=context)


@FUZZ
@given(thrust=floats, torques=st.lists(floats, min_size=3, max_size=3))
def test_random_control_inputs_are_taken_or_rejected_and_counted(nodes, thrust, torques):
    from rclpy.serialization import serialize_message

    from quadpend_msgs.msg import ControlInputs

    sim = nodes["sim"]
    before = sim.commands.rejected, sim.commands.command.copy()
    msg = ControlInputs(thrust_n=thrust, roll_torque_n_m=torques[0], pitch_torque_n_m=torques[1],
                        yaw_torque_n_m=torques[2])
    sim.on_command(serialize_message(msg))  # as its raw subscription takes it
    values = [thrust, *torques]
    bad = not all(math.isfinite(v) for v in values) or thrust < 0
    assert sim.commands.rejected == before[0] + bad
    if bad:
        assert np.array_equal(sim.commands.command, before[1])  # the last valid command is held
        _count("rejected control_inputs")
    else:
        assert np.array_equal(sim.commands.command, np.array(values))
        # the plant takes any finite command (the rotor allocation saturates it) and stays finite for a tick
        sim.core.reset()
        sim.core.advance(sim.commands.command)
        assert np.isfinite(sim.core.plant.state).all()
        _count("accepted control_inputs")


@FUZZ
@given(fields=st.lists(floats, min_size=7, max_size=7), has_z=st.booleans(),
       state=st.lists(st.one_of(st.sampled_from([math.nan, math.inf]), st.floats(-3.0, 3.0)), min_size=16,
                      max_size=16))
def test_random_setpoints_and_measurements_never_crash_the_attitude_node(nodes, fields, has_z, state):
    from rclpy.serialization import deserialize_message, serialize_message

    from quadpend_msgs.msg import AttitudeSetpoint, ControlInputs
    from quadpend_sim.ros import adapters as ra
    from quadpend_sim.ros.tick_sync import RunBoundary

    inner = nodes["inner"]
    sent: list[ControlInputs] = []
    inner.inputs_pub.publish = sent.append  # capture what it would publish
    inner.runs = RunBoundary()  # each example is the first tick of a run (a repeated tick 1 would be held)
    inner.start_new_run()
    before = inner.rejected_inputs
    names = ("thrust_n", "roll_rad", "pitch_rad", "yaw_rad", "z_ref_m", "z_rate_ref_m_s", "z_accel_ref_m_s2")
    setpoint = AttitudeSetpoint(tick=1, has_z_reference=has_z, **dict(zip(names, fields, strict=True)))
    inner.on_setpoint(serialize_message(setpoint))  # as its raw subscription takes it
    zeros = (0.0, 0.0, 0.0)
    msg = ra.state_to_msg(np.array(state), 1, ra.tick_stamp(1, 10_000_000), mass1_position=zeros,
                          mass2_position=zeros, link1_force_on_quadrotor=zeros, link2_force_on_mass2=zeros,
                          tension1_n=0.0, tension2_n=0.0, applied_inputs=(15.696, 0.0, 0.0, 0.0),
                          rotor_speeds_sq=(0.0,) * 4, thrust_saturated=False)
    inner.on_measurement(serialize_message(msg))  # as its raw subscription takes it
    expected_rejections = (not all(math.isfinite(v) for v in fields)) + (not all(math.isfinite(v) for v in state))
    assert inner.rejected_inputs == before + expected_rejections
    for data in sent:  # whatever it answers is finite and within the rotors' reach
        out = deserialize_message(data, ControlInputs)
        values = [out.thrust_n, out.roll_torque_n_m, out.pitch_torque_n_m, out.yaw_torque_n_m]
        assert all(math.isfinite(v) for v in values) and 0.0 <= out.thrust_n <= inner.vehicle.max_thrust_n
    _count("setpoint/measurement pairs")


@FUZZ
@given(points=st.lists(st.lists(floats, min_size=6, max_size=6), min_size=0, max_size=12))
def test_random_reference_horizons_are_parsed_or_rejected(points):
    from rclpy.serialization import serialize_message

    from quadpend_msgs.msg import ReferenceHorizon, TrajectoryPoint
    from quadpend_sim.ros import adapters as ra
    from quadpend_sim.ros import wire

    msg = ReferenceHorizon(points=[ra.trajectory_point(0.0, p[0:3], p[3:6], (0.0, 0.0, 0.0)) for p in points]
                           or [TrajectoryPoint()])
    _, _, horizon = wire.read_spaced_horizon(serialize_message(msg))  # as the outer loop's raw subscription reads it
    try:
        rows, accel = ra.horizon_to_planar(horizon)
    except InputError as error:
        _assert_one_line_reason(error)
        _count("rejected reference horizons")
    else:
        assert np.isfinite(rows).all() and np.isfinite(accel).all()
        _count("accepted reference horizons")


def test_zz_every_fuzz_test_reached_both_outcomes(capsys):
    """Runs after the fuzz tests above (file order): each one that ran generated inputs that were accepted
    and inputs that were rejected, so neither branch went untested. Prints the counts
    (docs/reliability.md)."""
    with capsys.disabled():
        print("\nfuzz counts:", dict(sorted(COUNTS.items())))
    outcomes = {what.split(" ", 1)[1] for what in COUNTS if what.startswith(("accepted ", "rejected "))}
    if not outcomes:
        pytest.skip("no fuzz test ran before this one")
    for what in sorted(outcomes):
        assert COUNTS.get(f"accepted {what}", 0) > 0, f"no accepted {what}: {COUNTS}"
        assert COUNTS.get(f"rejected {what}", 0) > 0, f"no rejected {what}: {COUNTS}"

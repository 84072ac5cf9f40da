"""Single nodes as subprocesses: the trajectory service, and sim_node rejecting bad commands."""

from __future__ import annotations

import math

import pytest
from conftest import installed_executable
from rosutil import running, wait_for

rclpy = pytest.importorskip("rclpy")

pytestmark = pytest.mark.ros
_exe = installed_executable


def test_trajectory_service_samples_the_parabola_and_rejects_nan(ros_env, context):
    from quadpend_msgs.srv import SampleTrajectory

    node = rclpy.create_node("service_test", context=context)
    executor = rclpy.executors.SingleThreadedExecutor(context=context)
    executor.add_node(node)
    client = node.create_client(SampleTrajectory, "sample_trajectory")
    with running([_exe("quadpend_sim", "trajectory_node")], ros_env):
        assert client.wait_for_service(timeout_sec=30.0)
        future = client.call_async(SampleTrajectory.Request(times_s=[0.0, 6.0, 12.0, 20.0]))
        executor.spin_until_future_complete(future, timeout_sec=10.0)
        response = future.result()
        assert response.success
        for point in response.points:
            x, z = point.position.x, point.position.z
            assert z == pytest.approx(2 * x - 0.066 * x * x, abs=1e-12)
        apex = 2.0 / (2 * 0.066)
        assert response.points[0].position.x == 0.0
        assert response.points[2].position.x == pytest.approx(apex, abs=1e-9)  # the apex at 12 s
        assert response.points[3].position.x == pytest.approx(apex, abs=1e-9)  # hold until 32 s
        future = client.call_async(SampleTrajectory.Request(times_s=[1.0, math.nan]))
        executor.spin_until_future_complete(future, timeout_sec=10.0)
        bad = future.result()
        assert not bad.success and bad.message == "times_s must be finite, got nan"


def test_sim_node_rejects_nan_commands_and_keeps_integrating(ros_env, context):
    from quadpend_msgs.msg import ControlInputs, VehicleState
    from quadpend_sim.ros.qos import STREAM_QOS

    node = rclpy.create_node("sim_test", context=context)
    executor = rclpy.executors.SingleThreadedExecutor(context=context)
    executor.add_node(node)
    states: list[VehicleState] = []
    node.create_subscription(VehicleState, "state", states.append, STREAM_QOS)
    publisher = node.create_publisher(ControlInputs, "control_inputs", STREAM_QOS)
    cmd = [_exe("quadpend_sim", "sim_node"), "--ros-args", "-p", "clock_mode:=realtime", "-p", "duration_s:=3.0",
           "-p", "start_gate:=['control_inputs:publishers:1']"]  # this test is the only other node
    with running(cmd, ros_env) as proc:
        wait_for(lambda: publisher.get_subscription_count() > 0, 30.0, lambda: executor.spin_once(timeout_sec=0.05),
                 "sim_node to subscribe")
        hover = ControlInputs(thrust_n=15.696)
        for _ in range(20):
            publisher.publish(hover)
            executor.spin_once(timeout_sec=0.02)
        publisher.publish(ControlInputs(thrust_n=math.nan))
        wait_for(lambda: proc.poll() is not None, 30.0, lambda: executor.spin_once(timeout_sec=0.05),
                 "the 3 s realtime run to end")
        output = proc.stderr.read() + proc.stdout.read()
    assert proc.returncode == 0, output
    assert "control_inputs.thrust_n is nan; rejected" in output
    assert "1 rejected commands" in output
    assert states and all(math.isfinite(s.position.z) for s in states)
    # hover thrust holds the vehicle: it never fell more than a few millimetres
    assert min(s.position.z for s in states) > -0.05

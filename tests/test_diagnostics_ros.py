"""``/diagnostics`` over DDS: the recorder node as a process publishes its component
``ieds/recorder_node/recorder`` (hardware_id = the bag's absolute path, level, key-values) and
a plain rclpy subscriber in this process reads it; the log has no line per update."""
from __future__ import annotations

import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest
import rclpy

pytestmark = pytest.mark.ros

TORQUE = "/ieds/command/motor_torque"
NAME = "ieds/recorder_node/recorder"


def test_recorder_publishes_its_component(tmp_path: Path, ros_domain_id: int, ros_env) -> None:
    from diagnostic_msgs.msg import DiagnosticArray
    from geometry_msgs.msg import WrenchStamped
    from rclpy.context import Context
    from rclpy.executors import SingleThreadedExecutor

    from ieds_common import node as rn

    env = ros_env(ros_domain_id)
    bag = tmp_path / "diag_bag"
    log = tmp_path / "rec.log"
    args = [sys.executable, "-m", "ieds_tools.recorder_node", "--ros-args",
            "-p", f"bag_path:={bag}", "-p", f"topics:=[{TORQUE}]",
            "-p", f"expect_topics:=[{TORQUE}]", "-p", "diagnostics_period_s:=0.2",
            "-p", "ready_timeout_s:=20.0"]
    ctx = Context()
    rclpy.init(context=ctx, domain_id=int(env["ROS_DOMAIN_ID"]))
    node = rclpy.create_node("diag_probe", context=ctx)
    got: list[tuple[float, object]] = []
    node.create_subscription(DiagnosticArray, "/diagnostics",
                             lambda m: got.extend((time.monotonic(), s) for s in m.status
                                                  if s.name == NAME), rn.DIAGNOSTICS_QOS)
    pub = node.create_publisher(WrenchStamped, TORQUE, rn.COMMAND_QOS)
    ex = SingleThreadedExecutor(context=ctx)
    ex.add_node(node)
    proc = subprocess.Popen(args, env=env, stdout=open(log, "w"), stderr=subprocess.STDOUT)
    try:
        end = time.monotonic() + 60
        # publish once the recorder has subscribed (earlier messages count as lost)
        while time.monotonic() < end and not pub.get_subscription_count():
            ex.spin_once(timeout_sec=0.05)
        sent = 0
        while time.monotonic() < end:
            ex.spin_once(timeout_sec=0.02)
            m = WrenchStamped()
            m.header.stamp.sec, m.header.stamp.nanosec = 1, sent * 1_000_000
            pub.publish(m)
            sent += 1
            writing = [s for _, s in got if s.message == "writing"]
            if len(writing) >= 4 and int(dict((kv.key, kv.value)
                                              for kv in writing[-1].values)["messages"]) > 0:
                break
        assert proc.poll() is None, log.read_text()[-2000:]
        proc.send_signal(signal.SIGINT)
        assert proc.wait(30) == 0, log.read_text()[-2000:]
        end = time.monotonic() + 3
        while time.monotonic() < end and not any(s.message == "bag closed" for _, s in got):
            ex.spin_once(timeout_sec=0.05)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
        ex.shutdown()
        node.destroy_node()
        rclpy.shutdown(context=ctx)
    writing = [(t, s) for t, s in got if s.message == "writing"]
    assert len(writing) >= 4, [s.message for _, s in got]
    _, st = writing[-1]
    assert st.hardware_id == str(bag.absolute())
    assert st.level == bytes([0])                      # OK
    kv = {k.key: k.value for k in st.values}
    assert {"state", "messages", "messages_per_s", "lost_in_transport", "write_dropped",
            "bytes", "progress_s", "progress_lag_s", "last_message_age_s", "bag"} <= set(kv)
    assert kv["state"] == "writing" and int(kv["messages"]) > 0
    assert kv["lost_in_transport"] == "0" and kv["write_dropped"] == "0"
    # published at the period (0.2 s), not per message (the probe sends one every ~20 ms): on
    # average at least 0.1 s apart as received. The average, not each gap: a probe held up
    # by a loaded machine takes two periods' statuses close together (seen: 0.063 s).
    times = [t for t, _ in writing]
    span = times[-1] - times[0]
    assert len(times) - 1 <= span / 0.1 + 1, [round(b - a, 3) for a, b in zip(times, times[1:])]
    # the final status says the bag is closed
    closed = [s for _, s in got if s.message == "bag closed"]
    assert closed and {k.key: k.value for k in closed[-1].values}["state"] == "closed"
    # one log line per state change, never one per update: all OK here -> one line at most
    # (waiting -> writing), plus the node's own start and close lines
    text = log.read_text()
    assert text.count("recorder: ") <= 1, text[-2000:]
    assert "bag closed:" in text


def test_clock_qos_is_what_docs_interfaces_says(ros_domain_id: int) -> None:
    """docs/interfaces.md, QoS: the contract publishes /clock reliable keep-last 1; rclpy's time
    source (a use_sim_time node) subscribes best effort keep-last 1."""
    from rclpy.context import Context
    from rclpy.parameter import Parameter
    from rclpy.qos import ReliabilityPolicy

    from ieds_common import contract as C
    from ieds_common import node as rn

    assert (C.CLOCK_QOS.reliability, C.CLOCK_QOS.depth) == ("reliable", 1)
    ctx = Context()
    rclpy.init(context=ctx, domain_id=ros_domain_id)
    try:
        node = rclpy.create_node("clock_qos_probe", context=ctx, parameter_overrides=[
            Parameter("use_sim_time", Parameter.Type.BOOL, True)])
        pub = rclpy.create_node("clock_qos_pub", context=ctx)
        from rosgraph_msgs.msg import Clock

        pub.create_publisher(Clock, C.CLOCK, rn.CLOCK_QOS)
        end = time.monotonic() + 10
        subs = []
        while time.monotonic() < end and not subs:
            subs = [i for i in pub.get_subscriptions_info_by_topic(C.CLOCK)
                    if i.node_name == "clock_qos_probe"]
            time.sleep(0.05)
        assert subs, "the time source's /clock subscription never showed up"
        assert subs[0].qos_profile.reliability == ReliabilityPolicy.BEST_EFFORT
        pubs = node.get_publishers_info_by_topic(C.CLOCK)
        assert pubs and pubs[0].qos_profile.reliability == ReliabilityPolicy.RELIABLE
        node.destroy_node()
        pub.destroy_node()
    finally:
        rclpy.try_shutdown(context=ctx)

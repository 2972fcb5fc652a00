"""``/diagnostics`` over DDS: the recorder node as a process publishes its component
``ieds/recorder_node/recorder`` (hardware_id = the bag's absolute path, level, key-values) and
a plain rclpy subscriber in this process reads it; the log has no line per update."""
from __future__ import annotations

import itertools
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

pytestmark = pytest.mark.ros

rclpy = pytest.importorskip("rclpy")

_COUNTER = itertools.count()
TORQUE = "/ieds/command/motor_torque"
NAME = "ieds/recorder_node/recorder"


def ros_env() -> dict[str, str]:
    """LOCALHOST and a domain of this test's own (200..232)."""
    env = dict(os.environ)
    env["ROS_AUTOMATIC_DISCOVERY_RANGE"] = "LOCALHOST"
    env["ROS_DOMAIN_ID"] = str(200 + (os.getpid() * 17 + next(_COUNTER)) % 33)
    env["PYTHONUNBUFFERED"] = "1"
    return env


def test_recorder_publishes_its_component(tmp_path: Path) -> None:
    from diagnostic_msgs.msg import DiagnosticArray
    from geometry_msgs.msg import WrenchStamped
    from rclpy.context import Context
    from rclpy.executors import SingleThreadedExecutor

    from ieds_common import node as rn

    env = ros_env()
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
    # published at the period (0.2 s), not per message: spacing of the periodic statuses
    times = [t for t, _ in writing]
    gaps = [b - a for a, b in zip(times, times[1:])]
    assert min(gaps) > 0.1, gaps
    # the final status says the bag is closed
    closed = [s for _, s in got if s.message == "bag closed"]
    assert closed and {k.key: k.value for k in closed[-1].values}["state"] == "closed"
    # one log line per state change, never one per update: all OK here -> one line at most
    # (waiting -> writing), plus the node's own start and close lines
    text = log.read_text()
    assert text.count("recorder: ") <= 1, text[-2000:]
    assert "bag closed:" in text

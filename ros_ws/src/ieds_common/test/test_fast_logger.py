"""The nodes' FastLogger writes the same rcutils records as rclpy's logger (name, severity,
message, and the caller's function, file and line in the output format) and honours the
logger's level."""
from __future__ import annotations

import os
import subprocess
import sys

CHILD = r"""
import os
import rclpy
from rclpy.logging import LoggingSeverity
from rclpy.node import Node
from ieds_common import node as rn
rclpy.init()
class N(rn.FastLogging, Node):
    pass
n = N("fastlog_test")
def caller_function():
    n.get_logger().warning("fast warning 42")
caller_function()
n.get_logger().set_level(LoggingSeverity.ERROR)
assert n.get_logger().info("hidden") is False
assert n.get_logger().error("shown error") is True
"""


def test_fast_logger_records_and_level(ros_domain_id: int) -> None:
    env = dict(os.environ, ROS_AUTOMATIC_DISCOVERY_RANGE="LOCALHOST",
               ROS_DOMAIN_ID=str(ros_domain_id),
               RCUTILS_CONSOLE_OUTPUT_FORMAT="[{severity}] [{name}] {function_name} "
                                             "{file_name}:{line_number}: {message}")
    out = subprocess.run([sys.executable, "-c", CHILD], env=env, capture_output=True,
                         text=True, timeout=60)
    assert out.returncode == 0, out.stderr
    text = out.stderr + out.stdout
    assert "[WARN] [fastlog_test] caller_function <string>:12: fast warning 42" in text, text
    assert "[ERROR] [fastlog_test]" in text and "shown error" in text
    assert "hidden" not in text

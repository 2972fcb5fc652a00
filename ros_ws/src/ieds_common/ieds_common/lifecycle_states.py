"""The primary states of a managed (lifecycle) node by the labels rclpy reports (no ROS), for
the code around the nodes: run loops, the launcher, tools."""
from __future__ import annotations

UNCONFIGURED, INACTIVE, ACTIVE, FINALIZED = "unconfigured", "inactive", "active", "finalized"

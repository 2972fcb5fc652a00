"""The process launcher behind ``ieds launch`` (the pip install of ROS 2 has no ``ros2 launch``),
in three parts: :mod:`.profiles` (what a setup is), :mod:`.options` (the run's options as
per-node parameters) and :mod:`.supervisor` (the processes).

A *profile* (``config/profiles/<name>.yaml``) lists the nodes of a setup: package, executable,
parameter files (``package:path``), an optional condition (``when: record``) and which node is
*primary* (the run ends when it exits). A node of ``kind: command`` is no ROS node but an ``ieds``
command (``executable: bench-emulator``, ``args: [...]``), started as ``python -m ieds_tools.cli
<executable> <args> <options>``; the run's options reach it as command-line options (the
two-process sim-can: the bench emulator in a process of its own, on the ``ieds_local`` bus).
:func:`run_options` turns the command-line options
(scenario, controller mode, run mode, rate, duration, bag) into per-node parameter overrides --
the same function the ROS launch file ``ieds_bringup/launch/sim.launch.py`` uses, so both start
the same thing. :class:`Launcher` then

- starts every node as a process (``python -m <module> --ros-args --params-file ...``) with
  ``ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST`` and a ``ROS_DOMAIN_ID`` of its own unless the user
  set them,
- writes each node's output to ``<log_dir>/<node>.log``, shows warnings and errors, and keeps a
  progress line on stderr from the plant's ``IEDS_PROGRESS`` lines,
- forwards SIGINT/SIGTERM to the nodes and stops them all (SIGINT, then SIGTERM, then SIGKILL),
- drives the *managed* nodes (plant_node, bridge_node: lifecycle nodes started with
  ``lifecycle.autostart: false``) through configure and activate over their ``lifecycle_msgs``
  services, as a lifecycle manager does (:mod:`ieds_tools.lifecycle_client_node`, on a thread
  of its own; the only part of the launcher that joins the ROS graph); a refused transition
  stops the run with exit code 2 and the node's reason,
- returns when the primary node exits: 0 if every node ended cleanly, otherwise the primary's
  non-zero code (or 1 when another node died first), with a message naming the node.
"""
from __future__ import annotations

from ieds_tools.errors import LaunchError
from ieds_tools.launch.options import (
    RUN_MODES,
    RunOptions,
    command_options,
    effective_mode,
    node_command,
    operating_torque,
    realtime_only,
    run_options,
)
from ieds_tools.launch.profiles import (
    EMULATOR_COMMAND,
    MANAGED_EXECUTABLES,
    NODE_KINDS,
    PROFILE_DIR,
    NodeSpec,
    Profile,
    builtin_profiles,
    load_profile,
    node_module,
    package_dirs,
    resolve_param_file,
)
from ieds_tools.launch.supervisor import (
    EXIT_TRANSITION,
    STOP_GRACE_S,
    Launcher,
    LaunchResult,
    NodeResult,
    launch,
)

__all__ = ["EMULATOR_COMMAND", "EXIT_TRANSITION", "MANAGED_EXECUTABLES", "NODE_KINDS",
           "PROFILE_DIR", "RUN_MODES", "STOP_GRACE_S", "LaunchError", "LaunchResult",
           "Launcher", "NodeResult", "NodeSpec", "Profile", "RunOptions", "builtin_profiles",
           "command_options", "effective_mode", "launch", "load_profile", "node_command",
           "node_module", "operating_torque", "package_dirs", "realtime_only",
           "resolve_param_file", "run_options"]

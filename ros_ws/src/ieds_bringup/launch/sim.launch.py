"""``ros2 launch ieds_bringup sim.launch.py``: the ``sim`` profile on a full ROS 2 install.

The nodes, executables and parameter files come from the launch profile
``ros_ws/src/ieds_tools/ieds_tools/config/profiles/sim.yaml`` and the per-run parameters from
``ieds_tools.launch.run_options`` -- the same code ``ieds launch sim`` uses, so both
start the same processes with the same parameters (tests/test_launch.py checks it). Arguments::

    scenario:=steady_3000rpm_40Nm  controller:=pd-hci  mode:=lockstep|realtime
    rate:=1000.0  duration:=2.6  record:=NAME  bag_dir:=bags

The run ends (launch shuts down) when the plant node exits. Unless they are set already,
``ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST`` and a ``ROS_DOMAIN_ID`` of its own are set.
"""
from __future__ import annotations

import os
from pathlib import Path

from launch import LaunchDescription
from launch.actions import (
    DeclareLaunchArgument,
    EmitEvent,
    OpaqueFunction,
    RegisterEventHandler,
    SetEnvironmentVariable,
)
from launch.event_handlers import OnProcessExit
from launch.events import Shutdown
from launch_ros.actions import Node

PROFILE = "sim"
ARGUMENTS = {
    "scenario": ("", "scenario name or YAML path (empty: the parameter files' settings)"),
    "controller": ("", "controller mode none | pd | hci | pd-hci (empty: controller.yaml's)"),
    "mode": ("lockstep", "lockstep | realtime"),
    "rate": ("", "loop rate [Hz] (empty: the parameter files', 1000)"),
    "duration": ("", "plant time to run [s] (empty: the scenario's)"),
    "record": ("", "bag name: record every contract topic into bag_dir/record"),
    "bag_dir": ("bags", "where record puts the bag"),
}


def share_file(ref: str) -> str:
    """``package:path`` -> the installed file (colcon share dir, else the Python package)."""
    pkg, _, rel = ref.partition(":")
    try:
        from ament_index_python.packages import get_package_share_directory

        path = Path(get_package_share_directory(pkg)) / rel
        if path.is_file():
            return str(path)
    except Exception:  # noqa: BLE001 - not in an ament index: fall back to the package
        pass
    from ieds_tools.launch import resolve_param_file

    return str(resolve_param_file(ref))


def options_from(cfg: dict) -> object:
    """RunOptions from the launch configurations."""
    from ieds_tools.launch import RunOptions

    def opt(name: str) -> str:
        return str(cfg.get(name, ARGUMENTS[name][0]) or "")

    record = opt("record")
    return RunOptions(
        scenario=opt("scenario") or None,
        controller=opt("controller") or None,
        mode=opt("mode") or "lockstep",
        rate_hz=float(opt("rate")) if opt("rate") else None,
        duration_s=float(opt("duration")) if opt("duration") else None,
        record=str(Path(opt("bag_dir") or "bags").resolve() / record) if record else None,
    )


def make_nodes(context: object, *args: object, **kwargs: object) -> list:
    """The profile's nodes for this launch's arguments (an OpaqueFunction)."""
    from ieds_tools.launch import MANAGED_EXECUTABLES, load_profile, run_options

    profile = load_profile(PROFILE)
    opts = options_from(dict(getattr(context, "launch_configurations", {})))
    overrides = run_options(opts, profile)
    actions = []
    primary = None
    for spec in profile.nodes:
        if not spec.enabled(opts.conditions()):
            continue
        params: list = [share_file(ref) for ref in spec.parameters]
        over = dict(overrides.get(spec.name) or {})
        if spec.executable in MANAGED_EXECUTABLES:
            # no lifecycle manager here (ieds launch is one): the managed nodes configure and
            # activate themselves; drive them with `ieds lifecycle` or a launch_ros
            # LifecycleNode + ChangeState events by setting this false
            over["lifecycle.autostart"] = True
        if over:
            params.append(over)
        node = Node(package=spec.package, executable=spec.executable, name=spec.name,
                    parameters=params, output="screen", emulate_tty=True)
        actions.append(node)
        if spec.name == profile.primary:
            primary = node
    if primary is not None:
        actions.append(RegisterEventHandler(OnProcessExit(
            target_action=primary,
            on_exit=[EmitEvent(event=Shutdown(reason=f"{profile.primary} exited"))])))
    return actions


def generate_launch_description() -> LaunchDescription:
    """Arguments, the LOCALHOST/domain environment, then the nodes."""
    actions: list = [DeclareLaunchArgument(name, default_value=default, description=desc)
                     for name, (default, desc) in ARGUMENTS.items()]
    if not os.environ.get("ROS_AUTOMATIC_DISCOVERY_RANGE"):
        actions.append(SetEnvironmentVariable("ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST"))
    if not os.environ.get("ROS_DOMAIN_ID"):
        from ieds_common.environment import process_domain_id

        actions.append(SetEnvironmentVariable("ROS_DOMAIN_ID", str(process_domain_id())))
    actions.append(OpaqueFunction(function=make_nodes))
    return LaunchDescription(actions)

"""What ``ieds launch`` was asked for (:class:`RunOptions`) mapped onto the nodes of a profile:
per-node parameter overrides (:func:`run_options`, the same function the ROS launch file
``ieds_bringup/launch/sim.launch.py`` uses, so both start the same thing), the run mode a
profile allows (:func:`effective_mode`) and each node's command line (:func:`node_command`).
"""
from __future__ import annotations

import os
import sys
import uuid
from collections.abc import Iterator, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import yaml

from ieds_common.paramfile import load_yaml
from ieds_controller.controller_config import CONTROLLER_MODES
from ieds_tools.errors import LaunchError
from ieds_tools.launch.profiles import (
    EMULATOR_COMMAND,
    MANAGED_EXECUTABLES,
    NodeSpec,
    Profile,
    node_module,
    resolve_param_file,
)

RUN_MODES = ("lockstep", "realtime")


@dataclass
class RunOptions:
    """What ``ieds launch`` was asked for."""

    scenario: str | None = None
    controller: str | None = None
    mode: str = "lockstep"
    rate_hz: float | None = None
    duration_s: float | None = None
    record: str | None = None          # bag directory (absolute path) or None
    parameter_set: str | None = None
    rt_priority: int | None = None     # SCHED_FIFO priority (None: default in real time
                                       # where permitted, 0: the normal scheduler)
    limits: dict[str, float] = field(default_factory=dict)   # --limit overrides of the profile
    pin_cpus: str = "auto"             # auto (lockstep: on) | on | off: see Launcher.cpu_pins
    bench_profile: str | None = None   # the bridge's (and emulator's) bench profile: a packaged
                                       # name or a path (None: the launch profile's)
    extra: dict[str, dict[str, Any]] = field(default_factory=dict)   # node -> {param: value}
    spawn: str = "auto"                # auto (lockstep: fork) | exec (a new Python per node) |
                                       # fork (from the launcher: launch.forkserver)

    def conditions(self) -> dict[str, bool]:
        return {"record": self.record is not None}


def realtime_only(profile: Profile) -> bool:
    """A profile with a bridge to a real CAN bench and no plant node (``hil``) runs in real
    time only: a bus and the hardware behind it have no lockstep. A bridge with the
    in-process bench emulator (``sim-can``) can: it ticks the emulator itself."""
    names = {n.executable for n in profile.nodes}
    if "bridge_node" not in names or "plant_node" in names:
        return False
    return not _bridge_emulated(profile.node("bridge_node"))


def effective_mode(opts: RunOptions, profile: Profile) -> tuple[str, str]:
    """The run mode to use and, when ``opts.mode`` was overridden, why (else "")."""
    if opts.mode not in RUN_MODES:
        raise LaunchError(f"--mode must be one of {', '.join(RUN_MODES)}, got {opts.mode!r}")
    if opts.mode == "lockstep" and realtime_only(profile):
        return "realtime", (f"profile {profile.name}: real time only (the CAN bus and the "
                            f"bench behind it have no lockstep); running --mode realtime")
    return opts.mode, ""


def _node_params(spec: NodeSpec) -> Iterator[Mapping[str, Any]]:
    """The ``ros__parameters`` of a node's parameter files, in their order (unreadable ones
    skipped: the node says why when it starts)."""
    for ref in spec.parameters:
        try:
            data = load_yaml(resolve_param_file(ref).read_text()) or {}
        except (LaunchError, OSError, yaml.YAMLError):
            continue
        for node in data.values() if isinstance(data, Mapping) else ():
            params = (node or {}).get("ros__parameters", {}) if isinstance(node, Mapping) else {}
            if isinstance(params, Mapping):
                yield params


def _bridge_emulated(spec: NodeSpec) -> bool:
    """Whether the bridge's parameter files enable the in-process bench emulator."""
    enabled = False
    for params in _node_params(spec):
        emu = params.get("emulator")
        if isinstance(emu, Mapping) and "enabled" in emu:
            enabled = bool(emu["enabled"])
    return enabled


def run_options(opts: RunOptions, profile: Profile) -> dict[str, dict[str, Any]]:
    """Per-node parameter overrides for ``opts`` (applied after the profile's files).

    Bench profiles (a ``bridge_node``, no ``plant_node``) run in real time whatever
    ``opts.mode`` says (:func:`effective_mode`); the bridge gets the run's duration, the
    recorder hand-shake and the CAN log beside the bag, and with the in-process emulator the
    scenario (its initial operating point and road load) and the parameter set.
    """
    mode, _ = effective_mode(opts, profile)
    if opts.controller is not None and opts.controller not in CONTROLLER_MODES:
        raise LaunchError(f"--controller must be one of {', '.join(CONTROLLER_MODES)}, "
                          f"got {opts.controller!r}")
    names = {n.name for n in profile.nodes if n.enabled(opts.conditions())}
    out: dict[str, dict[str, Any]] = {n: {} for n in names}
    plant, ctrl, rec = (out.get("plant_node"), out.get("controller_node"),
                        out.get("recorder_node"))
    bridge = out.get("bridge_node")
    emus = [n.name for n in profile.nodes if n.name in out and n.kind == "command"
            and n.executable == EMULATOR_COMMAND]
    lockstep = mode == "lockstep"
    duration = opts.duration_s
    if opts.scenario:
        from ieds_controller.errors import ScenarioError
        from ieds_controller.scenarios import load_scenario

        try:
            sc = load_scenario(opts.scenario)
        except ScenarioError as exc:
            raise LaunchError(str(exc)) from None
        if duration is None:
            duration = sc.duration_s
        if plant is not None:
            plant.update(initial_speed_rad_s=float(sc.initial_speed_rad_s),
                         initial_load_nm=float(sc.initial_load_nm), road_load=bool(sc.road_load))
        if ctrl is not None:
            ctrl["scenario"] = opts.scenario
            ctrl["start_torque_source"] = "parameter"
            ctrl["initial_torque_nm"] = operating_torque(
                opts.parameter_set or "paper", sc.initial_speed_rad_s, sc.initial_load_nm,
                sc.road_load)
    if duration is not None and duration <= 0:
        raise LaunchError(f"--duration must be > 0 s, got {duration}")
    if opts.rate_hz is not None and not 1.0 <= opts.rate_hz <= 100_000.0:
        raise LaunchError(f"--rate must be within 1..100000 Hz, got {opts.rate_hz}")
    if plant is not None:
        plant["mode"] = mode
        if duration is not None:
            plant["duration_s"] = float(duration)
        if opts.rate_hz:
            plant["solver.loop_period_s"] = 1.0 / opts.rate_hz
        if opts.parameter_set:
            plant["parameter_set"] = opts.parameter_set
        plant["wait_for_recorder"] = rec is not None
    if bridge is not None:
        if _bridge_emulated(profile.node("bridge_node")):
            bridge["mode"] = mode
        if duration is not None:
            bridge["duration_s"] = float(duration)
        bridge["wait_for_recorder"] = rec is not None
        if rec is not None:
            bridge["can_log_path"] = f"{opts.record}.can.blf"
        if _bridge_emulated(profile.node("bridge_node")):
            if opts.scenario:
                bridge["emulator.scenario"] = opts.scenario
            if opts.parameter_set:
                bridge["emulator.parameter_set"] = opts.parameter_set
    if opts.bench_profile is not None:
        bench_profile_options(opts.bench_profile, profile, out, emus)
    if emus:
        # the bench emulator as a process of its own: one bus channel per run, shared with the
        # bridge; the scenario's operating point and road load; its summary for the grading
        channel = f"ieds-{os.getpid()}-{uuid.uuid4().hex[:6]}"
        if bridge is not None:
            bridge["channel"] = channel
        for name in emus:
            out[name].update({"channel": channel, "summary": True, "status-period": 0})
            if opts.scenario:
                out[name]["scenario"] = opts.scenario
            if opts.parameter_set:
                out[name]["params"] = opts.parameter_set
    if ctrl is not None:
        ctrl["use_sim_time"] = lockstep
        if opts.controller:
            ctrl["mode"] = opts.controller
        if opts.rate_hz:
            ctrl["loop_period_s"] = 1.0 / opts.rate_hz
        if opts.parameter_set:
            ctrl["plant_parameter_set"] = opts.parameter_set
    if rec is not None:
        rec["bag_path"] = str(opts.record)
        # lockstep: progress after every pass (the plant's flow control waits on it); real
        # time: the plant reads it only at the start and the end
        rec["progress_period_s"] = 0.0 if lockstep else 0.05
        # lockstep: the plant waited until the recorder had everything; what may still come
        # after the stop is the nodes' last /diagnostics
        if lockstep:
            rec["drain_s"] = 0.1
        from ieds_tools.bags.topics import CLOCK, CONTRACT_TOPICS, DIAGNOSTICS, TORQUE_BATCH

        if not lockstep:     # no /clock in real time: do not wait for it, do not record it
            topics = [t for t in CONTRACT_TOPICS if t != CLOCK]
            rec["topics"] = topics
            # a bench (no plant node) has no full-rate torque signal: do not wait for it
            # (recorder_bench.yaml's list; /diagnostics is recorded, not waited for)
            rec["expect_topics"] = topics if plant is not None else [
                t for t in topics if t not in (TORQUE_BATCH, DIAGNOSTICS)]
        elif plant is None:  # the emulated bench in lockstep: /clock from the bridge
            rec["expect_topics"] = [t for t in CONTRACT_TOPICS
                                    if t not in (TORQUE_BATCH, DIAGNOSTICS)]
        rec["custom_data"] = [f"ieds.scenario={opts.scenario or ''}",
                              f"ieds.controller={opts.controller or 'default'}",
                              f"ieds.mode={mode}",
                              f"ieds.rate_hz={opts.rate_hz or 1000.0}",
                              f"ieds.duration_s={duration or 0.0}"]
        if ctrl is not None and "initial_torque_nm" in ctrl:
            rec["custom_data"].append(f"ieds.initial_torque_nm={ctrl['initial_torque_nm']!r}")
    if rec is not None and plant is None and "expect_topics" in rec and bridge is not None:
        from ieds_tools.bags.topics import CURRENT_ABC_BATCH

        if not bench_has_batch(bridge.get("profile") or bridge_bench_profile(profile)):
            # a bench without a phase-current batch (classic CAN) never publishes it: not
            # waited for, and not recorded (its idle publisher would hold the progress back)
            from ieds_tools.bags.topics import CONTRACT_TOPICS as ALL

            rec["expect_topics"] = [t for t in rec["expect_topics"] if t != CURRENT_ABC_BATCH]
            rec["topics"] = [t for t in rec.get("topics", ALL) if t != CURRENT_ABC_BATCH]
    for spec in profile.nodes:       # the launcher drives their transitions
        if spec.name in out and spec.executable in MANAGED_EXECUTABLES:
            out[spec.name]["lifecycle.autostart"] = False
    for node, params in opts.extra.items():
        if node not in out:
            raise LaunchError(f"parameter override for {node}, which is not in the run "
                              f"({', '.join(sorted(out))})")
        out[node].update(params)
    return out


def bridge_bench_profile(profile: Profile) -> str | None:
    """The bench profile the launch profile's bridge parameter files name (None: no bridge)."""
    bridges = [n for n in profile.nodes if n.executable == "bridge_node"]
    if not bridges:
        return None
    found = None
    for params in _node_params(bridges[0]):
        if params.get("profile"):
            found = str(params["profile"])
    return found


def bench_has_batch(name: str | None) -> bool:
    """The bench profile ``name`` has a phase-current batch on its bus (current_abc_batch);
    True where it cannot be read (the bridge then says why)."""
    import warnings

    from ieds_bench_bridge.can.profile import load_profile
    from ieds_bench_bridge.errors import IedsBridgeError

    if name is None:
        return True
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            prof = load_profile(name)
    except IedsBridgeError:
        return True
    return prof.bench_map.message_of("phase_batch_a_0") in prof.cycle_times_s


def bench_profile_path(name: str) -> Path:
    """A bench profile named on the command line: a path, or a packaged name (with or without
    ``.yaml``, in the bench bridge's config directory); checked here (its DBC, mapping, bus
    load), so a bad one stops the launch before anything starts."""
    import warnings

    from ieds_bench_bridge.can.profile import CONFIG_DIR, load_profile
    from ieds_bench_bridge.errors import IedsBridgeError

    p = Path(name).expanduser()
    cands = [p] if p.is_absolute() or p.suffix else [p.with_suffix(".yaml")]
    cands += [CONFIG_DIR / c.name for c in list(cands) if not c.is_absolute()]
    path = next((c for c in cands if c.is_file()), None)
    if path is None:
        raise LaunchError(f"--bench-profile {name!r}: no such profile (looked at "
                          f"{', '.join(str(c) for c in cands)}; packaged: "
                          f"{', '.join(sorted(q.name for q in CONFIG_DIR.glob('bench_*.yaml')))})")
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            load_profile(path)
    except IedsBridgeError as exc:
        raise LaunchError(f"--bench-profile {name}: {exc}") from None
    return path.resolve()


def bench_profile_options(name: str, profile: Profile, out: dict[str, dict[str, Any]],
                          emus: Sequence[str]) -> None:
    """``--bench-profile``: the bridge and the emulator process get the profile; the bus it
    runs on is the launch profile's (sim-can: the in-process virtual bus; sim-can-2p:
    ieds_local between the processes; hil: the bench profile's own interface)."""
    path = str(bench_profile_path(name))
    bridge = out.get("bridge_node")
    if bridge is None and not emus:
        raise LaunchError(f"--bench-profile: profile {profile.name} has no bridge_node")
    interface = ""
    if bridge is not None and _bridge_emulated(profile.node("bridge_node")):
        interface = "virtual"
    elif emus:
        interface = "ieds_local"
    if bridge is not None:
        bridge["profile"] = path
        bridge["interface"] = interface
    for name_ in emus:
        out[name_].update({"profile": path, "interface": interface or None})


def operating_torque(parameter_set: str, speed_rad_s: float, load_nm: float,
                     road_load: bool) -> float:
    """The motor torque of the plant's initial steady state (what ``Plant.reset`` balances), so
    the controller's first command starts from it -- as the offline runner does. Computed
    without building the plant (:func:`ieds_plant.kernel_layout.steady_state_torque`: no compiled
    core to load, so the nodes start sooner)."""
    import warnings

    from ieds_plant.errors import IedsPlantError
    from ieds_plant.kernel_layout import steady_state_torque
    from ieds_plant.params import load_params

    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            params = load_params(parameter_set, warn=False)
        return float(steady_state_torque(params, speed_rad_s, load_nm, road_load=road_load))
    except IedsPlantError as exc:
        raise LaunchError(f"plant parameter set {parameter_set!r}: {exc}") from None


def command_options(options: Mapping[str, Any] | None) -> list[str]:
    """Run options of a ``kind: command`` node as command-line options: ``{"channel": "x",
    "summary": True}`` -> ``["--channel", "x", "--summary"]`` (False/None: left out)."""
    argv: list[str] = []
    for key, val in (options or {}).items():
        if val is None or val is False:
            continue
        argv += [f"--{key}"] if val is True else [f"--{key}", str(val)]
    return argv


def node_command(spec: NodeSpec, param_files: Sequence[Path],
                 options: Mapping[str, Any] | None = None) -> list[str]:
    """The argv that starts a node from this Python environment (``options``: the run's
    overrides of a ``kind: command`` node; a ROS node gets them in ``param_files``)."""
    if spec.kind == "command":
        return [sys.executable, "-m", "ieds_tools.cli", spec.executable, *spec.args,
                *command_options(options)]
    cmd = [sys.executable, "-m", node_module(spec.package, spec.executable), "--ros-args",
           "-r", f"__node:={spec.name}"]
    for f in param_files:
        cmd += ["--params-file", str(f)]
    return cmd



"""The process launcher behind ``ieds launch`` (the pip install of ROS 2 has no ``ros2 launch``).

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

import collections
import importlib
import importlib.metadata
import importlib.util
import os
import re
import signal
import subprocess
import sys
import threading
import time
import uuid
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, TextIO

import yaml

from ieds_common.paramfile import check_keys, read_yaml_mapping
from ieds_controller.controller_config import CONTROLLER_MODES
from ieds_tools.errors import LaunchError
from ieds_tools.run_grade import EXIT_INVALID_RUN, RunLimits, RunVerdict, grade_run

PROFILE_DIR = Path(__file__).resolve().parent / "config" / "profiles"
RUN_MODES = ("lockstep", "realtime")
#: SIGINT -> SIGTERM -> SIGKILL grace periods when stopping nodes [s].
STOP_GRACE_S = (10.0, 5.0)
#: Executables that are lifecycle nodes: the launcher configures and activates them.
MANAGED_EXECUTABLES = ("plant_node", "bridge_node")
#: Node kinds of a profile: a ROS node (``--ros-args``), or an ``ieds`` command (no ROS).
NODE_KINDS = ("ros", "command")
#: The ``ieds`` command that runs the bench emulator as a process of its own.
EMULATOR_COMMAND = "bench-emulator"
#: Exit code of a run whose managed node refused a transition (as invalid parameters).
EXIT_TRANSITION = 2
#: Wait for a managed node's services / for its configure (the plant's warm-up) [s].
LIFECYCLE_WAIT_S, CONFIGURE_TIMEOUT_S = 60.0, 120.0


# --- profiles -------------------------------------------------------------------------------

@dataclass(frozen=True)
class NodeSpec:
    """One node of a profile."""

    name: str
    package: str
    executable: str
    parameters: tuple[str, ...] = ()
    when: str | None = None
    kind: str = "ros"                  # NODE_KINDS
    args: tuple[str, ...] = ()         # kind command: the command's own arguments

    def enabled(self, conditions: Mapping[str, bool]) -> bool:
        return self.when is None or bool(conditions.get(self.when, False))


@dataclass(frozen=True)
class Profile:
    """A validated launch profile (``limits``: what a valid run keeps, see run_grade)."""

    name: str
    nodes: tuple[NodeSpec, ...]
    primary: str
    description: str = ""
    source: str = ""
    limits: RunLimits = field(default_factory=RunLimits)

    def node(self, name: str) -> NodeSpec:
        for n in self.nodes:
            if n.name == name:
                return n
        raise LaunchError(f"profile {self.name}: no node {name!r}")


def builtin_profiles() -> list[str]:
    return sorted(p.stem for p in PROFILE_DIR.glob("*.yaml"))


def load_profile(spec: str | os.PathLike[str]) -> Profile:
    """Load a packaged profile by name (``sim``) or a YAML path."""
    path = Path(spec)
    if not path.is_file():
        path = PROFILE_DIR / f"{spec}.yaml"
        if not path.is_file():
            raise LaunchError(f"unknown launch profile {str(spec)!r} (packaged: "
                              f"{', '.join(builtin_profiles()) or 'none'})")
    data = read_yaml_mapping(path, LaunchError, "launch profile")
    src = str(path)
    if not isinstance(data.get("nodes"), list):
        raise LaunchError(f"{src}: a profile needs 'profile' and a list 'nodes'")
    nodes = []
    for i, n in enumerate(data["nodes"]):
        if not isinstance(n, Mapping):
            raise LaunchError(f"{src}: nodes[{i}] must be a mapping")
        missing = [k for k in ("name", "package", "executable") if not n.get(k)]
        if missing:
            raise LaunchError(f"{src}: nodes[{i}] lacks {', '.join(missing)}")
        check_keys(n, ("name", "package", "executable", "parameters", "when", "kind", "args"),
                   LaunchError, f"{src}: nodes[{i}]")
        kind = str(n.get("kind") or "ros")
        if kind not in NODE_KINDS:
            raise LaunchError(f"{src}: node {n['name']}: kind {kind!r} must be one of "
                              f"{', '.join(NODE_KINDS)}")
        args = n.get("args") or []
        if not isinstance(args, list) or (args and kind != "command"):
            raise LaunchError(f"{src}: node {n['name']}: args {args!r} must be a list, and only "
                              f"a node of kind command takes them")
        if kind == "command" and n.get("parameters"):
            raise LaunchError(f"{src}: node {n['name']}: a node of kind command takes args, "
                              f"not ROS parameter files")
        params = n.get("parameters") or []
        for p in params:
            if not isinstance(p, str) or ":" not in p:
                raise LaunchError(f"{src}: node {n['name']}: parameter file {p!r} must be "
                                  f"'package:path'")
        nodes.append(NodeSpec(str(n["name"]), str(n["package"]), str(n["executable"]),
                              tuple(params), n.get("when"), kind, tuple(str(a) for a in args)))
    names = [n.name for n in nodes]
    if len(set(names)) != len(names):
        raise LaunchError(f"{src}: node names must be unique, got {names}")
    primary = data.get("primary") or names[0]
    if primary not in names:
        raise LaunchError(f"{src}: primary {primary!r} is not a node ({', '.join(names)})")
    try:
        limits = RunLimits.from_mapping(data.get("limits"), src)
    except ValueError as exc:
        raise LaunchError(str(exc)) from None
    return Profile(str(data.get("profile") or path.stem), tuple(nodes), primary,
                   str(data.get("description") or ""), src, limits)


def package_dirs(package: str) -> list[Path]:
    """Candidate directories of an importable Python package.

    A regular package's own directory; with an editable install seen from a checkout (the
    project directory ``ieds_plant/`` then shadows the package as a namespace) also the
    directory of the package's console-script modules and the namespace portions.
    """
    out: list[Path] = []
    try:
        mod = importlib.import_module(package)
    except ImportError:
        mod = None
    if mod is not None and getattr(mod, "__file__", None):
        out.append(Path(mod.__file__).resolve().parent)
    for ep in importlib.metadata.entry_points(group="console_scripts"):
        name = ep.value.split(":")[0]
        if name.split(".")[0] == package and "." in name:
            try:
                spec = importlib.util.find_spec(name)
            except (ImportError, ValueError):
                spec = None
            if spec is not None and spec.origin:
                out.append(Path(spec.origin).resolve().parent)
    for loc in getattr(mod, "__path__", []) if mod is not None else []:
        out += [Path(loc) / package, Path(loc)]
    if not out:
        raise LaunchError(f"package {package} is not installed (pip install -e {package})")
    return list(dict.fromkeys(out))


def resolve_param_file(ref: str) -> Path:
    """``package:relative/path`` -> the file inside the installed package."""
    pkg, _, rel = ref.partition(":")
    tried = []
    for d in package_dirs(pkg):
        path = d / rel
        if path.is_file():
            return path
        tried.append(str(path))
    raise LaunchError(f"parameter file {ref} not found (looked for {', '.join(tried)})")


def node_module(package: str, executable: str) -> str:
    """The module of a console script (``plant_node`` -> ``ieds_plant.plant_node``)."""
    for ep in importlib.metadata.entry_points(group="console_scripts"):
        if ep.name == executable and ep.value.split(":")[0].split(".")[0] == package:
            return ep.value.split(":")[0]
    guess = f"{package}.{executable}"
    if importlib.util.find_spec(guess) is None:
        raise LaunchError(f"executable {executable} of package {package} not found")
    return guess


# --- options -> parameters ------------------------------------------------------------------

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
    extra: dict[str, dict[str, Any]] = field(default_factory=dict)   # node -> {param: value}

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


def _bridge_emulated(spec: NodeSpec) -> bool:
    """Whether the bridge's parameter files enable the in-process bench emulator."""
    enabled = False
    for ref in spec.parameters:
        try:
            data = yaml.safe_load(resolve_param_file(ref).read_text()) or {}
        except (LaunchError, OSError, yaml.YAMLError):
            continue
        for node in data.values() if isinstance(data, Mapping) else ():
            params = (node or {}).get("ros__parameters", {}) if isinstance(node, Mapping) else {}
            emu = params.get("emulator") if isinstance(params, Mapping) else None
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
    for spec in profile.nodes:       # the launcher drives their transitions
        if spec.name in out and spec.executable in MANAGED_EXECUTABLES:
            out[spec.name]["lifecycle.autostart"] = False
    for node, params in opts.extra.items():
        if node not in out:
            raise LaunchError(f"parameter override for {node}, which is not in the run "
                              f"({', '.join(sorted(out))})")
        out[node].update(params)
    return out


def operating_torque(parameter_set: str, speed_rad_s: float, load_nm: float,
                     road_load: bool) -> float:
    """The motor torque of the plant's initial steady state (what ``Plant.reset`` balances), so
    the controller's first command starts from it -- as the offline runner does."""
    import warnings

    from ieds_plant.errors import IedsPlantError
    from ieds_plant.params import load_params
    from ieds_plant.plant import Plant

    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            plant = Plant(load_params(parameter_set, warn=False))
        return float(plant.reset(speed_rad_s, load_nm, road_load=road_load))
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


# --- running --------------------------------------------------------------------------------

@dataclass
class NodeResult:
    name: str
    returncode: int | None
    log: Path
    summary: dict[str, Any] | None = None
    last_error: str = ""


@dataclass
class LaunchResult:
    """Outcome of a run."""

    returncode: int
    message: str
    nodes: dict[str, NodeResult]
    log_dir: Path
    wall_s: float
    domain_id: str
    bag: Path | None = None
    verdict: RunVerdict | None = None    # None: the run did not complete

    def summary(self, node: str) -> dict[str, Any] | None:
        r = self.nodes.get(node)
        return r.summary if r else None


def _die_with_parent() -> None:
    """In the child before exec: SIGTERM when the launcher dies (Linux ``PR_SET_PDEATHSIG``),
    so a killed launcher leaves no node behind -- a managed node would otherwise wait for its
    configure forever."""
    try:
        import ctypes

        ctypes.CDLL(None, use_errno=True).prctl(1, signal.SIGTERM)   # 1 = PR_SET_PDEATHSIG
    except (OSError, AttributeError):
        pass                      # not Linux: Ctrl-C still stops the nodes (_stop_all)


class _Proc:
    """A running node: process, output pump, last summary/progress."""

    def __init__(self, spec: NodeSpec, cmd: list[str], env: dict[str, str], log: Path,
                 echo: Callable[[str, str], None]) -> None:
        self.spec = spec
        self.log_path = log
        self.summary: dict[str, Any] | None = None
        self.progress: dict[str, str] = {}
        self.last_error = ""
        self.tail: collections.deque[str] = collections.deque(maxlen=8)
        self._echo = echo
        self._log = open(log, "w", buffering=1)  # noqa: SIM115 - closed in join()
        self._log.write("$ " + " ".join(cmd) + "\n")
        self.proc = subprocess.Popen(cmd, env=env, stdout=subprocess.PIPE,
                                     stderr=subprocess.STDOUT, stdin=subprocess.DEVNULL,
                                     text=True, bufsize=1, start_new_session=True,
                                     preexec_fn=_die_with_parent)
        self._thread = threading.Thread(target=self._pump, daemon=True)
        self._thread.start()

    def _pump(self) -> None:
        import json

        assert self.proc.stdout is not None
        for line in self.proc.stdout:
            self._log.write(line)
            line = line.rstrip("\n")
            if not line.startswith("IEDS_"):
                self.tail.append(line)
            if line.startswith("IEDS_PROGRESS "):
                self.progress = dict(kv.split("=", 1) for kv in line.split()[1:] if "=" in kv)
                continue
            if line.startswith("IEDS_SUMMARY "):
                try:
                    self.summary = json.loads(line[len("IEDS_SUMMARY "):])
                except ValueError:
                    pass
                continue
            low = line.lower()
            if "error" in low or "traceback" in low or "[warn]" in low:
                if "error" in low:
                    self.last_error = line
                self._echo(self.spec.name, line)

    def poll(self) -> int | None:
        return self.proc.poll()

    def why(self) -> str:
        """The node's last error line, or its last output line."""
        if self.last_error:
            return self.last_error
        return self.tail[-1] if self.tail else ""

    def signal(self, sig: int) -> None:
        if self.proc.poll() is None:
            try:
                self.proc.send_signal(sig)
            except ProcessLookupError:
                pass

    def join(self, timeout: float | None = None) -> None:
        self._thread.join(timeout)
        self._log.close()


class Launcher:
    """Start a profile's nodes, watch them, stop them (module docstring).

    Args:
        profile: the profile.
        opts: run options (:class:`RunOptions`).
        log_dir: where node logs and the generated parameter files go.
        env: base environment (default ``os.environ``); LOCALHOST and a domain id are added
            unless set.
        progress: draw the progress line on ``stream``.
        verbose: echo every node output line, not only warnings and errors.
        timeout_s: stop everything (exit 124) after this wall time; None: no limit.
    """

    def __init__(self, profile: Profile, opts: RunOptions, log_dir: Path,
                 env: Mapping[str, str] | None = None, progress: bool = True,
                 verbose: bool = False, stream: TextIO | None = None,
                 timeout_s: float | None = None) -> None:
        from ieds_common.environment import local_ros_env

        self.profile = profile
        self.opts = opts
        self.log_dir = Path(log_dir)
        self.env = local_ros_env(env)
        self.env.setdefault("PYTHONUNBUFFERED", "1")
        self.progress = progress
        self.verbose = verbose
        self.stream = stream or sys.stderr
        self.timeout_s = timeout_s
        mode, self.mode_note = effective_mode(opts, profile)
        if mode != opts.mode:
            import dataclasses

            opts = self.opts = dataclasses.replace(opts, mode=mode)
        self.overrides = run_options(opts, profile)
        self.rt_priority, self.rt_note = self._resolve_rt_priority()
        try:
            base = dict(profile.limits.values)
            base.update(opts.limits)
            self.limits = RunLimits.from_mapping(base, "--limit")
        except ValueError as exc:
            raise LaunchError(str(exc)) from None
        self._signal: int | None = None
        self._lock = threading.Lock()
        self._progress_shown = False
        self._tty = hasattr(self.stream, "isatty") and self.stream.isatty()

    def _resolve_rt_priority(self) -> tuple[int, str]:
        """The SCHED_FIFO priority of the run and a note for the user (or "").

        ``--rt-priority N`` is taken as given (0: the normal scheduler). Without it a real-time
        run uses :data:`DEFAULT_RT_PRIORITY` where this machine permits SCHED_FIFO, and else
        says so with the remedy and runs on the normal scheduler (pinned, the recorder niced);
        lockstep needs no real-time scheduling.
        """
        from ieds_common.environment import DEFAULT_RT_PRIORITY, RT_REMEDY, sched_fifo_permitted

        if self.opts.rt_priority is not None:
            return int(self.opts.rt_priority), ""
        if self.opts.mode != "realtime":
            return 0, ""
        ok, why = sched_fifo_permitted(DEFAULT_RT_PRIORITY)
        if ok:
            return DEFAULT_RT_PRIORITY, (f"real time under SCHED_FIFO priority "
                                         f"{DEFAULT_RT_PRIORITY} (--rt-priority 0: the normal "
                                         f"scheduler)")
        return 0, (f"SCHED_FIFO is not permitted here ({why}): running on the normal "
                   f"scheduler, where deadlines are missed (the run is graded against its "
                   f"limits); {RT_REMEDY}")

    # -- output --
    def _echo(self, node: str, line: str) -> None:
        with self._lock:
            if self._progress_shown and self._tty:
                self.stream.write("\r\033[K")
            self.stream.write(f"[{node}] {line}\n")
            self.stream.flush()

    def _draw_progress(self, procs: Mapping[str, _Proc], t_wall: float) -> None:
        prim = procs.get(self.profile.primary)
        p = prim.progress if prim else {}
        try:
            t, dur, rate = float(p.get("t", 0)), float(p.get("duration", 0)), float(
                p.get("rate", 0))
        except ValueError:
            return
        total = f" / {dur:.2f}" if dur > 0 else ""
        pct = f" {100 * t / dur:5.1f} %" if dur > 0 else ""
        text = (f"[launch] {self.profile.name} {self.opts.mode} "
                f"{self.opts.controller or ''} {self.opts.scenario or ''}: t = {t:.2f}{total} s"
                f"{pct}, {rate:.0f} steps/s, wall {t_wall:.1f} s")
        with self._lock:
            if self._tty:
                self.stream.write("\r\033[K" + text)
            else:
                self.stream.write(text + "\n")
            self.stream.flush()
            self._progress_shown = True

    # -- files --
    def param_files(self, spec: NodeSpec) -> list[Path]:
        if spec.kind == "command":      # its options go on its command line
            return []
        files = [resolve_param_file(ref) for ref in spec.parameters]
        over = self.overrides.get(spec.name)
        if over:
            path = self.log_dir / f"{spec.name}.params.yaml"
            path.write_text(yaml.dump({f"/{spec.name}": {"ros__parameters": _nest(over)}},
                                      Dumper=_NoAliasDumper, sort_keys=False))
            files.append(path)
        return files

    def cpu_pins(self) -> dict[str, int]:
        """Node name -> CPU: the loop's two ends on CPUs of their own.

        ``--pin-cpus on`` (``auto``: in lockstep) puts the primary (plant or bridge) on the
        first CPU this process may use and the controller on the second; the others (the
        recorder) stay free. Measured on this 2-core machine, lockstep 1 730-1 960 -> 3 180-
        3 250 steps/s: unpinned, the scheduler kept moving the two threads that hand the
        loop to each other (and stacking them on one core). In real time the effect was
        within the noise (deadline misses 0.45 / 0.85 % pinned, 0.90 / 0.34 % not), so
        ``auto`` leaves it off there. No pins with fewer than two CPUs."""
        pin = self.opts.pin_cpus
        if pin not in ("auto", "on", "off"):
            raise LaunchError(f"--pin-cpus must be auto, on or off, got {pin!r}")
        if pin == "off" or (pin == "auto" and self.opts.mode != "lockstep"):
            return {}
        cpus = sorted(os.sched_getaffinity(0))
        if len(cpus) < 2:
            return {}
        out = {self.profile.primary: cpus[0]}
        for n in self.profile.nodes:
            if n.executable == "controller_node":
                out[n.name] = cpus[1]
        return out

    def node_env(self, spec: NodeSpec) -> dict[str, str]:
        """The node's environment: with ``--rt-priority N`` the primary runs at N, a bench
        emulator process too (its tick thread one above, at N + 1: the emulated hardware
        preempts the host, as the in-process emulator's thread does), the recorder (buffered,
        not on the loop's path) at N - 10, the others at N - 1; CPU pins from
        :meth:`cpu_pins` (``IEDS_CPU_AFFINITY``)."""
        env = dict(self.env)
        n = self.rt_priority
        if n > 0:
            off = 0 if spec.name == self.profile.primary or (
                spec.kind == "command" and spec.executable == EMULATOR_COMMAND) else (
                10 if spec.executable == "recorder_node" else 1)
            env["IEDS_RT_PRIORITY"] = str(max(1, n - off))
        cpu = self.cpu_pins().get(spec.name)
        if cpu is not None:
            env["IEDS_CPU_AFFINITY"] = str(cpu)
        else:
            env.pop("IEDS_CPU_AFFINITY", None)
        return env

    # -- run --
    def _on_signal(self, signum: int, frame: object) -> None:
        self._signal = signum

    def run(self) -> LaunchResult:
        self.log_dir.mkdir(parents=True, exist_ok=True)
        specs = [n for n in self.profile.nodes if n.enabled(self.opts.conditions())]
        cmds = {s.name: node_command(s, self.param_files(s), self.overrides.get(s.name))
                for s in specs}
        old = {}
        if threading.current_thread() is threading.main_thread():
            for s in (signal.SIGINT, signal.SIGTERM):
                old[s] = signal.signal(s, self._on_signal)
        procs: dict[str, _Proc] = {}
        t0 = time.monotonic()
        code, message = 0, ""
        try:
            # the primary last: it waits for the others anyway
            for s in sorted(specs, key=lambda s: s.name == self.profile.primary):
                procs[s.name] = _Proc(s, cmds[s.name], self.node_env(s),
                                      self.log_dir / f"{s.name}.log", self._echo)
            managed = [s.name for s in specs
                       if s.kind == "ros" and s.executable in MANAGED_EXECUTABLES]
            bringup = _BringUp(int(self.env["ROS_DOMAIN_ID"]), managed, self._echo)
            bringup.start()
            next_draw = 0.0
            while True:
                time.sleep(0.05)
                now = time.monotonic()
                if bringup.error is not None:
                    name, why = bringup.error
                    node_why = ""
                    if name in procs:
                        time.sleep(0.2)          # the node's log line with the reason
                        # the node's own line, without the logger's level/stamp/name prefix
                        node_why = re.sub(r"^\[\w+\] \[[\d.]+\] \[[\w/]+\]: ", "",
                                          procs[name].why())
                    code = EXIT_TRANSITION
                    message = f"{name}: {why}" + (f"; {node_why}" if node_why else "")
                    break
                if self._signal is not None:
                    code = 128 + self._signal
                    message = f"interrupted by {signal.Signals(self._signal).name}"
                    break
                if self.timeout_s is not None and now - t0 > self.timeout_s:
                    code, message = 124, f"timed out after {self.timeout_s:.0f} s"
                    break
                prim = procs[self.profile.primary]
                rc_prim = prim.poll()
                dead = [(n, p.poll()) for n, p in procs.items()
                        if n != self.profile.primary and p.poll() is not None]
                if rc_prim is not None:
                    if rc_prim == 0:
                        message = "scenario complete"
                    else:
                        code = rc_prim if rc_prim > 0 else 128 - rc_prim
                        self._thread_settle(prim)
                        message = (f"{self.profile.primary} exited with code {rc_prim}"
                                   + (f": {prim.why()}" if prim.why() else ""))
                    break
                if dead:
                    name, rcode = dead[0]
                    code = 1
                    self._thread_settle(procs[name])
                    why = procs[name].why()
                    message = (f"{name} died (exit code {rcode}) before the run ended"
                               + (f": {why}" if why else ""))
                    break
                if self.progress and now >= next_draw:
                    next_draw = now + (0.25 if self._tty else 5.0)
                    self._draw_progress(procs, now - t0)
            if self.progress:
                self._draw_progress(procs, time.monotonic() - t0)
                with self._lock:
                    if self._tty:
                        self.stream.write("\n")
            bringup.cancel()
            self._stop_all(procs)
            bringup.join(5.0)
        finally:
            for p in procs.values():
                if p.poll() is None:
                    p.proc.kill()
                    p.proc.wait()
                p.join(2.0)
            for s, h in old.items():
                signal.signal(s, h)
        results = {}
        for name, p in procs.items():
            results[name] = NodeResult(name, p.poll(), p.log_path, p.summary, p.last_error)
        if code == 0:
            bad = [r for r in results.values() if r.returncode not in (0,)]
            if bad:
                code = 1
                message = "; ".join(f"{r.name} exited with code {r.returncode}"
                                    + (f": {r.last_error}" if r.last_error else "")
                                    for r in bad)
        verdict = None
        if code == 0:
            # a run that broke its timing or integrity limits never reports success
            verdict = grade_run({n: r.summary or {} for n, r in results.items()},
                                self.opts.mode, self.limits)
            if not verdict.valid:
                code = EXIT_INVALID_RUN
                message = "run INVALID: " + "; ".join(verdict.reasons)
        bag = Path(self.opts.record) if self.opts.record else None
        if verdict is not None and bag is not None and (bag / "metadata.yaml").is_file():
            from ieds_tools.bags.writer import update_custom_data

            update_custom_data(bag, verdict.metadata())
        return LaunchResult(code, message, results, self.log_dir, time.monotonic() - t0,
                            self.env["ROS_DOMAIN_ID"], bag, verdict)

    @staticmethod
    def _thread_settle(p: _Proc) -> None:
        """Let the output pump read the last lines of an exited node."""
        p._thread.join(1.0)

    def _stop_all(self, procs: Mapping[str, _Proc]) -> None:
        """SIGINT everyone still running; escalate after the grace periods."""
        for sig, grace in ((signal.SIGINT, STOP_GRACE_S[0]), (signal.SIGTERM, STOP_GRACE_S[1])):
            alive = [p for p in procs.values() if p.poll() is None]
            if not alive:
                return
            for p in alive:
                p.signal(sig)
            end = time.monotonic() + grace
            while time.monotonic() < end and any(p.poll() is None for p in alive):
                time.sleep(0.05)
        for p in procs.values():
            if p.poll() is None:
                self._echo("launch", f"{p.spec.name} ignored SIGINT/SIGTERM: killed")
                p.proc.kill()


class _BringUp(threading.Thread):
    """Configure, then activate the managed nodes over their lifecycle services.

    ``error`` becomes ``(node, reason)`` when a node's services never appear or it refuses a
    transition; ``states`` holds the state each node reached. Cancelled, it stops between
    calls (a node that has exited cannot answer anyway).
    """

    def __init__(self, domain_id: int, nodes: Sequence[str],
                 echo: Callable[[str, str], None]) -> None:
        super().__init__(name="ieds-lifecycle", daemon=True)
        self.domain_id = domain_id
        self.nodes = list(nodes)
        self.echo = echo
        self.error: tuple[str, str] | None = None
        self.states: dict[str, str] = {}
        self._cancel = threading.Event()

    def cancel(self) -> None:
        self._cancel.set()

    def run(self) -> None:
        if not self.nodes:
            return
        from ieds_tools.errors import LifecycleError
        from ieds_tools.lifecycle_client_node import LifecycleClient

        node = self.nodes[0]
        try:
            with LifecycleClient(self.domain_id, "ieds_launch_lifecycle") as lc:
                for node in self.nodes:
                    end = time.monotonic() + LIFECYCLE_WAIT_S
                    while not self._cancel.is_set():     # short waits: cancellable
                        try:
                            lc.wait_for(node, 0.5)
                            break
                        except LifecycleError:
                            if time.monotonic() >= end:
                                raise
                    for transition in ("configure", "activate"):
                        if self._cancel.is_set():
                            return
                        self.states[node] = lc.change_state(node, transition,
                                                            CONFIGURE_TIMEOUT_S)
        except LifecycleError as exc:
            if not self._cancel.is_set():
                self.error = (node, str(exc).removeprefix(f"{node}: "))
        except Exception as exc:  # noqa: BLE001 - reported as the run's failure
            if not self._cancel.is_set():
                self.error = (node, f"lifecycle client: {exc}")


class _NoAliasDumper(yaml.SafeDumper):
    """rcl's parameter-file parser does not support YAML anchors/aliases."""

    def ignore_aliases(self, data: Any) -> bool:
        return True


def _nest(flat: Mapping[str, Any]) -> dict[str, Any]:
    """``{"a.b": 1}`` -> ``{"a": {"b": 1}}`` (ROS parameter files nest dotted names)."""
    out: dict[str, Any] = {}
    for key, val in flat.items():
        cur = out
        parts = key.split(".")
        for p in parts[:-1]:
            cur = cur.setdefault(p, {})
        cur[parts[-1]] = val
    return out


def launch(profile: str | Profile, opts: RunOptions, log_dir: Path | None = None,
           **kw: Any) -> LaunchResult:
    """Load ``profile`` and run it (see :class:`Launcher`); a convenience for scripts and
    benchmarks."""
    prof = profile if isinstance(profile, Profile) else load_profile(profile)
    if log_dir is None:
        import tempfile

        log_dir = Path(tempfile.mkdtemp(prefix=f"ieds-launch-{prof.name}-"))
    return Launcher(prof, opts, log_dir, **kw).run()


__all__ = ["EMULATOR_COMMAND", "NODE_KINDS", "LaunchError", "LaunchResult", "Launcher",
           "NodeSpec", "Profile", "RunOptions", "builtin_profiles", "command_options",
           "effective_mode", "launch", "load_profile", "node_command", "realtime_only",
           "resolve_param_file", "run_options"]

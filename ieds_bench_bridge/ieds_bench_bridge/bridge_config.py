"""The bridge node's settings: one table of parameters (name, default, description, range),
the profile and emulator configuration built from them, and their checks. No ROS.

:data:`PARAMETERS` is what ``bridge_node`` declares (each with a ROS parameter descriptor) and
what ``config/bridge_node.yaml`` documents; :class:`BridgeSettings` holds the values under
their attribute names, and the functions below turn them into the bench profile, the
emulator's configuration and the state set.
"""
from __future__ import annotations

import os
import uuid
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any

from ieds_bench_bridge.can.profile import CONFIG_DIR, BenchProfile, load_profile
from ieds_bench_bridge.emulator import (
    EmulatorConfig,
    emulator_config_from_mapping,
    load_emulator_config,
)
from ieds_bench_bridge.errors import BridgeConfigError
from ieds_common.contract import BATCH_PERIODS
from ieds_common.paramfile import parse_pairs as _parse_pairs

AUTO_ARM = ("off", "once", "always")


@dataclass(frozen=True)
class Param:
    """One parameter of the node: ``attr`` on :class:`BridgeSettings`, the ROS ``name``, its
    default, description, range (``lo``/``hi``) or ``choices``; ``live`` ones may change while
    the node runs."""

    attr: str
    name: str
    default: Any
    description: str
    lo: float | None = None
    hi: float | None = None
    choices: tuple[str, ...] | None = None
    live: bool = False


PARAMETERS: tuple[Param, ...] = (
    Param("profile_path", "profile", "bench_virtual.yaml",
          "bench profile YAML (bus, DBC, cycle times, safety rules); a bare name is looked up in "
          "the package's config directory"),
    Param("interface", "interface", "",
          "CAN interface overriding the profile's ('' = the profile's): the launcher puts a bench "
          "profile on the in-process virtual bus for sim-can and on ieds_local for sim-can-2p"),
    Param("channel", "channel", "",
          "CAN channel overriding the profile's ('' = the profile's; 'unique' = a fresh virtual "
          "channel name for this process)"),
    Param("can_log_path", "can_log_path", "",
          "CAN log beside the bag: a .asc/.blf file, or a directory (then <dir>/can.<can_log of "
          "the profile>); '' = none"),
    Param("auto_arm", "auto_arm", "off",
          "arm without an operator once commands arrive: off (hardware), once, always (re-arm "
          "after a watchdog/feedback disarm; never after e-stop)", choices=AUTO_ARM, live=True),
    Param("wait_for_recorder", "wait_for_recorder", False,
          "publish states and auto-arm only after the recorder announced itself on "
          "/ieds/recorder/progress (the bag then starts with the controller's first state)"),
    Param("end_on_trip", "end_on_trip", False,
          "end the run (exit 3) when a safety trip (watchdog, lost feedback, fault, e-stop, "
          "bus-off) disarms the bridge after arming: a run without an operator must not wait "
          "forever"),
    Param("duration_s", "duration_s", 0.0,
          "run length [s]: plant time of the in-process emulator, else wall time since the first "
          "arming; 0 = until stopped", lo=0.0, hi=1e6, live=True),
    Param("diag_period", "diagnostics_period_s", 1.0,
          "period of /diagnostics (steady clock) [s]", lo=0.05, hi=60.0, live=True),
    Param("progress_period", "progress_period_s", 0.5,
          "period of the IEDS_PROGRESS line on stdout (0 = off) [s]", lo=0.0, hi=60.0),
    Param("supervise_period", "supervise_period_s", 0.01,
          "staleness/state-change checks and auto-arm attempts [s]", lo=0.001, hi=1.0),
    Param("state_reliability", "state_qos.reliability", "reliable",
          "QoS reliability of the state topics", choices=("reliable", "best_effort")),
    Param("state_depth", "state_qos.depth", 100, "keep-last depth of the state topics",
          lo=1, hi=10000),
    Param("batch_periods", "batch_periods", BATCH_PERIODS,
          "state sets per batch message (current_abc_batch), per time_reference and per /clock "
          "in lockstep (contract v2)", lo=1, hi=1000),
    Param("publish_batches", "publish_batches", True,
          "publish current_abc_batch from the phase-current batch (MC_PhaseCurrentFD)"),
    Param("publish_time_ref", "publish_time_reference", True,
          "publish the hardware stamp of every batch_periods-th set on "
          "/ieds/bench/time_reference"),
    Param("state_set_param", "state_set", [""],
          "feedback messages forming one state set ('' = the profile's received messages with "
          "the shortest cycle)"),
    Param("bus_thread", "bus_thread", "auto",
          "with the in-process emulator on the Python path: shared = the emulator's thread also "
          "sends and takes the host's frames (one thread under one GIL); separate = the host "
          "side on its own (the profile's periodic mode) as on hardware; auto = shared on a "
          "virtual bus", choices=("auto", "shared", "separate")),
    Param("smooth_stamps", "smooth_stamps", True,
          "stamp the state sets with the de-jittered host receive time (lower envelope, one set "
          "period apart; StampSmoother) instead of the raw receive time"),
    Param("ros_direct", "ros_direct", True,
          "real time on the compiled CAN path: the engine takes /ieds/command and publishes "
          "/ieds/state itself (the interpreter out of the 1 kHz period; docs/can.md, ROS "
          "direct); false: this node's Python thread does, once per set"),
    Param("mode", "mode", "realtime",
          "realtime: the bus and the bench keep wall-clock time (hardware, or the emulator's own "
          "thread); lockstep (in-process emulator only): this node ticks the emulator one loop "
          "period when the controller's answer to the last state set has arrived, on a simulated "
          "steady clock, and publishes /clock -- deterministic, the whole CAN path (codec, "
          "counters, CRC, DBC quantisation, watchdog, arming) as fast as it goes",
          choices=("realtime", "lockstep")),
    Param("lockstep_timeout", "lockstep_timeout_s", 5.0,
          "lockstep: no answer from the controller within this wall time ends the run with exit "
          "code 3 (never a hang) [s]", lo=0.01, hi=3600.0),
    Param("recorder_window", "recorder_window_periods", 4 * BATCH_PERIODS,
          "lockstep with the recorder: stay at most this many periods ahead of it (the recorder "
          "acknowledges every batch_periods; below the state topics' keep-last depth)",
          lo=1, hi=10000),
    Param("switch_interval", "switch_interval_s", 0.0,
          "sys.setswitchinterval for this process (0 = keep Python's 5 ms; the Python path's "
          "one-process virtual bench runs better at 0.001)", lo=0.0, hi=0.1),
    Param("emu_enabled", "emulator.enabled", False,
          "run the bench emulator in this process on the same bus (virtual interface: the only "
          "way it can answer)"),
    Param("emu_params", "emulator.parameter_set", "paper",
          "plant parameters of the emulated bench (paper | consistent | YAML path)"),
    Param("emu_scales", "emulator.plant_scales", [""],
          "section.field=FACTOR perturbations, e.g. drivetrain.i_m=1.03"),
    Param("emu_sets", "emulator.plant_overrides", [""],
          "section.field=VALUE plant parameter overrides"),
    Param("emu_config", "emulator.config", "",
          "emulator configuration YAML (latency, noise, bias, faults...); '' = an ideal bench"),
    Param("emu_scenario", "emulator.scenario", "",
          "scenario name or YAML: its initial operating point and road load (and its duration if "
          "duration_s is 0); '' = the values below"),
    Param("emu_speed", "emulator.initial_speed_rad_s", 0.0,
          "motor speed of the initial operating point [rad/s]", lo=-2000.0, hi=2000.0),
    Param("emu_load", "emulator.initial_load_nm", 0.0,
          "external load of the initial operating point, motor side [N·m]", lo=-1000.0,
          hi=1000.0),
    Param("emu_road", "emulator.road_load", True,
          "the emulated plant's road load (false: dynamometer bench)"),
    Param("emu_latency", "emulator.latency_ms", -1.0,
          "feedback latency [ms] (-1 = the configuration file's)", lo=-1.0, hi=1000.0),
    Param("emu_jitter", "emulator.jitter_ms", -1.0,
          "feedback jitter [ms] (-1 = the configuration file's)", lo=-1.0, hi=1000.0),
    Param("emu_drop", "emulator.drop_rate", -1.0,
          "feedback frame drop probability (-1 = the configuration file's)", lo=-1.0, hi=1.0),
    Param("emu_noise", "emulator.noise", [""], "SIGNAL=STD sensor noise (adds to the file's)"),
    Param("emu_bias", "emulator.bias", [""], "SIGNAL=OFFSET sensor bias (adds to the file's)"),
    Param("emu_seed", "emulator.seed", -1, "random seed (-1 = the file's)", lo=-1, hi=2**31 - 1),
    Param("emu_vehicle", "emulator.vehicle", "config",
          "what the dynamometer emulates: dyno_bench (the vehicle inertia on its rotor at the "
          "half shafts), road (road-load simulation: tyres and vehicle behind the half shafts, "
          "the paper's road vehicle, its speed in DYN_VehicleSim); config = the emulator config "
          "file's dyno_bench", choices=("config", "dyno_bench", "road")),
)
#: Live parameters: ROS name -> attribute.
LIVE = {p.name: p.attr for p in PARAMETERS if p.live}


class BridgeSettings:
    """The node's parameter values under their attribute names (:data:`PARAMETERS`)."""

    def __init__(self, values: dict[str, Any]) -> None:
        for p in PARAMETERS:
            value = values.get(p.attr, p.default)
            setattr(self, p.attr, list(value) if isinstance(p.default, list) else value)
        self.lockstep = self.mode == "lockstep"

    def __getattr__(self, name: str) -> Any:
        # only reached for a name that is not a parameter (the type checker sees Any)
        raise AttributeError(f"BridgeSettings has no parameter attribute {name!r}")

    if TYPE_CHECKING:   # the type checker sees any value assignable (apply_scenario's)
        def __setattr__(self, name: str, value: Any) -> None: ...


def parse_pairs(items: list[str], what: str) -> dict[str, float]:
    """``["key=1.5", ...]`` -> ``{"key": 1.5}``; a bad item is a BridgeConfigError."""
    return _parse_pairs(items, what, BridgeConfigError)


def apply_scenario(s: BridgeSettings) -> None:
    """``emulator.scenario``: its initial operating point, road load and duration."""
    if not s.emu_scenario:
        return
    from ieds_controller.errors import ScenarioError
    from ieds_controller.scenarios import load_scenario

    try:
        sc = load_scenario(s.emu_scenario)
    except ScenarioError as exc:
        raise BridgeConfigError(f"emulator.scenario: {exc}") from None
    s.emu_speed = float(sc.initial_speed_rad_s)
    s.emu_load = float(sc.initial_load_nm)
    s.emu_road = bool(sc.road_load)
    if s.duration_s <= 0:
        s.duration_s = float(sc.duration_s)


def bridge_profile(s: BridgeSettings) -> BenchProfile:
    """The bench profile with the ``channel`` override ('unique': a fresh name)."""
    profile = load_profile(s.profile_path)
    if s.interface:
        profile = profile.with_changes(interface=s.interface)
    if s.channel:
        channel: str | int = s.channel
        if s.channel == "unique":
            channel = f"ieds-{os.getpid()}-{uuid.uuid4().hex[:6]}"
        profile = profile.with_changes(channel=channel)
    return profile


def check(s: BridgeSettings, profile: BenchProfile) -> list[str]:
    """Refuse contradictory settings (BridgeConfigError); returns warnings to log."""
    warn = []
    if s.emu_enabled and profile.interface not in ("virtual",):
        warn.append(f"emulator.enabled with interface {profile.interface!r}: the emulator shares "
                    "the bus with real nodes; make sure no motor controller is connected")
    if s.lockstep and not s.emu_enabled:
        raise BridgeConfigError(
            "mode = lockstep needs emulator.enabled = true: a real bench keeps wall-clock time "
            "(use mode = realtime)")
    if s.lockstep and s.state_reliability != "reliable":
        raise BridgeConfigError(
            "mode = lockstep needs reliable state topics (state_qos.reliability: reliable): the "
            "state the controller answers must arrive")
    if s.lockstep and s.bus_thread == "separate":
        raise BridgeConfigError(
            "mode = lockstep ticks the emulator and the host side in this node's loop: "
            "bus_thread must be auto or shared, got separate")
    if s.lockstep and s.recorder_window < 2 * s.batch_periods:
        raise BridgeConfigError(
            f"recorder_window_periods = {s.recorder_window} < 2 x batch_periods "
            f"({s.batch_periods}): the recorder acknowledges every batch_periods, the bridge "
            f"would wait for it every period")
    if not s.emu_enabled and profile.interface == "virtual":
        warn.append("virtual bus without emulator.enabled: nobody answers in this process "
                    "(python-can's virtual bus does not leave the process)")
    return warn


def emulator_config(s: BridgeSettings) -> EmulatorConfig:
    """The emulator configuration: the file, then the single-value overrides."""
    path = Path(s.emu_config)
    if s.emu_config and not path.is_file() and (CONFIG_DIR / path).is_file():
        path = CONFIG_DIR / path               # a bare name: the package's config dir
    cfg = load_emulator_config(path) if s.emu_config else emulator_config_from_mapping(None)
    changes: dict[str, Any] = {}
    if s.emu_latency >= 0:
        changes["latency_s"] = s.emu_latency / 1000.0
    if s.emu_jitter >= 0:
        changes["jitter_s"] = s.emu_jitter / 1000.0
    if s.emu_drop >= 0:
        changes["drop_rate"] = float(s.emu_drop)
    if s.emu_seed >= 0:
        changes["seed"] = int(s.emu_seed)
    noise = parse_pairs(s.emu_noise, "emulator.noise")
    bias = parse_pairs(s.emu_bias, "emulator.bias")
    if noise:
        changes["noise"] = {**cfg.noise, **noise}
    if bias:
        changes["bias"] = {**cfg.bias, **bias}
    if s.emu_vehicle != "config":
        changes["dyno_bench"] = s.emu_vehicle == "dyno_bench"
    return cfg.replace(**changes) if changes else cfg


def state_set(s: BridgeSettings, profile: BenchProfile) -> frozenset[str]:
    """The messages of one state set: ``state_set``, or the received messages with the
    shortest cycle."""
    names = [n for n in s.state_set_param if n]
    received = profile.received_by_host
    if names:
        bad = [n for n in names if n not in received]
        if bad:
            raise BridgeConfigError(
                f"state_set: {', '.join(bad)} not received on this bench (received: "
                f"{', '.join(received)})")
        return frozenset(names)
    cycles = {n: profile.cycle_times_s[n] for n in received}
    fastest = min(cycles.values())
    return frozenset(n for n, c in cycles.items() if c <= fastest * 1.0001)


def set_reference(names: frozenset[str], profile: BenchProfile) -> str:
    """The member whose alive counter counts the periods between two sets: the motor speed's
    message (MC_Feedback1 on the shipped DBC) if it is a member, else the first member with
    an alive counter (by name), else the first by name."""
    speed = profile.bench_map.message_of("motor_speed")
    if speed in names:
        return speed
    counted = sorted(n for n in names if profile.specs[n].protection.counter is not None)
    return counted[0] if counted else sorted(names)[0]


def can_log_file(s: BridgeSettings, profile: BenchProfile) -> Path | None:
    """The CAN log file from ``can_log_path`` (None: no log)."""
    if not s.can_log_path:
        return None
    p = Path(s.can_log_path)
    fmt = profile.can_log if profile.can_log != "none" else "blf"
    if p.is_dir():
        return p / f"can.{fmt}"
    if p.suffix.lower() not in (".asc", ".blf"):
        return p.with_name(p.name + f".{fmt}")
    return p

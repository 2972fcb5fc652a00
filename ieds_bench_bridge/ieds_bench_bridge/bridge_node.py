"""rclpy bridge node: the controller's ROS commands onto the bench CAN bus, the bench's feedback
frames onto the contract's state topics (docs/interfaces.md), so a controller cannot tell the
simulated plant from the bench. The safety logic is :class:`ieds_bench_bridge.can.BridgeCore`;
the bus glue is :class:`ieds_bench_bridge.can.bus.HostLoop` (one loop on the bus; profile
``periodic: bus``/``thread``: :class:`~ieds_bench_bridge.can.bus.BenchBus`); this node only
translates.

Bus and rates come from one validated bench profile (``profile`` parameter, e.g.
``bench_virtual.yaml``, ``bench_socketcan.yaml``); the node's own settings from
``config/bridge_node.yaml`` (``/bridge_node: ros__parameters:``). With ``emulator.enabled`` the
bench emulator (:class:`ieds_bench_bridge.emulator.BenchEmulator`) runs in this process on the
same bus channel -- the only way with python-can's ``virtual`` interface, which connects buses
of one process only (``ieds launch sim-can``).

Commands in (reliable, keep-last 10): ``/ieds/command/motor_torque`` (torque.z = T_ref [N·m]),
``/ieds/command/harmonic_voltage`` (d5, q5, d7, q7 [V]; the latest one goes out with each torque
command) and ``/ieds/bench/load_torque`` (torque.z, motor side [N·m]; x gear ratio on the bus).
NaN/inf commands are refused whole and out-of-range ones clamped to the DBC ranges; both are
counted, logged (rate-limited) and reported in ``/diagnostics`` (WARN). Frames go out at the
profile's cycle times from the host loop's schedule (:meth:`BridgeCore.frames_due`); each frame's
content is taken from the core at send time, so the watchdog (steady clock, ``watchdog_age_ms``
of the profile) acts on the very next frame: commands older than that -> 0 N·m, disarmed,
ERROR.

States out: every loop period the feedback frames of one period form a *set* (the profile's
received messages with the shortest cycle: MC_Feedback1, MC_CurrentDQ, MC_HarmonicCurrent,
MC_PhaseCurrentFD, DYN_Feedback on the FD bench). When every member has arrived -- or one
arrives a second time, i.e. a frame was lost (counted as an incomplete set) -- the node
publishes ``/ieds/drivetrain/joint_states`` (:meth:`BridgeCore.joint_states`: gear stages NaN),
``/ieds/motor/harmonic_current`` (velocity[0] = ωe), ``/ieds/motor/current_dq`` (z = θe),
``/ieds/motor/current_abc`` (the newest phase-current sample) and, from MC_PhaseCurrentFD,
``/ieds/motor/current_abc_batch`` (10 samples, ``dt_ns=100000``). The bench has no full-rate
torque signal: no ``torque_batch``.

Stamps: ``header.stamp`` of every state message of a set = the **host receive time** of the
frame that completed the set (the listener's steady-clock stamp mapped onto the ROS system
clock by an offset fixed at start), de-jittered by :class:`StampSmoother` (``smooth_stamps``:
the lower envelope of the receive times, one set period apart, so batches join into a
continuous waveform and the controller sees even periods); the states of one period share one
stamp, as the controller requires. ``/ieds/bench/time_reference`` (sensor_msgs/TimeReference,
one per set) keeps the rest: header.stamp = the set's stamp, ``time_ref`` = the **hardware
(interface) stamp** (``can.Message.timestamp``) of the frame that completed the set,
``header.frame_id`` = ``host_rx_ns=<raw host receive time, ns>``, source =
``<interface>:<channel>``. The CAN log beside the bag keeps the interface stamp of every frame;
``/diagnostics`` reports the host - hardware delay and the smoothing correction (p50/p99).

Arming (std_srvs/srv/Trigger, answered with the core's reason): ``~/arm`` (refused while
feedback is stale, in ESTOP/FAULT, with MC/dyno faults or a commanded torque outside the
profile's arming window), ``~/disarm``, ``~/estop`` (latched), ``~/reset`` (leave ESTOP or
clear a latched error), ``~/recover`` (explicit recovery after bus-off). ``auto_arm``
(``off`` | ``once`` | ``always``) arms without an operator once commands arrive (and, with
``wait_for_recorder``, the recorder is ready): for the emulated bench; ``hil`` keeps it ``off``.

``/diagnostics`` (``ieds/bridge_node``): at ``diagnostics_period_s`` and at once on every safety
state change and staleness transition (each transition reported once, never repeated):
the core's level and message plus bus statistics, latencies and the emulator's state.

A managed (lifecycle) node (docs/ros.md, Managed nodes): *configure* loads the profile and
DBC, checks the parameters, builds the core and opens the bus (and builds the in-process
emulator); *activate* starts receiving and the cyclic frames (torque zero until armed) and the
state topics; *deactivate* disarms -- the frames go on at zero torque with counting counters --
ignores torque commands, refuses arming and publishes no states; *cleanup* stops the frames and
closes the bus (the node waits for the next configure); *shutdown* does the same and ends the
run. ``lifecycle.autostart`` (default true) configures and activates at start; ``ieds launch``
sets it false and drives the transitions.

Exit codes: 0 run complete (``duration_s``) or stopped by SIGINT/SIGTERM, 2 invalid parameters
or profile, 3 a safety trip ended the run (``end_on_trip``), 1 other errors (e.g. the bus
cannot be opened).
"""
from __future__ import annotations

import collections
import json
import math
import os
import sys
import time
import uuid
from collections.abc import Iterable, Mapping, Sequence
from pathlib import Path
from typing import Any

import rclpy

from ieds_bench_bridge.can.bridge_core import BridgeCore, BridgeState, StalenessEvent
from ieds_bench_bridge.can.bus import BenchBus, HostLoop, ReceivedFrame, open_bus
from ieds_bench_bridge.can.health import COMPONENTS as HEALTH_COMPONENTS
from ieds_bench_bridge.can.health import BridgeHealth
from ieds_bench_bridge.can.profile import CONFIG_DIR, BenchProfile, load_profile
from ieds_bench_bridge.emulator import (
    BenchEmulator,
    EmulatorConfig,
    emulator_config_from_mapping,
    load_emulator_config,
    perturbed_params,
)
from ieds_bench_bridge.emulator.config import FD_SAMPLES
from ieds_bench_bridge.errors import (
    BridgeConfigError,
    BusLoadError,
    DbcError,
    EmulatorError,
    IedsBridgeError,
    ProfileError,
)
from ieds_common import cdr, lockstep, stats
from ieds_common import contract as C
from ieds_common import diagnostics as dg
from ieds_common import node as rn
from ieds_common.errors import LockstepTimeout
from ieds_common.paramfile import parse_pairs as _parse_pairs

NS = cdr.NS
EXIT_OK, EXIT_ERROR, EXIT_PARAMS = 0, 1, 2
AUTO_ARM = ("off", "once", "always")
#: While a message flaps between stale and fresh, at most one log line per message this often [s].
STALENESS_LOG_INTERVAL_S = 2.0
#: Core counters whose change is a safety transition (logged and reported at once).
_TRANSITION_COUNTERS = ("arms", "watchdog_trips", "feedback_lost", "mc_fault_disarms", "estops",
                        "bus_off", "bus_recovered")
_TRIP_COUNTERS = ("watchdog_trips", "feedback_lost", "mc_fault_disarms", "estops", "bus_off")
EXIT_TRIP = 3



def parse_pairs(items: Iterable[str], what: str) -> dict[str, float]:
    """``["key=1.5", ...]`` -> ``{"key": 1.5}``; a bad item is a BridgeConfigError."""
    return _parse_pairs(items, what, BridgeConfigError)


class TimeReferenceBuffer:
    """A pre-serialized sensor_msgs/TimeReference (CDR, little endian) with a fixed ``source``
    and ``header.frame_id = "host_rx_ns=<19 digits>"``: three stamps are patched per message
    instead of building a message."""

    FRAME_ID = "host_rx_ns=" + "0" * 19

    def __init__(self, source: str) -> None:
        import struct

        self._struct = struct
        buf = bytearray(b"\x00\x01\x00\x00")         # encapsulation: CDR little endian
        buf += struct.pack("<iI", 0, 0)               # header.stamp at offset 4
        fid = self.FRAME_ID.encode() + b"\x00"
        buf += struct.pack("<I", len(fid))
        self.host_offset = len(buf) + len("host_rx_ns=")
        buf += fid                                    # header.frame_id
        buf += b"\x00" * ((-(len(buf) - 4)) % 4)       # align 4 (relative to the payload)
        self.time_ref_offset = len(buf)
        buf += struct.pack("<iI", 0, 0)               # time_ref
        raw = source.encode() + b"\x00"
        buf += struct.pack("<I", len(raw)) + raw      # source
        self.buf = buf

    def bytes_for(self, stamp_ns: int, time_ref_ns: int, host_rx_ns: int = 0) -> bytes:
        """The message with ``header.stamp``, ``time_ref`` and the host receive time in
        ``header.frame_id`` [ns since the epoch]."""
        pack = self._struct.pack_into
        pack("<iI", self.buf, 4, *divmod(int(stamp_ns), NS))
        pack("<iI", self.buf, self.time_ref_offset, *divmod(int(time_ref_ns), NS))
        digits = f"{int(host_rx_ns) % 10**19:019d}".encode()
        self.buf[self.host_offset:self.host_offset + 19] = digits
        return bytes(self.buf)


class StampSmoother:
    """De-jittered stamps for a periodic stream: the lower envelope of the receive times.

    A frame is received some (non-negative, jittery) delay after it was sent, every period.
    Each stamp is the previous stamp plus the periods elapsed (counted by the caller from the
    alive counter, not guessed from jittery times), pulled towards the receive
    time: at once when the frame came *earlier* than expected (less delay: the new envelope),
    by ``alpha`` of the error when it came later (follows a slower sender clock), and reset to
    the receive time after a gap of more than ``resync_periods`` of error. Stamps are never
    later than the receive time and strictly increasing.

    Args:
        period_ns: nominal period [ns].
        alpha: share of a positive error taken per sample.
        resync_periods: an error larger than this many periods restarts at the receive time.
    """

    def __init__(self, period_ns: int, alpha: float = 0.02, resync_periods: float = 5.0) -> None:
        self.period_ns = int(period_ns)
        self.alpha = float(alpha)
        self.resync_ns = int(resync_periods * period_ns)
        self.last: int | None = None
        self.resyncs = 0
        self.correction = stats.RingStats()     # receive time - stamp [ns]

    def update(self, host_ns: int, periods: int = 1) -> int:
        """The stamp of a sample received at ``host_ns``, ``periods`` after the previous one
        (from the senders' alive counters: lost samples count)."""
        last = self.last
        if last is None:
            stamp = host_ns
        else:
            expected = last + max(1, int(periods)) * self.period_ns
            err = host_ns - expected
            if abs(err) > self.resync_ns:
                stamp = host_ns
                self.resyncs += 1
            elif err <= 0:
                stamp = host_ns
            else:
                stamp = expected + int(self.alpha * err)
            stamp = max(stamp, last + 1)
        self.last = stamp
        self.correction.add(host_ns - stamp)
        return stamp


class TimedCore(BridgeCore):
    """:class:`BridgeCore` that also measures ROS command in -> CAN frame out.

    ``frame_signals`` runs in the send path just before the frame is encoded and sent, so the
    time from :meth:`on_command` to the first MC_Command frame computed after it is the
    bridge's own latency (the frame reaches the bus some 30 µs later: encoding and the send).
    """

    def __init__(self, config: Any) -> None:
        super().__init__(config)
        self.latency = stats.RingStats()
        self._pending_ns = 0

    def on_command(self, torque_nm: float, harmonic_v4: Sequence[float] | None,
                   now_s: float) -> Any:
        result = super().on_command(torque_nm, harmonic_v4, now_s)
        if result.accepted and result.reaches_bus and not self._pending_ns:
            self._pending_ns = time.monotonic_ns()
        return result

    def frame_signals(self, name: str, now_s: float) -> dict[str, Any]:
        sig = super().frame_signals(name, now_s)
        if name == "MC_Command" and self._pending_ns:
            self.latency.add(time.monotonic_ns() - self._pending_ns)
            self._pending_ns = 0
        return sig


class BridgeNode(rn.ManagedNode):
    """The bridge node (module docstring).

    Args:
        stop: anything truthy when the node must stop (a :class:`rn.StopFlag`, or a test's
            flag).
        context: rclpy context (tests: one per test, with its own domain id).
        parameter_overrides: parameters that win over the files (tests).
    """

    def __init__(self, stop: Any, *, context: Any = None,
                 parameter_overrides: list[Any] | None = None) -> None:
        super().__init__("bridge_node", context=context, parameter_overrides=parameter_overrides)
        self.stop = stop
        self._declare()
        self._apply_scenario()
        # the fast loop exists from the start: it serves the lifecycle services
        self.loop = rn.FastLoop(self, housekeeping_s=0.01)
        self.bench: BenchBus | HostLoop | None = None
        self.emulator: BenchEmulator | None = None
        self._io_made = False
        self._active = False
        self._threads_started = False
        self._closed = True
        self._end_reason: str | None = None
        self.commands_inactive = 0
        self._last_lifecycle = ""

    # ---- lifecycle -----------------------------------------------------------------------------
    def configure_node(self) -> None:
        """Load the profile (DBC, cycle times, safety rules) and the parameters, build the
        core, create the ROS side (once) and open the bus (and build the emulator)."""
        self.profile = self._load_profile()
        self._check_params()
        self.core = TimedCore(self.profile)
        self._set_names = self._state_set()
        if not self._io_made:
            self._make_io()
            self._io_made = True
        self._reset_run_state()
        self._open()

    def activate_node(self) -> None:
        """Start the cyclic frames (torque zero until armed) and the state topics."""
        if not self._threads_started:
            self._start_threads()
        self.armed_once = False          # auto_arm once: once per activation
        self._active = True

    def deactivate_node(self) -> None:
        """Torque to zero (disarm); the cyclic frames go on with zero torque and counting
        counters, commands are ignored and no states are published until activated."""
        self._active = False
        if self.core.armed:
            self.core.disarm(self._now(), "deactivated (lifecycle)")
        self._supervise(self._now())

    def cleanup_node(self) -> None:
        """Stop the frames (and the emulator), close the bus and the CAN log."""
        self._active = False
        self._close()

    def shutdown_node(self) -> None:
        """From any state: torque to zero, close the bus, end the run."""
        self._active = False
        if hasattr(self, "core") and self.core.armed:
            self.core.disarm(self._now(), "shut down (lifecycle)")
        self._end_reason = "shut down (lifecycle)"
        self._close()

    def _reset_run_state(self) -> None:
        set_cycle_s = min(self.profile.cycle_times_s[n] for n in self._set_names)
        self.smoother = (StampSmoother(int(round(set_cycle_s * NS))) if self.smooth_stamps
                         else None)
        self._set_ref = ("MC_Feedback1" if "MC_Feedback1" in self._set_names
                         else sorted(self._set_names)[0])
        self._ref_counter: int | None = None
        self._set_periods = 1
        self._set_seen: set[str] = set()
        self._set_last: ReceivedFrame | None = None
        self._mono_to_wall_ns = time.time_ns() - time.monotonic_ns()
        self.sets = 0
        self.incomplete_sets = 0
        self.hw_delay = stats.RingStats()
        self.cmd_gap = stats.RingStats()
        self._last_cmd_rx = 0.0
        self.loop_gap_max_s = 0.0
        self.publish_errors = 0
        self.bad_messages = 0
        self.refused_logged: dict[str, float] = {}
        self.recorder_ready = False
        self.armed_once = False
        self.first_arm_s: float | None = None
        self._last_state = self.core.state
        self._last_counts = tuple(self.core.counters[k] for k in _TRANSITION_COUNTERS)
        self.trip_reason: str | None = None
        self._last_arm_try = 0.0
        self._last_arm_log = 0.0
        self._last_error = ""
        self.events: collections.deque[str] = collections.deque(maxlen=1000)  # newest last
        self._stale_log: dict[str, tuple[float, int]] = {}   # message -> (last line, skipped)
        self._stale_diag_s = -math.inf
        # lockstep: simulated steady clock [s], the stamp of the state set being published
        # [ns], the answers that arrived for it
        self._vnow = 1000.0 if self.lockstep else time.monotonic()
        self._ls_stamp = 0
        self._ls_published = False
        self._ls_feedback_lag = 0.0
        self.cmd_stamp = -1
        self.hv_stamp = -1
        self.cmd_load = 0.0
        self.last_load = math.nan
        self._cmd_torque = 0.0
        self.recorder_progress = -1
        self.republished = 0
        self.steps = 0

    # ---- parameters ----------------------------------------------------------------------------
    def _declare(self) -> None:
        d = rn.declare
        self.profile_path = d(self, "profile", "bench_virtual.yaml",
                              "bench profile YAML (bus, DBC, cycle times, safety rules); a bare "
                              "name is looked up in the package's config directory",
                              read_only=True)
        self.channel = d(self, "channel", "",
                         "CAN channel overriding the profile's ('' = the profile's; 'unique' = "
                         "a fresh virtual channel name for this process)", read_only=True)
        self.can_log_path = d(self, "can_log_path", "",
                              "CAN log beside the bag: a .asc/.blf file, or a directory (then "
                              "<dir>/can.<can_log of the profile>); '' = none", read_only=True)
        self.auto_arm = rn.declare_choice(
            self, "auto_arm", "off", AUTO_ARM,
            "arm without an operator once commands arrive: off (hardware), once, always "
            "(re-arm after a watchdog/feedback disarm; never after e-stop)")
        self.wait_for_recorder = d(self, "wait_for_recorder", False,
                                   "publish states and auto-arm only after the recorder "
                                   "announced itself on /ieds/recorder/progress (the bag then "
                                   "starts with the controller's first state)", read_only=True)
        self.end_on_trip = d(self, "end_on_trip", False,
                             "end the run (exit 3) when a safety trip (watchdog, lost feedback, "
                             "fault, e-stop, bus-off) disarms the bridge after arming: a run "
                             "without an operator must not wait forever", read_only=True)
        self.duration_s = d(self, "duration_s", 0.0,
                            "run length [s]: plant time of the in-process emulator, else wall "
                            "time since the first arming; 0 = until stopped", lo=0.0, hi=1e6)
        self.diag_period = d(self, "diagnostics_period_s", 1.0,
                             "period of /diagnostics (steady clock) [s]", lo=0.05, hi=60.0)
        self.progress_period = d(self, "progress_period_s", 0.5,
                                 "period of the IEDS_PROGRESS line on stdout (0 = off) [s]",
                                 lo=0.0, hi=60.0)
        self.supervise_period = d(self, "supervise_period_s", 0.01,
                                  "staleness/state-change checks and auto-arm attempts [s]",
                                  lo=0.001, hi=1.0)
        self.state_reliability = rn.declare_choice(
            self, "state_qos.reliability", "reliable", ("reliable", "best_effort"),
            "QoS reliability of the state topics", read_only=True)
        self.state_depth = d(self, "state_qos.depth", 10, "keep-last depth of the state topics",
                             lo=1, hi=10000, read_only=True)
        self.publish_batches = d(self, "publish_batches", True,
                                 "publish current_abc_batch from MC_PhaseCurrentFD",
                                 read_only=True)
        self.publish_time_ref = d(self, "publish_time_reference", True,
                                  "publish the hardware stamp of each set on "
                                  "/ieds/bench/time_reference", read_only=True)
        self.state_set_param = list(d(self, "state_set", [""],
                                      "feedback messages forming one state set ('' = the "
                                      "profile's received messages with the shortest cycle)",
                                      read_only=True))
        self.bus_thread = rn.declare_choice(
            self, "bus_thread", "auto", ("auto", "shared", "separate"),
            "with the in-process emulator: shared = the emulator's thread also sends and takes "
            "the host's frames (one thread under one GIL); separate = the host side on its "
            "own (the profile's periodic mode) as on hardware; auto = shared on a virtual bus",
            read_only=True)
        self.smooth_stamps = d(self, "smooth_stamps", True,
                               "stamp the state sets with the de-jittered host receive time "
                               "(lower envelope, one set period apart; StampSmoother) instead "
                               "of the raw receive time", read_only=True)
        self.mode = rn.declare_choice(
            self, "mode", "realtime", ("realtime", "lockstep"),
            "realtime: the bus and the bench keep wall-clock time (hardware, or the emulator's "
            "own thread); lockstep (in-process emulator only): this node ticks the emulator one "
            "loop period when the controller's answer to the last state set has arrived, on a "
            "simulated steady clock, and publishes /clock -- deterministic, the whole CAN path "
            "(codec, counters, CRC, DBC quantisation, watchdog, arming) as fast as it goes",
            read_only=True)
        self.lockstep = self.mode == "lockstep"
        self.lockstep_timeout = d(self, "lockstep_timeout_s", 5.0,
                                  "lockstep: no answer from the controller within this wall "
                                  "time ends the run with exit code 3 (never a hang) [s]",
                                  lo=0.01, hi=3600.0, read_only=True)
        self.recorder_window = d(self, "recorder_window_periods", 5,
                                 "lockstep with the recorder: stay at most this many periods "
                                 "ahead of it (below the state topics' keep-last depth)",
                                 lo=1, hi=1000, read_only=True)
        self.switch_interval = d(self, "switch_interval_s", 0.0,
                                 "sys.setswitchinterval for this process (0 = keep Python's "
                                 "5 ms; the one-process virtual bench runs better at 0.001)",
                                 lo=0.0, hi=0.1, read_only=True)
        # the in-process bench emulator
        self.emu_enabled = d(self, "emulator.enabled", False,
                             "run the bench emulator in this process on the same bus "
                             "(virtual interface: the only way it can answer)", read_only=True)
        self.emu_params = d(self, "emulator.parameter_set", "paper",
                            "plant parameters of the emulated bench (paper | consistent | "
                            "YAML path)", read_only=True)
        self.emu_scales = list(d(self, "emulator.plant_scales", [""],
                                 "section.field=FACTOR perturbations, e.g. drivetrain.i_m=1.03",
                                 read_only=True))
        self.emu_sets = list(d(self, "emulator.plant_overrides", [""],
                               "section.field=VALUE plant parameter overrides", read_only=True))
        self.emu_config = d(self, "emulator.config", "",
                            "emulator configuration YAML (latency, noise, bias, faults...); "
                            "'' = an ideal bench", read_only=True)
        self.emu_scenario = d(self, "emulator.scenario", "",
                              "scenario name or YAML: its initial operating point and road load "
                              "(and its duration if duration_s is 0); '' = the values below",
                              read_only=True)
        self.emu_speed = d(self, "emulator.initial_speed_rad_s", 0.0,
                           "motor speed of the initial operating point [rad/s]",
                           lo=-2000.0, hi=2000.0, read_only=True)
        self.emu_load = d(self, "emulator.initial_load_nm", 0.0,
                          "external load of the initial operating point, motor side [N·m]",
                          lo=-1000.0, hi=1000.0, read_only=True)
        self.emu_road = d(self, "emulator.road_load", True,
                          "the emulated plant's road load (false: dynamometer bench)",
                          read_only=True)
        self.emu_latency = d(self, "emulator.latency_ms", -1.0,
                             "feedback latency [ms] (-1 = the configuration file's)",
                             lo=-1.0, hi=1000.0, read_only=True)
        self.emu_jitter = d(self, "emulator.jitter_ms", -1.0,
                            "feedback jitter [ms] (-1 = the configuration file's)",
                            lo=-1.0, hi=1000.0, read_only=True)
        self.emu_drop = d(self, "emulator.drop_rate", -1.0,
                          "feedback frame drop probability (-1 = the configuration file's)",
                          lo=-1.0, hi=1.0, read_only=True)
        self.emu_noise = list(d(self, "emulator.noise", [""],
                                "SIGNAL=STD sensor noise (adds to the file's)", read_only=True))
        self.emu_bias = list(d(self, "emulator.bias", [""],
                               "SIGNAL=OFFSET sensor bias (adds to the file's)", read_only=True))
        self.emu_seed = d(self, "emulator.seed", -1, "random seed (-1 = the file's)",
                          lo=-1, hi=2**31 - 1, read_only=True)
        self.emu_vehicle = rn.declare_choice(
            self, "emulator.vehicle", "config", ("config", "dyno_bench", "road"),
            "what the dynamometer emulates: dyno_bench (the vehicle inertia on its rotor at the "
            "half shafts), road (road-load simulation: tyres and vehicle behind the half "
            "shafts, the paper's road vehicle, its speed in DYN_VehicleSim); config = the "
            "emulator config file's dyno_bench", read_only=True)
        self.add_on_set_parameters_callback(self._on_set)

    def _on_set(self, params: list[Any]) -> Any:
        for p in params:
            if p.name == "auto_arm":
                try:
                    rn.check_choice("auto_arm", p.value, AUTO_ARM)
                except ValueError as exc:
                    return rn.refuse(str(exc))
        rn.assign_live(self, params, {"auto_arm": "auto_arm", "duration_s": "duration_s",
                                      "diagnostics_period_s": "diag_period"})
        return rn.accept()

    def _apply_scenario(self) -> None:
        if not self.emu_scenario:
            return
        from ieds_controller.errors import ScenarioError
        from ieds_controller.scenarios import load_scenario

        try:
            sc = load_scenario(self.emu_scenario)
        except ScenarioError as exc:
            raise BridgeConfigError(f"emulator.scenario: {exc}") from None
        self.emu_speed = float(sc.initial_speed_rad_s)
        self.emu_load = float(sc.initial_load_nm)
        self.emu_road = bool(sc.road_load)
        if self.duration_s <= 0:
            self.duration_s = float(sc.duration_s)

    def _load_profile(self) -> BenchProfile:
        profile = load_profile(self.profile_path)
        if self.channel:
            channel: str | int = self.channel
            if self.channel == "unique":
                channel = f"ieds-{os.getpid()}-{uuid.uuid4().hex[:6]}"
            profile = profile.with_changes(channel=channel)
        return profile

    def _check_params(self) -> None:
        if self.emu_enabled and self.profile.interface not in ("virtual",):
            self.get_logger().warning(
                f"emulator.enabled with interface {self.profile.interface!r}: the emulator "
                "shares the bus with real nodes; make sure no motor controller is connected")
        if self.mode == "lockstep" and not self.emu_enabled:
            raise BridgeConfigError(
                "mode = lockstep needs emulator.enabled = true: a real bench keeps wall-clock "
                "time (use mode = realtime)")
        if self.mode == "lockstep" and self.state_reliability != "reliable":
            raise BridgeConfigError(
                "mode = lockstep needs reliable state topics (state_qos.reliability: "
                "reliable): the state the controller answers must arrive")
        if self.mode == "lockstep" and self.bus_thread == "separate":
            raise BridgeConfigError(
                "mode = lockstep ticks the emulator and the host side in this node's loop: "
                "bus_thread must be auto or shared, got separate")
        if not self.emu_enabled and self.profile.interface == "virtual":
            self.get_logger().warning(
                "virtual bus without emulator.enabled: nobody answers in this process "
                "(python-can's virtual bus does not leave the process)")

    def emulator_config(self) -> EmulatorConfig:
        """The emulator configuration: the file, then the single-value overrides."""
        path = Path(self.emu_config)
        if self.emu_config and not path.is_file() and (CONFIG_DIR / path).is_file():
            path = CONFIG_DIR / path               # a bare name: the package's config dir
        cfg = load_emulator_config(path) if self.emu_config else (
            emulator_config_from_mapping(None))
        changes: dict[str, Any] = {}
        if self.emu_latency >= 0:
            changes["latency_s"] = self.emu_latency / 1000.0
        if self.emu_jitter >= 0:
            changes["jitter_s"] = self.emu_jitter / 1000.0
        if self.emu_drop >= 0:
            changes["drop_rate"] = float(self.emu_drop)
        if self.emu_seed >= 0:
            changes["seed"] = int(self.emu_seed)
        noise = parse_pairs(self.emu_noise, "emulator.noise")
        bias = parse_pairs(self.emu_bias, "emulator.bias")
        if noise:
            changes["noise"] = {**cfg.noise, **noise}
        if bias:
            changes["bias"] = {**cfg.bias, **bias}
        if self.emu_vehicle != "config":
            changes["dyno_bench"] = self.emu_vehicle == "dyno_bench"
        return cfg.replace(**changes) if changes else cfg

    # ---- io ------------------------------------------------------------------------------------
    def _make_io(self) -> None:
        from geometry_msgs.msg import Vector3Stamped, WrenchStamped
        from sensor_msgs.msg import JointState, TimeReference
        from std_srvs.srv import Trigger

        sq = rn.qos(self.state_reliability, self.state_depth)
        cp = self.create_publisher
        self.pub_js = cp(JointState, C.JOINT_STATES, sq)
        self.pub_hc = cp(JointState, C.HARMONIC_CURRENT, sq)
        self.pub_dq = cp(Vector3Stamped, C.CURRENT_DQ, sq)
        self.pub_abc = cp(Vector3Stamped, C.CURRENT_ABC, sq)
        self.pub_ab = (cp(JointState, C.CURRENT_ABC_BATCH, sq)
                       if self.publish_batches else None)
        self.pub_tref = cp(TimeReference, C.TIME_REFERENCE, sq) if self.publish_time_ref else None
        self.diag = rn.Diagnostics(self, "ieds/bridge_node",
                                   hardware_id=f"{self.profile.interface}:{self.profile.channel}")
        self.m_tref = TimeReferenceBuffer(f"{self.profile.interface}:{self.profile.channel}")
        # one status per component beside the node's summary status (docs/ros.md)
        self.health = BridgeHealth()
        domain = os.environ.get("ROS_DOMAIN_ID", "0")
        self.diag.board.add("dds_loop", hardware_id=f"dds:ROS_DOMAIN_ID={domain}")
        for name in HEALTH_COMPONENTS:
            self.diag.board.add(name)
        self.m_js = cdr.joint_state_layout(C.JOINT_NAMES, 7, 7, 7).buffer()
        self.m_hc = cdr.joint_state_layout(C.HARMONIC_NAMES, 4, 1, 0).buffer()
        self.m_dq = cdr.vector3_stamped_layout().buffer()
        self.m_abc = cdr.vector3_stamped_layout().buffer()
        self.m_ab: Any = None
        self.batch_dt_ns = 100_000
        self.ls = lockstep.LockstepServer("bridge_node", self.lockstep_timeout, self.loop,
                                          self.stop, self.get_logger().warning)
        self.r_wrench = rn.WrenchStampedReader()
        self.r_hv = rn.JointStateReader(C.HARMONIC_NAMES, 4, 0, 0)
        self.hv = (0.0, 0.0, 0.0, 0.0)
        self.command_stamps: list[tuple[int, int]] | None = None  # benchmark: (key, stamp)
        self.commands = 0
        self.loads = 0
        self.sub_tq = self.loop.subscribe(WrenchStamped, C.MOTOR_TORQUE, self._on_torque,
                                          rn.COMMAND_QOS)
        self.sub_hv = self.loop.subscribe(JointState, C.HARMONIC_VOLTAGE, self._on_hv,
                                          rn.COMMAND_QOS)
        self.sub_load = self.loop.subscribe(WrenchStamped, C.LOAD_TORQUE, self._on_load,
                                            rn.COMMAND_QOS)
        from rosgraph_msgs.msg import Clock

        # the recorder's progress (its newest stamp): start hand-shake, lockstep flow control
        self.sub_rec = self.loop.subscribe(Clock, C.RECORDER_PROGRESS, self._on_recorder,
                                           rn.qos("reliable", 1, "transient_local"))
        self.pub_clock = cp(Clock, C.CLOCK, rn.CLOCK_QOS) if self.lockstep else None
        self.m_clock = cdr.clock_layout().buffer()

        self.safety_services = [
            self.create_service(Trigger, name, fn)
            for name, fn in (("~/arm", self._srv_arm), ("~/disarm", self._srv_disarm),
                             ("~/estop", self._srv_estop), ("~/reset", self._srv_reset),
                             ("~/recover", self._srv_recover))]

    def _state_set(self) -> frozenset[str]:
        names = [n for n in self.state_set_param if n]
        received = self.profile.received_by_host
        if names:
            bad = [n for n in names if n not in received]
            if bad:
                raise BridgeConfigError(
                    f"state_set: {', '.join(bad)} not received on this bench (received: "
                    f"{', '.join(received)})")
            return frozenset(names)
        cycles = {n: self.profile.cycle_times_s[n] for n in received}
        fastest = min(cycles.values())
        return frozenset(n for n, c in cycles.items() if c <= fastest * 1.0001)

    # ---- commands in ---------------------------------------------------------------------------
    def _report_refusal(self, result: Any) -> None:
        now = self._now()
        key = result.reason or "; ".join(result.clamped)
        kind = "refused" if not result.accepted else "clamped"
        last = self.refused_logged.get(kind, 0.0)
        if now - last >= 1.0:               # log and report at once, at most 1/s per kind
            self.refused_logged[kind] = now
            self.get_logger().warning(f"command {kind}: {key}")
            self._diagnose(now)

    def _on_torque(self, data: bytes, info: dict | None) -> None:
        try:
            _, force, torque = self.r_wrench.read(data)
            tz = float(torque[2])
        except Exception:  # noqa: BLE001 - a malformed message is counted, never fatal
            self.bad_messages += 1
            return
        if not self._active:         # inactive (lifecycle): torque stays zero
            self.commands_inactive += 1
            return
        self.commands += 1
        if self.lockstep:            # applied with its harmonic voltages by the loop
            self._cmd_torque = tz
            self.cmd_load = float(force[2])  # the load the command assumes (motor side)
            self.cmd_stamp = cdr.read_stamp_ns(data)
            return
        t_rx = time.monotonic()
        if self._last_cmd_rx:
            self.cmd_gap.add((t_rx - self._last_cmd_rx) * NS)
        self._last_cmd_rx = t_rx
        result = self.core.on_command(tz, self.hv, time.monotonic())
        if result.accepted and self.bench is not None:
            self.bench.send_command_frames()   # now, on this thread (the cyclic: backstop)
        if self.command_stamps is not None and result.reaches_bus:
            self.command_stamps.append((int(round(tz * 100)), cdr.read_stamp_ns(data)))
        if not result.accepted or result.clamped:
            self._report_refusal(result)

    def _on_hv(self, data: bytes, info: dict | None) -> None:
        try:
            _, pos, _, _ = self.r_hv.read(data)
        except Exception:  # noqa: BLE001
            self.bad_messages += 1
            return
        self.hv = tuple(float(v) for v in pos)
        self.hv_stamp = cdr.read_stamp_ns(data)

    def _on_load(self, data: bytes, info: dict | None) -> None:
        try:
            _, _, torque = self.r_wrench.read(data)
            tz = float(torque[2])
        except Exception:  # noqa: BLE001
            self.bad_messages += 1
            return
        self.loads += 1
        self.last_load = tz
        result = self.core.on_load_torque(tz, self._now())
        if not result.accepted or result.clamped:
            self._report_refusal(result)

    def _on_recorder(self, data: bytes, info: dict | None) -> None:
        self.recorder_ready = True
        self.recorder_progress = max(self.recorder_progress, cdr.read_stamp_ns(data))

    def _now(self) -> float:
        """The steady clock of the safety logic [s]: simulated in lockstep."""
        return self._vnow if self.lockstep else time.monotonic()

    # ---- services ------------------------------------------------------------------------------
    def _answer(self, response: Any, ok: bool, message: str) -> Any:
        response.success = bool(ok)
        response.message = message
        self.get_logger().info(f"service: {message}")
        self._supervise(self._now())
        return response

    def _srv_arm(self, request: Any, response: Any) -> Any:
        if not self._active:
            return self._answer(response, False, f"arming refused: the node is "
                                f"{self.lifecycle_state} (lifecycle), activate it first")
        res = self.core.arm(self._now())
        if res.ok:
            self._on_armed()
        return self._answer(response, res.ok, res.reason or "armed")

    def _srv_disarm(self, request: Any, response: Any) -> Any:
        self.core.disarm(self._now(), "operator (service)")
        return self._answer(response, True, "disarmed")

    def _srv_estop(self, request: Any, response: Any) -> Any:
        self.core.estop(self._now(), "operator (service)")
        return self._answer(response, True, "e-stop latched until reset")

    def _srv_reset(self, request: Any, response: Any) -> Any:
        res = self.core.reset(self._now())
        return self._answer(response, res.ok, res.reason)

    def _srv_recover(self, request: Any, response: Any) -> Any:
        if self.bench is None:
            return self._answer(response, False, "bus not started")
        was = self.core.state
        self.bench.recover()
        ok = was is not BridgeState.FAULT or self.core.state is not BridgeState.FAULT
        return self._answer(response, ok, f"recover: {was.name} -> {self.core.state.name}")

    def _serve_safety_services(self) -> int:
        """Answer waiting arm/disarm/estop/reset/recover requests now (the main loop calls
        this every supervision period: a safety request never waits behind the executor's
        other work)."""
        return sum(rn.serve_requests(srv) for srv in self.safety_services)

    def _on_armed(self) -> None:
        self.armed_once = True
        if self.first_arm_s is None:
            self.first_arm_s = self._now()

    # ---- feedback out (in the bus listener's thread) -------------------------------------------
    def _on_frame(self, rf: ReceivedFrame) -> None:
        if not self._active:
            return                           # inactive (lifecycle): no states
        if self.wait_for_recorder and not self.recorder_ready:
            return                           # the bag shall start with the first state
        name = rf.frame.name
        wall_ns = rf.host_stamp_ns + self._mono_to_wall_ns
        if not self.lockstep:                # lockstep: simulated host time
            self.hw_delay.add(wall_ns - rf.hw_stamp_s * 1e9)
        if name == self._set_ref:            # periods since the last set, from its counter
            c = rf.frame.counter
            if self._ref_counter is not None:
                self._set_periods = (c - self._ref_counter) % 16 or 16
            self._ref_counter = c
        if name in self._set_names:
            if name in self._set_seen:       # a member came twice: the set lost a frame
                self.incomplete_sets += 1
                self._publish_set()
            self._set_seen.add(name)
            self._set_last = rf
            if len(self._set_seen) == len(self._set_names):
                self._publish_set()
        elif name == "MC_PhaseCurrent":
            self._publish_abc(self._ls_stamp if self.lockstep else wall_ns)

    def _publish_abc(self, stamp: int) -> None:
        sig = self.core.latest("MC_PhaseCurrent")
        if sig is None:
            return
        m = self.m_abc
        m.set_stamp(stamp)
        m["vector"][:] = (sig["i_a_a"], sig["i_b_a"], sig["i_c_a"])
        self.pub_abc.publish(m.tobytes())

    def _publish_set(self, resend: bool = False) -> None:
        """Publish the state set (``resend``: the same stamp and newest values again, without
        the phase-current batch, which would duplicate samples)."""
        rf = self._set_last
        seen = self._set_seen if not resend else set(self._set_names) - {"MC_PhaseCurrentFD"}
        if not resend:
            self._set_seen = set()
        if rf is None:
            return
        host = rf.host_stamp_ns + self._mono_to_wall_ns
        periods, self._set_periods = self._set_periods, 1
        if self.lockstep:                    # sim time: the period being published
            stamp = self._ls_stamp
            self._ls_published = True
        else:
            stamp = self.smoother.update(host, periods) if self.smoother is not None else host
        core = self.core
        try:
            js = core.joint_states()
            m = self.m_js
            m.set_stamp(stamp)
            m["position"][:] = js.position
            m["velocity"][:] = js.velocity
            m["effort"][:] = js.effort
            self.pub_js.publish(m.tobytes())
            hc = core.latest("MC_HarmonicCurrent")
            m = self.m_hc
            m.set_stamp(stamp)
            if hc is not None:
                m["position"][:] = (hc["i_d5_a"], hc["i_q5_a"], hc["i_d7_a"], hc["i_q7_a"])
            else:
                m["position"][:] = math.nan
            m["velocity"][0] = core.omega_e_radps()
            self.pub_hc.publish(m.tobytes())
            dq = core.latest("MC_CurrentDQ")
            if dq is not None and ("MC_CurrentDQ" in seen or "MC_CurrentDQ" not in
                                   self._set_names):
                m = self.m_dq
                m.set_stamp(stamp)
                m["vector"][:] = (dq["i_d_a"], dq["i_q_a"], dq["theta_e_rad"])
                self.pub_dq.publish(m.tobytes())
            if "MC_PhaseCurrentFD" in seen:
                self._publish_fd(stamp)
            self.sets += 0 if resend else 1
            if self.pub_tref is not None:
                self.pub_tref.publish(self.m_tref.bytes_for(stamp, int(rf.hw_stamp_s * 1e9),
                                                            host))
        except Exception as exc:  # noqa: BLE001 - never into the Notifier (it stops receiving)
            self.publish_errors += 1
            self._last_error = f"publish: {exc}"

    def _publish_fd(self, stamp: int) -> None:
        fd = self.core.latest("MC_PhaseCurrentFD")
        if fd is None:
            return
        ia = [fd[f"i_a_{j}_a"] for j in range(FD_SAMPLES)]
        ib = [fd[f"i_b_{j}_a"] for j in range(FD_SAMPLES)]
        ic = [fd[f"i_c_{j}_a"] for j in range(FD_SAMPLES)]
        m = self.m_abc
        m.set_stamp(stamp)
        m["vector"][:] = (ia[-1], ib[-1], ic[-1])
        self.pub_abc.publish(m.tobytes())
        if self.pub_ab is None:
            return
        dt_ns = int(fd["sample_period_us"]) * 1000
        if self.m_ab is None or dt_ns != self.batch_dt_ns:
            self.batch_dt_ns = dt_ns
            self.m_ab = cdr.joint_state_layout(C.ABC_BATCH_NAMES, FD_SAMPLES, FD_SAMPLES,
                                              FD_SAMPLES, cdr.batch_frame_id(dt_ns)).buffer()
        m = self.m_ab
        m.set_stamp(stamp - (FD_SAMPLES - 1) * dt_ns)   # the last sample is at the stamp
        m["position"][:] = ia
        m["velocity"][:] = ib
        m["effort"][:] = ic
        self.pub_ab.publish(m.tobytes())

    # ---- supervision (main thread) -------------------------------------------------------------
    def _supervise(self, now: float) -> None:
        core = self.core
        for ev in core.staleness_events(now):
            self._staleness(ev)
        state = core.state
        counts = tuple(core.counters[k] for k in _TRANSITION_COUNTERS)
        if state is not self._last_state or counts != self._last_counts:
            diag = core.diagnostics(now)
            changed = [k for k, a, b in zip(_TRANSITION_COUNTERS, counts, self._last_counts)
                       if a != b]
            text = (f"{self._last_state.name} -> {state.name}"
                    + (f" ({', '.join(changed)})" if changed else "") + f": {diag['message']}")
            self.events.append(text)
            if diag["level_code"] >= dg.ERROR:
                self.get_logger().error(text)
            else:
                self.get_logger().info(text)
            tripped = self.armed_once and state is not BridgeState.ARMED and any(
                k in _TRIP_COUNTERS for k in changed)
            if tripped and self.trip_reason is None:
                self.trip_reason = diag["message"]
            self._last_state = state
            self._last_counts = counts
            self._diagnose(now, diag)
        if self.auto_arm != "off" and state is BridgeState.DISARMED and self._active:
            self._maybe_auto_arm(now)

    def _staleness(self, ev: StalenessEvent) -> None:
        """A message went stale or fresh again: one log line per message and state change, at
        most one per :data:`STALENESS_LOG_INTERVAL_S` while it flaps (the next line says how
        many changes it left out), and ``/diagnostics`` at most every 0.1 s. A flapping
        message (frames lost under load) used to log and publish on every change: the rclpy
        logger's caller lookup then took a third of the bridge's CPU and lost more frames."""
        text = ev.describe()
        self.events.append(text)
        name = text.split(" ", 1)[0]
        last_s, skipped = self._stale_log.get(name, (-math.inf, 0))
        if ev.now_s - last_s >= STALENESS_LOG_INTERVAL_S:
            line = text + (f" ({skipped} more stale/fresh changes in {ev.now_s - last_s:.1f} s)"
                           if skipped and math.isfinite(last_s) else "")
            (self.get_logger().warning if ev.stale else self.get_logger().info)(line)
            self._stale_log[name] = (ev.now_s, 0)
        else:
            self._stale_log[name] = (last_s, skipped + 1)
        if ev.now_s - self._stale_diag_s >= 0.1:
            self._stale_diag_s = ev.now_s
            self._diagnose(ev.now_s)

    def _maybe_auto_arm(self, now: float) -> None:
        if self.auto_arm == "once" and self.armed_once:
            return
        if now - self._last_arm_try < 0.02:
            return
        self._last_arm_try = now
        now = self._now()                # fresh: the loop's time may be old under load
        age = self.core.command_age_s(now)
        if age is None or age > 0.5 * self.profile.watchdog_age_s:
            return
        if self.wait_for_recorder and not self.recorder_ready:
            return
        res = self.core.arm(now)
        if res.ok:
            self._on_armed()
            self.get_logger().info("auto-arm: armed")
        elif now - self._last_arm_log > 2.0:
            self._last_arm_log = now
            self.get_logger().warning(f"auto-arm refused: {res.reason}")

    def _stats(self, now: float) -> dict[str, Any]:
        st: dict[str, Any] = {
            "profile": self.profile.name,
            "interface": self.profile.interface,
            "channel": str(self.profile.channel),
            "bus_load_pct": round(self.profile.bus_load.load_pct, 2) if self.profile.bus_load
            else "",
            "sets_published": self.sets,
            "incomplete_sets": self.incomplete_sets,
            "ros_commands": self.commands,
            "ros_load_commands": self.loads,
            "bad_messages": self.bad_messages,
            "publish_errors": self.publish_errors,
            "latency_cmd_to_frame_ms_p50": self.core.latency.percentile(50) / 1e6,
            "latency_cmd_to_frame_ms_p99": self.core.latency.percentile(99) / 1e6,
            "latency_cmd_to_frame_ms_max": self.core.latency.max / 1e6,
            "hw_to_host_ms_p50": self.hw_delay.percentile(50) / 1e6,
            "hw_to_host_ms_p99": self.hw_delay.percentile(99) / 1e6,
            "hw_to_host_ms_max": self.hw_delay.max / 1e6,
            "stamp_correction_ms_p50": (self.smoother.correction.percentile(50) / 1e6
                                        if self.smoother else 0.0),
            "stamp_correction_ms_p99": (self.smoother.correction.percentile(99) / 1e6
                                        if self.smoother else 0.0),
            "stamp_resyncs": self.smoother.resyncs if self.smoother else 0,
            "command_gap_ms_p99": self.cmd_gap.percentile(99) / 1e6,
            "command_gap_ms_max": self.cmd_gap.max / 1e6,
            "main_loop_gap_ms_max": self.loop_gap_max_s * 1e3,
            "auto_arm": self.auto_arm,
            "mode": self.mode,
            "lifecycle": self.lifecycle_state,
            "ros_commands_inactive": self.commands_inactive,
        }
        if self.lockstep:
            st.update(lockstep_periods=self.steps, lockstep_republished=self.republished,
                      recorder_waits=self.ls.recorder_waits,
                      lockstep_wait_ms_p50=self.ls.wait_stats.percentile(50) / 1e6,
                      lockstep_wait_ms_p99=self.ls.wait_stats.percentile(99) / 1e6)
        if self.bench is not None:
            bs = self.bench.stats()
            codec = bs["codec"]
            st["frames_rx_accepted"] = codec["total_accepted"]
            st["frames_rx_rejected"] = codec["total_rejected"]
            for reason, n in codec["rejected"].items():
                st[f"rejected.{reason}"] = n
            st["frames_lost"] = sum(codec["lost_frames"].values())
            st["frames_tx"] = sum(bs["sent"].values())
            st["tx_errors"] = bs["tx_errors"]
            st["periodic_mode"] = bs["periodic_mode"]
            st["can_log"] = bs["log_path"]
            st["can_log_frames"] = bs["log_frames"]
        if self.emulator is not None:
            es = self.emulator.status()
            for k, v in es.items():
                st[f"emulator.{k}"] = ",".join(v) if isinstance(v, list) else v
            est = self.emulator.stats()
            for k in ("ticks", "late_ticks", "skipped_ticks", "rt_priority", "feedback_sent",
                      "feedback_dropped", "commands_rejected", "tick_late_ms_p99",
                      "tick_late_ms_max"):
                st[f"emulator.{k}"] = est[k]
        return st

    def _diagnose(self, now: float, diag: Mapping[str, Any] | None = None) -> None:
        diag = diag or self.core.diagnostics(now)
        values = dict(diag["values"])
        values.update(self._stats(now))
        if self._last_error:
            values["last_error"] = self._last_error
        stamp = self._ls_stamp if self.lockstep else time.time_ns()
        self.diag.publish(stamp, int(diag["level_code"]), str(diag["message"]), values)
        board = self.diag.board
        bus = values if self.bench is not None and not self._closed else None
        for name, h in self.health.evaluate(diag, bus).items():
            board.update(name, h.level, h.message, **h.values)
        h = self.health.dds_loop(values, self.lifecycle_state)
        board.update("dds_loop", h.level, h.message, **h.values)
        self.diag.spin(stamp, force=True)

    def _progress(self, t_s: float, rate: float) -> None:
        mode = ("sim-can-lockstep" if self.lockstep else "sim-can") if self.emulator else "hil"
        print(f"IEDS_PROGRESS node=bridge_node t={t_s:.3f} duration={self.duration_s:.3f} "
              f"rate={rate:.0f} mode={mode} state={self.core.state.name}", flush=True)

    def run_time_s(self) -> float:
        """Lockstep: sim time of the published states; plant time of the in-process emulator;
        else wall time since the first arming [s]."""
        if self.lockstep:
            return self._ls_stamp / NS
        if self.emulator is not None:
            return self.emulator.plant_time_s
        return 0.0 if self.first_arm_s is None else time.monotonic() - self.first_arm_s

    # ---- bus and emulator ----------------------------------------------------------------------
    def start(self) -> None:
        """Configure and activate now (a node run without a lifecycle manager; tests)."""
        self.autostart()

    def _open(self) -> None:
        """Open the bus and build the host side (and the emulator); no thread runs yet."""
        if self.switch_interval > 0:
            sys.setswitchinterval(self.switch_interval)
        self.m_tref = TimeReferenceBuffer(f"{self.profile.interface}:{self.profile.channel}")
        hw = f"{self.profile.interface}:{self.profile.channel}"
        self.diag.hardware_id = hw
        for name, hw_id in (("can_bus", hw), ("mc_link", f"motor controller@{hw}"),
                            ("dyno_link", f"dynamometer@{hw}"), ("watchdog", hw)):
            self.diag.board.set_hardware_id(name, hw_id)
        log_path = self._can_log_file()
        self._log_path = log_path
        shared = self.emu_enabled and (self.lockstep or self.bus_thread == "shared" or (
            self.bus_thread == "auto" and self.profile.interface == "virtual"))
        clock = (lambda: self._vnow) if self.lockstep else time.monotonic
        bus = open_bus(self.profile)
        self.emulator = None
        try:
            if self.emu_enabled:
                params = perturbed_params(self.emu_params,
                                          overrides=parse_pairs(self.emu_sets,
                                                                "emulator.plant_overrides"),
                                          scales=parse_pairs(self.emu_scales,
                                                             "emulator.plant_scales"))
                host = (HostLoop(self.profile, self.core, bus, log_path, self._on_frame,
                                 clock=clock) if shared else None)
                self.emulator = BenchEmulator(
                    self.profile, params, self.emulator_config(), bus=open_bus(self.profile),
                    initial_speed_rad_s=self.emu_speed, initial_load_nm=self.emu_load,
                    road_load=self.emu_road, host=host, clock=clock)
                self.emulator._own_bus = True
                if self.lockstep:
                    cfg, period = self.emulator.config, self.emulator.period_s
                    lag = cfg.latency_s + cfg.jitter_s
                    if lag >= 0.999 * period:
                        raise BridgeConfigError(
                            f"mode = lockstep: emulator feedback latency + jitter = "
                            f"{lag * 1e3:.3f} ms must stay below the loop period "
                            f"({period * 1e3:.3f} ms): a state set must arrive within its "
                            f"period (longer delays: mode = realtime, or run_closed_loop's "
                            f"delay_periods)")
                    self._ls_feedback_lag = lag
            if shared:
                self.bench = host
            elif self.profile.periodic in ("auto", "loop"):
                self.bench = HostLoop(self.profile, self.core, bus, log_path, self._on_frame)
            else:
                self.bench = BenchBus(self.profile, core=self.core, bus=bus, log_path=log_path,
                                      on_frame=self._on_frame)
                self.bench._own_bus = True
        except Exception:
            bus.shutdown()
            if self.emulator is not None:
                self.emulator.stop()
                self.emulator = None
            raise
        self._closed = False
        self._threads_started = False

    def _start_threads(self) -> None:
        """Start receiving and the cyclic frames (and the emulator's own clock)."""
        shared = self._shared_host()
        if self.bench is not None and not shared:
            self.bench.start()
        if self.emulator is not None and not self.lockstep:
            self.emulator.start()        # lockstep: run() ticks it
        self._threads_started = True
        mode = ("shared with the emulator" if shared
                else self.bench.sender.mode if isinstance(self.bench, BenchBus)
                else "one loop thread")
        log_path = self._log_path
        self.get_logger().info(
            f"bench {self.profile.name}: {self.profile.interface}:{self.profile.channel}, "
            f"{'CAN FD' if self.profile.fd else 'classic CAN'}, bus load "
            f"{self.profile.bus_load.load_pct if self.profile.bus_load else 0:.1f} %, state set "
            f"{', '.join(sorted(self._set_names))}, host frames: {mode}"
            + (", emulator in-process" if self.emulator else "")
            + (" (lockstep: ticked on the controller's answers, simulated clock)"
               if self.lockstep else "")
            + (f", CAN log {log_path}" if log_path else ""))

    def _shared_host(self) -> bool:
        """The host side is driven by the emulator's thread (one-process bench)."""
        return (self.bench is not None and self.emulator is not None
                and self.bench is self.emulator.host)

    def _close(self) -> None:
        """Stop the emulator, sending, receiving and logging, close the bus (idempotent; the
        statistics stay readable)."""
        if self._closed:
            return
        self._closed = True
        self._threads_started = False
        if self._shared_host():
            self.emulator.stop()             # its thread drives the host side
        if self.bench is not None:
            self.bench.stop()
        if self.emulator is not None:
            self.emulator.stop()

    def _can_log_file(self) -> Path | None:
        """The CAN log file from ``can_log_path`` (None: no log)."""
        if not self.can_log_path:
            return None
        p = Path(self.can_log_path)
        fmt = self.profile.can_log if self.profile.can_log != "none" else "blf"
        if p.is_dir():
            return p / f"can.{fmt}"
        if p.suffix.lower() not in (".asc", ".blf"):
            return p.with_name(p.name + f".{fmt}")
        return p

    def run(self) -> int:
        """Serve the lifecycle services; while configured (inactive or active) run the bench
        until stopped, ``duration_s`` of run time or a lifecycle shutdown; after a cleanup
        wait for the next configure. Returns the exit code."""
        if self.autostart_enabled:
            self.autostart()
        while True:
            if not self.wait_until_active(self.loop, self.stop):
                reason = self._end_reason or "stopped by signal"
                if hasattr(self, "core"):
                    self.finish(reason)
                return EXIT_OK
            code = self._run_lockstep() if self.lockstep else self._run_realtime()
            if code is not None:
                return code
            self.get_logger().info("unconfigured: bus closed; waiting for configure")

    def _lifecycle_exit(self) -> bool:
        """True when a cleanup or shutdown ended the configured phase (run loops poll it)."""
        return self.lifecycle_state not in (rn.ACTIVE, rn.INACTIVE) or (
            self._end_reason is not None)

    def _run_realtime(self) -> int | None:
        """The real-time loop (None: cleaned up, the node waits for configure again)."""
        loop = self.loop
        wall0 = time.monotonic()
        next_diag = wall0 + self.diag_period
        next_prog = wall0 + (self.progress_period or 1e9)
        next_sup = wall0
        next_poll = wall0
        last_sets, last_wall = 0, wall0
        last_iter = wall0
        reason = "stopped by signal"
        ctx = self.context
        while not self.stop and ctx.ok():
            loop.spin_once(int(min(self.supervise_period, 0.01) * NS))
            now = time.monotonic()
            gap = now - last_iter
            last_iter = now
            if gap > self.loop_gap_max_s:
                self.loop_gap_max_s = gap
            if now >= next_sup:
                next_sup = now + self.supervise_period
                self._serve_safety_services()
                self._supervise(now)
            if now >= next_poll and self.bench is not None:
                next_poll = now + 0.1
                self.bench.poll()
            if now >= next_diag:
                next_diag = now + self.diag_period
                self._diagnose(now)
            if now >= next_prog:
                next_prog = now + self.progress_period
                rate = (self.sets - last_sets) / max(now - last_wall, 1e-9)
                last_sets, last_wall = self.sets, now
                self._progress(self.run_time_s(), rate)
            if self.duration_s > 0 and self.run_time_s() >= self.duration_s:
                reason = "duration reached"
                break
            if self._trip_ends_run():
                self.finish(f"safety trip: {self.trip_reason}")
                return EXIT_TRIP
            loop.housekeeping()
            lc = self.lifecycle_state
            if lc != self._last_lifecycle:          # report a transition at once
                self._last_lifecycle = lc
                if lc in (rn.ACTIVE, rn.INACTIVE):
                    self._diagnose(now)
            if self._lifecycle_exit():
                if self._end_reason is None and self.lifecycle_state == rn.UNCONFIGURED:
                    return None
                reason = self._end_reason or "shut down (lifecycle)"
                break
        self.finish(reason)
        return EXIT_OK

    def _trip_ends_run(self) -> bool:
        """``end_on_trip``: a safety trip after arming ends the run -- unless ``auto_arm:
        always`` will re-arm (never out of ESTOP or FAULT)."""
        return self.end_on_trip and self.trip_reason is not None and (
            self.auto_arm != "always"
            or self.core.state in (BridgeState.ESTOP, BridgeState.FAULT))

    # ---- lockstep (in-process emulator) -------------------------------------------------------
    def _run_lockstep(self) -> int | None:
        """Tick the emulator one period per answer of the controller (simulated clock).

        Period k: the state set stamped ``(k+1)·T`` (sim time, the plant node's convention)
        is published with ``/clock``; once the controller's torque and harmonic voltages
        stamped so have arrived (and the load the torque command assumes, its force.z), the
        command goes into the core at the simulated time, the clock advances one period and
        the emulator ticks: the host frames due go out on the bus, the emulated MC and dyno
        decode and apply them, the plant advances, the feedback frames come back through the
        strict codec and form the next set. A set that does not complete in its tick (a
        dropped frame) is published from the newest values and counted.
        """
        emu = self.emulator
        assert emu is not None
        period_s = emu.period_s
        period_ns = int(round(period_s * NS))
        n_end = int(round(self.duration_s / period_s)) if self.duration_s > 0 else -1
        loop = self.loop
        reason = "duration reached"
        try:
            self._ls_wait_peers()
            if self.stop:
                self.finish("stopped by signal")
                return EXIT_OK
            self._ls_stamp = period_ns
            self._ls_tick()
            wall0 = time.monotonic()
            next_diag = wall0 + self.diag_period
            next_prog = wall0 + (self.progress_period or 1e9)
            while True:
                self._ls_wait_answer(self._ls_stamp)
                while not self._active and not self._lifecycle_exit() and not self.stop:
                    loop.spin_once(int(0.01 * NS))     # inactive: the simulated clock holds
                    loop.housekeeping(force=True)
                    self._serve_safety_services()
                if self._lifecycle_exit():
                    if self._end_reason is None and self.lifecycle_state == rn.UNCONFIGURED:
                        return None
                    reason = self._end_reason or "shut down (lifecycle)"
                    break
                if self.stop or not self.context.ok():
                    reason = "stopped by signal"
                    break
                if self.steps == n_end:
                    break
                now = self._vnow
                self.core.on_command(self._cmd_torque, self.hv, now)
                self._serve_safety_services()
                self._supervise(now)
                if self._trip_ends_run():
                    self.finish(f"safety trip: {self.trip_reason}")
                    return EXIT_TRIP
                self.steps += 1
                self._vnow += period_s
                self._ls_stamp += period_ns
                if self.wait_for_recorder:
                    self._ls_wait_recorder(self._ls_stamp)
                self._ls_tick()
                wall = time.monotonic()
                if wall >= next_diag:
                    next_diag = wall + self.diag_period
                    self._diagnose(self._vnow)
                if wall >= next_prog:
                    next_prog = wall + self.progress_period
                    self._progress(self.run_time_s(), self.steps / max(wall - wall0, 1e-9))
                loop.housekeeping()
        except LockstepTimeout as exc:
            self.get_logger().error(str(exc))
            self._last_error = str(exc)
            self.finish(f"lockstep timeout: {exc}")
            return EXIT_TRIP
        wall = time.monotonic() - wall0
        k = self.steps
        self.get_logger().info(f"lockstep: {k} periods in {wall:.2f} s = "
                               f"{k / wall if wall > 0 else 0:.0f} periods/s")
        self.finish(reason)
        return EXIT_OK

    def _ls_tick(self) -> None:
        """Lockstep: /clock, one emulator tick, the state set of the new period."""
        m = self.m_clock
        m.set_stamp(self._ls_stamp)
        self.pub_clock.publish(m.tobytes())
        self._ls_published = False
        self.emulator.tick(self._vnow)
        # feedback latency and jitter shorter than a period (checked): the frames reach the
        # host within the period they sample, in their order
        lag = self._ls_feedback_lag
        if lag > 0.0:
            self.emulator.flush(self._vnow + lag)
        if not self._ls_published and self._set_last is not None:
            self.incomplete_sets += 1      # a member was lost: the newest values go out,
            self._set_seen.add("MC_CurrentDQ")    # with current_dq (the controller's trigger)
            self._publish_set()

    def _ls_wait_peers(self) -> None:
        """Lockstep: the first state set must find the controller (and the recorder)."""
        deadline = time.monotonic() + max(30.0, self.lockstep_timeout)
        need_subs = 1 + (1 if self.wait_for_recorder else 0)
        while not self.stop:
            ok = (self.sub_tq.get_publisher_count() >= 1
                  and self.sub_hv.get_publisher_count() >= 1
                  and self.count_publishers(C.SPEED_REFERENCE) >= 1
                  and self.pub_js.get_subscription_count() >= need_subs
                  and (self.recorder_ready or not self.wait_for_recorder))
            if ok:
                return
            if time.monotonic() >= deadline:
                raise LockstepTimeout(
                    f"lockstep: controller_node{' or recorder_node' if need_subs > 1 else ''}"
                    f" not seen within {max(30.0, self.lockstep_timeout):.0f} s (publishers: "
                    f"motor_torque {self.sub_tq.get_publisher_count()}, harmonic_voltage "
                    f"{self.sub_hv.get_publisher_count()}, speed_reference "
                    f"{self.count_publishers(C.SPEED_REFERENCE)}; joint_states subscribers "
                    f"{self.pub_js.get_subscription_count()}): same ROS_DOMAIN_ID?")
            self.loop.spin_once(int(0.02 * NS))
            self.loop.housekeeping()

    def _ls_wait_answer(self, stamp: int) -> None:
        """Lockstep: spin until torque and harmonic voltages stamped ``stamp`` are in, and the
        load the torque command assumes has arrived; re-publish the set every 100 ms
        meanwhile (a best-effort state lost on the way is not a dead controller)."""
        def resend() -> None:
            if self._set_last is not None:
                self.republished += 1
                self._publish_set(resend=True)

        self.ls.wait_answer(stamp, lambda: {"motor_torque": self.cmd_stamp,
                                            "harmonic_voltage": self.hv_stamp},
                            resend=resend)
        if self.stop:
            return
        # the load message ahead of the command that announces it (another topic: it may come
        # a little later)
        self.ls.sync_load(stamp, lambda: self.last_load, lambda: self.cmd_load, 1.0)

    def _ls_wait_recorder(self, stamp: int) -> None:
        """Lockstep flow control: stay within recorder_window_periods of the recorder."""
        self.ls.wait_recorder(stamp, lambda: self.recorder_progress,
                              self.recorder_window * int(round(self.emulator.period_s * NS)))

    def finish(self, reason: str) -> None:
        """Disarm, final diagnostics and summary line."""
        now = self._now()
        if self.core.armed:
            self.core.disarm(now, f"end of run: {reason}")
        self._supervise(now)
        diag = self.core.diagnostics(now)
        self._diagnose(now, diag)
        summary = {"node": "bridge_node", "reason": reason, "state": self.core.state.name,
                   "run_time_s": self.run_time_s(), **self._stats(now),
                   "counters": dict(self.core.counters)}
        print("IEDS_SUMMARY " + json.dumps(summary, default=str), flush=True)
        pubs = [p for p in (self.pub_js, self.pub_hc, self.pub_dq, self.pub_abc, self.pub_ab,
                            self.pub_clock, self.diag.pub) if p is not None]
        rn.wait_all_acked(pubs, 1.0)
        if self.lockstep and self.wait_for_recorder:   # the bag must have the whole run
            target = min(self._ls_stamp, self.cmd_stamp)
            if not lockstep.wait_until(lambda: self.recorder_progress >= target, 5.0, self.loop):
                self.get_logger().warning(
                    f"the recorder reached t = {self.recorder_progress / NS:.4f} s of "
                    f"{target / NS:.4f} s before the bridge stopped")

    def shutdown(self) -> None:
        """Stop the emulator, sending, receiving and logging (idempotent)."""
        self._active = False
        self._close()


def main(argv: list[str] | None = None) -> int:
    """Console script ``bridge_node`` (``--ros-args --params-file bridge_node.yaml``)."""
    import gc

    rn.init_ros(argv if argv is not None else sys.argv)
    stop = rn.StopFlag()
    node = None
    code = EXIT_OK
    try:
        node = BridgeNode(stop)
        if node.autostart_enabled:
            node.autostart()
        gc.collect()                 # as rn.run_node_main: start-up objects out of the GC
        gc.freeze()
        code = node.run()
    except (BridgeConfigError, EmulatorError) as exc:
        print(f"bridge_node: invalid parameters: {exc}", file=sys.stderr, flush=True)
        code = EXIT_PARAMS
    except IedsBridgeError as exc:
        params = isinstance(exc, (ProfileError, BusLoadError, DbcError))
        print(f"bridge_node: {'invalid profile' if params else 'error'}: {exc}",
              file=sys.stderr, flush=True)
        code = EXIT_PARAMS if params else EXIT_ERROR
    except KeyboardInterrupt:
        code = EXIT_OK
    finally:
        if node is not None:
            node.shutdown()
            node.loop.destroy()
            node.destroy_node()
        rclpy.try_shutdown()
    return code


if __name__ == "__main__":
    sys.exit(main())

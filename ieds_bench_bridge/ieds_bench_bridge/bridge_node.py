"""rclpy bridge node: the controller's ROS command onto the bench CAN bus, the bench's feedback
frames onto the contract's state topics (docs/interfaces.md, contract v2), so a controller
cannot tell the simulated plant from the bench. This file is the node's ROS face only:

- the safety logic is :class:`~ieds_bench_bridge.can.bridge_core.BridgeCore`;
- the bus is :class:`~ieds_bench_bridge.bench_side.BenchSide`: the compiled CAN path (the
  engine's thread receives, checks, decodes and sends; Python runs once per state set) or the
  Python path for adapters only python-can reaches; the start-up log line says which;
- the settings are :mod:`~ieds_bench_bridge.bridge_config` (one table of parameters), the
  state messages :class:`~ieds_bench_bridge.state_out.StateWriter`, the supervision
  :class:`~ieds_bench_bridge.supervision.Supervisor`, the run loops
  :mod:`~ieds_bench_bridge.bridge_runs`.

Topics: commands in on ``/ieds/command`` (reliable; t_ref, the harmonic voltages, the load the
command assumes) and ``/ieds/bench/load_torque`` (on change, x gear ratio on the bus); NaN/inf
commands are refused whole, out-of-range ones clamped (counted, logged rate-limited, WARN in
``/diagnostics``). States out on ``/ieds/state`` once per state set (the profile's received
messages with the shortest cycle), ``/ieds/motor/current_abc_batch`` and
``/ieds/bench/time_reference`` every ``batch_periods`` sets, ``/clock`` every ``batch_periods``
in lockstep. Stamps: the de-jittered host receive time of the set (real time,
:class:`~ieds_bench_bridge.stamps.StampSmoother`), the period's sim time in lockstep.

Arming (std_srvs/srv/Trigger, answered with the core's reason): ``~/arm``, ``~/disarm``,
``~/estop`` (latched), ``~/reset``, ``~/recover`` (after bus-off); ``auto_arm`` (off | once |
always) for the emulated bench. A managed (lifecycle) node (docs/ros.md, Managed nodes):
configure opens the bus (and builds the emulator), activate starts the frames (zero torque until
armed) and the states, deactivate disarms and stops the states, cleanup closes the bus.

Exit codes: 0 run complete or stopped by a signal, 2 invalid parameters or profile, 3 a safety
trip ended the run (``end_on_trip``) or a lockstep timeout, 1 other errors.
"""
from __future__ import annotations

import json
import math
import os
import sys
import time
from collections.abc import Mapping
from pathlib import Path
from typing import Any

from ieds_bench_bridge import bridge_direct, bridge_runs
from ieds_bench_bridge.bench_side import BenchSide
from ieds_bench_bridge.bridge_config import (
    LIVE,
    PARAMETERS,
    BridgeSettings,
    apply_scenario,
    bridge_profile,
    can_log_file,
    check,
    state_set,
)
from ieds_bench_bridge.bridge_stats import RunCounters, run_stats
from ieds_bench_bridge.can.bridge_core import BridgeCore, BridgeState
from ieds_bench_bridge.can.health import COMPONENTS as HEALTH_COMPONENTS
from ieds_bench_bridge.can.health import BridgeHealth
from ieds_bench_bridge.can.native_host import SetInfo
from ieds_bench_bridge.errors import (
    BridgeConfigError,
    BusLoadError,
    DbcError,
    EmulatorError,
    IedsBridgeError,
    ProfileError,
)
from ieds_bench_bridge.stamps import StampSmoother
from ieds_bench_bridge.state_out import StateWriter
from ieds_bench_bridge.supervision import Supervisor
from ieds_common import cdr, lockstep
from ieds_common import contract as C
from ieds_common import node as rn
from ieds_common.environment import current_fifo_priority

NS = cdr.NS
EXIT_OK, EXIT_ERROR, EXIT_PARAMS, EXIT_TRIP = 0, 1, 2, 3
_T_REF, _LOAD = C.COMMAND_INDEX["t_ref"], C.COMMAND_INDEX["load_assumed"]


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
        self.cfg = self._declare()
        apply_scenario(self.cfg)
        # the fast loop exists from the start: it serves the lifecycle services
        self.loop = rn.FastLoop(self, housekeeping_s=0.01)
        self.bench: BenchSide | None = None
        self.direct: Any = None                  # ROS direct (bridge_direct), when it runs
        self.command_stamps: list[tuple[int, int]] | None = None  # benchmark: (key, stamp)
        self._io_made = False
        self.active = False
        self._started = False
        self._closed = True
        self.end_reason: str | None = None
        self.last_lifecycle = ""

    # ---- lifecycle -----------------------------------------------------------------------------
    def configure_node(self) -> None:
        """Load the profile and the parameters, build the core, create the ROS side (once)
        and open the bus (and build the emulator)."""
        self.profile = bridge_profile(self.cfg)
        for text in check(self.cfg, self.profile):
            self.get_logger().warning(text)
        self.core = BridgeCore(self.profile)
        self.members = state_set(self.cfg, self.profile)
        if not self._io_made:
            self._make_io()
            self._io_made = True
        self._reset_run_state()
        self._open()

    def activate_node(self) -> None:
        """Start the cyclic frames (torque zero until armed) and the state topics."""
        if not self._started:
            self._start()
        self.supervisor.armed_once = False          # auto_arm once: once per activation
        self.active = True
        bridge_direct.enable(self)

    def deactivate_node(self) -> None:
        """Torque to zero (disarm); the cyclic frames go on with zero torque and counting
        counters, commands are ignored and no states are published until activated."""
        self.active = False
        bridge_direct.enable(self)
        if self.core.armed:
            self.core.disarm(self.now(), "deactivated (lifecycle)")
        self.supervise(self.now())

    def cleanup_node(self) -> None:
        """Stop the frames (and the emulator), close the bus and the CAN log."""
        self.active = False
        self._close()

    def shutdown_node(self) -> None:
        """From any state: torque to zero, close the bus, end the run."""
        self.active = False
        if hasattr(self, "core") and self.core.armed:
            self.core.disarm(self.now(), "shut down (lifecycle)")
        self.end_reason = "shut down (lifecycle)"
        self._close()

    def lifecycle_exit(self) -> bool:
        """True when a cleanup or shutdown ended the configured phase (run loops poll it)."""
        return self.lifecycle_state not in (rn.ACTIVE, rn.INACTIVE) or (
            self.end_reason is not None)

    def _reset_run_state(self) -> None:
        s = self.cfg
        self.counters = RunCounters()
        set_cycle_s = min(self.profile.cycle_times_s[n] for n in self.members)
        self._set_cycle_s = set_cycle_s
        self.smoother = StampSmoother(int(round(set_cycle_s * NS))) if s.smooth_stamps else None
        self.supervisor = Supervisor(self.core, self.get_logger(), self.diagnose,
                                     self.profile.watchdog_age_s)
        source = f"{self.profile.interface}:{self.profile.channel}"
        self.writer = StateWriter(self.core, s.batch_periods, source,
                                  batches=s.publish_batches, time_reference=s.publish_time_ref)
        self._mono_to_wall_ns = time.time_ns() - time.monotonic_ns()
        self.refused_logged: dict[str, float] = {}
        self.finished = False
        self.recorder_ready = False
        self.recorder_progress = -1
        self.last_error = ""
        self._last_cmd_rx = 0.0
        # lockstep: simulated steady clock [s], the stamp of the state set being published
        # [ns], the answer that arrived for it
        self.vnow = 1000.0 if s.lockstep else time.monotonic()
        self.ls_stamp = 0
        self._ls_published = False
        self.cmd_stamp = -1
        self.cmd_torque = 0.0
        self.cmd_hv: tuple[float, ...] = (0.0, 0.0, 0.0, 0.0)
        self.cmd_load = 0.0
        self.last_load = math.nan

    # ---- parameters ----------------------------------------------------------------------------
    def _declare(self) -> BridgeSettings:
        values = {}
        for p in PARAMETERS:
            read_only = not p.live
            if p.choices:
                values[p.attr] = rn.declare_choice(self, p.name, p.default, p.choices,
                                                   p.description, read_only=read_only)
            else:
                kw = {k: v for k, v in (("lo", p.lo), ("hi", p.hi)) if v is not None}
                values[p.attr] = rn.declare(self, p.name, p.default, p.description,
                                            read_only=read_only, **kw)
        self.add_on_set_parameters_callback(self._on_set_parameters)
        return BridgeSettings(values)

    def _on_set_parameters(self, params: list[Any]) -> Any:
        for p in params:
            if p.name == "auto_arm":
                try:
                    rn.check_choice("auto_arm", p.value, ("off", "once", "always"))
                except ValueError as exc:
                    return rn.refuse(str(exc))
        rn.assign_live(self.cfg, params, LIVE)
        return rn.accept()

    # ---- io ------------------------------------------------------------------------------------
    def _make_io(self) -> None:
        from rosgraph_msgs.msg import Clock
        from sensor_msgs.msg import JointState, TimeReference
        from std_srvs.srv import Trigger

        s = self.cfg
        sq = rn.qos(s.state_reliability, s.state_depth)
        cp = self.create_publisher
        self.pub_state = cp(JointState, C.STATE, sq)
        self.pub_batch = cp(JointState, C.CURRENT_ABC_BATCH, rn.BATCH_QOS)
        self.pub_tref = cp(TimeReference, C.TIME_REFERENCE, rn.BATCH_QOS)
        self.pub_clock = cp(Clock, C.CLOCK, rn.CLOCK_QOS) if s.lockstep else None
        self.m_clock = cdr.clock_layout().buffer()
        self.diag = rn.Diagnostics(self, "ieds/bridge_node")
        self.health = BridgeHealth()
        self.diag.board.add("dds_loop",
                            hardware_id=f"dds:ROS_DOMAIN_ID={os.environ.get('ROS_DOMAIN_ID', 0)}")
        for name in HEALTH_COMPONENTS:
            self.diag.board.add(name)
        self.ls = lockstep.LockstepServer("bridge_node", s.lockstep_timeout, self.loop,
                                          self.stop, self.get_logger().warning)
        self.r_cmd = rn.JointStateReader(C.COMMAND_NAMES, len(C.COMMAND_NAMES), 0, 0)
        self.r_wrench = rn.WrenchStampedReader()
        from geometry_msgs.msg import WrenchStamped

        self.sub_load = self.loop.subscribe(WrenchStamped, C.LOAD_TORQUE, self._on_load,
                                            rn.COMMAND_QOS)
        # the recorder's progress (its newest stamp): start hand-shake, lockstep flow control
        self.sub_rec = self.loop.subscribe(Clock, C.RECORDER_PROGRESS, self._on_recorder,
                                           rn.PROGRESS_QOS)
        # the compiled path's thread wakes this node's one thread when a state set is queued
        self.guard = self.create_guard_condition(lambda: None)
        self.loop.add_guard(self.guard, self._on_sets_queued)
        self.safety_services = [
            self.create_service(Trigger, name, fn)
            for name, fn in (("~/arm", self._srv_arm), ("~/disarm", self._srv_disarm),
                             ("~/estop", self._srv_estop), ("~/reset", self._srv_reset),
                             ("~/recover", self._srv_recover))]

    def _open(self) -> None:
        """Open the bus and build the host side (and the emulator); no thread runs yet."""
        s, prof = self.cfg, self.profile
        if s.switch_interval > 0:
            sys.setswitchinterval(s.switch_interval)
        hw = f"{prof.interface}:{prof.channel}"
        self.diag.hardware_id = hw
        for name, hw_id in (("can_bus", hw), ("mc_link", f"motor controller@{hw}"),
                            ("dyno_link", f"dynamometer@{hw}"), ("watchdog", hw)):
            self.diag.board.set_hardware_id(name, hw_id)
        clock = (lambda: self.vnow) if s.lockstep else time.monotonic
        # the engine's thread one above the node's (it pre-empts the interpreter: its work per
        # frame is short and on time), the normal scheduler where the node has it
        fifo = current_fifo_priority()
        self.bench = BenchSide(s, prof, self.core, self._on_set, self.members,
                               can_log_file(s, prof), clock,
                               rt_priority=min(fifo + 1, 99) if fifo > 0 else 0)
        self.bench.set_trigger(*rn.guard_trigger(self.guard))
        self._closed = False
        self._started = False
        self._command_input()

    def _command_input(self) -> None:
        """``/ieds/command``: taken by the engine itself (ROS direct, which publishes the
        states too) where it can, else by this node's loop."""
        from sensor_msgs.msg import JointState as Js

        self.direct_refusal = bridge_direct.refusal(self)
        if self.direct_refusal is None:
            self.sub_command = rn.raw_subscription(self, Js, C.COMMAND, rn.PERIOD_COMMAND_QOS)
            self.direct = bridge_direct.attach(self, rn.rcl_functions(), self.sub_command.pointer,
                                               self.pub_state.handle.pointer)
        else:
            self.sub_command = self.loop.subscribe(Js, C.COMMAND, self._on_command,
                                                   rn.PERIOD_COMMAND_QOS)

    def _start(self) -> None:
        """Start receiving and the cyclic frames (and the emulator's own clock)."""
        assert self.bench is not None
        self.bench.start()
        self._started = True
        prof = self.profile
        log = self.bench.log_path
        self.get_logger().info(
            f"bench {prof.name}: {prof.interface}:{prof.channel}, "
            f"{'CAN FD' if prof.fd else 'classic CAN'}, bus load "
            f"{prof.bus_load.load_pct if prof.bus_load else 0:.1f} %, state set "
            f"{', '.join(sorted(self.members))}; frames: {self.bench.describe()}"
            + (", emulator in-process" if self.bench.emulator else "")
            + (" (lockstep: ticked on the controller's answers, simulated clock)"
               if self.cfg.lockstep else "")
            + (f", CAN log {log}" if log else "")
            + ("; ROS direct: the engine takes /ieds/command and publishes /ieds/state"
               if self.direct is not None else f"; states and commands by Python "
               f"({self.direct_refusal})"))
        src = prof.bench_map.source
        self.get_logger().info(f"bench mapping: {Path(src).name if src != 'inline' else src}, "
                               f"{len(prof.bench_map.bindings)} roles")
        for note in prof.notes:                  # what this bench lacks, said once
            self.get_logger().warning(f"bench {prof.name}: {note}")

    def _close(self) -> None:
        """Stop the emulator, sending, receiving and logging, close the bus (idempotent; the
        statistics stay readable)."""
        if self._closed or self.bench is None:
            return
        self._closed = True
        self._started = False
        self.bench.close()                       # ROS direct detached first
        if self.direct is not None:
            self.direct = None
            self.sub_command.destroy_when_not_in_use()
        else:
            self.loop.remove(self.sub_command)
            self.destroy_subscription(self.sub_command)

    # ---- commands in ---------------------------------------------------------------------------
    def _report_refusal(self, result: Any) -> None:
        now = self.now()
        key = result.reason or "; ".join(result.clamped)
        kind = "refused" if not result.accepted else "clamped"
        if now - self.refused_logged.get(kind, 0.0) >= 1.0:   # at most 1/s per kind
            self.refused_logged[kind] = now
            self.get_logger().warning(f"command {kind}: {key}")
            self.diagnose(now)

    def _on_command(self, data: bytes, info: dict | None) -> None:
        t0 = info.get(bridge_direct.RX_NS) if info else None     # handed over by the engine
        t0 = time.monotonic_ns() if t0 is None else t0
        try:
            stamp, pos, _, _ = self.r_cmd.read(data)
            tz = float(pos[_T_REF])
            hv = tuple(float(v) for v in pos[C.COMMAND_HARMONIC])
            load = float(pos[_LOAD])
        except Exception:  # noqa: BLE001 - a malformed message is counted, never fatal
            self.counters.bad_messages += 1
            return
        c = self.counters
        if not self.active:         # inactive (lifecycle): torque stays zero
            c.commands_inactive += 1
            return
        c.commands += 1
        if self.cfg.lockstep:       # applied by the loop at the simulated time
            self.cmd_torque, self.cmd_hv, self.cmd_load, self.cmd_stamp = tz, hv, load, stamp
            return
        t_rx = t0 / NS
        if self._last_cmd_rx:
            c.cmd_gap.add((t_rx - self._last_cmd_rx) * NS)
        self._last_cmd_rx = t_rx
        result = self.core.on_command(tz, hv, t_rx)
        if result.accepted and self.bench is not None and self.bench.command():
            if result.reaches_bus:
                c.latency.add(time.monotonic_ns() - t0)
        if self.command_stamps is not None and result.reaches_bus:
            self.command_stamps.append((int(round(tz * 100)), stamp))
        if not result.accepted or result.clamped:
            self._report_refusal(result)

    def _on_load(self, data: bytes, info: dict | None) -> None:
        load = self.r_wrench.load_torque(data)
        if load is None:
            self.counters.bad_messages += 1
            return
        _, tz = load
        self.counters.loads += 1
        self.last_load = tz
        result = self.core.on_load_torque(tz, self.now())
        if not result.accepted or result.clamped:
            self._report_refusal(result)

    def _on_recorder(self, data: bytes, info: dict | None) -> None:
        if not self.recorder_ready:
            self.recorder_ready = True
            bridge_direct.enable(self)
        self.recorder_progress = max(self.recorder_progress, cdr.read_stamp_ns(data))

    def now(self) -> float:
        """The steady clock of the safety logic [s]: simulated in lockstep."""
        return self.vnow if self.cfg.lockstep else time.monotonic()

    # ---- services ------------------------------------------------------------------------------
    def _answer(self, response: Any, ok: bool, message: str) -> Any:
        response.success = bool(ok)
        response.message = message
        self.get_logger().info(f"service: {message}")
        self.supervise(self.now())
        return response

    def _srv_arm(self, request: Any, response: Any) -> Any:
        if not self.active:
            return self._answer(response, False, f"arming refused: the node is "
                                f"{self.lifecycle_state} (lifecycle), activate it first")
        res = self.core.arm(self.now())
        if res.ok:
            self.supervisor.on_armed(self.now())
        return self._answer(response, res.ok, res.reason or "armed")

    def _srv_disarm(self, request: Any, response: Any) -> Any:
        self.core.disarm(self.now(), "operator (service)")
        return self._answer(response, True, "disarmed")

    def _srv_estop(self, request: Any, response: Any) -> Any:
        self.core.estop(self.now(), "operator (service)")
        return self._answer(response, True, "e-stop latched until reset")

    def _srv_reset(self, request: Any, response: Any) -> Any:
        res = self.core.reset(self.now())
        return self._answer(response, res.ok, res.reason)

    def _srv_recover(self, request: Any, response: Any) -> Any:
        if self.bench is None or self._closed:
            return self._answer(response, False, "bus not started")
        was = self.core.state
        self.bench.recover()
        ok = was is not BridgeState.FAULT or self.core.state is not BridgeState.FAULT
        return self._answer(response, ok, f"recover: {was.name} -> {self.core.state.name}")

    def serve_safety_services(self) -> int:
        """Answer waiting arm/disarm/estop/reset/recover requests now (every supervision
        period: a safety request never waits behind the executor's other work)."""
        return sum(rn.serve_requests(srv) for srv in self.safety_services)

    # ---- states out ----------------------------------------------------------------------------
    def _on_sets_queued(self) -> None:
        if self.bench is not None and not self._closed:
            if self.direct is not None:
                bridge_direct.serve(self)
            else:
                self.bench.take_sets()

    def _on_set(self, info: SetInfo) -> None:
        """A state set (any thread: the compiled path's sets come through this node's loop,
        the Python path's in its receiving thread)."""
        if not self.active:
            return                           # inactive (lifecycle): no states
        if self.cfg.wait_for_recorder and not self.recorder_ready:
            return                           # the bag shall start with the first state
        c = self.counters
        host = info.host_ns + self._mono_to_wall_ns
        if self.cfg.lockstep:                # sim time: the period being published
            stamp = self.ls_stamp
            self._ls_published = True
        else:
            c.hw_delay.add(host - info.hw_s * 1e9)
            stamp = (self.smoother.update(host, info.periods) if self.smoother is not None
                     else host)
        if not info.complete:
            c.incomplete_sets += 1
        try:
            self.pub_state.publish(self.writer.state(stamp))
            for raw in self.writer.batch(stamp, info.members, info.periods):
                self.pub_batch.publish(raw)
            tref = self.writer.time_reference(stamp, info.hw_s, host)
            if tref is not None:
                self.pub_tref.publish(tref)
            c.sets += 1
        except Exception as exc:  # noqa: BLE001 - never into the receiving thread
            c.publish_errors += 1
            self.last_error = f"publish: {exc}"

    # ---- supervision and diagnostics -----------------------------------------------------------
    def supervise(self, now: float) -> None:
        """Staleness, state changes, auto-arm; the frames' content follows the core."""
        s = self.cfg
        bridge_direct.drain(self)
        self.supervisor.supervise(now, "off" if self.finished else s.auto_arm, self.active,
                                  self.now,
                                  self.recorder_ready or not s.wait_for_recorder)
        if self.bench is not None and not self._closed and self.bench.path == "native":
            self.bench.host.sync(self.now())     # type: ignore[union-attr]

    def _stats(self, now: float) -> dict[str, Any]:
        ls = None
        if self.cfg.lockstep:
            ls = dict(lockstep_periods=self.counters.steps,
                      lockstep_republished=self.counters.republished,
                      recorder_waits=self.ls.recorder_waits,
                      lockstep_wait_ms_p50=self.ls.wait_stats.percentile(50) / 1e6,
                      lockstep_wait_ms_p99=self.ls.wait_stats.percentile(99) / 1e6)
        return run_stats(self.counters, profile=self.profile, bench=self.bench,
                         smoother=self.smoother, mode=self.cfg.mode,
                         lifecycle=self.lifecycle_state, auto_arm=self.cfg.auto_arm,
                         lockstep=ls, closed=self._closed)

    def diagnose(self, now: float, diag: Mapping[str, Any] | None = None) -> None:
        """Publish ``/diagnostics``: the core's level and message with the run statistics,
        one status per component."""
        diag = diag or self.core.diagnostics(now)
        values = dict(diag["values"])
        values.update(self._stats(now))
        if self.last_error:
            values["last_error"] = self.last_error
        stamp = self.ls_stamp if self.cfg.lockstep else time.time_ns()
        self.diag.publish(stamp, int(diag["level_code"]), str(diag["message"]), values)
        board = self.diag.board
        bus = values if self.bench is not None and not self._closed else None
        for name, h in self.health.evaluate(diag, bus).items():
            (board.update_quiet if h.quiet else board.update)(name, h.level, h.message,
                                                              **h.values)
        h = self.health.dds_loop(values, self.lifecycle_state)
        board.update("dds_loop", h.level, h.message, **h.values)
        self.diag.spin(stamp, force=True)

    def run_time_s(self) -> float:
        """Run time so far [s]: lockstep: sim time of the published states; plant time of the
        in-process emulator; else wall time since the first arming (0 before it)."""
        if self.cfg.lockstep:
            return self.ls_stamp / NS
        emu = self.bench.emulator if self.bench is not None else None
        if emu is not None:
            return emu.plant_time_s
        first = self.supervisor.first_arm_s
        return 0.0 if first is None else time.monotonic() - first

    # ---- running -------------------------------------------------------------------------------
    def start(self) -> None:
        """Configure and activate now (a node run without a lifecycle manager; tests)."""
        self.autostart()

    def run(self) -> int:
        """Serve the lifecycle services; while configured (inactive or active) run the bench
        until stopped, ``duration_s`` of run time or a lifecycle shutdown; after a cleanup
        wait for the next configure. Returns the exit code."""
        if self.autostart_enabled:
            self.autostart()
        while True:
            if not self.wait_until_active(self.loop, self.stop):
                if hasattr(self, "core"):
                    self.finish(self.end_reason or "stopped by signal")
                return EXIT_OK
            code = (bridge_runs.run_lockstep(self) if self.cfg.lockstep
                    else bridge_runs.run_realtime(self))
            if code is not None:
                return code
            self.get_logger().info("unconfigured: bus closed; waiting for configure")

    def finish(self, reason: str) -> None:
        """Disarm, final diagnostics and the summary line."""
        now = self.now()
        self.finished = True                     # no states, no commands, no auto-arm
        bridge_direct.enable(self)
        if self.core.armed:
            self.core.disarm(now, f"end of run: {reason}")
        self.supervise(now)
        for raw in self.writer.flush():
            self.pub_batch.publish(raw)
        diag = self.core.diagnostics(now)
        self.diagnose(now, diag)
        summary = {"node": "bridge_node", "reason": reason, "state": self.core.state.name,
                   "run_time_s": self.run_time_s(), **self._stats(now),
                   "counters": dict(self.core.counters)}
        print("IEDS_SUMMARY " + json.dumps(summary, default=str), flush=True)
        pubs = [p for p in (self.pub_state, self.pub_batch, self.pub_tref, self.pub_clock,
                            self.diag.pub) if p is not None]
        rn.wait_all_acked(pubs, 1.0)
        if self.cfg.lockstep and self.cfg.wait_for_recorder:   # the bag must have the run
            target = min(self.ls_stamp, self.cmd_stamp)
            if not lockstep.wait_until(lambda: self.recorder_progress >= target, 5.0, self.loop):
                self.get_logger().warning(
                    f"the recorder reached t = {self.recorder_progress / NS:.4f} s of "
                    f"{target / NS:.4f} s before the bridge stopped")

    def shutdown(self) -> None:
        """Stop the emulator, sending, receiving and logging (idempotent)."""
        self.active = False
        self._close()


def _cleanup(node: Any) -> None:
    node.shutdown()
    node.loop.destroy()


def main(argv: list[str] | None = None) -> int:
    """Console script ``bridge_node`` (``--ros-args --params-file bridge_node.yaml``)."""
    return rn.run_node_main(
        "bridge_node", BridgeNode, argv,
        errors=[((BridgeConfigError, EmulatorError), "invalid parameters", EXIT_PARAMS),
                ((ProfileError, BusLoadError, DbcError), "invalid profile", EXIT_PARAMS),
                (IedsBridgeError, "error", EXIT_ERROR)],
        cleanup=_cleanup)


if __name__ == "__main__":
    sys.exit(main())

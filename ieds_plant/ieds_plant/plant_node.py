"""rclpy plant node: :class:`ieds_plant.plant.Plant` behind the ROS interface contract v2.

The node translates messages to and from the plant core; the physics is all in
:mod:`ieds_plant.plant`, the two run loops are :mod:`ieds_plant.lockstep_run` and
:mod:`ieds_plant.realtime_run` (ROS-free; docs/ros.md describes both modes), its settings
:class:`ieds_plant.node_settings.PlantNodeSettings` and its statistics
:class:`ieds_plant.run_stats.RunStats`. Per period it publishes one ``/ieds/state`` and takes
one ``/ieds/command``; every ``batch_periods`` periods the two batches (and ``/clock`` in
lockstep). The dynamometer load comes on ``/ieds/bench/load_torque``.

A managed (lifecycle) node: *configure* validates the plant parameters, builds and warms up
the plant and creates its topics; *activate* starts the run (or resumes it); *deactivate*
pauses it (the plant holds its state and publishes nothing; in real time the held state goes
out again on activation, stamped then, and its answer restarts the clock); *cleanup* before a
run drops the plant, during one ends it; *shutdown* ends it from any state. A failed
transition logs why and leaves the node where it was. ``lifecycle.autostart`` (default true)
configures and activates at start; ``ieds launch`` sets it false and drives the transitions.

Every setting is a declared parameter (``config/plant_node.yaml``); every plant parameter of
:class:`ieds_plant.params.PlantParams` is one too (``motor.rs_ohm``, ``stage1.backlash_um``...),
validated on set by ``PlantParams.with_overrides`` (refused with its message).

Exit codes: 0 run complete or stopped by SIGINT/SIGTERM, 2 invalid parameters, 3 lockstep
controller timeout, 4 startup timeout (controller or recorder never appeared), 1 other errors.
"""
from __future__ import annotations

import dataclasses
import json
import math
import operator
import os
import struct
import sys
import time
from typing import TYPE_CHECKING, Any, cast

from rclpy.parameter import Parameter

from ieds_common import cdr, lockstep
from ieds_common import contract as C
from ieds_common import diagnostics as dg
from ieds_common import node as rn
from ieds_common.errors import LockstepTimeout, NodeConfigError, StartupTimeout
from ieds_plant import supervisor as sv
from ieds_plant.errors import IedsPlantError, ParameterError
from ieds_plant.lockstep_run import run_lockstep
from ieds_plant.node_settings import (
    PlantNodeSettings,
    field_of,
    param_name,
    plant_param_specs,
    ros_to_plant_value,
)
from ieds_plant.params import PlantParams, load_params
from ieds_plant.preload import preload_core, preload_seconds
from ieds_plant.realtime_run import run_realtime
from ieds_plant.run_io import CommandInbox, LoadSchedule, PlantPort
from ieds_plant.run_stats import RunStats, node_level

if TYPE_CHECKING:   # the compiled core is imported on the preload thread (numba: ~0.5 s)
    from rclpy.publisher import Publisher

    from ieds_plant.plant import Plant, PlantOutput

NS = cdr.NS
EXIT_OK, EXIT_ERROR, EXIT_PARAMS, EXIT_LOCKSTEP_TIMEOUT, EXIT_STARTUP = 0, 1, 2, 3, 4
#: Settings the run reads live (a set takes effect at once).
_LIVE = ("fallback", "fallback_ramp_nm_per_s", "resume_ramp_nm_per_s", "command_timeout_ms",
         "lockstep_timeout_s")


def plant_param_descriptors(params: PlantParams) -> dict[str, tuple[Any, Any]]:
    """``{"section.field": (ROS default value, ParameterDescriptor)}`` of every plant
    parameter (:func:`ieds_plant.node_settings.plant_param_specs`)."""
    return {key: (val, rn.descriptor(desc, **kw))
            for key, (val, desc, kw) in plant_param_specs(params).items()}


def declare_settings(node: Any) -> PlantNodeSettings:
    """Declare every :class:`PlantNodeSettings` field as a parameter (descriptor from its
    metadata) and build the settings from the values given.

    Raises:
        NodeConfigError: a value out of its range or settings that contradict each other.
    """
    vals = {}
    for f in dataclasses.fields(PlantNodeSettings):
        md = f.metadata
        desc = md["doc"] + (f" [{md['unit']}]" if md["unit"] else "")
        try:
            vals[f.name] = rn.declare(node, param_name(f.name), f.default, desc, lo=md["lo"],
                                      hi=md["hi"], choices=md["choices"],
                                      read_only=md["read_only"])
        except Exception as exc:  # noqa: BLE001 - type/range errors of a params file
            raise NodeConfigError(f"parameter {param_name(f.name)}: {exc} (expected a "
                                  f"{type(f.default).__name__} like {f.default!r})") from None
    return PlantNodeSettings(**vals)


class PlantNode(rn.ManagedNode):
    """The plant node (module docstring); the run loops see it as a
    :class:`~ieds_plant.run_io.PlantPort`."""

    def __init__(self, stop: rn.StopFlag) -> None:
        super().__init__("plant_node")
        self.stop = stop
        self.settings = declare_settings(self)
        try:
            base = load_params(self.settings.parameter_set, warn=False)
        except ParameterError as exc:
            raise NodeConfigError(str(exc)) from None
        for msg in base.ratio_mismatches():
            self.get_logger().warning(msg)
        self._plant_keys = rn.declare_descriptors(self, plant_param_descriptors(base))
        self._base = base
        self._pending_params: PlantParams | None = None
        self.add_on_set_parameters_callback(self._on_set)
        self.supervisor: sv.TorqueSupervisor | None = None
        self.plant: Plant | None = None
        self.params: PlantParams | None = None
        # the fast loop exists from the start: it serves the lifecycle services. A command
        # (the trigger) is taken alone: the load and the recorder's progress when a wait needs
        # them (their full spins), not two empty takes per period
        self.loop = rn.FastLoop(self, take_all_on_trigger=False, take_one=True)
        self._io: list[Any] = []
        self.active = False
        self._run_started = False
        self.end_reason: str | None = None
        self.stats = RunStats()
        self.cmd = CommandInbox()
        self.loads = LoadSchedule(self.settings.initial_load_nm)
        self.recorder_progress = -1
        self._event_log: dict[str, tuple[float, int]] = {}
        # load the compiled core while the launcher discovers us (configure then finds it
        # loaded: numba, its cache and the scipy BLAS it imports take ~1 s here); main()
        # started it already, before rclpy
        self._preload = preload_core(base)

    # ---- lifecycle -------------------------------------------------------------------------
    def configure_node(self) -> None:
        """Validate the plant parameters, build and warm up the plant, create the I/O."""
        try:
            self.params = self._base.with_overrides(self._plant_overrides({}))
        except ParameterError as exc:
            raise NodeConfigError(str(exc)) from None
        s = self.settings
        waited = time.monotonic()
        self._preload.join()
        waited = time.monotonic() - waited
        self.get_logger().info(f"compiled core loaded in {preload_seconds():.2f} s (configure "
                               f"waited {waited:.2f} s for it)")
        from ieds_plant.plant import Plant

        self.period_s = self.params.solver.loop_period_s
        self.period_ns = int(round(self.period_s * NS))
        self.plant = plant = Plant(self.params)
        self._warm_up(plant)
        self._make_io(plant)
        self.supervisor = sv.TorqueSupervisor(
            self.period_s, s.command_timeout_ms * 1e-3, s.fallback, s.fallback_ramp_nm_per_s,
            s.resume_ramp_nm_per_s)
        self._pending_params = None
        self.stats = RunStats()
        self.cmd = CommandInbox()
        self.loads = LoadSchedule(s.initial_load_nm)

    def activate_node(self) -> None:
        """Start (or resume) the run: the loop publishes states again."""
        self.active = True

    def deactivate_node(self) -> None:
        """Pause the run: the plant holds its state, nothing is published until activated."""
        self.active = False

    def cleanup_node(self) -> None:
        """Back to unconfigured: drop the plant and its I/O. A started run ends here."""
        self.active = False
        if self._run_started:
            self.end_reason = "cleaned up (lifecycle)"
            return                      # the run loop unwinds, then the process ends
        self._destroy_io()
        self.plant = None
        self.supervisor = None

    def shutdown_node(self) -> None:
        """From any state: end the run (if one is going)."""
        self.active = False
        self.end_reason = "shut down (lifecycle)"

    def _destroy_io(self) -> None:
        """Drop the topics (a cleanup). The loop stays: this runs inside its housekeeping."""
        for ent in self._io:
            if hasattr(ent, "get_subscription_count"):
                self.destroy_publisher(ent)
            else:
                self.loop.remove(ent)
                self.destroy_subscription(ent)
        self._io = []

    # ---- parameters ------------------------------------------------------------------------
    def _plant_overrides(self, new: dict[str, Any]) -> dict[str, Any]:
        out = {}
        for key in self._plant_keys:
            val = new[key] if key in new else self.get_parameter(key).value
            out[key] = ros_to_plant_value(key, val, self._base)
        return out

    def _on_set(self, params: list[Parameter]) -> Any:
        new_plant: dict[str, Any] = {}
        changes: dict[str, Any] = {}
        for p in params:
            if p.name in self._plant_keys:
                new_plant[p.name] = p.value
            elif (name := field_of(p.name)) is not None:
                changes[name] = p.value
        try:
            settings = dataclasses.replace(self.settings, **changes)
        except (NodeConfigError, TypeError) as exc:
            return rn.refuse(str(exc))
        if new_plant:
            try:
                cand = self._base.with_overrides(self._plant_overrides(new_plant))
            except ParameterError as exc:
                return rn.refuse(str(exc))
            self._pending_params = cand
        self.settings = settings
        sup = self.supervisor
        if sup is not None and any(k in _LIVE for k in changes):
            # unconfigured: configure reads the settings
            sup.fallback = settings.fallback
            sup.ramp = settings.fallback_ramp_nm_per_s * self.period_s
            sup.resume = settings.resume_ramp_nm_per_s * self.period_s
            sup.timeout_ns = int(settings.command_timeout_ms * 1e6)
            self.ls.timeout_s = settings.lockstep_timeout_s
        return rn.accept()

    def apply_pending_params(self) -> None:
        """Rebuild the plant with accepted new parameters, keeping its continuous state."""
        params, self._pending_params = self._pending_params, None
        if params is None:
            return
        from ieds_plant.plant import Plant

        old = self.plant
        if old is None:                 # the run loops call this: configured
            raise IedsPlantError("plant_node: new plant parameters to apply without a plant")
        s = self.settings
        y = old.state
        steps = old._steps
        plant = Plant(params)
        plant.reset(s.initial_speed_rad_s, s.initial_load_nm, s.road_load)
        plant.set_state(y)
        plant._steps = steps
        self.plant, self.params = plant, params
        self.get_logger().info("plant parameters changed: plant rebuilt at t = "
                               f"{plant.t_s:.4f} s (current-loop states restart)")

    def _warm_up(self, plant: Plant) -> None:
        """Compile the numba core (cached) before the clock starts, then reset."""
        s = self.settings
        t_motor = plant.reset(s.initial_speed_rad_s, s.initial_load_nm, s.road_load)
        plant.step(t_motor, None, s.initial_load_nm)
        plant.reset(s.initial_speed_rad_s, s.initial_load_nm, s.road_load)

    # ---- publishers, subscriptions, layouts -------------------------------------------------
    def _make_io(self, plant: Plant) -> None:
        from geometry_msgs.msg import WrenchStamped
        from rosgraph_msgs.msg import Clock
        from sensor_msgs.msg import JointState

        s = self.settings
        cp = self.create_publisher
        self.pub_state = cp(JointState, C.STATE, rn.qos(s.reliability, s.state_depth))
        self._publish_state = rn.raw_publish(self.pub_state)   # the loops end before cleanup
        self.pub_clock = cp(Clock, C.CLOCK, rn.CLOCK_QOS) if s.lockstep else None
        self.pub_ab = cp(JointState, C.CURRENT_ABC_BATCH, rn.BATCH_QOS) if s.publish_batches \
            else None
        self.pub_tb = cp(JointState, C.TORQUE_BATCH, rn.BATCH_QOS) if s.publish_batches \
            else None
        self.diag = rn.Diagnostics(self, "ieds/plant_node")
        # one status per component beside the node's summary status (docs/ros.md)
        domain = os.environ.get("ROS_DOMAIN_ID", "0")
        self.diag.board.add("dds_loop", hardware_id=f"dds:ROS_DOMAIN_ID={domain}")
        self.diag.board.add("watchdog")           # the command supervisor
        from ieds_plant import core

        self.m_state = cdr.state_buffer()
        # the core's output vector -> the state, packed in three calls: position (the joints,
        # then the electrical channels in contract order), the joints' velocity and effort
        nj = len(C.JOINT_NAMES)
        electrical = [core.O_IDQ, core.O_IDQ + 1, core.O_THE, core.O_IABC, core.O_IABC + 1,
                      core.O_IABC + 2, core.O_HARM, core.O_HARM + 1, core.O_HARM + 2,
                      core.O_HARM + 3, core.O_WE]
        f = self.m_state.layout.fields
        self._state_pack = [
            (struct.Struct(f"<{len(idx)}d"), f[name][0], operator.itemgetter(*idx))
            for name, idx in (("position", [*range(core.O_POS, core.O_POS + nj), *electrical]),
                              ("velocity", list(range(core.O_VEL, core.O_VEL + nj))),
                              ("effort", list(range(core.O_EFF, core.O_EFF + nj))))]
        self.m_clock = cdr.clock_layout().buffer()
        dt_ns = int(round(plant.dt_s * NS))
        n, per = plant.n_sub, s.batch_periods
        self.acc_ab = cdr.BatchAccumulator(C.ABC_BATCH_NAMES, n, per, dt_ns)
        self.acc_tb = cdr.BatchAccumulator(C.TORQUE_BATCH_NAMES, n, per, dt_ns)
        self._clock_count = 0
        self.ls = lockstep.LockstepServer("plant_node", s.lockstep_timeout_s, self.loop,
                                          self.stop, self.get_logger().warning)
        self.r_cmd = rn.JointStateReader(C.COMMAND_NAMES, len(C.COMMAND_NAMES), 0, 0)
        self._cmd_layout = self.r_cmd.layout
        self._cmd_values = struct.Struct(f"<{len(C.COMMAND_NAMES)}d")
        self._cmd_off = self._cmd_layout.fields["position"][0]
        self.r_wrench = rn.WrenchStampedReader()
        self.recorder_progress = -1
        # the command is the controller's last message of an answer: the trigger
        self.sub_cmd = self.loop.subscribe(JointState, C.COMMAND, self._on_command,
                                           rn.PERIOD_COMMAND_QOS, trigger=True)
        self.sub_load = self.loop.subscribe(WrenchStamped, C.LOAD_TORQUE, self._on_load,
                                            rn.COMMAND_QOS)
        self.sub_rec = None
        if s.wait_for_recorder:
            # lockstep: the flow control; real time: start and end only -- on the hot path
            # either way: a raw take costs microseconds, an executor pass in housekeeping
            # (20 times a second in real time) 0.1-0.7 ms
            self.sub_rec = self.loop.subscribe(Clock, C.RECORDER_PROGRESS, self._on_progress,
                                               rn.PROGRESS_QOS, trigger=True)
        self.recorded = [p for p in (self.pub_state, self.pub_clock, self.pub_ab, self.pub_tb)
                         if p is not None]
        self._io = [*self.recorded, self.diag.pub, self.sub_cmd, self.sub_load] + (
            [self.sub_rec] if self.sub_rec is not None else [])

    # handlers: raw CDR bytes in, plain numbers stored
    def _on_command(self, data: bytes, info: dict | None) -> None:
        if self._cmd_layout.matches(data):      # the fixed layout: the values only
            self.cmd.put(cdr.read_stamp_ns(data), self._cmd_values.unpack_from(
                data, self._cmd_off), time.monotonic_ns())
            return
        try:
            stamp, pos, _, _ = self.r_cmd.read(data)
        except Exception:  # noqa: BLE001 - a malformed message is counted, never fatal
            self.cmd.bad += 1
            return
        self.cmd.put(stamp, pos, time.monotonic_ns())

    def _on_load(self, data: bytes, info: dict | None) -> None:
        load = self.r_wrench.load_torque(data)
        if load is None or not math.isfinite(load[1]):
            self.cmd.bad += 1
            return
        stamp, tz = load
        self.loads.add(stamp, tz)

    def _on_progress(self, data: bytes, info: dict | None) -> None:
        self.recorder_progress = max(self.recorder_progress, cdr.read_stamp_ns(data))

    # ---- publishing (the run loops call these) ---------------------------------------------
    def publish_state(self, out: PlantOutput, stamp: int) -> None:
        """``/ieds/state`` stamped ``stamp`` from the period's output (core layout)."""
        m = self.m_state
        m.set_stamp(stamp)
        vec = out.vector.tolist()
        buf = m.buf
        for st, off, pick in self._state_pack:
            st.pack_into(buf, off, *pick(vec))
        self._publish_state(bytes(buf))

    def publish_rest(self, out: PlantOutput, stamp: int) -> None:
        """The period's samples into the batches; a full batch goes out, and in lockstep
        ``/clock`` with it (every ``batch_periods`` periods)."""
        if out.voltage_saturated:
            self.stats.saturated_periods += 1
        sent = False
        if self.pub_ab is not None:
            b = out.batch
            first = stamp - self.period_ns          # samples at the start of each sub-step
            # i_a, i_b, i_c in columns 0-2 (current_abc_batch), Te, omega_m, 2 Ta in 3-5
            for data in self.acc_ab.add(first, b[:, 0], b[:, 1], b[:, 2]):
                self.pub_ab.publish(data)
                sent = True
            for data in self.acc_tb.add(first, b[:, 3], b[:, 4], b[:, 5]):
                # made with pub_ab (publish_batches): no second None check here
                cast("Publisher", self.pub_tb).publish(data)
        else:
            self._clock_count += 1
            sent = self._clock_count % self.settings.batch_periods == 0
        if sent and (pub_clock := self.pub_clock) is not None:
            self._publish_clock(pub_clock, stamp)

    def _publish_clock(self, pub_clock: Publisher, stamp: int) -> None:
        self.m_clock.set_stamp(stamp)
        pub_clock.publish(self.m_clock.tobytes())

    def flush(self, stamp: int) -> None:
        """The end of the run: the short batches left, and ``/clock`` at the last stamp."""
        if self.pub_ab is not None and self.pub_tb is not None:
            for acc, pub in ((self.acc_ab, self.pub_ab), (self.acc_tb, self.pub_tb)):
                data = acc.flush()
                if data is not None:
                    pub.publish(data)
        if self.pub_clock is not None:
            self._publish_clock(self.pub_clock, stamp)

    # ---- diagnostics -----------------------------------------------------------------------
    def _sup(self) -> sv.TorqueSupervisor:
        """The command supervisor (made by configure; the run's reports need it)."""
        sup = self.supervisor
        if sup is None:
            raise IedsPlantError("plant_node: no command supervisor before configure")
        return sup

    def _summary(self, full: bool = True) -> dict[str, Any]:
        l50, l99 = self.ls.wait_stats.percentiles((50, 99)) if full else (0.0, 0.0)
        extra = {"commands_received": self.cmd.count, "bad_messages": self.cmd.bad,
                 "load_torque_nm": self.loads.load, "recorder_waits": self.ls.recorder_waits,
                 "lifecycle": self.lifecycle_state}
        if full:
            extra.update({"lockstep_wait_ms_p50": l50 * 1e-6,
                          "lockstep_wait_ms_p99": l99 * 1e-6})
        return self.stats.summary(self.settings.mode, self.period_s, self._sup(), extra, full)

    def diagnose(self, stamp: int, level: int | None = None, message: str | None = None,
                 extra: dict[str, Any] | None = None, full: bool = True) -> None:
        """The node's status and its two components on ``/diagnostics`` now."""
        st = self._summary(full)
        sup = self._sup()
        if level is None:
            level, message = node_level(sup)
        if extra:
            st.update(extra)
        self.diag.publish(stamp, level, message or "", st)
        self.stats.update_components(self.diag.board, st, sup)
        self.diag.spin(stamp, force=True)

    def event(self, ev: sv.SupervisorEvent, stamp: int, k: int) -> None:
        """Report a supervisor state change in /diagnostics at once (not at the next 1 Hz)."""
        pub_ns = time.monotonic_ns()
        sup = self._sup()
        extra = {"event": ev.kind, "event_steady_ns": ev.now_ns,
                 "last_command_steady_ns": ev.last_rx_ns,
                 "detect_latency_ms": (ev.now_ns - ev.last_rx_ns) / 1e6,
                 "detect_latency_periods": (ev.now_ns - ev.last_rx_ns) / self.period_ns,
                 "published_steady_ns": pub_ns, "fallback": sup.fallback,
                 "applied_torque_nm": sup.applied, "fault_max_step_nm": sup.fault_max_step}
        level = dg.ERROR if ev.kind == "timeout" else dg.WARN if ev.kind == "resumed" else dg.OK
        self.diagnose(stamp, level, ev.message, extra, full=False)
        self.stats.events.append({"k": k, **extra})
        # the log is rate-limited (1/s per kind): a stalled reader of stdout must not stall
        # the loop; /diagnostics has every event
        now = time.monotonic()
        last, skipped = self._event_log.get(ev.kind, (0.0, 0))
        if now - last < 1.0:
            self._event_log[ev.kind] = (last, skipped + 1)
            return
        self._event_log[ev.kind] = (now, 0)
        more = f" ({skipped} more in the last second)" if skipped else ""
        text = f"t = {k * self.period_s:.3f} s: {ev.message}{more}"
        if ev.kind == "timeout":
            self.get_logger().error(text)
        else:
            self.get_logger().info(text)

    def progress(self, t_s: float, rate: float) -> None:
        print(f"IEDS_PROGRESS node=plant_node t={t_s:.3f} duration="
              f"{self.settings.duration_s:.3f} rate={rate:.0f} mode={self.settings.mode}",
              flush=True)

    def log_info(self, text: str) -> None:
        self.get_logger().info(text)

    def finish(self, stamp: int, reason: str) -> None:
        """Final diagnostics and summary; with a recorder, wait until it has everything."""
        st = self._summary()
        st["reason"] = reason
        self.diagnose(stamp, dg.OK, f"run complete: {reason}", {"reason": reason})
        if self.settings.wait_for_recorder:
            # lockstep: the last answer was awaited; real time: only what was answered
            target = stamp if self.settings.lockstep else min(stamp, self.cmd.stamp)
            ok = lockstep.wait_until(lambda: self.recorder_progress >= target, 5.0, self.loop)
            if not ok:
                self.get_logger().warning(
                    f"the recorder reached t = {self.recorder_progress / NS:.4f} s of "
                    f"{target / NS:.4f} s before the plant stopped")
        print("IEDS_SUMMARY " + json.dumps({"node": "plant_node", **dg.json_safe(st)}),
              flush=True)

    # ---- the run ---------------------------------------------------------------------------
    def pause(self) -> int:
        """Inactive (lifecycle): hold the plant, publish nothing, keep serving the services
        (commands that come meanwhile are taken and dropped). Returns the paused time [ns]."""
        t0 = time.monotonic_ns()
        if self.end_reason is not None:
            return 0
        self.stats.pauses += 1
        self.get_logger().info(f"inactive: plant held at t = "
                               f"{self.stats.steps * self.period_s:.3f} s")
        while (not self.active and self.end_reason is None and not self.stop
               and self.context.ok()):
            self.loop.spin_once(int(0.01 * NS))
            self.loop.housekeeping(force=True)
        paused = time.monotonic_ns() - t0
        if self.active:
            self.get_logger().info(f"active again after {paused / NS:.3f} s: plant resumes")
        return paused

    def _peers(self) -> tuple[bool, bool]:
        """(controller ready, recorder ready): each side's endpoints matched with ours."""
        ctrl = (self.sub_cmd.get_publisher_count() >= 1
                and self.pub_state.get_subscription_count() >= 1)
        if not self.settings.wait_for_recorder:
            return ctrl, True
        # the recorder announces itself once it has subscribed to everything it records; it
        # takes the state, what we publish otherwise, and the controller's command
        rec = (self.recorder_progress >= 0 and self.pub_state.get_subscription_count() >= 2
               and all(p.get_subscription_count() >= 1 for p in self.recorded)
               and self.count_subscribers(C.COMMAND) >= 2)
        return ctrl, rec

    def _wait_for_peers(self) -> None:
        s = self.settings
        who = "controller_node" + (" and recorder_node" if s.wait_for_recorder else "")
        self.get_logger().info(f"{s.mode}: waiting for {who}")
        t0 = time.monotonic()
        if not lockstep.wait_until(lambda: all(self._peers()), s.startup_timeout_s, self.loop,
                                   self.stop, poll_s=0.005):
            if self.stop:
                return
            ctrl_ok, _ = self._peers()
            missing = "recorder_node" if ctrl_ok else who
            unread = [p.topic_name for p in self.recorded if p.get_subscription_count() < 1]
            raise StartupTimeout(
                f"{missing} did not appear within startup_timeout_s = {s.startup_timeout_s} "
                f"s (ROS_DOMAIN_ID and ROS_AUTOMATIC_DISCOVERY_RANGE must match; command "
                f"publishers seen: {self.sub_cmd.get_publisher_count()}; state subscribers "
                f"{self.pub_state.get_subscription_count()}; recorder ready "
                f"{self.recorder_progress >= 0}"
                + (f"; published, no subscriber (a recorder records them all): "
                   f"{', '.join(unread)}" if unread else "") + ")")
        end = time.monotonic() + s.discovery_settle_s
        while time.monotonic() < end and not self.stop:
            self.loop.spin_once(int(0.01 * NS))
        self.get_logger().info(f"peers ready after {time.monotonic() - t0:.3f} s")

    def _port(self) -> PlantPort:
        """This node as its run loops see it (:class:`~ieds_plant.run_io.PlantPort`): active,
        so configured -- the plant and the supervisor exist (None only before configure and
        after a cleanup, which during a run leaves them and ends the run)."""
        if self.plant is None or self.supervisor is None:
            raise IedsPlantError("plant_node: the run started without a configured plant")
        return cast(PlantPort, self)

    def run(self) -> int:
        """Serve the lifecycle services until active, then run (lockstep or real time) until
        the duration, a signal, or a lifecycle cleanup/shutdown ends it."""
        if self.autostart_enabled:
            self.autostart()
        if not self.wait_until_active(self.loop, self.stop):
            return EXIT_OK
        self._run_started = True
        self._wait_for_peers()
        if self.stop:
            return EXIT_OK
        port = self._port()
        if not self.settings.lockstep:
            run_realtime(port)
            return EXIT_OK
        try:
            run_lockstep(port)
        except LockstepTimeout:
            rn.wait_all_acked([self.diag.pub], 1.0)
            raise
        return EXIT_OK


def main(argv: list[str] | None = None) -> int:
    """Console script ``plant_node`` (``--ros-args --params-file plant_node.yaml``)."""
    preload_core(load_params("paper", warn=False))   # any set: it loads compiled code
    return rn.run_node_main("plant_node", PlantNode, argv, [
        ((NodeConfigError, ParameterError), "invalid parameters", EXIT_PARAMS),
        (LockstepTimeout, "error", EXIT_LOCKSTEP_TIMEOUT),
        (StartupTimeout, "error", EXIT_STARTUP),
        (IedsPlantError, "error", EXIT_ERROR)])


if __name__ == "__main__":
    sys.exit(main())

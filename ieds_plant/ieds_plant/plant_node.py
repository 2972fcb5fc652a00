"""rclpy plant node: :class:`ieds_plant.plant.Plant` behind the ROS interface contract v1.

The node translates messages to and from the plant core and paces it; the physics is all in
:mod:`ieds_plant.plant`. Run modes (``mode`` parameter, docs/ros.md):

``lockstep``
    Publishes ``/clock`` and the states of period k stamped t_k, then waits until the
    controller's answer stamped t_k has arrived on ``/ieds/command/motor_torque`` and
    ``/ieds/command/harmonic_voltage`` (matched on the stamps), applies it for one loop period
    and publishes period k+1. Deterministic and as fast as the loop allows. The load is the
    latest ``/ieds/bench/load_torque`` stamped <= t_k; since DDS does not order messages across
    topics, a load that disagrees with the one the command assumes (``motor_torque`` force.z)
    is waited for (``load_sync_timeout_s``). A
    controller that does not answer within ``lockstep_timeout_s`` ends the run with exit code 3.
``realtime``
    Paced by the steady clock at 1 / ``solver.loop_period_s``; each period applies the newest
    command (held if none came), stamps are wall time, no ``/clock``. Deadline misses (the
    answer to the previous state had not arrived by the tick, or the tick started more than
    half a period late) and the command age (state publication -> command applied, steady
    clock) are measured and reported in ``/diagnostics``. When commands stop for
    ``command_timeout_periods`` the node reports it at once in ``/diagnostics`` and ramps the
    torque to the fallback; when they come back it ramps to the command (bumpless).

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
import os
import sys
import time
from typing import Any

import numpy as np
from rclpy.parameter import Parameter

from ieds_common import cdr, lockstep, stats
from ieds_common import contract as C
from ieds_common import diagnostics as dg
from ieds_common import node as rn
from ieds_common.errors import LockstepTimeout, NodeConfigError, StartupTimeout
from ieds_plant import supervisor as sv
from ieds_plant.errors import IedsPlantError, ParameterError
from ieds_plant.params import SECTIONS, PlantParams, load_params
from ieds_plant.plant import Plant, PlantOutput

NS = cdr.NS
EXIT_OK, EXIT_ERROR, EXIT_PARAMS, EXIT_LOCKSTEP_TIMEOUT, EXIT_STARTUP = 0, 1, 2, 3, 4
MODES = ("lockstep", "realtime")
#: Plant parameters that fix the loop structure: settable only at start.
READ_ONLY_PLANT = ("solver.dt_s", "solver.loop_period_s")


def plant_param_descriptors(params: PlantParams) -> dict[str, tuple[Any, Any]]:
    """``{"section.field": (ROS default value, ParameterDescriptor)}`` from the field metadata.

    ``None`` (ROS parameters cannot be null) is spelled 0.0 for a base radius ("from the gear
    geometry") and -1.0 for the other optional fields ("the documented rule": the ISO split of
    the transmission error, the helical loaded-TE factor). String fields are string parameters.
    """
    out: dict[str, tuple[Any, Any]] = {}
    for sec in SECTIONS:
        obj = getattr(params, sec)
        for f in dataclasses.fields(obj):
            key = f"{sec}.{f.name}"
            val = getattr(obj, f.name)
            md = f.metadata
            unit = md.get("unit", "")
            desc = f"{md.get('doc', f.name)} [{unit}]"
            if isinstance(f.default, bool):
                out[key] = (bool(val), rn.descriptor(desc))
                continue
            if isinstance(f.default, str):
                out[key] = (str(val), rn.descriptor(desc, read_only=key in READ_ONLY_PLANT))
                continue
            lo, hi = md.get("lo"), md.get("hi")
            integer = isinstance(f.default, int)
            extra = "lower bound excluded" if md.get("lo_open") else ""
            if val is None or f.default is None:
                sentinel = _none_sentinel(f.name)
                val = sentinel if val is None else val
                desc += (" (0 = compute from the gear geometry)" if sentinel == 0.0
                         else " (-1 = the documented rule, see docs/model.md)")
                lo = sentinel
            val = int(val) if integer else float(val)
            out[key] = (val, rn.descriptor(desc, lo=lo, hi=hi, integer=integer,
                                           read_only=key in READ_ONLY_PLANT, additional=extra))
    return out


def ros_to_plant_value(key: str, value: Any, params: PlantParams) -> Any:
    """ROS parameter value -> PlantParams field value (0.0 base radius -> None)."""
    sec, _, name = key.partition(".")
    default = next(f.default for f in dataclasses.fields(getattr(params, sec)) if f.name == name)
    if default is None and value == _none_sentinel(name):
        return None
    return value


def _none_sentinel(field_name: str) -> float:
    """The ROS spelling of ``None`` for an optional plant field (see plant_param_descriptors)."""
    return 0.0 if field_name.startswith("rb_") else -1.0


class PlantNode(rn.ManagedNode):
    """The plant node (module docstring)."""

    def __init__(self, stop: rn.StopFlag) -> None:
        super().__init__("plant_node")
        self.stop = stop
        d = rn.declare
        self.mode = rn.declare_choice(self, "mode", "lockstep", MODES,
                                      "lockstep: advance when the answer arrived; realtime: "
                                      "steady-clock paced", read_only=True)
        self.parameter_set = d(self, "parameter_set", "paper",
                               "plant parameter set: paper | consistent | a YAML path; the "
                               "section.field parameters override it", read_only=True)
        self.initial_speed = d(self, "initial_speed_rad_s", 0.0,
                               "motor speed of the initial steady state [rad/s]",
                               lo=-2000.0, hi=2000.0, read_only=True)
        self.initial_load = d(self, "initial_load_nm", 0.0,
                              "external load of the initial steady state, motor side [N·m]",
                              lo=-1000.0, hi=1000.0, read_only=True)
        self.road_load = d(self, "road_load", True,
                           "apply the road-load model (false: dynamometer bench)", read_only=True)
        self.duration_s = d(self, "duration_s", 0.0,
                            "run length [s] of plant time; 0 = until stopped", lo=0.0, hi=1e6)
        self.timeout_periods = d(self, "command_timeout_periods", 2.0,
                                 "realtime: commands older than this many loop periods are a "
                                 "fault (detected within one more period)", lo=0.5, hi=1000.0)
        self.fallback = rn.declare_choice(self, "fallback", "zero_ramp", sv.FALLBACKS,
                                          "torque while commands are missing")
        self.fallback_ramp = d(self, "fallback_ramp_nm_per_s", 400.0,
                               "zero_ramp fallback: torque slope towards 0 [N·m/s]",
                               lo=1.0, hi=1e6)
        self.resume_ramp = d(self, "resume_ramp_nm_per_s", 400.0,
                             "after a fault: slope from the fallback torque to the command "
                             "[N·m/s] (bumpless return)", lo=1.0, hi=1e6)
        self.grace = d(self, "command_grace_periods", 0.3,
                       "real time: at a tick, wait this many periods at most for the answer "
                       "to the latest state before holding the previous command", lo=0.0,
                       hi=0.9)
        self.lockstep_timeout = d(self, "lockstep_timeout_s", 5.0,
                                  "lockstep: wall time to wait for the answer to a state before "
                                  "giving up (exit 3)", lo=0.01, hi=3600.0)
        self.load_sync_timeout = d(self, "load_sync_timeout_s", 0.5,
                                   "lockstep: wait this long for a load_torque message that "
                                   "agrees with the command's load (motor_torque force.z)",
                                   lo=0.0, hi=60.0)
        self.startup_timeout = d(self, "startup_timeout_s", 30.0,
                                 "wait this long for the controller (and recorder) to appear",
                                 lo=0.1, hi=3600.0)
        self.settle_s = d(self, "discovery_settle_s", 0.3,
                          "extra wait after the peers were discovered (both sides match)",
                          lo=0.0, hi=10.0)
        self.wait_for_recorder = d(self, "wait_for_recorder", False,
                                   "wait for the recorder before the first state; in lockstep "
                                   "also never run more than recorder_window_periods ahead of "
                                   "it (lossless bags)", read_only=True)
        self.recorder_window = d(self, "recorder_window_periods", 8,
                                 "lockstep flow control: periods the plant may run ahead of "
                                 "the recorder; below the publishers' keep-last depth (10), so "
                                 "a sample the recorder has to ask again for is still there",
                                 lo=1, hi=1000)
        self.publish_batches = d(self, "publish_batches", True,
                                 "publish the full-rate current_abc_batch and torque_batch",
                                 read_only=True)
        self.state_reliability = rn.declare_choice(
            self, "state_qos.reliability", "auto", ("auto", "reliable", "best_effort"),
            "QoS reliability of the state topics: auto = reliable in lockstep (every state "
            "must be answered), best_effort in real time (sensor data: a late state is worth "
            "nothing; measured 1.0 % instead of 2.4-2.8 % deadline misses with the recorder "
            "on); lockstep needs reliable", read_only=True)
        if self.state_reliability == "auto":
            self.state_reliability = "reliable" if self.mode == "lockstep" else "best_effort"
        self.state_depth = d(self, "state_qos.depth", 10, "keep-last depth of the state topics",
                             lo=1, hi=10000, read_only=True)
        self.diag_period = d(self, "diagnostics_period_s", 1.0,
                             "period of /diagnostics (steady clock) [s]", lo=0.05, hi=60.0)
        self.progress_period = d(self, "progress_period_s", 0.5,
                                 "period of the IEDS_PROGRESS line on stdout (0 = off) [s]",
                                 lo=0.0, hi=60.0)
        if self.wait_for_recorder and self.recorder_window >= min(self.state_depth,
                                                                  rn.COMMAND_QOS.depth):
            raise NodeConfigError(
                f"recorder_window_periods = {self.recorder_window} must be below the keep-last "
                f"depth of the recorded publishers (state_qos.depth = {self.state_depth}, "
                f"commands {rn.COMMAND_QOS.depth}): a sample the recorder misses must still be "
                f"in the writer's history")
        if self.mode == "lockstep" and self.state_reliability != "reliable":
            raise NodeConfigError("lockstep needs reliable state topics: the state the controller "
                              "answers must arrive (state_qos.reliability: reliable)")
        # plant parameters
        try:
            base = load_params(self.parameter_set, warn=False)
        except ParameterError as exc:
            raise NodeConfigError(str(exc)) from None
        for msg in base.ratio_mismatches():
            self.get_logger().warning(msg)
        self._plant_keys = []
        for key, (val, desc) in plant_param_descriptors(base).items():
            rn.coerce_override(self, key, val)
            try:
                self.declare_parameter(key, val, desc)
            except Exception as exc:  # noqa: BLE001 - type/range errors of a params file
                raise NodeConfigError(f"parameter {key}: {exc} (expected a "
                                  f"{type(val).__name__} like {val!r})") from None
            self._plant_keys.append(key)
        self._base = base
        self._pending_params: PlantParams | None = None
        self.add_on_set_parameters_callback(self._on_set)
        self.supervisor: sv.TorqueSupervisor | None = None
        self.plant: Plant | None = None
        self.params: PlantParams | None = None
        # the fast loop exists from the start: it serves the lifecycle services
        self.loop = rn.FastLoop(self)
        self._io: list[Any] = []
        self._active = False
        self._run_started = False
        self._end_reason: str | None = None
        self.pauses = 0
        self._reset_stats()

    def _reset_stats(self) -> None:
        self.steps = 0
        self.deadline_misses = 0
        self.overruns = 0
        self.late_commands = 0
        self.skipped_periods = 0
        self.command_age = stats.RingStats()
        self.round_trip = stats.RingStats()
        self.work = stats.RingStats()          # realtime: tick -> states published [ns]
        self.tick_late = stats.RingStats()     # realtime: tick lateness [ns]
        self.saturated_periods = 0
        self.events: list[dict[str, Any]] = []
        self._loop_t0: float | None = None
        self._loop_t1: float | None = None
        self._event_log: dict[str, tuple[float, int]] = {}

    # ---- lifecycle -------------------------------------------------------------------------
    def configure_node(self) -> None:
        """Validate the plant parameters, build and warm up the plant, create the I/O."""
        try:
            self.params = self._base.with_overrides(self._plant_overrides({}))
        except ParameterError as exc:
            raise NodeConfigError(str(exc)) from None
        self.period_s = self.params.solver.loop_period_s
        self.period_ns = int(round(self.period_s * NS))
        self.plant = Plant(self.params)
        self._warm_up()
        self._make_io()
        self.supervisor = sv.TorqueSupervisor(
            self.period_s, self.timeout_periods * self.period_s, self.fallback,
            self.fallback_ramp, self.resume_ramp)
        self._pending_params = None
        self._reset_stats()

    def activate_node(self) -> None:
        """Start (or resume) the run: the loop publishes states again."""
        self._active = True

    def deactivate_node(self) -> None:
        """Pause the run: the plant holds its state, nothing is published until activated."""
        self._active = False

    def cleanup_node(self) -> None:
        """Back to unconfigured: drop the plant and its I/O. A started run ends here."""
        self._active = False
        if self._run_started:
            self._end_reason = "cleaned up (lifecycle)"
            return                      # the run loop unwinds, then the process ends
        self._destroy_io()
        self.plant = None
        self.supervisor = None

    def shutdown_node(self) -> None:
        """From any state: end the run (if one is going)."""
        self._active = False
        self._end_reason = "shut down (lifecycle)"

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
        for p in params:
            if p.name in self._plant_keys:
                new_plant[p.name] = p.value
            elif p.name == "fallback":
                try:
                    rn.check_choice("fallback", p.value, sv.FALLBACKS)
                except ValueError as exc:
                    return rn.refuse(str(exc))
        if new_plant:
            try:
                cand = self._base.with_overrides(self._plant_overrides(new_plant))
            except ParameterError as exc:
                return rn.refuse(str(exc))
            self._pending_params = cand
        for p in params:
            if p.name == "duration_s":
                self.duration_s = p.value
            elif p.name == "lockstep_timeout_s":
                self.lockstep_timeout = p.value
            if self.supervisor is None:      # unconfigured: configure reads the parameters
                continue
            if p.name == "fallback":
                self.supervisor.fallback = p.value
            elif p.name == "fallback_ramp_nm_per_s":
                self.supervisor.ramp = p.value * self.period_s
            elif p.name == "resume_ramp_nm_per_s":
                self.supervisor.resume = p.value * self.period_s
            elif p.name == "lockstep_timeout_s":
                self.ls.timeout_s = p.value
            elif p.name == "command_timeout_periods":
                self.supervisor.timeout_ns = int(p.value * self.period_s * NS)
        return rn.accept()

    def _apply_pending_params(self) -> None:
        """Rebuild the plant with accepted new parameters, keeping its continuous state."""
        params, self._pending_params = self._pending_params, None
        if params is None:
            return
        y = self.plant.state
        steps = self.plant._steps
        plant = Plant(params)
        plant.reset(self.initial_speed, self.initial_load, self.road_load)
        plant.set_state(y)
        plant._steps = steps
        self.plant, self.params = plant, params
        self.get_logger().info("plant parameters changed: plant rebuilt at t = "
                               f"{plant.t_s:.4f} s (current-loop states restart)")

    def _warm_up(self) -> None:
        """Compile the numba core (cached) before the clock starts, then reset."""
        t_motor = self.plant.reset(self.initial_speed, self.initial_load, self.road_load)
        self.plant.step(t_motor, None, self.initial_load)
        self.plant.reset(self.initial_speed, self.initial_load, self.road_load)

    # ---- publishers, subscriptions, layouts -------------------------------------------------
    def _make_io(self) -> None:
        from geometry_msgs.msg import Vector3Stamped, WrenchStamped
        from rosgraph_msgs.msg import Clock
        from sensor_msgs.msg import JointState

        sq = rn.qos(self.state_reliability, self.state_depth)
        self.lockstep = self.mode == "lockstep"
        cp = self.create_publisher
        self.pub_js = cp(JointState, C.JOINT_STATES, sq)
        self.pub_hc = cp(JointState, C.HARMONIC_CURRENT, sq)
        self.pub_clock = cp(Clock, C.CLOCK, rn.CLOCK_QOS) if self.lockstep else None
        self.pub_dq = cp(Vector3Stamped, C.CURRENT_DQ, sq)
        self.pub_abc = cp(Vector3Stamped, C.CURRENT_ABC, sq)
        self.pub_ab = cp(JointState, C.CURRENT_ABC_BATCH, sq) if self.publish_batches else None
        self.pub_tb = cp(JointState, C.TORQUE_BATCH, sq) if self.publish_batches else None
        self.diag = rn.Diagnostics(self, "ieds/plant_node")
        # one status per component beside the node's summary status (docs/ros.md)
        domain = os.environ.get("ROS_DOMAIN_ID", "0")
        self.diag.board.add("dds_loop", hardware_id=f"dds:ROS_DOMAIN_ID={domain}")
        self.diag.board.add("watchdog")           # the command supervisor
        self._diag_misses = 0
        n = self.plant.n_sub
        dt_ns = int(round(self.plant.dt_s * NS))
        self.m_js = cdr.joint_state_layout(C.JOINT_NAMES, 7, 7, 7).buffer()
        self.m_hc = cdr.joint_state_layout(C.HARMONIC_NAMES, 4, 1, 0).buffer()
        self.m_clock = cdr.clock_layout().buffer()
        self.m_dq = cdr.vector3_stamped_layout().buffer()
        self.m_abc = cdr.vector3_stamped_layout().buffer()
        fid = cdr.batch_frame_id(dt_ns)
        self.m_ab = cdr.joint_state_layout(C.ABC_BATCH_NAMES, n, n, n, fid).buffer()
        self.m_tb = cdr.joint_state_layout(C.TORQUE_BATCH_NAMES, n, n, n, fid).buffer()
        # inputs
        self.ls = lockstep.LockstepServer("plant_node", self.lockstep_timeout, self.loop,
                                          self.stop, self.get_logger().warning)
        self.r_wrench = rn.WrenchStampedReader()
        self.r_vec = rn.Vector3StampedReader()
        self.r_hv = rn.JointStateReader(C.HARMONIC_NAMES, 4, 0, 0)
        self.cmd_torque = 0.0
        self.cmd_load = 0.0
        self.cmd_stamp = -1
        self.cmd_rx_ns = 0
        self.cmd_count = 0
        self.hv = np.zeros(4)
        self.hv_stamp = -1
        self.sr_stamp = -1
        self.sr_load = 0.0
        self.sr_speed = 0.0
        self.loads: list[tuple[int, float]] = []     # pending (stamp, torque), stamp order
        self.load = self.initial_load
        self.load_stamp = -1
        self.recorder_progress = -1
        self.bad_messages = 0
        # motor_torque is the controller's last message of an answer: the trigger
        self.sub_tq = self.loop.subscribe(WrenchStamped, C.MOTOR_TORQUE, self._on_torque,
                                          rn.COMMAND_QOS, trigger=True)
        self.sub_hv = self.loop.subscribe(JointState, C.HARMONIC_VOLTAGE, self._on_hv,
                                          rn.COMMAND_QOS)
        self.sub_sr = self.loop.subscribe(Vector3Stamped, C.SPEED_REFERENCE, self._on_sr,
                                          rn.COMMAND_QOS)
        self.sub_load = self.loop.subscribe(WrenchStamped, C.LOAD_TORQUE, self._on_load,
                                            rn.COMMAND_QOS)
        self.sub_rec = None
        if self.wait_for_recorder:
            # lockstep: the flow control; real time: start and end only -- on the hot path
            # either way: a raw take costs microseconds, an executor pass in housekeeping
            # (20 times a second in real time) 0.1-0.7 ms
            self.sub_rec = self.loop.subscribe(Clock, C.RECORDER_PROGRESS, self._on_progress,
                                               rn.qos("reliable", 1, "transient_local"))
        self.publishers_all = [p for p in (self.pub_js, self.pub_hc, self.pub_clock,
                                           self.pub_dq, self.pub_abc, self.pub_ab, self.pub_tb)
                               if p is not None]
        self._io = [*self.publishers_all, self.diag.pub, self.sub_tq, self.sub_hv, self.sub_sr,
                    self.sub_load] + ([self.sub_rec] if self.sub_rec is not None else [])

    # handlers: raw CDR bytes in, plain numbers stored
    def _on_torque(self, data: bytes, info: dict | None) -> None:
        try:
            stamp, force, torque = self.r_wrench.read(data)
            tz = float(torque[2])
        except Exception:  # noqa: BLE001 - a malformed message is counted, never fatal
            self.bad_messages += 1
            return
        if not math.isfinite(tz) or stamp < self.cmd_stamp:
            self.bad_messages += 1
            return
        self.cmd_torque = tz
        self.cmd_load = float(force[2])      # the load the command assumes (motor side)
        self.cmd_stamp = stamp
        self.cmd_rx_ns = time.monotonic_ns()
        self.cmd_count += 1

    def _on_hv(self, data: bytes, info: dict | None) -> None:
        try:
            stamp, pos, _, _ = self.r_hv.read(data)
        except Exception:  # noqa: BLE001
            self.bad_messages += 1
            return
        if stamp < self.hv_stamp or not np.all(np.isfinite(pos)):
            self.bad_messages += 1
            return
        self.hv[:] = pos
        self.hv_stamp = stamp

    def _on_sr(self, data: bytes, info: dict | None) -> None:
        try:
            stamp, v = self.r_vec.read(data)
        except Exception:  # noqa: BLE001
            self.bad_messages += 1
            return
        if stamp >= self.sr_stamp:
            self.sr_stamp, self.sr_speed, self.sr_load = stamp, float(v[0]), float(v[1])

    def _on_load(self, data: bytes, info: dict | None) -> None:
        try:
            stamp, _, torque = self.r_wrench.read(data)
            tz = float(torque[2])
        except Exception:  # noqa: BLE001
            self.bad_messages += 1
            return
        if not math.isfinite(tz):
            self.bad_messages += 1
            return
        self.loads.append((stamp, tz))
        self.loads.sort(key=lambda x: x[0])

    def _on_progress(self, data: bytes, info: dict | None) -> None:
        self.recorder_progress = max(self.recorder_progress, cdr.read_stamp_ns(data))

    def _update_load(self, t_ns: int) -> None:
        """Apply the latest pending load whose stamp is <= t_ns."""
        loads = self.loads
        while loads and loads[0][0] <= t_ns:
            self.load_stamp, self.load = loads.pop(0)

    # ---- publishing ------------------------------------------------------------------------
    def _publish(self, out: PlantOutput, stamp: int, with_batch: bool = True) -> None:
        self._publish_inputs(out, stamp)
        self._publish_rest(out, stamp, with_batch)

    def _publish_inputs(self, out: PlantOutput, stamp: int) -> None:
        """The controller's inputs: joint_states, harmonic_current, current_dq (last)."""
        m = self.m_js
        m.set_stamp(stamp)
        m["position"][:] = out.position
        m["velocity"][:] = out.velocity
        m["effort"][:] = out.effort
        self.pub_js.publish(m.tobytes())
        m = self.m_hc
        m.set_stamp(stamp)
        m["position"][:] = out.harmonic_current
        m["velocity"][0] = out.omega_e
        self.pub_hc.publish(m.tobytes())
        m = self.m_dq
        m.set_stamp(stamp)
        v = m["vector"]
        v[0], v[1] = out.i_dq
        v[2] = out.theta_e
        self.pub_dq.publish(m.tobytes())

    def _publish_rest(self, out: PlantOutput, stamp: int, with_batch: bool = True) -> None:
        """/clock, current_abc and the batches (nobody waits for them)."""
        if self.pub_clock is not None:
            self.m_clock.set_stamp(stamp)
            self.pub_clock.publish(self.m_clock.tobytes())
        m = self.m_abc
        m.set_stamp(stamp)
        m["vector"][:] = out.i_abc
        self.pub_abc.publish(m.tobytes())
        if with_batch and self.pub_ab is not None:
            b = out.batch
            first = stamp - self.period_ns          # samples at the start of each sub-step
            # i_a, i_b, i_c in columns 0-2 (current_abc_batch), Te, omega_m, 2 Ta in 3-5
            for m, pub, c in ((self.m_ab, self.pub_ab, 0), (self.m_tb, self.pub_tb, 3)):
                m.set_stamp(first)
                m["position"][:] = b[:, c]
                m["velocity"][:] = b[:, c + 1]
                m["effort"][:] = b[:, c + 2]
                pub.publish(m.tobytes())
        if out.voltage_saturated:
            self.saturated_periods += 1

    def _first_period(self) -> PlantOutput:
        """State 0: one period at the operating point's steady torque from the reset state (as
        the offline runner ``ieds_controller.simulate`` starts), so every published state,
        state 0 included, is a real period output with its batch."""
        t_motor = self.plant.reset(self.initial_speed, self.initial_load, self.road_load)
        self.supervisor.applied = t_motor
        return self.plant.step(t_motor, None, self.initial_load)

    # ---- diagnostics -----------------------------------------------------------------------
    def _stats(self, full: bool = True) -> dict[str, Any]:
        """Counters and (``full``) percentiles; events use ``full=False`` (no sorting)."""
        n = max(self.steps, 1)
        t0, t1 = self._loop_t0, self._loop_t1 or time.monotonic()
        rate = self.steps / (t1 - t0) if t0 is not None and t1 > t0 else 0.0
        st: dict[str, Any] = {
            "steps_per_s": rate, "loop_wall_s": (t1 - t0) if t0 is not None else 0.0,
            "mode": self.mode, "state": self.supervisor.state, "steps": self.steps,
            "sim_time_s": self.steps * self.period_s,
            "loop_rate_hz": 1.0 / self.period_s,
            "deadline_misses": self.deadline_misses,
            "deadline_miss_pct": 100.0 * self.deadline_misses / n,
            "overruns": self.overruns, "late_commands": self.late_commands,
            "skipped_periods": self.skipped_periods,
            "command_timeouts": self.supervisor.faults,
            "commands_received": self.cmd_count,
            "bad_messages": self.bad_messages,
            "applied_torque_nm": self.supervisor.applied,
            "load_torque_nm": self.load,
            "voltage_saturated_periods": self.saturated_periods,
            "recorder_waits": self.ls.recorder_waits,
            "lifecycle": self.lifecycle_state, "pauses": self.pauses,
        }
        if full:
            ms = 1e-6
            a50, a99 = self.command_age.percentiles((50, 99))
            r50, r99 = self.round_trip.percentiles((50, 99))
            l50, l99 = self.ls.wait_stats.percentiles((50, 99))
            w50, w99 = self.work.percentiles((50, 99))
            t50, t99 = self.tick_late.percentiles((50, 99))
            st.update({
                "command_age_ms_p50": a50 * ms, "command_age_ms_p99": a99 * ms,
                "command_age_ms_max": self.command_age.max * ms,
                "round_trip_ms_p50": r50 * ms, "round_trip_ms_p99": r99 * ms,
                "lockstep_wait_ms_p50": l50 * ms, "lockstep_wait_ms_p99": l99 * ms,
                "work_ms_p50": w50 * ms, "work_ms_p99": w99 * ms,
                "work_ms_max": self.work.max * ms,
                "tick_late_ms_p50": t50 * ms, "tick_late_ms_p99": t99 * ms,
            })
        return st

    def _diagnose(self, stamp: int, level: int | None = None, message: str | None = None,
                  extra: dict[str, Any] | None = None, full: bool = True) -> None:
        st = self._stats(full)
        if level is None:
            sstate = self.supervisor.state
            level = (dg.ERROR if sstate == "fault" else dg.WARN if sstate == "resuming"
                     else dg.OK)
            message = {"ok": "running", "fault": "commands timed out: fallback "
                       + self.supervisor.fallback, "resuming": "commands back: ramping"}[sstate]
        if extra:
            st.update(extra)
        self.diag.publish(stamp, level, message or "", st)
        self._diagnose_components(stamp, st)

    def _diagnose_components(self, stamp: int, st: dict[str, Any]) -> None:
        """``dds_loop``: WARN on deadline misses since the last report (real time);
        ``watchdog``: the command supervisor (ERROR while commands are missing)."""
        board = self.diag.board
        new = self.deadline_misses - self._diag_misses
        self._diag_misses = self.deadline_misses
        keys = ("mode", "steps_per_s", "deadline_misses", "deadline_miss_pct",
                "command_age_ms_p99", "tick_late_ms_p99", "work_ms_p99", "skipped_periods",
                "lifecycle", "pauses")
        vals = {k: st[k] for k in keys if k in st}
        if new > 0:
            board.update("dds_loop", dg.WARN, f"{new} deadline misses since the last report "
                         f"({st['deadline_miss_pct']:.2f} % of the run)", **vals)
        else:
            board.update("dds_loop", dg.OK, "on time" if self.mode == "realtime"
                         else "lockstep", **vals)
        sup = self.supervisor
        vals = {"state": sup.state, "command_timeouts": sup.faults,
                "applied_torque_nm": sup.applied, "fallback": sup.fallback}
        if sup.state == "fault":
            board.update("watchdog", dg.ERROR, f"commands timed out: fallback {sup.fallback}",
                         **vals)
        elif sup.state == "resuming":
            board.update("watchdog", dg.WARN, "commands back: ramping to the command", **vals)
        else:
            board.update("watchdog", dg.OK, "commands fresh", **vals)
        self.diag.spin(stamp, force=True)

    def _progress(self, t_s: float, rate: float) -> None:
        print(f"IEDS_PROGRESS node=plant_node t={t_s:.3f} duration={self.duration_s:.3f} "
              f"rate={rate:.0f} mode={self.mode}", flush=True)

    # ---- startup ---------------------------------------------------------------------------
    def _peers_ready(self) -> bool:
        ctrl = (self.sub_tq.get_publisher_count() >= 1 and self.sub_hv.get_publisher_count() >= 1
                and self.sub_sr.get_publisher_count() >= 1
                and self.pub_js.get_subscription_count() >= 1
                and self.pub_hc.get_subscription_count() >= 1)
        if not ctrl or not self.wait_for_recorder:
            return ctrl
        # the recorder announced itself and subscribes to joint_states next to the controller
        # (the other topics it records are covered by discovery_settle_s)
        return self.recorder_progress >= 0 and self.pub_js.get_subscription_count() >= 2

    def _wait_for_peers(self) -> None:
        who = "controller_node" + (" and recorder_node" if self.wait_for_recorder else "")
        self.get_logger().info(f"{self.mode}: waiting for {who}")
        if not lockstep.wait_until(self._peers_ready, self.startup_timeout, self.loop, self.stop):
            if self.stop:
                return
            ctrl_ok = (self.sub_tq.get_publisher_count() >= 1
                       and self.sub_hv.get_publisher_count() >= 1
                       and self.sub_sr.get_publisher_count() >= 1
                       and self.pub_js.get_subscription_count() >= 1)
            missing = "recorder_node" if ctrl_ok else who
            raise StartupTimeout(
                f"{missing} did not appear within startup_timeout_s = {self.startup_timeout} "
                f"s (ROS_DOMAIN_ID and ROS_AUTOMATIC_DISCOVERY_RANGE must match; command "
                f"publishers seen: torque {self.sub_tq.get_publisher_count()}, harmonic "
                f"{self.sub_hv.get_publisher_count()}, speed_reference "
                f"{self.sub_sr.get_publisher_count()}; joint_states subscribers "
                f"{self.pub_js.get_subscription_count()}; recorder ready "
                f"{self.recorder_progress >= 0})")
        end = time.monotonic() + self.settle_s
        while time.monotonic() < end and not self.stop:
            self.loop.spin_once(int(0.01 * NS))

    # ---- the run ---------------------------------------------------------------------------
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
        if self.lockstep:
            self._run_lockstep()
        else:
            self._run_realtime()
        return EXIT_OK

    def _pause(self) -> int:
        """Inactive (lifecycle): hold the plant, publish nothing, keep serving the services
        (commands that come meanwhile are taken and dropped). Returns the paused time [ns]."""
        t0 = time.monotonic_ns()
        if self._end_reason is not None:
            return 0
        self.pauses += 1
        self.get_logger().info(f"inactive: plant held at t = {self.steps * self.period_s:.3f} s")
        while (not self._active and self._end_reason is None and not self.stop
               and self.context.ok()):
            self.loop.spin_once(int(0.01 * NS))
            self.loop.housekeeping(force=True)
        paused = time.monotonic_ns() - t0
        if self._active:
            self.get_logger().info(f"active again after {paused / NS:.3f} s: plant resumes")
        return paused

    def _finish(self, stamp: int, reason: str) -> None:
        """Final diagnostics and summary; with a recorder, wait until it has everything."""
        st = self._stats()
        st["reason"] = reason
        self._diagnose(stamp, dg.OK, f"run complete: {reason}", {"reason": reason})
        if self.wait_for_recorder:
            # lockstep: the last answer was awaited; real time: only what was answered
            target = stamp if self.lockstep else min(stamp, self.cmd_stamp)
            ok = lockstep.wait_until(lambda: self.recorder_progress >= target, 5.0, self.loop)
            if not ok:
                self.get_logger().warning(
                    f"the recorder reached t = {self.recorder_progress / NS:.4f} s of "
                    f"{target / NS:.4f} s before the plant stopped")
        print("IEDS_SUMMARY " + json.dumps({"node": "plant_node", **dg.json_safe(st)}),
              flush=True)

    def _wait_answer(self, t_ns: int) -> None:
        """Lockstep: spin until the torque and harmonic voltages stamped t_ns are in (or time
        out); the torque is sent last, so the loop wakes on it."""
        def slow() -> None:
            self._diagnose(t_ns, dg.WARN, "lockstep: waiting for the controller",
                           {"waiting_for_stamp_s": t_ns / NS})

        self.ls.wait_answer(t_ns, lambda: {"motor_torque": self.cmd_stamp,
                                           "harmonic_voltage": self.hv_stamp},
                            period_ns=self.period_ns, trigger="motor_torque", on_slow=slow)

    def _sync_load(self, t_ns: int) -> None:
        """Lockstep: make sure the load the command assumes (its force.z) has arrived."""
        def load() -> float:
            self._update_load(t_ns)
            return self.load

        self.ls.sync_load(t_ns, load, lambda: self.cmd_load, self.load_sync_timeout)

    def _wait_recorder(self, t_ns: int) -> None:
        """Lockstep flow control: stay within recorder_window_periods of the recorder."""
        self.ls.wait_recorder(t_ns, lambda: self.recorder_progress,
                              self.recorder_window * self.period_ns)

    def _run_lockstep(self) -> None:
        plant, loop = self.plant, self.loop
        period = self.period_ns
        n_end = int(round(self.duration_s / self.period_s)) if self.duration_s > 0 else -1
        k = 0
        base = period                 # stamps are plant time: state 0 is after one period
        t_ns = base
        self._publish(self._first_period(), t_ns)
        wall0 = time.monotonic()
        self._loop_t0 = wall0
        next_diag = wall0 + self.diag_period
        next_prog = wall0 + (self.progress_period or 1e9)
        last_k, last_wall = 0, wall0
        rate = 0.0
        reason = "duration reached"
        try:
            while True:
                self._wait_answer(t_ns)
                if not self._active:
                    self._pause()
                if self._end_reason is not None:
                    reason = self._end_reason
                    break
                if self.stop:
                    reason = "stopped by signal"
                    break
                if k == n_end:
                    break
                self._sync_load(t_ns)
                if self._pending_params is not None:
                    self._apply_pending_params()
                    plant = self.plant
                out = plant.step(self.cmd_torque, self.hv, self.load)
                self.supervisor.applied = self.cmd_torque
                k += 1
                self.steps = k
                t_ns = base + k * period
                if self.wait_for_recorder:
                    self._wait_recorder(t_ns)
                self._publish(out, t_ns)
                now = time.monotonic()
                if now >= next_diag:
                    rate = (k - last_k) / (now - last_wall)
                    last_k, last_wall = k, now
                    next_diag = now + self.diag_period
                    self._diagnose(t_ns, extra={"steps_per_s": rate})
                    loop.housekeeping(force=True)
                if now >= next_prog:
                    next_prog = now + self.progress_period
                    self._progress(t_ns / NS, (k / (now - wall0)) if now > wall0 else 0.0)
                loop.housekeeping()
        except LockstepTimeout:
            self._diagnose(t_ns, dg.ERROR, "lockstep: controller timeout")
            rn.wait_all_acked([self.diag.pub], 1.0)
            raise
        self._loop_t1 = time.monotonic()
        wall = self._loop_t1 - wall0
        self._finish(t_ns, reason if k != n_end else "duration reached")
        self.get_logger().info(f"lockstep: {k} steps in {wall:.2f} s = "
                               f"{k / wall if wall > 0 else 0:.0f} steps/s")

    def _run_realtime(self) -> None:
        plant, loop, sv = self.plant, self.loop, self.supervisor
        period = self.period_ns
        n_end = int(round(self.duration_s / self.period_s)) if self.duration_s > 0 else -1
        base = time.time_ns()                           # wall stamp of state 0
        pub_steady = np.zeros(4096, dtype=np.int64)     # state k published at (steady)
        mask = pub_steady.size - 1
        last_out = self._first_period()
        self._publish(last_out, base)
        pub_steady[0] = time.monotonic_ns()
        # start handshake: the answer to state 0
        if not self._handshake(base, "the first state"):
            return
        sv.start(self.cmd_torque)
        k = 0
        t_next = time.monotonic_ns() + period
        wall0 = time.monotonic()
        self._loop_t0 = wall0
        next_diag = wall0 + self.diag_period
        next_prog = wall0 + (self.progress_period or 1e9)
        last_rx_seen = self.cmd_rx_ns
        reason = "duration reached"
        half = period // 2
        grace_ns = int(self.grace * period)
        hk_due = time.monotonic_ns() + 100_000_000     # services at the latest every 100 ms
        while True:
            if not self._active:
                # lifecycle pause: the plant holds; on activation state k goes out again,
                # stamped now (stamps stay wall time), and its answer restarts the clock
                paused = self._pause()
                if self._end_reason is None and not self.stop:
                    base += paused
                    stamp = base + k * period
                    self._publish(last_out, stamp)
                    pub_steady[k & mask] = time.monotonic_ns()
                    if not self._handshake(stamp, f"state {k} after the pause", last_out):
                        reason = "stopped by signal"
                        break
                    sv.start(self.cmd_torque)
                    t_next = time.monotonic_ns() + period
            if self._end_reason is not None:
                reason = self._end_reason
                break
            # wait for the tick, taking commands as they come
            while True:
                now = time.monotonic_ns()
                if now >= t_next:
                    break
                loop.spin_once(t_next - now)
            if self.stop:
                reason = "stopped by signal"
                break
            if k == n_end:
                break
            late = now - t_next
            miss = False
            if late > half:
                self.overruns += 1
                miss = True
            # the answer to the latest state: wait for it within the grace time
            want = base + k * period
            if self.cmd_stamp != want:
                grace_end = t_next + grace_ns
                while self.cmd_stamp != want:
                    now = time.monotonic_ns()
                    if now >= grace_end:
                        break
                    loop.spin_once(grace_end - now, triggers_only=True)
                now = time.monotonic_ns()
            # which state does the command answer?
            j = (self.cmd_stamp - base) // period
            if j != k:
                self.late_commands += 1
                miss = True
            if 0 <= k - j <= mask:
                self.command_age.add(now - pub_steady[j & mask])
            if self.cmd_rx_ns != last_rx_seen:
                last_rx_seen = self.cmd_rx_ns
                if 0 <= k - j <= mask:
                    self.round_trip.add(self.cmd_rx_ns - pub_steady[j & mask])
            if miss:
                self.deadline_misses += 1
            torque, ev = sv.update(now, self.cmd_torque, self.cmd_rx_ns)
            self._update_load(base + k * period)
            hv = self.hv if sv.harmonics_enabled else None
            if self._pending_params is not None:
                self._apply_pending_params()
                plant = self.plant
            out = last_out = plant.step(torque, hv, self.load)
            k += 1
            self.steps = k
            stamp = base + k * period
            self._publish_inputs(out, stamp)
            done = time.monotonic_ns()
            pub_steady[k & mask] = done
            self.work.add(done - now)
            self.tick_late.add(late)
            # let the controller have the CPU: the rest goes out once the answer is in (or
            # at 60 % of the period)
            rest_at = t_next + (6 * period) // 10
            while self.cmd_stamp != stamp:
                now3 = time.monotonic_ns()
                if now3 >= rest_at:
                    break
                loop.spin_once(rest_at - now3, triggers_only=True)
            self._publish_rest(out, stamp)
            if ev is not None:
                self._event(ev, stamp, k)
            # lifecycle and parameter services (polled at most 20 times a second, ~0.2 ms
            # each here): with a third of the period left before the next tick, and at the
            # latest every 100 ms however late the loop runs (else a request would starve)
            now_hk = time.monotonic_ns()
            if now_hk >= hk_due:
                loop.housekeeping(force=True)
                hk_due = now_hk + 100_000_000
            elif t_next + period - now_hk > period // 3:
                loop.housekeeping()

            t_next += period
            now2 = time.monotonic_ns()
            if now2 - t_next > 10 * period:      # far behind (suspended?): resynchronise
                skipped = (now2 - t_next) // period
                self.skipped_periods += int(skipped)
                t_next += skipped * period
            wall = time.monotonic()
            if wall >= next_diag:
                next_diag = wall + self.diag_period
                self._diagnose(stamp)
                loop.housekeeping(force=True)
            if wall >= next_prog:
                next_prog = wall + self.progress_period
                self._progress(k * self.period_s, k / (wall - wall0) if wall > wall0 else 0.0)
        self._loop_t1 = time.monotonic()
        self._finish(base + k * period, reason)

    def _handshake(self, stamp: int, what: str, out: PlantOutput | None = None) -> bool:
        """Real time: wait for the answer to the state stamped ``stamp`` (False: stopped),
        serving the services meanwhile; ``out``: the state, published again every 100 ms
        (a best-effort state lost on the way is not a dead controller)."""
        deadline = time.monotonic_ns() + int(self.startup_timeout * NS)
        resend = time.monotonic_ns() + 100_000_000
        while self.cmd_stamp != stamp:
            now = time.monotonic_ns()
            if now >= deadline:
                raise StartupTimeout(f"realtime: no answer to {what} within "
                                     f"startup_timeout_s = {self.startup_timeout} s")
            if self.stop or self._end_reason is not None:
                return False
            if now >= resend and out is not None:
                resend = now + 100_000_000
                self._publish(out, stamp)
            self.loop.spin_once(min(deadline, resend) - now)
            self.loop.housekeeping()
        return True

    def _event(self, ev: sv.SupervisorEvent, stamp: int, k: int) -> None:
        """Report a supervisor state change in /diagnostics at once (not at the next 1 Hz)."""
        pub_ns = time.monotonic_ns()
        extra = {"event": ev.kind, "event_steady_ns": ev.now_ns,
                 "last_command_steady_ns": ev.last_rx_ns,
                 "detect_latency_ms": (ev.now_ns - ev.last_rx_ns) / 1e6,
                 "detect_latency_periods": (ev.now_ns - ev.last_rx_ns) / self.period_ns,
                 "published_steady_ns": pub_ns, "fallback": self.supervisor.fallback,
                 "applied_torque_nm": self.supervisor.applied,
                 "fault_max_step_nm": self.supervisor.fault_max_step}
        level = dg.ERROR if ev.kind == "timeout" else dg.WARN if ev.kind == "resumed" else dg.OK
        self._diagnose(stamp, level, ev.message, extra, full=False)
        self.events.append({"k": k, **extra})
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


def main(argv: list[str] | None = None) -> int:
    """Console script ``plant_node`` (``--ros-args --params-file plant_node.yaml``)."""
    return rn.run_node_main("plant_node", PlantNode, argv, [
        ((NodeConfigError, ParameterError), "invalid parameters", EXIT_PARAMS),
        (LockstepTimeout, "error", EXIT_LOCKSTEP_TIMEOUT),
        (StartupTimeout, "error", EXIT_STARTUP),
        (IedsPlantError, "error", EXIT_ERROR)])


if __name__ == "__main__":
    sys.exit(main())

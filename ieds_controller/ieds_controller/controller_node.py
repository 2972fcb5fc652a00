"""rclpy controller node: :class:`ieds_controller.pdhci.PdHciController` over ROS.

Per state (``/ieds/state``, stamped t_k; contract v2, docs/interfaces.md) the node evaluates
the scenario at the scenario time, runs one controller step and answers, both stamped t_k:

1. ``/ieds/bench/load_torque`` (only when the scenario's load changes: the dynamometer command,
   sent ahead of the command that assumes it),
2. ``/ieds/command``: t_ref, t_target, pd_correction, load_assumed (the scenario load the
   command assumes: in lockstep the plant's check that the dynamometer load of this period has
   arrived), the harmonic voltages u_d5..u_q7, omega_ref and load_scenario.

One take and one publish per period. The control law is all in :mod:`ieds_controller.pdhci`;
the node translates and keeps time from the states' stamps (never from ``/clock``, which comes
only every N periods): scenario time is the stamp itself in lockstep (``use_sim_time``: plant
time, 0 at the plant's reset, so the first state is at one period, as in the offline runner),
and ``stamp - first stamp`` in real time (wall time since the first state: a restarted
controller restarts the scenario there). A state that comes again with the stamp just answered
(a server re-sending a state whose answer it has not seen) is answered again with the same
command.
When the state stamps jump by more than ``state_timeout_s`` (periods missing) or go backwards
(plant restarted) the controller is reset bumplessly: the integrators restart so that the first
T_ref equals the motor torque being measured (the state's effort[motor]).

Every setting is a ROS parameter: the controller configuration (``config/controller.yaml``,
:class:`ieds_controller.controller_config.ControllerConfig`, validated on set with its
message) and the node settings (``config/controller_node.yaml``).
"""
from __future__ import annotations

import dataclasses
import json
import struct
import sys
import time
from typing import Any

import numpy as np
from rclpy.node import Node
from rclpy.parameter import Parameter
from rclpy.utilities import ok as rclpy_ok

from ieds_common import cdr, stats
from ieds_common import contract as C
from ieds_common import diagnostics as dg
from ieds_common import node as rn
from ieds_common.errors import NodeConfigError
from ieds_controller.controller_config import (
    ControllerConfig,
    load_controller_config,
)
from ieds_controller.errors import ControllerConfigError, IedsControllerError, ScenarioError
from ieds_controller.pdhci import Measurement, PdHciController
from ieds_controller.scenarios import Scenario, load_scenario
from ieds_plant.errors import ParameterError
from ieds_plant.params import load_params

NS = cdr.NS
EXIT_OK, EXIT_ERROR, EXIT_PARAMS = 0, 1, 2
_SECTIONS = ("pd", "hci", "speed")
_WHEEL, _VEHICLE = C.STATE_INDEX["wheel"], C.STATE_INDEX["vehicle"]
_I_D, _OMEGA_E = C.STATE_INDEX["i_d"], C.STATE_INDEX["omega_e"]
#: The harmonic currents within the electrical channels (after the joints).
_E_HARM = slice(C.STATE_HARMONIC.start - len(C.JOINT_NAMES),
                C.STATE_HARMONIC.stop - len(C.JOINT_NAMES))
#: The order the node packs a command's values in: the contract's (checked at import).
_PACKED = ("t_ref", "t_target", "pd_correction", "load_assumed", "u_d5", "u_q5", "u_d7", "u_q7",
           "omega_ref", "load_scenario")
if _PACKED != C.COMMAND_NAMES:          # the contract changed: update _on_state's pack
    raise ImportError(f"controller_node packs {_PACKED}, the contract has {C.COMMAND_NAMES}")


def config_descriptors(cfg: ControllerConfig) -> dict[str, tuple[Any, Any]]:
    """``{"pd.gain": (value, ParameterDescriptor)}`` from the configuration's field metadata."""
    out: dict[str, tuple[Any, Any]] = {}

    def add(prefix: str, obj: Any) -> None:
        for f in dataclasses.fields(obj):
            if f.name in _SECTIONS and prefix == "":
                add(f"{f.name}.", getattr(obj, f.name))
                continue
            md = f.metadata
            val = getattr(obj, f.name)
            desc = f"{md.get('doc', f.name)} [{md.get('unit', '-')}]"
            if isinstance(f.default, bool):
                out[prefix + f.name] = (bool(val), rn.descriptor(desc))
            elif isinstance(f.default, str):
                out[prefix + f.name] = (val, rn.descriptor(desc, choices=md.get("choices")))
            elif isinstance(f.default, int):
                out[prefix + f.name] = (int(val), rn.descriptor(
                    desc, lo=md.get("lo"), hi=md.get("hi"), integer=True))
            else:
                out[prefix + f.name] = (float(val), rn.descriptor(
                    desc, lo=md.get("lo"), hi=md.get("hi"),
                    additional="lower bound excluded" if md.get("lo_open") else ""))

    add("", cfg)
    return out


class ControllerNode(rn.FastLogging, Node):
    """The controller node (module docstring)."""

    def __init__(self, stop: rn.StopFlag) -> None:
        super().__init__("controller_node")
        self.stop = stop
        d = rn.declare
        self.scenario_name = d(self, "scenario", "",
                               "scenario name or YAML path (speed reference and load "
                               "profiles); empty: constant speed_reference_rad_s and "
                               "load_torque_nm", read_only=True)
        self.plant_set = d(self, "plant_parameter_set", "paper",
                           "plant parameters the gains are synthesised for (paper | "
                           "consistent | YAML path); must match the plant", read_only=True)
        self.const_ref = d(self, "speed_reference_rad_s", 0.0,
                           "speed reference without a scenario [rad/s]", lo=-2000.0, hi=2000.0)
        self.const_load = d(self, "load_torque_nm", 0.0,
                            "load torque without a scenario, motor side [N·m]",
                            lo=-1000.0, hi=1000.0)
        self.state_timeout = d(self, "state_timeout_s", 0.05,
                               "a gap this long in the state stamps (periods missing) -> "
                               "bumpless reset [s]; stamp time, so a paused lockstep run "
                               "stays deterministic", lo=0.001, hi=60.0)
        self.diag_period = d(self, "diagnostics_period_s", 1.0,
                             "period of /diagnostics (steady clock) [s]", lo=0.05, hi=60.0)
        self.start_source = rn.declare_choice(
            self, "start_torque_source", "measured", ("measured", "parameter"),
            "the torque the first command starts from (bumpless): the measured Te of the first "
            "state, or initial_torque_nm (the plant's operating-point torque, which `ieds "
            "launch` computes with the plant core, as the offline runner does)", read_only=True)
        self.initial_torque = d(self, "initial_torque_nm", 0.0,
                                "torque of the initial steady state [N·m] (start_torque_source: "
                                "parameter)", lo=-1000.0, hi=1000.0, read_only=True)
        self.state_reliability = rn.declare_choice(
            self, "state_qos.reliability", "auto", ("auto", "reliable", "best_effort"),
            "QoS reliability of the state subscriptions: auto = reliable on sim time "
            "(lockstep: every state must be answered), best_effort in real time (matches "
            "both kinds of publisher; a late state is worth nothing)", read_only=True)
        self.publish_load = d(self, "publish_load_torque", True,
                              "publish the scenario's load on /ieds/bench/load_torque (the "
                              "dynamometer command) when it changes", read_only=True)
        # controller configuration, every field a parameter
        base = load_controller_config()
        self._cfg_keys = rn.declare_descriptors(self, config_descriptors(base))
        try:
            self.cfg = ControllerConfig.from_flat(self._cfg_values({}))
            self.plant_params = load_params(self.plant_set, warn=False)
            self.scenario: Scenario | None = (load_scenario(self.scenario_name)
                                              if self.scenario_name else None)
            self.ctrl = PdHciController(self.plant_params, config=self.cfg)
        except (ControllerConfigError, ParameterError, ScenarioError) as exc:
            raise NodeConfigError(str(exc)) from None
        self._pending_cfg: ControllerConfig | None = None
        self._warm_up()
        self.add_on_set_parameters_callback(self._on_set)
        self.sim_time = bool(self.get_parameter("use_sim_time").value)
        self._make_io()
        self.t0 = -1
        self.answered = -1
        self.resets = 0
        self.states = 0
        self.commands = 0
        self.compute = stats.RingStats()
        self.sat_torque = 0
        self.last_load: float | None = None
        self.t_ref = 0.0

    def _warm_up(self) -> None:
        """Run the step path on a scratch controller so the first real periods are not slow
        (first-call costs of numpy and the scenario lookups)."""
        c = PdHciController(self.plant_params, config=self.cfg)
        w = 300.0
        meas = Measurement(0.0, w, w / self.plant_params.kinematic_ratio, np.zeros(4), 4 * w,
                           w, 0.0)
        c.reset(meas, torque_nm=0.0)
        for k in range(200):
            t = k * self.cfg.loop_period_s
            if self.scenario is not None:
                self.scenario.speed_ref(t)
                self.scenario.load_torque(t)
            c.step_values(t, w, meas.omega_wheel_rad_s, np.zeros(4), 4 * w, w, 0.0, None)

    def _cfg_values(self, new: dict[str, Any]) -> dict[str, Any]:
        return {k: new[k] if k in new else self.get_parameter(k).value for k in self._cfg_keys}

    def _on_set(self, params: list[Parameter]) -> Any:
        new = {p.name: p.value for p in params if p.name in self._cfg_keys}
        if new:
            try:
                cfg = ControllerConfig.from_flat(self._cfg_values(new))
                PdHciController(self.plant_params, config=cfg)   # gains must synthesise
            except (ControllerConfigError, ValueError) as exc:
                return rn.refuse(str(exc))
            self._pending_cfg = cfg
        rn.assign_live(self, params, {"speed_reference_rad_s": "const_ref",
                                      "load_torque_nm": "const_load",
                                      "state_timeout_s": "state_timeout"})
        return rn.accept()

    # ---- io --------------------------------------------------------------------------------
    def _make_io(self) -> None:
        from geometry_msgs.msg import WrenchStamped
        from sensor_msgs.msg import JointState

        cp = self.create_publisher
        self.pub_load = cp(WrenchStamped, C.LOAD_TORQUE, rn.COMMAND_QOS)
        self.pub_cmd = cp(JointState, C.COMMAND, rn.PERIOD_COMMAND_QOS)
        self._publish_cmd = rn.raw_publish(self.pub_cmd)       # run() ends before destroy
        self.diag = rn.Diagnostics(self, "ieds/controller_node")
        self.m_load = cdr.wrench_stamped_layout().buffer()
        self.m_cmd = cdr.command_layout().buffer()
        self._cmd_values = struct.Struct(f"<{len(C.COMMAND_NAMES)}d")
        self._cmd_off = cdr.command_layout().fields["position"][0]
        self._last_cmd = b""
        self.loop = rn.FastLoop(self, take_one=True)    # one state per period
        n = len(C.STATE_NAMES)
        self.r_state = rn.JointStateReader(C.STATE_NAMES, n, n, n)
        # what the step needs of a state in the fixed layout, unpacked in three calls: the
        # joints' speeds, the electrical channels (i_d .. omega_e) and the motor torque
        f = self.r_state.layout.fields
        nj = len(C.JOINT_NAMES)
        self._vel = struct.Struct(f"<{nj}d")
        self._vel_off = f["velocity"][0]
        self._elec = struct.Struct(f"<{n - nj}d")
        self._elec_off = f["position"][0] + 8 * nj
        self._eff0 = struct.Struct("<d")
        self._eff_off = f["effort"][0]
        self.bad = 0
        rel = self.state_reliability
        if rel == "auto":
            rel = "reliable" if self.sim_time else "best_effort"
        self.sub_state = self.loop.subscribe(JointState, C.STATE, self._on_state,
                                             rn.qos(rel, rn.STATE_QOS.depth), trigger=True)
        # the time source's /clock subscription (use_sim_time) stays off the hot loop: scenario
        # time is the state's stamp and nothing here reads the ROS clock, so housekeeping
        # (at most every 50 ms) keeps it current

    # ---- the step --------------------------------------------------------------------------
    def _on_state(self, data: bytes, info: dict | None) -> None:
        lay = self.r_state.layout
        if lay.matches(data):              # the fixed layout: the values straight from the bytes
            st = cdr.read_stamp_ns(data)
            vel = self._vel.unpack_from(data, self._vel_off)
            el = self._elec.unpack_from(data, self._elec_off)
            te = self._eff0.unpack_from(data, self._eff_off)[0]
            w_m, w_w, w_v = vel[0], vel[_WHEEL], vel[_VEHICLE]
            i_dq, hc, w_e = el[0:2], el[_E_HARM], el[-1]
        else:
            try:
                st, pos, vel_a, eff = self.r_state.read(data)
            except ValueError:
                self.bad += 1
                return
            w_m, w_w, w_v = float(vel_a[0]), float(vel_a[_WHEEL]), float(vel_a[_VEHICLE])
            hc, w_e, te = tuple(pos[C.STATE_HARMONIC].tolist()), float(pos[_OMEGA_E]), \
                float(eff[0])
            i_dq = (float(pos[_I_D]), float(pos[_I_D + 1]))
        if st == self.answered:               # the server sent it again: answer again
            if self._last_cmd:
                self._publish_cmd(self._last_cmd)
            return
        c0 = time.perf_counter_ns()
        restart = False
        if st < self.answered:                # stamps went back: the plant restarted
            restart = True
            self.t0 = -1
        elif self.answered >= 0 and st - self.answered > self.state_timeout * NS:
            restart = True                    # states came back after a gap (in their time)
        if self.t0 < 0:
            self.t0 = 0 if self.sim_time else st
        self.answered = st
        self.states += 1
        t_s = (st - self.t0) / NS
        sc = self.scenario
        if sc is not None:
            ref, load = sc.speed_ref(t_s), sc.load_torque(t_s)
        else:
            ref, load = self.const_ref, self.const_load
        if self._pending_cfg is not None:
            self.cfg, self._pending_cfg = self._pending_cfg, None
            self.ctrl = PdHciController(self.plant_params, config=self.cfg)
            restart = True
        if restart or self.states == 1:
            self._reset(t_s, w_m, w_w, w_v, np.asarray(hc), w_e, ref, load, i_dq, te,
                        restart)
        (t_ref, t_tgt, corr, hv, sat_t, _, _, _, _, _) = self.ctrl.step_values(
            t_s, w_m, w_w, hc, w_e, ref, load, i_dq, w_v)
        if sat_t:
            self.sat_torque += 1
        # the load (on change) ahead of the command that assumes it (load_assumed)
        if self.publish_load and load != self.last_load:
            m = self.m_load
            m.set_stamp(st)
            m["torque"][2] = load
            self.pub_load.publish(m.tobytes())
            self.last_load = load
        m = self.m_cmd
        m.set_stamp(st)
        # the values in COMMAND_NAMES order (_PACKED), one pack
        self._cmd_values.pack_into(m.buf, self._cmd_off, t_ref, t_tgt, corr, load, hv[0], hv[1],
                                   hv[2], hv[3], ref, load)
        self._last_cmd = bytes(m.buf)
        self._publish_cmd(self._last_cmd)
        self.commands += 1
        self.t_ref = t_ref
        self.compute.add(time.perf_counter_ns() - c0)

    def _reset(self, t_s: float, w_m: float, w_w: float, w_v: float, hc: Any, w_e: float,
               ref: float, load: float, i_dq: tuple[float, float], te: float,
               restart: bool) -> None:
        """Bumpless (re)start: the integrators preset so the first T_ref is the measured
        torque (or ``initial_torque_nm`` at the first state with ``start_torque_source:
        parameter``)."""
        meas = Measurement(t_s, w_m, w_w, hc, w_e, ref, load, i_dq, omega_vehicle_rad_s=w_v)
        first = self.states == 1 and not restart and self.start_source == "parameter"
        self.ctrl.reset(meas, torque_nm=self.initial_torque if first else te)
        if self.states > 1:
            self.resets += 1
            self.get_logger().warning(
                f"t = {t_s:.3f} s: states resumed/restarted: controller reset bumplessly "
                f"at T = {te:.2f} N·m")

    # ---- run -------------------------------------------------------------------------------
    def _stats(self) -> dict[str, Any]:
        return {"mode": self.cfg.mode, "scenario": self.scenario_name or "(constant)",
                "states": self.states, "commands": self.commands, "resets": self.resets,
                "bad_messages": self.bad, "torque_saturated_steps": self.sat_torque,
                "torque_ref_nm": self.t_ref,
                "scenario_time_s": (self.answered - self.t0) / NS if self.t0 >= 0 else 0.0,
                "compute_us_p50": self.compute.percentile(50) / 1e3,
                "compute_us_p99": self.compute.percentile(99) / 1e3}

    def run(self) -> int:
        loop = self.loop
        next_diag = time.monotonic() + self.diag_period
        while not self.stop and rclpy_ok(context=self.context):
            loop.spin_once(rn.MAX_WAIT_NS)
            now = time.monotonic()
            if now >= next_diag:
                next_diag = now + self.diag_period
                stamp = self.answered if self.answered >= 0 else 0
                self.diag.publish(stamp, dg.OK, "running", self._stats())
                loop.housekeeping(force=True)
            else:
                loop.housekeeping()
        stamp = self.answered if self.answered >= 0 else 0
        self.diag.publish(stamp, dg.OK, "stopped", self._stats())
        summary = {"node": "controller_node", **dg.json_safe(self._stats())}
        print("IEDS_SUMMARY " + json.dumps(summary), flush=True)
        return EXIT_OK


def main(argv: list[str] | None = None) -> int:
    """Console script ``controller_node`` (``--ros-args --params-file controller.yaml``)."""
    return rn.run_node_main("controller_node", ControllerNode, argv, [
        (NodeConfigError, "invalid parameters", EXIT_PARAMS),
        (IedsControllerError, "error", EXIT_ERROR)])


if __name__ == "__main__":
    sys.exit(main())

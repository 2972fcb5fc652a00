"""ROS direct: the compiled CAN path takes ``/ieds/command`` and publishes ``/ieds/state``
itself, so the interpreter leaves the 1 kHz period (docs/can.md, *ROS direct*). No ROS import:
the node hands in the addresses of its rcl subscription and publisher and of three rcl
functions (:func:`ieds_common.node.rcl_functions`).

What the engine does per period, and what stays with the safety core:

- **a command** is taken in the middleware's callback; one of the fixed layout, finite and
  within the limits goes into the command's frames at once (the live content while armed,
  the watchdog deadline moved on) -- :meth:`BridgeCore.on_command`'s decision for such a
  command. Any other one (a NaN, a clamp to report, another layout, the node inactive) is
  handed to the node whole, which decides as before and pushes the result back;
- **a state set** gives one ``/ieds/state``, built from the decoded values by the plan below
  (the :class:`~ieds_bench_bridge.state_out.StateWriter`'s message, byte for byte), stamped by
  the same de-jittering as :class:`~ieds_bench_bridge.stamps.StampSmoother`;
- the node wakes every ``batch_periods`` sets (the phase-current batch and the time reference,
  built from the queued sets), at once after a frame of a status message (faults, e-stop), and
  when a command was handed over; the core reads the commands taken and the receive times
  before every decision (:attr:`BridgeCore.engine_feed`).
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np

from ieds_bench_bridge.can.bridge_core import ANGLE_ROLES, HARMONIC_VOLTAGE_ROLES, BridgeCore
from ieds_bench_bridge.can.mapping import HARMONIC_CURRENT_ROLES, PHASE_ROLES
from ieds_bench_bridge.can.native_host import NativeHost
from ieds_bench_bridge.stamps import StampSmoother
from ieds_bench_bridge.state_out import NEWEST_ROLES as _NEWEST
from ieds_common import cdr
from ieds_common import contract as C

NS = cdr.NS
SRC_NAN, SRC_VALUE, SRC_ANGLE, SRC_SCALED = 0, 1, 2, 3
COND_NONE, COND_RX, COND_NAN = 0, 1, 2
_NAN_SRC = (SRC_NAN, -1, 1.0)


@dataclass(frozen=True)
class RclFunctions:
    """Addresses of ``rcl_take_serialized_message``, ``rcl_publish_serialized_message`` and
    ``rcl_subscription_set_on_new_message_callback`` in this process's librcl."""

    take: int
    publish: int
    set_callback: int


def _value_source(host: NativeHost, core: BridgeCore, role: str,
                  factor: float | None = None) -> tuple[int, int, float]:
    msg, sig = core.locations((role,))[0]
    if msg is None or sig is None:
        return _NAN_SRC
    idx = host.value_index(msg, sig)
    if factor is None:
        return (SRC_VALUE, idx, 1.0)
    return (SRC_SCALED, idx, float(factor))


def state_plan(host: NativeHost, core: BridgeCore, smoother: StampSmoother | None, *,
               mono_to_wall_ns: int) -> dict[str, Any]:
    """The engine's plan of ``/ieds/state``: where each double of the message comes from
    (:meth:`StateWriter.state <ieds_bench_bridge.state_out.StateWriter.state>` and
    :meth:`BridgeCore.joint_states`, rule for rule), and its stamps: ``smoother``'s rule
    (its period, share and resync; None: the raw receive time)."""
    lay = cdr.state_layout()
    tmpl = cdr.state_buffer().tobytes()
    b = core.map.bindings
    angles: list[tuple[int, int, int]] = []
    angle_src: dict[str, tuple[int, int, float]] = {}
    for a, v in ANGLE_ROLES:
        if a in b and v in b:
            angle_src[a] = (SRC_ANGLE, len(angles), 1.0)
            angles.append((host.index[b[a].message], host.value_index(b[a].message, b[a].signal),
                           host.value_index(b[v].message, b[v].signal)))
    src = {r: _value_source(host, core, r) for r in (
        "motor_speed", "torque_estimate", "wheel_speed", "shaft_torque", "road_load",
        "vehicle_speed", "i_d", "i_q", "theta_e", *HARMONIC_CURRENT_ROLES, *_NEWEST,
        *PHASE_ROLES)}
    slots: list[tuple[Any, ...]] = []

    def put(field: str, index: int, a: tuple[int, int, float], cond: int = COND_NONE,
            cond_msg: int = -1, cond_src: tuple[int, int, float] = _NAN_SRC,
            b_src: tuple[int, int, float] = _NAN_SRC) -> None:
        off = lay.fields[field][0] + 8 * index
        slots.append((off, cond, cond_msg, cond_src, a, b_src))

    nan = _NAN_SRC
    m_pos, w_pos = angle_src.get("motor_angle", nan), angle_src.get("wheel_angle", nan)
    joints = cdr.STATE_JOINTS
    pos_idx = list(range(len(C.STATE_NAMES)))
    j = pos_idx[joints]
    # the seven joints: motor, four gear stages (no sensors: NaN), wheel, vehicle
    for field, motor, wheel in (("position", m_pos, w_pos),
                                ("velocity", src["motor_speed"], src["wheel_speed"]),
                                ("effort", src["torque_estimate"], src["shaft_torque"])):
        put(field, j[0], motor)
        for k in range(1, 5):
            put(field, j[k], nan)
        put(field, j[5], wheel)
    # the vehicle: its own speed (and angle) once the message carrying it came, else the wheel's
    veh_msg = b["vehicle_speed"].message if "vehicle_speed" in b else None
    for field, own, wheel in (("position", angle_src.get("vehicle_angle", nan), w_pos),
                              ("velocity", src["vehicle_speed"], src["wheel_speed"])):
        if veh_msg is None:
            put(field, j[6], wheel)
        else:
            put(field, j[6], own, COND_RX, host.index[veh_msg], nan, wheel)
    put("effort", j[6], src["road_load"])
    for k, role in zip(pos_idx[cdr.STATE_I_DQ], ("i_d", "i_q"), strict=True):
        put("position", k, src[role])
    put("position", C.STATE_INDEX["theta_e"], src["theta_e"])
    # i_abc: the batch's newest sample, unless the bench has none (then the single sample)
    newest_a = src[_NEWEST[0]]
    for k, batch_role, single_role in zip(pos_idx[cdr.STATE_I_ABC], _NEWEST, PHASE_ROLES,
                                          strict=True):
        put("position", k, src[batch_role], COND_NAN, -1, newest_a, src[single_role])
    for k, role in zip(pos_idx[cdr.STATE_HARMONIC], HARMONIC_CURRENT_ROLES, strict=True):
        put("position", k, src[role])
    put("position", C.STATE_INDEX["omega_e"],
        _value_source(host, core, "motor_speed", float(core.config.pole_pairs)))
    return {"template": tmpl, "stamp_offset": cdr.STAMP_OFFSET, "slots": slots,
            "angles": angles, "mono_to_wall_ns": int(mono_to_wall_ns),
            **({"smooth": False} if smoother is None else {
                "smooth": True, "period_ns": smoother.period_ns, "alpha": smoother.alpha,
                "resync_ns": smoother.resync_ns})}


def command_plan(host: NativeHost, core: BridgeCore) -> dict[str, Any]:
    """The engine's plan of ``/ieds/command`` (ROS contract v2, fixed layout) and of the
    frames a command changes."""
    lay = cdr.command_layout()
    cfg = core.config
    hidx = C.COMMAND_HARMONIC
    harmonic = list(range(len(C.COMMAND_NAMES)))[hidx]
    events, signals = [], []
    for name in core.event_messages:
        sigs = []
        by_sig = {x.signal: x.role for x in core.map.roles_in(name)}
        for pos, sig in enumerate(core.tx_signals(name)):
            role = by_sig.get(sig)
            if role == "torque_command":
                sigs.append((pos, 0))
            elif role in HARMONIC_VOLTAGE_ROLES:
                sigs.append((pos, 1 + HARMONIC_VOLTAGE_ROLES.index(role)))
        events.append(host.index[name])
        signals.append(sigs)
    return {"template": lay.template, "spans": [(a, e) for a, e, _ in lay._spans],
            "stamp_offset": cdr.STAMP_OFFSET, "pos_offset": lay.fields["position"][0],
            "n_pos": lay.fields["position"][1], "i_torque": C.COMMAND_INDEX["t_ref"],
            "i_harmonic": harmonic, "has_harmonic": core.has_harmonic,
            "torque_limit": cfg.torque_limit_nm, "harmonic_limit": cfg.harmonic_limit_v,
            "watchdog_ns": int(round(cfg.watchdog_age_s * NS)), "event_msgs": events,
            "signals": signals}


@dataclass(frozen=True)
class DirectSet:
    """A state set the engine published: its :class:`SetInfo`-like facts and values.

    Attributes:
        complete, host_ns, hw_s, periods, members: as :class:`SetInfo`.
        stamp_ns: the stamp ``/ieds/state`` went out with (0: none went out).
        values: the values :meth:`DirectPath.use_values` picked, at this set.
    """

    complete: bool
    host_ns: int
    hw_s: float
    periods: int
    members: frozenset[str]
    stamp_ns: int
    values: np.ndarray


class DirectPath:
    """The engine's ROS direct mode on a :class:`NativeHost` (module docstring).

    Args:
        host: the compiled path's host side (its own thread; driven: tests, without ROS).
        rcl: the rcl functions' addresses.
        subscription: address of the ``rcl_subscription_t`` of ``/ieds/command`` (created so
            that no executor takes from it).
        publisher: address of the ``rcl_publisher_t`` of ``/ieds/state``.
        state: :func:`state_plan`.
        wake_every: sets per wake-up of the node (its batch period).
        record_stamps: keep (round(100 torque), stamp) of every command on the bus.
    """

    def __init__(self, host: NativeHost, rcl: RclFunctions, *, subscription: int,
                 publisher: int, state: dict[str, Any], wake_every: int,
                 record_stamps: bool = False) -> None:
        self.host = host
        self.core = host.core
        ep = host.ep
        ep.ros_set_api(rcl.take, rcl.publish, rcl.set_callback)
        ep.ros_set_state(state, int(publisher))
        wake = sorted({host.index[n] for n in self.core.status_messages if n in host.index})
        ep.set_wake(wake, int(wake_every))
        self.recording = False
        self.record_stamps(record_stamps)
        self._rx_names = [(n, host.index[n]) for n in self.core.config.staleness_s
                          if n in host.index]
        #: the values each set brings back (engine indices, -1: NaN): :meth:`use_values`
        self.pick: list[int] = []
        self.commands_taken = 0
        self.gaps_ns: list[int] = []
        self.latency_ns: list[int] = []
        self.stamps: list[tuple[int, int]] = []
        self.core.engine_feed = self.feed
        ep.ros_set_command(command_plan(host, self.core), int(subscription))
        host.direct = self

    def use_values(self, pick: list[int]) -> None:
        """The values of each published set :meth:`take` returns (:attr:`DirectSet.values`),
        e.g. the batch samples (:meth:`StateWriter.read_values`)."""
        self.pick = list(pick)

    def record_stamps(self, on: bool) -> None:
        """Keep (round(100 torque), stamp) of every command that goes out armed (the
        latency benchmark), from now on."""
        self.recording = bool(on)
        self.host.ep.set_record_stamps(self.recording)

    def enable(self, states: bool, commands: bool) -> None:
        """States out and commands taken (both off: the node is inactive or waits)."""
        self.host.ep.ros_enable(bool(states), bool(commands))

    def feed(self) -> None:
        """The core's :attr:`~BridgeCore.engine_feed`: the commands taken and the receive
        times since the last read, at every decision (a decision on older receive times
        could call a message stale that the next read finds fresh)."""
        ep = self.host.ep
        rep = ep.take_commands()
        rx = ep.rx_times()
        last = rep["last"]
        report = None
        if last is not None:
            values, rx_ns, _stamp, epoch, live = last
            report = (values, rx_ns / NS, int(epoch), bool(live))
        self.core.on_engine_report(int(rep["taken"]), int(rep["disarmed"]), report,
                                   {n: rx[i] / NS for n, i in self._rx_names if rx[i] >= 0})
        self.commands_taken += int(rep["taken"])
        self.gaps_ns.extend(rep["gaps_ns"])
        self.latency_ns.extend(rep["latency_ns"])
        self.stamps.extend(rep["stamps"])

    def take(self) -> tuple[list[tuple[int, bytes]], list[DirectSet]]:
        """The commands handed over (their receipt [ns, steady clock], the message) and the
        sets published since the last call; the core has taken the newest set's frames (and
        every status frame)."""
        host = self.host
        fwd = list(host.ep.take_forwarded())
        sets, picked, merged, watched = host.ep.take_sets_compact(self.pick,
                                                                  host.status_indices)
        host.feed_records(watched, merged)
        out = [DirectSet(complete, mono_ns, wall_s, periods, host.members_of(mask), stamp,
                         picked[k])
               for k, (complete, mono_ns, wall_s, periods, mask, stamp) in enumerate(sets)]
        return fwd, out

    def apply(self, values: tuple[float, ...], rx_ns: int) -> int:
        """The node decided a handed-over command (:meth:`BridgeCore.on_command`): the core's
        stored command (torque, d5, q5, d7, q7), received at ``rx_ns``, goes into the frames
        unless the engine took a newer one since (returns the frames sent)."""
        return int(self.host.ep.apply_command(list(values), int(rx_ns), 0, True))

    def detach(self) -> None:
        """No more callbacks into the engine; the core decides alone again."""
        self.host.ep.ros_detach()
        self.core.engine_feed = None
        self.host.direct = None

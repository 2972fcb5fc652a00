"""Safety state machine of the CAN bench bridge: pure logic, no bus, no ROS.

The ROS bridge node wraps a :class:`BridgeCore`; :mod:`ieds_bench_bridge.can.bus` feeds it
received frames and sends what it returns. Every method takes ``now_s`` from a steady clock
(``time.monotonic()``), never sim time.

States::

    DISARMED --arm()--> ARMED --disarm() / watchdog / feedback lost / MC fault--> DISARMED
    any --estop()--> ESTOP (latched) --reset()--> DISARMED
    any --on_bus_error(BUS_OFF)--> FAULT --on_bus_recovered()--> DISARMED (re-arm required)

Guarantees (tested in test_bridge_core.py):

- No torque leaves unless ARMED: torque frames carry 0 N·m and ``enable=0`` otherwise, and a
  command that arrived while not armed is never sent (after ``arm()`` the torque stays 0 until
  a command arrives while armed).
- Watchdog: once the last command (or the arming, if no command came since) is
  ``watchdog_age_s`` old, every frame carries 0 N·m, the bridge disarms and reports ERROR.
- ``arm()`` is refused (with the reason) while required feedback is stale, in ESTOP or FAULT,
  while the motor controller or dynamometer reports a fault, or while the commanded torque is
  outside the arming window.
- NaN/inf commands are refused and counted; out-of-range commands are clamped and counted.
- Staleness of each received frame id is reported once per transition.
"""
from __future__ import annotations

import enum
import math
import operator
import threading
from collections.abc import Callable, Iterable, Mapping, Sequence
from dataclasses import dataclass, field
from types import MappingProxyType
from typing import Any

from ieds_bench_bridge.can.codec import DecodedFrame
from ieds_bench_bridge.can.mapping import (
    DYN_FAULTS,
    HARMONIC_VOLTAGE_ROLES,
    MC_FAULTS,
    BenchMap,
    Binding,
    latest_value,
)
from ieds_bench_bridge.can.profile import ArmingRules, BenchProfile, default_bench_map
from ieds_bench_bridge.can.schedule import TxSchedule
from ieds_bench_bridge.errors import IedsBridgeError

TWO_PI = 2.0 * math.pi

#: Joint names of ``/ieds/drivetrain/joint_states`` (docs/interfaces.md), in order.
JOINT_NAMES = (
    "motor", "stage1_pinion", "stage1_gear", "stage2_pinion", "stage2_gear", "wheel", "vehicle",
)
HARMONIC_NAMES = ("d5", "q5", "d7", "q7")

#: The command roles that carry the controller's command (their frames go out on arrival).
COMMAND_ROLES = ("torque_command", *HARMONIC_VOLTAGE_ROLES)
#: The angles the core unwraps, each with the speed that picks its revolution.
ANGLE_ROLES = (("motor_angle", "motor_speed"), ("wheel_angle", "wheel_speed"),
               ("vehicle_angle", "vehicle_speed"))
#: The dynamometer's command roles (their frames go out when their content changes).
DYN_COMMAND_ROLES = ("dyn_load_torque", "dyn_speed_setpoint", "dyn_mode", "dyn_enable")
NAN = math.nan
_HARMONIC_INDEX = {r: k for k, r in enumerate(HARMONIC_VOLTAGE_ROLES)}


class BridgeState(enum.Enum):
    """Safety state (value = ``host_state`` in HOST_Heartbeat)."""

    DISARMED = 0
    ARMED = 1
    ESTOP = 2
    FAULT = 3


class Level(enum.IntEnum):
    """Diagnostic level; values equal diagnostic_msgs/DiagnosticStatus OK, WARN, ERROR."""

    OK = 0
    WARN = 1
    ERROR = 2


class BusErrorKind(enum.Enum):
    """Bus problems the glue reports; only BUS_OFF is a FAULT."""

    BUS_OFF = "bus_off"
    ERROR_PASSIVE = "error_passive"
    ERROR_WARNING = "error_warning"
    TX_FAILED = "tx_failed"
    RX_ERROR = "rx_error"


@dataclass(frozen=True)
class ArmResult:
    """Answer of :meth:`BridgeCore.arm` / :meth:`BridgeCore.reset` (truthy when done)."""

    ok: bool
    reason: str

    def __bool__(self) -> bool:
        return self.ok


@dataclass(frozen=True)
class CommandResult:
    """Answer of :meth:`BridgeCore.on_command`.

    Attributes:
        accepted: the command was stored (possibly clamped).
        clamped: ``"name: requested -> applied"`` for each clamped value.
        reason: why it was refused (empty if accepted).
        reaches_bus: the bridge is armed, so the command goes into the next frames.
    """

    accepted: bool
    clamped: tuple[str, ...] = ()
    reason: str = ""
    reaches_bus: bool = False


class Locations(tuple[tuple[str | None, str | None], ...]):
    """``(message, signal)`` per role (:meth:`BridgeCore.locations`), with the runs of one
    message that :meth:`BridgeCore.gather` reads at once (a step per message, not per
    signal: the state topic reads some 50 values per period)."""

    runs: tuple[tuple[str | None, Callable[[Mapping[str, float]], tuple[float, ...]],
                      tuple[str | None, ...]], ...]

    def __new__(cls, locs: Iterable[tuple[str | None, str | None]]) -> Locations:
        self = super().__new__(cls, locs)
        runs: list[tuple[str | None, list[str | None]]] = []
        for msg, sig in self:
            if runs and runs[-1][0] == msg:
                runs[-1][1].append(sig)
            else:
                runs.append((msg, [sig]))
        self.runs = tuple((msg, _getter(tuple(sigs)), tuple(sigs)) for msg, sigs in runs)
        return self


def _getter(sigs: tuple[str | None, ...]) -> Callable[[Mapping[str, float]], tuple[float, ...]]:
    """A message's values of ``sigs`` as a tuple (KeyError: one is missing)."""
    if len(sigs) == 1:
        one = sigs[0]
        return lambda d: (d[one],)  # type: ignore[index]
    return operator.itemgetter(*sigs)


@dataclass(frozen=True)
class TxWindow:
    """The host frames as the compiled path sends them (:meth:`BridgeCore.tx_window`).

    Attributes:
        live: per host message, its signals while armed (zero torque unless a command
            arrived), in the message's signal order (:meth:`BridgeCore.tx_signals`).
        safe: the same once disarmed (zero torque, disabled).
        deadline_s: steady-clock time from which the live content must not go out (last
            command, or the arming, + watchdog age) [s]; None while not armed.
        epoch: the arming's number (the core's ``arms`` counter): a window shut by the
            compiled path opens again only with a new arming.
    """

    live: Mapping[str, Sequence[Any]]
    safe: Mapping[str, Sequence[Any]]
    deadline_s: float | None
    epoch: int


@dataclass(frozen=True)
class StalenessEvent:
    """A received frame id went stale or became fresh again.

    Attributes:
        name: message name.
        frame_id: arbitration id.
        stale: True = went stale, False = fresh again.
        age_s: age of the last frame [s] (None: never received).
        limit_s: staleness age of this message [s].
        now_s: when the transition was seen [s, steady clock].
    """

    name: str
    frame_id: int
    stale: bool
    age_s: float | None
    limit_s: float
    now_s: float

    def describe(self) -> str:
        """One line for a log."""
        if not self.stale:
            return f"{self.name} (0x{self.frame_id:03X}) fresh again"
        age = "never received" if self.age_s is None else f"age {self.age_s:.3f} s"
        return f"{self.name} (0x{self.frame_id:03X}) stale: {age} > {self.limit_s:.3f} s"


@dataclass(frozen=True)
class CoreConfig:
    """What the core needs from a bench profile and its DBC.

    Attributes:
        watchdog_age_s: command age that trips the watchdog [s].
        staleness_s: staleness age per received message [s].
        frame_ids: arbitration id per message name.
        host_cycle_times_s: cycle time per message the bridge sends [s].
        arming: arming rules.
        torque_limit_nm: |torque reference| limit [N·m] (from the DBC range).
        harmonic_limit_v: |harmonic-frame voltage| limit [V].
        dyn_torque_limit_nm: |dynamometer load torque| limit, wheel side [N·m].
        dyn_speed_limit_radps: |dynamometer speed set-point| limit [rad/s].
        gear_ratio: motor-side torque times this = wheel-side torque.
        pole_pairs: motor pole pairs.
        bench_map: which message and signal serves each role (None: the shipped DBC's).
    """

    watchdog_age_s: float
    staleness_s: Mapping[str, float]
    frame_ids: Mapping[str, int]
    host_cycle_times_s: Mapping[str, float]
    arming: ArmingRules = field(default_factory=ArmingRules)
    torque_limit_nm: float = 180.0
    harmonic_limit_v: float = 50.0
    dyn_torque_limit_nm: float = 3000.0
    dyn_speed_limit_radps: float = 250.0
    gear_ratio: float = 8.5
    pole_pairs: int = 4
    bench_map: BenchMap = field(default_factory=default_bench_map)

    def __post_init__(self) -> None:
        for key in ("watchdog_age_s", "torque_limit_nm", "harmonic_limit_v",
                    "dyn_torque_limit_nm", "dyn_speed_limit_radps", "gear_ratio"):
            value = getattr(self, key)
            if not (isinstance(value, (int, float)) and math.isfinite(value) and value > 0):
                raise IedsBridgeError(f"CoreConfig.{key} = {value!r}: must be finite and > 0")
        for name in list(self.staleness_s) + list(self.host_cycle_times_s):
            if name not in self.frame_ids:
                raise IedsBridgeError(f"CoreConfig: no frame id for message {name!r}")
        for name in self.arming.required_feedback:
            if name not in self.staleness_s:
                raise IedsBridgeError(
                    f"CoreConfig: required feedback {name!r} has no staleness age"
                )
        object.__setattr__(self, "staleness_s", MappingProxyType(dict(self.staleness_s)))
        object.__setattr__(self, "frame_ids", MappingProxyType(dict(self.frame_ids)))
        object.__setattr__(
            self, "host_cycle_times_s", MappingProxyType(dict(self.host_cycle_times_s))
        )

    @classmethod
    def from_profile(cls, profile: BenchProfile) -> CoreConfig:
        """Take ages, rates and arming rules from the profile and limits from the ranges of
        the signals its mapping gives each command role."""
        bench_map = profile.bench_map

        def limit(role: str, default: float) -> float:
            if not bench_map.has(role):
                return default
            lo, hi = bench_map.role_range(role)
            return min(abs(lo), abs(hi))

        return cls(
            watchdog_age_s=profile.watchdog_age_s,
            staleness_s=profile.staleness_s,
            frame_ids={n: s.frame_id for n, s in profile.specs.items()},
            host_cycle_times_s={n: profile.cycle_times_s[n] for n in profile.sent_by_host},
            arming=profile.arming,
            torque_limit_nm=limit("torque_command", 180.0),
            harmonic_limit_v=limit("harmonic_voltage_d5", 50.0),
            dyn_torque_limit_nm=limit("dyn_load_torque", 3000.0),
            dyn_speed_limit_radps=limit("dyn_speed_setpoint", 250.0),
            gear_ratio=profile.gear_ratio,
            pole_pairs=profile.pole_pairs,
            bench_map=bench_map,
        )


@dataclass(frozen=True)
class JointStateSample:
    """Bench values for ``/ieds/drivetrain/joint_states`` (NaN where the bench has no sensor)."""

    name: tuple[str, ...]
    position: tuple[float, ...]
    velocity: tuple[float, ...]
    effort: tuple[float, ...]


class _Unwrapper:
    """Continuous angle from a wrapped one, using the measured speed to pick the revolution."""

    def __init__(self) -> None:
        self.angle: float | None = None
        self.t_s = 0.0
        self.speed = 0.0

    def update(self, wrapped: float, speed: float, t_s: float) -> float:
        if self.angle is None:
            self.angle = wrapped
        else:
            predicted = self.angle + 0.5 * (speed + self.speed) * (t_s - self.t_s)
            self.angle = wrapped + TWO_PI * round((predicted - wrapped) / TWO_PI)
        self.t_s, self.speed = t_s, speed
        return self.angle


def _finite(values: Iterable[float]) -> bool:
    return all(isinstance(v, (int, float)) and math.isfinite(v) for v in values)


def _clamp(name: str, value: float, limit: float, notes: list[str]) -> float:
    if abs(value) <= limit:
        return float(value)
    applied = math.copysign(limit, value)
    notes.append(f"{name}: {value:g} -> {applied:g}")
    return applied


class BridgeCore:
    """The bridge's safety logic (thread-safe).

    Args:
        config: a :class:`CoreConfig`, or a :class:`BenchProfile` to derive it from.
    """

    def __init__(self, config: CoreConfig | BenchProfile) -> None:
        self.config = config if isinstance(config, CoreConfig) else CoreConfig.from_profile(config)
        self._lock = threading.RLock()
        self._state = BridgeState.DISARMED
        self._bus_off = False
        self._estop_source = ""
        self._error = ""  # latched ERROR reason (cleared by a successful arm or reset)
        self._notice = ""  # latched WARN reason (e.g. recovered from bus-off)
        self._start_s: float | None = None
        # the latest accepted command, and whether it arrived while armed
        self._torque_nm = 0.0
        self._harmonic_v: tuple[float, ...] = (0.0, 0.0, 0.0, 0.0)
        self._cmd_s: float | None = None
        self._cmd_usable = False
        self._armed_at_s = 0.0
        self._dyn_mode = "OFF"
        self._dyn_torque_nm = 0.0  # wheel side
        self._dyn_speed_radps = 0.0
        # feedback
        self._last_rx: dict[str, float] = {}
        self._stale: dict[str, bool | None] = {n: None for n in self.config.staleness_s}
        #: every watched message was fresh at the last check and stays so until then [s]
        #: (receive times only move on): the staleness pass is skipped before it
        self._fresh_until_s = -math.inf
        self._events: list[StalenessEvent] = []
        self._values: dict[str, Mapping[str, float]] = {}
        self._mc_faults: tuple[str, ...] = ()
        self._dyn_faults: tuple[str, ...] = ()
        self._motor_angle = _Unwrapper()
        self._wheel_angle = _Unwrapper()
        self._vehicle_angle = _Unwrapper()
        self._bus_warnings: dict[str, str] = {}
        self._map_roles(self.config.bench_map)
        # cyclic and on event, rate-limited (schedule.py): the schedule of frames_due()
        self.schedule = TxSchedule(self.config.host_cycle_times_s)
        #: the command messages this bench sends when a command arrives (event_frames())
        self.event_messages = tuple(n for n in self.map.messages_of(COMMAND_ROLES)
                                    if n in self.config.host_cycle_times_s)
        # cyclic-and-on-change: a host message whose content changed goes out at once (the
        # dynamometer's load step must not wait up to a whole DYN_Command cycle)
        self._changed: set[str] = set()
        #: called with the message name when its content changed (the hardware path's
        #: periodic sender sends it at once); called outside the core's lock
        self.on_change: Callable[[str], None] | None = None
        self.counters: dict[str, int] = dict.fromkeys(
            (
                "commands_accepted", "commands_refused_nonfinite", "commands_refused_malformed",
                "commands_clamped", "commands_while_disarmed", "watchdog_trips", "estops",
                "arms", "arm_refused", "feedback_lost", "bus_off", "bus_recovered",
                "mc_fault_disarms", "foreign_frames", "feedback_frames", "torque_frames",
                "torque_frames_nonzero", "event_frames",
            ),
            0,
        )
        #: called first in every decision, under the lock: the compiled path that takes the
        #: commands itself (ROS direct) hands over what it took (:meth:`on_engine_report`)
        self.engine_feed: Callable[[], None] | None = None
        self._bus_error_counts: dict[str, int] = {}
        self._diag_seen: dict[str, int] = {}
        self.last_clamp = ""
        self.last_refusal = ""
        self.last_disarm_reason = ""

    def _map_roles(self, bench_map: BenchMap) -> None:
        """What each message means to the core (from the mapping, once)."""
        self.map = bench_map
        b = bench_map.bindings
        self._b = b
        #: per host message: (signal, binding or None, constant) for every payload signal
        self._tx_plan: dict[str, tuple[tuple[str, Binding | None, Any], ...]] = {}
        for name in self.config.host_cycle_times_s:
            spec = bench_map.specs[name]
            by_sig = {x.signal: x for x in bench_map.roles_in(name)}
            fixed = bench_map.fixed.get(name, {})
            self._tx_plan[name] = tuple(
                (sig.name, by_sig.get(sig.name), fixed.get(sig.name, 0))
                for sig in spec.signals)
        self._tx_signals = {n: tuple(sig for sig, _, _ in plan)
                            for n, plan in self._tx_plan.items()}
        self._safe_cache: dict[tuple[str, BridgeState], list[Any]] = {}
        self._torque_message = bench_map.message_of("torque_command")
        self._has_harmonic = bench_map.has_all(HARMONIC_VOLTAGE_ROLES) and (
            bench_map.message_of(HARMONIC_VOLTAGE_ROLES[0]) in self.config.host_cycle_times_s)
        self._dyn_messages = tuple(n for n in bench_map.messages_of(DYN_COMMAND_ROLES)
                                   if n in self.config.host_cycle_times_s)
        mc_roles = ("inverter_state", *(f"mc_fault_{f}" for f in MC_FAULTS))
        dyn_roles = ("dyn_state", *(f"dyn_fault_{f}" for f in DYN_FAULTS))
        self._mc_status = frozenset(bench_map.messages_of(mc_roles))
        self._dyn_status = frozenset(bench_map.messages_of(dyn_roles))
        self._mc_fault_roles = tuple((f, b[f"mc_fault_{f}"]) for f in MC_FAULTS
                                     if f"mc_fault_{f}" in b)
        self._dyn_fault_roles = tuple((f, b[f"dyn_fault_{f}"]) for f in DYN_FAULTS
                                      if f"dyn_fault_{f}" in b)
        #: messages that move an angle: (message, unwrapper, angle role, speed role)
        unwrappers = (self._motor_angle, self._wheel_angle, self._vehicle_angle)
        self._angles = tuple((b[a].message, u, a, v)
                             for u, (a, v) in zip(unwrappers, ANGLE_ROLES, strict=True)
                             if a in b and v in b)
        self._mux = frozenset(n for n, sp in bench_map.specs.items()
                              if sp.mux_selector is not None)
        #: role -> (message, signal); a role the bench lacks -> (None, None): NaN
        self._loc = {r: (x.message, x.signal) for r, x in b.items()}
        self._js_locs = self.locations(("motor_speed", "torque_estimate", "wheel_speed",
                                        "shaft_torque", "road_load", "vehicle_speed"))
        self._msg_of = {r: x.message for r, x in b.items()}
        # per received message what the core does with it (once per frame: one lookup)
        self._actions: dict[str, tuple[bool, tuple[Any, ...], bool, bool]] = {}
        for name in bench_map.specs:
            angles = tuple((u, b[a].signal, b[v].signal if b[v].message == name else None, v)
                           for m, u, a, v in self._angles if m == name)
            self._actions[name] = (name in self._mux, angles, name in self._mc_status,
                                   name in self._dyn_status)

    def value(self, role: str) -> float:
        """The latest received value of ``role`` [SI] (NaN: not received, or not on this
        bench)."""
        with self._lock:
            return self._value(role)

    def _value(self, role: str) -> float:
        v = latest_value(self._b, role, self._values)
        return NAN if v is None else v

    def values(self, roles: Sequence[str]) -> list[float]:
        """:meth:`value` of each of ``roles``, at one instant."""
        with self._lock:
            return self._gather(self.locations(roles))

    def locations(self, roles: Sequence[str]) -> Locations:
        """``(message, signal)`` of each of ``roles`` (``(None, None)`` where the bench lacks
        it): what :meth:`gather` takes (a caller computes them once)."""
        return Locations(self._loc.get(r, (None, None)) for r in roles)

    def gather(self, locs: Sequence[tuple[str | None, str | None]]) -> list[float]:
        """The latest values at ``locs`` (:meth:`locations`), NaN where none arrived."""
        with self._lock:
            return self._gather(locs)

    def _gather(self, locs: Sequence[tuple[str | None, str | None]]) -> list[float]:
        values = self._values
        if not isinstance(locs, Locations):
            locs = Locations(locs)
        out: list[float] = []
        for msg, take, sigs in locs.runs:
            d = values.get(msg)  # type: ignore[arg-type]
            if d is None:
                out.extend([NAN] * len(sigs))
                continue
            try:
                out.extend(take(d))
            except KeyError:            # a page of a multiplexed message not received yet
                out.extend(d.get(sig or "", NAN) for sig in sigs)
        return out

    def has_frame(self, message: str | None) -> bool:
        """A frame of ``message`` has arrived."""
        return message in self._values

    def received(self, role: str) -> bool:
        """A frame carrying ``role`` has arrived."""
        return self._msg_of.get(role) in self._values

    def _flag(self, role: str, binding: Binding) -> bool:
        """A flag role is on (any value but its ``off`` value; not received: off)."""
        v = self._value(role)
        return not math.isnan(v) and int(round(v)) != binding.values.get("off", 0)

    def _state_name(self, role: str) -> str | None:
        b = self._b.get(role)
        if b is None:
            return None
        v = self._value(role)
        return None if math.isnan(v) else b.state_of(v)

    # ---- state --------------------------------------------------------------------------------

    @property
    def state(self) -> BridgeState:
        """Current safety state."""
        return self._state

    @property
    def armed(self) -> bool:
        """True while torque may leave."""
        return self._state is BridgeState.ARMED

    def _touch(self, now_s: float) -> None:
        if self._start_s is None:
            self._start_s = now_s

    def _disarm(self, error: str) -> None:
        if self._state is BridgeState.ARMED:
            self._state = BridgeState.DISARMED
        self._cmd_usable = False
        if error:
            self._error = error

    def _pull_engine(self) -> None:
        """Under the lock: what the compiled path took since (:attr:`engine_feed`)."""
        if self.engine_feed is not None:
            self.engine_feed()

    def _update(self, now_s: float) -> None:
        """Watchdog and staleness at ``now_s`` (called by every public method)."""
        self._pull_engine()
        self._touch(now_s)
        cfg = self.config
        if self._state is BridgeState.ARMED:
            cmd_s = self._cmd_s
            ref_s = cmd_s if self._cmd_usable and cmd_s is not None else self._armed_at_s
            age = now_s - ref_s
            if age >= cfg.watchdog_age_s:
                self.counters["watchdog_trips"] += 1
                what = "last command" if self._cmd_usable else "no command since arming,"
                self._disarm(
                    f"watchdog: {what} {age:.3f} s old >= {cfg.watchdog_age_s:.3f} s: "
                    "zero torque, disarmed"
                )
        if now_s < self._fresh_until_s:
            return                                   # all fresh (the usual case)
        self._fresh_until_s = -math.inf
        last_rx, stale_now = self._last_rx, self._stale
        start_s = now_s if self._start_s is None else self._start_s
        for name, limit in cfg.staleness_s.items():
            last = last_rx.get(name)
            rx_age = None if last is None else now_s - last
            stale = rx_age is None or rx_age > limit
            prev = stale_now[name]
            if prev is False and not stale:
                continue  # fresh, as before (the usual case: nothing to report or check)
            if prev is None and stale and now_s - start_s < limit:
                continue  # start-up grace: not received yet, not late yet
            if prev is None or prev != stale:
                self._stale[name] = stale
                self._events.append(
                    StalenessEvent(name, cfg.frame_ids[name], stale, rx_age, limit, now_s)
                )
            if stale and self._state is BridgeState.ARMED and (
                name in cfg.arming.required_feedback
            ):
                self.counters["feedback_lost"] += 1
                lost = ("never received" if rx_age is None
                        else f"age {rx_age:.3f} s > {limit:.3f} s")
                self._disarm(f"feedback lost while armed: {name} {lost}: zero torque, disarmed")
        if all(v is False for v in stale_now.values()):
            # 1 ns inside the limits: the comparisons above decide at the boundary
            self._fresh_until_s = min(last_rx[n] + lim for n, lim in cfg.staleness_s.items()
                                      ) - 1e-9

    def _stale_required(self, now_s: float) -> list[str]:
        out = []
        for name in self.config.arming.required_feedback:
            last = self._last_rx.get(name)
            limit = self.config.staleness_s[name]
            if last is None:
                out.append(f"{name} (never received)")
            elif now_s - last > limit:
                out.append(f"{name} (age {now_s - last:.3f} s > {limit:.3f} s)")
        return out

    def arm(self, now_s: float) -> ArmResult:
        """Allow torque. Refused with the reason while any arming rule fails."""
        with self._lock:
            self._update(now_s)
            result = self._arm_check(now_s)
            if not result.ok:
                self.counters["arm_refused"] += 1
                self.last_refusal = result.reason
                return result
            if self._state is BridgeState.ARMED:
                return ArmResult(True, "already armed")
            self._state = BridgeState.ARMED
            self._armed_at_s = now_s
            self._cmd_usable = False  # a command that arrived while disarmed is never sent
            self._error = ""
            self._notice = ""
            self.counters["arms"] += 1
            return ArmResult(True, "armed")

    def _arm_check(self, now_s: float) -> ArmResult:
        if self._state is BridgeState.ESTOP:
            return ArmResult(False, f"e-stop latched ({self._estop_source}): reset() first")
        if self._state is BridgeState.FAULT:
            return ArmResult(False, f"bus fault ({self._error}): wait for the bus to recover")
        stale = self._stale_required(now_s)
        if stale:
            return ArmResult(False, "stale feedback: " + ", ".join(stale))
        if self.config.arming.require_no_fault and (self._mc_faults or self._dyn_faults):
            return ArmResult(
                False, "faults reported: " + ", ".join(self._mc_faults + self._dyn_faults)
            )
        window = self.config.arming.max_torque_nm
        fresh = self._cmd_s is not None and now_s - self._cmd_s < self.config.watchdog_age_s
        if fresh and abs(self._torque_nm) > window:
            return ArmResult(
                False,
                f"commanded torque {self._torque_nm:g} N·m is outside the arming window "
                f"±{window:g} N·m",
            )
        return ArmResult(True, "")

    def disarm(self, now_s: float, reason: str = "operator") -> None:
        """Stop torque (no error: an ordinary disarm)."""
        with self._lock:
            self._update(now_s)
            self.last_disarm_reason = reason  # an ordinary disarm is not an error
            self._disarm("")

    def estop(self, now_s: float, source: str = "operator") -> None:
        """Emergency stop, latched until :meth:`reset`."""
        with self._lock:
            self._update(now_s)
            if self._state is not BridgeState.ESTOP:
                self.counters["estops"] += 1
            self._disarm("")
            self._state = BridgeState.ESTOP
            self._estop_source = source
            self._error = f"e-stop ({source}) latched until reset"

    def reset(self, now_s: float) -> ArmResult:
        """Leave ESTOP (explicit). Returns to DISARMED; re-arming is separate."""
        with self._lock:
            self._update(now_s)
            if self._state is BridgeState.ESTOP:
                if self._state_name("inverter_state") == "estop":
                    return ArmResult(False, "the motor controller still reports ESTOP")
                self._state = BridgeState.FAULT if self._bus_off else BridgeState.DISARMED
                self._error = "bus-off: disarmed" if self._bus_off else ""
                return ArmResult(True, "e-stop reset")
            if self._state is BridgeState.FAULT:
                return ArmResult(False, "bus is still off: wait for on_bus_recovered()")
            cleared = self._error or self._notice
            self._error = ""
            self._notice = ""
            return ArmResult(True, f"cleared: {cleared}" if cleared else "nothing latched")

    # ---- bus ----------------------------------------------------------------------------------

    def on_bus_error(self, kind: BusErrorKind | str, now_s: float, detail: str = "") -> None:
        """A bus problem; BUS_OFF disarms and enters FAULT."""
        kind = BusErrorKind(kind)
        with self._lock:
            self._update(now_s)
            self._bus_error_counts[kind.value] = self._bus_error_counts.get(kind.value, 0) + 1
            if kind is BusErrorKind.BUS_OFF:
                if not self._bus_off:
                    self.counters["bus_off"] += 1
                self._bus_off = True
                self._disarm("")
                if self._state is not BridgeState.ESTOP:  # a latched e-stop stays on top
                    self._state = BridgeState.FAULT
                    self._error = f"bus-off{': ' + detail if detail else ''}: disarmed"
            else:
                self._bus_warnings[kind.value] = detail or kind.value

    def on_bus_recovered(self, now_s: float) -> None:
        """The bus is back (explicit call by the glue): FAULT -> DISARMED, re-arm required."""
        with self._lock:
            self._update(now_s)
            self._bus_warnings.clear()
            if not self._bus_off:
                return
            self._bus_off = False
            self.counters["bus_recovered"] += 1
            if self._state is BridgeState.FAULT:
                self._state = BridgeState.DISARMED
                self._error = ""
                self._notice = "recovered from bus-off: re-arm required"

    # ---- commands -----------------------------------------------------------------------------

    def on_command(
        self, torque_nm: float, harmonic_v4: Sequence[float] | None, now_s: float
    ) -> CommandResult:
        """Store the controller's command (T_ref [N·m], harmonic voltages d5, q5, d7, q7 [V]).

        NaN/inf refuse the whole command (the stored one and the watchdog are not refreshed);
        out-of-range values are clamped to the DBC limits and reported.
        """
        with self._lock:
            self._update(now_s)
            if not self._has_harmonic:      # nothing carries them on this bench (said at start)
                harmonic_v4 = None
            harmonic = tuple(harmonic_v4) if harmonic_v4 is not None else (0.0,) * 4
            if len(harmonic) != 4:
                self.counters["commands_refused_malformed"] += 1
                return CommandResult(
                    False, reason=f"harmonic_v4 needs 4 values (d5, q5, d7, q7), got {harmonic}"
                )
            if not _finite((torque_nm, *harmonic)):
                self.counters["commands_refused_nonfinite"] += 1
                self.last_refusal = (
                    f"non-finite command: torque_nm={torque_nm}, harmonic_v4={harmonic}"
                )
                return CommandResult(False, reason=self.last_refusal)
            notes: list[str] = []
            lim_t, lim_v = self.config.torque_limit_nm, self.config.harmonic_limit_v
            torque = _clamp("torque_nm", torque_nm, lim_t, notes)
            harmonic = tuple(_clamp(f"u_{n}_v", v, lim_v, notes)
                             for n, v in zip(HARMONIC_NAMES, harmonic, strict=True))
            if notes:
                self.counters["commands_clamped"] += 1
                self.last_clamp = "; ".join(notes)
            self.counters["commands_accepted"] += 1
            if self._cmd_s is not None and now_s < self._cmd_s:
                # received before the stored one (the compiled path took a newer command
                # while this one waited for a decision): it is past, nothing changes
                return CommandResult(True, tuple(notes), reaches_bus=False)
            self._torque_nm, self._harmonic_v = torque, harmonic
            self._cmd_s = now_s
            armed = self._state is BridgeState.ARMED
            self._cmd_usable = armed
            if not armed:
                self.counters["commands_while_disarmed"] += 1
            return CommandResult(True, tuple(notes), reaches_bus=armed)

    def on_engine_report(self, taken: int, disarmed: int,
                         last: tuple[Sequence[float], float, int, bool] | None,
                         rx_s: Mapping[str, float]) -> None:
        """What the compiled path did since the last report, when it takes the commands
        itself (ROS direct, docs/can.md): it takes only commands this core would accept as
        they stand (finite, within the limits: nothing to clamp) and hands every other one
        over (:meth:`on_command`), so the effect here is :meth:`on_command`'s.

        Args:
            taken: commands it took (accepted), ``disarmed`` of them while not armed.
            last: the newest command on the bus: (torque, d5, q5, d7, q7), its receive time
                [s, steady clock], the arming it went out in (the window's epoch) and whether
                it went into the live content; None: none since the last report.
            rx_s: the newest receive time of each message [s] (its staleness).
        """
        with self._lock:
            c = self.counters
            c["commands_accepted"] += taken
            c["commands_while_disarmed"] += disarmed
            if last is not None:
                values, cmd_s, epoch, live = last
                if self._cmd_s is None or cmd_s >= self._cmd_s:
                    self._torque_nm = float(values[0])
                    self._harmonic_v = tuple(float(v) for v in values[1:5])
                    self._cmd_s = cmd_s
                    self._cmd_usable = (live and epoch == c["arms"]
                                        and self._state is BridgeState.ARMED)
            last_rx = self._last_rx
            for name, t in rx_s.items():
                if name in self._stale and t > last_rx.get(name, -math.inf):
                    last_rx[name] = t

    @property
    def has_harmonic(self) -> bool:
        """The bench carries the harmonic voltages (else they go out as nothing, 0 V)."""
        return self._has_harmonic

    @property
    def status_messages(self) -> frozenset[str]:
        """The messages with the motor controller's and the dynamometer's state and faults."""
        return self._mc_status | self._dyn_status

    def command_now(self) -> tuple[tuple[float, ...], float | None]:
        """The stored command, as it goes out while armed: ((torque [N·m], d5, q5, d7, q7
        [V]), its receive time [s] or None)."""
        with self._lock:
            self._pull_engine()
            return (self._torque_nm, *self._harmonic_v), self._cmd_s

    def on_load_torque(self, torque_motor_side_nm: float, now_s: float) -> CommandResult:
        """Dynamometer in torque mode: motor-side load torque [N·m] times the gear ratio."""
        return self._dyn_command("TORQUE", "load torque", torque_motor_side_nm, now_s)

    def on_dyn_speed(self, speed_radps: float, now_s: float) -> CommandResult:
        """Dynamometer in speed mode: wheel speed set-point [rad/s]."""
        return self._dyn_command("SPEED", "dyn speed", speed_radps, now_s)

    def _dyn_command(self, mode: str, what: str, value: float, now_s: float) -> CommandResult:
        """Store the dynamometer's command: ``mode`` and its value, clamped to its limit.

        Args:
            mode: ``"TORQUE"`` (``value``: motor-side load torque [N·m], stored times the gear
                ratio) or ``"SPEED"`` (``value``: wheel speed set-point [rad/s]).
            what: the command's name in a refusal.
            value: the command's value (see ``mode``).
            now_s: the caller's monotonic time [s].
        """
        with self._lock:
            self._update(now_s)
            if not _finite((value,)):
                self.counters["commands_refused_nonfinite"] += 1
                self.last_refusal = f"{what} {value} not finite"
                return CommandResult(False, reason=self.last_refusal)
            notes: list[str] = []
            if mode == "TORQUE":
                before = (self._dyn_mode, self._dyn_torque_nm)
                self._dyn_torque_nm = after = _clamp(
                    "dyn_load_torque_nm", value * self.config.gear_ratio,
                    self.config.dyn_torque_limit_nm, notes,
                )
            else:
                before = (self._dyn_mode, self._dyn_speed_radps)
                self._dyn_speed_radps = after = _clamp(
                    "dyn_speed_setpoint_radps", value, self.config.dyn_speed_limit_radps, notes
                )
            self._dyn_mode = mode
            if notes:
                self.counters["commands_clamped"] += 1
                self.last_clamp = "; ".join(notes)
            changed = self._mark_changed(before != (mode, after))
            result = CommandResult(True, tuple(notes), reaches_bus=self.armed)
        self._notify_change(changed)
        return result

    def _mark_changed(self, changed: bool) -> tuple[str, ...]:
        """Under the lock: remember that the dynamometer command's content changed (its
        messages are sent at once)."""
        if not changed:
            return ()
        for name in self._dyn_messages:
            self._changed.add(name)
            self.counters["event_frames"] += 1
        return self._dyn_messages

    def _notify_change(self, names: tuple[str, ...]) -> None:
        if self.on_change is not None:
            for name in names:
                self.on_change(name)

    def command_age_s(self, now_s: float) -> float | None:
        """Age of the last accepted command [s] (None if none yet)."""
        with self._lock:
            self._pull_engine()
            return None if self._cmd_s is None else now_s - self._cmd_s

    # ---- frames out ---------------------------------------------------------------------------

    def frame_signals(self, name: str, now_s: float) -> dict[str, Any]:
        """Signals of host message ``name`` as it must go out at ``now_s`` (watchdog applied).

        Used by the periodic send callback; :meth:`frames_due` uses it for its schedule.
        """
        with self._lock:
            self._update(now_s)
            live = self._state is BridgeState.ARMED
            sig = self._content(name, self._state, live and self._cmd_usable)
            if name == self._torque_message:
                self.counters["torque_frames"] += 1
                if sig[self._b["torque_command"].signal] != 0.0:
                    self.counters["torque_frames_nonzero"] += 1
            return sig

    def _content(self, name: str, state: BridgeState, use_cmd: bool) -> dict[str, Any]:
        """Under the lock: :meth:`_content_values` by signal name."""
        return dict(zip(self._tx_signals[name], self._content_values(name, state, use_cmd),
                        strict=True))

    def _content_values(self, name: str, state: BridgeState, use_cmd: bool) -> list[Any]:
        """Under the lock: the signals of host message ``name`` in safety state ``state``
        (``use_cmd``: the stored command may go out), in the message's signal order: each
        signal its role's value (the mapping's raw value for a state or flag), a signal no
        role serves its fixed value (0 unless the mapping fixes one)."""
        plan = self._tx_plan.get(name)
        if plan is None:
            raise IedsBridgeError(
                f"{name!r} is not a message the bridge sends "
                f"({', '.join(self.config.host_cycle_times_s)})"
            )
        live = state is BridgeState.ARMED
        estop = state is BridgeState.ESTOP
        mode = self._dyn_mode if live else "OFF"
        out: list[Any] = []
        for _sig, b, const in plan:
            if b is None:
                out.append(const)
                continue
            role = b.role
            if role == "torque_command":
                v: Any = self._torque_nm if use_cmd else 0.0
            elif role == "enable_request":
                vals = b.values
                v = (vals["armed"] if live else
                     vals.get("estop", vals["disarmed"]) if estop else vals["disarmed"])
            elif role.startswith("harmonic_voltage_"):
                v = self._harmonic_v[_HARMONIC_INDEX[role]] if use_cmd else 0.0
            elif role in ("estop_request", "heartbeat_estop"):
                v = b.values["on" if estop else "off"]
            elif role == "heartbeat_state":
                v = b.values[state.name.lower()]
            elif role == "dyn_load_torque":
                v = self._dyn_torque_nm if mode == "TORQUE" else 0.0
            elif role == "dyn_speed_setpoint":
                v = self._dyn_speed_radps if mode == "SPEED" else 0.0
            elif role == "dyn_mode":
                v = b.values[mode.lower()]
            elif role == "dyn_enable":
                v = b.values["on" if live else "off"]
            else:                                    # a feedback role: never in a command
                v = const
            out.append(v)
        return out

    def tx_window(self, now_s: float, names: Sequence[str] | None = None) -> TxWindow:
        """What the compiled path sends (:mod:`~ieds_bench_bridge.can.native_host`): each host
        message's content while armed and once disarmed, and until when the armed content may
        go out (the watchdog).

        The compiled path sends the live content only before ``deadline_s`` and while the
        required feedback is fresh (the rules of :meth:`_update`, applied per frame by the
        engine even when this interpreter stalls), else the safe one; it reports the expiry
        (:meth:`on_tx_expired`).

        Args:
            now_s: steady clock [s] (the watchdog and staleness are applied first).
            names: host messages (default: all of the profile's).
        """
        with self._lock:
            self._update(now_s)
            armed = self._state is BridgeState.ARMED
            after = BridgeState.DISARMED if armed else self._state
            names = tuple(names if names is not None else self.config.host_cycle_times_s)
            use_cmd = armed and self._cmd_usable
            live = {n: self._content_values(n, self._state, use_cmd) for n in names}
            safe = {n: self._safe_values(n, after) for n in names}
            deadline = None
            if armed:
                cmd_s = self._cmd_s
                ref_s = cmd_s if self._cmd_usable and cmd_s is not None else self._armed_at_s
                deadline = float(ref_s) + self.config.watchdog_age_s
            return TxWindow(live, safe, deadline, self.counters["arms"])

    def _safe_values(self, name: str, state: BridgeState) -> list[Any]:
        """Under the lock: a host message's content in a safe (not armed) state -- zero
        torque, the dynamometer off: a function of the state alone, built once per state."""
        key = (name, state)
        v = self._safe_cache.get(key)
        if v is None:
            v = self._safe_cache[key] = self._content_values(name, state, False)
        return v

    def tx_signals(self, name: str) -> tuple[str, ...]:
        """The signals of host message ``name`` in the order :meth:`tx_window` gives them
        (the message's, as the DBC lists them)."""
        return self._tx_signals[name]

    def on_tx_expired(self, now_s: float, detail: str, epoch: int) -> None:
        """The compiled path stopped sending the armed content at ``now_s`` (its watchdog
        deadline passed, or required feedback went stale, before this core saw it): the same
        trip as :meth:`_update`'s.

        ``epoch``: the arming whose window shut (:attr:`TxWindow.epoch`). The event is read a
        supervision period later; an arming's expiry read after the next arming is that
        arming's past, not a trip of the new one.
        """
        with self._lock:
            if epoch != self.counters["arms"]:
                return
            self._update(now_s)
            if self._state is not BridgeState.ARMED:
                return
            key = "feedback_lost" if detail.startswith("feedback lost") else "watchdog_trips"
            self.counters[key] += 1
            self._disarm(f"{detail} (compiled path): zero torque, disarmed")

    def frames_due(self, now_s: float) -> list[tuple[str, dict[str, Any]]]:
        """Host messages whose cycle time has come, with their signals (for a send loop).

        The first call returns every configured host message; a late call returns each due
        message once (no burst to catch up). A message whose content changed since it last
        went out (the dynamometer's load or mode) is due at once and its cycle restarts there
        (cyclic and on change; not rate-limited: a load ramp goes out period by period).
        """
        with self._lock:
            sched = self.schedule
            out = []
            for name in self.config.host_cycle_times_s:
                if name in self._changed:
                    # on change: at once, every change (a load ramp changes it each period;
                    # deferring it would apply the ramp in steps of the message's cycle)
                    self._changed.discard(name)
                    sched.event(name, now_s, force=True)
                    out.append((name, self.frame_signals(name, now_s)))
                    continue
                if sched.due(now_s, (name,)):
                    out.append((name, self.frame_signals(name, now_s)))
            return out

    def take_changed(self) -> tuple[str, ...]:
        """The host messages whose content changed since the last call (on-change frames a
        driven host side sends in its next pass, as :meth:`frames_due` does)."""
        with self._lock:
            out = tuple(n for n in self.config.host_cycle_times_s if n in self._changed)
            self._changed.clear()
            return out

    def next_frame_due_s(self) -> float | None:
        """When the next host frame is due on the :meth:`frames_due` schedule [s] (None before
        the first call; now if a changed message waits)."""
        with self._lock:
            if self._changed:
                return -math.inf
            return self.schedule.next_due_s(self.config.host_cycle_times_s)

    def event_frames(self, names: Sequence[str], now_s: float
                     ) -> list[tuple[str, dict[str, Any]]]:
        """The frames of ``names`` to send at once because their content just changed (a
        command arrived), with their signals as they must go out now (watchdog, arming and
        clamping as for every frame); each one's cycle restarts here. A message the rate
        limit defers is left out: it goes with its next frame (:meth:`frames_due`).

        The caller sends them in this order, under the same lock as its :meth:`frames_due`
        sends (one counter sequence per message).
        """
        with self._lock:
            return [(name, self.frame_signals(name, now_s)) for name in names
                    if name in self.config.host_cycle_times_s
                    and self.schedule.event(name, now_s)]

    # ---- feedback in --------------------------------------------------------------------------

    def on_feedback(self, frame: DecodedFrame, now_s: float) -> None:
        """An accepted frame from the bus (host receive time ``now_s``, steady clock)."""
        with self._lock:
            self._touch(now_s)
            self._feedback(frame, now_s)
            self._update(now_s)

    def on_feedback_batch(self, frames: Sequence[tuple[DecodedFrame, float]]) -> None:
        """Several accepted frames ``(frame, host receive time [s])`` in arrival order (a
        state set of the compiled path), the watchdog and staleness checked once after them
        at the newest receive time."""
        if not frames:
            return
        with self._lock:
            newest = frames[0][1]
            for frame, now_s in frames:
                self._touch(now_s)
                self._feedback(frame, now_s)
                newest = max(newest, now_s)
            self._update(newest)

    def _feedback(self, frame: DecodedFrame, now_s: float) -> None:
        """Under the lock: take one accepted frame (no watchdog/staleness pass)."""
        name = frame.name
        if name not in self.config.staleness_s:
            # a command id from someone else, or a message this profile does not watch
            self.counters["foreign_frames"] += 1
            return
        self.counters["feedback_frames"] += 1
        prev = self._last_rx.get(name)
        if prev is not None and now_s < prev:
            self._fresh_until_s = -math.inf     # a receive time back in time: check again
        self._last_rx[name] = now_s
        sig = frame.signals
        mux, angles, mc_status, dyn_status = self._actions[name]
        if mux:                     # a page of a multiplexed message: the others stay
            merged = dict(self._values.get(name, ()))
            merged.update(sig)
            sig = merged
        self._values[name] = sig
        for unwrapper, angle_sig, speed_sig, speed_role in angles:
            w = sig[speed_sig] if speed_sig is not None else self._value(speed_role)
            unwrapper.update(sig[angle_sig], 0.0 if math.isnan(w) else w, now_s)
        if mc_status:
            self._on_mc_status(now_s)
        if dyn_status:
            self._on_dyn_status()

    def _on_mc_status(self, now_s: float) -> None:
        faults = tuple(f for f, b in self._mc_fault_roles if self._flag(b.role, b))
        state = self._state_name("inverter_state")
        if state == "fault" and not faults:
            faults = ("state FAULT",)
        self._mc_faults = tuple(f"motor controller {f}" for f in faults)
        if state == "estop" and self._state is not BridgeState.ESTOP:
            self.counters["estops"] += 1
            self._disarm("")
            self._state = BridgeState.ESTOP
            self._estop_source = "motor controller"
            self._error = "e-stop (motor controller) latched until reset"
        elif self._mc_faults and self._state is BridgeState.ARMED:
            self.counters["mc_fault_disarms"] += 1
            self._disarm(", ".join(self._mc_faults) + ": zero torque, disarmed")

    def _on_dyn_status(self) -> None:
        faults = tuple(f for f, b in self._dyn_fault_roles if self._flag(b.role, b))
        if self._state_name("dyn_state") == "fault" and not faults:
            faults = ("state FAULT",)
        self._dyn_faults = tuple(f"dynamometer {f}" for f in faults)
        if self._dyn_faults and self._state is BridgeState.ARMED:
            self.counters["mc_fault_disarms"] += 1
            self._disarm(", ".join(self._dyn_faults) + ": zero torque, disarmed")

    def staleness_events(self, now_s: float) -> list[StalenessEvent]:
        """Stale/fresh transitions since the last call, each reported once."""
        with self._lock:
            self._update(now_s)
            events, self._events = self._events, []
            return events

    def stale_messages(self, now_s: float) -> list[str]:
        """Watched messages that are stale now (never received counts after its age)."""
        with self._lock:
            self._update(now_s)
            return [n for n, s in self._stale.items() if s]

    # ---- state for the ROS topics -------------------------------------------------------------

    def latest(self, name: str) -> Mapping[str, float] | None:
        """Signals of the last accepted frame of message ``name`` (None if none yet)."""
        with self._lock:
            return self._values.get(name)

    def joint_states(self) -> JointStateSample:
        """joint_states from the bench sensors (the mapping's roles).

        motor: unwrapped encoder angle, speed, Te estimate. wheel: unwrapped dynamometer
        angle, speed, half-shaft torque (total of both shafts). vehicle: the vehicle the
        dynamometer emulates (its speed at the wheel: the dyno's own on a dyno bench, the
        emulated vehicle's in a road-load simulation); without it on this bench, the wheel's
        position and velocity. Effort = the road-load torque it applies. NaN where the bench
        has no such signal (or none has arrived). The four gear stages have no sensors: NaN.
        """
        with self._lock:
            return self._joint_states()

    def snapshot(self, locs: Sequence[tuple[str | None, str | None]]
                 ) -> tuple[JointStateSample, list[float], float]:
        """At one instant (one lock): :meth:`joint_states`, :meth:`gather` of ``locs`` and
        :meth:`omega_e_radps` (the state topic's content)."""
        with self._lock:
            js = self._joint_states()
            return js, self._gather(locs), self.config.pole_pairs * js.velocity[0]

    def _joint_states(self) -> JointStateSample:
        nan = NAN
        m_vel, m_eff, w_vel, w_eff, v_eff, veh_vel = self._gather(self._js_locs)
        values = self._values
        msg_of = self._msg_of
        m_pos = (self._motor_angle.angle if msg_of.get("motor_angle") in values
                 and self._motor_angle.angle is not None else nan)
        w_pos = (self._wheel_angle.angle if msg_of.get("wheel_angle") in values
                 and self._wheel_angle.angle is not None else nan)
        if msg_of.get("vehicle_speed") in values:
            v_pos = (self._vehicle_angle.angle if msg_of.get("vehicle_angle") in values
                     and self._vehicle_angle.angle is not None else nan)
            v_vel = veh_vel
        else:
            v_pos, v_vel = w_pos, w_vel
        return JointStateSample(
            name=JOINT_NAMES,
            position=(m_pos, nan, nan, nan, nan, w_pos, v_pos),
            velocity=(m_vel, nan, nan, nan, nan, w_vel, v_vel),
            effort=(m_eff, nan, nan, nan, nan, w_eff, v_eff),
        )

    def omega_e_radps(self) -> float:
        """Electrical speed = pole pairs x motor speed [rad/s] (NaN before the motor speed)."""
        with self._lock:
            w = self._value("motor_speed")
        return self.config.pole_pairs * w

    # ---- diagnostics --------------------------------------------------------------------------

    def diagnostics(self, now_s: float) -> dict[str, Any]:
        """Health as a plain dict for diagnostic_msgs/DiagnosticStatus.

        Returns:
            ``level`` (``OK``/``WARN``/``ERROR``), ``level_code`` (0/1/2), ``message``,
            ``state`` and ``values`` (flat name -> number/string; the node stringifies them).
            WARN when feedback is stale, the bus reports errors, or commands were clamped or
            refused since the previous call.
        """
        with self._lock:
            self._update(now_s)
            stale = [n for n, s in self._stale.items() if s]
            counts = dict(self.counters)
            new_clamps = counts["commands_clamped"] - self._diag_seen.get("commands_clamped", 0)
            refused = counts["commands_refused_nonfinite"] + counts["commands_refused_malformed"]
            new_refused = refused - self._diag_seen.get("refused", 0)
            self._diag_seen = {"commands_clamped": counts["commands_clamped"], "refused": refused}
            warns = []
            if stale:
                warns.append("stale feedback: " + ", ".join(stale))
            if self._bus_warnings:
                warns.append("bus: " + ", ".join(sorted(self._bus_warnings)))
            if new_clamps:
                warns.append(f"{new_clamps} command(s) clamped ({self.last_clamp})")
            if new_refused:
                warns.append(f"{new_refused} command(s) refused ({self.last_refusal})")
            if self._notice:
                warns.append(self._notice)
            if self._state in (BridgeState.ESTOP, BridgeState.FAULT) or self._error:
                level = Level.ERROR
                message = self._error or self._state.name
            elif warns:
                level = Level.WARN
                message = "; ".join(warns)
            else:
                level = Level.OK
                message = "armed" if self.armed else "disarmed, ready"
            values: dict[str, Any] = {
                "state": self._state.name,
                "error": self._error,
                "warnings": "; ".join(warns),
                "command_age_s": (
                    "none" if self._cmd_s is None else round(now_s - self._cmd_s, 6)
                ),
                "stale": ",".join(stale),
                "faults": ",".join(self._mc_faults + self._dyn_faults),
            }
            values.update(counts)
            for kind, n in sorted(self._bus_error_counts.items()):
                values[f"bus_errors.{kind}"] = n
            for name in self.config.staleness_s:
                last = self._last_rx.get(name)
                values[f"age_s.{name}"] = "never" if last is None else round(now_s - last, 6)
            return {
                "level": level.name,
                "level_code": int(level),
                "message": message,
                "state": self._state.name,
                "values": values,
            }

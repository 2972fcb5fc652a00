"""The bench mapping: which DBC message and signal serves each role of the bridge, in which unit,
with which protection. No bus, no ROS.

A bench profile's ``mapping`` (a YAML file or an inline section; none: the shipped DBC's,
``config/ieds_bench_map.yaml``) says for each **role** (:data:`ROLES`: the torque command, the
enable request, the motor speed, the half-shaft torque, ...) the message and signal that carry
it, the unit (the DBC's, or one given) that converts to the role's SI unit, and a sign; for the
handshake roles the raw values of each state (what to send to enable, which reported state is
ready or fault); per message the alive counter and the checksum (:mod:`.protection`); the
bench's limits the signals must cover; constant values of signals no role serves.

:func:`resolve_mapping` checks all of it against the DBC and refuses a bad mapping with a
message naming the role, the message and the signal (:class:`~ieds_bench_bridge.errors.
MappingError`); the result, a :class:`BenchMap`, holds the message specs in SI units (the
conversions folded into each signal's scale and offset, so the codec -- Python or compiled --
encodes and decodes SI values) and one :class:`Binding` per role. Optional roles a bench lacks
are said once at start (:attr:`BenchMap.notes`), never dropped silently.
"""
from __future__ import annotations

import dataclasses
import math
from collections.abc import Iterable, Mapping
from dataclasses import dataclass, field
from types import MappingProxyType
from typing import Any

from cantools.database.can import Database, Message

from ieds_bench_bridge.can.dbc import MessageSpec, SignalSpec, checksum_byte_of, message_specs
from ieds_bench_bridge.can.protection import (
    E2E_P01_COUNTER_MODULO,
    Checksum,
    Protection,
    checksum_from_mapping,
)
from ieds_bench_bridge.errors import DbcError, MappingError

TWO_PI = 2.0 * math.pi
RPM = TWO_PI / 60.0

#: Canonical unit and accepted units (factor to it) of each quantity. Units are compared
#: case-insensitively without spaces.
QUANTITIES: dict[str, tuple[str, dict[str, float]]] = {
    "torque": ("N·m", {"nm": 1.0, "n.m": 1.0, "n·m": 1.0, "n*m": 1.0, "dnm": 0.1,
                       "cnm": 0.01, "knm": 1000.0}),
    "speed": ("rad/s", {"rad/s": 1.0, "radps": 1.0, "rpm": RPM, "1/min": RPM, "min-1": RPM,
                        "min^-1": RPM, "r/min": RPM, "rev/min": RPM, "deg/s": math.pi / 180,
                        "rev/s": TWO_PI}),
    "current": ("A", {"a": 1.0, "ma": 1e-3, "da": 0.1, "ca": 0.01, "ka": 1000.0}),
    "voltage": ("V", {"v": 1.0, "mv": 1e-3, "dv": 0.1, "kv": 1000.0}),
    "angle": ("rad", {"rad": 1.0, "deg": math.pi / 180, "°": math.pi / 180,
                      "degree": math.pi / 180, "rev": TWO_PI}),
    "temperature": ("°C", {"°c": 1.0, "degc": 1.0, "c": 1.0, "celsius": 1.0}),
    "time_us": ("us", {"us": 1.0, "µs": 1.0, "ms": 1000.0, "s": 1e6}),
    "state": ("", {"": 1.0}),
}
#: Linear speeds at the wheel (roles with ``linear``): m/s per unit, divided by the radius.
LINEAR_SPEED = {"km/h": 1.0 / 3.6, "kph": 1.0 / 3.6, "m/s": 1.0}

#: The bench's limits the signals must cover, with their defaults (the paper's drive).
DEFAULT_LIMITS = MappingProxyType({
    "motor_speed_rpm": 16000.0,    # the emulator's overspeed fault at 1.05 x this
    "motor_torque_nm": 180.0,
    "current_a": 600.0,
    "harmonic_voltage_v": 60.0,    # the HCI commands up to ~54 V at 3000 rpm / 40 N·m
    "harmonic_current_a": 40.0,
    "dc_bus_v": 350.0,             # Table 1 rated voltage
})
#: What each coverage key needs: (limit key, scale, symmetric) -> [-L, L] or [0, L] in SI.
_COVERAGE = {
    "motor_torque": ("motor_torque_nm", "1", True),
    "wheel_torque": ("motor_torque_nm", "gear_ratio", True),
    "motor_speed": ("motor_speed_rpm", "rpm", True),
    "wheel_speed": ("motor_speed_rpm", "rpm/gear_ratio", True),
    "current": ("current_a", "1", True),
    "harmonic_voltage": ("harmonic_voltage_v", "1", True),
    "harmonic_current": ("harmonic_current_a", "1", True),
    "dc_bus": ("dc_bus_v", "1", False),
}
#: Minimum protection of the command messages (``protection.required``).
REQUIRED_PROTECTION = ("counter_and_checksum", "counter", "none")
#: Phase-current samples per frame of the batch role (the contract's current_abc_batch).
BATCH_SAMPLES = 10


@dataclass(frozen=True)
class Role:
    """One thing the bridge sends or reads.

    Attributes:
        name: role name (the mapping's key).
        command: the bridge sends it (else: feedback it reads).
        kind: ``value`` (a quantity), ``angle`` (wraps at a turn), ``enum`` (named states),
            ``flag`` (on / off).
        quantity: key of :data:`QUANTITIES`.
        required: a bench must have it.
        group: optional roles reported (and required) together.
        coverage: key of the limit its range must cover ('' : none).
        states: the states an enum role must name; ``optional_states`` those it may.
        linear: a speed at the wheel that may come as a linear speed (km/h, m/s).
        description: what it is (listings, docs).
    """

    name: str
    command: bool
    kind: str
    quantity: str
    required: bool
    group: str
    coverage: str
    description: str
    states: tuple[str, ...] = ()
    optional_states: tuple[str, ...] = ()
    linear: bool = False

    @property
    def si_unit(self) -> str:
        """The unit the bridge uses for it."""
        return QUANTITIES[self.quantity][0]


def _roles() -> dict[str, Role]:
    r: list[Role] = []

    def add(name: str, command: bool, kind: str, quantity: str, required: bool, group: str,
            coverage: str, description: str, **kw: Any) -> None:
        r.append(Role(name, command, kind, quantity, required, group, coverage, description,
                      **kw))

    add("torque_command", True, "value", "torque", True, "", "motor_torque",
        "motor torque reference (0 unless armed)")
    add("enable_request", True, "enum", "state", True, "", "",
        "the enable handshake: what to send when armed, disarmed, in e-stop",
        states=("armed", "disarmed"), optional_states=("estop",))
    add("estop_request", True, "flag", "state", False, "estop_request", "",
        "host e-stop bit in the command")
    for h in ("d5", "q5", "d7", "q7"):
        add(f"harmonic_voltage_{h}", True, "value", "voltage", False, "harmonic_voltage",
            "harmonic_voltage", f"{h} harmonic-frame voltage command (HCI)")
    add("heartbeat_state", True, "enum", "state", False, "heartbeat", "",
        "host heartbeat: the bridge's safety state",
        states=("disarmed", "armed", "estop", "fault"))
    add("heartbeat_estop", True, "flag", "state", False, "heartbeat", "", "host e-stop bit")
    add("dyn_load_torque", True, "value", "torque", False, "dyn_command", "wheel_torque",
        "dynamometer load torque, wheel side (both shafts)")
    add("dyn_speed_setpoint", True, "value", "speed", False, "dyn_command", "wheel_speed",
        "dynamometer wheel-speed set-point", linear=True)
    add("dyn_mode", True, "enum", "state", False, "dyn_mode", "",
        "dynamometer control mode", states=("off", "torque", "speed"))
    add("dyn_enable", True, "flag", "state", False, "dyn_enable", "", "dynamometer enable")
    add("motor_speed", False, "value", "speed", True, "", "motor_speed", "motor speed")
    add("motor_angle", False, "angle", "angle", False, "motor_angle", "",
        "mechanical rotor angle (wrapped)")
    add("torque_estimate", False, "value", "torque", True, "", "motor_torque",
        "the inverter's torque estimate")
    add("i_d", False, "value", "current", True, "", "current", "d-axis current")
    add("i_q", False, "value", "current", True, "", "current", "q-axis current")
    add("theta_e", False, "angle", "angle", False, "theta_e", "", "electrical angle (wrapped)")
    for h in ("d5", "q5", "d7", "q7"):
        add(f"harmonic_current_{h}", False, "value", "current", False, "harmonic_current",
            "harmonic_current", f"{h} harmonic-frame current (HCI)")
    for p in "abc":
        add(f"phase_current_{p}", False, "value", "current", False, "phase_current",
            "current", f"phase {p} current, one sample per frame")
    for k in range(BATCH_SAMPLES):
        for p in "abc":
            add(f"phase_batch_{p}_{k}", False, "value", "current", False,
                "phase_current_batch", "current", f"phase {p} current, sample {k} of the batch")
    add("phase_batch_sample_period", False, "value", "time_us", False, "phase_current_batch",
        "", "sample period of the batch (µs)")
    add("dc_bus_voltage", False, "value", "voltage", True, "", "dc_bus", "DC-bus voltage")
    add("inverter_temperature", False, "value", "temperature", False, "inverter_temperature",
        "", "inverter temperature (°C)")
    add("inverter_state", False, "enum", "state", True, "", "",
        "inverter state: which reported values mean ready, running, fault",
        states=("standby", "ready", "running", "fault"), optional_states=("init", "estop"))
    add("power_stage_on", False, "flag", "state", False, "power_stage_on", "",
        "the inverter's power stage is on")
    for f in MC_FAULTS:
        add(f"mc_fault_{f}", False, "flag", "state", False, "mc_faults", "",
            f"inverter fault: {f.replace('_', ' ')}")
    add("shaft_torque", False, "value", "torque", True, "", "wheel_torque",
        "half-shaft torque (total of both shafts)")
    add("wheel_speed", False, "value", "speed", True, "", "wheel_speed",
        "dynamometer (wheel) speed", linear=True)
    add("wheel_angle", False, "angle", "angle", False, "wheel_angle", "",
        "dynamometer (wheel) angle (wrapped)")
    add("dyn_state", False, "enum", "state", False, "dyn_state", "", "dynamometer state",
        states=("off", "ready", "torque_control", "speed_control", "fault"))
    for f in DYN_FAULTS:
        add(f"dyn_fault_{f}", False, "flag", "state", False, "dyn_faults", "",
            f"dynamometer fault: {f.replace('_', ' ')}")
    add("vehicle_speed", False, "value", "speed", False, "vehicle_sim", "wheel_speed",
        "the vehicle the dynamometer emulates, its speed at the wheel", linear=True)
    add("vehicle_angle", False, "angle", "angle", False, "vehicle_angle", "",
        "the emulated vehicle's angle at the wheel (wrapped)")
    add("road_load", False, "value", "torque", False, "road_load", "wheel_torque",
        "road-load torque the dynamometer applies (wheel side)")
    return {x.name: x for x in r}


MC_FAULTS = ("overcurrent", "overvoltage", "undervoltage", "overtemp", "overspeed",
             "position_sensor", "cmd_timeout", "cmd_crc")
DYN_FAULTS = ("overspeed", "overtorque", "cmd_timeout", "drive")
#: Every role, by name.
ROLES: Mapping[str, Role] = MappingProxyType(_roles())
HARMONIC_VOLTAGE_ROLES = tuple(f"harmonic_voltage_{h}" for h in ("d5", "q5", "d7", "q7"))
HARMONIC_CURRENT_ROLES = tuple(f"harmonic_current_{h}" for h in ("d5", "q5", "d7", "q7"))
PHASE_ROLES = tuple(f"phase_current_{p}" for p in "abc")
BATCH_ROLES = tuple(tuple(f"phase_batch_{p}_{k}" for p in "abc") for k in range(BATCH_SAMPLES))

#: What a bench without an optional group loses (said at start).
GROUP_NOTES = {
    "harmonic_voltage": "no harmonic-voltage command on this bench: HCI unavailable, the "
                        "controller runs PD (the bridge ignores the harmonic voltages)",
    "harmonic_current": "no harmonic-current feedback on this bench: /ieds/state carries NaN "
                        "for them (HCI cannot act)",
    "phase_current": "no single-sample phase-current message on this bench",
    "phase_current_batch": "no phase-current batch on this bench: no current_abc_batch "
                           "(no THD from the bag)",
    "motor_angle": "no motor angle on this bench: the motor position in /ieds/state is NaN",
    "theta_e": "no electrical angle on this bench: θe in /ieds/state is NaN",
    "wheel_angle": "no wheel angle on this bench: the wheel position in /ieds/state is NaN",
    "vehicle_sim": "no vehicle simulation on this bench: the vehicle joint is the wheel",
    "vehicle_angle": "no vehicle angle on this bench: the vehicle position in /ieds/state is "
                     "NaN",
    "road_load": "no road-load torque on this bench: the vehicle effort is NaN",
    "heartbeat": "no host heartbeat on this bench: the command's alive counter is the host's "
                 "only sign of life",
    "estop_request": "no e-stop bit in the command on this bench: e-stop sends the enable "
                     "request's e-stop (or disarmed) value",
    "dyn_mode": "no dynamometer mode on this bench: the dynamometer takes the mapped command",
    "dyn_enable": "no dynamometer enable on this bench",
    "dyn_state": "no dynamometer state on this bench: only its fault bits (if any) are watched",
    "mc_faults": "no inverter fault bits on this bench: faults are seen by the inverter state",
    "dyn_faults": "no dynamometer fault bits on this bench",
    "power_stage_on": "no power-stage flag on this bench",
    "inverter_temperature": "no inverter temperature on this bench",
    "dyn_load_torque": "no dynamometer load-torque command on this bench: "
                       "/ieds/bench/load_torque is ignored (speed mode only)",
    "dyn_speed_setpoint": "no dynamometer speed set-point on this bench: torque mode only",
}


def group_notes(absent: set[str], off_bus: Mapping[str, Iterable[str]] | None = None
                ) -> tuple[str, ...]:
    """What a bench lacks, one line per absent optional group (:data:`GROUP_NOTES`), in the
    role table's order; a group mapped to a message that is not on the bus names it
    (``off_bus``: group -> messages). A group that says nothing new beside another absent one
    is left out (the vehicle angle without a vehicle simulation, the single-sample phase
    current beside a phase-current batch)."""
    off_bus = off_bus or {}
    skip = set()
    if "vehicle_sim" in absent:
        skip.add("vehicle_angle")
    if "phase_current_batch" not in absent:
        skip.add("phase_current")
    order = [*dict.fromkeys(r.group for r in ROLES.values() if r.group), "dyn_load_torque",
             "dyn_speed_setpoint"]
    out = []
    for group in order:
        if group not in absent or group in skip:
            continue
        note = GROUP_NOTES.get(group)
        if note is None:
            continue
        msgs = sorted(set(off_bus.get(group, ())))
        out.append(note + (f" (mapped, but {', '.join(msgs)} "
                           f"{'is' if len(msgs) == 1 else 'are'} not on the bus)" if msgs
                           else ""))
    return tuple(out)


@dataclass(frozen=True)
class Binding:
    """Where one role lives on the bench.

    Attributes:
        role: the role.
        message: the DBC message.
        signal: the DBC signal.
        factor: SI value per DBC physical value (the sign included).
        offset: SI value at DBC physical value 0.
        dbc_unit: the unit the conversion started from (the DBC's or the mapping's).
        values: raw value of each state (enum roles) or of ``on``/``off`` (flags).
        mux_value: the multiplexer value of the signal's page (None: not multiplexed).
    """

    role: str
    message: str
    signal: str
    factor: float = 1.0
    offset: float = 0.0
    dbc_unit: str = ""
    values: Mapping[str, int] = field(default_factory=dict)
    mux_value: int | None = None

    def state_of(self, value: float) -> str | None:
        """The state name of a received (physical = raw for enum signals) value."""
        raw = int(round(value))
        for name, v in self.values.items():
            if v == raw:
                return name
        return None

    def describe(self) -> str:
        """``MESSAGE.SIGNAL`` (with the page of a multiplexed signal)."""
        page = f" (page {self.mux_value})" if self.mux_value is not None else ""
        return f"{self.message}.{self.signal}{page}"


@dataclass(frozen=True)
class BenchMap:
    """A resolved mapping (module docstring).

    Attributes:
        specs: every message of the DBC with its protection, signals in SI units where a role
            converts them.
        bindings: the mapped roles.
        host_node: the DBC node of the bridge.
        limits: the bench's limits (:data:`DEFAULT_LIMITS` keys).
        fixed: constant value of signals no role serves, by message (physical, DBC units).
        notes: what the bench lacks, one line per optional group (:func:`group_notes`).
        absent: the optional groups (and dynamometer commands) it lacks.
        required_protection: minimum protection of the command messages.
        source: where the mapping came from (file or ``inline``).
        batch_sample_period_us: the phase-current batch's sample period when the bench states
            it instead of sending it (None: a signal carries it, or no batch) [µs].
    """

    specs: Mapping[str, MessageSpec]
    bindings: Mapping[str, Binding]
    host_node: str
    limits: Mapping[str, float]
    fixed: Mapping[str, Mapping[str, float]]
    notes: tuple[str, ...]
    required_protection: str
    source: str
    batch_sample_period_us: float | None = None
    absent: frozenset[str] = frozenset()

    def has(self, role: str) -> bool:
        """The bench has ``role``."""
        return role in self.bindings

    def has_all(self, roles: Iterable[str]) -> bool:
        """The bench has every role of ``roles``."""
        return all(r in self.bindings for r in roles)

    def binding(self, role: str) -> Binding:
        """The binding of ``role`` (MappingError naming it if the bench lacks it)."""
        try:
            return self.bindings[role]
        except KeyError:
            raise MappingError(f"role {role}: not mapped on this bench ({self.source})") from None

    def message_of(self, role: str) -> str | None:
        """The message carrying ``role`` (None: not on this bench)."""
        b = self.bindings.get(role)
        return None if b is None else b.message

    def roles_in(self, message: str) -> tuple[Binding, ...]:
        """The bindings of ``message``'s signals, in role-table order."""
        return tuple(b for b in self.bindings.values() if b.message == message)

    def messages_of(self, roles: Iterable[str]) -> tuple[str, ...]:
        """The messages carrying any of ``roles``, each once, in the order of ``roles``."""
        out: list[str] = []
        for r in roles:
            m = self.message_of(r)
            if m is not None and m not in out:
                out.append(m)
        return tuple(out)

    def role_range(self, role: str) -> tuple[float, float]:
        """The SI range of ``role``'s signal."""
        b = self.binding(role)
        return self.specs[b.message].signal(b.signal).physical_range


def latest_value(bindings: Mapping[str, Binding], role: str,
                 latest: Mapping[str, Mapping[str, float]]) -> float | None:
    """The newest value of ``role`` [SI], looked up in ``latest`` (the newest signals of each
    message): how the bridge core reads its feedback and the emulator its commands.

    Returns:
        The value, or None where the bench lacks the role, no frame of its message has come,
        or the frames that came lack its signal (a page of a multiplexed message not yet).
    """
    b = bindings.get(role)
    if b is None:
        return None
    values = latest.get(b.message)
    if values is None:
        return None
    return values.get(b.signal)


# ---- resolving ---------------------------------------------------------------------------------

_TOP_KEYS = {"host_node", "limits", "protection", "roles", "fixed", "description"}
_PROTECTION_KEYS = {"required", "default", "messages"}
_ROLE_KEYS = {"message", "signal", "unit", "factor", "offset", "sign", "values", "full_scale"}
_BATCH_KEYS = {"message", "samples", "unit", "factor", "sign", "sample_period",
               "sample_period_us"}


def _norm_unit(unit: str) -> str:
    return unit.strip().lower().replace(" ", "")


def _mapping(value: Any, where: str) -> Mapping[str, Any]:
    if value is None:
        return {}
    if not isinstance(value, Mapping):
        raise MappingError(f"{where} = {value!r}: must be a mapping")
    return value


def _refuse_unknown(raw: Mapping[str, Any], allowed: set[str], where: str) -> None:
    extra = set(raw) - allowed
    if extra:
        raise MappingError(f"{where}.{sorted(extra)[0]}: unknown key (allowed: "
                           f"{', '.join(sorted(allowed))})")


def _number(value: Any, where: str) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(
            value):
        raise MappingError(f"{where} = {value!r}: must be a finite number")
    return float(value)


class _Resolver:
    """One resolution of a raw mapping against a DBC (:func:`resolve_mapping`)."""

    def __init__(self, raw: Mapping[str, Any], db: Database, *, gear_ratio: float,
                 wheel_radius_m: float | None, source: str) -> None:
        self.raw = raw
        self.db = db
        self.msgs: dict[str, Message] = {m.name: m for m in db.messages}
        self.gear_ratio = gear_ratio
        self.wheel_radius_m = wheel_radius_m
        self.source = source
        self.batch_period_us: float | None = None

    def _message(self, name: Any, where: str) -> Message:
        if not isinstance(name, str) or name not in self.msgs:
            raise MappingError(f"{where}: message {name!r} is not in the DBC (has: "
                               f"{', '.join(self.msgs)})")
        return self.msgs[name]

    def _dbc_signal(self, msg: Message, name: Any, where: str) -> Any:
        for s in msg.signals:
            if s.name == name:
                return s
        raise MappingError(f"{where}: message {msg.name} has no signal {name!r} (has: "
                           f"{', '.join(s.name for s in msg.signals)})")

    # ---- protection -------------------------------------------------------------------------

    def protections(self, used: set[str]) -> tuple[dict[str, Protection], str]:
        raw = _mapping(self.raw.get("protection"), "protection")
        _refuse_unknown(raw, _PROTECTION_KEYS, "protection")
        required = raw.get("required", "counter_and_checksum")
        if required not in REQUIRED_PROTECTION:
            raise MappingError(f"protection.required = {required!r}: must be one of "
                               f"{', '.join(REQUIRED_PROTECTION)}")
        default = _mapping(raw.get("default"), "protection.default")
        per = _mapping(raw.get("messages"), "protection.messages")
        for name in per:
            self._message(name, f"protection.messages.{name}")
        out: dict[str, Protection] = {}
        for name in self.msgs:
            if name in per:
                spec = per[name]
                where = f"protection.messages.{name}"
            elif name in used and default:
                spec, where = default, "protection.default"
            else:
                continue
            out[name] = self._protection(self.msgs[name], _mapping(spec, where), where)
        return out, str(required)

    def _protection(self, msg: Message, raw: Mapping[str, Any], where: str) -> Protection:
        _refuse_unknown(raw, {"counter", "checksum"}, where)
        counter = _mapping(raw.get("counter"), f"{where}.counter")
        checksum = _mapping(raw.get("checksum"), f"{where}.checksum")
        ctr_name, modulo = None, 16
        chk_name, chk_byte, chk = None, -1, Checksum()
        if checksum:
            if "signal" not in checksum:
                raise MappingError(f"{where}.checksum: needs signal (and algorithm)")
            sig = self._dbc_signal(msg, checksum["signal"], f"{where}.checksum")
            try:
                chk = checksum_from_mapping({k: v for k, v in checksum.items() if k != "signal"},
                                            frame_id=msg.frame_id, where=f"{where}.checksum")
            except DbcError as exc:
                raise MappingError(f"message {msg.name}: {exc}") from None
            byte = checksum_byte_of(msg, sig)
            if byte is None:
                raise MappingError(f"{where}.checksum: signal {msg.name}.{sig.name} must be an "
                                   f"unsigned 8-bit signal filling one byte, got start "
                                   f"{sig.start}, {sig.length} bits")
            if chk.kind != "none":
                chk_name, chk_byte = sig.name, byte
        if counter:
            if "signal" not in counter:
                raise MappingError(f"{where}.counter: needs signal (and width)")
            sig = self._dbc_signal(msg, counter["signal"], f"{where}.counter")
            width = counter.get("width", sig.length)
            if isinstance(width, bool) or not isinstance(width, int) or width != sig.length:
                raise MappingError(f"{where}.counter: width {width!r} but {msg.name}."
                                   f"{sig.name} has {sig.length} bits")
            if sig.is_signed or sig.is_float or not 2 <= sig.length <= 16:
                raise MappingError(f"{where}.counter: {msg.name}.{sig.name} must be an "
                                   f"unsigned integer of 2..16 bits")
            if sig.multiplexer_ids is not None:
                raise MappingError(f"{where}.counter: {msg.name}.{sig.name} is multiplexed")
            ctr_name, modulo = sig.name, 1 << sig.length
            if chk.algorithm == "e2e_p01":
                if sig.length != 4:
                    raise MappingError(f"{where}: e2e_p01 needs a 4-bit counter, "
                                       f"{msg.name}.{sig.name} has {sig.length} bits")
                modulo = E2E_P01_COUNTER_MODULO
        elif chk.algorithm == "e2e_p01":
            raise MappingError(f"{where}: e2e_p01 needs its 4-bit alive counter (counter:)")
        return Protection(ctr_name, modulo, chk_name, chk_byte, chk)

    # ---- roles ------------------------------------------------------------------------------

    def role_entries(self) -> dict[str, Mapping[str, Any]]:
        """The raw role entries, the batch shorthand expanded."""
        roles = _mapping(self.raw.get("roles"), "roles")
        out: dict[str, Mapping[str, Any]] = {}
        for name, entry in roles.items():
            if name == "phase_current_batch":
                out.update(self._batch(_mapping(entry, "roles.phase_current_batch")))
                continue
            if name not in ROLES:
                known = [r for r in ROLES if not r.startswith("phase_batch")]
                raise MappingError(f"roles.{name}: unknown role (roles: {', '.join(known)}, "
                                   f"phase_current_batch)")
            if ROLES[name].group == "phase_current_batch":
                raise MappingError(f"roles.{name}: give the batch as roles.phase_current_batch")
            out[name] = _mapping(entry, f"roles.{name}")
        return out

    def _batch(self, raw: Mapping[str, Any]) -> dict[str, Mapping[str, Any]]:
        where = "roles.phase_current_batch"
        _refuse_unknown(raw, _BATCH_KEYS, where)
        samples = raw.get("samples")
        if not isinstance(samples, list) or len(samples) != BATCH_SAMPLES or not all(
                isinstance(s, list) and len(s) == 3 for s in samples):
            raise MappingError(f"{where}.samples: must list {BATCH_SAMPLES} samples of three "
                               f"signals [a, b, c], oldest first")
        common = {k: raw[k] for k in ("message", "unit", "factor", "sign") if k in raw}
        out: dict[str, Mapping[str, Any]] = {}
        for k, trio in enumerate(samples):
            for p, sig in zip("abc", trio, strict=True):
                out[f"phase_batch_{p}_{k}"] = {**common, "signal": sig}
        if "sample_period" in raw:
            out["phase_batch_sample_period"] = {"message": raw.get("message"),
                                                **_mapping(raw["sample_period"],
                                                           f"{where}.sample_period")}
        elif "sample_period_us" not in raw:
            raise MappingError(f"{where}: needs sample_period (a signal) or sample_period_us")
        else:
            self.batch_period_us = _number(raw["sample_period_us"], f"{where}.sample_period_us")
        return out

    def conversion(self, role: Role, entry: Mapping[str, Any], sig: SignalSpec,
                   where: str) -> tuple[float, float, str]:
        """(factor, offset, unit it started from) to the role's SI unit."""
        sign = entry.get("sign", 1)
        if sign not in (1, -1) or isinstance(sign, bool):
            raise MappingError(f"{where}: sign = {sign!r}: must be 1 or -1")
        if "factor" in entry:
            factor = _number(entry["factor"], f"{where}.factor")
            offset = _number(entry.get("offset", 0.0), f"{where}.offset")
            if factor == 0.0:
                raise MappingError(f"{where}.factor: must not be 0")
            return sign * factor, sign * offset, entry.get("unit", sig.unit) or "(factor)"
        if "offset" in entry:
            raise MappingError(f"{where}.offset: only together with factor")
        unit = entry.get("unit", sig.unit)
        if not isinstance(unit, str):
            raise MappingError(f"{where}.unit = {unit!r}: must be a unit string")
        si, table = QUANTITIES[role.quantity]
        key = _norm_unit(unit)
        if key == "%":
            if "full_scale" not in entry:
                raise MappingError(f"{where}: unit '%' needs full_scale (the SI value of "
                                   f"100 %, in {si})")
            return sign * _number(entry["full_scale"], f"{where}.full_scale") / 100.0, 0.0, unit
        if "full_scale" in entry:
            raise MappingError(f"{where}.full_scale: only with unit '%'")
        if key in table:
            return sign * table[key], 0.0, unit
        if role.linear and key in LINEAR_SPEED:
            r = self.wheel_radius_m
            if r is None:
                raise MappingError(f"{where}: unit {unit!r} is a linear speed: the bench "
                                   f"profile needs drivetrain.wheel_radius_m to turn it into "
                                   f"the wheel speed in rad/s")
            return sign * LINEAR_SPEED[key] / r, 0.0, unit
        if key == "k" and role.quantity == "temperature":
            return sign * 1.0, sign * -273.15, unit
        accepted = sorted({u for u in table if u} | (set(LINEAR_SPEED) if role.linear else set()))
        raise MappingError(
            f"{where}: unit {unit!r} of {sig.name} does not convert to {si or 'a state'} "
            f"(accepted: {', '.join(accepted) or 'none'}, '%' with full_scale; or give "
            f"factor: SI per DBC unit)")

    def values(self, role: Role, entry: Mapping[str, Any], sig: SignalSpec, where: str
               ) -> dict[str, int]:
        raw = entry.get("values")
        if role.kind == "flag":
            given = _mapping(raw, f"{where}.values") if raw is not None else {"on": 1, "off": 0}
            names: tuple[str, ...] = ("on", "off")
            needed: tuple[str, ...] = names
        else:
            if raw is None:
                raise MappingError(f"{where}: an enum role needs values: the raw value of "
                                   f"{', '.join(role.states)}"
                                   + (f" (optional: {', '.join(role.optional_states)})"
                                      if role.optional_states else ""))
            given = _mapping(raw, f"{where}.values")
            names = role.states + role.optional_states
            needed = role.states
        # YAML 1.1 reads the keys on / off as booleans
        given = {({True: "on", False: "off"}[k] if isinstance(k, bool) else k): v
                 for k, v in given.items()}
        extra = set(given) - set(names)
        if extra:
            raise MappingError(f"{where}.values.{sorted(extra)[0]}: not a state of "
                               f"{role.name} ({', '.join(names)})")
        missing = [n for n in needed if n not in given]
        if missing:
            raise MappingError(f"{where}.values: {', '.join(missing)} missing (states of "
                               f"{role.name}: {', '.join(needed)})")
        labels = {label: rv for rv, label in sig.choices}
        out: dict[str, int] = {}
        for name, v in given.items():
            if isinstance(v, str):
                if v not in labels:
                    raise MappingError(f"{where}.values.{name} = {v!r}: not a value label of "
                                       f"{sig.name} ({', '.join(labels) or 'none'})")
                v = labels[v]
            if isinstance(v, bool) or not isinstance(v, int) or not (
                    sig.raw_min <= v <= sig.raw_max):
                raise MappingError(f"{where}.values.{name} = {v!r}: must be a raw value "
                                   f"{sig.raw_min}..{sig.raw_max} of {sig.name}")
            out[name] = int(v)
        return out

    def coverage(self, role: Role, sig: SignalSpec, factor: float, offset: float,
                 limits: Mapping[str, float], where: str) -> None:
        conv = sig.converted(factor, offset, role.si_unit)
        if role.kind == "angle":
            span = (sig.raw_max - sig.raw_min + 1) * abs(conv.scale)
            if sig.float_bits or abs(span - TWO_PI) > 0.5 * abs(conv.scale) + 1e-9:
                raise MappingError(
                    f"{where}: {sig.name} spans {span:.6g} rad, not one turn (2π): an angle "
                    f"wraps at its range, which must be [0, 360°) or [0, 2π)")
            return
        if not role.coverage:
            return
        key, how, symmetric = _COVERAGE[role.coverage]
        limit = limits[key]
        need = limit * {"1": 1.0, "gear_ratio": self.gear_ratio, "rpm": RPM,
                        "rpm/gear_ratio": RPM / self.gear_ratio}[how]
        lo, hi = conv.minimum, conv.maximum
        step = conv.resolution
        want_lo = -need if symmetric else 0.0
        if lo > want_lo + step + 1e-9 * need or hi < need - step - 1e-9 * need:
            si = role.si_unit
            ratio = f" x gear ratio {self.gear_ratio:g}" if "gear" in how else ""
            raise MappingError(
                f"{where}: {sig.name} covers [{lo:.6g}, {hi:.6g}] {si}, too narrow for the "
                f"bench's {'±' if symmetric else '0..'}{need:.6g} {si} (limits.{key} = "
                f"{limit:g}{ratio}); widen the signal or lower limits.{key}")


def resolve_mapping(raw: Mapping[str, Any], db: Database, *, gear_ratio: float = 8.5,
                    wheel_radius_m: float | None = None, source: str = "inline") -> BenchMap:
    """Check a mapping against its DBC and resolve it (module docstring).

    Args:
        raw: the mapping (the YAML document or the profile's inline section).
        db: the DBC (:func:`~ieds_bench_bridge.can.dbc.load_dbc` without the shipped DBC's
            rules).
        gear_ratio: the drivetrain's ratio (wheel-side limits).
        wheel_radius_m: the wheel radius (linear speeds at the wheel) [m].
        source: where it came from (errors and notes).

    Returns:
        The resolved map.

    Raises:
        MappingError: what is wrong, naming the role, message and signal.
    """
    if not isinstance(raw, Mapping):
        raise MappingError(f"{source}: the mapping must be a mapping, got {type(raw).__name__}")
    _refuse_unknown(raw, _TOP_KEYS, "mapping")
    res = _Resolver(raw, db, gear_ratio=gear_ratio, wheel_radius_m=wheel_radius_m,
                    source=source)
    limits = dict(DEFAULT_LIMITS)
    for key, value in _mapping(raw.get("limits"), "limits").items():
        if key not in DEFAULT_LIMITS:
            raise MappingError(f"limits.{key}: unknown limit (limits: "
                               f"{', '.join(DEFAULT_LIMITS)})")
        limits[key] = _number(value, f"limits.{key}")
        if limits[key] <= 0:
            raise MappingError(f"limits.{key} = {value!r}: must be > 0")
    entries = res.role_entries()
    for name, entry in entries.items():
        where = f"roles.{name}"
        allowed = _ROLE_KEYS
        _refuse_unknown(entry, allowed, where)
        for key in ("message", "signal"):
            if key not in entry:
                raise MappingError(f"{where}: needs {key}")
    used = {str(e["message"]) for e in entries.values()}
    for name, entry in entries.items():
        res._message(entry["message"], f"roles.{name}")
    protections, required = res.protections(used)
    host = raw.get("host_node")
    if host is None:
        tq = entries.get("torque_command")
        senders = res.msgs[str(tq["message"])].senders if tq is not None else []
        host = senders[0] if senders else "HOST"
    nodes = {n.name for n in db.nodes}
    if not isinstance(host, str) or (nodes and host not in nodes):
        raise MappingError(f"host_node = {host!r}: not a node of the DBC (nodes: "
                           f"{', '.join(sorted(nodes))})")
    try:
        dbc_specs = message_specs(db, protections=protections, host_node=host)
    except DbcError as exc:
        raise MappingError(f"{source}: {exc}") from None
    bindings: dict[str, Binding] = {}
    conversions: dict[tuple[str, str], tuple[float, float, str, bool]] = {}
    for name in ROLES:                               # role-table order
        if name not in entries:
            continue
        entry = entries[name]
        role = ROLES[name]
        where = f"role {name} -> {entry['message']}.{entry['signal']}"
        msg = res.msgs[str(entry["message"])]
        spec = dbc_specs[msg.name]
        prot = spec.protection
        if entry["signal"] in prot.signals:
            raise MappingError(f"{where}: the signal is the message's alive counter or "
                               f"checksum (protection)")
        res._dbc_signal(msg, entry["signal"], where)
        sig = spec.signal(str(entry["signal"]))
        if sig.name == spec.mux_selector:
            raise MappingError(f"{where}: the signal is the message's multiplexer")
        if role.command != spec.is_command:
            who = "the bridge sends" if role.command else "the bridge receives"
            raise MappingError(
                f"{where}: {role.name} is a {'command' if role.command else 'feedback'} role, "
                f"but {msg.name} is sent by {spec.sender or 'nobody'} (host node {host}): "
                f"map it to a message {who}")
        if role.command and spec.mux_selector is not None:
            raise MappingError(f"{where}: command messages cannot be multiplexed here")
        values: dict[str, int] = {}
        if role.kind in ("enum", "flag"):
            values = res.values(role, entry, sig, where)
            factor, offset, unit = 1.0, 0.0, sig.unit
            for key in ("unit", "factor", "offset", "sign", "full_scale"):
                if key in entry:
                    raise MappingError(f"{where}.{key}: a {role.kind} role has raw values, "
                                       f"no unit")
            if sig.float_bits:
                raise MappingError(f"{where}: a {role.kind} role needs an integer signal")
        else:
            if "values" in entry:
                raise MappingError(f"{where}.values: only for state and flag roles")
            factor, offset, unit = res.conversion(role, entry, sig, where)
            res.coverage(role, sig, factor, offset, limits, where)
        key2 = (msg.name, sig.name)
        if key2 in conversions:
            other = next(b.role for b in bindings.values()
                         if (b.message, b.signal) == key2)
            raise MappingError(f"{where}: the signal already serves role {other}")
        conversions[key2] = (factor, offset, role.si_unit if role.kind in ("value", "angle")
                             else sig.unit, role.kind == "angle")
        bindings[name] = Binding(name, msg.name, sig.name, factor, offset, unit,
                                 MappingProxyType(values), sig.mux_value)
    # required roles, groups, the dynamometer command
    for role in ROLES.values():
        if role.required and role.name not in bindings:
            raise MappingError(f"role {role.name}: not mapped ({role.description}); every "
                               f"bench needs it")
    if not ({"dyn_load_torque", "dyn_speed_setpoint"} & set(bindings)):
        raise MappingError("role dyn_load_torque or dyn_speed_setpoint: neither is mapped; "
                           "the bridge needs a dynamometer load or speed command")
    groups: dict[str, list[str]] = {}
    for role in ROLES.values():
        if role.group:
            groups.setdefault(role.group, []).append(role.name)
    absent: set[str] = set()
    for group, members in groups.items():
        have = [m for m in members if m in bindings]
        if group == "phase_current_batch" and res.batch_period_us is not None:
            members = [m for m in members if m != "phase_batch_sample_period"]
        if group == "dyn_command":
            continue
        if have and len(have) < len(members):
            missing = [m for m in members if m not in bindings]
            raise MappingError(f"roles {', '.join(missing)}: missing; group {group} is mapped "
                               f"in part ({', '.join(have)})")
        if not have:
            absent.add(group)
    for dyn in ("dyn_load_torque", "dyn_speed_setpoint"):
        if dyn not in bindings:
            absent.add(dyn)
    notes = group_notes(absent)
    # protection of the commands
    for name, spec in dbc_specs.items():
        if not spec.is_command or name not in used:
            continue
        prot = spec.protection
        carried = ", ".join(b.role for b in bindings.values() if b.message == name)
        if required != "none" and prot.counter is None:
            raise MappingError(f"message {name} (roles {carried}): command without an alive "
                               f"counter; protection.required is {required}")
        if required == "counter_and_checksum" and prot.checksum_signal is None:
            raise MappingError(f"message {name} (roles {carried}): command without a "
                               f"checksum; protection.required is {required}")
    # fixed values
    fixed: dict[str, dict[str, float]] = {}
    for mname, sigs in _mapping(raw.get("fixed"), "fixed").items():
        msg = res._message(mname, f"fixed.{mname}")
        for sname, value in _mapping(sigs, f"fixed.{mname}").items():
            res._dbc_signal(msg, sname, f"fixed.{mname}")
            if (mname, sname) in conversions:
                raise MappingError(f"fixed.{mname}.{sname}: the signal serves a role")
            fixed.setdefault(mname, {})[sname] = _number(value, f"fixed.{mname}.{sname}")
    # the specs in SI units
    specs: dict[str, MessageSpec] = {}
    for name, spec in dbc_specs.items():
        sigs = []
        for sig in spec.signals:
            conv = conversions.get((name, sig.name))
            if conv is not None:
                factor, offset, unit, angle = conv
                if (factor, offset) != (1.0, 0.0):     # else the DBC's value and unit
                    sig = sig.converted(factor, offset, unit)
                if angle and not sig.wraps:
                    sig = dataclasses.replace(sig, wraps=True)
            sigs.append(sig)
        specs[name] = dataclasses.replace(spec, signals=tuple(sigs))
    return BenchMap(
        specs=MappingProxyType(specs), bindings=MappingProxyType(bindings), host_node=host,
        limits=MappingProxyType(limits),
        fixed=MappingProxyType({k: MappingProxyType(v) for k, v in fixed.items()}),
        notes=tuple(notes), required_protection=required, source=source,
        batch_sample_period_us=res.batch_period_us, absent=frozenset(absent))


__all__ = [
    "BATCH_ROLES", "BATCH_SAMPLES", "DEFAULT_LIMITS", "DYN_FAULTS",
    "HARMONIC_CURRENT_ROLES", "HARMONIC_VOLTAGE_ROLES", "MC_FAULTS", "PHASE_ROLES",
    "QUANTITIES", "ROLES", "BenchMap", "Binding", "Role", "group_notes", "resolve_mapping",
]

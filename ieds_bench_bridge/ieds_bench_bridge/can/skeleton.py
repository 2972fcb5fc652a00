"""A vendor DBC described, and a skeleton mapping guessed from it: the first step of bringing
your own bench (``ieds can-map DBC``, docs/can.md). No bus, no ROS.

:func:`describe` lists every message (id, length, CAN FD, cycle time, sender) and signal (bits,
byte order, scale, offset, range, unit, multiplexing). :func:`skeleton` guesses, from the units
and the names, the host node, each message's alive counter and checksum signal and the roles a
signal may serve, and writes a mapping (YAML text) with every guess marked ``# guess`` and every
required role it could not place left to fill (``# required: fill in``); the checksum algorithm
is never guessed. ``ieds can-map --check PROFILE`` then validates the result
(:func:`~ieds_bench_bridge.can.mapping.resolve_mapping`, at profile load).
"""
from __future__ import annotations

import re
from collections.abc import Iterable
from dataclasses import dataclass

from cantools.database.can import Database, Message, Signal

from ieds_bench_bridge.can.mapping import DYN_FAULTS, MC_FAULTS, QUANTITIES, ROLES, _norm_unit

_COUNTER = re.compile(r"(counter|ctr|alive|cnt|rolling|seq|rc)$", re.I)
_CHECKSUM = re.compile(r"(crc|chks|checksum|chksum|chk|cksum)", re.I)
_COMMAND = re.compile(r"(cmd|command|req|request|ctrl|control|set|ref)", re.I)


def _unit_quantity(unit: str) -> str | None:
    key = _norm_unit(unit)
    for quantity, (_, table) in QUANTITIES.items():
        if key and key in table:
            return quantity
    if key in ("km/h", "kph", "m/s"):
        return "speed"
    return None


def _id_text(msg: Message) -> str:
    return f"0x{msg.frame_id:08X}x" if msg.is_extended_frame else f"0x{msg.frame_id:03X}"


def describe(db: Database) -> str:
    """Every message and signal of ``db`` as a text listing."""
    out: list[str] = []
    for msg in db.messages:
        cycle = f"{msg.cycle_time} ms" if msg.cycle_time else "no cycle time"
        out.append(f"{msg.name}  {_id_text(msg)}  {msg.length} B"
                   f"{'  CAN FD' if msg.is_fd else ''}  {cycle}  sender "
                   f"{', '.join(msg.senders) or '?'}")
        for s in msg.signals:
            order = "Motorola" if s.byte_order == "big_endian" else "Intel"
            kind = ("float" if s.is_float else "signed" if s.is_signed else "unsigned")
            rng = (f"[{s.minimum:g} .. {s.maximum:g}]" if s.minimum is not None
                   and s.maximum is not None else "[no range]")
            mux = (" multiplexer" if s.is_multiplexer else
                   f" page {list(s.multiplexer_ids)}" if s.multiplexer_ids else "")
            choices = (" {" + ", ".join(f"{k}: {v}" for k, v in s.choices.items()) + "}"
                       if s.choices else "")
            out.append(f"    {s.name:<24} {s.start:>3}|{s.length:<2} {order:<8} {kind:<8} "
                       f"x{s.scale:g} {s.offset:+g} {rng} {s.unit or '-'}{mux}{choices}")
    return "\n".join(out)


@dataclass(frozen=True)
class Guess:
    """One guessed role: where, and why."""

    role: str
    message: str
    signal: str
    why: str
    values: dict[str, str | int] | None = None


def guess_host(db: Database) -> str | None:
    """The node that sends the most command-like messages (names with cmd, req, ctrl...)."""
    score: dict[str, int] = {}
    for msg in db.messages:
        for node in msg.senders:
            hits = int(bool(_COMMAND.search(msg.name))) + sum(
                bool(_COMMAND.search(s.name)) for s in msg.signals)
            score[node] = score.get(node, 0) + hits
    if not score:
        return None
    best = max(score, key=lambda n: score[n])
    return best if score[best] > 0 else None


def _tail(name: str) -> str:
    """The last word of a signal name (``InvCtrl_Alive`` -> ``Alive``): vendors prefix the
    message's name, which may itself contain ``Ctrl`` or ``Cnt``."""
    return re.split(r"[_.]", name)[-1]


def _protection(msg: Message) -> tuple[Signal | None, Signal | None]:
    checksum = next((s for s in msg.signals if _CHECKSUM.search(_tail(s.name))
                     and s.length == 8 and not s.is_signed), None)
    counter = next((s for s in msg.signals if _COUNTER.search(_tail(s.name))
                    and s is not checksum and not s.is_signed and not s.is_float
                    and 2 <= s.length <= 8), None)
    return counter, checksum


_STATE_WORDS = {
    "enable_request": {"armed": ("TORQUE", "RUN", "ENABLE", "DRIVE", "ON"),
                       "disarmed": ("STANDBY", "READY", "IDLE", "DISABLE"),
                       "estop": ("OFF", "ESTOP", "EMERGENCY", "SAFE")},
    "inverter_state": {"init": ("INIT", "OFF", "BOOT"),
                       "standby": ("STANDBY", "PRECHARGE", "IDLE"),
                       "ready": ("READY",), "running": ("RUN", "TORQUE", "OPERATION"),
                       "fault": ("FAULT", "ERROR", "FAIL"),
                       "estop": ("ESTOP", "EMERGENCY")},
    "dyn_state": {"off": ("OFF",), "ready": ("READY", "IDLE"),
                  "torque_control": ("TORQUE",), "speed_control": ("SPEED",),
                  "fault": ("FAULT", "ERROR")},
    "dyn_mode": {"off": ("OFF", "IDLE"), "torque": ("TORQUE",), "speed": ("SPEED",)},
    "heartbeat_state": {"disarmed": ("IDLE", "DISARM", "STANDBY"),
                        "armed": ("ACTIVE", "ARM", "RUN"), "estop": ("ESTOP", "EMERGENCY"),
                        "fault": ("FAULT", "ERROR")},
}


def _values(role: str, sig: Signal) -> dict[str, str | int] | None:
    if role == "enable_request" and sig.length == 1 and not sig.choices:
        return {"armed": 1, "disarmed": 0}
    words = _STATE_WORDS.get(role)
    if not words or not sig.choices:
        return None
    labels = [str(v) for v in sig.choices.values()]
    out: dict[str, str | int] = {}
    for state, keys in words.items():
        for key in keys:
            hit = next((lab for lab in labels if key in lab.upper() and lab not in
                        out.values()), None)
            if hit is not None:
                out[state] = hit
                break
    return out


_Role = tuple[str, str]
#: Feedback quantities whose role is told by where the value comes from: a name pattern of a
#: role of its own first, then the dynamometer's role (a signal of the dynamometer's node, or
#: a name pattern), else the inverter's role. Roles are (role, why).
_BY_SOURCE: dict[str, tuple[tuple[str, _Role], tuple[str, _Role], _Role]] = {
    "torque": ((r"(road|load)", ("road_load", "a load torque")),
               (r"(shaft|flange)", ("shaft_torque", "a torque from the dynamometer")),
               ("torque_estimate", "a torque from the inverter")),
    "angle": ((r"(theta|elec|the)", ("theta_e", "an electrical angle")),
              (r"(whl|wheel)", ("wheel_angle", "an angle from the dynamometer")),
              ("motor_angle", "a rotor angle")),
}


def _role_for(msg: Message, sig: Signal, command: bool, dyno: bool) -> tuple[str, str] | None:
    """(role, why) for one signal, or None."""
    name = sig.name.lower()
    stripped = re.sub(r"_(a|v|nm|rad|radps|rpm|deg|c|us)$", "", name)
    if "_" in stripped:            # i_d_a -> i_d (the unit's suffix), but Ph_A stays
        name = stripped
    q = _unit_quantity(sig.unit or "")
    harm = re.search(r"([dq])[_]?(5|7)", name)
    if command:
        if q == "torque":
            return ("dyn_load_torque", "a torque the host sends the dynamometer") if dyno else (
                "torque_command", "a torque the host sends")
        if q == "speed":
            return "dyn_speed_setpoint", "a speed the host sends"
        if q == "voltage" and harm:
            return f"harmonic_voltage_{harm.group(1)}{harm.group(2)}", "a d/q 5/7 voltage"
        if sig.choices and re.search(r"(mode|state)", name):
            if dyno:
                return "dyn_mode", "the dynamometer's mode"
            if re.search(r"(alive|hb|heart|host)", msg.name.lower() + name):
                return "heartbeat_state", "the host state"
            return "enable_request", "a mode request with labels"
        if sig.length == 1 and re.search(r"(estop|e_stop|emerg)", name):
            return ("heartbeat_estop" if re.search(r"(alive|hb|heart)", msg.name.lower())
                    else "estop_request"), "an e-stop bit"
        if sig.length == 1 and re.search(r"(enable|en$)", name):
            return ("dyn_enable", "an enable bit") if dyno else (
                "enable_request", "an enable bit (1 armed, 0 disarmed)")
        return None
    if q == "speed":
        if re.search(r"(veh|vehicle)", name) or _norm_unit(sig.unit or "") in ("km/h", "kph"):
            return "vehicle_speed", "a vehicle speed"
        if dyno or re.search(r"(whl|wheel|dyn)", name):
            return "wheel_speed", "a speed from the dynamometer"
        return "motor_speed", "a speed from the inverter"
    rule = None if q is None else _BY_SOURCE.get(q)
    if rule is not None:                    # torque, angle
        (own, own_role), (dyn, dyn_role), inverter_role = rule
        if re.search(own, name):
            return own_role
        if dyno or re.search(dyn, name):
            return dyn_role
        return inverter_role
    if q == "current":
        if harm:
            return f"harmonic_current_{harm.group(1)}{harm.group(2)}", "a d/q 5/7 current"
        if re.search(r"(^|_)i?d$|(^|_)id(_|$)|_id$", name) or name.endswith("id"):
            return "i_d", "a d current"
        if re.search(r"(^|_)i?q$|(^|_)iq(_|$)|_iq$", name) or name.endswith("iq"):
            return "i_q", "a q current"
        for p in "abc":
            if re.search(rf"(^|_)(i|ph|phase)?_?{p}$", name):
                return f"phase_current_{p}", f"a phase {p} current"
        return None
    if q == "voltage" and re.search(r"(dc|bus|link|vdc|udc)", name):
        return "dc_bus_voltage", "a DC-bus voltage"
    if q == "temperature" and not dyno:
        return "inverter_temperature", "a temperature"
    if sig.choices and re.search(r"(state|status)", name):
        return ("dyn_state", "the dynamometer's state") if dyno else (
            "inverter_state", "a state with labels")
    if sig.length == 1 and re.search(r"(flt|fault|err)", name):
        return _fault(name, dyno)
    if sig.length == 1 and re.search(r"(pwr|power|armed|stage)", name) and not dyno:
        return "power_stage_on", "a power-stage bit"
    return None


#: Fault names: (words anywhere in the name, abbreviations the name ends with).
_FAULT_WORDS = {
    "overcurrent": (("overcur",), ("oc",)), "overvoltage": (("overvolt",), ("ov",)),
    "undervoltage": (("undervolt",), ("uv",)), "overtemp": (("temp",), ("ot",)),
    "overspeed": (("speed",), ("os",)), "position_sensor": (("pos", "enc", "resolver"),
                                                            ("res",)),
    "cmd_timeout": (("timeout",), ("to",)), "cmd_crc": (("crc", "checksum"), ("chk",)),
    "overtorque": (("torq",), ("ot",)), "drive": (("drive",), ("drv",)),
}


def _fault(name: str, dyno: bool) -> tuple[str, str] | None:
    faults = DYN_FAULTS if dyno else MC_FAULTS
    tail = re.sub(r"^.*?(flt|fault|err)_?", "", name)
    for f in faults:
        words, abbrevs = _FAULT_WORDS[f]
        if any(w in tail for w in words) or any(tail.endswith(a) for a in abbrevs):
            return f"{'dyn' if dyno else 'mc'}_fault_{f}", "a fault bit"
    return None


def guess(db: Database) -> tuple[str | None, list[Guess], dict[str, tuple[str | None, ...]]]:
    """(host node, role guesses, per message (counter, checksum) guesses)."""
    host = guess_host(db)
    # the dynamometer: the non-host sender of shaft-torque / wheel-speed-like names
    dyno_node = next((m.senders[0] for m in db.messages if m.senders and m.senders[0] != host
                      and re.search(r"(dyn|dyno|brake|load)", m.name.lower() + m.senders[0]
                                    .lower())), None)
    roles: list[Guess] = []
    taken: set[str] = set()
    prot: dict[str, tuple[str | None, ...]] = {}
    for msg in db.messages:
        ctr, chk = _protection(msg)
        prot[msg.name] = (ctr.name if ctr else None, chk.name if chk else None)
        command = bool(msg.senders) and msg.senders[0] == host
        dyno = bool(re.search(r"(dyn|dyno)", msg.name.lower())) or (
            bool(msg.senders) and msg.senders[0] == dyno_node)
        for sig in msg.signals:
            if sig in (ctr, chk) or sig.is_multiplexer:
                continue
            found = _role_for(msg, sig, command, dyno)
            if found is None or found[0] in taken:
                continue
            role, why = found
            taken.add(role)
            roles.append(Guess(role, msg.name, sig.name, why, _values(role, sig)))
    return host, roles, prot


def _yaml_values(values: dict[str, str | int]) -> str:
    def key(k: str) -> str:
        return f'"{k}"' if k in ("on", "off") else k   # YAML 1.1 reads them as booleans

    def value(v: str | int) -> str:
        return str(v) if isinstance(v, int) else f'"{v}"'

    return "{" + ", ".join(f"{key(k)}: {value(v)}" for k, v in values.items()) + "}"


def skeleton(db: Database, dbc_name: str) -> str:
    """A mapping (YAML text) for ``db`` with the guesses marked (module docstring)."""
    host, roles, prot = guess(db)
    placed = {g.role for g in roles}
    used = {g.message for g in roles}
    lines = [f"# Skeleton mapping of {dbc_name}, written by `ieds can-map`. Every line marked",
             "# `guess` was guessed from units and names: check it against the vendor's "
             "documentation.",
             "# Roles it could not place are left to fill (`required: fill in`). Then",
             "#   ieds can-map --check YOUR_PROFILE.yaml",
             "# validates it (docs/can.md, Bringing your own bench).",
             f"host_node: {host or 'FILL_IN'}" + ("   # guess: it sends the command-like "
                                                  "messages" if host else
                                                  "   # required: the bench PC's DBC node"),
             "limits: {motor_speed_rpm: 16000, motor_torque_nm: 180, current_a: 600,",
             "         harmonic_voltage_v: 60, harmonic_current_a: 40, dc_bus_v: 350}",
             "protection:",
             "  required: counter_and_checksum",
             "  messages:"]
    for msg in db.messages:
        ctr, chk = prot[msg.name]
        if not (ctr or chk):
            if msg.name in used:
                lines.append(f"    {msg.name}: {{}}   # no counter or checksum found")
            continue
        lines.append(f"    {msg.name}:" + ("" if msg.name in used else
                                           "   # no role guessed in it"))
        if ctr:
            width = next(s.length for s in msg.signals if s.name == ctr)
            lines.append(f"      counter: {{signal: {ctr}, width: {width}}}   # guess")
        if chk:
            lines.append(f"      checksum: {{signal: {chk}, algorithm: FILL_IN}}   # guess; "
                         f"algorithm: one of none, crc8_sae_j1850, crc8_autosar, crc8 (poly, "
                         f"init), xor8, sum_complement8, e2e_p01 (data_id)")
    lines.append("roles:")
    for g in roles:
        vals = f", values: {_yaml_values(g.values)}" if g.values else ""
        lines.append(f"  {g.role}: {{message: {g.message}, signal: {g.signal}{vals}}}"
                     f"   # guess: {g.why}")
    for role in ROLES.values():
        if role.group == "phase_current_batch" or role.name in placed:
            continue
        if role.required:
            need = (f" values for {', '.join(role.states)}" if role.kind == "enum" else "")
            lines.append(f"  # {role.name}: {{message: ?, signal: ?{need}}}   # required: "
                         f"fill in ({role.description})")
    if not ({"dyn_load_torque", "dyn_speed_setpoint"} & placed):
        lines.append("  # dyn_load_torque: {message: ?, signal: ?}   # required: fill in "
                     "(this one or dyn_speed_setpoint)")
    lines.append("  # optional roles not found here: "
                 + ", ".join(sorted(r.name for r in ROLES.values() if not r.required
                                    and r.name not in placed and r.group !=
                                    "phase_current_batch"))
                 + ", phase_current_batch")
    return "\n".join(lines) + "\n"


def listed(names: Iterable[str]) -> str:
    """``a, b, c``."""
    return ", ".join(names)

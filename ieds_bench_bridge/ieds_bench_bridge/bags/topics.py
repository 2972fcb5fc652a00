"""The ROS interface contract v1 (docs/interfaces.md) as one table, plus message helpers.

No rclpy here: messages are the ``rosbags`` typestore classes of ROS 2 Jazzy
(``Stores.ROS2_JAZZY``), serialized to CDR exactly as rclpy does (same bytes, except that rclpy
leaves padding bytes uninitialised and may append a few bytes; see :func:`decode_cdr`).

- :data:`CONTRACT_TOPICS`: topic name -> :class:`TopicSpec` (ROS type name, QoS, rate, meaning).
- builders from plain numbers: :func:`joint_state_msg`, :func:`vector3_stamped`,
  :func:`wrench_stamped`, :func:`clock_msg`, :func:`diagnostic_array`, and the full-rate batches
  :func:`batch_msg` (``header.frame_id = "dt_ns=<n>"``).
- :func:`serialize` / :func:`decode_cdr` (typestore CDR; decode tolerates trailing bytes).
- :class:`FixedLayout`: the byte layout of a fixed-shape message (same names, same array
  lengths every time, as every contract state topic is) so blocks of thousands of messages are
  encoded/decoded with numpy instead of one Python object each. Used by the signal extractor and
  the benchmark; equality with the typestore serializer is tested.
"""
from __future__ import annotations

import re
import struct
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass, field
from functools import lru_cache

import numpy as np
from rosbags.interfaces import (
    Qos,
    QosDurability,
    QosHistory,
    QosLiveliness,
    QosReliability,
    QosTime,
)
from rosbags.typesys import Stores, get_typestore

from ieds_bench_bridge.errors import BagError

# --- names of the contract ----------------------------------------------------------------------
from ieds_plant.interfaces import (  # noqa: E402,F401 - re-exported contract names
    ABC_BATCH_NAMES,
    CLOCK,
    CURRENT_ABC,
    CURRENT_ABC_BATCH,
    CURRENT_DQ,
    DIAGNOSTICS,
    HARMONIC_CURRENT,
    HARMONIC_NAMES,
    HARMONIC_VOLTAGE,
    JOINT_NAMES,
    JOINT_STATES,
    LOAD_TORQUE,
    MOTOR_TORQUE,
    SPEED_REFERENCE,
    TORQUE_BATCH,
    TORQUE_BATCH_NAMES,
)

JOINT_STATE = "sensor_msgs/msg/JointState"
VECTOR3_STAMPED = "geometry_msgs/msg/Vector3Stamped"
WRENCH_STAMPED = "geometry_msgs/msg/WrenchStamped"
CLOCK_TYPE = "rosgraph_msgs/msg/Clock"
DIAGNOSTIC_ARRAY = "diagnostic_msgs/msg/DiagnosticArray"

# ROS "infinite" duration as rosbag2 writes it into offered_qos_profiles.
INFINITE = QosTime(9223372036, 854775807)


@dataclass(frozen=True)
class TopicSpec:
    """One row of the contract: name, ROS type, offered QoS, nominal rate, meaning."""

    name: str
    msgtype: str
    reliability: str = "reliable"  # "reliable" | "best_effort"
    depth: int = 10
    durability: str = "volatile"  # "volatile" | "transient_local"
    rate: str = "loop rate"
    role: str = "state"  # "clock" | "state" | "batch" | "command" | "diagnostics"
    meaning: str = ""

    def qos(self) -> Qos:
        """The offered QoS profile recorded in the bag (rosbags ``Qos``)."""
        return make_qos(self.reliability, self.depth, self.durability)


def make_qos(reliability: str = "reliable", depth: int = 10, durability: str = "volatile") -> Qos:
    """A keep-last QoS profile with infinite deadline/lifespan and automatic liveliness."""
    try:
        rel = {"reliable": QosReliability.RELIABLE, "best_effort": QosReliability.BEST_EFFORT}[
            reliability.replace("-", "_")
        ]
        dur = {
            "volatile": QosDurability.VOLATILE,
            "transient_local": QosDurability.TRANSIENT_LOCAL,
        }[durability.replace("-", "_")]
    except KeyError as exc:
        raise BagError(f"unknown QoS setting {exc.args[0]!r}") from None
    if depth < 1:
        raise BagError(f"QoS depth must be >= 1, got {depth}")
    return Qos(
        history=QosHistory.KEEP_LAST,
        depth=int(depth),
        reliability=rel,
        durability=dur,
        deadline=INFINITE,
        lifespan=INFINITE,
        liveliness=QosLiveliness.AUTOMATIC,
        liveliness_lease_duration=INFINITE,
        avoid_ros_namespace_conventions=False,
    )


# The table (docs/interfaces.md). State topics: reliable keep-last 10 -- in lockstep the state the
# controller answers must arrive; the recorder should pass the QoS its publishers actually offer
# (BagWriter(qos=...)) when the ROS measurement chooses best-effort for real time.
CONTRACT_TOPICS: dict[str, TopicSpec] = {
    s.name: s
    for s in (
        TopicSpec(CLOCK, CLOCK_TYPE, depth=1, role="clock", meaning="simulation time"),
        TopicSpec(
            JOINT_STATES, JOINT_STATE,
            meaning="7 joints: position rad, velocity rad/s, effort N*m (wheel: 2*Ta)",
        ),
        TopicSpec(CURRENT_DQ, VECTOR3_STAMPED, meaning="x=i_d, y=i_q [A], z=theta_e [rad]"),
        TopicSpec(CURRENT_ABC, VECTOR3_STAMPED, meaning="x,y,z = i_a,i_b,i_c [A]"),
        TopicSpec(
            HARMONIC_CURRENT, JOINT_STATE,
            meaning="d5,q5,d7,q7 harmonic-frame currents [A]; velocity[0]=omega_e",
        ),
        TopicSpec(
            CURRENT_ABC_BATCH, JOINT_STATE, role="batch",
            meaning="full-rate i_a,i_b,i_c samples; frame_id dt_ns=<n>",
        ),
        TopicSpec(
            TORQUE_BATCH, JOINT_STATE, role="batch",
            meaning="full-rate Te, omega_m, 2*Ta samples; frame_id dt_ns=<n>",
        ),
        TopicSpec(
            MOTOR_TORQUE, WRENCH_STAMPED, role="command",
            meaning="torque.z=T_ref; force.x=T_target, force.y=PD correction",
        ),
        TopicSpec(
            HARMONIC_VOLTAGE, JOINT_STATE, role="command",
            meaning="d5,q5,d7,q7 harmonic-frame voltages [V]",
        ),
        TopicSpec(
            SPEED_REFERENCE, VECTOR3_STAMPED, role="command",
            meaning="x=motor speed reference [rad/s], y=scenario load torque [N*m]",
        ),
        TopicSpec(
            LOAD_TORQUE, WRENCH_STAMPED, rate="on change", role="command",
            meaning="torque.z = dynamometer load torque, motor side [N*m]",
        ),
        TopicSpec(
            DIAGNOSTICS, DIAGNOSTIC_ARRAY, rate="1 Hz", role="diagnostics",
            meaning="health of every node",
        ),
    )
}


def topic_spec(name: str, msgtype: str | None = None) -> TopicSpec:
    """The contract row of ``name``; a topic outside the contract needs its ``msgtype``."""
    if name in CONTRACT_TOPICS:
        spec = CONTRACT_TOPICS[name]
        if msgtype is not None and msgtype != spec.msgtype:
            raise BagError(f"topic {name} is {spec.msgtype} in the contract, not {msgtype}")
        return spec
    if msgtype is None:
        raise BagError(
            f"topic {name} is not in the interface contract; give its message type "
            f"(contract topics: {', '.join(CONTRACT_TOPICS)})"
        )
    return TopicSpec(name, msgtype, role="extra")


# --- typestore and message builders -------------------------------------------------------------

TYPESTORE = get_typestore(Stores.ROS2_JAZZY)


def msg_class(msgtype: str) -> type:
    """The typestore class of a ROS type name such as ``sensor_msgs/msg/JointState``."""
    try:
        return TYPESTORE.types[msgtype]
    except KeyError:
        raise BagError(f"message type {msgtype} is not in the ROS 2 Jazzy typestore") from None


_Time = TYPESTORE.types["builtin_interfaces/msg/Time"]
_Header = TYPESTORE.types["std_msgs/msg/Header"]
_JointState = TYPESTORE.types[JOINT_STATE]
_Vector3 = TYPESTORE.types["geometry_msgs/msg/Vector3"]
_Vector3Stamped = TYPESTORE.types[VECTOR3_STAMPED]
_Wrench = TYPESTORE.types["geometry_msgs/msg/Wrench"]
_WrenchStamped = TYPESTORE.types[WRENCH_STAMPED]
_Clock = TYPESTORE.types[CLOCK_TYPE]
_DiagnosticArray = TYPESTORE.types[DIAGNOSTIC_ARRAY]
_DiagnosticStatus = TYPESTORE.types["diagnostic_msgs/msg/DiagnosticStatus"]
_KeyValue = TYPESTORE.types["diagnostic_msgs/msg/KeyValue"]


def time_msg(stamp_ns: int) -> object:
    """builtin_interfaces/Time of an integer nanosecond stamp (>= 0)."""
    stamp_ns = int(stamp_ns)
    if stamp_ns < 0:
        raise BagError(f"stamp must be >= 0 ns, got {stamp_ns}")
    sec, nsec = divmod(stamp_ns, 1_000_000_000)
    return _Time(sec=sec, nanosec=nsec)


def stamp_ns(msg: object) -> int:
    """Integer nanoseconds of a message's ``header.stamp`` (or of a Time / Clock message)."""
    t = getattr(msg, "header", None)
    t = t.stamp if t is not None else getattr(msg, "clock", msg)
    return int(t.sec) * 1_000_000_000 + int(t.nanosec)


def header(stamp: int, frame_id: str = "") -> object:
    return _Header(stamp=time_msg(stamp), frame_id=frame_id)


def _f64(values: object) -> np.ndarray:
    return np.ascontiguousarray(np.asarray(values, dtype=np.float64).reshape(-1))


def joint_state_msg(
    stamp: int,
    names: Sequence[str],
    position: object = (),
    velocity: object = (),
    effort: object = (),
    frame_id: str = "",
) -> object:
    """sensor_msgs/JointState from plain numbers (arrays may be empty, as JointState allows)."""
    return _JointState(
        header=header(stamp, frame_id),
        name=list(names),
        position=_f64(position),
        velocity=_f64(velocity),
        effort=_f64(effort),
    )


def vector3_stamped(
    stamp: int, x: float, y: float = 0.0, z: float = 0.0, frame_id: str = ""
) -> object:
    return _Vector3Stamped(
        header=header(stamp, frame_id), vector=_Vector3(x=float(x), y=float(y), z=float(z))
    )


def wrench_stamped(
    stamp: int,
    force: Sequence[float] = (0.0, 0.0, 0.0),
    torque: Sequence[float] = (0.0, 0.0, 0.0),
    frame_id: str = "",
) -> object:
    f = _Vector3(x=float(force[0]), y=float(force[1]), z=float(force[2]))
    t = _Vector3(x=float(torque[0]), y=float(torque[1]), z=float(torque[2]))
    return _WrenchStamped(header=header(stamp, frame_id), wrench=_Wrench(force=f, torque=t))


def clock_msg(stamp: int) -> object:
    return _Clock(clock=time_msg(stamp))


def diagnostic_array(
    stamp: int,
    statuses: Iterable[tuple[str, int, str, Mapping[str, object]]] = (),
    hardware_id: str = "ieds",
) -> object:
    """diagnostic_msgs/DiagnosticArray from ``(name, level, message, {key: value})`` tuples."""
    status = [
        _DiagnosticStatus(
            level=int(level),
            name=name,
            message=message,
            hardware_id=hardware_id,
            values=[_KeyValue(key=str(k), value=str(v)) for k, v in values.items()],
        )
        for name, level, message, values in statuses
    ]
    return _DiagnosticArray(header=header(stamp), status=status)


BATCH_FRAME_RE = re.compile(r"^dt_ns=(\d+)$")


def batch_frame_id(dt_ns: int) -> str:
    return f"dt_ns={int(dt_ns)}"


def parse_batch_dt_ns(frame_id: str) -> int:
    """Sample period [ns] of a batch message's ``header.frame_id`` (``dt_ns=<n>``)."""
    m = BATCH_FRAME_RE.match(frame_id)
    if not m or int(m.group(1)) <= 0:
        raise BagError(f"batch frame_id {frame_id!r} is not 'dt_ns=<sample period in ns>'")
    return int(m.group(1))


def batch_msg(
    stamp: int,
    dt_ns: int,
    names: Sequence[str],
    position: object,
    velocity: object,
    effort: object,
) -> object:
    """A full-rate batch (docs/interfaces.md *batches*): stamp = first sample, N samples each."""
    pos, vel, eff = _f64(position), _f64(velocity), _f64(effort)
    if not pos.size == vel.size == eff.size:
        raise BagError(f"batch channels differ in length: {pos.size}, {vel.size}, {eff.size}")
    return joint_state_msg(stamp, names, pos, vel, eff, frame_id=batch_frame_id(dt_ns))


def serialize(msg: object, msgtype: str | None = None) -> bytes:
    """CDR (little endian) bytes of a typestore message, as rclpy would publish it."""
    return bytes(TYPESTORE.serialize_cdr(msg, msgtype or msg.__msgtype__))


def decode_cdr(data: bytes | memoryview, msgtype: str, typestore: object = TYPESTORE) -> object:
    """Decode CDR bytes into a typestore message, tolerating trailing bytes.

    rclpy's ``serialize_message`` can hand out buffers longer than the message (8 bytes for a
    JointState with an empty array; raw subscriptions delivered exact lengths);
    ``Typestore.deserialize_cdr`` rejects more than 3 trailing bytes, so this calls the generated
    deserializer directly.
    """
    if len(data) < 4 or bytes(data[:2]) not in (b"\x00\x00", b"\x00\x01"):
        raise BagError(f"{msgtype}: invalid or unsupported CDR encapsulation")
    msgdef = typestore.get_msgdef(msgtype)
    func = msgdef.deserialize_cdr_le if data[1] else msgdef.deserialize_cdr_be
    try:
        message, _ = func(memoryview(data)[4:], 0, msgdef.cls, typestore)
    except (struct.error, UnicodeDecodeError, ValueError, IndexError) as exc:
        raise BagError(f"could not decode {msgtype}: {exc}") from exc
    return message


# --- fixed layouts: numpy block encode/decode ---------------------------------------------------


@dataclass
class FixedLayout:
    """Byte layout of a CDR message whose shape never changes (names, array lengths, frame_id).

    ``template`` holds the constant bytes; ``fields`` maps a field name (``sec``, ``nanosec``,
    ``position``, ``vector``, ``force``...) to ``(byte offset, count, dtype)``; ``const_mask``
    marks the bytes that must equal the template (alignment padding and the encapsulation options
    are excluded: rclpy leaves them uninitialised).
    """

    msgtype: str
    template: np.ndarray
    fields: dict[str, tuple[int, int, str]] = field(default_factory=dict)
    const_mask: np.ndarray | None = None

    @property
    def size(self) -> int:
        return int(self.template.size)

    def encode(self, n: int, **values: object) -> np.ndarray:
        """``(n, size)`` uint8 rows; ``values[name]`` broadcast to ``(n, count)`` (stamp_ns for
        ``sec``/``nanosec``)."""
        rows = np.repeat(self.template[None, :], n, axis=0)
        if "stamp_ns" in values:
            st = np.asarray(values.pop("stamp_ns"), dtype=np.int64).reshape(-1)
            sec, nsec = np.divmod(st, 1_000_000_000)
            values["sec"], values["nanosec"] = sec, nsec
        for name, val in values.items():
            off, count, dtype = self.fields[name]
            arr = np.broadcast_to(np.asarray(val, dtype=dtype).reshape(n, -1), (n, count))
            itemsize = np.dtype(dtype).itemsize
            rows[:, off:off + count * itemsize] = np.ascontiguousarray(arr).view(np.uint8)
        return rows

    def matches(self, rows: np.ndarray) -> np.ndarray:
        """Boolean per row: the constant bytes equal the template's (the layout applies)."""
        mask = self.const_mask
        return np.all(rows[:, mask] == self.template[mask], axis=1)

    def decode(self, rows: np.ndarray, name: str) -> np.ndarray:
        """Field ``name`` of every row: ``(n, count)`` (``(n,)`` int64 for ``stamp_ns``)."""
        if name == "stamp_ns":
            sec = self.decode(rows, "sec")[:, 0].astype(np.int64)
            return sec * 1_000_000_000 + self.decode(rows, "nanosec")[:, 0].astype(np.int64)
        off, count, dtype = self.fields[name]
        itemsize = np.dtype(dtype).itemsize
        block = np.ascontiguousarray(rows[:, off:off + count * itemsize])
        return block.view(np.dtype(dtype).newbyteorder("<")).reshape(rows.shape[0], count)


class _CdrBuilder:
    """Builds a template buffer and field offsets; alignment is relative to the CDR body."""

    def __init__(self) -> None:
        self.buf = bytearray(b"\x00\x01\x00\x00")
        self.const = [False, False, False, False]  # byte 0-1 checked separately; 2-3 options
        self.const[0] = self.const[1] = True
        self.fields: dict[str, tuple[int, int, str]] = {}

    def _align(self, n: int) -> None:
        pad = (-(len(self.buf) - 4)) % n
        self.buf += b"\x00" * pad
        self.const += [False] * pad

    def _put(self, data: bytes, const: bool) -> None:
        self.buf += data
        self.const += [const] * len(data)

    def u32(self, v: int) -> None:
        self._align(4)
        self._put(struct.pack("<I", v), True)

    def string(self, s: str) -> None:
        raw = s.encode() + b"\x00"
        self.u32(len(raw))
        self._put(raw, True)

    def var(self, name: str, count: int, dtype: str) -> None:
        size = np.dtype(dtype).itemsize
        if count:
            self._align(size)
        self.fields[name] = (len(self.buf), count, dtype)
        self._put(b"\x00" * (size * count), False)

    def header(self, frame_id: str) -> None:
        self.var("sec", 1, "<i4")
        self.var("nanosec", 1, "<u4")
        self.string(frame_id)

    def build(self, msgtype: str) -> FixedLayout:
        return FixedLayout(
            msgtype,
            np.frombuffer(bytes(self.buf), dtype=np.uint8).copy(),
            self.fields,
            np.array(self.const, dtype=bool),
        )


@lru_cache(maxsize=64)
def joint_state_layout(
    names: tuple[str, ...], n_pos: int, n_vel: int, n_eff: int, frame_id: str = ""
) -> FixedLayout:
    """Layout of a JointState with these names, array lengths and frame_id."""
    b = _CdrBuilder()
    b.header(frame_id)
    b.u32(len(names))
    for n in names:
        b.string(n)
    for fname, count in (("position", n_pos), ("velocity", n_vel), ("effort", n_eff)):
        b.u32(count)
        b.var(fname, count, "<f8")
    return b.build(JOINT_STATE)


@lru_cache(maxsize=16)
def vector3_stamped_layout(frame_id: str = "") -> FixedLayout:
    b = _CdrBuilder()
    b.header(frame_id)
    b.var("vector", 3, "<f8")
    return b.build(VECTOR3_STAMPED)


@lru_cache(maxsize=16)
def wrench_stamped_layout(frame_id: str = "") -> FixedLayout:
    b = _CdrBuilder()
    b.header(frame_id)
    b.var("force", 3, "<f8")
    b.var("torque", 3, "<f8")
    return b.build(WRENCH_STAMPED)


@lru_cache(maxsize=4)
def clock_layout() -> FixedLayout:
    b = _CdrBuilder()
    b.var("sec", 1, "<i4")
    b.var("nanosec", 1, "<u4")
    return b.build(CLOCK_TYPE)


def layout_of(msg: object) -> FixedLayout | None:
    """The :class:`FixedLayout` matching a decoded message's shape, or None for other types."""
    t = msg.__msgtype__
    if t == JOINT_STATE:
        return joint_state_layout(
            tuple(msg.name), len(msg.position), len(msg.velocity), len(msg.effort),
            msg.header.frame_id,
        )
    if t == VECTOR3_STAMPED:
        return vector3_stamped_layout(msg.header.frame_id)
    if t == WRENCH_STAMPED:
        return wrench_stamped_layout(msg.header.frame_id)
    if t == CLOCK_TYPE:
        return clock_layout()
    return None

"""Bag-side message helpers: the rosbags typestore classes of ROS 2 Jazzy, built from numbers.

No rclpy here: messages are the ``rosbags`` typestore classes (``Stores.ROS2_JAZZY``),
serialized to CDR exactly as rclpy does (same bytes, except that rclpy leaves padding bytes
uninitialised and may append a few bytes; see :func:`decode_cdr`). The contract itself (names,
types, the QoS table, :data:`CONTRACT_TOPICS`) is :mod:`ieds_common.contract`, the fixed CDR
layouts :mod:`ieds_common.cdr`; both are re-exported here for the bag tools.

- builders from plain numbers: :func:`joint_state_msg`, :func:`vector3_stamped`,
  :func:`wrench_stamped`, :func:`clock_msg`, :func:`diagnostic_array`, and the full-rate batches
  :func:`batch_msg` (``header.frame_id = "dt_ns=<n>"``).
- :func:`serialize` / :func:`decode_cdr` (typestore CDR; decode tolerates trailing bytes).
"""
from __future__ import annotations

import struct
from collections.abc import Iterable, Mapping, Sequence

import numpy as np
from rosbags.interfaces import Qos
from rosbags.typesys import Stores, get_typestore

from ieds_common.cdr import (  # noqa: F401 - re-exported for the bag tools
    FixedLayout,
    batch_frame_id,
    batch_layout,
    clock_layout,
    command_layout,
    joint_state_layout,
    layout_of,
    state_layout,
    vector3_stamped_layout,
    wrench_stamped_layout,
)
from ieds_common.cdr import parse_batch_dt_ns as _parse_batch_dt_ns
from ieds_common.contract import (  # noqa: F401 - re-exported contract names
    ABC_BATCH_NAMES,
    BATCH_PERIODS,
    CLOCK,
    CLOCK_TYPE,
    COMMAND,
    COMMAND_NAMES,
    CONTRACT_TOPICS,
    CONTRACT_TOPICS_V1,
    CURRENT_ABC,
    CURRENT_ABC_BATCH,
    CURRENT_DQ,
    DIAGNOSTIC_ARRAY,
    DIAGNOSTICS,
    HARMONIC_CURRENT,
    HARMONIC_NAMES,
    HARMONIC_VOLTAGE,
    JOINT_NAMES,
    JOINT_STATE,
    JOINT_STATES,
    LOAD_TORQUE,
    MOTOR_TORQUE,
    SPEED_REFERENCE,
    STATE,
    STATE_NAMES,
    TORQUE_BATCH,
    TORQUE_BATCH_NAMES,
    VECTOR3_STAMPED,
    WRENCH_STAMPED,
    QosSpec,
    TopicSpec,
)
from ieds_common.contract import topic_spec as _topic_spec
from ieds_common.errors import ContractError
from ieds_tools.errors import BagError


def make_qos(reliability: str = "reliable", depth: int = 10, durability: str = "volatile"
             ) -> Qos:
    """The rosbags ``Qos`` of a keep-last profile (see :meth:`QosSpec.to_rosbags`).

    Raises:
        BagError: an unknown setting or a depth below 1.
    """
    try:
        return QosSpec(reliability, durability, depth).to_rosbags()
    except ContractError as exc:
        raise BagError(str(exc)) from None


def topic_spec(name: str, msgtype: str | None = None) -> TopicSpec:
    """The contract row of ``name`` (:func:`ieds_common.contract.topic_spec`).

    Raises:
        BagError: the type disagrees with the contract, or an unknown topic has none.
    """
    try:
        return _topic_spec(name, msgtype)
    except ContractError as exc:
        raise BagError(str(exc)) from None


def parse_batch_dt_ns(frame_id: str) -> int:
    """Sample period [ns] of a batch's ``header.frame_id`` (``dt_ns=<n>``).

    Raises:
        BagError: not ``dt_ns=<positive integer>``.
    """
    try:
        return _parse_batch_dt_ns(frame_id)
    except ContractError as exc:
        raise BagError(str(exc)) from None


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

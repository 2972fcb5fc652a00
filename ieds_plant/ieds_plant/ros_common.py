"""Shared ROS 2 helpers of the IEDS nodes (plant, controller, recorder, bridge).

The only module besides the ``*_node.py`` modules that imports rclpy. It lives in the base
package (``ieds_plant``) so the controller and the bench bridge can import it without the plant
depending on them. Contents:

- environment: :func:`local_ros_env`, :func:`ensure_local_discovery`, :func:`pick_domain_id`
  (every ROS process stays on this machine: ``ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST``);
- the contract's topic names and types (docs/interfaces.md) and QoS profiles (docs/ros.md);
- fixed CDR layouts (:class:`CdrLayout`): the contract's state and command messages have a
  constant shape, so they are published from a pre-serialized buffer whose numeric fields are
  numpy views (``Publisher.publish(bytes)``) and read from ``raw=True`` subscriptions with
  ``np.frombuffer`` -- no Python message object per message; anything that does not match the
  layout (another publisher's frame_id, names in another order) falls back to
  ``rclpy.serialization.deserialize_message``;
- parameter descriptors (:func:`declare`, with ranges) and a set-parameters result helper;
- :class:`Diagnostics`: ``/diagnostics`` publisher;
- :class:`FastLoop`: a single-threaded, wait-set based loop for the hot subscriptions, with an
  rclpy executor serving everything else (parameter services) at a low rate;
- :class:`StopFlag`: SIGINT/SIGTERM set a flag the loops poll (waits are bounded), so a node can
  finish its work (drain, flush, final diagnostics) before rclpy shuts down;
- :class:`TorqueSupervisor` (ROS-free logic): command watchdog on the steady clock, the fallback
  ramp when commands stop and the bumpless ramp back when they return.
"""
from __future__ import annotations

import gc
import math
import os
import signal
import struct
import sys
import time
from collections.abc import Callable, Iterable, Mapping, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
import rclpy
from rcl_interfaces.msg import (
    FloatingPointRange,
    IntegerRange,
    ParameterDescriptor,
    ParameterType,
    SetParametersResult,
)
from rclpy.executors import SingleThreadedExecutor
from rclpy.impl.implementation_singleton import rclpy_implementation as _rclpy
from rclpy.node import Node
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy
from rclpy.serialization import deserialize_message

# --- environment ----------------------------------------------------------------------------

DISCOVERY_ENV = "ROS_AUTOMATIC_DISCOVERY_RANGE"
DOMAIN_ENV = "ROS_DOMAIN_ID"
#: Domain ids the launcher picks from when the user set none (Fast DDS on Linux: 0..232).
LAUNCH_DOMAIN_RANGE = (1, 99)


def pick_domain_id(seed: int | None = None, lo: int = LAUNCH_DOMAIN_RANGE[0],
                   hi: int = LAUNCH_DOMAIN_RANGE[1]) -> int:
    """A domain id in ``[lo, hi]`` derived from ``seed`` (default: this process id)."""
    seed = os.getpid() if seed is None else int(seed)
    return lo + seed % (hi - lo + 1)


def local_ros_env(env: Mapping[str, str] | None = None, domain_id: int | None = None
                  ) -> dict[str, str]:
    """A copy of ``env`` (default ``os.environ``) that keeps ROS on this machine.

    ``ROS_AUTOMATIC_DISCOVERY_RANGE`` defaults to ``LOCALHOST`` and ``ROS_DOMAIN_ID`` to
    ``domain_id`` (or one derived from the pid); values the user set are kept.
    """
    out = dict(os.environ if env is None else env)
    out.setdefault(DISCOVERY_ENV, "LOCALHOST")
    if not out.get(DOMAIN_ENV):
        out[DOMAIN_ENV] = str(pick_domain_id() if domain_id is None else int(domain_id))
    return out


def ensure_local_discovery() -> None:
    """Default ``ROS_AUTOMATIC_DISCOVERY_RANGE`` to ``LOCALHOST`` before ``rclpy.init``."""
    os.environ.setdefault(DISCOVERY_ENV, "LOCALHOST")


# --- the contract ---------------------------------------------------------------------------

from ieds_plant.interfaces import (  # noqa: E402,F401 - re-exported contract names
    ABC_BATCH_NAMES,
    CLOCK,
    CONTRACT_TYPES,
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
    RECORDER_PROGRESS,
    SPEED_REFERENCE,
    TIME_REFERENCE,
    TORQUE_BATCH,
    TORQUE_BATCH_NAMES,
)

#: Topics published once per loop period (the recorder's progress is their minimum stamp).
LOOP_RATE_TOPICS: tuple[str, ...] = (CLOCK, JOINT_STATES, CURRENT_DQ, CURRENT_ABC,
                                     HARMONIC_CURRENT, CURRENT_ABC_BATCH, TORQUE_BATCH,
                                     MOTOR_TORQUE, HARMONIC_VOLTAGE, SPEED_REFERENCE)


def msg_type(type_name: str) -> type:
    """The rclpy message class of ``pkg/msg/Type``."""
    pkg, _, name = type_name.partition("/msg/")
    module = __import__(f"{pkg}.msg", fromlist=[name])
    return getattr(module, name)


# --- QoS ------------------------------------------------------------------------------------

_REL = {"reliable": ReliabilityPolicy.RELIABLE, "best_effort": ReliabilityPolicy.BEST_EFFORT}
_DUR = {"volatile": DurabilityPolicy.VOLATILE, "transient_local": DurabilityPolicy.TRANSIENT_LOCAL}


def qos(reliability: str = "reliable", depth: int = 10, durability: str = "volatile"
        ) -> QoSProfile:
    """A keep-last QoS profile (``reliability``: reliable | best_effort)."""
    if reliability not in _REL:
        raise ValueError(f"reliability must be one of {sorted(_REL)}, got {reliability!r}")
    if durability not in _DUR:
        raise ValueError(f"durability must be one of {sorted(_DUR)}, got {durability!r}")
    if int(depth) < 1:
        raise ValueError(f"QoS depth must be >= 1, got {depth}")
    return QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=int(depth),
                      reliability=_REL[reliability], durability=_DUR[durability])


#: Commands: reliable, keep-last 10, volatile (docs/interfaces.md).
COMMAND_QOS = qos("reliable", 10)
#: /clock: reliable keep-last 1, as rosgraph publishes it.
CLOCK_QOS = qos("reliable", 1)
#: /diagnostics: reliable keep-last 10.
DIAGNOSTICS_QOS = qos("reliable", 10)
#: Default state QoS (measured in docs/ros.md): reliable keep-last 10.
STATE_QOS = qos("reliable", 10)


def qos_to_dict(profile: QoSProfile) -> dict[str, Any]:
    """``{"reliability": ..., "depth": ..., "durability": ...}`` of an rclpy profile."""
    rel = "best_effort" if profile.reliability == ReliabilityPolicy.BEST_EFFORT else "reliable"
    dur = ("transient_local" if profile.durability == DurabilityPolicy.TRANSIENT_LOCAL
           else "volatile")
    return {"reliability": rel, "depth": max(1, int(profile.depth or 0)), "durability": dur}


# --- fixed CDR layouts ----------------------------------------------------------------------

NS = 1_000_000_000


class CdrLayout:
    """Byte layout of a fixed-shape CDR (XCDR1, little endian) message.

    Built by the ``*_layout`` functions below; ``fields`` maps a field to ``(byte offset, count,
    dtype)``. :meth:`buffer` gives a writable pre-serialized message; :meth:`matches` tells
    whether received bytes have this shape (the constant bytes are equal; alignment padding is
    not compared, rclpy leaves it uninitialised) and :meth:`read` returns a field without
    copying.
    """

    __slots__ = ("msgtype", "template", "fields", "spans", "size")

    def __init__(self, msgtype: str, template: bytes, fields: dict[str, tuple[int, int, str]],
                 spans: list[tuple[int, int]]) -> None:
        self.msgtype = msgtype
        self.template = bytes(template)
        self.fields = fields
        self.size = len(template)
        self.spans = [(s, e, self.template[s:e]) for s, e in spans]

    def buffer(self) -> CdrBuffer:
        """A new writable message of this layout (fields zero)."""
        return CdrBuffer(self)

    def matches(self, data: bytes) -> bool:
        """True if ``data`` has this layout (length and constant bytes)."""
        if len(data) < self.size or data[1] != 1:
            return False
        for s, e, const in self.spans:
            if data[s:e] != const:
                return False
        return True

    def read(self, data: bytes, name: str) -> np.ndarray:
        """Field ``name`` of ``data`` (a read-only view)."""
        off, count, dtype = self.fields[name]
        return np.frombuffer(data, dtype=dtype, count=count, offset=off)


def read_stamp_ns(data: bytes) -> int:
    """The first ``builtin_interfaces/Time`` of a CDR message (its header stamp, or the time of
    a ``rosgraph_msgs/Clock``), in ns. Every contract message starts with one."""
    sec, nsec = struct.unpack_from("<iI", data, 4)
    return sec * NS + nsec


class CdrBuffer:
    """A pre-serialized message whose numeric fields are numpy views (``buf[name][:] = x``)."""

    __slots__ = ("layout", "buf", "views")

    def __init__(self, layout: CdrLayout) -> None:
        self.layout = layout
        self.buf = bytearray(layout.template)
        self.views = {name: np.frombuffer(self.buf, dtype=dtype, count=count, offset=off)
                      for name, (off, count, dtype) in layout.fields.items()}

    def __getitem__(self, name: str) -> np.ndarray:
        return self.views[name]

    def set_stamp(self, stamp_ns: int) -> None:
        sec, nsec = divmod(int(stamp_ns), NS)
        struct.pack_into("<iI", self.buf, 4, sec, nsec)

    def tobytes(self) -> bytes:
        return bytes(self.buf)


class _Builder:
    def __init__(self) -> None:
        self.buf = bytearray(b"\x00\x01\x00\x00")
        self.spans: list[tuple[int, int]] = [(0, 2)]
        self.fields: dict[str, tuple[int, int, str]] = {}

    def _align(self, n: int) -> None:
        self.buf += b"\x00" * ((-(len(self.buf) - 4)) % n)

    def _const(self, data: bytes) -> None:
        start = len(self.buf)
        self.buf += data
        if self.spans and self.spans[-1][1] == start:
            self.spans[-1] = (self.spans[-1][0], start + len(data))
        else:
            self.spans.append((start, start + len(data)))

    def u32(self, v: int) -> None:
        self._align(4)
        self._const(struct.pack("<I", v))

    def string(self, s: str) -> None:
        raw = s.encode() + b"\x00"
        self.u32(len(raw))
        self._const(raw)

    def var(self, name: str, count: int, dtype: str) -> None:
        size = np.dtype(dtype).itemsize
        if count:
            self._align(size)
        self.fields[name] = (len(self.buf), count, dtype)
        self.buf += b"\x00" * (size * count)

    def header(self, frame_id: str) -> None:
        self.var("sec", 1, "<i4")
        self.var("nanosec", 1, "<u4")
        self.string(frame_id)

    def build(self, msgtype: str) -> CdrLayout:
        return CdrLayout(msgtype, bytes(self.buf), self.fields, self.spans)


def joint_state_layout(names: Sequence[str], n_pos: int, n_vel: int, n_eff: int,
                       frame_id: str = "") -> CdrLayout:
    """sensor_msgs/JointState with these names, array lengths and frame_id."""
    b = _Builder()
    b.header(frame_id)
    b.u32(len(names))
    for n in names:
        b.string(n)
    for fname, count in (("position", n_pos), ("velocity", n_vel), ("effort", n_eff)):
        b.u32(count)
        b.var(fname, count, "<f8")
    return b.build("sensor_msgs/msg/JointState")


def vector3_stamped_layout(frame_id: str = "") -> CdrLayout:
    """geometry_msgs/Vector3Stamped; field ``vector`` = (x, y, z)."""
    b = _Builder()
    b.header(frame_id)
    b.var("vector", 3, "<f8")
    return b.build("geometry_msgs/msg/Vector3Stamped")


def wrench_stamped_layout(frame_id: str = "") -> CdrLayout:
    """geometry_msgs/WrenchStamped; fields ``force`` and ``torque`` (x, y, z each)."""
    b = _Builder()
    b.header(frame_id)
    b.var("force", 3, "<f8")
    b.var("torque", 3, "<f8")
    return b.build("geometry_msgs/msg/WrenchStamped")


def clock_layout() -> CdrLayout:
    """rosgraph_msgs/Clock."""
    b = _Builder()
    b.var("sec", 1, "<i4")
    b.var("nanosec", 1, "<u4")
    return b.build("rosgraph_msgs/msg/Clock")


def batch_frame_id(dt_ns: int) -> str:
    """``header.frame_id`` of a batch message (docs/interfaces.md *batches*)."""
    return f"dt_ns={int(dt_ns)}"


# Decoders with a fallback for messages of another shape ------------------------------------

class JointStateReader:
    """Reads a JointState's arrays in a fixed name order from raw CDR bytes.

    Fast path: the bytes match the expected layout. Otherwise the message is deserialized and
    the arrays are picked by name (missing names or short arrays raise ``ValueError``).
    """

    def __init__(self, names: Sequence[str], n_pos: int, n_vel: int, n_eff: int) -> None:
        self.names = tuple(names)
        self.layout = joint_state_layout(names, n_pos, n_vel, n_eff)
        self.counts = (n_pos, n_vel, n_eff)
        self._cls = msg_type("sensor_msgs/msg/JointState")

    def read(self, data: bytes) -> tuple[int, np.ndarray, np.ndarray, np.ndarray]:
        """(stamp_ns, position, velocity, effort)."""
        lay = self.layout
        if lay.matches(data):
            return (read_stamp_ns(data), lay.read(data, "position"), lay.read(data, "velocity"),
                    lay.read(data, "effort"))
        msg = deserialize_message(data, self._cls)
        stamp = msg.header.stamp.sec * NS + msg.header.stamp.nanosec
        out = []
        for arr, count in zip((msg.position, msg.velocity, msg.effort), self.counts):
            arr = np.asarray(arr, dtype=float)
            if count == 0:
                out.append(arr[:0])
                continue
            if count == len(self.names):
                try:
                    idx = [list(msg.name).index(n) for n in self.names]
                except ValueError:
                    raise ValueError(f"JointState names {list(msg.name)} lack one of "
                                     f"{list(self.names)}") from None
                if arr.size <= max(idx):
                    raise ValueError(f"JointState array of {arr.size} values for names "
                                     f"{list(msg.name)}")
                out.append(arr[idx])
            else:
                if arr.size < count:
                    raise ValueError(f"JointState array has {arr.size} values, need {count}")
                out.append(arr[:count])
        return stamp, out[0], out[1], out[2]


class Vector3StampedReader:
    """(stamp_ns, (x, y, z)) of a Vector3Stamped from raw CDR bytes (any frame_id)."""

    def __init__(self) -> None:
        self.layout = vector3_stamped_layout()
        self._cls = msg_type("geometry_msgs/msg/Vector3Stamped")

    def read(self, data: bytes) -> tuple[int, np.ndarray]:
        if self.layout.matches(data):
            return read_stamp_ns(data), self.layout.read(data, "vector")
        m = deserialize_message(data, self._cls)
        return (m.header.stamp.sec * NS + m.header.stamp.nanosec,
                np.array([m.vector.x, m.vector.y, m.vector.z]))


class WrenchStampedReader:
    """(stamp_ns, force (3,), torque (3,)) of a WrenchStamped from raw CDR bytes."""

    def __init__(self) -> None:
        self.layout = wrench_stamped_layout()
        self._cls = msg_type("geometry_msgs/msg/WrenchStamped")

    def read(self, data: bytes) -> tuple[int, np.ndarray, np.ndarray]:
        if self.layout.matches(data):
            return (read_stamp_ns(data), self.layout.read(data, "force"),
                    self.layout.read(data, "torque"))
        m = deserialize_message(data, self._cls)
        f, t = m.wrench.force, m.wrench.torque
        return (m.header.stamp.sec * NS + m.header.stamp.nanosec,
                np.array([f.x, f.y, f.z]), np.array([t.x, t.y, t.z]))


# --- parameters -----------------------------------------------------------------------------

FLOAT_MAX = sys.float_info.max


def descriptor(description: str, *, lo: float | None = None, hi: float | None = None,
               integer: bool = False, read_only: bool = False,
               choices: Sequence[str] | None = None, additional: str = "") -> ParameterDescriptor:
    """A ParameterDescriptor; numeric ranges become Floating/IntegerRange (step 0)."""
    d = ParameterDescriptor(description=description, read_only=read_only)
    cons = []
    if choices:
        cons.append("one of: " + ", ".join(choices))
    if additional:
        cons.append(additional)
    d.additional_constraints = "; ".join(cons)
    if lo is not None or hi is not None:
        if integer:
            d.integer_range = [IntegerRange(
                from_value=int(lo) if lo is not None else -(2**62),
                to_value=int(hi) if hi is not None else 2**62, step=0)]
        else:
            d.floating_point_range = [FloatingPointRange(
                from_value=float(lo) if lo is not None else -FLOAT_MAX,
                to_value=float(hi) if hi is not None else FLOAT_MAX, step=0.0)]
    return d


def coerce_override(node: Node, name: str, default: Any) -> None:
    """Accept a whole number given for a floating-point parameter (``k_mot: 120000`` in a
    parameter file): rclpy would refuse the INTEGER override of a DOUBLE parameter.

    Uses the node's override table (``Node._parameter_overrides``, filled from
    ``--params-file`` / ``-p``); a no-op if rclpy keeps it elsewhere.
    """
    if not isinstance(default, float):
        return
    table = getattr(node, "_parameter_overrides", None)
    if not isinstance(table, dict) or name not in table:
        return
    p = table[name]
    from rclpy.parameter import Parameter

    if p.type_ == Parameter.Type.INTEGER:
        table[name] = Parameter(name, Parameter.Type.DOUBLE, float(p.value))


def declare(node: Node, name: str, default: Any, description: str, **kw: Any) -> Any:
    """Declare ``name`` with a descriptor (see :func:`descriptor`) and return its value."""
    coerce_override(node, name, default)
    if isinstance(default, bool):
        kw.pop("lo", None)
        kw.pop("hi", None)
    elif isinstance(default, int):
        kw.setdefault("integer", True)
    d = descriptor(description, **kw)
    return node.declare_parameter(name, default, d).value


def declare_choice(node: Node, name: str, default: str, choices: Sequence[str],
                   description: str, read_only: bool = False) -> str:
    """A string parameter restricted to ``choices`` (checked here and by :func:`check_choice`)."""
    val = declare(node, name, default, description, choices=choices, read_only=read_only)
    check_choice(name, val, choices)
    return val


def check_choice(name: str, value: Any, choices: Sequence[str]) -> None:
    """Raise ``ValueError`` (the refusal reason) if ``value`` is not one of ``choices``."""
    if value not in choices:
        raise ValueError(f"{name} must be one of {', '.join(choices)}; got {value!r}")


def refuse(reason: str) -> SetParametersResult:
    """A refusing set-parameters result."""
    return SetParametersResult(successful=False, reason=reason)


def accept() -> SetParametersResult:
    return SetParametersResult(successful=True)


PARAM_TYPE_NAMES = {ParameterType.PARAMETER_BOOL: "bool", ParameterType.PARAMETER_INTEGER: "int",
                    ParameterType.PARAMETER_DOUBLE: "double",
                    ParameterType.PARAMETER_STRING: "string"}


# --- diagnostics ----------------------------------------------------------------------------

OK, WARN, ERROR, STALE = 0, 1, 2, 3


class Diagnostics:
    """Publishes one ``diagnostic_msgs/DiagnosticStatus`` per call on ``/diagnostics``."""

    def __init__(self, node: Node, name: str, hardware_id: str = "ieds-sim") -> None:
        from diagnostic_msgs.msg import DiagnosticArray

        self.name = name
        self.hardware_id = hardware_id
        self.pub = node.create_publisher(DiagnosticArray, DIAGNOSTICS, DIAGNOSTICS_QOS)
        self.count = 0

    def publish(self, stamp_ns: int, level: int, message: str,
                values: Mapping[str, Any]) -> None:
        # serialized here (raw CDR, :func:`diagnostic_array_cdr`): building the message
        # objects took 0.7-1.5 ms once a second, which made the 1 kHz loop miss 2-3 periods
        self.pub.publish(diagnostic_array_cdr(stamp_ns, level, self.name, message,
                                              self.hardware_id, values))
        self.count += 1


def _cdr_string(buf: bytearray, text: str) -> None:
    buf.extend(b"\0" * (-(len(buf) - 4) % 4))        # align 4 (after the encapsulation)
    raw = text.encode("utf-8")
    buf.extend(struct.pack("<I", len(raw) + 1))
    buf.extend(raw)
    buf.append(0)


def diagnostic_array_cdr(stamp_ns: int, level: int, name: str, message: str,
                         hardware_id: str, values: Mapping[str, Any]) -> bytes:
    """A ``diagnostic_msgs/DiagnosticArray`` with one status as CDR bytes (little endian).

    Args:
        stamp_ns: header stamp [ns]; frame_id is empty.
        level: DiagnosticStatus level (0 OK, 1 WARN, 2 ERROR, 3 STALE).
        name, message, hardware_id: the status strings.
        values: key -> value (floats with 6 significant digits, the rest ``str``).
    """
    sec, nsec = divmod(int(stamp_ns), NS)
    buf = bytearray(b"\x00\x01\x00\x00")
    buf.extend(struct.pack("<iI", sec, nsec))
    _cdr_string(buf, "")                               # header.frame_id
    buf.extend(b"\0" * (-(len(buf) - 4) % 4))
    buf.extend(struct.pack("<IB", 1, level & 0xFF))    # one status; its level
    _cdr_string(buf, name)
    _cdr_string(buf, message)
    _cdr_string(buf, hardware_id)
    buf.extend(b"\0" * (-(len(buf) - 4) % 4))
    buf.extend(struct.pack("<I", len(values)))
    for k, v in values.items():
        _cdr_string(buf, str(k))
        _cdr_string(buf, _fmt(v))
    return bytes(buf)


def json_safe(d: Mapping[str, Any]) -> dict[str, Any]:
    """NaN/inf -> None so ``json.dumps`` writes strict JSON."""
    return {k: (None if isinstance(v, float) and not math.isfinite(v) else v)
            for k, v in d.items()}


def _fmt(v: Any) -> str:
    if isinstance(v, float):
        return f"{v:.6g}"
    return str(v)


# --- stop flag and the fast loop ------------------------------------------------------------

class StopFlag:
    """SIGINT/SIGTERM handlers that only set a flag (rclpy's own handlers are not installed).

    The loops wait at most :data:`MAX_WAIT_NS`, so a node notices within that time, then
    finishes cleanly (final messages, acks, bag close) before ``rclpy.shutdown``. A second
    signal raises ``KeyboardInterrupt``.
    """

    def __init__(self, signals: Iterable[int] = (signal.SIGINT, signal.SIGTERM)) -> None:
        self.signum: int | None = None
        for s in signals:
            signal.signal(s, self._handler)

    def _handler(self, signum: int, frame: object) -> None:
        if self.signum is not None:
            raise KeyboardInterrupt
        self.signum = signum

    def __bool__(self) -> bool:
        return self.signum is not None


#: Upper bound of a single wait (so signals and shutdown are noticed).
MAX_WAIT_NS = 50_000_000


RT_PRIORITY_ENV = "IEDS_RT_PRIORITY"
CPU_AFFINITY_ENV = "IEDS_CPU_AFFINITY"


def apply_cpu_affinity(cpus: str | None = None) -> set[int]:
    """Pin this process to ``cpus`` (``"0"``, ``"1,3"``; default: ``$IEDS_CPU_AFFINITY``).

    Called before rclpy creates its threads, so the DDS threads inherit it. Empty = leave the
    affinity. Returns the CPUs applied (empty if none or refused: a warning on stderr).
    """
    spec = os.environ.get(CPU_AFFINITY_ENV, "") if cpus is None else cpus
    if not spec.strip():
        return set()
    try:
        want = {int(c) for c in spec.split(",") if c.strip()}
        os.sched_setaffinity(0, want)
    except (ValueError, OSError) as exc:
        print(f"[WARN] {CPU_AFFINITY_ENV}={spec!r} not applied ({exc}); not pinned",
              file=sys.stderr)
        return set()
    return want


def apply_rt_priority(priority: int | None = None) -> int:
    """Run this process under SCHED_FIFO at ``priority`` (default: ``$IEDS_RT_PRIORITY``).

    Called before rclpy creates its threads, so the DDS threads inherit it. 0 = leave the
    normal scheduler. Returns the priority applied (0 if none or not permitted: a warning on
    stderr says why).
    """
    if priority is None:
        try:
            priority = int(os.environ.get(RT_PRIORITY_ENV, "0") or 0)
        except ValueError:
            print(f"ignoring {RT_PRIORITY_ENV}={os.environ.get(RT_PRIORITY_ENV)!r}: not an "
                  f"integer", file=sys.stderr)
            return 0
    if priority <= 0:
        return 0
    try:
        lo = os.sched_get_priority_min(os.SCHED_FIFO)
        hi = os.sched_get_priority_max(os.SCHED_FIFO)
        priority = max(lo, min(hi, priority))
        os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(priority))
    except (OSError, AttributeError) as exc:
        print(f"[WARN] SCHED_FIFO priority {priority} not applied ({exc}); running with the "
              f"normal scheduler", file=sys.stderr)
        return 0
    return priority


def init_ros(args: Sequence[str] | None = None) -> None:
    """``rclpy.init`` without rclpy's signal handlers (see :class:`StopFlag`), after
    :func:`apply_cpu_affinity` and :func:`apply_rt_priority`."""
    ensure_local_discovery()
    apply_cpu_affinity()
    apply_rt_priority()
    rclpy.init(args=list(args) if args is not None else sys.argv,
               signal_handler_options=rclpy.signals.SignalHandlerOptions.NO)


Handler = Callable[[Any, dict | None], None]


def _drain(sub: Any, handler: Handler) -> int:
    """Take every message waiting on one subscription and hand each to ``handler``."""
    handle, cls, raw = sub.handle, sub.msg_type, sub.raw
    n = 0
    while True:
        r = handle.take_message(cls, raw)
        if r is None:
            return n
        handler(r[0], r[1])
        n += 1


class FastLoop:
    """Wait-set loop over a node's hot subscriptions; an executor serves the rest.

    ``add(sub, handler)``: ``handler(msg, info)`` gets the message (bytes for ``raw=True``)
    and rclpy's message info (``publication_sequence_number``, ``source_timestamp``...).
    :meth:`spin_once` waits up to ``timeout_ns`` for any hot subscription, then takes every
    message ready on them. :meth:`housekeeping` runs the node's other entities (parameter
    services) through a ``SingleThreadedExecutor`` at most every ``housekeeping_s``; the
    executor may then also hand a hot message to the subscription's own callback, which is
    why subscriptions are created with :meth:`subscribe` (same handler, ``info = None``).
    """

    def __init__(self, node: Node, housekeeping_s: float = 0.05) -> None:
        self.node = node
        self._subs: list[Any] = []
        self._handlers: dict[int, tuple[Any, Handler]] = {}
        self._ws: Any = None
        self._ws_trig: Any = None
        self._triggers: list[Any] = []
        self._executor = SingleThreadedExecutor(context=node.context)
        self._executor.add_node(node)
        self._hk_ns = int(housekeeping_s * NS)
        self._next_hk = 0
        self.taken = 0

    def subscribe(self, msg_cls: type, topic: str, handler: Handler, qos_profile: QoSProfile,
                  raw: bool = True, trigger: bool = False) -> Any:
        """Create a (raw) subscription served by this loop; see :meth:`spin_once` for
        ``trigger``."""
        sub = self.node.create_subscription(msg_cls, topic, lambda m: handler(m, None),
                                            qos_profile, raw=raw)
        self.add(sub, handler, trigger)
        return sub

    def add(self, sub: Any, handler: Handler, trigger: bool = False) -> None:
        self._subs.append(sub)
        self._handlers[sub.handle.pointer] = (sub, handler)
        if trigger:
            self._triggers.append(sub)
        ctx = self.node.context.handle
        self._ws = _rclpy.WaitSet(len(self._subs), 0, 0, 0, 0, 0, ctx)
        if self._triggers:
            self._ws_trig = _rclpy.WaitSet(len(self._triggers), 0, 0, 0, 0, 0, ctx)

    def take_all(self) -> int:
        """Take every message already waiting on the hot subscriptions (no waiting)."""
        handlers = self._handlers
        n = 0
        for sub in self._subs:
            n += _drain(sub, handlers[sub.handle.pointer][1])
        self.taken += n
        return n

    def spin_once(self, timeout_ns: int, triggers_only: bool = False) -> int:
        """Wait up to ``timeout_ns`` (capped at :data:`MAX_WAIT_NS`) and handle what is ready.

        ``triggers_only``: wake only for the trigger subscriptions (the message a peer sends
        last), then take from every subscription: one wake-up of this thread per burst of
        messages instead of one per message. A caller that then still misses a message of the
        burst (DDS does not order topics) calls again with ``triggers_only=False``.
        """
        timeout_ns = max(0, min(int(timeout_ns), MAX_WAIT_NS))
        if triggers_only and self._triggers:
            ws = self._ws_trig
            ws.clear_entities()
            for sub in self._triggers:
                ws.add_subscription(sub.handle)
            ws.wait(timeout_ns)
            return self.take_all()
        ws = self._ws
        if ws is None:
            time.sleep(timeout_ns / NS)
            return 0
        ws.clear_entities()
        for sub in self._subs:
            ws.add_subscription(sub.handle)
        ws.wait(timeout_ns)
        ready = ws.get_ready_entities("subscription")
        handlers = self._handlers
        n = 0
        for ptr in ready:
            sub, h = handlers[ptr]
            n += _drain(sub, h)
        self.taken += n
        return n

    def housekeeping(self, force: bool = False) -> int:
        """Serve parameter services and the other (cold) subscriptions, rate-limited unless
        ``force``. A wait set over them is polled first (cheap); the executor runs only when
        something is ready. Returns the number of executor passes."""
        now = time.monotonic_ns()
        if not force and now < self._next_hk:
            return 0
        self._next_hk = now + self._hk_ns
        node = self.node
        hot = set(self._handlers)
        services = list(node.services)
        cold = [s for s in node.subscriptions if s.handle.pointer not in hot]
        if not services and not cold:
            return 0
        ws = _rclpy.WaitSet(len(cold), 0, 0, 0, len(services), 0, node.context.handle)
        ws.clear_entities()
        for s in cold:
            ws.add_subscription(s.handle)
        for srv in services:
            ws.add_service(srv.handle)
        ws.wait(0)
        n_ready = len(ws.get_ready_entities("subscription")) + len(
            ws.get_ready_entities("service"))
        for _ in range(min(n_ready, 32)):
            self._executor.spin_once(timeout_sec=0.0)
        return n_ready

    def destroy(self) -> None:
        self._executor.remove_node(self.node)
        self._executor.shutdown(timeout_sec=0.1)


def wait_until(cond: Callable[[], bool], timeout_s: float, loop: FastLoop | None = None,
               stop: StopFlag | None = None, poll_s: float = 0.02) -> bool:
    """Poll ``cond`` (spinning ``loop`` meanwhile) until true, timeout or stop."""
    end = time.monotonic() + timeout_s
    while True:
        if cond():
            return True
        if time.monotonic() >= end or (stop is not None and stop):
            return False
        if loop is not None:
            loop.spin_once(int(poll_s * NS))
            loop.housekeeping()
        else:
            time.sleep(poll_s)


def loads_agree(a: float, b: float) -> bool:
    """Two load torques are the same command (relative 1e-9; NaN -- none yet -- never is)."""
    return abs(a - b) <= 1e-9 * max(1.0, abs(b))


def wait_all_acked(publishers: Iterable[Any], timeout_s: float) -> bool:
    """``Publisher.wait_for_all_acked`` over several publishers within one time budget."""
    from rclpy.duration import Duration

    end = time.monotonic() + timeout_s
    ok = True
    for pub in publishers:
        left = max(0.0, end - time.monotonic())
        try:
            ok = pub.wait_for_all_acked(Duration(nanoseconds=int(left * NS))) and ok
        except Exception:  # noqa: BLE001 - best-effort publishers or a shut-down context
            ok = False
    return ok


# --- the torque supervisor (ROS-free) -------------------------------------------------------

FALLBACKS = ("zero_ramp", "hold", "zero")


@dataclass
class SupervisorEvent:
    """A state change of :class:`TorqueSupervisor` (for diagnostics)."""

    kind: str            # "timeout" | "resumed" | "resume_done"
    now_ns: int
    last_rx_ns: int
    message: str


class TorqueSupervisor:
    """Command freshness and the torque actually applied to the motor controller.

    ``update(now_ns, command_nm, last_rx_ns)`` once per loop period (steady-clock times):

    - ``ok``: the command passes through;
    - when ``now - last_rx > timeout_s`` the state becomes ``fault`` (event ``timeout``) and
      the applied torque follows the fallback: ``zero_ramp`` (towards 0 at ``ramp_nm_per_s``),
      ``hold`` (last applied value) or ``zero`` (at once);
    - when a command newer than the fault arrives the state becomes ``resuming`` (event
      ``resumed``): the applied torque moves from where the fallback left it towards the
      command at ``resume_nm_per_s`` at most, and passes through again once it has caught up
      (event ``resume_done``). So the step between two periods never exceeds
      ``max(ramp, resume) x period`` around a fault (the bound the fault test checks).
    """

    def __init__(self, period_s: float, timeout_s: float, fallback: str = "zero_ramp",
                 ramp_nm_per_s: float = 400.0, resume_nm_per_s: float = 400.0) -> None:
        if fallback not in FALLBACKS:
            raise ValueError(f"fallback must be one of {', '.join(FALLBACKS)}, got {fallback!r}")
        self.period_s = period_s
        self.timeout_ns = int(timeout_s * NS)
        self.fallback = fallback
        self.ramp = ramp_nm_per_s * period_s
        self.resume = resume_nm_per_s * period_s
        self.state = "ok"
        self.applied = 0.0
        self.faults = 0
        self.fault_since_ns = 0
        #: largest |change| of the applied torque between two periods since the last timeout,
        #: while in fault or resuming (the bumpless bound) [N·m]
        self.fault_max_step = 0.0

    def start(self, torque_nm: float) -> None:
        """Begin with ``torque_nm`` applied (the first command)."""
        self.applied = float(torque_nm)
        self.state = "ok"

    @property
    def harmonics_enabled(self) -> bool:
        """Harmonic voltages are applied only while the command stream is healthy."""
        return self.state != "fault"

    def update(self, now_ns: int, command_nm: float, last_rx_ns: int
               ) -> tuple[float, SupervisorEvent | None]:
        ev = None
        before = self.state
        if self.state != "fault" and now_ns - last_rx_ns > self.timeout_ns:
            self.state = "fault"
            self.faults += 1
            self.fault_since_ns = now_ns
            self.fault_max_step = 0.0
            ev = SupervisorEvent("timeout", now_ns, last_rx_ns,
                                 f"no command for {(now_ns - last_rx_ns) / 1e6:.2f} ms "
                                 f"(timeout {self.timeout_ns / 1e6:.2f} ms): fallback "
                                 f"{self.fallback}")
        elif self.state == "fault" and last_rx_ns > self.fault_since_ns:
            self.state = "resuming"
            ev = SupervisorEvent("resumed", now_ns, last_rx_ns,
                                 f"commands back after {(now_ns - self.fault_since_ns) / 1e6:.1f}"
                                 f" ms: ramping to the command at {self.resume / self.period_s:g}"
                                 f" N·m/s")
        a = self.applied
        if self.state == "ok":
            a = command_nm
        elif self.state == "fault":
            if self.fallback == "zero":
                a = 0.0
            elif self.fallback == "zero_ramp":
                a = a - math.copysign(min(abs(a), self.ramp), a)
        else:  # resuming
            d = command_nm - a
            if abs(d) <= self.resume:
                a = command_nm
                self.state = "ok"
                ev = ev or SupervisorEvent("resume_done", now_ns, last_rx_ns,
                                           "torque caught up with the command")
            else:
                a += math.copysign(self.resume, d)
        if before != "ok" or self.state != "ok":
            self.fault_max_step = max(self.fault_max_step, abs(a - self.applied))
        self.applied = a
        return a, ev


class RingStats:
    """Count, mean, max and percentiles of a whole run, O(1) per sample.

    A histogram of ``n_bins`` bins of ``bin_width`` (default 5 µs in ns, up to 100 ms; larger
    values count in the last bin, and ``max`` is exact): percentiles are bin centres, so a
    1 Hz report inside a 1 kHz loop costs nothing and covers every sample since the start.
    """

    def __init__(self, bin_width: float = 5_000.0, n_bins: int = 20_000) -> None:
        self.bin = float(bin_width)
        self.hist = np.zeros(n_bins, dtype=np.int64)
        self.n = 0
        self.max = 0.0
        self.sum = 0.0
        self.top = 0          # highest bin used: percentiles scan only up to it

    def add(self, x: float) -> None:
        i = int(x / self.bin)
        last = self.hist.size - 1
        i = 0 if i < 0 else last if i > last else i
        self.hist[i] += 1
        if i > self.top:
            self.top = i
        self.n += 1
        self.sum += x
        if x > self.max:
            self.max = x

    def percentiles(self, qs: Sequence[float]) -> list[float]:
        """Several percentiles (bin centres; the overflow bin reports ``max``)."""
        if not self.n:
            return [float("nan")] * len(qs)
        cum = np.cumsum(self.hist[:self.top + 1])
        out = []
        for q in qs:
            i = int(np.searchsorted(cum, q / 100.0 * self.n, side="left"))
            i = min(i, self.hist.size - 1)
            out.append(self.max if i == self.hist.size - 1 else min((i + 0.5) * self.bin,
                                                                    self.max))
        return out

    def percentile(self, q: float) -> float:
        return self.percentiles((q,))[0]

    @property
    def mean(self) -> float:
        return self.sum / self.n if self.n else float("nan")


# --- bare ping-pong (the ROS benchmark's transport baseline) ---------------------------------

PINGPONG_VARIANTS = ("executor", "typed", "raw")


def pingpong(role: str, variant: str = "raw", n: int = 5000, reliability: str = "reliable",
             depth: int = 10, timeout_s: float = 60.0) -> float:
    """One side of a bare rclpy ping-pong with the contract's message types.

    ``ping`` publishes a 7-joint ``sensor_msgs/JointState`` (like joint_states) and waits for
    the ``geometry_msgs/WrenchStamped`` answer (like motor_torque) of ``pong``, ``n`` times;
    returns round trips per second (``pong`` returns 0). Variants: ``executor`` (typed
    messages, ``SingleThreadedExecutor.spin_once``), ``typed`` (typed messages, a wait set),
    ``raw`` (serialized bytes, a wait set: what the nodes do).
    """
    from geometry_msgs.msg import WrenchStamped
    from sensor_msgs.msg import JointState

    if variant not in PINGPONG_VARIANTS:
        raise ValueError(f"variant must be one of {PINGPONG_VARIANTS}, got {variant!r}")
    init_ros([])
    node = Node(f"ieds_pingpong_{role}")
    q = qos(reliability, depth)
    raw = variant == "raw"
    got: list[Any] = []
    if role == "ping":
        pub = node.create_publisher(JointState, "/ieds_bench/ping", q)
        sub = node.create_subscription(WrenchStamped, "/ieds_bench/pong", got.append, q, raw=raw)
    else:
        pub = node.create_publisher(WrenchStamped, "/ieds_bench/pong", q)
        sub = node.create_subscription(JointState, "/ieds_bench/ping", got.append, q, raw=raw)
    ex = None
    if variant == "executor":
        ex = SingleThreadedExecutor()
        ex.add_node(node)
    ws = _rclpy.WaitSet(1, 0, 0, 0, 0, 0, node.context.handle)
    end = time.monotonic() + timeout_s

    def take_one() -> Any:
        if ex is not None:
            t_try = time.monotonic() + 0.1
            while not got:
                if time.monotonic() > end:
                    raise TimeoutError("ping-pong peer silent")
                if time.monotonic() > t_try:
                    return None
                ex.spin_once(timeout_sec=0.1)
            return got.pop(0)
        while True:
            ws.clear_entities()
            ws.add_subscription(sub.handle)
            ws.wait(100_000_000)
            r = sub.handle.take_message(sub.msg_type, raw)
            if r is not None:
                return r[0]
            if time.monotonic() > end:
                raise TimeoutError("ping-pong peer silent")
            return None

    rate = 0.0
    try:
        if role == "ping":
            if not wait_until(lambda: pub.get_subscription_count() > 0
                              and sub.get_publisher_count() > 0, timeout_s):
                raise TimeoutError("ping-pong peer not found")
            time.sleep(0.3)
            m = JointState()
            m.name = list(JOINT_NAMES)
            m.position = m.velocity = m.effort = [0.0] * 7
            lay = joint_state_layout(JOINT_NAMES, 7, 7, 7).buffer()
            warm = max(n // 20, 10)
            t0 = 0.0

            def send(k: int) -> None:
                if raw:
                    lay.set_stamp(k)
                    pub.publish(lay.tobytes())
                else:
                    m.header.stamp.nanosec = k
                    pub.publish(m)

            for k in range(n + warm):
                if k == warm:
                    t0 = time.perf_counter()
                send(k)
                sent = time.monotonic()
                while True:       # the answer to ping k (a lost first ping is sent again)
                    r = take_one()
                    st = -1 if r is None else (read_stamp_ns(r) if raw
                                               else r.header.stamp.nanosec)
                    if st == k:
                        break
                    if time.monotonic() - sent > 0.5:
                        send(k)
                        sent = time.monotonic()
            rate = n / (time.perf_counter() - t0)
        else:
            w = WrenchStamped()
            wl = wrench_stamped_layout().buffer()
            last = time.monotonic() + timeout_s / 2      # generous before the first ping
            while time.monotonic() - last < 2.0:        # ends 2 s after the last ping
                r = take_one()
                if r is None:
                    continue
                last = time.monotonic()
                if raw:
                    wl.set_stamp(read_stamp_ns(r))
                    pub.publish(wl.tobytes())
                else:
                    w.header = r.header
                    pub.publish(w)
    except TimeoutError:
        if role == "ping":
            raise
    finally:
        if ex is not None:
            ex.shutdown(timeout_sec=0.1)
        node.destroy_node()
        rclpy.try_shutdown()
    return rate


if __name__ == "__main__":  # python -m ieds_plant.ros_common pingpong ping raw 5000 reliable 60 10
    if len(sys.argv) >= 4 and sys.argv[1] == "pingpong":
        _n = int(sys.argv[4]) if len(sys.argv) > 4 else 5000
        _rel = sys.argv[5] if len(sys.argv) > 5 else "reliable"
        _r = pingpong(sys.argv[2], sys.argv[3], _n, _rel,
                      depth=int(sys.argv[7]) if len(sys.argv) > 7 else 10,
                      timeout_s=float(sys.argv[6]) if len(sys.argv) > 6 else 60.0)
        if sys.argv[2] == "ping":
            print(f"IEDS_PINGPONG {_r:.1f}", flush=True)


def run_node_main(name: str, make: Callable[[StopFlag], Node], argv: Sequence[str] | None,
                  errors: Sequence[tuple[type | tuple[type, ...], str, int]],
                  cleanup: Callable[[Node], None] | None = None) -> int:
    """The ``main()`` of every node: init, build, run, map errors to exit codes, clean up.

    Args:
        name: node name for messages (``plant_node: invalid parameters: ...``).
        make: builds the node from the stop flag.
        argv: command line (``None``: ``sys.argv``).
        errors: ``(exception types, label, exit code)``, first match wins; the message is
            ``"<name>: <label>: <exception>"`` on stderr.
        cleanup: called with the node before it is destroyed (close bags, buses, wait sets).

    Returns:
        The node's exit code (``run()``'s return value, or the mapped error code; 0 on Ctrl-C).
    """
    init_ros(argv if argv is not None else sys.argv)
    stop = StopFlag()
    node = None
    code = 0
    try:
        node = make(stop)
        # everything built so far (rclpy, numba, numpy, the node) lives for the whole run:
        # move it out of the collector so a full collection cannot stall the loop
        gc.collect()
        gc.freeze()
        code = node.run()
    except KeyboardInterrupt:
        code = 0
    except Exception as exc:  # noqa: BLE001 - mapped below or re-raised
        for types, label, exit_code in errors:
            if isinstance(exc, types):
                print(f"{name}: {label}: {exc}", file=sys.stderr, flush=True)
                code = exit_code
                break
        else:
            raise
    finally:
        if node is not None:
            if cleanup is not None:
                cleanup(node)
            elif hasattr(node, "loop"):
                node.loop.destroy()
            node.destroy_node()
        rclpy.try_shutdown()
    return code

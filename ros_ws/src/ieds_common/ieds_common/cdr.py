"""Fixed-shape CDR messages (XCDR1, little endian): one layout builder for nodes and bags.

The contract's state and command messages have a constant shape (the same names, array
lengths and frame_id every time), so a :class:`FixedLayout` knows the byte offset of every
numeric field:

- the nodes publish from a pre-serialized :class:`CdrBuffer` whose fields are numpy views
  (``Publisher.publish(bytes)``) and read ``raw=True`` subscriptions with :meth:`FixedLayout.read`
  after :meth:`FixedLayout.matches` -- no Python message object per message;
- the bag tools encode and decode blocks of thousands of messages at once
  (:meth:`FixedLayout.encode`, :meth:`FixedLayout.matches_rows`, :meth:`FixedLayout.decode`).

Alignment padding and the encapsulation options are never compared: rclpy leaves them
uninitialised. ROS-free (numpy only); equality with the rosbags serializer is tested.
"""
from __future__ import annotations

import re
import struct
from collections.abc import Sequence
from functools import lru_cache
from typing import Any

import numpy as np

from ieds_common.contract import CLOCK_TYPE, JOINT_STATE, VECTOR3_STAMPED, WRENCH_STAMPED
from ieds_common.errors import ContractError

NS = 1_000_000_000
#: Byte offset of the first ``builtin_interfaces/Time`` (after the 4-byte encapsulation).
STAMP_OFFSET = 4

Field = tuple[int, int, str]  # (byte offset, count, dtype)


class FixedLayout:
    """Byte layout of a fixed-shape CDR message, built by the ``*_layout`` functions below.

    Attributes:
        msgtype: ROS type name.
        template: the message with every field zero (bytes).
        fields: field name -> ``(byte offset, count, dtype)`` (``sec``, ``nanosec``,
            ``position``, ``vector``, ``force``...).
        const_mask: per byte, True where received bytes must equal the template.
        size: length of the message in bytes.
    """

    __slots__ = ("msgtype", "template", "fields", "const_mask", "size", "_u8", "_spans")

    def __init__(self, msgtype: str, template: bytes, fields: dict[str, Field],
                 const_mask: Sequence[bool]) -> None:
        self.msgtype = msgtype
        self.template = bytes(template)
        self.fields = dict(fields)
        self.const_mask = np.array(const_mask, dtype=bool)
        self.size = len(self.template)
        self._u8 = np.frombuffer(self.template, dtype=np.uint8)
        # runs of constant bytes, for the per-message check of the nodes' hot path
        spans: list[tuple[int, int, bytes]] = []
        start = None
        for i, c in enumerate([*self.const_mask.tolist(), False]):
            if c and start is None:
                start = i
            elif not c and start is not None:
                spans.append((start, i, self.template[start:i]))
                start = None
        self._spans = spans

    # -- one message (nodes) --------------------------------------------------------------
    def buffer(self) -> CdrBuffer:
        """A new writable message of this layout (fields zero)."""
        return CdrBuffer(self)

    def matches(self, data: bytes) -> bool:
        """True if one received message has this layout (length and constant bytes; trailing
        bytes, which rclpy may append, are allowed)."""
        if len(data) < self.size:
            return False
        return all(data[s:e] == const for s, e, const in self._spans)

    def read(self, data: bytes, name: str) -> np.ndarray:
        """Field ``name`` of one message (a read-only view, no copy)."""
        off, count, dtype = self.fields[name]
        return np.frombuffer(data, dtype=dtype, count=count, offset=off)

    # -- blocks of messages (bags) --------------------------------------------------------
    def encode(self, n: int, **values: Any) -> np.ndarray:
        """``(n, size)`` uint8 rows; ``values[name]`` broadcast to ``(n, count)`` (``stamp_ns``
        fills ``sec``/``nanosec``)."""
        rows = np.repeat(self._u8[None, :], n, axis=0)
        if "stamp_ns" in values:
            st = np.asarray(values.pop("stamp_ns"), dtype=np.int64).reshape(-1)
            values["sec"], values["nanosec"] = np.divmod(st, NS)
        for name, val in values.items():
            off, count, dtype = self.fields[name]
            arr = np.broadcast_to(np.asarray(val, dtype=dtype).reshape(n, -1), (n, count))
            itemsize = np.dtype(dtype).itemsize
            rows[:, off:off + count * itemsize] = np.ascontiguousarray(arr).view(np.uint8)
        return rows

    def matches_rows(self, rows: np.ndarray) -> np.ndarray:
        """Boolean per row of ``(n, size)`` bytes: the constant bytes equal the template's."""
        mask = self.const_mask
        ok: np.ndarray = np.all(rows[:, mask] == self._u8[mask], axis=1)
        return ok

    def decode(self, rows: np.ndarray, name: str) -> np.ndarray:
        """Field ``name`` of every row: ``(n, count)`` (``(n,)`` int64 for ``stamp_ns``)."""
        if name == "stamp_ns":
            sec = self.decode(rows, "sec")[:, 0].astype(np.int64)
            return sec * NS + self.decode(rows, "nanosec")[:, 0].astype(np.int64)
        off, count, dtype = self.fields[name]
        itemsize = np.dtype(dtype).itemsize
        block = np.ascontiguousarray(rows[:, off:off + count * itemsize])
        out: np.ndarray = block.view(np.dtype(dtype).newbyteorder("<"))
        return out.reshape(rows.shape[0], count)


class CdrBuffer:
    """A pre-serialized message whose numeric fields are numpy views (``buf[name][:] = x``)."""

    __slots__ = ("layout", "buf", "views")

    def __init__(self, layout: FixedLayout) -> None:
        self.layout = layout
        self.buf = bytearray(layout.template)
        self.views = {name: np.frombuffer(self.buf, dtype=dtype, count=count, offset=off)
                      for name, (off, count, dtype) in layout.fields.items()}

    def __getitem__(self, name: str) -> np.ndarray:
        return self.views[name]

    def set_stamp(self, stamp_ns: int) -> None:
        """Write the header stamp (or a Clock's time) [ns]."""
        sec, nsec = divmod(int(stamp_ns), NS)
        struct.pack_into("<iI", self.buf, STAMP_OFFSET, sec, nsec)

    def tobytes(self) -> bytes:
        """The message's bytes (a copy)."""
        return bytes(self.buf)


def read_stamp_ns(data: bytes) -> int:
    """The first ``builtin_interfaces/Time`` of a CDR message (its header stamp, or the time of
    a ``rosgraph_msgs/Clock``), in ns. Every contract message starts with one."""
    sec, nsec = struct.unpack_from("<iI", data, STAMP_OFFSET)
    return int(sec) * NS + int(nsec)


class _Builder:
    """Builds a template, its constant-byte mask and the field offsets; alignment is relative
    to the CDR body (after the encapsulation)."""

    def __init__(self) -> None:
        self.buf = bytearray(b"\x00\x01\x00\x00")
        self.const = [True, True, False, False]   # bytes 2-3: options, not compared
        self.fields: dict[str, Field] = {}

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
        return FixedLayout(msgtype, bytes(self.buf), self.fields, self.const)


def joint_state_layout(names: Sequence[str], n_pos: int, n_vel: int, n_eff: int,
                       frame_id: str = "") -> FixedLayout:
    """sensor_msgs/JointState with these names, array lengths and frame_id."""
    return _joint_state_layout(tuple(names), int(n_pos), int(n_vel), int(n_eff), frame_id)


@lru_cache(maxsize=64)
def _joint_state_layout(names: tuple[str, ...], n_pos: int, n_vel: int, n_eff: int,
                        frame_id: str) -> FixedLayout:
    b = _Builder()
    b.header(frame_id)
    b.u32(len(names))
    for n in names:
        b.string(n)
    for fname, count in (("position", n_pos), ("velocity", n_vel), ("effort", n_eff)):
        b.u32(count)
        b.var(fname, count, "<f8")
    return b.build(JOINT_STATE)


def _stamped_vectors(msgtype: str, frame_id: str, names: Sequence[str]) -> FixedLayout:
    """A header followed by ``names``, each a geometry_msgs/Vector3 (x, y, z)."""
    b = _Builder()
    b.header(frame_id)
    for name in names:
        b.var(name, 3, "<f8")
    return b.build(msgtype)


@lru_cache(maxsize=16)
def vector3_stamped_layout(frame_id: str = "") -> FixedLayout:
    """geometry_msgs/Vector3Stamped; field ``vector`` = (x, y, z)."""
    return _stamped_vectors(VECTOR3_STAMPED, frame_id, ("vector",))


@lru_cache(maxsize=16)
def wrench_stamped_layout(frame_id: str = "") -> FixedLayout:
    """geometry_msgs/WrenchStamped; fields ``force`` and ``torque`` (x, y, z each)."""
    return _stamped_vectors(WRENCH_STAMPED, frame_id, ("force", "torque"))


@lru_cache(maxsize=4)
def clock_layout() -> FixedLayout:
    """rosgraph_msgs/Clock."""
    b = _Builder()
    b.var("sec", 1, "<i4")
    b.var("nanosec", 1, "<u4")
    return b.build(CLOCK_TYPE)


def layout_of(msg: Any) -> FixedLayout | None:
    """The layout matching a decoded message's shape (rosbags or rclpy message), or None for a
    type without one."""
    t = getattr(msg, "__msgtype__", None)
    if t == JOINT_STATE:
        return joint_state_layout(tuple(msg.name), len(msg.position), len(msg.velocity),
                                  len(msg.effort), msg.header.frame_id)
    if t == VECTOR3_STAMPED:
        return vector3_stamped_layout(msg.header.frame_id)
    if t == WRENCH_STAMPED:
        return wrench_stamped_layout(msg.header.frame_id)
    if t == CLOCK_TYPE:
        return clock_layout()
    return None


# --- batches (docs/interfaces.md *batches*) ---------------------------------------------------

BATCH_FRAME_RE = re.compile(r"^dt_ns=(\d+)$")


def batch_frame_id(dt_ns: int) -> str:
    """``header.frame_id`` of a batch message: its sample period, ``dt_ns=<n>``."""
    return f"dt_ns={int(dt_ns)}"


def parse_batch_dt_ns(frame_id: str) -> int:
    """Sample period [ns] of a batch message's ``header.frame_id`` (``dt_ns=<n>``).

    Raises:
        ContractError: the frame_id is not ``dt_ns=<positive integer>``.
    """
    m = BATCH_FRAME_RE.match(frame_id)
    if not m or int(m.group(1)) <= 0:
        raise ContractError(f"batch frame_id {frame_id!r} is not 'dt_ns=<sample period in ns>'")
    return int(m.group(1))

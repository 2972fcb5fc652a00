"""Fixed-shape CDR messages (XCDR1, little endian): one layout builder for nodes and bags.

The contract's state and command messages have a constant shape (the same names, array
lengths and frame_id every time), so a :class:`FixedLayout` knows the byte offset of every
numeric field:

- the nodes publish from a pre-serialized :class:`CdrBuffer` whose fields are numpy views
  (``Publisher.publish(bytes)``) and read ``raw=True`` subscriptions with :meth:`FixedLayout.read`
  after :meth:`FixedLayout.matches` -- no Python message object per message;
- the bag tools encode and decode blocks of thousands of messages at once
  (:meth:`FixedLayout.encode`, :meth:`FixedLayout.matches_rows`, :meth:`FixedLayout.decode`).

The contract v2 layouts: :func:`state_layout` / :func:`state_buffer` (``/ieds/state``),
:func:`command_layout` (``/ieds/command``) and :func:`batch_layout` with the
:class:`BatchAccumulator` that gathers N periods of full-rate samples into one batch message.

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

from ieds_common.contract import (
    CLOCK_TYPE,
    COMMAND_NAMES,
    JOINT_NAMES,
    JOINT_STATE,
    STATE_HARMONIC,
    STATE_I_ABC,
    STATE_I_DQ,
    STATE_INDEX,
    STATE_JOINTS,
    STATE_NAMES,
    VECTOR3_STAMPED,
    WRENCH_STAMPED,
)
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

    __slots__ = ("msgtype", "template", "fields", "const_mask", "size", "_u8", "_spans",
                 "_head", "_tail")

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
        # the hot path: one comparison of everything from the frame_id to the first numeric
        # field (a publisher that zeroes its padding, as ours do), then the few constant runs
        # after it; a mismatch there is checked run by run (rclpy's padding is garbage)
        first_var = min((off for off, _, _ in self.fields.values() if off > STAMP_OFFSET + 8),
                        default=self.size)
        self._head = (STAMP_OFFSET + 8, first_var, self.template[STAMP_OFFSET + 8:first_var])
        self._tail = [sp for sp in spans if sp[0] >= first_var]

    # -- one message (nodes) --------------------------------------------------------------
    def buffer(self) -> CdrBuffer:
        """A new writable message of this layout (fields zero)."""
        return CdrBuffer(self)

    def matches(self, data: bytes) -> bool:
        """True if one received message has this layout (length and constant bytes; trailing
        bytes, which rclpy may append, are allowed)."""
        if len(data) < self.size:
            return False
        a, b, head = self._head
        if data[a:b] == head and data[:2] == self.template[:2]:
            return all(data[s:e] == const for s, e, const in self._tail)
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


def batch_span_ns(data: bytes) -> int:
    """Time one batch message covers [ns]: its number of samples x the sample period of its
    frame_id (any length: a v2 batch carries N periods, a short one at the end of a run).
    0 for a message that is not a batch (or is malformed)."""
    try:
        off = 12                                    # encapsulation 4 + stamp 8
        (n,) = struct.unpack_from("<I", data, off)
        frame_id = bytes(data[off + 4:off + 4 + n]).rstrip(b"\x00").decode()
        off += 4 + n
        off += (-(off - 4)) % 4
        (count,) = struct.unpack_from("<I", data, off)
        off += 4
        for _ in range(count):
            off += (-(off - 4)) % 4
            (n,) = struct.unpack_from("<I", data, off)
            off += 4 + n
        off += (-(off - 4)) % 4
        (samples,) = struct.unpack_from("<I", data, off)
        return int(samples) * parse_batch_dt_ns(frame_id)
    except (struct.error, UnicodeDecodeError, ContractError):
        return 0


def parse_batch_dt_ns(frame_id: str) -> int:
    """Sample period [ns] of a batch message's ``header.frame_id`` (``dt_ns=<n>``).

    Raises:
        ContractError: the frame_id is not ``dt_ns=<positive integer>``.
    """
    m = BATCH_FRAME_RE.match(frame_id)
    if not m or int(m.group(1)) <= 0:
        raise ContractError(f"batch frame_id {frame_id!r} is not 'dt_ns=<sample period in ns>'")
    return int(m.group(1))


def batch_layout(names: Sequence[str], n_samples: int, dt_ns: int) -> FixedLayout:
    """A batch message (docs/interfaces.md *batches*): JointState with ``names`` (three
    channels: position, velocity, effort) of ``n_samples`` samples each, frame_id
    ``dt_ns=<dt_ns>``."""
    return joint_state_layout(tuple(names), n_samples, n_samples, n_samples,
                              batch_frame_id(dt_ns))


# --- contract v2: one state and one command per period -----------------------------------------

@lru_cache(maxsize=1)
def state_layout() -> FixedLayout:
    """``/ieds/state``: JointState with :data:`~ieds_common.contract.STATE_NAMES`, 18 values
    in each array (velocity and effort NaN for the electrical channels), empty frame_id."""
    n = len(STATE_NAMES)
    return joint_state_layout(STATE_NAMES, n, n, n)


def state_buffer() -> CdrBuffer:
    """A writable ``/ieds/state`` whose electrical channels' velocity and effort are NaN (the
    contract); the writer fills the stamp, ``position`` and the joints' velocity/effort."""
    buf = state_layout().buffer()
    nj = len(JOINT_NAMES)
    buf["velocity"][nj:] = np.nan
    buf["effort"][nj:] = np.nan
    return buf


def fill_state(buf: CdrBuffer, stamp_ns: int, position: Any, velocity: Any, effort: Any,
               i_dq: Sequence[float], theta_e: float, i_abc: Sequence[float],
               harmonic: Any, omega_e: float) -> bytes:
    """Write one period's state into ``buf`` (from :func:`state_buffer`) and return its bytes.

    Args:
        buf: the state buffer (reused every period).
        stamp_ns: the period's stamp [ns].
        position, velocity, effort: the seven joints [rad, rad/s, N*m], shape (7,).
        i_dq: (i_d, i_q) [A].
        theta_e: electrical angle [rad].
        i_abc: (i_a, i_b, i_c) [A] at the stamp.
        harmonic: the filtered harmonic-frame currents (i_d5, i_q5, i_d7, i_q7) [A], (4,).
        omega_e: electrical speed [rad/s].
    """
    buf.set_stamp(stamp_ns)
    pos = buf.views["position"]
    pos[STATE_JOINTS] = position
    buf.views["velocity"][STATE_JOINTS] = velocity
    buf.views["effort"][STATE_JOINTS] = effort
    pos[STATE_I_DQ] = i_dq
    pos[_THETA_E] = theta_e
    pos[STATE_I_ABC] = i_abc
    pos[STATE_HARMONIC] = harmonic
    pos[_OMEGA_E] = omega_e
    return bytes(buf.buf)


_THETA_E, _OMEGA_E = STATE_INDEX["theta_e"], STATE_INDEX["omega_e"]


@lru_cache(maxsize=1)
def command_layout() -> FixedLayout:
    """``/ieds/command``: JointState with :data:`~ieds_common.contract.COMMAND_NAMES`, the
    values in ``position``, velocity and effort empty, empty frame_id."""
    return joint_state_layout(COMMAND_NAMES, len(COMMAND_NAMES), 0, 0)


class BatchAccumulator:
    """Gathers the full-rate samples of N periods into one batch message (v2: a batch every
    N periods, docs/interfaces.md *batches*); ROS-free, used by the plant and the bridge.

    :meth:`add` appends one period's samples of the three channels; a full batch, or the
    samples gathered so far when the new ones do not follow on (a missing period: a batch's
    samples are always contiguous, ``t[k] = stamp + k * dt``), comes back as message bytes.
    :meth:`flush` returns what is left at the end of a run (a shorter batch).

    Args:
        names: the three channel names (e.g. ``i_a, i_b, i_c``).
        samples_per_period: samples each :meth:`add` brings (> 0).
        periods: periods per message, N (> 0).
        dt_ns: sample period [ns] (> 0).

    Raises:
        ContractError: a count below 1.
    """

    __slots__ = ("names", "dt_ns", "capacity", "buf", "_pos", "_vel", "_eff", "n",
                 "first_ns")

    def __init__(self, names: Sequence[str], samples_per_period: int, periods: int,
                 dt_ns: int) -> None:
        if int(samples_per_period) < 1 or int(periods) < 1 or int(dt_ns) < 1:
            raise ContractError(f"batch of {periods} periods x {samples_per_period} samples, "
                                f"dt {dt_ns} ns: each must be >= 1")
        self.names = tuple(names)
        self.dt_ns = int(dt_ns)
        self.capacity = int(samples_per_period) * int(periods)
        self.buf = batch_layout(self.names, self.capacity, self.dt_ns).buffer()
        self._pos = self.buf.views["position"]
        self._vel = self.buf.views["velocity"]
        self._eff = self.buf.views["effort"]
        self.n = 0
        self.first_ns = 0

    def add(self, first_ns: int, a: Any, b: Any, c: Any, follows: bool | None = None
            ) -> tuple[bytes, ...]:
        """Append one period: the stamp of its first sample [ns] and the three channels'
        samples (equal lengths). Returns the finished messages (usually none, one when the
        batch is full, a short one first if the period does not follow on).

        Args:
            first_ns: stamp of the period's first sample [ns].
            a, b, c: the three channels' samples.
            follows: whether the samples follow the previous period's without a gap; None:
                judged from ``first_ns`` (exactly one batch sample period after the last
                sample). A bench whose stamps are host receive times jitters by some µs, so
                the bridge says it from the senders' alive counters instead.

        Raises:
            ContractError: more samples than fit into one batch.
        """
        out: tuple[bytes, ...] = ()
        k = len(a)
        n = self.n
        if follows is None:
            follows = first_ns == self.first_ns + n * self.dt_ns
        if n and not follows:
            out = (self._partial(),)
            n = 0
        if n + k > self.capacity:
            raise ContractError(f"{k} samples do not fit a batch of {self.capacity} "
                                f"({n} already in it)")
        if n == 0:
            self.first_ns = int(first_ns)
        self._pos[n:n + k] = a
        self._vel[n:n + k] = b
        self._eff[n:n + k] = c
        n += k
        if n == self.capacity:
            self.buf.set_stamp(self.first_ns)
            self.n = 0
            return (*out, bytes(self.buf.buf))
        self.n = n
        return out

    def flush(self) -> bytes | None:
        """The samples gathered but not yet sent, as a shorter batch (None: nothing left)."""
        if not self.n:
            return None
        return self._partial()

    def _partial(self) -> bytes:
        n, self.n = self.n, 0
        m = batch_layout(self.names, n, self.dt_ns).buffer()
        m.set_stamp(self.first_ns)
        m["position"][:] = self._pos[:n]
        m["velocity"][:] = self._vel[:n]
        m["effort"][:] = self._eff[:n]
        return m.tobytes()

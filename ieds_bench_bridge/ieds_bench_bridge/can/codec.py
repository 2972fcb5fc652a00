"""Bench codec: the DBC's bit layouts plus alive counter, checksum and range protection.

No bus, no ROS. cantools loads and checks the DBC (:func:`~ieds_bench_bridge.can.dbc.load_dbc`);
each message is then compiled once into a fixed bit layout
(:class:`~ieds_bench_bridge.can.layout.FrameLayout`, checked against cantools' encoding), and
encoding and decoding are integer arithmetic on that layout, with the per-message facts (signal
set, raw bounds, scale and offset, the checksum state after its prefix) computed at load.

:meth:`BenchCodec.encode` fills the alive counter and the checksum itself and refuses NaN/inf
or out-of-range values (or clamps them, reporting what it clamped).
:meth:`BenchCodec.decode` never raises for bus input: every bad frame comes back as a
:class:`Rejection` with a :class:`RejectReason`, counted in :attr:`BenchCodec.stats`.

Protection (docs/can.md): each message's alive counter and checksum come from its spec
(:class:`~ieds_bench_bridge.can.protection.Protection`: a bench mapping's, or the shipped DBC's
rule). The shipped DBC: a 4-bit ``counter`` and CRC-8/SAE-J1850 (AUTOSAR ``Crc_CalculateCRC8``:
polynomial 0x1D, initial value 0xFF, final XOR 0xFF, no reflection; check value 0x4B for
``b"123456789"``) in the last byte, over the 11-bit frame id as two bytes little-endian (low byte
first), then every payload byte except the last. Multiplexed messages decode to the signals of
the page the multiplexer selects; float signals carry IEEE bits; 29-bit ids are their own ids.
"""
from __future__ import annotations

import enum
import math
import struct
import threading
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path
from types import MappingProxyType
from typing import Any

from cantools.database.can import Database, Message

from ieds_bench_bridge.can.dbc import (
    COUNTER_MODULO,
    MessageSpec,
    SignalSpec,
    load_dbc,
    message_specs,
)
from ieds_bench_bridge.can.layout import FrameLayout
from ieds_bench_bridge.can.protection import crc8, crc8_table
from ieds_bench_bridge.errors import CanCodecError, FrameRejected

CRC8_POLY = 0x1D
CRC8_INIT = 0xFF
CRC8_XOROUT = 0xFF
_CRC8_TABLE = crc8_table(CRC8_POLY)


def crc8_sae_j1850(data: bytes | bytearray) -> int:
    """CRC-8/SAE-J1850 of ``data`` (poly 0x1D, init 0xFF, xorout 0xFF).

    Args:
        data: bytes to protect.

    Returns:
        The CRC, 0..255.
    """
    return crc8(data, CRC8_POLY, CRC8_INIT, CRC8_XOROUT)


def _crc8_id_state(frame_id: int) -> int:
    """CRC-8/SAE-J1850 register after the frame id's 2 bytes (little-endian), before the
    payload and the final XOR: constant per id, so the codec computes it once."""
    return _crc_continue(_CRC8_TABLE, CRC8_INIT, frame_id.to_bytes(2, "little"))


def _crc_continue(table: tuple[int, ...], state: int, data: bytes | bytearray) -> int:
    """The CRC register ``state`` after ``data`` (no final XOR)."""
    crc = state
    for byte in data:
        crc = table[crc ^ byte]
    return crc


def frame_crc(frame_id: int, payload: bytes | bytearray) -> int:
    """CRC of a frame of the shipped DBC: over the id (2 bytes, little-endian) and
    ``payload[:-1]``.

    Equal to ``crc8_sae_j1850(frame_id.to_bytes(2, "little") + bytes(payload[:-1]))``.

    Args:
        frame_id: 11-bit arbitration id.
        payload: the whole payload; its last byte (the CRC byte) is not covered.

    Returns:
        The CRC byte value.
    """
    return _crc_continue(_CRC8_TABLE, _crc8_id_state(frame_id), bytes(payload[:-1])) ^ (
        CRC8_XOROUT)


_isfinite = math.isfinite

#: ``bytes((i,))`` for every byte value (the CRC byte appended to a payload).
_ONE_BYTE = tuple(bytes((i,)) for i in range(256))


class RejectReason(enum.Enum):
    """Why a received frame was rejected (checked in this order)."""

    UNKNOWN_ID = "unknown_id"
    WRONG_FORMAT = "wrong_format"  # a CAN FD message arrived in a classic frame
    WRONG_LENGTH = "wrong_length"
    BAD_CRC = "bad_crc"
    RESERVED_BITS = "reserved_bits"  # bits no signal owns are not zero: not our encoding
    UNDECODABLE = "undecodable"
    OUT_OF_RANGE = "out_of_range"
    REPEATED_COUNTER = "repeated_counter"  # same counter as the last accepted one (frozen sender)
    STALE_COUNTER = "stale_counter"  # counter went backwards (older frame)


@dataclass(frozen=True)
class DecodedFrame:
    """An accepted frame.

    Attributes:
        name: message name.
        frame_id: arbitration id.
        signals: physical values by signal name (counter and CRC excluded), read-only.
        counter: the alive counter (0 for a message without one).
        lost_frames: frames missing since the previous accepted one of this id (counter gap).
    """

    name: str
    frame_id: int
    signals: Mapping[str, float]
    counter: int
    lost_frames: int = 0

    accepted = True

    def __getitem__(self, signal: str) -> float:
        return self.signals[signal]


@dataclass(frozen=True)
class Rejection:
    """A rejected frame.

    Attributes:
        frame_id: arbitration id as received.
        reason: why.
        detail: human-readable detail naming the message, signal and value where known.
        name: message name if the id is known.
    """

    frame_id: int
    reason: RejectReason
    detail: str
    name: str | None = None

    accepted = False


@dataclass(frozen=True)
class ClampEvent:
    """One value clamped during encoding (``clamp=True``)."""

    message: str
    signal: str
    requested: float
    applied: float


@dataclass(frozen=True)
class EncodedFrame:
    """An encoded frame ready for the bus.

    Attributes:
        name: message name.
        arbitration_id: 11-bit id.
        data: payload with counter and CRC filled.
        is_fd: the message is a CAN FD message (must go out as an FD frame).
        counter: the alive counter used.
        signals: the physical values actually encoded (after clamping and wrapping).
        clamped: values that were out of range and clamped.
    """

    name: str
    arbitration_id: int
    data: bytes
    is_fd: bool
    counter: int
    signals: Mapping[str, float]
    clamped: tuple[ClampEvent, ...] = ()


_new = object.__new__


def _decoded_frame(
    name: str, frame_id: int, signals: Mapping[str, float], counter: int, lost_frames: int
) -> DecodedFrame:
    """``DecodedFrame(...)`` without the frozen dataclass' ``object.__setattr__`` per field
    (the same object, no ``__post_init__`` to skip; a third of the cost at 1 kHz per id)."""
    frame: DecodedFrame = _new(DecodedFrame)
    d = frame.__dict__
    d["name"] = name
    d["frame_id"] = frame_id
    d["signals"] = signals
    d["counter"] = counter
    d["lost_frames"] = lost_frames
    return frame


def _encoded_frame(
    name: str,
    arbitration_id: int,
    data: bytes,
    is_fd: bool,
    counter: int,
    signals: Mapping[str, float],
    clamped: tuple[ClampEvent, ...],
) -> EncodedFrame:
    """``EncodedFrame(...)`` the same way as :func:`_decoded_frame`."""
    frame: EncodedFrame = _new(EncodedFrame)
    d = frame.__dict__
    d["name"] = name
    d["arbitration_id"] = arbitration_id
    d["data"] = data
    d["is_fd"] = is_fd
    d["counter"] = counter
    d["signals"] = signals
    d["clamped"] = clamped
    return frame


@dataclass
class CodecStats:
    """Counters of a codec (all mutation under the codec's lock).

    Attributes:
        accepted: accepted frames by id.
        rejected: rejected frames by reason.
        rejected_by_id: rejected frames by id and reason.
        lost_frames: frames missing by id (counter gaps of accepted frames).
        encoded: encoded frames by message name.
        clamped: clamped values by ``message.signal``.
    """

    accepted: dict[int, int] = field(default_factory=dict)
    rejected: dict[RejectReason, int] = field(default_factory=dict)
    rejected_by_id: dict[int, dict[RejectReason, int]] = field(default_factory=dict)
    lost_frames: dict[int, int] = field(default_factory=dict)
    encoded: dict[str, int] = field(default_factory=dict)
    clamped: dict[str, int] = field(default_factory=dict)

    @property
    def total_accepted(self) -> int:
        """Accepted frames, all ids."""
        return sum(self.accepted.values())

    @property
    def total_rejected(self) -> int:
        """Rejected frames, all reasons."""
        return sum(self.rejected.values())

    def as_dict(self) -> dict[str, Any]:
        """Plain JSON-able copy (ids as ``0x...`` strings, reasons by value)."""
        return {
            "accepted": {f"0x{k:03X}": v for k, v in sorted(self.accepted.items())},
            "rejected": {r.value: n for r, n in self.rejected.items()},
            "rejected_by_id": {
                f"0x{k:03X}": {r.value: n for r, n in v.items()}
                for k, v in sorted(self.rejected_by_id.items())
            },
            "lost_frames": {f"0x{k:03X}": v for k, v in sorted(self.lost_frames.items())},
            "encoded": dict(self.encoded),
            "clamped": dict(self.clamped),
            "total_accepted": self.total_accepted,
            "total_rejected": self.total_rejected,
        }


def _bump(counts: dict[Any, int], key: Any, n: int = 1) -> None:
    counts[key] = counts.get(key, 0) + n


class _Compiled:
    """One message as the run-time paths use it, computed once at load.

    Attributes:
        spec: the message's spec.
        layout: its bit layout (payload signals in spec order, then counter and checksum).
        known: names of the payload signals.
        conv: ``(name, scale, offset)`` per payload signal (spec order): the physical value
            is ``raw * scale + offset`` as cantools converts it, with ints where cantools'
            conversion gives ints (scale 1 and offset 0, or integer scale and offset), else
            cantools' own scale and offset; a signal a mapping converts (SI units, sign) has
            the converted float scale and offset.
        checks: ``(index, raw_min, raw_max, signal)`` of the payload signals whose DBC range
            is narrower than their bit field, in spec order (the others cannot be out of
            range: the decode range check skips them).
        unused: bits no signal owns, in ``int.from_bytes(payload, "little")``.
        counter_index: position of the counter in the layout's order (None: no counter).
        modulo: the counter's modulo.
        checksum: the checksum (None: none).
        checksum_byte: its byte.
        crc_table: the CRC table when the checksum is a CRC in the last byte (the fast path),
            else None.
        crc_state: the CRC register after the prefix (fast path; counter-independent).
        xorout: the checksum's final XOR (fast path).
        floats: ``(index, struct format)`` of the float payload signals.
        mux_index: the multiplexer's position among the payload signals (None: none).
        mux_values: each payload signal's selector value (None: always present).
    """

    __slots__ = ("spec", "layout", "known", "conv", "checks", "unused", "counter_index",
                 "modulo", "checksum", "checksum_byte", "crc_table", "crc_state", "xorout",
                 "floats", "mux_index", "mux_values", "n_payload", "alt_prefix")

    def __init__(self, spec: MessageSpec, msg: Message) -> None:
        self.spec = spec
        prot = spec.protection
        self.layout = FrameLayout.from_message(msg, trailing=prot.signals)
        names = tuple(s.name for s in spec.signals)
        if self.layout.names != (*names, *prot.signals):
            raise CanCodecError(
                f"message {spec.name}: layout order {self.layout.names} is not the spec's "
                f"{names} + {prot.signals}"
            )
        self.known = frozenset(names)
        self.n_payload = len(names)
        conv: list[tuple[str, Any, Any]] = []
        floats: list[tuple[int, str]] = []
        for k, sig in enumerate(spec.signals):
            cs = msg.get_signal_by_name(sig.name)
            c = cs.conversion
            if sig.float_bits:
                floats.append((k, "<f" if sig.float_bits == 32 else "<d"))
            if (sig.scale, sig.offset) != (float(c.scale), float(c.offset)):
                conv.append((sig.name, sig.scale, sig.offset))      # a mapping's conversion
                continue
            zero, one = c.raw_to_scaled(0, False), c.raw_to_scaled(1, False)
            if isinstance(zero, int) and isinstance(one, int) and not sig.float_bits:
                conv.append((sig.name, one - zero, zero))
            else:
                conv.append((sig.name, c.scale, c.offset))
        self.conv = tuple(conv)
        self.floats = tuple(floats)
        fields = self.layout.signals
        self.checks = tuple(
            (i, s.raw_min, s.raw_max, s)
            for i, s in enumerate(spec.signals)
            if not s.float_bits and (s.raw_min, s.raw_max) != (fields[i].raw_min,
                                                                fields[i].raw_max)
        )
        self.unused = int.from_bytes(bytes(0xFF ^ b for b in spec.used_mask), "little")
        self.counter_index = self.n_payload if prot.counter is not None else None
        self.modulo = prot.counter_modulo
        chk = prot.checksum if prot.checksum_signal is not None else None
        if chk is not None and chk.kind == "none":
            chk = None
        self.checksum = chk
        self.checksum_byte = prot.checksum_byte
        self.alt_prefix = chk is not None and chk.prefix_even != chk.prefix_odd
        fast = (chk is not None and chk.kind == "crc" and not self.alt_prefix
                and prot.checksum_byte == spec.length_bytes - 1)
        self.crc_table = crc8_table(chk.poly) if fast and chk is not None else None
        self.crc_state = chk.state(0) if chk is not None else 0
        self.xorout = chk.xorout if chk is not None else 0
        self.mux_index = (names.index(spec.mux_selector) if spec.mux_selector is not None
                          else None)
        self.mux_values = tuple(s.mux_value for s in spec.signals)

    def present(self, selector: int) -> list[bool]:
        """Which payload signals a frame with multiplexer value ``selector`` carries."""
        return [v is None or v == selector for v in self.mux_values]

    def physical(self, raws: list[int], present: list[bool] | None = None) -> dict[str, float]:
        """Physical value of each payload signal (cantools' conversion, or the mapping's)
        from raws in layout order (counter and checksum, at the end, are left out; with
        ``present``, only the signals the frame carries)."""
        if self.floats:
            raws = list(raws)
            for k, fmt in self.floats:
                size = 4 if fmt == "<f" else 8
                raws[k] = struct.unpack(fmt, (raws[k] & ((1 << (8 * size)) - 1)).to_bytes(
                    size, "little"))[0]
        out = {}
        if present is None:
            for (name, scale, offset), raw in zip(self.conv, raws):  # stops at the payload
                out[name] = raw * scale + offset
        else:
            for (name, scale, offset), raw, here in zip(self.conv, raws, present):
                if here:
                    out[name] = raw * scale + offset
        return out

    def checksum_of(self, data: bytes | bytearray, counter: int) -> int:
        """The checksum a payload must carry (its checksum byte left out)."""
        b = self.checksum_byte
        chk = self.checksum
        assert chk is not None
        if self.crc_table is not None:
            return _crc_continue(self.crc_table, self.crc_state, data[:b]) ^ self.xorout
        return chk.compute(bytes(data[:b]) + bytes(data[b + 1:]), counter)

    def seal(self, raws: list[int]) -> bytes:
        """Payload of raws in layout order with the checksum filled (the checksum's own raw
        is ignored: the mapping guarantees it is one whole byte)."""
        data = self.layout.pack(raws)
        if self.checksum is None:
            return data
        if self.crc_table is not None:
            body = data[:-1]
            return body + _ONE_BYTE[_crc_continue(self.crc_table, self.crc_state, body)
                                    ^ self.xorout]
        counter = raws[self.counter_index] if self.counter_index is not None else 0
        out = bytearray(data)
        out[self.checksum_byte] = self.checksum_of(out, counter)
        return bytes(out)


def wrap_raw(sig: SignalSpec, value: float) -> int:
    """The raw value of an angle-like signal: ``value`` wrapped into the signal's range."""
    if sig.scale > 0:
        span = (sig.raw_max - sig.raw_min + 1) * sig.scale
        value = math.fmod(value - sig.minimum, span)
        value = value + span if value < 0.0 else value
        raw = round(value / sig.scale) + sig.raw_min
        return sig.raw_min if raw > sig.raw_max else raw
    n = sig.raw_max - sig.raw_min + 1          # a turned sign: wrap the raw count
    return sig.raw_min + (round((value - sig.offset) / sig.scale) - sig.raw_min) % n


def float_raw(sig: SignalSpec, value: float) -> int:
    """The raw bits of a float signal for the physical ``value``."""
    fmt = "<f" if sig.float_bits == 32 else "<d"
    x = (value - sig.offset) / sig.scale
    try:
        packed = struct.pack(fmt, x)
    except OverflowError:                      # beyond float32: its infinity
        packed = struct.pack(fmt, math.copysign(math.inf, x))
    return int.from_bytes(packed, "little")


class BenchCodec:
    """Encode and decode bench frames: DBC bit layouts, counter, checksum and range checks.

    The DBC is loaded and checked with cantools (strict); at run time the codec packs and
    unpacks with the layouts compiled from it (:mod:`ieds_bench_bridge.can.layout`).

    Thread-safe: the bus listener decodes while periodic send tasks encode.

    Args:
        dbc_path: DBC file; None uses the one shipped with the package.
        max_counter_delta: largest accepted counter step (1 = no lost frame tolerated);
            steps above it (the counter went backwards) are rejected as stale.
        db: an already loaded database (``dbc_path`` is then ignored).
        specs: the message specs to run (a bench mapping's: its protection, its SI
            conversions, :attr:`BenchProfile.specs <ieds_bench_bridge.can.profile.
            BenchProfile.specs>`); None: the shipped DBC's rules on ``db``.
    """

    def __init__(
        self,
        dbc_path: str | Path | None = None,
        *,
        max_counter_delta: int = 7,
        db: Database | None = None,
        specs: Mapping[str, MessageSpec] | None = None,
    ) -> None:
        self.db: Database = db if db is not None else load_dbc(dbc_path)
        self.specs: dict[str, MessageSpec] = (dict(specs) if specs is not None
                                              else message_specs(self.db))
        narrowest = min((s.protection.counter_modulo for s in self.specs.values()
                         if s.protection.counter is not None), default=COUNTER_MODULO)
        if not 1 <= max_counter_delta <= narrowest - 2:
            raise CanCodecError(
                f"max_counter_delta must be in 1..{narrowest - 2}, got {max_counter_delta}"
                + ("" if narrowest == COUNTER_MODULO else
                   f" (the narrowest alive counter counts modulo {narrowest})")
            )
        self.max_counter_delta = max_counter_delta
        self._by_id: dict[tuple[int, bool], MessageSpec] = {
            (s.frame_id, s.is_extended): s for s in self.specs.values()}
        msgs: dict[str, Message] = {m.name: m for m in self.db.messages}
        self._compiled: dict[str, _Compiled] = {
            name: _Compiled(spec, msgs[name]) for name, spec in self.specs.items()
        }
        # by id: 11-bit ids and 29-bit ids apart (a frame's id and its kind name the message)
        self._compiled_by_id: dict[int, _Compiled] = {
            c.spec.frame_id: c for c in self._compiled.values() if not c.spec.is_extended}
        self._compiled_by_ext: dict[int, _Compiled] = {
            c.spec.frame_id: c for c in self._compiled.values() if c.spec.is_extended}
        self._tx_counter: dict[str, int] = {}
        self._rx_counter: dict[int, int] = {}
        self._lock = threading.Lock()
        self.stats = CodecStats()

    # ---- lookup -----------------------------------------------------------------------------

    def message(self, name: str) -> MessageSpec:
        """Spec of message ``name`` (CanCodecError if the DBC lacks it)."""
        try:
            return self.specs[name]
        except KeyError:
            raise CanCodecError(
                f"unknown message {name!r} (DBC has: {', '.join(self.specs)})"
            ) from None

    def message_by_id(self, frame_id: int, extended: bool = False) -> MessageSpec | None:
        """Spec of the message with ``frame_id`` (a 29-bit id with ``extended``), or None."""
        return self._by_id.get((frame_id, extended))

    def layout(self, name: str) -> FrameLayout:
        """Bit layout of message ``name`` (CanCodecError if the DBC lacks it)."""
        return self._compiled[self.message(name).name].layout

    # ---- encode -----------------------------------------------------------------------------

    def _raw_for(
        self, spec: MessageSpec, sig: SignalSpec, value: Any, clamp: bool
    ) -> tuple[int, ClampEvent | None]:
        if type(value) is not float:  # a plain float (the usual case) needs none of these
            if isinstance(value, str):
                labels = {label: raw for raw, label in sig.choices}
                if value not in labels:
                    raise CanCodecError(
                        f"{spec.name}.{sig.name}: {value!r} is not one of "
                        f"{', '.join(labels) or 'no labels'}"
                    )
                value = labels[value]
            if isinstance(value, bool):
                value = int(value)
            if not isinstance(value, (int, float)):
                raise CanCodecError(f"{spec.name}.{sig.name}: value {value!r} is not a number")
            value = float(value)
        if not math.isfinite(value):
            raise CanCodecError(f"{spec.name}.{sig.name}: value {value} is not finite")
        if sig.float_bits:
            return float_raw(sig, value), None
        if sig.wraps:
            return wrap_raw(sig, value), None
        raw = round((value - sig.offset) / sig.scale)
        if sig.raw_min <= raw <= sig.raw_max:
            return raw, None
        if not clamp:
            raise CanCodecError(
                f"{spec.name}.{sig.name}: value {value:g} {sig.unit} outside "
                f"[{sig.minimum:g}, {sig.maximum:g}]"
            )
        raw = min(max(raw, sig.raw_min), sig.raw_max)
        return raw, ClampEvent(spec.name, sig.name, value, raw * sig.scale + sig.offset)

    def encode_frame(
        self,
        name: str,
        signals: Mapping[str, Any],
        *,
        clamp: bool = False,
        counter: int | None = None,
    ) -> EncodedFrame:
        """Encode message ``name`` with counter and CRC.

        Args:
            name: message name.
            signals: physical value of every payload signal (numbers, bools or enum labels);
                counter and CRC are filled here.
            clamp: clamp out-of-range values to the signal's range and report them instead of
                raising (NaN/inf are refused either way).
            counter: force this alive counter (fault injection); the message's own counter is
                then not advanced.

        Returns:
            The encoded frame.

        Raises:
            CanCodecError: unknown message or signal, missing signal, NaN/inf, out of range
                (``clamp=False``), bad counter.
        """
        compiled = self._compiled.get(name)
        if compiled is None:  # not a message name: message() raises CanCodecError
            compiled = self._compiled[self.message(name).name]
        spec = compiled.spec
        present: list[bool] | None = None
        if compiled.mux_index is not None:
            present = self._mux_page(compiled, signals)
        if signals.keys() != compiled.known:
            given = set(signals)
            known = compiled.known
            extra = given - known
            if extra:
                prot = spec.protection.signals
                raise CanCodecError(
                    f"message {name}: unknown signal(s) {', '.join(sorted(extra))} "
                    f"(payload signals: {', '.join(s.name for s in spec.signals)}"
                    + (f"; {' and '.join(prot)} {'are' if len(prot) > 1 else 'is'} filled by "
                       f"the codec)" if prot else ")")
                )
            missing = set(known - given)
            if present is not None:             # the other pages of a multiplexed message
                missing = {s.name for s, here in zip(spec.signals, present)
                           if here and s.name in missing}
            if missing:
                raise CanCodecError(
                    f"message {name}: missing signal(s) {', '.join(sorted(missing))}"
                )
        raws: list[int] = []
        clamped: list[ClampEvent] = []
        raw_for = self._raw_for
        for k, sig in enumerate(spec.signals):
            if present is not None and not present[k]:
                raws.append(0)
                continue
            value = signals[sig.name]
            if type(value) is float and not sig.wraps and _isfinite(value) and (
                    not sig.float_bits):
                # the usual case, as _raw_for has it: a finite float inside the range
                raw = round((value - sig.offset) / sig.scale)
                if sig.raw_min <= raw <= sig.raw_max:
                    raws.append(raw)
                    continue
            raw, event = raw_for(spec, sig, value, clamp)
            raws.append(raw)
            if event is not None:
                clamped.append(event)
        modulo = compiled.modulo
        if counter is not None and not (
            isinstance(counter, int) and 0 <= counter < modulo
        ):
            raise CanCodecError(f"message {name}: counter must be 0..{modulo - 1}, "
                                f"got {counter!r}")
        with self._lock:
            if counter is None:
                counter = self._tx_counter.get(name, 0)
                self._tx_counter[name] = (counter + 1) % modulo
            encoded = self.stats.encoded
            encoded[name] = encoded.get(name, 0) + 1
            for ev in clamped:
                _bump(self.stats.clamped, f"{ev.message}.{ev.signal}")
        physical = compiled.physical(raws, present)
        if compiled.counter_index is not None:
            raws.append(counter)
        else:
            counter = 0
        if compiled.checksum_byte >= 0:
            raws.append(0)
        return _encoded_frame(
            name,
            spec.frame_id,
            compiled.seal(raws),
            spec.is_fd,
            counter,
            MappingProxyType(physical),
            tuple(clamped) if clamped else (),
        )

    def _mux_page(self, compiled: _Compiled, signals: Mapping[str, Any]) -> list[bool]:
        """The payload signals a multiplexed frame carries (by its selector's value)."""
        spec = compiled.spec
        sel = spec.signals[compiled.mux_index]  # type: ignore[index]
        if sel.name not in signals:
            raise CanCodecError(f"message {spec.name}: missing signal(s) {sel.name} "
                                f"(the multiplexer)")
        raw, _ = self._raw_for(spec, sel, signals[sel.name], False)
        return compiled.present(raw)

    def encode(
        self,
        name: str,
        signals: Mapping[str, Any],
        *,
        clamp: bool = False,
        counter: int | None = None,
    ) -> tuple[int, bytes]:
        """Like :meth:`encode_frame` but return only ``(arbitration_id, data)``."""
        frame = self.encode_frame(name, signals, clamp=clamp, counter=counter)
        return frame.arbitration_id, frame.data

    def pack_raw(self, name: str, raws: list[int]) -> bytes:
        """Payload of message ``name`` from raw values, checksum filled: no checks, no counter.

        The packing :meth:`encode_frame` uses, for an encoder that has checked its raw values
        itself (the bench emulator).

        Args:
            name: message name.
            raws: raw values in the order of :meth:`layout` (the payload signals in
                :attr:`MessageSpec.signals` order, the alive counter, then any value for the
                checksum, which is computed -- those the message has); each inside its
                signal's bit field (0 for the other pages of a multiplexed message).

        Returns:
            The payload bytes.

        Raises:
            CanCodecError: unknown message.
        """
        return self._compiled[self.message(name).name].seal(raws)

    def pack_payload(self, name: str, raws: list[int], counter: int) -> bytes:
        """Payload of message ``name`` from its payload raws (spec order) and an alive
        counter, checksum filled: no checks (the emulator's encoder checked the raws itself).
        The raws of the pages a multiplexed frame does not carry are packed as 0; a message
        without a counter ignores ``counter``.

        Raises:
            CanCodecError: unknown message.
        """
        c = self._compiled.get(name)
        if c is None:
            c = self._compiled[self.message(name).name]
        if c.mux_index is not None:
            raws = [r if here else 0 for r, here in zip(raws, c.present(raws[c.mux_index]))]
        else:
            raws = list(raws)
        if c.counter_index is not None:
            raws.append(counter)
        if c.checksum_byte >= 0:
            raws.append(0)
        return c.seal(raws)

    def counter_modulo(self, name: str) -> int:
        """The alive counter's modulo of message ``name`` (16 where it has none)."""
        return self._compiled[self.message(name).name].modulo

    def reset_tx(self, name: str | None = None) -> None:
        """Restart the alive counter of one message (or all) at 0."""
        with self._lock:
            if name is None:
                self._tx_counter.clear()
            else:
                self._tx_counter.pop(self.message(name).name, None)

    # ---- decode -----------------------------------------------------------------------------

    def _reject(
        self, frame_id: int, reason: RejectReason, detail: str, name: str | None
    ) -> Rejection:
        with self._lock:
            _bump(self.stats.rejected, reason)
            _bump(self.stats.rejected_by_id.setdefault(frame_id, {}), reason)
        return Rejection(frame_id=frame_id, reason=reason, detail=detail, name=name)

    def decode(
        self,
        arbitration_id: int,
        data: bytes | bytearray,
        *,
        is_fd: bool = False,
        is_extended_id: bool = False,
    ) -> DecodedFrame | Rejection:
        """Decode a received frame; never raises.

        Args:
            arbitration_id: id as received.
            data: payload as received.
            is_fd: the frame arrived as a CAN FD frame.
            is_extended_id: the frame has a 29-bit id (the bench DBC has none: unknown id).

        Returns:
            A :class:`DecodedFrame`, or a :class:`Rejection` (counted in :attr:`stats`).
            A rejection changes nothing but the statistics: the next good frame is judged
            against the last accepted counter.
        """
        try:
            fid = int(arbitration_id)
            payload = bytes(data)
        except Exception as exc:  # garbage from a driver: still no exception out of here
            return self._reject(-1, RejectReason.UNDECODABLE, f"not a frame: {exc}", None)
        compiled = (self._compiled_by_ext if is_extended_id else self._compiled_by_id).get(fid)
        if compiled is None:
            kind = "29-bit id" if is_extended_id else "id"
            return self._reject(
                fid, RejectReason.UNKNOWN_ID, f"{kind} 0x{fid:X} not in the DBC", None
            )
        spec = compiled.spec
        name = spec.name
        if spec.is_fd and not is_fd:
            return self._reject(
                fid, RejectReason.WRONG_FORMAT, f"{name} is CAN FD, got a classic frame", name
            )
        if len(payload) != spec.length_bytes:
            return self._reject(
                fid,
                RejectReason.WRONG_LENGTH,
                f"{name}: {len(payload)} bytes, expected {spec.length_bytes}",
                name,
            )
        raws: list[int] | None = None
        if compiled.crc_table is not None:          # the shipped DBC's CRC (fast path)
            crc = _crc_continue(compiled.crc_table, compiled.crc_state, payload[:-1]) ^ (
                compiled.xorout)
            if payload[-1] != crc:
                return self._reject(
                    fid,
                    RejectReason.BAD_CRC,
                    f"{name}: CRC 0x{payload[-1]:02X}, expected 0x{crc:02X}",
                    name,
                )
        elif compiled.checksum is not None:
            ctr = 0
            if compiled.alt_prefix:                 # the prefix follows the counter's parity
                raws = compiled.layout.unpack(payload)
                ctr = raws[compiled.counter_index]  # type: ignore[index]
            b = compiled.checksum_byte
            crc = compiled.checksum_of(payload, ctr)
            if payload[b] != crc:
                return self._reject(
                    fid,
                    RejectReason.BAD_CRC,
                    f"{name}: checksum 0x{payload[b]:02X} (byte {b}), expected 0x{crc:02X}",
                    name,
                )
        if int.from_bytes(payload, "little") & compiled.unused:
            return self._reject(
                fid, RejectReason.RESERVED_BITS, f"{name}: reserved bits set", name
            )
        if raws is None:
            try:
                raws = compiled.layout.unpack(payload)
            except Exception as exc:
                return self._reject(fid, RejectReason.UNDECODABLE, f"{name}: {exc}", name)
        present = None
        if compiled.mux_index is not None:
            present = compiled.present(raws[compiled.mux_index])
        for i, raw_min, raw_max, sig in compiled.checks:
            raw = raws[i]
            if not raw_min <= raw <= raw_max and (present is None or present[i]):
                value = raw * sig.scale + sig.offset
                return self._reject(
                    fid,
                    RejectReason.OUT_OF_RANGE,
                    f"{name}.{sig.name}: {value:g} {sig.unit} outside "
                    f"[{sig.minimum:g}, {sig.maximum:g}]",
                    name,
                )
        ci = compiled.counter_index
        counter = raws[ci] if ci is not None else 0
        modulo = compiled.modulo
        if counter >= modulo:                        # E2E profile 1: 15 is no counter value
            return self._reject(
                fid, RejectReason.OUT_OF_RANGE,
                f"{name}: counter {counter} outside 0..{modulo - 1}", name)
        with self._lock:
            last = self._rx_counter.get(fid) if ci is not None else None
            lost = 0
            if last is not None:
                delta = (counter - last) % modulo
                if delta == 0 or delta > self.max_counter_delta:
                    reason = (
                        RejectReason.REPEATED_COUNTER if delta == 0 else RejectReason.STALE_COUNTER
                    )
                    _bump(self.stats.rejected, reason)
                    _bump(self.stats.rejected_by_id.setdefault(fid, {}), reason)
                    return Rejection(
                        frame_id=fid,
                        reason=reason,
                        detail=f"{name}: counter {counter} after {last}",
                        name=name,
                    )
                lost = delta - 1
            if ci is not None:
                self._rx_counter[fid] = counter
            accepted = self.stats.accepted
            accepted[fid] = accepted.get(fid, 0) + 1
            if lost:
                _bump(self.stats.lost_frames, fid, lost)
        return _decoded_frame(
            name, fid, MappingProxyType(compiled.physical(raws, present)), counter, lost
        )

    def decode_strict(
        self,
        arbitration_id: int,
        data: bytes | bytearray,
        *,
        is_fd: bool = False,
        is_extended_id: bool = False,
    ) -> DecodedFrame:
        """Like :meth:`decode` but raise :class:`FrameRejected` (tests, tools; not the bridge)."""
        result = self.decode(arbitration_id, data, is_fd=is_fd, is_extended_id=is_extended_id)
        if isinstance(result, Rejection):
            raise FrameRejected(f"frame 0x{result.frame_id:X} rejected: {result.reason.value}: "
                                f"{result.detail}")
        return result

    def reset(self, frame_id: int | None = None) -> None:
        """Forget the last accepted counter of one id (or all): the next frame is accepted."""
        with self._lock:
            if frame_id is None:
                self._rx_counter.clear()
            else:
                self._rx_counter.pop(frame_id, None)

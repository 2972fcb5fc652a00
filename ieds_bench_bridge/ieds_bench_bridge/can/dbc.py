"""Load a bench DBC with cantools (strict) and check the rules the bench needs.

cantools' strict mode checks the layout (no overlapping signals, signals inside the frame).
On top of it:

- every integer signal's ``[min|max]`` (where given) must be representable by its bit field;
  signals without a range take the field's; multiplexed signals have one multiplexer (no
  nested multiplexing) and one selector value each; float signals are IEEE 32/64-bit;
- messages longer than 8 bytes are flagged CAN FD; 11-bit and 29-bit ids;
- the **shipped DBC's rules** (``bench_rules``, the default mapping, docs/can.md): standard ids
  only, and every message has a 4-bit ``counter`` and an 8-bit ``crc`` in its last byte
  (CRC-8/SAE-J1850 over the id as 2 bytes little-endian and the payload). A bench with a
  mapping (:mod:`~ieds_bench_bridge.can.mapping`) states its own protection instead.

The checked facts are kept in frozen :class:`SignalSpec` / :class:`MessageSpec` records that the
codec, the bus-load calculator and the docs use, so nothing else has to read cantools objects.
"""
from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path

import cantools
from cantools.database.can import Database, Message, Signal

from ieds_bench_bridge.can.protection import Checksum, Protection
from ieds_bench_bridge.errors import DbcError

#: The DBC shipped with the package.
DEFAULT_DBC_PATH = Path(__file__).resolve().parent.parent / "config" / "ieds_bench.dbc"

#: Name of the alive-counter and CRC signals in every message of the shipped DBC.
COUNTER_SIGNAL = "counter"
CRC_SIGNAL = "crc"
COUNTER_MODULO = 16

#: The node name of the bridge in the shipped DBC (messages it sends are commands).
HOST_NODE = "HOST"

#: Classic CAN frames carry at most 8 bytes; CAN FD payload sizes.
CLASSIC_MAX_BYTES = 8
FD_LENGTHS = (0, 1, 2, 3, 4, 5, 6, 7, 8, 12, 16, 20, 24, 32, 48, 64)
STANDARD_ID_MAX, EXTENDED_ID_MAX = 0x7FF, 0x1FFFFFFF


@dataclass(frozen=True)
class SignalSpec:
    """One signal as the bench uses it.

    Attributes:
        name: signal name (unit suffix, e.g. ``torque_ref_nm``).
        unit: unit of the physical value (the DBC's, or the SI unit of the role it serves
            when a mapping converts it).
        scale: physical value per raw step (the resolution; negative when a mapping turns the
            sign) [unit].
        offset: physical value at raw 0 [unit].
        raw_min: smallest accepted raw value (DBC minimum intersected with the bit field).
        raw_max: largest accepted raw value.
        length_bits: bit-field length.
        is_signed: two's-complement raw value.
        big_endian: Motorola byte order.
        wraps: angle-like signal: encode wraps modulo ``(raw_max - raw_min + 1) * scale``.
        choices: enum labels by raw value (empty if none).
        float_bits: 0 for an integer signal, 32 or 64 for an IEEE float (no raw range: the
            physical range is ``float_min .. float_max``).
        float_min: smallest physical value of a float signal (DBC minimum, or -inf).
        float_max: largest physical value of a float signal.
        mux_value: present only when the message's multiplexer has this raw value (None:
            always present).
    """

    name: str
    unit: str
    scale: float
    offset: float
    raw_min: int
    raw_max: int
    length_bits: int
    is_signed: bool
    big_endian: bool
    wraps: bool = False
    choices: tuple[tuple[int, str], ...] = ()
    float_bits: int = 0
    float_min: float = -math.inf
    float_max: float = math.inf
    mux_value: int | None = None

    def __post_init__(self) -> None:
        if not (math.isfinite(self.scale) and self.scale != 0.0):
            raise DbcError(f"signal {self.name}: scale must be finite and non-zero, got "
                           f"{self.scale}")
        if self.raw_min > self.raw_max:
            raise DbcError(
                f"signal {self.name}: empty raw range [{self.raw_min}, {self.raw_max}]"
            )
        if self.float_bits not in (0, 32, 64):
            raise DbcError(f"signal {self.name}: float_bits {self.float_bits}: 0, 32 or 64")

    @property
    def physical_range(self) -> tuple[float, float]:
        """Smallest and largest encodable physical value [unit]: the raw range's ends
        converted, in turned order when the scale is negative."""
        if self.float_bits:
            return self.float_min, self.float_max
        at_raw_min = self.raw_min * self.scale + self.offset
        at_raw_max = self.raw_max * self.scale + self.offset
        return (at_raw_min, at_raw_max) if self.scale > 0 else (at_raw_max, at_raw_min)

    @property
    def minimum(self) -> float:
        """Smallest encodable physical value [unit]."""
        return self.physical_range[0]

    @property
    def maximum(self) -> float:
        """Largest encodable physical value [unit]."""
        return self.physical_range[1]

    @property
    def resolution(self) -> float:
        """Physical value of one raw step [unit] (0 for a float signal)."""
        return 0.0 if self.float_bits else abs(self.scale)

    def converted(self, factor: float, offset: float, unit: str) -> SignalSpec:
        """This signal in another unit: physical' = ``factor`` x physical + ``offset``."""
        import dataclasses

        lo, hi = self.float_min * factor + offset, self.float_max * factor + offset
        return dataclasses.replace(
            self, unit=unit, scale=self.scale * factor, offset=self.offset * factor + offset,
            float_min=min(lo, hi) if self.float_bits else self.float_min,
            float_max=max(lo, hi) if self.float_bits else self.float_max)


@dataclass(frozen=True)
class MessageSpec:
    """One message of a bench DBC.

    Attributes:
        name: message name.
        frame_id: arbitration id (11-bit, or 29-bit with ``is_extended``).
        length_bytes: payload length (8, or an FD length).
        is_fd: CAN FD only (cannot be sent on a classic bus).
        sender: DBC node that sends it (``HOST``, ``MC`` or ``DYN`` in the shipped DBC).
        cycle_time_s: default cycle time from ``GenMsgCycleTime`` [s] (None if not periodic).
        signals: payload signals, the protection signals (counter, checksum) excluded.
        used_mask: bytes with 1 where any signal (counter and checksum included) owns the bit.
        is_extended: 29-bit identifier.
        is_command: the bridge sends it (its sender is the host node).
        protection: its alive counter and checksum.
        mux_selector: the multiplexer signal (None: not multiplexed).
    """

    name: str
    frame_id: int
    length_bytes: int
    is_fd: bool
    sender: str
    cycle_time_s: float | None
    signals: tuple[SignalSpec, ...]
    used_mask: bytes
    is_extended: bool = False
    is_command: bool = False
    protection: Protection = field(default_factory=Protection)
    mux_selector: str | None = None

    def __post_init__(self) -> None:
        top = EXTENDED_ID_MAX if self.is_extended else STANDARD_ID_MAX
        if not 0 <= self.frame_id <= top:
            raise DbcError(f"message {self.name}: id 0x{self.frame_id:X} is not a "
                           f"{'29' if self.is_extended else '11'}-bit id")
        if self.length_bytes not in FD_LENGTHS:
            raise DbcError(f"message {self.name}: length {self.length_bytes} is no CAN(FD) length")
        if self.length_bytes > CLASSIC_MAX_BYTES and not self.is_fd:
            raise DbcError(
                f"message {self.name}: {self.length_bytes} bytes need VFrameFormat StandardCAN_FD"
            )

    @property
    def id_text(self) -> str:
        """The id as the docs write it (``0x0A0``, ``0x18FF0101x`` for a 29-bit id)."""
        return f"0x{self.frame_id:08X}x" if self.is_extended else f"0x{self.frame_id:03X}"

    def signal(self, name: str) -> SignalSpec:
        """The payload signal called ``name`` (raises DbcError naming the message)."""
        for sig in self.signals:
            if sig.name == name:
                return sig
        raise DbcError(
            f"message {self.name} has no signal {name!r} "
            f"(has: {', '.join(s.name for s in self.signals)})"
        )


def _raw_bounds(sig: Signal) -> tuple[int, int]:
    """Raw range of the bit field (before the DBC min/max)."""
    if sig.is_signed:
        return -(1 << (sig.length - 1)), (1 << (sig.length - 1)) - 1
    return 0, (1 << sig.length) - 1


def _signal_spec(msg: Message, sig: Signal) -> SignalSpec:
    where = f"{msg.name}.{sig.name}"
    scale, offset = float(sig.scale), float(sig.offset)
    attrs = sig.dbc.attributes if sig.dbc is not None else {}
    wraps = bool(attrs["IedsWrap"].value) if "IedsWrap" in attrs else False
    choices: tuple[tuple[int, str], ...] = ()
    if sig.choices:
        choices = tuple(sorted((int(k), str(v)) for k, v in sig.choices.items()))
    mux_value = None
    if sig.multiplexer_ids is not None:
        if len(sig.multiplexer_ids) != 1:
            raise DbcError(f"signal {where}: present under several multiplexer values "
                           f"{list(sig.multiplexer_ids)}; one value per signal is supported")
        mux_value = int(sig.multiplexer_ids[0])
    if sig.is_float:
        if sig.length not in (32, 64):
            raise DbcError(f"signal {where}: a float signal of {sig.length} bits")
        lo = float(sig.minimum) if sig.minimum is not None else -math.inf
        hi = float(sig.maximum) if sig.maximum is not None else math.inf
        bits = (1 << sig.length) - 1
        return SignalSpec(name=sig.name, unit=sig.unit or "", scale=scale, offset=offset,
                          raw_min=0, raw_max=bits, length_bits=sig.length, is_signed=False,
                          big_endian=sig.byte_order == "big_endian", wraps=wraps,
                          float_bits=sig.length, float_min=lo, float_max=hi,
                          mux_value=mux_value)
    bit_min, bit_max = _raw_bounds(sig)
    raw_min, raw_max = bit_min, bit_max
    # A tolerance of 1e-6 step keeps decimal scales (0.01 * 18000 = 180) on their exact raw value.
    lo_raw = None if sig.minimum is None else (float(sig.minimum) - offset) / scale
    hi_raw = None if sig.maximum is None else (float(sig.maximum) - offset) / scale
    if scale < 0 and lo_raw is not None and hi_raw is not None:
        lo_raw, hi_raw = hi_raw, lo_raw
    if lo_raw is not None:
        raw_min = max(bit_min, math.ceil(lo_raw - 1e-6))
    if hi_raw is not None:
        raw_max = min(bit_max, math.floor(hi_raw + 1e-6))
    if raw_min > raw_max:
        raise DbcError(f"signal {where}: the range [{sig.minimum}|{sig.maximum}] {sig.unit or ''}"
                       f" holds no raw value of its {sig.length}-bit field")
    return SignalSpec(
        name=sig.name,
        unit=sig.unit or "",
        scale=scale,
        offset=offset,
        raw_min=raw_min,
        raw_max=raw_max,
        length_bits=sig.length,
        is_signed=sig.is_signed,
        big_endian=sig.byte_order == "big_endian",
        wraps=wraps,
        choices=choices,
        mux_value=mux_value,
    )


def _used_mask(msg: Message) -> bytes:
    """Bit mask of the bits owned by signals (of any multiplexed page), derived by encoding
    all-ones raw values one signal at a time."""
    from ieds_bench_bridge.can.layout import FrameLayout

    mask = 0
    for field_ in FrameLayout.fields_of(msg):
        mask |= field_.little_mask(msg.length)
    return mask.to_bytes(msg.length, "little")


def legacy_protection(msg: Message) -> Protection:
    """The shipped DBC's protection of ``msg``: its ``counter`` (4 bits) and its ``crc`` in the
    last byte, CRC-8/SAE-J1850 over the id as 2 bytes little-endian and the payload.

    Raises:
        DbcError: the message breaks the rule (no counter, no CRC in the last byte).
    """
    from ieds_bench_bridge.can.protection import checksum_from_mapping

    names = {s.name: s for s in msg.signals}
    counter = names.get(COUNTER_SIGNAL)
    crc = names.get(CRC_SIGNAL)
    if counter is None or counter.length != 4 or counter.is_signed:
        raise DbcError(f"message {msg.name}: needs an unsigned 4-bit {COUNTER_SIGNAL!r} signal")
    if crc is None or crc.length != 8 or crc.is_signed:
        raise DbcError(f"message {msg.name}: needs an unsigned 8-bit {CRC_SIGNAL!r} signal")
    if checksum_byte_of(msg, crc) != msg.length - 1:
        raise DbcError(
            f"message {msg.name}: the {CRC_SIGNAL!r} signal must fill the last byte "
            f"(byte {msg.length - 1}), got start bit {crc.start}"
        )
    chk: Checksum = checksum_from_mapping(
        {"algorithm": "crc8_sae_j1850", "prefix": "frame_id_le16"}, frame_id=msg.frame_id,
        where=f"message {msg.name}")
    return Protection(COUNTER_SIGNAL, COUNTER_MODULO, CRC_SIGNAL, msg.length - 1, chk)


def checksum_byte_of(msg: Message, sig: Signal) -> int | None:
    """The byte an 8-bit signal fills exactly (None: it is not one whole byte)."""
    from ieds_bench_bridge.can.layout import FrameLayout

    if sig.length != 8 or sig.is_signed or sig.is_float:
        return None
    for f in FrameLayout.fields_of(msg):
        if f.name == sig.name:
            mask = f.little_mask(msg.length)
            for k in range(msg.length):
                if mask == 0xFF << (8 * k):
                    return k
    return None


def load_dbc(path: str | Path | None = None, *, bench_rules: bool = True) -> Database:
    """Load a DBC with cantools in strict mode and check it.

    Args:
        path: DBC file; None loads the DBC shipped with the package.
        bench_rules: also check the shipped DBC's rules (standard ids, counter and CRC in
            every message); a bench with a mapping states its own protection (False).

    Returns:
        The cantools database.

    Raises:
        DbcError: unreadable file, cantools strict error, or a broken rule.
    """
    dbc_path = Path(path) if path is not None else DEFAULT_DBC_PATH
    try:
        db = cantools.database.load_file(str(dbc_path), database_format="dbc", strict=True)
    except FileNotFoundError as exc:
        raise DbcError(f"DBC {dbc_path} does not exist") from exc
    except Exception as exc:  # cantools raises several unrelated types on bad input
        raise DbcError(f"DBC {dbc_path} cannot be loaded: {exc}") from exc
    if not isinstance(db, Database):
        raise DbcError(f"DBC {dbc_path} is not a CAN database")
    if not db.messages:
        raise DbcError(f"DBC {dbc_path} has no messages")
    for msg in db.messages:
        muxers = [s.name for s in msg.signals if s.is_multiplexer]
        if len(muxers) > 1 or any(s.is_multiplexer and s.multiplexer_ids is not None
                                  for s in msg.signals):
            raise DbcError(f"DBC {dbc_path}: message {msg.name}: nested or several multiplexers "
                           f"({', '.join(muxers)}); one multiplexer per message is supported")
        if bench_rules:
            if msg.is_extended_frame:
                raise DbcError(f"DBC {dbc_path}: message {msg.name} uses a 29-bit id")
            legacy_protection(msg)
    return db


def message_specs(db: Database, *, protections: Mapping[str, Protection] | None = None,
                  host_node: str = HOST_NODE) -> dict[str, MessageSpec]:
    """Bench view of every message of ``db`` (checked with :func:`load_dbc` first).

    Args:
        db: a database returned by :func:`load_dbc`.
        protections: alive counter and checksum per message (a bench mapping's); None: the
            shipped DBC's rule for every message (:func:`legacy_protection`). A message
            missing from the mapping has none.
        host_node: the DBC node of the bridge: the messages it sends are commands.

    Returns:
        Message specs by name, in DBC order (signals in DBC order; SI conversions are the
        mapping's business, :meth:`SignalSpec.converted`).
    """
    specs: dict[str, MessageSpec] = {}
    for msg in db.messages:
        if protections is None:
            prot = legacy_protection(msg)
        else:
            prot = protections.get(msg.name, Protection())
        skip = set(prot.signals)
        payload = tuple(_signal_spec(msg, s) for s in msg.signals if s.name not in skip)
        muxer = next((s.name for s in msg.signals if s.is_multiplexer), None)
        sender = msg.senders[0] if msg.senders else ""
        specs[msg.name] = MessageSpec(
            name=msg.name,
            frame_id=msg.frame_id,
            length_bytes=msg.length,
            is_fd=bool(msg.is_fd),
            sender=sender,
            cycle_time_s=(msg.cycle_time / 1000.0) if msg.cycle_time else None,
            signals=payload,
            used_mask=_used_mask(msg),
            is_extended=bool(msg.is_extended_frame),
            is_command=sender == host_node,
            protection=prot,
            mux_selector=muxer,
        )
    return specs

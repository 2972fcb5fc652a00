"""Load the bench DBC with cantools (strict) and check the bench's own rules.

Bench rules on top of what cantools' strict mode checks (no overlapping signals, signals inside
the frame):

- every message has a 4-bit ``counter`` signal and an 8-bit ``crc`` signal in its last byte;
- every other signal has a finite ``[min|max]`` that its raw bit field can represent;
- standard 11-bit identifiers only, and messages longer than 8 bytes are flagged CAN FD.

The checked facts are kept in frozen :class:`SignalSpec` / :class:`MessageSpec` records that the
codec, the bus-load calculator and the docs use, so nothing else has to read cantools objects.
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path

import cantools
from cantools.database.can import Database, Message, Signal

from ieds_bench_bridge.errors import DbcError

#: The DBC shipped with the package.
DEFAULT_DBC_PATH = Path(__file__).resolve().parent.parent / "config" / "ieds_bench.dbc"

#: Name of the alive-counter and CRC signals in every message.
COUNTER_SIGNAL = "counter"
CRC_SIGNAL = "crc"
COUNTER_MODULO = 16

#: The node name of the bridge in the DBC (messages it sends are commands).
HOST_NODE = "HOST"

#: Classic CAN frames carry at most 8 bytes; CAN FD payload sizes.
CLASSIC_MAX_BYTES = 8
FD_LENGTHS = (0, 1, 2, 3, 4, 5, 6, 7, 8, 12, 16, 20, 24, 32, 48, 64)


@dataclass(frozen=True)
class SignalSpec:
    """One signal as the bench uses it.

    Attributes:
        name: signal name (unit suffix, e.g. ``torque_ref_nm``).
        unit: unit string from the DBC.
        scale: physical value per raw step (the resolution) [unit].
        offset: physical value at raw 0 [unit].
        raw_min: smallest accepted raw value (DBC minimum intersected with the bit field).
        raw_max: largest accepted raw value.
        length_bits: bit-field length.
        is_signed: two's-complement raw value.
        big_endian: Motorola byte order.
        wraps: angle-like signal: encode wraps modulo ``(raw_max - raw_min + 1) * scale``.
        choices: enum labels by raw value (empty if none).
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

    def __post_init__(self) -> None:
        if not (math.isfinite(self.scale) and self.scale > 0.0):
            raise DbcError(f"signal {self.name}: scale must be finite and > 0, got {self.scale}")
        if self.raw_min > self.raw_max:
            raise DbcError(
                f"signal {self.name}: empty raw range [{self.raw_min}, {self.raw_max}]"
            )

    @property
    def minimum(self) -> float:
        """Smallest encodable physical value [unit]."""
        return self.raw_min * self.scale + self.offset

    @property
    def maximum(self) -> float:
        """Largest encodable physical value [unit]."""
        return self.raw_max * self.scale + self.offset

    @property
    def resolution(self) -> float:
        """Physical value of one raw step [unit]."""
        return self.scale


@dataclass(frozen=True)
class MessageSpec:
    """One message of the bench DBC.

    Attributes:
        name: message name.
        frame_id: 11-bit arbitration id.
        length_bytes: payload length (8, or an FD length).
        is_fd: CAN FD only (cannot be sent on a classic bus).
        sender: DBC node that sends it (``HOST``, ``MC`` or ``DYN``).
        cycle_time_s: default cycle time from ``GenMsgCycleTime`` [s] (None if not periodic).
        signals: payload signals, counter and CRC excluded.
        used_mask: bytes with 1 where any signal (counter and CRC included) owns the bit.
    """

    name: str
    frame_id: int
    length_bytes: int
    is_fd: bool
    sender: str
    cycle_time_s: float | None
    signals: tuple[SignalSpec, ...]
    used_mask: bytes

    def __post_init__(self) -> None:
        if not 0 <= self.frame_id <= 0x7FF:
            raise DbcError(f"message {self.name}: id 0x{self.frame_id:X} is not an 11-bit id")
        if self.length_bytes not in FD_LENGTHS:
            raise DbcError(f"message {self.name}: length {self.length_bytes} is no CAN(FD) length")
        if self.length_bytes > CLASSIC_MAX_BYTES and not self.is_fd:
            raise DbcError(
                f"message {self.name}: {self.length_bytes} bytes need VFrameFormat StandardCAN_FD"
            )

    @property
    def is_command(self) -> bool:
        """True for messages the host (bridge) sends."""
        return self.sender == HOST_NODE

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
    if sig.is_float:
        raise DbcError(f"signal {where}: float signals are not used on the bench")
    if sig.minimum is None or sig.maximum is None:
        raise DbcError(
            f"signal {where}: needs a [min|max] range, got [{sig.minimum}|{sig.maximum}]"
        )
    scale, offset = float(sig.scale), float(sig.offset)
    bit_min, bit_max = _raw_bounds(sig)
    # A tolerance of 1e-6 step keeps decimal scales (0.01 * 18000 = 180) on their exact raw value.
    raw_min = max(bit_min, math.ceil((float(sig.minimum) - offset) / scale - 1e-6))
    raw_max = min(bit_max, math.floor((float(sig.maximum) - offset) / scale + 1e-6))
    attrs = sig.dbc.attributes if sig.dbc is not None else {}
    wraps = bool(attrs["IedsWrap"].value) if "IedsWrap" in attrs else False
    choices: tuple[tuple[int, str], ...] = ()
    if sig.choices:
        choices = tuple(sorted((int(k), str(v)) for k, v in sig.choices.items()))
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
    )


def _used_mask(msg: Message) -> bytes:
    """Bit mask of the bits owned by signals, derived by encoding all-ones raw values."""
    mask = bytearray(msg.length)
    for sig in msg.signals:
        _, hi = _raw_bounds(sig)
        # -1 (signed) or the max (unsigned) sets every bit of the field.
        raw = -1 if sig.is_signed else hi
        data = msg.encode(
            {s.name: (raw if s is sig else 0) for s in msg.signals},
            scaling=False,
            padding=False,
            strict=False,
        )
        for i, byte in enumerate(data):
            mask[i] |= byte
    return bytes(mask)


def _check_counter_crc(msg: Message) -> None:
    names = {s.name: s for s in msg.signals}
    counter = names.get(COUNTER_SIGNAL)
    crc = names.get(CRC_SIGNAL)
    if counter is None or counter.length != 4 or counter.is_signed:
        raise DbcError(f"message {msg.name}: needs an unsigned 4-bit {COUNTER_SIGNAL!r} signal")
    if crc is None or crc.length != 8 or crc.is_signed:
        raise DbcError(f"message {msg.name}: needs an unsigned 8-bit {CRC_SIGNAL!r} signal")
    # The CRC owns exactly the last byte, whatever its byte order.
    probe = msg.encode(
        {s.name: (0xFF if s is crc else 0) for s in msg.signals},
        scaling=False,
        padding=False,
        strict=False,
    )
    if probe != bytes(msg.length - 1) + b"\xff":
        raise DbcError(
            f"message {msg.name}: the {CRC_SIGNAL!r} signal must fill the last byte "
            f"(byte {msg.length - 1}), got start bit {crc.start}"
        )


def load_dbc(path: str | Path | None = None) -> Database:
    """Load a DBC with cantools in strict mode and check the bench rules.

    Args:
        path: DBC file; None loads the DBC shipped with the package.

    Returns:
        The cantools database.

    Raises:
        DbcError: unreadable file, cantools strict error, or a broken bench rule.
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
        if msg.is_extended_frame:
            raise DbcError(f"DBC {dbc_path}: message {msg.name} uses a 29-bit id")
        _check_counter_crc(msg)
    return db


def message_specs(db: Database) -> dict[str, MessageSpec]:
    """Bench view of every message of ``db`` (checked with :func:`load_dbc` first).

    Args:
        db: a database returned by :func:`load_dbc`.

    Returns:
        Message specs by name, in DBC order.
    """
    specs: dict[str, MessageSpec] = {}
    for msg in db.messages:
        payload = tuple(
            _signal_spec(msg, s) for s in msg.signals if s.name not in (COUNTER_SIGNAL, CRC_SIGNAL)
        )
        specs[msg.name] = MessageSpec(
            name=msg.name,
            frame_id=msg.frame_id,
            length_bytes=msg.length,
            is_fd=bool(msg.is_fd),
            sender=msg.senders[0] if msg.senders else "",
            cycle_time_s=(msg.cycle_time / 1000.0) if msg.cycle_time else None,
            signals=payload,
            used_mask=_used_mask(msg),
        )
    return specs

"""Fixed bit layouts of the bench DBC's messages: raw integers in, payload bytes out (and back).

No bus, no ROS, no cantools at run time. :meth:`FrameLayout.from_message` compiles one
cantools :class:`~cantools.database.can.Message` once, when the DBC is loaded, into the bit
position of each signal; :meth:`FrameLayout.pack` and :meth:`FrameLayout.unpack` are then plain
integer arithmetic on the whole payload read as one integer:

- Intel (little-endian, ``@1``) signals live in ``int.from_bytes(payload, "little")``: their
  least significant bit is the DBC start bit.
- Motorola (big-endian, ``@0``) signals live in ``int.from_bytes(payload, "big")``, where a
  Motorola field is contiguous. The DBC start bit is the field's most significant bit in
  sawtooth numbering (byte ``start // 8``, bit ``start % 8``, bit 0 the least significant of
  its byte); in the big-endian integer of an ``n``-byte payload that bit is
  ``8 * (n - 1 - start // 8) + start % 8``, and the field's least significant bit is
  ``length - 1`` below it.

Both are checked against cantools' own encoding when a layout is compiled (each field, all
ones, must land on the very bits cantools sets) and, over random values of every field of the
shipped DBC, by the tests. Raw values are the signals' unscaled integers (two's complement for
signed signals); scaling, ranges, the alive counter and the CRC are the codec's business.
"""
from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Literal

from ieds_bench_bridge.can.dbc import COUNTER_SIGNAL, CRC_SIGNAL
from ieds_bench_bridge.errors import DbcError

if TYPE_CHECKING:
    from cantools.database.can import Message

__all__ = ["FrameLayout", "SignalLayout", "motorola_lsb_shift"]

#: The signals :meth:`FrameLayout.from_message` puts last, in this order.
TRAILING_SIGNALS = (COUNTER_SIGNAL, CRC_SIGNAL)


def motorola_lsb_shift(start: int, length: int, length_bytes: int) -> int:
    """Bit position of a Motorola field's LSB in ``int.from_bytes(payload, "big")``.

    Args:
        start: DBC start bit: the field's MSB in sawtooth numbering (byte ``start // 8``,
            bit ``start % 8`` of that byte, 0 = its least significant bit).
        length: field length [bit].
        length_bytes: payload length [byte].

    Returns:
        The shift of the field's LSB [bit] (0 = the last payload byte's least significant bit).

    Raises:
        DbcError: the field does not fit in the payload.
    """
    msb = 8 * (length_bytes - 1 - start // 8) + start % 8
    shift = msb - (length - 1)
    if length < 1 or shift < 0 or msb >= 8 * length_bytes:
        raise DbcError(
            f"Motorola field start {start}, {length} bit does not fit in {length_bytes} bytes"
        )
    return shift


@dataclass(frozen=True)
class SignalLayout:
    """Where one signal's raw value sits in the payload.

    Attributes:
        name: signal name.
        shift: bit position of the field's least significant bit in the payload read as one
            integer in the signal's byte order (``int.from_bytes(payload, "little")`` for Intel,
            ``"big"`` for Motorola) [bit].
        length: field length [bit].
        signed: two's-complement raw value.
        big_endian: Motorola byte order (``@0``); False: Intel (``@1``).
        mux_value: present only when the message's multiplexer has this raw value (None:
            always); fields of different values may share bits.
        mask: ``2**length - 1``, the field's bits once shifted down (derived).
    """

    name: str
    shift: int
    length: int
    signed: bool
    big_endian: bool
    mux_value: int | None = None
    mask: int = field(init=False)

    def __post_init__(self) -> None:
        if self.length < 1 or self.shift < 0:
            raise DbcError(
                f"signal {self.name}: bad field (shift {self.shift}, length {self.length})"
            )
        object.__setattr__(self, "mask", (1 << self.length) - 1)

    def little_mask(self, length_bytes: int) -> int:
        """The field's bits in ``int.from_bytes(payload, "little")``."""
        bits = self.mask << self.shift
        return _big_to_little(bits, length_bytes) if self.big_endian else bits

    def coexists(self, other: SignalLayout) -> bool:
        """Both can be in one frame (not two pages of a multiplexed message)."""
        return self.mux_value is None or other.mux_value is None or (
            self.mux_value == other.mux_value)

    @property
    def raw_min(self) -> int:
        """Smallest raw value the field holds."""
        return -(1 << (self.length - 1)) if self.signed else 0

    @property
    def raw_max(self) -> int:
        """Largest raw value the field holds."""
        return (1 << (self.length - 1)) - 1 if self.signed else self.mask


# One field for the pack/unpack loops: (shift in the layout's word, mask, sign bit; the sign
# bit is 0 for an unsigned field).
_Field = tuple[int, int, int]


@dataclass(frozen=True)
class FrameLayout:
    """The bit layout of one message: every signal's field, in one fixed order.

    The order is the payload signals in the order of the cantools message's signals (the order
    of :attr:`MessageSpec.signals <ieds_bench_bridge.can.dbc.MessageSpec.signals>`), then the
    protection signals (the shipped DBC's ``counter``, then ``crc``: :data:`TRAILING_SIGNALS`),
    so the codec's payload raws plus the counter and a 0 for the checksum are exactly the values
    :meth:`pack` takes. Fields of different pages of a multiplexed message may share bits: the
    codec packs the raws of the other pages as 0.

    The pack and unpack loops work on one integer, the layout's *word*: the payload read
    little-endian when the message has Intel signals only, big-endian when it has Motorola
    signals only, and both side by side when it mixes them (little-endian in the low
    ``8 * length_bytes`` bits, big-endian above).

    Attributes:
        name: message name.
        length_bytes: payload length [byte].
        signals: the signals' fields, in the layout's order.
        names: the signals' names, in the layout's order (derived).
        used_mask: bits owned by a signal, in ``int.from_bytes(payload, "little")`` (derived).
    """

    name: str
    length_bytes: int
    signals: tuple[SignalLayout, ...]
    names: tuple[str, ...] = field(init=False)
    used_mask: int = field(init=False)
    _fields: tuple[_Field, ...] = field(init=False, repr=False, compare=False)
    _byteorder: Literal["little", "big"] = field(init=False, repr=False, compare=False)
    _mixed: bool = field(init=False, repr=False, compare=False)

    def __post_init__(self) -> None:
        nbits = 8 * self.length_bytes
        has_little = any(not s.big_endian for s in self.signals)
        has_big = any(s.big_endian for s in self.signals)
        # Motorola fields sit above the Intel half of the word when the message has both.
        big_offset = nbits if has_little else 0
        fields: list[_Field] = []
        used = 0
        seen: list[tuple[SignalLayout, int]] = []
        for sig in self.signals:
            if sig.shift + sig.length > nbits:
                raise DbcError(
                    f"message {self.name}: signal {sig.name} (bits {sig.shift}.."
                    f"{sig.shift + sig.length - 1}) is outside its {self.length_bytes} bytes"
                )
            bits = sig.little_mask(self.length_bytes)
            for other, other_bits in seen:   # pages of a multiplexed message may share bits
                if bits & other_bits and sig.coexists(other):
                    raise DbcError(f"message {self.name}: signal {sig.name} overlaps "
                                   f"{other.name}")
            seen.append((sig, bits))
            used |= bits
            shift = sig.shift + big_offset if sig.big_endian else sig.shift
            fields.append((shift, sig.mask, 1 << (sig.length - 1) if sig.signed else 0))
        object.__setattr__(self, "names", tuple(s.name for s in self.signals))
        object.__setattr__(self, "used_mask", used)
        object.__setattr__(self, "_fields", tuple(fields))
        object.__setattr__(self, "_byteorder", "big" if has_big and not has_little else "little")
        object.__setattr__(self, "_mixed", has_big and has_little)

    @staticmethod
    def fields_of(msg: Message) -> list[SignalLayout]:
        """Every signal's field of a cantools message, in ``msg.signals`` order (a float
        signal is its 32 or 64 raw bits; multiplexed ones carry their selector value)."""
        n = int(msg.length)
        out: list[SignalLayout] = []
        for sig in msg.signals:
            big = sig.byte_order == "big_endian"
            shift = motorola_lsb_shift(sig.start, sig.length, n) if big else int(sig.start)
            ids = sig.multiplexer_ids
            mux = int(ids[0]) if ids else None
            out.append(SignalLayout(sig.name, shift, int(sig.length),
                                    bool(sig.is_signed) and not sig.is_float, big, mux))
        return out

    @classmethod
    def from_message(cls, msg: Message,
                     trailing: tuple[str, ...] = TRAILING_SIGNALS) -> FrameLayout:
        """Compile a cantools message (once, at load) and check it against cantools.

        Args:
            msg: a message of a database loaded with :func:`~ieds_bench_bridge.can.dbc.load_dbc`.
            trailing: signals put last, in this order (the protection signals: the shipped
                DBC's ``counter`` and ``crc``); those the message lacks are left out.

        Returns:
            Its layout: the other signals in ``msg.signals`` order, then ``trailing``.

        Raises:
            DbcError: a field that does not land on the bits cantools encodes for it.
        """
        fields = cls.fields_of(msg)
        last = [f for name in trailing for f in fields if f.name == name]
        ordered = [f for f in fields if f.name not in trailing] + last
        layout = cls(name=msg.name, length_bytes=int(msg.length), signals=tuple(ordered))
        layout.check_against(msg)
        return layout

    def check_against(self, msg: Message) -> None:
        """Check that every field, all ones, is where cantools puts it (the others 0): its
        encoding, or for a multiplexed message its decoding (the field's page selected).

        Args:
            msg: the cantools message the layout was compiled from.

        Raises:
            DbcError: a field differs from cantools' encoding.
        """
        import struct

        muxer = next((s.name for s in msg.signals if s.is_multiplexer), None)
        for k, sig in enumerate(self.signals):
            cs = msg.get_signal_by_name(sig.name)
            if cs.is_float:      # a finite pattern (all ones is a NaN)
                want_value: float = -1.5
                ones = int.from_bytes(struct.pack("<f" if sig.length == 32 else "<d", -1.5),
                                      "little")
            else:
                ones = -1 if sig.signed else sig.mask
                want_value = ones
            raws = [ones if i == k else 0 for i in range(len(self.signals))]
            if muxer is None:
                values = [want_value if i == k else 0 for i in range(len(self.signals))]
                want = msg.encode(
                    dict(zip(self.names, values)), scaling=False, padding=False, strict=False
                )
                got = self.pack(raws)
                if got != want:
                    raise DbcError(
                        f"message {self.name}: layout of {sig.name} gives {got.hex()}, "
                        f"cantools {want.hex()}"
                    )
                continue
            sel = self.names.index(muxer)
            pages = sorted({f.mux_value for f in self.signals if f.mux_value is not None})
            tries = [(sig.mux_value if sig.mux_value is not None else pages[0], want_value)]
            if k == sel:          # the multiplexer itself: each page's value (all ones is none)
                tries = [(p, p) for p in pages]
            elif self.signals[sel].little_mask(self.length_bytes) & (
                    sig.little_mask(self.length_bytes)):
                raise DbcError(f"message {self.name}: {sig.name} overlaps the multiplexer")
            for page, want_value in tries:
                raws[sel] = page
                if k != sel:
                    raws[k] = ones
                data = self.pack(raws)
                decoded = msg.decode(data, decode_choices=False, scaling=False)
                value = decoded.get(sig.name) if isinstance(decoded, dict) else None
                if value != want_value:
                    raise DbcError(
                        f"message {self.name}: layout of {sig.name} gives {data.hex()}, which "
                        f"cantools decodes to {value!r}")

    def index(self, name: str) -> int:
        """Position of signal ``name`` in the layout's order (DbcError if absent)."""
        try:
            return self.names.index(name)
        except ValueError:
            raise DbcError(f"message {self.name} has no signal {name!r}") from None

    def pack(self, raws: Sequence[int]) -> bytes:
        """Payload bytes of raw values given in the layout's order.

        Args:
            raws: one raw integer per signal, in :attr:`names` order; each must fit its field
                (signed values in two's complement; bits beyond the field are cut off).

        Returns:
            The payload, :attr:`length_bytes` long, bits no signal owns 0.

        Raises:
            ValueError: not one value per signal.
        """
        if len(raws) != len(self._fields):
            raise ValueError(
                f"message {self.name}: {len(raws)} raw values for {len(self._fields)} signals"
            )
        word = 0
        for raw, (shift, mask, _) in zip(raws, self._fields):
            word |= (raw & mask) << shift
        n = self.length_bytes
        if self._mixed:  # the Motorola half, re-read little-endian, onto the Intel half
            word = (word & ((1 << (8 * n)) - 1)) | _big_to_little(word >> (8 * n), n)
        return word.to_bytes(n, self._byteorder)

    def unpack(self, data: bytes | bytearray) -> list[int]:
        """Raw values of every signal of a payload, in the layout's order.

        Args:
            data: the payload, :attr:`length_bytes` long.

        Returns:
            One raw integer per signal (signed fields sign-extended), in :attr:`names` order.

        Raises:
            ValueError: ``data`` has the wrong length.
        """
        if len(data) != self.length_bytes:
            raise ValueError(
                f"message {self.name}: {len(data)} bytes, expected {self.length_bytes}"
            )
        word = int.from_bytes(data, self._byteorder)
        if self._mixed:  # the Motorola half above the Intel half
            word |= int.from_bytes(data, "big") << (8 * self.length_bytes)
        # (raw ^ sign) - sign sign-extends a two's-complement field (sign: its top bit, or 0)
        return [(((word >> shift) & mask) ^ sign) - sign for shift, mask, sign in self._fields]


def _big_to_little(word: int, length_bytes: int) -> int:
    """The payload integer read big-endian, re-read little-endian."""
    return int.from_bytes(word.to_bytes(length_bytes, "big"), "little")

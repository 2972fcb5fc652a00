"""Frame protection of a bench message: alive counter and checksum, from a documented set.
No bus, no ROS.

Checksum algorithms (``algorithm`` in a bench mapping, docs/can.md "Bringing your own bench"),
each over an optional prefix (bytes fed first: the frame id, an AUTOSAR data id) followed by
every payload byte except the checksum byte, in byte order:

=================== ================================================== ========================
algorithm           definition                                         check ("123456789")
=================== ================================================== ========================
``none``            no checksum                                        --
``crc8_sae_j1850``  CRC-8, poly 0x1D, init 0xFF, xorout 0xFF           0x4B
``crc8_autosar``    CRC-8, poly 0x2F, init 0xFF, xorout 0xFF           0xDF
``crc8``            CRC-8 with the given ``poly``, ``init``, ``xorout`` e.g. 0x07/0x00/0x00: 0xF4
``xor8``            XOR of the bytes                                   0x31
``sum_complement8`` 0xFF - (sum of the bytes mod 256)                  0x22
``e2e_p01``         AUTOSAR E2E profile 1: CRC-8 poly 0x1D, init 0x00, (the spec's examples)
                    xorout 0x00 over the data id (``data_id_mode``
                    ``both``: low byte, high byte; ``low``: low byte;
                    ``alt``: low byte when the counter is even, high
                    byte when odd), then the data; counter 0..14
=================== ================================================== ========================

All CRCs are MSB-first (no reflection), as AUTOSAR ``Crc_CalculateCRC8`` and
``Crc_CalculateCRC8H2F``.
The compiled engine runs the same definitions (``canio.hpp`` ``Checksum``: the CRC family, XOR and
sum, each as ``init``, the bytes, ``xorout``); :meth:`Checksum.engine_plan` hands them over.
"""
from __future__ import annotations

import functools
from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Any

from ieds_bench_bridge.errors import DbcError

#: The documented algorithms, in the order of the table above.
ALGORITHMS = ("none", "crc8_sae_j1850", "crc8_autosar", "crc8", "xor8", "sum_complement8",
              "e2e_p01")
#: Prefixes a checksum can cover before the payload (besides e2e_p01's data id).
PREFIXES = ("none", "frame_id_le16", "frame_id_be16", "frame_id_le32", "frame_id_be32")
#: AUTOSAR E2E profile 1 data id modes supported here (the nibble mode is not).
E2E_P01_MODES = ("both", "low", "alt")
#: AUTOSAR E2E profile 1 alive counter: 0..14 (15 is invalid).
E2E_P01_COUNTER_MODULO = 15

#: Family codes of the compiled engine (canio.hpp ``Checksum``).
ENGINE_NONE, ENGINE_CRC8, ENGINE_XOR8, ENGINE_SUM8 = 0, 1, 2, 3

_NAMED_CRC = {"crc8_sae_j1850": (0x1D, 0xFF, 0xFF), "crc8_autosar": (0x2F, 0xFF, 0xFF),
              "e2e_p01": (0x1D, 0x00, 0x00)}


@functools.lru_cache(maxsize=16)
def crc8_table(poly: int) -> tuple[int, ...]:
    """Table of the MSB-first CRC-8 with polynomial ``poly`` (one entry per byte value)."""
    table = []
    for byte in range(256):
        crc = byte
        for _ in range(8):
            crc = ((crc << 1) ^ poly) & 0xFF if crc & 0x80 else (crc << 1) & 0xFF
        table.append(crc)
    return tuple(table)


def crc8(data: bytes | bytearray, poly: int, init: int, xorout: int) -> int:
    """MSB-first CRC-8 of ``data`` (no reflection).

    Args:
        data: bytes to protect.
        poly: generator polynomial without the x^8 term (0x1D, 0x2F, 0x07, ...).
        init: register before the first byte.
        xorout: XORed onto the register after the last byte.

    Returns:
        The CRC, 0..255.
    """
    table = crc8_table(poly)
    crc = init
    for byte in data:
        crc = table[crc ^ byte]
    return crc ^ xorout


def _byte(key: str, value: Any, where: str) -> int:
    if isinstance(value, bool) or not isinstance(value, int) or not 0 <= value <= 0xFF:
        raise DbcError(f"{where}: {key} = {value!r}: must be an int 0..255 (e.g. 0x1D)")
    return value


@dataclass(frozen=True)
class Checksum:
    """One checksum definition (module docstring), with its prefix resolved to bytes.

    Attributes:
        algorithm: one of :data:`ALGORITHMS`.
        poly: CRC polynomial (CRC algorithms).
        init: register before the first byte.
        xorout: XORed onto the result.
        prefix_even: bytes fed before the payload when the alive counter is even.
        prefix_odd: the same when it is odd (differs only for ``e2e_p01`` mode ``alt``).
        description: how the mapping said it (for messages).
    """

    algorithm: str = "none"
    poly: int = 0
    init: int = 0
    xorout: int = 0
    prefix_even: bytes = b""
    prefix_odd: bytes = b""
    description: str = "none"
    _table: tuple[int, ...] = field(default=(), init=False, repr=False, compare=False)
    _states: tuple[int, int] = field(default=(0, 0), init=False, repr=False, compare=False)

    def __post_init__(self) -> None:
        if self.algorithm not in ALGORITHMS:
            raise DbcError(f"checksum algorithm {self.algorithm!r}: not one of "
                           f"{', '.join(ALGORITHMS)}")
        if self.kind == "crc":
            object.__setattr__(self, "_table", crc8_table(self.poly))
        states = tuple(self._feed(self.init, p) for p in (self.prefix_even, self.prefix_odd))
        object.__setattr__(self, "_states", states)

    @property
    def kind(self) -> str:
        """``none``, ``crc``, ``xor`` or ``sum``."""
        a = self.algorithm
        if a == "none":
            return "none"
        if a == "xor8":
            return "xor"
        if a == "sum_complement8":
            return "sum"
        return "crc"

    def _feed(self, state: int, data: bytes | bytearray) -> int:
        kind = self.kind
        if kind == "crc":
            table = self._table
            for byte in data:
                state = table[state ^ byte]
        elif kind == "xor":
            for byte in data:
                state ^= byte
        elif kind == "sum":
            state = (state + sum(data)) & 0xFF
        return state

    def compute(self, covered: bytes | bytearray, counter: int = 0) -> int:
        """The checksum over the prefix of ``counter``'s parity and ``covered``.

        Args:
            covered: the payload bytes it covers (every byte but the checksum byte).
            counter: the frame's alive counter (picks the prefix).

        Returns:
            The checksum byte.
        """
        return self._feed(self._states[counter & 1], covered) ^ self.xorout

    def state(self, counter: int = 0) -> int:
        """The register after the prefix of ``counter``'s parity (before the payload)."""
        return self._states[counter & 1]

    def engine_plan(self) -> dict[str, Any]:
        """The compiled engine's fields of this checksum (``algo``, ``poly``, ``init``,
        ``xorout``, ``prefix_even``, ``prefix_odd``)."""
        code = {"none": ENGINE_NONE, "crc": ENGINE_CRC8, "xor": ENGINE_XOR8,
                "sum": ENGINE_SUM8}[self.kind]
        return {"algo": code, "poly": self.poly, "init": self.init, "xorout": self.xorout,
                "prefix_even": bytes(self.prefix_even), "prefix_odd": bytes(self.prefix_odd)}


def _prefix(value: Any, frame_id: int, where: str) -> bytes:
    if value is None or value == "none":
        return b""
    if isinstance(value, list):
        return bytes(_byte("prefix", v, where) for v in value)
    if value not in PREFIXES:
        raise DbcError(f"{where}: prefix = {value!r}: must be one of {', '.join(PREFIXES)} or "
                       f"a list of byte values")
    n = 2 if value.endswith("16") else 4
    if n == 2 and frame_id > 0xFFFF:
        raise DbcError(f"{where}: prefix = {value}: the frame id 0x{frame_id:X} needs 4 bytes "
                       f"(frame_id_le32 / frame_id_be32)")
    return frame_id.to_bytes(n, "little" if "_le" in value else "big")


_CHECKSUM_KEYS = {"signal", "algorithm", "poly", "init", "xorout", "prefix", "data_id",
                  "data_id_mode"}


def checksum_from_mapping(raw: Mapping[str, Any], *, frame_id: int, where: str) -> Checksum:
    """A :class:`Checksum` from a mapping's ``checksum`` entry (``signal`` is the caller's).

    Args:
        raw: ``{algorithm: ..., poly/init/xorout (crc8), prefix, data_id, data_id_mode
            (e2e_p01)}``.
        frame_id: the message's id (for the frame-id prefixes).
        where: what to name in errors (``protection.messages.X.checksum``).

    Raises:
        DbcError: unknown algorithm, missing or bad parameter (the message names it).
    """
    extra = set(raw) - _CHECKSUM_KEYS
    if extra:
        raise DbcError(f"{where}.{sorted(extra)[0]}: unknown key (allowed: "
                       f"{', '.join(sorted(_CHECKSUM_KEYS))})")
    algo = raw.get("algorithm")
    if algo not in ALGORITHMS:
        raise DbcError(f"{where}.algorithm = {algo!r}: unknown checksum algorithm (documented: "
                       f"{', '.join(ALGORITHMS)})")
    prefix = _prefix(raw.get("prefix"), frame_id, f"{where}.prefix")
    if algo == "crc8":
        missing = [k for k in ("poly", "init") if k not in raw]
        if missing:
            raise DbcError(f"{where}: algorithm crc8 needs {' and '.join(missing)} "
                           f"(and optionally xorout, default 0)")
        poly, init = _byte("poly", raw["poly"], where), _byte("init", raw["init"], where)
        xorout = _byte("xorout", raw.get("xorout", 0), where)
        desc = f"crc8 (poly 0x{poly:02X}, init 0x{init:02X}, xorout 0x{xorout:02X})" + (
            " over the prefix and the payload" if prefix else "")
        return Checksum("crc8", poly, init, xorout, prefix, prefix, desc)
    for key in ("poly", "init", "xorout"):
        if key in raw:
            raise DbcError(f"{where}.{key}: only for algorithm crc8 ({algo} fixes it)")
    if algo == "e2e_p01":
        if "prefix" in raw:
            raise DbcError(f"{where}.prefix: e2e_p01 covers its data_id instead")
        data_id = raw.get("data_id")
        if isinstance(data_id, bool) or not isinstance(data_id, int) or not (
                0 <= data_id <= 0xFFFF):
            raise DbcError(f"{where}.data_id = {data_id!r}: e2e_p01 needs a 16-bit data id")
        mode = raw.get("data_id_mode", "both")
        if mode not in E2E_P01_MODES:
            raise DbcError(f"{where}.data_id_mode = {mode!r}: must be one of "
                           f"{', '.join(E2E_P01_MODES)} (the nibble mode is not supported)")
        lo, hi = data_id & 0xFF, data_id >> 8
        even, odd = {"both": (bytes((lo, hi)),) * 2, "low": (bytes((lo,)),) * 2,
                     "alt": (bytes((lo,)), bytes((hi,)))}[mode]
        poly, init, xorout = _NAMED_CRC[algo]
        return Checksum(algo, poly, init, xorout, even, odd,
                        f"e2e_p01 (data id 0x{data_id:04X}, mode {mode})")
    if "data_id" in raw or "data_id_mode" in raw:
        raise DbcError(f"{where}.data_id: only for algorithm e2e_p01")
    over = f" over {raw['prefix']} and the payload" if prefix and isinstance(
        raw.get("prefix"), str) else " over the prefix and the payload" if prefix else ""
    if algo in _NAMED_CRC:
        poly, init, xorout = _NAMED_CRC[algo]
        return Checksum(algo, poly, init, xorout, prefix, prefix, algo + over)
    if algo == "xor8":
        return Checksum("xor8", 0, 0, 0, prefix, prefix, "xor8" + over)
    if algo == "sum_complement8":
        return Checksum("sum_complement8", 0, 0, 0xFF, prefix, prefix, "sum_complement8" + over)
    if prefix:
        raise DbcError(f"{where}.prefix: algorithm none covers nothing")
    return Checksum()


@dataclass(frozen=True)
class Protection:
    """Alive counter and checksum of one message.

    Attributes:
        counter: the alive counter's signal (None: the message has none).
        counter_modulo: the counter counts ``0 .. counter_modulo - 1`` (``2**width``; 15 for
            E2E profile 1).
        checksum_signal: the checksum's signal (None: none).
        checksum_byte: its byte in the payload (-1: none).
        checksum: the algorithm.
    """

    counter: str | None = None
    counter_modulo: int = 16
    checksum_signal: str | None = None
    checksum_byte: int = -1
    checksum: Checksum = field(default_factory=Checksum)

    @property
    def signals(self) -> tuple[str, ...]:
        """The protection signals, counter first (those present)."""
        return tuple(s for s in (self.counter, self.checksum_signal) if s is not None)

    def describe(self) -> str:
        """``"counter X (mod N), checksum Y: algorithm"`` for messages and listings."""
        parts = [f"counter {self.counter} (mod {self.counter_modulo})" if self.counter
                 else "no counter"]
        parts.append(f"checksum {self.checksum_signal} (byte {self.checksum_byte}): "
                     f"{self.checksum.description}" if self.checksum_signal else "no checksum")
        return ", ".join(parts)


__all__ = [
    "ALGORITHMS", "E2E_P01_COUNTER_MODULO", "E2E_P01_MODES", "PREFIXES", "Checksum",
    "Protection", "checksum_from_mapping", "crc8", "crc8_table",
]

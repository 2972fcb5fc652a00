"""Bus load from the DBC and the configured cycle times, classic CAN and CAN FD (worst case).

Frame lengths in bits, worst-case bit stuffing (a stuff bit after every 4 bits after the first 5):

- classic, 11-bit id: ``47 + 8n + floor((34 + 8n - 1) / 4)``; 29-bit id: ``67 + 8n +
  floor((54 + 8n - 1) / 4)`` (47/67 overhead bits incl. 3 bits intermission; 34/54 stuffable
  bits besides the data: SOF..CRC).
- CAN FD (ISO 11898-1:2015), split into the part sent at the nominal (arbitration) bit rate and the
  part sent at the data bit rate (BRS set):
  nominal: arbitration field ``A`` = 17 bits (11-bit id: SOF, id, RRS, IDE, FDF, res, BRS) or
  36 (29-bit), its dynamic stuff bits ``floor((A - 1) / 4)``, and 13 bits after the CRC (CRC
  delimiter, ACK, ACK delimiter, EOF 7, intermission 3);
  data: ESI + DLC (5 bits) + 8n data bits, their dynamic stuff bits
  ``floor((A + 5 + 8n - 1) / 4) - floor((A - 1) / 4)``, stuff count (4) + CRC (17 bits up to 16
  data bytes, 21 above) and the fixed stuff bits of that field (6 or 7).
  BRS and the CRC delimiter are counted at the nominal rate (conservative).

Load = sum over messages of frames/s times frame duration, in percent of the bus time.
"""
from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any

from cantools.database.can import Database

from ieds_bench_bridge.can.dbc import CLASSIC_MAX_BYTES, FD_LENGTHS, MessageSpec, message_specs
from ieds_bench_bridge.errors import BusLoadError

#: Default refusal limit [%] of bus time.
DEFAULT_LIMIT_PCT = 70.0

# Bits besides the data, classic frames (SOF .. intermission).
_CLASSIC_OVERHEAD = {False: 47, True: 67}
# Bits subject to stuffing besides the data, classic frames (SOF .. CRC).
_CLASSIC_STUFFABLE = {False: 34, True: 54}
# CAN FD arbitration field up to and including BRS.
_FD_ARBITRATION = {False: 17, True: 36}
_FD_TAIL_NOMINAL = 13  # CRC delimiter, ACK, ACK delimiter, EOF (7), intermission (3)


def _check_bytes(n_bytes: int, fd: bool) -> None:
    if fd and n_bytes not in FD_LENGTHS:
        raise BusLoadError(f"{n_bytes} bytes is no CAN FD payload length {FD_LENGTHS}")
    if not fd and not 0 <= n_bytes <= CLASSIC_MAX_BYTES:
        raise BusLoadError(f"{n_bytes} bytes do not fit a classic CAN frame (0..8)")


def classic_frame_bits(n_bytes: int, *, extended: bool = False) -> int:
    """Worst-case length of a classic data frame [bits], intermission included.

    Args:
        n_bytes: payload length, 0..8.
        extended: 29-bit identifier.

    Returns:
        Bits on the bus.
    """
    _check_bytes(n_bytes, fd=False)
    data = 8 * n_bytes
    return _CLASSIC_OVERHEAD[extended] + data + (_CLASSIC_STUFFABLE[extended] + data - 1) // 4


def fd_frame_bits(n_bytes: int, *, extended: bool = False) -> tuple[int, int]:
    """Worst-case length of a CAN FD data frame, split by bit rate.

    Args:
        n_bytes: payload length (a CAN FD length, 0..64).
        extended: 29-bit identifier.

    Returns:
        ``(nominal_bits, data_bits)``: bits sent at the arbitration rate and at the data rate.
    """
    _check_bytes(n_bytes, fd=True)
    arb = _FD_ARBITRATION[extended]
    data = 8 * n_bytes
    stuff_arb = (arb - 1) // 4
    stuff_data = (arb + 5 + data - 1) // 4 - stuff_arb
    crc_bits = 17 if n_bytes <= 16 else 21
    fixed_stuff = 1 + (4 + crc_bits - 1) // 4
    nominal = arb + stuff_arb + _FD_TAIL_NOMINAL
    data_phase = 5 + data + stuff_data + 4 + crc_bits + fixed_stuff
    return nominal, data_phase


@dataclass(frozen=True)
class MessageLoad:
    """Load of one message.

    Attributes:
        name: message name.
        frame_id: arbitration id.
        n_bytes: payload length.
        frames_per_s: frames per second.
        nominal_bits: bits per frame at the nominal rate.
        data_bits: bits per frame at the data rate (0 on classic CAN or without BRS).
        frame_time_s: duration of one frame [s].
        load_pct: share of bus time [%].
    """

    name: str
    frame_id: int
    n_bytes: int
    frames_per_s: float
    nominal_bits: int
    data_bits: int
    frame_time_s: float
    load_pct: float


@dataclass(frozen=True)
class BusLoadReport:
    """Bus load of a configuration.

    Attributes:
        bitrate: nominal (arbitration) bit rate [bit/s].
        data_bitrate: CAN FD data bit rate [bit/s] (None on classic CAN).
        fd: frames are CAN FD frames.
        brs: FD frames switch to the data bit rate.
        frames_per_s: all frames per second.
        load_pct: total share of bus time [%].
        messages: per-message loads, largest first.
    """

    bitrate: int
    data_bitrate: int | None
    fd: bool
    brs: bool
    frames_per_s: float
    load_pct: float
    messages: tuple[MessageLoad, ...]

    def top(self, n: int = 3) -> tuple[MessageLoad, ...]:
        """The ``n`` largest contributors."""
        return self.messages[:n]

    def bus_description(self) -> str:
        """E.g. ``classic CAN 500 kbit/s`` or ``CAN FD 500 kbit/s / 2000 kbit/s``."""
        if not self.fd:
            return f"classic CAN {self.bitrate / 1000:g} kbit/s"
        data = f" / {self.data_bitrate / 1000:g} kbit/s" if self.brs else " (no BRS)"
        return f"CAN FD {self.bitrate / 1000:g} kbit/s{data}"

    def summary(self, n_top: int = 3) -> str:
        """One line: load, frames/s, bus, top contributors."""
        top = ", ".join(
            f"{m.name} {m.load_pct:.1f} % ({m.frames_per_s:g} frames/s)" for m in self.top(n_top)
        )
        return (
            f"bus load {self.load_pct:.1f} % on {self.bus_description()}, "
            f"{self.frames_per_s:g} frames/s; top: {top}"
        )

    def as_dict(self) -> dict[str, object]:
        """Plain JSON-able copy."""
        return {
            "bus": self.bus_description(),
            "load_pct": self.load_pct,
            "frames_per_s": self.frames_per_s,
            "messages": {
                m.name: {"frames_per_s": m.frames_per_s, "load_pct": m.load_pct,
                         "frame_time_us": m.frame_time_s * 1e6}
                for m in self.messages
            },
        }


def _specs(messages: Database | Mapping[str, MessageSpec]) -> Mapping[str, MessageSpec]:
    return message_specs(messages) if isinstance(messages, Database) else messages


def compute_bus_load(
    messages: Database | Mapping[str, MessageSpec],
    cycle_times_s: Mapping[str, float],
    *,
    bitrate: int,
    fd: bool = False,
    data_bitrate: int | None = None,
    brs: bool = True,
) -> BusLoadReport:
    """Worst-case bus load of the configured cycle times.

    Args:
        messages: the DBC (cantools database or message specs by name).
        cycle_times_s: cycle time per message name [s]; messages not listed are not sent.
        bitrate: nominal bit rate [bit/s].
        fd: send every frame as a CAN FD frame.
        data_bitrate: CAN FD data bit rate [bit/s] (required with ``fd`` and ``brs``).
        brs: FD frames use the data bit rate.

    Returns:
        The report.

    Raises:
        BusLoadError: unknown message, bad cycle time or bit rate, FD message on classic CAN.
    """
    specs = _specs(messages)
    if not (isinstance(bitrate, int) and 10_000 <= bitrate <= 1_000_000):
        raise BusLoadError(f"nominal bitrate must be 10000..1000000 bit/s, got {bitrate!r}")
    use_data_rate = fd and brs
    if use_data_rate:
        if not (isinstance(data_bitrate, int) and bitrate <= data_bitrate <= 20_000_000):
            raise BusLoadError(
                f"CAN FD data_bitrate must be {bitrate}..20000000 bit/s, got {data_bitrate!r}"
            )
    loads: list[MessageLoad] = []
    for name, cycle_s in cycle_times_s.items():
        spec = specs.get(name)
        if spec is None:
            raise BusLoadError(f"unknown message {name!r} in the cycle times")
        if not (isinstance(cycle_s, (int, float)) and math.isfinite(cycle_s) and cycle_s > 0):
            raise BusLoadError(f"cycle time of {name} must be finite and > 0 s, got {cycle_s!r}")
        if spec.is_fd and not fd:
            raise BusLoadError(
                f"{name} is a CAN FD message ({spec.length_bytes} bytes): "
                "it cannot be sent on a classic CAN bus"
            )
        ext = spec.is_extended
        if fd:
            nominal, data = fd_frame_bits(spec.length_bytes, extended=ext)
            if not use_data_rate:
                nominal, data = nominal + data, 0
        else:
            nominal, data = classic_frame_bits(spec.length_bytes, extended=ext), 0
        frame_time = nominal / bitrate + (data / data_bitrate if data else 0.0)
        rate = 1.0 / float(cycle_s)
        loads.append(
            MessageLoad(
                name=name,
                frame_id=spec.frame_id,
                n_bytes=spec.length_bytes,
                frames_per_s=rate,
                nominal_bits=nominal,
                data_bits=data,
                frame_time_s=frame_time,
                load_pct=100.0 * rate * frame_time,
            )
        )
    loads.sort(key=lambda m: (-m.load_pct, m.frame_id))
    return BusLoadReport(
        bitrate=bitrate,
        data_bitrate=data_bitrate if use_data_rate else None,
        fd=fd,
        brs=use_data_rate,
        frames_per_s=sum(m.frames_per_s for m in loads),
        load_pct=sum(m.load_pct for m in loads),
        messages=tuple(loads),
    )


def check_bus_load(
    messages: Database | Mapping[str, MessageSpec],
    cycle_times_s: Mapping[str, float],
    *,
    limit_pct: float = DEFAULT_LIMIT_PCT,
    **bus: Any,
) -> BusLoadReport:
    """Like :func:`compute_bus_load` (``bus``: its ``bitrate``, ``fd``, ``data_bitrate``,
    ``brs``) but refuse a load over ``limit_pct``.

    Raises:
        BusLoadError: the load exceeds the limit; the message names load, limit, bus, frames/s
            and the top contributors.
    """
    if not (math.isfinite(limit_pct) and 0.0 < limit_pct <= 100.0):
        raise BusLoadError(f"bus load limit must be in (0, 100] %, got {limit_pct!r}")
    report = compute_bus_load(messages, cycle_times_s, **bus)
    if report.load_pct > limit_pct:
        raise BusLoadError(
            f"bus load {report.load_pct:.1f} % exceeds the limit {limit_pct:g} % "
            f"({report.bus_description()}, {report.frames_per_s:g} frames/s); top contributors: "
            + ", ".join(
                f"{m.name} {m.load_pct:.1f} % ({m.frames_per_s:g} frames/s)" for m in report.top(3)
            )
            + ". Lower the rates, pack signals, raise the bit rate or use CAN FD."
        )
    return report

"""The compiled CAN path: the DBC plan for the C++ engine, and which path a profile runs. No ROS.

The engine (``src/canio``, built by ``make setup`` into the extension
``ieds_bench_bridge.can._canio``) receives, checks (alive counter, CRC), decodes, schedules,
encodes and sends in a thread of its own without the interpreter; Python sees one record per
state set and pushes the content of each host frame (docs/can.md, "The compiled CAN path").
It executes what this module compiles from the codec -- the DBC is read once, by cantools,
in :class:`~ieds_bench_bridge.can.codec.BenchCodec`; the bit layouts, ranges, counter and CRC
rules are handed over as they are, so both paths encode the same bytes (tested).

Paths (profile key ``periodic``):

- ``native``: the compiled path; refused if the extension is missing or the interface is one
  it does not reach.
- ``auto`` (default): ``native`` where it can run -- ``socketcan``, ``ieds_local``, and the
  one-process emulated bench (``virtual`` with the emulator in the bridge's process, joined by
  an in-process loopback) -- else the Python host loop.
- ``loop`` / ``bus`` / ``thread``: the Python paths (python-can adapters such as PCAN, Kvaser,
  Vector and slcan, which only python-can reaches).
"""
from __future__ import annotations

from collections.abc import Mapping, Sequence
from typing import Any

from ieds_bench_bridge.can.codec import BenchCodec
from ieds_bench_bridge.can.localbus import channel_directory
from ieds_bench_bridge.can.profile import BenchProfile
from ieds_bench_bridge.errors import ProfileError

try:   # a compiled extension without a stub: the type checker takes it as Any
    import ieds_bench_bridge.can._canio as _canio
except ImportError as _exc:  # not built (no compiler at install time): the Python path
    _canio = None
    IMPORT_ERROR = f"{type(_exc).__name__}: {_exc}"
else:
    IMPORT_ERROR = ""

#: Interfaces the compiled path opens itself.
NATIVE_INTERFACES = ("socketcan", "ieds_local")
#: Checksum algorithm codes of the engine (canio.hpp ``Checksum``).
CHECKSUM_NONE, CHECKSUM_CRC8, CHECKSUM_XOR8, CHECKSUM_SUM8 = 0, 1, 2, 3
#: Flags of ``queue_frame`` (the emulator's feedback faults; they combine).
QUEUE_NORMAL, QUEUE_FROZEN, QUEUE_BAD_CRC, QUEUE_DROP = 0, 1, 2, 4
#: Event kinds of ``take_events``.
EVENT_ERROR_FRAME, EVENT_TX_ERROR, EVENT_RX_ERROR, EVENT_EXPIRED = 0, 1, 2, 3
#: Send buffer per ieds_local connection [bytes] (as LocalBus).
LOCAL_SEND_BUFFER_BYTES = 1 << 20


def available() -> bool:
    """True if the compiled engine is built and importable."""
    return _canio is not None


def engine() -> Any:
    """The extension module (ProfileError naming the import failure if it is not built)."""
    if _canio is None:
        raise ProfileError(
            f"periodic = native: the compiled CAN path is not built ({IMPORT_ERROR}); "
            "`make setup` builds it (needs g++ and zlib), or use periodic: auto / loop")
    return _canio


def choose_path(profile: BenchProfile, in_process_emulator: bool = False) -> tuple[str, str]:
    """Which host path a profile runs: ``("native" | "python", why)``.

    Args:
        profile: the bench profile (its ``periodic`` key decides).
        in_process_emulator: the bench emulator runs in the caller's process (sim-can), so a
            ``virtual`` bus can be the engine's in-process loopback.

    Raises:
        ProfileError: ``periodic: native`` where the compiled path cannot run.
    """
    reachable = profile.interface in NATIVE_INTERFACES or (
        profile.interface == "virtual" and in_process_emulator)
    mode = profile.periodic
    if mode == "native":
        engine()
        if not reachable:
            raise ProfileError(
                f"periodic = native: the compiled path does not reach interface "
                f"{profile.interface!r} (it opens {', '.join(NATIVE_INTERFACES)} and the "
                f"in-process emulated bench); use periodic: auto or loop for python-can "
                f"adapters")
        return "native", "periodic: native"
    if mode != "auto":
        return "python", f"periodic: {mode}"
    if not reachable:
        return "python", (f"interface {profile.interface} is reached through python-can "
                          f"(the compiled path opens {', '.join(NATIVE_INTERFACES)})")
    if _canio is None:
        return "python", f"the compiled CAN path is not built ({IMPORT_ERROR})"
    return "native", f"compiled engine on {profile.interface}"


def message_plan(codec: BenchCodec, name: str, *, bus_fd: bool, brs: bool) -> dict[str, Any]:
    """One DBC message as the engine's plan: fields, conversions, counter and checksum.

    The fields are the codec's compiled layout (payload signals in the spec's order, then the
    message's alive counter and checksum, those it has); scale and offset are the spec's (a
    mapping's SI conversion and sign folded in); the checksum is the message's
    (:class:`~ieds_bench_bridge.can.protection.Checksum`: its family, polynomial, init,
    final XOR and prefix by counter parity).

    Args:
        codec: the codec of the DBC.
        name: message name.
        bus_fd: the bus is CAN FD (every frame goes out as an FD frame, as the Python path).
        brs: FD frames switch to the data bit rate.
    """
    spec = codec.message(name)
    layout = codec.layout(name)
    prot = spec.protection
    signals: list[dict[str, Any]] = []
    n_payload = len(spec.signals)
    for k, field in enumerate(layout.signals):
        entry: dict[str, Any] = {
            "name": field.name, "shift": field.shift, "length": field.length,
            "big_endian": field.big_endian, "signed": field.signed,
            "raw_min": field.raw_min, "raw_max": field.raw_max,
        }
        if k < n_payload:
            sig = spec.signals[k]
            entry.update(scale=sig.scale, offset=sig.offset, raw_min=sig.raw_min,
                         raw_max=sig.raw_max, wraps=sig.wraps, minimum=sig.minimum,
                         float_bits=sig.float_bits,
                         mux_value=-1 if sig.mux_value is None else sig.mux_value,
                         check_range=not sig.float_bits and (sig.raw_min, sig.raw_max) != (
                             field.raw_min, field.raw_max))
            if sig.float_bits:
                entry.update(raw_min=0, raw_max=(1 << sig.float_bits) - 1)
        signals.append(entry)
    send_fd = bool(bus_fd or spec.is_fd)
    out: dict[str, Any] = {
        "name": name, "id": spec.frame_id, "extended": spec.is_extended, "fd": spec.is_fd,
        "send_fd": send_fd, "brs": send_fd and brs, "length": spec.length_bytes,
        "signals": signals,
        "mux_selector": (layout.names.index(spec.mux_selector)
                         if spec.mux_selector is not None else -1),
    }
    index = {n: i for i, n in enumerate(layout.names)}
    if prot.counter is not None:
        out.update(counter=index[prot.counter], counter_modulo=prot.counter_modulo)
    if prot.checksum_signal is not None and prot.checksum.kind != "none":
        out.update(checksum=index[prot.checksum_signal], checksum_byte=prot.checksum_byte,
                   **prot.checksum.engine_plan())
    elif prot.checksum_signal is not None:      # a checksum byte nobody computes: payload 0
        out.update(checksum=index[prot.checksum_signal], checksum_byte=prot.checksum_byte,
                   algo=CHECKSUM_NONE)
    return out


def plan(codec: BenchCodec, profile: BenchProfile,
         names: Sequence[str] | None = None) -> list[dict[str, Any]]:
    """The plan of ``names`` (default: every message of the DBC, in the codec's order)."""
    return [message_plan(codec, n, bus_fd=profile.fd, brs=profile.brs)
            for n in (names if names is not None else list(codec.specs))]


def attach(endpoint: Any, profile: BenchProfile, hub: Any = None) -> str:
    """Open the profile's bus for ``endpoint`` (``hub``: the in-process loopback of the
    one-process bench). Returns a description for the log.

    Raises:
        ProfileError: an interface the engine does not open.
        RuntimeError: the bus cannot be opened (the OS error, e.g. no AF_CAN).
    """
    if hub is not None:
        endpoint.attach_loopback(hub)
        return "in-process loopback"
    if profile.interface == "ieds_local":
        channel = str(profile.channel)
        base = channel_directory(channel).parent        # validates the channel name
        opts = dict(profile.bus_options)
        endpoint.attach_local(channel, str(base), bool(opts.get("fd", True)),
                              int(opts.get("send_buffer_bytes", LOCAL_SEND_BUFFER_BYTES)))
        return f"ieds_local:{channel} ({base})"
    if profile.interface == "socketcan":
        endpoint.attach_socketcan(str(profile.channel), profile.fd)
        return f"socketcan:{profile.channel}"
    raise ProfileError(f"interface {profile.interface!r}: not reachable on the compiled path")


def receive_counters(codec: BenchCodec, names: Sequence[str], messages: Sequence[Mapping[str, Any]]
                     ) -> tuple[dict[str, int], dict[str, int], dict[str, dict[str, int]],
                                dict[str, int]]:
    """The engine's receive counters in the codec's ``as_dict`` layout.

    Args:
        codec: the codec whose message ids name the rows.
        names: the engine's messages, in its order.
        messages: the engine's per-message stats (``stats()["messages"]``), in that order.

    Returns:
        ``(accepted, rejected, rejected_by_id, lost)``: frames accepted and lost per id
        (``"0x12F"``), rejects per reason and per id and reason; ids with none are left out.
    """
    accepted: dict[str, int] = {}
    lost: dict[str, int] = {}
    by_id: dict[str, dict[str, int]] = {}
    rejected: dict[str, int] = {}
    for name, m in zip(names, messages, strict=False):
        fid = f"0x{codec.specs[name].frame_id:03X}"
        if m["accepted"]:
            accepted[fid] = m["accepted"]
        if m["lost"]:
            lost[fid] = m["lost"]
        if m["rejected"]:
            by_id[fid] = dict(m["rejected"])
            for reason, n in m["rejected"].items():
                rejected[reason] = rejected.get(reason, 0) + n
    return accepted, rejected, by_id, lost

"""The emulated ECUs' frames in and out: the Python port (python-can bus, the codec, a send
queue) or the native port (the compiled engine: decode, encode, the queue and the sends in C++,
:mod:`~ieds_bench_bridge.can.native`). No ROS.

Both take the same calls from :class:`~ieds_bench_bridge.emulator.BenchEmulator` and produce
the same frames: the feedback of a tick is queued with its send time (latency, jitter), each
message keeps its alive counter, ``frozen`` repeats the last bytes, ``bad_crc`` corrupts the CRC
byte, ``drop`` advances the counter without sending (the receiver counts a gap); command frames
come back decoded by a strict codec (CRC, counter, length, range) or as rejections.
"""
from __future__ import annotations

import heapq
import math
from collections.abc import Callable, Mapping, Sequence
from pathlib import Path
from typing import Any

import can
import numpy as np

from ieds_bench_bridge.can import native
from ieds_bench_bridge.can.bus import CanLog, open_bus
from ieds_bench_bridge.can.codec import (
    BenchCodec,
    DecodedFrame,
    Rejection,
    RejectReason,
    _decoded_frame,
    float_raw,
    wrap_raw,
)
from ieds_bench_bridge.can.dbc import MessageSpec
from ieds_bench_bridge.can.profile import BenchProfile

NS = 1_000_000_000
MODE_NORMAL, MODE_FROZEN, MODE_BAD_CRC, MODE_DROP = (
    native.QUEUE_NORMAL, native.QUEUE_FROZEN, native.QUEUE_BAD_CRC, native.QUEUE_DROP)
Received = DecodedFrame | Rejection


class FeedbackEncoder:
    """Feedback encoding of the emulated ECUs (Python port): clamp/wrap to the DBC ranges, the
    codec packs.

    The same frames as :meth:`BenchCodec.encode_frame` with ``clamp=True`` (alive counter per
    message, CRC-8 over id + payload) for less: the ranges are checked once here (NaN/inf
    become 0 instead of raising) and the codec's own layout packing
    (:meth:`BenchCodec.pack_raw`) puts the raw values in, with no frame record or statistics.
    The bridge side keeps the strict codec; the tests check that every frame this encoder
    makes is the codec's own frame and accepted by it.
    """

    def __init__(self, codec: BenchCodec) -> None:
        self.codec = codec
        self._counter: dict[str, int] = {}
        self.clamped = 0

    def reset(self) -> None:
        """Restart every alive counter at 0 (a node restart)."""
        self._counter.clear()

    def encode(self, spec: MessageSpec, values: Sequence[float] | Mapping[str, float]) -> bytes:
        """Payload of ``spec`` from its payload values (spec order, or by signal name) with
        counter and CRC."""
        if isinstance(values, Mapping):
            values = [values[s.name] for s in spec.signals]
        raws: list[int] = []
        for sig, value in zip(spec.signals, values, strict=True):
            value = float(value)
            if not math.isfinite(value):
                value = 0.0
                self.clamped += 1
            if sig.float_bits:
                raw = float_raw(sig, value)
            elif sig.wraps:
                raw = wrap_raw(sig, value)
            else:
                raw = round((value - sig.offset) / sig.scale)
                if raw < sig.raw_min:
                    raw = sig.raw_min
                    self.clamped += 1
                elif raw > sig.raw_max:
                    raw = sig.raw_max
                    self.clamped += 1
            raws.append(raw)
        name = spec.name
        counter = self._counter.get(name, 0)
        self._counter[name] = (counter + 1) % self.codec.counter_modulo(name)
        return self.codec.pack_payload(name, raws, counter)


class PythonPort:
    """The emulated ECUs on a python-can bus (any interface; the Python path).

    Args:
        profile: the bench profile.
        codec: the emulator's strict codec.
        bus: an open bus (None: opened from the profile by :meth:`start`).
        log_path: CAN log of the emulator's side, None: none.
    """

    native = False

    def __init__(self, profile: BenchProfile, codec: BenchCodec, *, bus: can.BusABC | None,
                 log_path: Path | None) -> None:
        self.profile = profile
        self.codec = codec
        self.encoder = FeedbackEncoder(codec)
        self.bus = bus
        self.own_bus = bus is None
        self.log_path = log_path
        self.log: CanLog | None = None
        self._queue: list[tuple[float, int, can.Message, str]] = []
        self._seq = 0
        self._last_data: dict[str, bytes] = {}
        self.sent: dict[str, int] = {}
        self.tx_errors = 0

    @property
    def clamped(self) -> int:
        """Values clamped (or NaN set to 0) while encoding feedback."""
        return self.encoder.clamped

    def start(self, rt_priority: int = 0) -> str:
        """Open the bus (unless given) and the log; returns the path's description."""
        if self.bus is None:
            self.bus = open_bus(self.profile)
        if self.log_path is not None and self.log is None:
            self.log = CanLog(self.log_path)
        return f"python-can {self.profile.interface}"

    def receive(self, now_s: float, ignore: bool) -> tuple[list[Received], int]:
        """Command frames waiting on the bus, decoded (others' feedback skipped); with
        ``ignore`` (the emulated nodes are bus-off) none is decoded. Returns the results and
        the number of frames ignored."""
        bus = self.bus
        out: list[Received] = []
        ignored = 0
        if bus is None:
            return out, 0
        while True:
            try:
                msg = bus.recv(timeout=0.0)
            except Exception:  # a bus that is gone: nothing to receive
                break
            if msg is None:
                break
            if self.log is not None:
                self.log.on_message_received(msg)
            if msg.is_error_frame:
                continue
            if ignore:
                ignored += 1
                continue
            spec = self.codec.message_by_id(msg.arbitration_id, msg.is_extended_id)
            if spec is not None and not spec.is_command:
                continue  # another node's feedback (or our own echo)
            out.append(self.codec.decode(msg.arbitration_id, msg.data, is_fd=msg.is_fd,
                                         is_extended_id=msg.is_extended_id))
        return out, ignored

    def queue(self, spec: MessageSpec, values: Sequence[float], due_s: float, mode: int) -> None:
        """Encode one feedback frame now and send it at ``due_s`` (``mode``: flags frozen, bad
        CRC, drop)."""
        name = spec.name
        if mode & MODE_FROZEN and name in self._last_data:
            data = self._last_data[name]
        else:
            data = self.encoder.encode(spec, values)
            self._last_data[name] = data
        if mode & MODE_DROP:
            return
        if mode & MODE_BAD_CRC:
            b = spec.protection.checksum_byte if spec.protection.checksum_byte >= 0 else (
                len(data) - 1)
            data = data[:b] + bytes([data[b] ^ 0x5A]) + data[b + 1:]
        is_fd = self.profile.fd or spec.is_fd
        msg = can.Message(arbitration_id=spec.frame_id, data=data,
                          is_extended_id=spec.is_extended,
                          is_fd=is_fd, bitrate_switch=is_fd and self.profile.brs)
        heapq.heappush(self._queue, (due_s, self._seq, msg, name))
        self._seq += 1

    def queue_many(self, frames: Sequence[tuple[MessageSpec, Sequence[float], float, int]]
                   ) -> None:
        """:meth:`queue` for every ``(spec, values, due_s, mode)`` of a tick."""
        for spec, values, due_s, mode in frames:
            self.queue(spec, values, due_s, mode)

    def flush(self, now_s: float, silent: Callable[[str], bool]) -> int:
        """Send the queued frames due at ``now_s`` (a message fallen silent in between is not
        sent); returns how many went out."""
        n = 0
        q = self._queue
        while q and q[0][0] <= now_s + 1e-9:
            _, _, msg, name = heapq.heappop(q)
            if silent(name):
                continue
            if self._send(msg):
                self.sent[name] = self.sent.get(name, 0) + 1
                n += 1
        return n

    def _send(self, msg: can.Message) -> bool:
        try:
            self.bus.send(msg)  # type: ignore[union-attr]
        except Exception:  # a full or closed bus: counted, never fatal for the loop
            self.tx_errors += 1
            return False
        if self.log is not None:
            self.log.log_tx(msg)
        return True

    def next_due_s(self) -> float | None:
        """Send time of the next queued frame (None: none queued)."""
        return self._queue[0][0] if self._queue else None

    def send_error_frame(self, cls: int, data: bytes) -> bool:
        """A SocketCAN-style error frame (class bits ``cls``)."""
        if self.bus is None:
            return False
        return self._send(can.Message(arbitration_id=cls, data=data, is_error_frame=True,
                                      is_extended_id=True))

    def set_silent(self, names: Sequence[str]) -> None:
        """(The Python port asks ``silent`` at flush time.)"""

    def restart(self) -> None:
        """The emulated nodes restart: counters from scratch, nothing in flight."""
        self.codec.reset()
        self.encoder.reset()
        self._queue.clear()

    def clear(self) -> None:
        """Forget the queued frames and the last bytes (the emulator's reset)."""
        self._queue.clear()
        self._last_data.clear()

    def codec_stats(self) -> dict[str, Any]:
        return self.codec.stats.as_dict()

    def bus_stats(self) -> dict[str, int]:
        """The bus's own counters where it has them (ieds_local: frames dropped at receivers)."""
        fn = getattr(self.bus, "stats", None)
        return dict(fn()) if callable(fn) else {}

    def stop(self) -> None:
        if self.log is not None:
            self.log.stop()
            self.log = None
        if self.own_bus and self.bus is not None:
            self.bus.shutdown()
            self.bus = None


class NativePort:
    """The emulated ECUs on the compiled engine (``ieds_local``, SocketCAN, or the
    in-process loopback ``hub`` of the one-process bench).

    The engine decodes the command frames into a queue this port takes every tick, and sends
    the queued feedback at its send times from its own thread (``driven``: no thread, the
    caller flushes at simulated times).
    """

    native = True

    def __init__(self, profile: BenchProfile, codec: BenchCodec, *, hub: Any = None,
                 log_path: Path | None, driven: bool = False) -> None:
        eng = native.engine()
        self.profile = profile
        self.codec = codec
        self.driven = driven
        self.names = tuple(codec.specs)
        self.index = {n: i for i, n in enumerate(self.names)}
        self.ep = eng.Endpoint(native.plan(codec, profile, self.names), profile.max_counter_delta)
        self.hub = hub
        self.log_path = log_path
        self._order = {n: tuple(s.name for s in codec.message(n).signals) for n in self.names}
        self._commands = [n for n in self.names if codec.message(n).is_command]
        self._started = False
        self.tx_errors = 0

    @property
    def sent(self) -> dict[str, int]:
        st = self.ep.stats()["messages"]
        return {n: m["sent"] for n, m in zip(self.names, st) if m["sent"]}

    @property
    def clamped(self) -> int:
        return int(sum(m["clamped"] for m in self.ep.stats()["messages"]))

    def start(self, rt_priority: int = 0) -> str:
        """Open the bus and the log, start the engine's thread (unless driven)."""
        if not self._started:
            where = native.attach(self.ep, self.profile, self.hub)
            self.ep.set_rx([self.index[n] for n in self._commands])
            self.ep.set_queue_rx(True)
            self.ep.set_ignore_foreign(True)
            if self.log_path is not None:
                self.log_path.parent.mkdir(parents=True, exist_ok=True)
                self.ep.open_log(str(self.log_path))
            self._where = where
            self._started = True
        if not self.driven and not self.ep.running:
            self.ep.start(int(rt_priority), 20_000_000)
        return f"compiled engine on {self._where}"

    def receive(self, now_s: float, ignore: bool) -> tuple[list[Received], int]:
        """Command frames decoded by the engine since the last call (driven: received now)."""
        if self.driven:
            self.ep.poll(int(round(now_s * NS)), 0)
        out: list[Received] = []
        ignored = 0
        names, order = self.names, self._order
        for msg, reject, fid, ext, counter, lost, _mono, _wall, values in self.ep.take_rx():
            if ignore:
                ignored += 1
                continue
            name = names[msg] if msg >= 0 else None
            if reject >= 0:
                reason = RejectReason(native.engine().REJECT_NAMES[reject])
                detail = (f"{name}: {reason.value}" if name else
                          f"{'29-bit id' if ext else 'id'} 0x{fid:X} not in the DBC")
                out.append(Rejection(frame_id=fid, reason=reason, detail=detail, name=name))
                continue
            assert name is not None
            out.append(_decoded_frame(name, fid, dict(zip(order[name], values)), counter, lost))
        return out, ignored

    def queue(self, spec: MessageSpec, values: Sequence[float], due_s: float, mode: int) -> None:
        self.ep.queue_frame(self.index[spec.name], values, int(round(due_s * NS)), int(mode))

    def queue_many(self, frames: Sequence[tuple[MessageSpec, Sequence[float], float, int]]
                   ) -> None:
        """Every frame of a tick in one call into the engine."""
        if not frames:
            return
        idx = self.index
        flat = np.concatenate([np.asarray(v, dtype=float) for _, v, _, _ in frames])
        self.ep.queue_frames_flat([idx[s.name] for s, _, _, _ in frames], flat,
                                  [int(round(d * NS)) for _, _, d, _ in frames],
                                  [int(m) for _, _, _, m in frames])

    def flush(self, now_s: float, silent: Callable[[str], bool]) -> int:
        """Driven: send what is due at ``now_s``; with the engine's own thread nothing: it
        sends every frame at its time (one sender keeps each id's order)."""
        if not self.driven:
            return 0
        return int(self.ep.flush_queue(int(round(now_s * NS))))

    def next_due_s(self) -> float | None:
        if not self.driven:
            return None                        # the engine's thread keeps the send times
        t = self.ep.next_due_s()
        return None if math.isnan(t) else float(t)

    def send_error_frame(self, cls: int, data: bytes) -> bool:
        eng = native.engine()
        try:
            self.ep.send_raw(int(cls), bytes(data), eng.FLAG_ERROR | eng.FLAG_EXTENDED)
        except RuntimeError:
            self.tx_errors += 1
            return False
        return True

    def set_silent(self, names: Sequence[str]) -> None:
        """Messages that must not go out (a silent node, bus-off), also those in flight."""
        self.ep.set_silent([self.index[n] for n in names])

    def restart(self) -> None:
        self.ep.reset_rx()
        self.ep.reset_tx()

    def clear(self) -> None:
        self.ep.reset_tx()

    def codec_stats(self) -> dict[str, Any]:
        st = self.ep.stats()
        accepted, rejected, by_id, lost = native.receive_counters(self.codec, self.names,
                                                                  st["messages"])
        return {"accepted": accepted, "rejected": rejected, "rejected_by_id": by_id,
                "lost_frames": lost, "encoded": self.sent, "clamped": {},
                "total_accepted": sum(accepted.values()),
                "total_rejected": sum(rejected.values())}

    def bus_stats(self) -> dict[str, int]:
        """The transport's counters (the keys of LocalBus.stats)."""
        st = self.ep.stats()
        return {k: int(st[k]) for k in ("tx_frames", "tx_dropped", "rx_frames", "rx_invalid",
                                        "rx_fd_dropped")}

    def stop(self) -> None:
        self.ep.stop()
        stats = self.ep.stats()
        self.ep = _ClosedEndpoint(stats)


class _ClosedEndpoint:
    """A stopped endpoint: its statistics stay readable, the rest does nothing."""

    running = False

    def __init__(self, stats: Mapping[str, Any]) -> None:
        self._stats = stats

    def stats(self) -> Mapping[str, Any]:
        return self._stats

    def take_rx(self) -> list[Any]:
        return []

    def __getattr__(self, name: str) -> Callable[..., int]:
        return lambda *a, **k: 0

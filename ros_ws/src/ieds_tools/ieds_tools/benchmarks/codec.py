"""Benchmark: the bench codec on the DBC's compiled bit layouts against a cantools reference.

``run(quick)`` times, in one process and interleaved, :meth:`BenchCodec.decode` of the feedback
messages and :meth:`BenchCodec.encode_frame` (``clamp=True``) of the command messages of the
virtual bench profile (``bench_virtual.yaml``), each against a reference path that makes the
same frames with cantools doing the bit work, as the codec did before the layouts: the same
checks in the same order, cantools ``Message.decode(scaling=False)`` and each signal's
``conversion.raw_to_scaled`` for decoding, ``Message.encode(scaling=True, strict=True)`` of the
physical values for encoding, the CRC over ``id + payload[:-1]`` with
:func:`~ieds_bench_bridge.can.codec.crc8_sae_j1850`. Before timing, every frame of both paths
is checked to be the same (bytes, counters and physical values).

Each message is timed on 16 frames (alive counters 0..15 in turn, so every decode is accepted)
in ``repeats`` rounds, the two paths alternating; a message's time is its fastest round (the
least disturbed by other load). Results, µs per frame averaged over the messages:

- ``codec_decode_us`` / ``codec_decode_cantools_us``, ``codec_decode_speedup`` (their ratio);
- ``codec_encode_us`` / ``codec_encode_cantools_us``, ``codec_encode_speedup``;
- ``codec_bridge_us_per_ms`` / ``codec_bridge_cantools_us_per_ms``: the bridge's codec time per
  millisecond of the profile's traffic (each message weighted by its rate: feedback decoded,
  commands encoded).

quick=True runs 5 rounds of 200 calls per message, else 15 rounds of 1000.
"""
from __future__ import annotations

import math
import threading
import time
from collections.abc import Callable, Mapping
from types import MappingProxyType
from typing import Any

import numpy as np
from cantools.database.can import Message

from ieds_bench_bridge.can.codec import (
    BenchCodec,
    DecodedFrame,
    EncodedFrame,
    Rejection,
    crc8_sae_j1850,
)
from ieds_bench_bridge.can.dbc import COUNTER_MODULO, COUNTER_SIGNAL, CRC_SIGNAL, MessageSpec
from ieds_bench_bridge.can.profile import load_profile

__all__ = ["run"]

PROFILE = "bench_virtual.yaml"
FRAMES = COUNTER_MODULO  # frames per message, counters 0..15


# ---- the cantools reference path (the codec's run-time path before the layouts) ---------------


def _ref_raw(spec: MessageSpec, sig: Any, value: Any, clamp: bool) -> int:
    """The codec's value -> raw step for numbers (labels, bools and errors left out: the
    benchmark's values are plain in-range numbers)."""
    where = f"{spec.name}.{sig.name}"
    if not isinstance(value, (int, float)):
        raise TypeError(f"{where}: value {value!r} is not a number")
    value = float(value)
    if not math.isfinite(value):
        raise ValueError(f"{where}: value {value} is not finite")
    if sig.wraps:
        span = (sig.raw_max - sig.raw_min + 1) * sig.scale
        value = math.fmod(value - sig.minimum, span)
        value = value + span if value < 0.0 else value
        raw = round(value / sig.scale) + sig.raw_min
        return int(sig.raw_min if raw > sig.raw_max else raw)
    raw = round((value - sig.offset) / sig.scale)
    if not clamp and not sig.raw_min <= raw <= sig.raw_max:
        raise ValueError(f"{where}: value {value:g} outside [{sig.minimum:g}, {sig.maximum:g}]")
    return int(min(max(raw, sig.raw_min), sig.raw_max))


def _ref_encode(state: dict[str, Any], name: str, signals: Mapping[str, Any]) -> EncodedFrame:
    """encode_frame(name, signals, clamp=True) with cantools' strict encode of the values."""
    spec: MessageSpec = state["specs"][name]
    msg: Message = state["msgs"][name]
    given = set(signals)
    known = {s.name for s in spec.signals}
    if given - known or known - given:
        raise KeyError(f"{name}: signals {sorted(given ^ known)}")
    raws = {sig.name: _ref_raw(spec, sig, signals[sig.name], True) for sig in spec.signals}
    with state["lock"]:
        counter = state["tx"].get(name, 0)
        state["tx"][name] = (counter + 1) % COUNTER_MODULO
        state["encoded"][name] = state["encoded"].get(name, 0) + 1
    physical = {n: conv.raw_to_scaled(raws[n], False) for n, conv in state["conv"][name]}
    values: dict[str, Any] = dict(physical)
    values[COUNTER_SIGNAL] = counter
    values[CRC_SIGNAL] = 0
    data = bytearray(msg.encode(values, scaling=True, padding=False, strict=True))
    data[-1] = crc8_sae_j1850(spec.frame_id.to_bytes(2, "little") + bytes(data[:-1]))
    return EncodedFrame(name=name, arbitration_id=spec.frame_id, data=bytes(data),
                        is_fd=spec.is_fd, counter=counter, signals=MappingProxyType(physical),
                        clamped=())


def _ref_decode(state: dict[str, Any], fid: int, data: bytes, is_fd: bool) -> DecodedFrame | None:
    """decode(fid, data) with cantools' decode of the raw values (None: rejected)."""
    payload = bytes(data)
    spec: MessageSpec | None = state["by_id"].get(fid)
    if spec is None or (spec.is_fd and not is_fd) or len(payload) != spec.length_bytes:
        return None
    if payload[-1] != crc8_sae_j1850(fid.to_bytes(2, "little") + bytes(payload[:-1])):
        return None
    if any(b & m for b, m in zip(payload, state["unused"][fid], strict=True)):
        return None
    msg: Message = state["msgs"][spec.name]
    raws: Any = msg.decode(payload, decode_choices=False, scaling=False, allow_truncated=False,
                           allow_excess=False)
    for sig in spec.signals:
        if not sig.raw_min <= raws[sig.name] <= sig.raw_max:
            return None
    counter = int(raws[COUNTER_SIGNAL])
    with state["lock"]:
        last = state["rx"].get(fid)
        lost = 0
        if last is not None:
            delta = (counter - last) % COUNTER_MODULO
            if delta == 0 or delta > 7:
                return None
            lost = delta - 1
        state["rx"][fid] = counter
        state["accepted"][fid] = state["accepted"].get(fid, 0) + 1
    physical = {n: conv.raw_to_scaled(raws[n], False) for n, conv in state["conv"][spec.name]}
    return DecodedFrame(name=spec.name, frame_id=fid, signals=MappingProxyType(physical),
                        counter=counter, lost_frames=lost)


def _ref_state(codec: BenchCodec) -> dict[str, Any]:
    msgs = {m.name: m for m in codec.db.messages}
    return {
        "specs": codec.specs,
        "msgs": msgs,
        "by_id": {s.frame_id: s for s in codec.specs.values()},
        "conv": {name: tuple((s.name, msgs[name].get_signal_by_name(s.name).conversion)
                             for s in spec.signals) for name, spec in codec.specs.items()},
        "unused": {s.frame_id: bytes(0xFF ^ b for b in s.used_mask)
                   for s in codec.specs.values()},
        "lock": threading.Lock(),
        "tx": {}, "rx": {}, "encoded": {}, "accepted": {},
    }


# ---- timing ------------------------------------------------------------------------------------


def _values(spec: MessageSpec, rng: np.random.Generator) -> list[dict[str, float]]:
    """FRAMES sets of physical values inside each signal's range (off the raw steps)."""
    return [{s.name: float(rng.uniform(s.minimum, s.maximum)) for s in spec.signals}
            for _ in range(FRAMES)]


Frames = list[tuple[int, bytes, bool]]
Loop = Callable[[int], None]


def _codec_encode(codec: BenchCodec, name: str, vals: list[dict[str, float]]) -> Loop:
    def loop(n: int) -> None:
        for i in range(n):
            codec.encode_frame(name, vals[i % FRAMES], clamp=True)
    return loop


def _cantools_encode(ref: dict[str, Any], name: str, vals: list[dict[str, float]]) -> Loop:
    def loop(n: int) -> None:
        for i in range(n):
            _ref_encode(ref, name, vals[i % FRAMES])
    return loop


def _codec_decode(codec: BenchCodec, frames: Frames) -> Loop:
    def loop(n: int) -> None:
        for i in range(n):
            fid, data, is_fd = frames[i % FRAMES]
            codec.decode(fid, data, is_fd=is_fd)
    return loop


def _cantools_decode(ref: dict[str, Any], frames: Frames) -> Loop:
    def loop(n: int) -> None:
        for i in range(n):
            fid, data, is_fd = frames[i % FRAMES]
            _ref_decode(ref, fid, data, is_fd)
    return loop


def _best_us(fn: Loop, calls: int, best: float) -> float:
    t0 = time.perf_counter()
    fn(calls)
    return min(best, (time.perf_counter() - t0) / calls * 1e6)


def run(quick: bool = False) -> dict[str, float]:
    """Measure (see the module docstring); returns the ``codec_*`` keys."""
    # whole cycles of the 16 counters: a round starts where the last one ended (delta 1)
    repeats, calls = (5, 13 * FRAMES) if quick else (15, 64 * FRAMES)
    profile = load_profile(PROFILE)
    codec = BenchCodec(profile.dbc_path, max_counter_delta=7)
    ref = _ref_state(codec)
    rng = np.random.default_rng(12)
    names = sorted(profile.cycle_times_s)
    values = {n: _values(codec.message(n), rng) for n in names}
    frames: dict[str, Frames] = {}
    for name in names:
        frames[name] = []
        for vals in values[name]:
            got = codec.encode_frame(name, vals, clamp=True)
            want = _ref_encode(ref, name, vals)
            if got != want:
                raise RuntimeError(f"{name}: the layout codec and cantools differ: {got} {want}")
            frames[name].append((got.arbitration_id, got.data, got.is_fd))
        for fid, data, is_fd in frames[name]:        # counters 0..15: all accepted
            dec = codec.decode(fid, data, is_fd=is_fd)
            if isinstance(dec, Rejection) or dec != _ref_decode(ref, fid, data, is_fd):
                raise RuntimeError(f"{name}: the layout codec and cantools decode differently")

    loops: dict[tuple[str, str], Loop] = {}
    for name in names:
        if codec.message(name).is_command:
            loops[(name, "layout")] = _codec_encode(codec, name, values[name])
            loops[(name, "cantools")] = _cantools_encode(ref, name, values[name])
        else:
            loops[(name, "layout")] = _codec_decode(codec, frames[name])
            loops[(name, "cantools")] = _cantools_decode(ref, frames[name])
    times = dict.fromkeys(loops, math.inf)
    for _ in range(repeats):
        for key, loop in loops.items():   # per message: layout, then cantools
            times[key] = _best_us(loop, calls, times[key])

    def mean(kind: str, path: str) -> float:
        sel = [n for n in names if codec.message(n).is_command == (kind == "encode")]
        return sum(times[(n, path)] for n in sel) / len(sel)

    def per_ms(path: str) -> float:
        return sum(times[(n, path)] * 1e-3 / profile.cycle_times_s[n] for n in names)

    out = {
        "codec_decode_us": mean("decode", "layout"),
        "codec_decode_cantools_us": mean("decode", "cantools"),
        "codec_encode_us": mean("encode", "layout"),
        "codec_encode_cantools_us": mean("encode", "cantools"),
        "codec_bridge_us_per_ms": per_ms("layout"),
        "codec_bridge_cantools_us_per_ms": per_ms("cantools"),
    }
    out["codec_decode_speedup"] = out["codec_decode_cantools_us"] / out["codec_decode_us"]
    out["codec_encode_speedup"] = out["codec_encode_cantools_us"] / out["codec_encode_us"]
    return out

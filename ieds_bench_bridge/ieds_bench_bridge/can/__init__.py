"""CAN layer of the bench bridge (no ROS): DBC, codec, bus load, bench profile, bridge core, bus.

Only :mod:`ieds_bench_bridge.can.bus` imports python-can; everything else is pure logic that the
ROS bridge node and the bench emulator wrap.
"""
from __future__ import annotations

from ieds_bench_bridge.can.codec import (
    BenchCodec,
    ClampEvent,
    CodecStats,
    DecodedFrame,
    EncodedFrame,
    Rejection,
    RejectReason,
    crc8_sae_j1850,
    frame_crc,
)
from ieds_bench_bridge.can.dbc import DEFAULT_DBC_PATH, MessageSpec, SignalSpec, load_dbc

__all__ = [
    "DEFAULT_DBC_PATH",
    "BenchCodec",
    "ClampEvent",
    "CodecStats",
    "DecodedFrame",
    "EncodedFrame",
    "MessageSpec",
    "RejectReason",
    "Rejection",
    "SignalSpec",
    "crc8_sae_j1850",
    "frame_crc",
    "load_dbc",
]

"""CAN layer of the bench bridge (no ROS): DBC, codec, bus load, bench profile, bridge core, bus.

Everything importable from here is pure logic (no bus object, no threads) that the ROS bridge
node and the bench emulator wrap. The python-can glue (open_bus, FrameListener, PeriodicSender,
CanLog, HostLoop, BenchBus) lives in :mod:`ieds_bench_bridge.can.bus` and is imported explicitly.
See docs/can.md.
"""
from __future__ import annotations

from ieds_bench_bridge.can.bridge_core import (
    HARMONIC_NAMES,
    JOINT_NAMES,
    ArmResult,
    BridgeCore,
    BridgeState,
    BusErrorKind,
    CommandResult,
    CoreConfig,
    JointStateSample,
    Level,
    StalenessEvent,
)
from ieds_bench_bridge.can.busload import (
    BusLoadReport,
    MessageLoad,
    check_bus_load,
    classic_frame_bits,
    compute_bus_load,
    fd_frame_bits,
)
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
from ieds_bench_bridge.can.dbc import (
    DEFAULT_DBC_PATH,
    MessageSpec,
    SignalSpec,
    load_dbc,
    message_specs,
)
from ieds_bench_bridge.can.profile import (
    CONFIG_DIR,
    ArmingRules,
    BenchProfile,
    ProfileWarning,
    load_profile,
    profile_from_mapping,
)

__all__ = [
    "CONFIG_DIR",
    "DEFAULT_DBC_PATH",
    "HARMONIC_NAMES",
    "JOINT_NAMES",
    "ArmResult",
    "ArmingRules",
    "BenchCodec",
    "BenchProfile",
    "BridgeCore",
    "BridgeState",
    "BusErrorKind",
    "BusLoadReport",
    "ClampEvent",
    "CodecStats",
    "CommandResult",
    "CoreConfig",
    "DecodedFrame",
    "EncodedFrame",
    "JointStateSample",
    "Level",
    "MessageLoad",
    "MessageSpec",
    "ProfileWarning",
    "RejectReason",
    "Rejection",
    "SignalSpec",
    "StalenessEvent",
    "check_bus_load",
    "classic_frame_bits",
    "compute_bus_load",
    "crc8_sae_j1850",
    "fd_frame_bits",
    "frame_crc",
    "load_dbc",
    "load_profile",
    "message_specs",
    "profile_from_mapping",
]

"""Exceptions of the bench bridge (DBC/CAN codec, bus, profile, emulator, bridge node).

Every error raised on purpose by this package derives from :class:`IedsBridgeError`;
messages name what failed, where, and the offending value.
"""
from __future__ import annotations


class IedsBridgeError(Exception):
    """Base class of every deliberate error in ``ieds_bench_bridge``."""


class DbcError(IedsBridgeError):
    """The bench DBC cannot be loaded or breaks a bench rule (counter, CRC, ranges)."""


class CanCodecError(IedsBridgeError):
    """A value cannot be encoded: unknown message or signal, NaN/inf, out of range."""


class FrameRejected(IedsBridgeError):
    """A received frame was rejected (only raised by the explicitly strict decode helper)."""


class BusLoadError(IedsBridgeError):
    """The configured cycle times do not fit the bus (load over the limit)."""


class ProfileError(IedsBridgeError):
    """A bench profile (YAML) is invalid; the message names the file, the key and the value."""


# --- bench emulator and bridge node ---------------------------------------------------------


class EmulatorError(IedsBridgeError):
    """The bench emulator cannot run as configured (names the setting and the value)."""


class BridgeConfigError(IedsBridgeError):
    """The bridge node's parameters are invalid (names the parameter and the value)."""


class MappingError(ProfileError):
    """A bench mapping is invalid: names the role, the message and the signal, and why."""

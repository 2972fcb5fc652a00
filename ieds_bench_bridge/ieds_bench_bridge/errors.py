"""Exceptions of the bench bridge (DBC/CAN codec, bus, emulator, bags, launcher).

Every error raised on purpose by this package derives from :class:`IedsBridgeError`;
messages name what failed, where, and the offending value.
"""
from __future__ import annotations


class IedsBridgeError(Exception):
    """Base class of every deliberate error in ``ieds_bench_bridge``."""


# --- bags (ieds_bench_bridge.bags) ----------------------------------------------------------


class BagError(IedsBridgeError):
    """A bag cannot be written, opened or read (names the bag and what failed)."""


class BagTruncatedError(BagError):
    """A bag was cut off mid-write (no MCAP footer, no metadata.yaml, or a truncated tail).

    ``health`` holds the :class:`ieds_bench_bridge.bags.recover.BagHealth` of the inspection, so a
    caller can tell the user how much was readable and how much was lost.
    """

    def __init__(self, message: str, health: object = None) -> None:
        super().__init__(message)
        self.health = health


class MissingTopicError(BagError):
    """A bag lacks topics that the caller needs (names the bag, the missing and present topics)."""

    def __init__(self, bag: str, missing: list[str], present: list[str]) -> None:
        self.bag = bag
        self.missing = list(missing)
        self.present = list(present)
        super().__init__(
            f"bag {bag} lacks {', '.join(self.missing)} (has: {', '.join(self.present) or 'none'})"
        )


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


# --- replay (ieds_bench_bridge.replay, ieds replay) -------------------------------------------


class ReplayError(IedsBridgeError):
    """A bag cannot be replayed or re-run: invalid option, unknown controller mode, repeated
    stamps, nothing to compare (the message names the bag and what to do)."""


# --- bench emulator and bridge node ---------------------------------------------------------


class EmulatorError(IedsBridgeError):
    """The bench emulator cannot run as configured (names the setting and the value)."""


class BridgeConfigError(IedsBridgeError):
    """The bridge node's parameters are invalid (names the parameter and the value)."""


class LockstepTimeout(IedsBridgeError):
    """Lockstep: the controller (or the recorder) did not answer within the timeout."""


# --- calibration (ieds_bench_bridge.calibrate, ieds calibrate) -----------------------------


class CalibrationError(IedsBridgeError):
    """A bench calibration cannot run or write its result: a bag without a load command or at
    another loop rate, an output path that is not a parameter file (names the bag or path)."""

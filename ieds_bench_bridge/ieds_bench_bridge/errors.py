"""Exceptions of the bench bridge (DBC/CAN codec, bus, emulator, bags, launcher).

Every error raised on purpose by this package derives from :class:`IedsBridgeError`; messages name what
failed, where, and the offending value.
"""
from __future__ import annotations


class IedsBridgeError(Exception):
    """Base class of every deliberate error in ``ieds_bench_bridge``."""

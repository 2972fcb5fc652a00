"""Exceptions of the controller core (synthesis, PD-HCI, metrics, scenarios).

Every error raised on purpose by this package derives from :class:`IedsControllerError`; messages name what
failed, where, and the offending value.
"""
from __future__ import annotations


class IedsControllerError(Exception):
    """Base class of every deliberate error in ``ieds_controller``."""


class MetricsError(IedsControllerError):
    """A metric cannot be computed from the given signal (too short, empty window, zero mean...)."""

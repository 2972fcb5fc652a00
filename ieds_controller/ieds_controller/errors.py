"""Exceptions of the controller core (synthesis, PD-HCI, metrics, scenarios).

Every error raised on purpose by this package derives from :class:`IedsControllerError`;
messages name what failed, where, and the offending value.
"""
from __future__ import annotations


class IedsControllerError(Exception):
    """Base class of every deliberate error in ``ieds_controller``."""


class MetricsError(IedsControllerError):
    """A metric cannot be computed from the signal (too short, empty window, zero mean...)."""


class SynthesisError(IedsControllerError, ValueError):
    """A gain synthesis got invalid plant data or a target it cannot reach."""


class ControllerConfigError(IedsControllerError, ValueError):
    """A controller configuration value (YAML or constructor argument) is invalid."""


class ScenarioError(IedsControllerError, ValueError):
    """A scenario file is missing, malformed or holds an invalid value."""

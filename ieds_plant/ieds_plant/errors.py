"""Exceptions of the plant core (parameters, model, analysis).

Every error raised on purpose by this package derives from :class:`IedsPlantError`;
messages name what failed, where, and the offending value.
"""
from __future__ import annotations


class IedsPlantError(Exception):
    """Base class of every deliberate error in ``ieds_plant``."""


class ParameterError(IedsPlantError, ValueError):
    """A parameter is missing, of the wrong type or outside its valid range."""


class ParameterWarning(UserWarning):
    """A parameter set is usable but inconsistent (e.g. radius ratio vs tooth ratio)."""


class SimulationError(IedsPlantError, RuntimeError):
    """The plant was driven with invalid inputs or its state became non-finite."""


class IdentificationError(IedsPlantError, ValueError):
    """A system-identification problem is ill-posed: unknown or unfittable parameter, inputs
    and measurements that do not match, too few samples (the message names which)."""

"""Errors of the sweep engine: one root, children that are also builtin errors."""
from __future__ import annotations


class IedsUqError(Exception):
    """Root of the sweep engine's errors."""


class SpecError(IedsUqError, ValueError):
    """A sweep spec refused: the message names the key and the value."""


class StoreError(IedsUqError, OSError):
    """A results directory that cannot be written, read or resumed."""


class SweepError(IedsUqError, RuntimeError):
    """The sweep itself failed (no cluster, every task lost)."""

"""Exceptions of the base package: the only place they are defined.

Every error raised on purpose here derives from :class:`IedsCommonError`; children also
subclass the builtin a caller may catch instead (python-can style).
"""
from __future__ import annotations


class IedsCommonError(Exception):
    """Base class of every deliberate error in ``ieds_common``."""


class ContractError(IedsCommonError, ValueError):
    """A topic, type or QoS setting outside the interface contract (names what was refused)."""


class NodeConfigError(IedsCommonError, ValueError):
    """A node's parameters are invalid (exit code 2 of every node)."""


class LockstepTimeout(IedsCommonError, TimeoutError):
    """Lockstep: the controller (or the recorder) did not answer within the timeout (exit 3)."""


class StartupTimeout(IedsCommonError, TimeoutError):
    """A peer never appeared at start-up (exit code 4)."""


class DomainIdError(IedsCommonError, RuntimeError):
    """No ROS domain id could be claimed (every id of the range is held on this machine)."""

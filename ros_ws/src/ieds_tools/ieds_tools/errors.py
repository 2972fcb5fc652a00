"""Exceptions of the tools (bags, replay, launcher): the only place they are defined.

Every error raised on purpose by this package derives from :class:`IedsToolsError`;
messages name what failed, where, and the offending value.
"""
from __future__ import annotations


class IedsToolsError(Exception):
    """Base class of every deliberate error in ``ieds_tools``."""


# --- bags (ieds_tools.bags) -----------------------------------------------------------------


class BagError(IedsToolsError):
    """A bag cannot be written, opened or read (names the bag and what failed)."""


class BagTruncatedError(BagError):
    """A bag was cut off mid-write (no MCAP footer, no metadata.yaml, or a truncated tail).

    ``health`` holds the :class:`ieds_tools.bags.recover.BagHealth` of the inspection, so a
    caller can tell the user how much was readable and how much was lost.
    """

    def __init__(self, message: str, health: object = None) -> None:
        super().__init__(message)
        self.health = health

    def for_command_line(self, recover_option: bool) -> str:
        """The message for a user of the ``ieds`` commands: what was lost, then the options
        that read or repair the bag (``recover_option``: the command has ``--recover``) where
        the library's message names its Python API."""
        describe = getattr(self.health, "describe", None)
        if describe is None:
            return str(self)
        bag = getattr(self.health, "path", "BAG")
        how = "Use --recover to read what is readable, or write" if recover_option else "Write"
        return f"{describe()} {how} a repaired copy with `ieds bag-info {bag} --repair OUT`."


class NotABagError(BagError):
    """A file that is no bag at all (random bytes, another format): not a bag cut short, so
    there is nothing to recover or repair (names the file and what it starts with)."""


class MissingTopicError(BagError):
    """A bag lacks topics that the caller needs (names the bag, the missing and present topics)."""

    def __init__(self, bag: str, missing: list[str], present: list[str]) -> None:
        self.bag = bag
        self.missing = list(missing)
        self.present = list(present)
        super().__init__(
            f"bag {bag} lacks {', '.join(self.missing)} (has: {', '.join(self.present) or 'none'})"
        )


# --- replay (ieds_tools.replay, ieds replay) --------------------------------------------------


class ReplayError(IedsToolsError):
    """A bag cannot be replayed or re-run: invalid option, unknown controller mode, repeated
    stamps, nothing to compare (the message names the bag and what to do)."""


# --- launcher (ieds_tools.launch, ieds launch) ------------------------------------------------


class LaunchError(IedsToolsError):
    """A profile, option or node start problem (the message says which)."""


# --- calibration (ieds_tools.calibrate, ieds calibrate) ---------------------------------------


class CalibrationError(IedsToolsError):
    """A bench calibration cannot run or write its result: a bag without a load command or at
    another loop rate, an output path that is not a parameter file (names the bag or path)."""


# --- lifecycle (ieds_tools.lifecycle_client_node) ---------------------------------------------


class LifecycleError(IedsToolsError):
    """A managed node's lifecycle service is missing, timed out, or refused a transition
    (names the node, the transition and the state it is in)."""


# --- campaigns (ieds_tools.campaign, ieds campaign) -----------------------------------------


class CampaignError(IedsToolsError):
    """A campaign file is invalid (names the file, the case and the key or value), or a
    campaign cannot run or write its results."""


# --- live view (ieds_tools.live, --live) ------------------------------------------------------


class LiveError(IedsToolsError):
    """The live view's Foxglove server cannot start or its process died (names the port and
    the reason)."""

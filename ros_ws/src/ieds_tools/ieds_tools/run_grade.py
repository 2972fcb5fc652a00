"""Grading of a finished run against its timing and integrity limits (ROS-free).

A real-time run that missed its deadlines, fell back to zero torque, answered with stale
commands or skipped emulator ticks is not a valid recording, however cleanly it ended; a lockstep
run that lost or left sets incomplete is not either. :func:`grade_run` reads the nodes'
end-of-run summaries (the ``IEDS_SUMMARY`` lines) and returns a :class:`RunVerdict`; the
launcher turns an invalid verdict into its own exit code and writes it into the bag's metadata
(``ieds.run.valid``, ``ieds.run.reasons``), where ``ieds compare`` reads it.
"""
from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Any

#: Exit code of a run that completed but broke its limits.
EXIT_INVALID_RUN = 5


#: Each limit: its default, then (summary key, run mode: realtime | any, label) of every
#: quantity it bounds. Real-time quantities are not checked in lockstep (no wall clock).
LIMITS: dict[str, tuple[float, tuple[tuple[str, str, str], ...]]] = {
    "deadline_miss_pct": (1.0, (("deadline_miss_pct", "realtime", "deadline misses [%]"),)),
    "command_timeouts": (0.0, (("command_timeouts", "realtime",
                                "command timeouts (zero-torque fallbacks)"),)),
    "command_age_ms_p99": (1.5, (("command_age_ms_p99", "realtime", "command age p99 [ms]"),)),
    "skipped_ticks": (0.0, (("emulator.skipped_ticks", "realtime", "skipped emulator ticks"),)),
    "incomplete_sets": (0.0, (("incomplete_sets", "any", "incomplete state sets"),)),
    "lost_messages": (0.0, (("lost_in_transport", "any", "messages lost in transport"),
                            ("write_dropped", "any", "messages dropped by the recorder"))),
    "frames_lost": (0.0, (("frames_lost", "any", "CAN frames lost"),)),
}


@dataclass(frozen=True)
class RunLimits:
    """Limits a run must keep to be valid (a profile's ``limits:`` section overrides them).

    ``values`` maps each name of :data:`LIMITS` to its bound: deadline misses [% of periods],
    zero-torque fallbacks of the plant's supervisor, command age p99 [ms], skipped emulator
    ticks (real time); incomplete state sets, messages lost or dropped, CAN frames lost (always).
    """

    values: Mapping[str, float] = field(
        default_factory=lambda: {k: d for k, (d, _) in LIMITS.items()})

    def __getattr__(self, name: str) -> float:
        try:
            return float(self.values[name])
        except KeyError:
            raise AttributeError(name) from None

    @classmethod
    def from_mapping(cls, data: Mapping[str, Any] | None, source: str) -> RunLimits:
        """Limits from a profile's ``limits:`` mapping; unknown keys and bad values refused.

        Raises:
            ValueError: naming the source, the key and the value.
        """
        out = {k: d for k, (d, _) in LIMITS.items()}
        for key, val in (data or {}).items():
            if key not in LIMITS:
                raise ValueError(f"{source}: unknown run limit {key!r} "
                                 f"(known: {', '.join(sorted(LIMITS))})")
            if isinstance(val, bool) or not isinstance(val, (int, float)) or not (
                    math.isfinite(val) and val >= 0):
                raise ValueError(f"{source}: run limit {key} must be a number >= 0, "
                                 f"got {val!r}")
            out[key] = float(val)
        return cls(out)


@dataclass(frozen=True)
class RunVerdict:
    """Whether a run kept its limits.

    Attributes:
        valid: every checked quantity within its limit.
        reasons: one line per violated limit: what, measured, limit, which node.
        checked: {quantity: measured value} of everything that was checked.
    """

    valid: bool
    reasons: tuple[str, ...] = ()
    checked: dict[str, float] = field(default_factory=dict)

    def metadata(self) -> dict[str, str]:
        """The bag metadata entries (``custom_data``) of the verdict."""
        return {"ieds.run.valid": "true" if self.valid else "false",
                "ieds.run.reasons": "; ".join(self.reasons)}


def grade_run(summaries: Mapping[str, Mapping[str, Any]], mode: str,
              limits: RunLimits | None = None) -> RunVerdict:
    """Grade a run from its nodes' summaries.

    Args:
        summaries: {node name: its ``IEDS_SUMMARY`` object}; nodes without a summary are
            skipped (the launcher reports a node that died on its own).
        mode: ``"realtime"`` or ``"lockstep"`` (the real-time checks apply only to the first).
        limits: the limits (default :class:`RunLimits`).
    """
    lim = limits or RunLimits()
    reasons: list[str] = []
    checked: dict[str, float] = {}
    for node, summary in summaries.items():
        if not summary:
            continue
        for limit, (_, quantities) in LIMITS.items():
            bound = float(lim.values[limit])
            for key, when, label in quantities:
                val = summary.get(key)
                if (when != "any" and when != mode) or isinstance(val, bool) or not isinstance(
                        val, (int, float)) or math.isnan(val):
                    continue
                checked[f"{node}.{key}"] = float(val)
                if val > bound:
                    reasons.append(f"{node}: {label} = {val:.6g} > limit {limit} = {bound:g}")
    return RunVerdict(not reasons, tuple(reasons), checked)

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
    # periods that ran on a command older than one period (the newest one held, as the
    # inverter behind CAN applies it until its watchdog age)
    "late_command_pct": (0.5, (("late_command_pct", "realtime", "late commands [%]"),
                               ("emulator.late_command_pct", "realtime",
                                "late commands at the emulated inverter [%]"))),
    "watchdog_trips": (0.0, (("watchdog_trips", "realtime", "bridge watchdog trips"),)),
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

    ``values`` maps each name of :data:`LIMITS` to its bound: deadline misses and late
    commands [% of periods], zero-torque fallbacks of the plant's supervisor (after the
    watchdog age), command age p99 [ms], skipped emulator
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


#: Summary keys holding the longest stall a node saw in a real-time run [ms].
STALL_KEYS = ("command_age_ms_max", "emulator.tick_late_ms_max", "main_loop_gap_ms_max")


def timing_hints(summaries: Mapping[str, Mapping[str, Any]], mode: str,
                 rt_budget: tuple[int, int] | None) -> list[str]:
    """What an invalid real-time run's longest stalls point to, for the user at the bench.

    Args:
        summaries: {node name: its ``IEDS_SUMMARY`` object}.
        mode: the run's mode (nothing to say in lockstep).
        rt_budget: the kernel's real-time budget ``(sched_rt_runtime_us,
            sched_rt_period_us)`` (:func:`ieds_common.environment.rt_budget_us`), None if
            unknown.

    Returns:
        One line per finding (empty: nothing recognised).
    """
    if mode != "realtime":
        return []
    stalls = {f"{node}.{key}": float(s[key]) for node, s in summaries.items() if s
              for key in STALL_KEYS
              if isinstance(s.get(key), (int, float)) and not isinstance(s.get(key), bool)
              and math.isfinite(float(s[key]))}
    if not stalls:
        return []
    worst_key = max(stalls, key=lambda k: stalls[k])
    worst = stalls[worst_key]
    out = []
    if rt_budget is not None and 0 <= rt_budget[0] < rt_budget[1]:
        gap_ms = (rt_budget[1] - rt_budget[0]) / 1e3
        near = {k: v for k, v in stalls.items() if 0.6 * gap_ms <= v <= 1.6 * gap_ms}
        if near:
            key = max(near, key=lambda k: near[k])
            out.append(
                f"a stall of {near[key]:.1f} ms ({key}) matches the kernel's "
                f"real-time throttling: SCHED_FIFO threads together get {rt_budget[0]} us of "
                f"every {rt_budget[1]} us per CPU and all stop for the remaining "
                f"{gap_ms:.0f} ms when they reach it. Remedies: fewer real-time threads per "
                f"core (a bench PC with more cores, the emulator on hardware), or on a "
                f"dedicated machine 'sysctl kernel.sched_rt_runtime_us=-1' (a runaway "
                f"real-time thread can then freeze the machine)")
    if not out and 1.0 <= worst < 20.0:
        out.append(
            f"the longest stall ({worst_key} = {worst:.1f} ms) is of the size of this "
            f"machine's timer wake-up jitter; check it with a cyclictest-like probe "
            f"(a PREEMPT_RT kernel, isolated CPUs or a bench PC without virtualisation "
            f"keep it below 0.1 ms)")
    return out

"""What the plant node counts and reports about its run, ROS-free: counters, wall-time
statistics, the summary (``IEDS_SUMMARY``, ``/diagnostics`` key-values) and the levels of its
two diagnostic components (docs/ros.md, Diagnostics).
"""
from __future__ import annotations

import time
from typing import Any

from ieds_common import diagnostics as dg
from ieds_common.stats import RingStats
from ieds_plant.supervisor import TorqueSupervisor

MS = 1e-6


class RunStats:
    """Counters and histograms of one run (reset at configure).

    Attributes:
        steps: loop periods run.
        deadline_misses: real time: periods with an overrun or a late command.
        overruns: real time: ticks that started more than half a period late.
        late_commands: real time: periods that ran on a command older than one period (the
            answer to an earlier state than the latest: the newest command held was applied).
        skipped_periods: real time: periods dropped to resynchronise after a long stall.
        saturated_periods: periods in which the current loop hit the voltage limit.
        command_age, round_trip, work, tick_late: steady-clock statistics [ns]: state
            published -> its command applied, state published -> answer received, tick ->
            state published, tick lateness.
        pauses: lifecycle pauses.
        events: supervisor events of the run (dicts, as published).
    """

    def __init__(self) -> None:
        self.steps = 0
        self.deadline_misses = 0
        self.overruns = 0
        self.late_commands = 0
        self.skipped_periods = 0
        self.saturated_periods = 0
        self.pauses = 0
        self.command_age = RingStats()
        self.round_trip = RingStats()
        self.work = RingStats()
        self.tick_late = RingStats()
        self.events: list[dict[str, Any]] = []
        self.loop_t0: float | None = None
        self.loop_t1: float | None = None
        self._diag_misses = 0

    def summary(self, mode: str, period_s: float, sup: TorqueSupervisor,
                extra: dict[str, Any], full: bool = True) -> dict[str, Any]:
        """The run's key-values (``full``: with the percentiles; events use ``full=False``,
        no sorting). ``extra``: the node's own counters (commands received, bad messages,
        load, recorder waits, lifecycle state...)."""
        n = max(self.steps, 1)
        t0, t1 = self.loop_t0, self.loop_t1 or time.monotonic()
        wall = (t1 - t0) if t0 is not None else 0.0
        st: dict[str, Any] = {
            "steps_per_s": self.steps / wall if wall > 0 else 0.0, "loop_wall_s": wall,
            "mode": mode, "state": sup.state, "steps": self.steps,
            "sim_time_s": self.steps * period_s, "loop_rate_hz": 1.0 / period_s,
            "deadline_misses": self.deadline_misses,
            "deadline_miss_pct": 100.0 * self.deadline_misses / n,
            "overruns": self.overruns, "late_commands": self.late_commands,
            "late_command_pct": 100.0 * self.late_commands / n,
            "skipped_periods": self.skipped_periods,
            "command_timeouts": sup.faults,
            "command_timeout_ms": sup.timeout_ns * MS,
            "applied_torque_nm": sup.applied,
            "voltage_saturated_periods": self.saturated_periods,
            "pauses": self.pauses,
            **extra,
        }
        if full:
            a50, a99 = self.command_age.percentiles((50, 99))
            r50, r99 = self.round_trip.percentiles((50, 99))
            w50, w99 = self.work.percentiles((50, 99))
            t50, t99 = self.tick_late.percentiles((50, 99))
            st.update({
                "command_age_ms_p50": a50 * MS, "command_age_ms_p99": a99 * MS,
                "command_age_ms_max": self.command_age.max * MS,
                "round_trip_ms_p50": r50 * MS, "round_trip_ms_p99": r99 * MS,
                "work_ms_p50": w50 * MS, "work_ms_p99": w99 * MS,
                "work_ms_max": self.work.max * MS,
                "tick_late_ms_p50": t50 * MS, "tick_late_ms_p99": t99 * MS,
            })
        return st

    def update_components(self, board: dg.DiagnosticsBoard, st: dict[str, Any],
                          sup: TorqueSupervisor) -> None:
        """The two components: ``dds_loop`` (WARN on deadline misses since the last report,
        real time) and ``watchdog`` (the command supervisor: ERROR while commands are
        missing)."""
        new = self.deadline_misses - self._diag_misses
        self._diag_misses = self.deadline_misses
        keys = ("mode", "steps_per_s", "deadline_misses", "deadline_miss_pct",
                "late_commands", "late_command_pct", "command_age_ms_p99", "tick_late_ms_p99",
                "work_ms_p99", "skipped_periods", "lifecycle", "pauses")
        vals = {k: st[k] for k in keys if k in st}
        if new > 0:
            board.update("dds_loop", dg.WARN, f"{new} deadline misses since the last report "
                         f"({st['deadline_miss_pct']:.2f} % of the run)", **vals)
        else:
            board.update("dds_loop", dg.OK, "on time" if st["mode"] == "realtime"
                         else "lockstep", **vals)
        vals = {"state": sup.state, "command_timeouts": sup.faults,
                "applied_torque_nm": sup.applied, "fallback": sup.fallback}
        if sup.state == "fault":
            board.update("watchdog", dg.ERROR, f"commands timed out: fallback {sup.fallback}",
                         **vals)
        elif sup.state == "resuming":
            board.update("watchdog", dg.WARN, "commands back: ramping to the command", **vals)
        else:
            board.update("watchdog", dg.OK, "commands fresh", **vals)


def node_level(sup: TorqueSupervisor) -> tuple[int, str]:
    """The node's summary status from the supervisor: (level, message)."""
    if sup.state == "fault":
        return dg.ERROR, f"commands timed out: fallback {sup.fallback}"
    if sup.state == "resuming":
        return dg.WARN, "commands back: ramping"
    return dg.OK, "running"

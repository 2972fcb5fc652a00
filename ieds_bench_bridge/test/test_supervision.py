"""The supervisor's staleness lines: messages not yet heard from are waited for quietly (one
INFO line), named in a WARN if still missing after the grace; a message that was received
and went stale is a WARN at once; every transition stays in ``events`` and reaches
``/diagnostics``."""
from __future__ import annotations

from ieds_bench_bridge.can.bridge_core import BridgeState, StalenessEvent
from ieds_bench_bridge.supervision import FIRST_FRAMES_WARN_S, TRANSITION_COUNTERS, Supervisor


class _Core:
    """What the supervisor reads of the core; staleness events handed in by the test."""

    def __init__(self) -> None:
        self.state = BridgeState.DISARMED
        self.counters = {k: 0 for k in TRANSITION_COUNTERS}
        self.pending: list[StalenessEvent] = []

    def staleness_events(self, now_s: float) -> list[StalenessEvent]:
        out, self.pending = self.pending, []
        return out


class _Log:
    def __init__(self) -> None:
        self.lines: list[tuple[str, str]] = []

    def info(self, m: str) -> None:
        self.lines.append(("INFO", m))

    def warning(self, m: str) -> None:
        self.lines.append(("WARN", m))

    def error(self, m: str) -> None:
        self.lines.append(("ERROR", m))


def _ev(name: str, fid: int, stale: bool, age: float | None, now: float) -> StalenessEvent:
    return StalenessEvent(name, fid, stale, age, 0.1, now)


def test_first_frames_are_waited_for_quietly_and_a_missing_one_is_named() -> None:
    core, log, diag = _Core(), _Log(), []
    sup = Supervisor(core, log, lambda t, d: diag.append(t), 0.1)  # type: ignore[arg-type]
    core.pending = [_ev("MC_Feedback1", 0x120, True, None, 0.05),
                    _ev("DYN_Feedback", 0x130, True, None, 0.05)]
    sup.supervise(0.05)
    assert log.lines == [("INFO", "waiting for the bench's first frames of DYN_Feedback "
                                  "(0x130), MC_Feedback1 (0x120)")]
    core.pending = [_ev("MC_Feedback1", 0x120, False, 0.001, 0.08)]   # its first frame
    sup.supervise(0.08)
    sup.supervise(0.05 + FIRST_FRAMES_WARN_S - 0.01)
    assert len(log.lines) == 1                        # nothing more within the grace
    sup.supervise(0.05 + FIRST_FRAMES_WARN_S + 0.01)
    assert log.lines[1][0] == "WARN"
    assert log.lines[1][1].startswith("DYN_Feedback (0x130) stale: never received > 0.100 s")
    assert "MC_Feedback1" not in log.lines[1][1]
    sup.supervise(5.0)
    assert len(log.lines) == 2                        # said once
    # received, then stale: a WARN at once, as before
    core.pending = [_ev("MC_Feedback1", 0x120, True, 0.3, 6.0)]
    sup.supervise(6.0)
    assert log.lines[2] == ("WARN", "MC_Feedback1 (0x120) stale: age 0.300 s > 0.100 s")
    # every transition kept for the record, and /diagnostics told
    assert sum("MC_Feedback1" in e for e in sup.events) == 3
    assert diag and diag[0] == 0.05


def test_fresh_without_a_stale_line_before_says_nothing() -> None:
    """A message whose first frame came within the core's start-up grace is reported fresh
    without ever having been reported stale: no line (it was never said to be missing)."""
    core, log = _Core(), _Log()
    sup = Supervisor(core, log, lambda t, d: None, 0.1)  # type: ignore[arg-type]
    core.pending = [_ev("MC_Status", 0x12F, False, 0.002, 0.03)]
    sup.supervise(0.03)
    assert log.lines == [] and sup.events[-1] == "MC_Status (0x12F) fresh again"
    core.pending = [_ev("MC_Status", 0x12F, True, 0.25, 1.0)]
    sup.supervise(1.0)
    core.pending = [_ev("MC_Status", 0x12F, False, 0.001, 4.0)]
    sup.supervise(4.0)
    assert [lv for lv, _ in log.lines] == ["WARN", "INFO"]   # stale, then fresh again
    assert log.lines[1][1] == "MC_Status (0x12F) fresh again"

"""Supervision of the bridge's safety core: state changes logged and reported once, staleness
lines rate-limited, auto-arming, safety trips. No ROS (the node hands in its logger).
"""
from __future__ import annotations

import collections
import math
from collections.abc import Callable, Mapping
from typing import Any, Protocol

from ieds_bench_bridge.can.bridge_core import BridgeCore, BridgeState, StalenessEvent
from ieds_common import diagnostics as dg

#: While a message flaps between stale and fresh, at most one log line per message this often [s].
STALENESS_LOG_INTERVAL_S = 2.0
#: A message never received yet is waited for quietly (one INFO line for all of them) this
#: long after the first such report, then a WARN names those still missing [s]. At every start
#: the bench's first frames come a few tens of ms after the bridge's staleness limits.
FIRST_FRAMES_WARN_S = 2.0
#: Core counters whose change is a safety transition (logged and reported at once).
TRANSITION_COUNTERS = ("arms", "watchdog_trips", "feedback_lost", "mc_fault_disarms", "estops",
                       "bus_off", "bus_recovered")
TRIP_COUNTERS = ("watchdog_trips", "feedback_lost", "mc_fault_disarms", "estops", "bus_off")


class Logger(Protocol):
    def info(self, message: str) -> Any: ...

    def warning(self, message: str) -> Any: ...

    def error(self, message: str) -> Any: ...


class Supervisor:
    """Watches the core between frames (the node calls :meth:`supervise` every supervision
    period and after every service call).

    Args:
        core: the safety core.
        log: the node's logger.
        diagnose: publishes ``/diagnostics`` now, ``diagnose(now_s, core_diagnostics)``.
        watchdog_age_s: the profile's watchdog age (auto-arm needs a command younger than
            half of it).
    """

    def __init__(self, core: BridgeCore, log: Logger,
                 diagnose: Callable[[float, Mapping[str, Any] | None], None],
                 watchdog_age_s: float) -> None:
        self.core = core
        self.log = log
        self.diagnose = diagnose
        self.watchdog_age_s = watchdog_age_s
        self.events: collections.deque[str] = collections.deque(maxlen=1000)  # newest last
        self.armed_once = False
        self.first_arm_s: float | None = None
        self.trip_reason: str | None = None
        self._last_state = core.state
        self._last_counts = self._counts()
        self._last_arm_try = 0.0
        self._last_arm_log = 0.0
        self._stale_log: dict[str, tuple[float, int]] = {}   # message -> (last line, skipped)
        self._stale_diag_s = -math.inf
        self._awaiting: dict[str, StalenessEvent] = {}   # never received, waited for quietly
        self._awaiting_since: float | None = None
        self._awaiting_said: set[str] = set()             # said at INFO already

    def _counts(self) -> tuple[int, ...]:
        return tuple(self.core.counters[k] for k in TRANSITION_COUNTERS)

    def on_armed(self, now_s: float) -> None:
        """The core was armed (by an operator or auto-arm)."""
        self.armed_once = True
        if self.first_arm_s is None:
            self.first_arm_s = now_s

    def supervise(self, now_s: float, auto_arm: str = "off", active: bool = True,
                  fresh_now: Callable[[], float] | None = None,
                  recorder_ready: bool = True) -> None:
        """Staleness and state changes since the last call; auto-arm where asked."""
        core = self.core
        for ev in core.staleness_events(now_s):
            self._staleness(ev)
        self._first_frames(now_s)
        state = core.state
        counts = self._counts()
        if state is not self._last_state or counts != self._last_counts:
            diag = core.diagnostics(now_s)
            changed = [k for k, a, b in zip(TRANSITION_COUNTERS, counts, self._last_counts)
                       if a != b]
            text = (f"{self._last_state.name} -> {state.name}"
                    + (f" ({', '.join(changed)})" if changed else "") + f": {diag['message']}")
            self.events.append(text)
            (self.log.error if diag["level_code"] >= dg.ERROR else self.log.info)(text)
            tripped = self.armed_once and state is not BridgeState.ARMED and any(
                k in TRIP_COUNTERS for k in changed)
            if tripped and self.trip_reason is None:
                self.trip_reason = diag["message"]
            self._last_state = state
            self._last_counts = counts
            self.diagnose(now_s, diag)
        if auto_arm != "off" and state is BridgeState.DISARMED and active:
            self._maybe_auto_arm(now_s, auto_arm, fresh_now, recorder_ready)

    def _staleness(self, ev: StalenessEvent) -> None:
        """A message went stale or fresh again: one log line per message and state change, at
        most one per :data:`STALENESS_LOG_INTERVAL_S` while it flaps (the next line says how
        many changes it left out), and ``/diagnostics`` at most every 0.1 s (a message that
        flaps under load once logged and published on every change, and the logging took a
        third of the bridge's CPU)."""
        text = ev.describe()
        self.events.append(text)
        name = ev.name
        if ev.stale and ev.age_s is None:                # not yet heard from: see _first_frames
            self._awaiting[name] = ev
            if self._awaiting_since is None:
                self._awaiting_since = ev.now_s
            self._diagnose_staleness(ev.now_s)
            return
        if not ev.stale and (self._awaiting.pop(name, None) is not None
                             or name not in self._stale_log):
            self._diagnose_staleness(ev.now_s)   # its first frame, or fresh after no stale line
            return
        last_s, skipped = self._stale_log.get(name, (-math.inf, 0))
        if ev.now_s - last_s >= STALENESS_LOG_INTERVAL_S:
            line = text + (f" ({skipped} more stale/fresh changes in {ev.now_s - last_s:.1f} s)"
                           if skipped and math.isfinite(last_s) else "")
            (self.log.warning if ev.stale else self.log.info)(line)
            self._stale_log[name] = (ev.now_s, 0)
        else:
            self._stale_log[name] = (last_s, skipped + 1)
        self._diagnose_staleness(ev.now_s)

    def _diagnose_staleness(self, now_s: float) -> None:
        if now_s - self._stale_diag_s >= 0.1:
            self._stale_diag_s = now_s
            self.diagnose(now_s, None)

    def _first_frames(self, now_s: float) -> None:
        """Messages never received yet: one INFO line naming the new ones (every start waits
        a moment for the bench's first frames), and a WARN naming those still missing
        :data:`FIRST_FRAMES_WARN_S` after the first was reported (then logged as any stale
        message: once, rate-limited). ``/diagnostics`` and arming see them stale throughout."""
        if not self._awaiting:
            self._awaiting_since = None
            self._awaiting_said.clear()
            return
        new = sorted(n for n in self._awaiting if n not in self._awaiting_said)
        if new:
            self.log.info("waiting for the bench's first frames of " + ", ".join(
                f"{n} (0x{self._awaiting[n].frame_id:03X})" for n in new))
            self._awaiting_said.update(new)
        since = self._awaiting_since
        assert since is not None            # set with the first message waited for
        if now_s - since >= FIRST_FRAMES_WARN_S:
            for name in sorted(self._awaiting):
                ev = self._awaiting.pop(name)
                self.log.warning(f"{ev.describe()} ({now_s - since:.1f} s after the first "
                                 f"frames were waited for)")
                self._stale_log[name] = (now_s, 0)
            self._awaiting_since = None

    def _maybe_auto_arm(self, now_s: float, mode: str, fresh_now: Callable[[], float] | None,
                        recorder_ready: bool) -> None:
        if mode == "once" and self.armed_once:
            return
        if now_s - self._last_arm_try < 0.02:
            return
        self._last_arm_try = now_s
        now = fresh_now() if fresh_now is not None else now_s   # the loop's time may be old
        age = self.core.command_age_s(now)
        if age is None or age > 0.5 * self.watchdog_age_s or not recorder_ready:
            return
        res = self.core.arm(now)
        if res.ok:
            self.on_armed(now)
            self.log.info("auto-arm: armed")
        elif now - self._last_arm_log > 2.0:
            self._last_arm_log = now
            self.log.warning(f"auto-arm refused: {res.reason}")

    def trip_ends_run(self, end_on_trip: bool, auto_arm: str) -> bool:
        """``end_on_trip``: a safety trip after arming ends the run -- unless ``auto_arm:
        always`` will re-arm (never out of ESTOP or FAULT)."""
        return end_on_trip and self.trip_reason is not None and (
            auto_arm != "always" or self.core.state in (BridgeState.ESTOP, BridgeState.FAULT))

"""Send schedule of the host's messages: commands at once, the nominal rate, one budget. No bus.

A command message (MC_Command, MC_HarmonicVoltage) goes out *on event*, when the controller's
command arrives, so the command does not wait up to a cycle for its frame; an on-change message
(DYN_Command) when its content changes, which restarts its cycle (the backstop one cycle later;
the bench behind the dynamometer then sees the timing of a cyclic frame). Every message also
goes out *cyclic* (the backstop: the receivers' timeouts and alive-counter rules rely on it).
One token bucket per message sets both:

- The message earns one frame per cycle time; every frame it sends spends one.
- **An event** goes at once if a frame is earned (``tokens >= 1``). An event without one is
  *deferred*: it goes with the message's next frame -- the next command that finds a frame
  earned, or the backstop -- whose content is taken when it is sent. (Not at the moment its
  frame is earned: for commands at the cycle rate that moment is just before the next command,
  and the schedule would stay one step ahead of the commands and defer every one of them by
  almost a cycle.)
- **The backstop** goes when ``burst_frames`` + 1.2 frames are earned and unspent (at the
  latest that many cycles after the last frame), and never sooner than half a cycle after it.
  Without events that is every cycle, on a fixed phase.
  Commands at the cycle rate spend every frame as it is earned and no cyclic frame comes
  between them; commands a little slower (a controller at 0.94 kHz) leave one frame in about
  sixteen to the backstop, between two commands, and the next command still finds its frame;
  two commands DDS delivers at once both go (the burst). So the frames/s stay at the nominal
  rate whatever the commands do, and no earned frame is lost to a late send (the bucket holds
  one frame more than the backstop waits for).
- In any window of length ``W`` a message sends at most ``W / cycle + burst_frames + 2.2``
  frames, whatever the command rate (the bus load budget).

Each message keeps one counter sequence because whoever sends takes the schedule's decision
and the frame's counter under one lock (the owner's: :class:`~ieds_bench_bridge.can.bus.
HostLoop`, :class:`~ieds_bench_bridge.can.bus.PeriodicSender`,
:class:`~ieds_bench_bridge.can.bridge_core.BridgeCore`); this class itself is not thread-safe.
"""
from __future__ import annotations

import math
from collections.abc import Iterable, Mapping

from ieds_bench_bridge.errors import IedsBridgeError

#: Frames a message may save up for events (2: one early command after a late one still goes
#: at once, as DDS delivers them in pairs).
DEFAULT_BURST_FRAMES = 2.0

#: The backstop waits until this many frames more than the burst are earned: a command that
#: comes a cycle late, together with the next one, finds both frames (not the backstop first).
BACKSTOP_MARGIN_FRAMES = 1.2

#: The backstop never follows a frame sooner than this share of a cycle.
MIN_GAP_CYCLES = 0.5

#: Host messages that carry the controller's command and go out when it arrives.
COMMAND_EVENT_MESSAGES = ("MC_Command", "MC_HarmonicVoltage")

_EPS = 1e-9


class TxSchedule:
    """Due times and the per-message token bucket of cyclic-and-on-event frames.

    Args:
        cycle_times_s: cycle time per message name [s] (> 0).
        burst_frames: frames a message may save up for events (>= 1); the most cycles
            between two of its frames are ``burst_frames`` + 1.2.
    """

    def __init__(self, cycle_times_s: Mapping[str, float],
                 burst_frames: float = DEFAULT_BURST_FRAMES) -> None:
        for name, period_s in cycle_times_s.items():
            if not (math.isfinite(period_s) and period_s > 0.0):
                raise IedsBridgeError(
                    f"TxSchedule: cycle time of {name} = {period_s!r} s must be finite and > 0")
        if not (math.isfinite(burst_frames) and burst_frames >= 1.0):
            raise IedsBridgeError(f"TxSchedule: burst_frames = {burst_frames!r} must be >= 1")
        self.cycle_times_s = dict(cycle_times_s)
        self.burst_frames = float(burst_frames)
        # the bucket holds one frame more than the backstop waits for: a late backstop keeps
        # its phase (what it earned while late is not capped away)
        self._backstop_at = self.burst_frames + BACKSTOP_MARGIN_FRAMES
        self._capacity = self._backstop_at + 1.0
        self._tokens: dict[str, float] = dict.fromkeys(self.cycle_times_s, self._backstop_at)
        self._tokens_at_s: dict[str, float] = {}
        self._last_sent_s: dict[str, float] = {}
        #: frames sent on event (at once) and events deferred by the rate limit, per message
        self.event_sent: dict[str, int] = dict.fromkeys(self.cycle_times_s, 0)
        self.event_deferred: dict[str, int] = dict.fromkeys(self.cycle_times_s, 0)
        #: cyclic (backstop) frames, per message
        self.cyclic_sent: dict[str, int] = dict.fromkeys(self.cycle_times_s, 0)

    def _refill(self, name: str, now_s: float) -> float:
        last = self._tokens_at_s.get(name)
        tokens = self._tokens[name]
        if last is not None and now_s > last:
            tokens = min(self._capacity, tokens + (now_s - last) / self.cycle_times_s[name])
        self._tokens_at_s[name] = now_s if last is None else max(now_s, last)
        self._tokens[name] = tokens
        return tokens

    def _spend(self, name: str, now_s: float) -> None:
        """A frame of ``name`` goes out at ``now_s``: one token."""
        self._tokens[name] = max(0.0, self._refill(name, now_s) - 1.0)
        self._last_sent_s[name] = now_s

    def _backstop_s(self, name: str) -> float | None:
        """When ``name``'s backstop is due (None before its first frame)."""
        last = self._last_sent_s.get(name)
        at = self._tokens_at_s.get(name)
        if last is None or at is None:
            return None
        period_s = self.cycle_times_s[name]
        full_s = at + max(0.0, self._backstop_at - self._tokens[name]) * period_s
        return max(full_s, last + MIN_GAP_CYCLES * period_s)

    def due(self, now_s: float, names: Iterable[str] | None = None) -> list[str]:
        """Messages whose backstop has come (each is marked sent); the first call returns every
        message. A late call returns each due message once, and its cycle keeps its phase.

        Args:
            now_s: steady clock [s].
            names: consider only these messages (default: all).
        """
        out = []
        for name in self.cycle_times_s if names is None else names:
            due_s = self._backstop_s(name)
            if due_s is not None and now_s + _EPS < due_s:
                continue
            out.append(name)
            self._spend(name, now_s)
            self.cyclic_sent[name] += 1
        return out

    def event(self, name: str, now_s: float, force: bool = False) -> bool:
        """An event for ``name`` at ``now_s``: True = send it now; False = the rate limit defers
        it to the message's next frame (a later event or the backstop).

        ``force``: send now whatever the tokens say, and restart the message's cycle there
        (the backstop one cycle later): an on-change message such as the dynamometer's load
        during a ramp, every new value goes out when it changes, as the emulated and offline
        plants apply it."""
        tokens = self._refill(name, now_s)
        if force:
            # an on-change frame restarts the message's cycle: the backstop one cycle later,
            # as after a cyclic frame (the dynamometer's command has no command stream)
            self._spend(name, now_s)
            self._tokens[name] = self._backstop_at - 1.0
            self.event_sent[name] += 1
            return True
        if tokens >= 1.0 - _EPS:
            self._spend(name, now_s)
            self.event_sent[name] += 1
            return True
        self.event_deferred[name] += 1
        return False

    def next_due_s(self, names: Iterable[str] | None = None) -> float | None:
        """The earliest backstop due time [s] (None before the first :meth:`due`)."""
        times = [t for t in (self._backstop_s(n) for n in
                             (self.cycle_times_s if names is None else names)) if t is not None]
        return min(times) if times else None

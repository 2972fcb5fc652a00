"""Send schedule of the host's messages: cyclic, on event, within the bus load budget. No bus.

Every host message goes out at its profile cycle time (the backstop: the receiver's timeouts
and alive-counter rules rely on it). A command message may also go out *on event* -- when the
controller's command arrives -- so the command does not wait up to a cycle for its frame.
Two rules keep the bus load at the profile's nominal budget:

- **Phase reset**: a frame sent on event restarts its message's cycle there, and the cyclic
  backstop then waits ``1 + backstop_grace`` cycles (1.5 by default) instead of one: commands
  arriving at the cycle rate replace the cyclic frames one for one (frames/s stays at the
  nominal rate), and a command a little late still finds its slot free instead of losing it
  to the backstop.
- **Rate limit** (a token bucket per message): a message earns one frame per cycle time, up
  to ``burst_frames`` saved; an event send spends one, and so does every cyclic send. An event
  with no frame left is *deferred*: it goes with the message's next frame -- the next command
  that finds a frame earned, or the backstop -- whose content is taken when it is sent. Over
  any window of length ``W`` a message sends at most ``W / cycle + burst_frames`` frames,
  whatever the command rate.

Why a deferred event waits for the *next* frame rather than the moment its frame is earned:
that moment is exactly one cycle after the previous frame, which for commands arriving at the
cycle rate is just before the next command; the schedule would then stay one step ahead of
the commands and defer every one of them by almost a cycle (measured on the bench before this
rule: half the command frames deferred). Waiting for the next frame leaves a gap of more than
a cycle once, and the next command finds its frame.

Each message keeps one counter sequence because whoever sends takes the schedule's decision
and the frame's counter under one lock (the owner's: :class:`~ieds_bench_bridge.can.bus.
PeriodicSender`, :class:`~ieds_bench_bridge.can.bridge_core.BridgeCore`); this class itself is
not thread-safe.
"""
from __future__ import annotations

import math
from collections.abc import Iterable, Mapping

from ieds_bench_bridge.errors import IedsBridgeError

#: Frames a message may save up for events (1 = strictly one frame per cycle; 2 = one early
#: command after a late one still goes at once, as DDS delivers them in small bursts).
DEFAULT_BURST_FRAMES = 2.0

#: After an event send, the cyclic backstop waits this share of a cycle longer than a cycle.
DEFAULT_BACKSTOP_GRACE = 0.5

#: Host messages that carry the controller's command and go out when it arrives.
COMMAND_EVENT_MESSAGES = ("MC_Command", "MC_HarmonicVoltage")


class TxSchedule:
    """Due times and the per-message rate limit of cyclic-and-on-event frames.

    Args:
        cycle_times_s: cycle time per message name [s] (> 0).
        burst_frames: frames a message may save up for events (>= 1).
        backstop_grace: after an event send of a command-stream message the cyclic frame
            follows ``1 + backstop_grace`` cycles later (0 ..< 1).
        stream_names: the messages fed by a command stream at about their cycle rate (the
            grace applies to them; an on-change message such as DYN_Command restarts its cycle
            without it).
    """

    def __init__(self, cycle_times_s: Mapping[str, float],
                 burst_frames: float = DEFAULT_BURST_FRAMES,
                 backstop_grace: float = DEFAULT_BACKSTOP_GRACE,
                 stream_names: Iterable[str] = COMMAND_EVENT_MESSAGES) -> None:
        for name, period_s in cycle_times_s.items():
            if not (math.isfinite(period_s) and period_s > 0.0):
                raise IedsBridgeError(
                    f"TxSchedule: cycle time of {name} = {period_s!r} s must be finite and > 0")
        if not (math.isfinite(burst_frames) and burst_frames >= 1.0):
            raise IedsBridgeError(f"TxSchedule: burst_frames = {burst_frames!r} must be >= 1")
        if not (math.isfinite(backstop_grace) and 0.0 <= backstop_grace < 1.0):
            raise IedsBridgeError(
                f"TxSchedule: backstop_grace = {backstop_grace!r} must be in [0, 1)")
        self.cycle_times_s = dict(cycle_times_s)
        self.burst_frames = float(burst_frames)
        self.backstop_grace = float(backstop_grace)
        self._after_event = {n: 1.0 + (self.backstop_grace if n in set(stream_names) else 0.0)
                             for n in self.cycle_times_s}
        self._next_due_s: dict[str, float] = {}
        self._tokens: dict[str, float] = dict.fromkeys(self.cycle_times_s, self.burst_frames)
        self._tokens_at_s: dict[str, float | None] = dict.fromkeys(self.cycle_times_s, None)
        #: frames sent on event (at once) and events deferred by the rate limit, per message
        self.event_sent: dict[str, int] = dict.fromkeys(self.cycle_times_s, 0)
        self.event_deferred: dict[str, int] = dict.fromkeys(self.cycle_times_s, 0)

    def _refill(self, name: str, now_s: float) -> float:
        last = self._tokens_at_s[name]
        tokens = self._tokens[name]
        if last is not None and now_s > last:
            tokens = min(self.burst_frames, tokens + (now_s - last) / self.cycle_times_s[name])
        self._tokens_at_s[name] = max(now_s, last) if last is not None else now_s
        self._tokens[name] = tokens
        return tokens

    def _spend(self, name: str, now_s: float) -> None:
        """A frame of ``name`` goes out at ``now_s``: one token, and its cycle restarts."""
        self._tokens[name] = max(0.0, self._refill(name, now_s) - 1.0)

    def due(self, now_s: float, names: Iterable[str] | None = None) -> list[str]:
        """Messages whose cycle time (or deferred event) has come; each is marked sent.

        The first call returns every message; a late call returns each due message once (no
        burst to catch up); the cycle keeps its phase unless it fell a whole cycle behind.

        Args:
            now_s: steady clock [s].
            names: consider only these messages (default: all).
        """
        out = []
        for name in self.cycle_times_s if names is None else names:
            period_s = self.cycle_times_s[name]
            due_s = self._next_due_s.get(name, now_s)
            if now_s + 1e-9 < due_s:
                continue
            out.append(name)
            self._spend(name, now_s)
            due_s += period_s
            self._next_due_s[name] = due_s if due_s > now_s else now_s + period_s
        return out

    def event(self, name: str, now_s: float, force: bool = False) -> bool:
        """An event for ``name`` at ``now_s``: True = send it now (its cycle restarts here; a
        command-stream message's backstop ``1 + backstop_grace`` cycles later); False = the
        rate limit defers it to the message's next frame (its schedule is left as it is).

        ``force``: send now whatever the tokens say (an on-change message such as the
        dynamometer's load during a ramp: every new value goes out when it changes, as the
        emulated and offline plants apply it; the token is still spent)."""
        tokens = self._refill(name, now_s)
        if force or tokens >= 1.0 - 1e-9:
            self._tokens[name] = max(0.0, tokens - 1.0)
            self._next_due_s[name] = now_s + self.cycle_times_s[name] * self._after_event[name]
            self.event_sent[name] += 1
            return True
        self.event_deferred[name] += 1
        return False

    def next_due_s(self, names: Iterable[str] | None = None) -> float | None:
        """The earliest due time [s] (None before the first :meth:`due`)."""
        times = [self._next_due_s[n] for n in (self.cycle_times_s if names is None else names)
                 if n in self._next_due_s]
        return min(times) if times else None

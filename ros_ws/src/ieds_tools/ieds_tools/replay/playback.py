"""Bag playback planning, ROS-free (``ieds replay``; the rclpy half is
:mod:`ieds_tools.replay_node`).

- :func:`plan_topics`: which topics are republished, with which ROS type and QoS -- the offered
  QoS recorded in the bag (adapted like rosbag2's player when several publishers offered
  different profiles), else the contract's (:data:`ieds_common.contract.CONTRACT_TOPICS`), else
  reliable/volatile/keep-last 10;
- :func:`replay_events`: the time-ordered stream of what to publish -- the bag's messages (CDR
  bytes, untouched) and the ``/clock`` ticks driven from the bag's log time, loop after loop;
- :class:`WallSchedule`: bag time -> wall time at a rate ``R`` (``R`` x real time; 0 = as fast
  as possible);
- :class:`Progress`: the progress line (bag time, %, messages/s).
"""
from __future__ import annotations

import math
import struct
import time
from collections.abc import Generator, Mapping, Sequence
from dataclasses import dataclass

from ieds_common.contract import QosSpec, contract_qos, qos_from_offers
from ieds_tools.bags import topics as T
from ieds_tools.bags.reader import BagReader, TopicInfo
from ieds_tools.errors import MissingTopicError, ReplayError
from ieds_tools.playback_args import add_playback_arguments  # noqa: F401 - re-exported

NS = 1_000_000_000

# --- QoS: the contract's table (ieds_common.contract) -----------------------------------------

DEFAULT_QOS = QosSpec()

# --- topic plan -----------------------------------------------------------------------------


@dataclass(frozen=True)
class TopicPlan:
    """One topic to republish.

    Attributes:
        name: topic name.
        msgtype: ROS type (``pkg/msg/Type``).
        qos: the profile to publish with.
        qos_source: ``bag`` (recorded offer), ``contract`` or ``default``.
        count: messages of the topic in the bag.
    """

    name: str
    msgtype: str
    qos: QosSpec
    qos_source: str
    count: int


def plan_topics(
    topics: Mapping[str, TopicInfo],
    wanted: Sequence[str] | None = None,
    *,
    drive_clock: bool = True,
    bag: str = "bag",
) -> tuple[list[TopicPlan], list[str]]:
    """The topics to republish and the ones left out (with the reason).

    Args:
        topics: the bag's topics (:attr:`BagReader.topics`).
        wanted: topic names to replay (``--topics``); ``None``: every topic of the bag.
        drive_clock: ``/clock`` is generated from the bag time, so a recorded ``/clock`` is not
            republished (it would publish a second, conflicting time).
        bag: bag name for the messages.

    Returns:
        ``(plans in name order, notes on left-out topics)``.

    Raises:
        MissingTopicError: a wanted topic is not in the bag (names what the bag has).
    """
    names = sorted(topics) if wanted is None else list(dict.fromkeys(wanted))
    absent = [n for n in names if n not in topics]
    if absent:
        raise MissingTopicError(bag, absent, sorted(topics))
    plans: list[TopicPlan] = []
    notes: list[str] = []
    for name in names:
        info = topics[name]
        if drive_clock and name == T.CLOCK:
            notes.append(f"{T.CLOCK}: recorded clock not republished (the replay drives "
                         f"{T.CLOCK} from the bag time; --no-clock republishes it)")
            continue
        if not info.count:
            notes.append(f"{name}: no message in the bag")
            continue
        if not info.msgtype:
            notes.append(f"{name}: message type unknown")
            continue
        q = qos_from_offers(info.qos)
        src = "bag"
        if q is None:
            q, src = contract_qos(name), "contract"
        if q is None:
            q, src = DEFAULT_QOS, "default"
        plans.append(TopicPlan(name, info.msgtype, q, src, int(info.count)))
    return plans, notes


# --- the event stream -------------------------------------------------------------------------


@dataclass(frozen=True)
class ReplayOptions:
    """What ``ieds replay`` plays.

    Attributes:
        rate: R x real time (> 0), 0 = as fast as possible.
        topics: topic names to replay (``None``: all).
        loop: start again at the end until interrupted.
        clock: drive ``/clock`` from the bag time.
        clock_hz: during gaps between messages, ``/clock`` still advances at least this often
            in bag time [Hz]; 0: only at message times.
        start_s: skip the first ``start_s`` of the bag [s after its first message].
        stop_s: stop at ``stop_s`` [s after its first message]; ``None``: the end.
    """

    rate: float = 1.0
    topics: tuple[str, ...] | None = None
    loop: bool = False
    clock: bool = True
    clock_hz: float = 100.0
    start_s: float = 0.0
    stop_s: float | None = None

    def __post_init__(self) -> None:
        if not (math.isfinite(self.rate) and self.rate >= 0):
            raise ReplayError(f"--rate must be >= 0 (0 = as fast as possible), got {self.rate}")
        if not (math.isfinite(self.clock_hz) and self.clock_hz >= 0):
            raise ReplayError(f"--clock-hz must be >= 0, got {self.clock_hz}")
        if not (math.isfinite(self.start_s) and self.start_s >= 0):
            raise ReplayError(f"--start must be >= 0 s, got {self.start_s}")
        if self.stop_s is not None and not self.stop_s > self.start_s:
            raise ReplayError(f"--stop ({self.stop_s} s) must be after --start "
                              f"({self.start_s} s)")


@dataclass(frozen=True, slots=True)
class ReplayEvent:
    """One thing to publish.

    Attributes:
        kind: ``clock`` (publish ``/clock`` = ``bag_ns``), ``message`` or ``loop`` (a new pass
            starts; ``bag_ns`` is its first time).
        bag_ns: bag (log) time [ns].
        topic: topic of a message ('' otherwise).
        data: CDR bytes of a message (b'' otherwise).
        loop: pass number, from 0.
    """

    kind: str
    bag_ns: int
    topic: str = ""
    data: bytes = b""
    loop: int = 0


def window_ns(reader: BagReader, options: ReplayOptions) -> tuple[int | None, int | None]:
    """``(start_ns, stop_ns)`` log-time window of ``options.start_s/stop_s`` (``None``: open)."""
    if reader.start_ns is None:
        return None, None
    lo = reader.start_ns + int(round(options.start_s * NS)) if options.start_s else None
    hi = (reader.start_ns + int(round(options.stop_s * NS))
          if options.stop_s is not None else None)
    return lo, hi


def replay_events(
    reader: BagReader, plans: Sequence[TopicPlan], options: ReplayOptions
) -> Generator[ReplayEvent, None, None]:
    """Everything to publish, in bag-time order, streaming (one message at a time).

    ``/clock`` (when ``options.clock``) is emitted before the first message of every new bag
    time, and during gaps at least every ``1/clock_hz`` of bag time, so ``use_sim_time`` nodes
    see the time of a message before the message. With ``options.loop`` the bag starts again
    after its last message (``loop`` event; the clock jumps back, as with ``ros2 bag play
    --loop``); a bag without a message to play does not loop.
    """
    names = [p.name for p in plans]
    lo, hi = window_ns(reader, options)
    period = int(round(NS / options.clock_hz)) if options.clock_hz > 0 else 0
    n_loop = 0
    while True:
        last_clock: int | None = None
        sent = 0
        it = reader.messages(names, start_ns=lo, stop_ns=hi) if names else iter(())
        if not names and options.clock and reader.start_ns is not None:
            # only the clock: tick through the bag's time span
            end = reader.end_ns if hi is None else min(hi - 1, reader.end_ns or 0)
            t = reader.start_ns if lo is None else lo
            step = period or 10_000_000
            if n_loop:
                yield ReplayEvent("loop", t, loop=n_loop)
            while t <= end:
                yield ReplayEvent("clock", t, loop=n_loop)
                sent += 1
                t += step
        for m in it:
            ns = m.log_ns
            if sent == 0 and n_loop:
                yield ReplayEvent("loop", ns, loop=n_loop)
            if options.clock and (last_clock is None or ns > last_clock):
                if period and last_clock is not None:
                    t = last_clock + period
                    while t < ns:
                        yield ReplayEvent("clock", t, loop=n_loop)
                        t += period
                yield ReplayEvent("clock", ns, loop=n_loop)
                last_clock = ns
            data = m.data if isinstance(m.data, bytes) else bytes(m.data)
            yield ReplayEvent("message", ns, m.topic, data, n_loop)
            sent += 1
        if not options.loop or sent == 0:
            return
        n_loop += 1


def clock_cdr(stamp_ns: int) -> bytes:
    """CDR bytes of a ``rosgraph_msgs/Clock`` at ``stamp_ns`` [ns] (what rclpy publishes)."""
    sec, nsec = divmod(int(stamp_ns), NS)
    return b"\x00\x01\x00\x00" + struct.pack("<iI", sec, nsec)


# --- wall-clock schedule and progress ---------------------------------------------------------


class WallSchedule:
    """Bag time -> wall time at ``rate`` x real time (monotonic nanoseconds).

    ``due_ns(bag_ns) = wall_origin + (bag_ns - bag_origin) / rate``; with ``rate == 0`` every
    message is due at once. :meth:`rebase` restarts the mapping (a new loop, after a pause).
    """

    def __init__(self, rate: float, bag_origin_ns: int, wall_origin_ns: int) -> None:
        if not (math.isfinite(rate) and rate >= 0):
            raise ReplayError(f"rate must be >= 0, got {rate}")
        self.rate = float(rate)
        self.bag_origin_ns = int(bag_origin_ns)
        self.wall_origin_ns = int(wall_origin_ns)
        self.max_lag_ns = 0

    def rebase(self, bag_origin_ns: int, wall_origin_ns: int) -> None:
        self.bag_origin_ns = int(bag_origin_ns)
        self.wall_origin_ns = int(wall_origin_ns)

    def due_ns(self, bag_ns: int) -> int:
        """Wall time [ns] at which the message at ``bag_ns`` is due."""
        if self.rate == 0:
            return self.wall_origin_ns
        return self.wall_origin_ns + int((bag_ns - self.bag_origin_ns) / self.rate)

    def wait_ns(self, bag_ns: int, now_ns: int) -> int:
        """How long to wait [ns] before publishing ``bag_ns`` (0 if due or late; records the
        largest lateness in :attr:`max_lag_ns`)."""
        if self.rate == 0:
            return 0
        d = self.due_ns(bag_ns) - now_ns
        if d < 0 and -d > self.max_lag_ns:
            self.max_lag_ns = -d
        return max(0, d)


class Progress:
    """The progress line: bag time, fraction of the (windowed) bag, messages/s.

    Args:
        start_ns: first bag time played [ns].
        end_ns: last bag time played [ns].
        every_s: wall time between two lines [s].
    """

    def __init__(self, start_ns: int, end_ns: int, every_s: float = 0.5) -> None:
        self.start_ns = int(start_ns)
        self.end_ns = int(end_ns)
        self.every_s = every_s
        self.t_begin = time.monotonic()
        self._t_last = self.t_begin
        self._n_last = 0

    def fraction(self, bag_ns: int) -> float:
        span = self.end_ns - self.start_ns
        if span <= 0:
            return 1.0
        return min(1.0, max(0.0, (bag_ns - self.start_ns) / span))

    def due(self, now: float | None = None) -> bool:
        now = time.monotonic() if now is None else now
        return now - self._t_last >= self.every_s

    def line(self, bag_ns: int, sent: int, loop: int = 0, now: float | None = None) -> str:
        """``replay  t 12.345 s / 60.000 s  20.6 %  48213 msg/s  [loop 2]`` (rate since the
        previous line)."""
        now = time.monotonic() if now is None else now
        dt = now - self._t_last
        rate = (sent - self._n_last) / dt if dt > 0 else 0.0
        self._t_last, self._n_last = now, sent
        t = (bag_ns - self.start_ns) / NS
        total = (self.end_ns - self.start_ns) / NS
        text = (f"replay  t {t:9.3f} s / {total:.3f} s  {100 * self.fraction(bag_ns):5.1f} %  "
                f"{rate:8.0f} msg/s")
        return text + (f"  [loop {loop}]" if loop else "")

    def mean_rate(self, sent: int, now: float | None = None) -> float:
        """Messages/s since the start."""
        now = time.monotonic() if now is None else now
        dt = now - self.t_begin
        return sent / dt if dt > 0 else 0.0

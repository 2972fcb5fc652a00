"""rclpy bag player: ``ieds replay BAG`` (what ``ros2 bag play`` does; the pip install has none).

The bag's messages are published as they were recorded -- the CDR bytes go straight to
``Publisher.publish(bytes)`` (rclpy's raw publish), nothing is deserialized -- on their recorded
topics, with the offered QoS recorded in the bag (else the contract's), and ``/clock`` is driven
from the bag's log time so ``use_sim_time`` nodes run on the bag's time. What to publish and when
is decided by the ROS-free :mod:`ieds_tools.replay` (:func:`~ieds_tools.replay.
playback.replay_events`, :class:`~ieds_tools.replay.WallSchedule`); this module owns the node,
the publishers, the waiting and the signals.

- ``rate`` R: R x real time; 0: as fast as possible.
- SIGINT/SIGTERM set a flag (rclpy's own handlers are not installed); the loop notices within
  50 ms (at once at rate 0), stops publishing, waits at most 0.5 s for the reliable publishers'
  last messages to be acknowledged and exits with status 0. A second signal interrupts at once.
- At the end of a complete pass the player waits (up to ``ack_timeout_s``) until the reliable
  subscribers acknowledged everything: Fast DDS repairs samples lost in a burst on its periodic
  heartbeat (3 s), so this can add up to ~3 s, and without it the tail of a fast replay is lost.
- Every process stays on this machine: ``ROS_AUTOMATIC_DISCOVERY_RANGE`` defaults to
  ``LOCALHOST``; ``domain_id`` sets ``ROS_DOMAIN_ID``.
- The bag is opened before rclpy starts, so a missing or truncated bag is a clear error
  (:class:`~ieds_bench_bridge.errors.BagTruncatedError` suggests ``--recover``) with no ROS
  noise.
"""
from __future__ import annotations

import json
import os
import signal
import sys
import time
from collections.abc import Callable, Collection, Sequence
from dataclasses import dataclass, field
from typing import Any, TextIO

from ieds_common.contract import CLOCK_QOS, QosSpec
from ieds_tools.bags import topics as T
from ieds_tools.bags.reader import BagReader
from ieds_tools.errors import ReplayError
from ieds_tools.replay import playback

NS = 1_000_000_000
MAX_SLEEP_S = 0.05  # longest single wait: signals are noticed within this
INTERRUPT_ACK_S = 0.5  # acknowledgement wait after SIGINT/SIGTERM [s]

__all__ = ["ReplaySummary", "main", "run_replay"]


@dataclass
class ReplaySummary:
    """What a replay published.

    Attributes:
        bag: bag path.
        sent: messages published per topic.
        clock_ticks: ``/clock`` messages published.
        loops: passes completed or started (1 for a single pass).
        wall_s: wall time of the playback [s].
        msgs_per_s: mean publish rate, data messages + clock [1/s].
        bag_span_s: bag time covered by the last pass [s].
        max_lag_ms: largest lateness against the schedule (rate > 0) [ms].
        interrupted: stopped by a signal.
        acked: the reliable publishers' last messages were acknowledged at exit.
        topics: per topic the type, QoS and its source.
        notes: topics left out and why.
    """

    bag: str
    sent: dict[str, int] = field(default_factory=dict)
    clock_ticks: int = 0
    loops: int = 0
    wall_s: float = 0.0
    msgs_per_s: float = 0.0
    bag_span_s: float = 0.0
    max_lag_ms: float = 0.0
    interrupted: bool = False
    acked: bool = True
    topics: dict[str, dict[str, Any]] = field(default_factory=dict)
    notes: list[str] = field(default_factory=list)

    @property
    def total(self) -> int:
        return sum(self.sent.values())

    def as_dict(self) -> dict[str, Any]:
        d = dict(self.__dict__)
        d["total"] = self.total
        return d


def _msg_class(msgtype: str) -> type | None:
    pkg, _, name = msgtype.partition("/msg/")
    if not name:
        return None
    try:
        module = __import__(f"{pkg}.msg", fromlist=[name])
        return getattr(module, name)
    except (ImportError, AttributeError):
        return None


def _no_clock_publisher(data: bytes) -> None:
    raise ReplayError("replay: a /clock event without a /clock publisher")


class _Stop:
    """SIGINT/SIGTERM set a flag; a second signal raises ``KeyboardInterrupt``."""

    def __init__(self) -> None:
        self.signum: int | None = None
        self._old = {s: signal.signal(s, self._handler) for s in (signal.SIGINT, signal.SIGTERM)}

    def _handler(self, signum: int, frame: object) -> None:
        if self.signum is not None:
            raise KeyboardInterrupt
        self.signum = signum

    def restore(self) -> None:
        for s, h in self._old.items():
            signal.signal(s, h)

    def __bool__(self) -> bool:
        return self.signum is not None


def _sleep_until(deadline_ns: int, stop: _Stop) -> None:
    while not stop:
        d = deadline_ns - time.monotonic_ns()
        if d <= 0:
            return
        time.sleep(min(d / NS, MAX_SLEEP_S))


def run_replay(
    bag: str | os.PathLike[str],
    options: playback.ReplayOptions | None = None,
    *,
    recover: bool = False,
    domain_id: int | None = None,
    wait_subscribers_s: float = 0.0,
    ready: Callable[[Collection[str]], bool] | None = None,
    delay_s: float = 0.0,
    ack_timeout_s: float = 10.0,
    linger_s: float = 0.0,
    queue: int = 1000,
    progress: bool = True,
    stream: TextIO | None = None,
    progress_every_s: float = 0.5,
) -> ReplaySummary:
    """Publish a bag over ROS 2 (module docstring).

    Args:
        bag: rosbag2 directory, bare ``.mcap`` or ``.db3``.
        options: rate, topics, loop, clock, window (:class:`~ieds_tools.replay.
            playback.ReplayOptions`).
        recover: play the readable part of a bag cut off mid-write (the loss is printed).
        domain_id: ``ROS_DOMAIN_ID`` for this process (``None``: keep the environment's).
        wait_subscribers_s: before playing, wait up to this long [s] until every data topic
            has a subscriber (0: do not wait).
        ready: then wait, up to ``wait_subscribers_s`` again (at least 1 s), until
            ``ready(topics)`` is true for the topics published: the subscribers' side of the
            match (:meth:`~ieds_tools.live.process.LiveProcess.all_matched`), which a
            best-effort subscriber needs before the first message.
        delay_s: then wait this long [s] (discovery of late subscribers).
        ack_timeout_s: at the end, wait up to this long [s] for the reliable publishers' last
            messages to be acknowledged (returns as soon as they are; Fast DDS repairs lost
            samples on its periodic heartbeat, 3 s, so keep this above that).
        linger_s: then keep the publishers this long [s] before they go: a best-effort
            subscriber (the live view) that has not taken the tail yet drops it once the
            writer is gone (seen on a loaded machine: the last 1-3 of 300 lost).
        queue: publisher history depth of the volatile keep-last topics: at least this many
            messages (the recorded depth if larger). A burst at rate 0 can overflow the
            receiving side's shared-memory queue; the lost samples are resent from this history
            when the subscriber asks, so a reliable subscriber loses nothing as long as fewer
            than ``queue`` messages of a topic are unacknowledged (with the recorded depth of
            10 they were lost: measured, docs/bags.md). Depth is not part of QoS matching, so
            this changes nothing about which subscribers connect; transient-local topics keep
            their recorded depth (it is what a late joiner receives).
        progress: print the progress line on ``stream`` (default stderr).
        stream: where the progress and notes go.
        progress_every_s: wall time between progress lines [s].

    Returns:
        :class:`ReplaySummary`.

    Raises:
        BagError, BagTruncatedError, MissingTopicError: the bag cannot be played.
        ReplayError: invalid options.
    """
    import warnings

    opts = options or playback.ReplayOptions()
    out = sys.stderr if stream is None else stream
    if wait_subscribers_s < 0 or delay_s < 0:
        raise ReplayError("--wait-subscribers and --delay must be >= 0 s")
    if queue < 1:
        raise ReplayError(f"--queue must be >= 1, got {queue}")
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always", UserWarning)
        reader = BagReader(bag, recover=recover)
    for w in caught:
        print(f"replay: WARNING: {w.message}", file=out, flush=True)
    summary = ReplaySummary(bag=str(bag))
    try:
        plans, notes = playback.plan_topics(reader.topics, opts.topics, drive_clock=opts.clock,
                                   bag=str(bag))
        summary.notes = notes
        if not plans and not opts.clock:
            raise ReplayError(f"bag {bag}: nothing to publish (no message on the topics "
                              f"chosen, and --no-clock)")
        return _play(reader, plans, opts, summary, domain_id=domain_id,
                     wait_subscribers_s=wait_subscribers_s, ready=ready, delay_s=delay_s,
                     ack_timeout_s=ack_timeout_s, linger_s=linger_s, queue=queue,
                     progress=progress, out=out, progress_every_s=progress_every_s)
    finally:
        reader.close()


def _play(reader: BagReader, plans: Sequence[playback.TopicPlan], opts: playback.ReplayOptions,
          summary: ReplaySummary, *, domain_id: int | None, wait_subscribers_s: float,
          ready: Callable[[Collection[str]], bool] | None, delay_s: float,
          ack_timeout_s: float, linger_s: float, queue: int, progress: bool, out: TextIO,
          progress_every_s: float) -> ReplaySummary:
    from ieds_common.environment import ensure_local_discovery

    ensure_local_discovery()
    if domain_id is not None:
        os.environ["ROS_DOMAIN_ID"] = str(int(domain_id))
    import rclpy
    from rclpy.context import Context
    from rclpy.signals import SignalHandlerOptions
    from rclpy.utilities import try_shutdown

    from ieds_common.node import to_rclpy, wait_all_acked

    stop = _Stop()
    context = Context()
    rclpy.init(args=[], context=context, signal_handler_options=SignalHandlerOptions.NO)
    node = None
    try:
        node = rclpy.create_node("ieds_replay", context=context,
                                 start_parameter_services=False)
        pubs: dict[str, Any] = {}
        for p in plans:
            cls = _msg_class(p.msgtype)
            if cls is None:
                summary.notes.append(f"{p.name}: type {p.msgtype} not installed here: skipped")
                continue
            q = p.qos
            depth = q.depth
            if q.history == "keep_last" and q.durability == "volatile":
                depth = max(depth, queue)
            pubs[p.name] = node.create_publisher(
                cls, p.name, to_rclpy(QosSpec(q.reliability, q.durability, depth, q.history)))
            summary.topics[p.name] = {"type": p.msgtype, "qos": q.as_dict(),
                                      "qos_source": p.qos_source, "count": p.count,
                                      "publisher_depth": depth}
            summary.sent[p.name] = 0
        clock_pub = None
        if opts.clock:
            from rosgraph_msgs.msg import Clock

            clock_pub = node.create_publisher(Clock, T.CLOCK, to_rclpy(CLOCK_QOS))
        for n in summary.notes:
            print(f"replay: {n}", file=out, flush=True)
        if wait_subscribers_s > 0 and pubs:
            end = time.monotonic() + wait_subscribers_s
            while not stop and time.monotonic() < end:
                if all(pub.get_subscription_count() > 0 for pub in pubs.values()):
                    break
                time.sleep(0.01)
            missing = [t for t, pub in pubs.items() if pub.get_subscription_count() == 0]
            if missing:
                print(f"replay: no subscriber after {wait_subscribers_s:g} s on "
                      f"{', '.join(missing)}; playing anyway", file=out, flush=True)
        if ready is not None and pubs:
            wait_s = max(wait_subscribers_s, 1.0)
            end = time.monotonic() + wait_s
            while not stop and time.monotonic() < end and not ready(list(pubs)):
                time.sleep(0.01)
            if not ready(list(pubs)):
                print(f"replay: the subscribers had not matched the publishers on their side "
                      f"after {wait_s:g} s; playing anyway", file=out, flush=True)
        if delay_s > 0:
            _sleep_until(time.monotonic_ns() + int(delay_s * NS), stop)
        _publish_loop(reader, [p for p in plans if p.name in pubs], opts, pubs, clock_pub,
                      summary, stop, progress, out, progress_every_s)
        reliable = [pubs[p.name] for p in plans
                    if p.name in pubs and p.qos.reliability == "reliable"]
        if clock_pub is not None:
            reliable.append(clock_pub)
        # interrupted: the user wants out; the unacknowledged tail gets a short grace only
        summary.acked = wait_all_acked(reliable, min(ack_timeout_s, INTERRUPT_ACK_S)
                                    if summary.interrupted else ack_timeout_s)
        if linger_s > 0:
            _sleep_until(time.monotonic_ns() + int(linger_s * NS), stop)
    finally:
        stop.restore()
        if node is not None:
            node.destroy_node()
        try_shutdown(context=context)
    return summary


def _publish_loop(reader: BagReader, plans: Sequence[playback.TopicPlan],
                  opts: playback.ReplayOptions,
                  pubs: dict[str, Any], clock_pub: Any, summary: ReplaySummary, stop: _Stop,
                  progress: bool, out: TextIO, every_s: float) -> None:
    lo, hi = playback.window_ns(reader, opts)
    start = reader.start_ns if lo is None else lo
    end = reader.end_ns if hi is None else min(hi - 1, reader.end_ns or 0)
    if start is None or end is None:
        print("replay: the bag has no message", file=out, flush=True)
        return
    tty = progress and getattr(out, "isatty", lambda: False)()
    meter = playback.Progress(start, end, every_s)
    sched = playback.WallSchedule(opts.rate, start, time.monotonic_ns())
    publish = {t: p.publish for t, p in pubs.items()}
    sent = summary.sent
    # /clock events come only with opts.clock, which made the clock publisher
    clock_publish: Callable[[bytes], None] = (clock_pub.publish if clock_pub is not None
                                              else _no_clock_publisher)
    rate0 = opts.rate == 0
    n = 0
    loop = 0
    last_ns = start
    t_begin = time.monotonic()
    summary.loops = 1
    events = playback.replay_events(reader, plans, opts)
    try:
        for ev in events:
            if stop:
                break
            bag_ns = ev.bag_ns
            if ev.kind == "loop":
                loop = ev.loop
                summary.loops = loop + 1
                sched.rebase(bag_ns, time.monotonic_ns())
                continue
            if not rate0:
                due = sched.due_ns(bag_ns)
                now = time.monotonic_ns()
                if due > now:
                    _sleep_until(due, stop)
                    if stop:
                        break
                else:
                    sched.wait_ns(bag_ns, now)  # records the lag
            if ev.kind == "clock":
                clock_publish(playback.clock_cdr(bag_ns))
                summary.clock_ticks += 1
            else:
                publish[ev.topic](ev.data)
                sent[ev.topic] += 1
            n += 1
            last_ns = bag_ns
            if progress and (n & 255) == 0 and meter.due():
                line = meter.line(bag_ns, n, loop)
                print(("\r" + line) if tty else line, end="" if tty else "\n", file=out,
                      flush=True)
    finally:
        events.close()
    wall = time.monotonic() - t_begin
    summary.interrupted = bool(stop)
    summary.wall_s = wall
    summary.msgs_per_s = n / wall if wall > 0 else 0.0
    summary.bag_span_s = (last_ns - start) / NS
    summary.max_lag_ms = sched.max_lag_ns / 1e6
    if progress:
        line = meter.line(last_ns, n, loop)
        print(("\r" + line + "\n") if tty else line, end="" if tty else "\n", file=out,
              flush=True)
        how = "interrupted" if summary.interrupted else "done"
        print(f"replay: {how}: {summary.total} messages + {summary.clock_ticks} clock in "
              f"{wall:.2f} s ({summary.msgs_per_s:.0f} msg/s), bag time "
              f"{summary.bag_span_s:.3f} s, {summary.loops} pass(es)", file=out, flush=True)


def options_from_args(args: Any) -> playback.ReplayOptions:
    """:class:`~ieds_tools.replay.ReplayOptions` of parsed command-line arguments."""
    return playback.ReplayOptions(rate=args.rate,
                                  topics=tuple(args.topics) if args.topics else None,
                                  loop=args.loop, clock=not args.no_clock,
                                  clock_hz=args.clock_hz, start_s=args.start, stop_s=args.stop)


def play_from_args(args: Any, ready: Callable[[Collection[str]], bool] | None = None,
                   linger_s: float = 0.0) -> int:
    """Run a replay from parsed arguments (``ready``, ``linger_s``: see :func:`run_replay`);
    prints the JSON summary with ``args.json``."""
    summary = run_replay(args.bag, options_from_args(args), recover=args.recover,
                         domain_id=args.domain_id, wait_subscribers_s=args.wait_subscribers,
                         ready=ready, delay_s=args.delay, queue=args.queue,
                         linger_s=linger_s, progress=not args.quiet)
    if getattr(args, "json", False):
        print(json.dumps(summary.as_dict(), indent=2), flush=True)
    return 0


def main(argv: Sequence[str] | None = None) -> int:
    """Console entry ``python -m ieds_tools.replay_node BAG [options]``."""
    import argparse

    from ieds_tools.errors import BagTruncatedError, IedsToolsError
    from ieds_tools.playback_args import add_playback_arguments

    p = argparse.ArgumentParser(prog="replay_node", description=__doc__.splitlines()[0])
    p.add_argument("bag")
    add_playback_arguments(p)
    p.add_argument("--json", action="store_true", help="print the summary as JSON on stdout")
    args = p.parse_args(argv)
    try:
        return play_from_args(args)
    except KeyboardInterrupt:
        return 130
    except IedsToolsError as exc:
        text = (exc.for_command_line(recover_option=True) if isinstance(exc, BagTruncatedError)
                else str(exc))
        print(f"replay_node: error: {text}", file=sys.stderr)
        return 1


if __name__ == "__main__":
    sys.exit(main())

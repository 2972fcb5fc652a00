"""rclpy recorder node: every contract topic into a rosbag2 directory (metadata.yaml + MCAP).

The pip install of ROS 2 has no rosbag2, so this node records with
:class:`ieds_tools.bags.writer.BagWriter` (``rosbags``): message definitions, type hashes
and the QoS the publishers offer go into the bag, so ``ros2 bag``, Foxglove and PlotJuggler read
it. Subscriptions are ``raw=True``: the CDR bytes go to the bag as they came, never deserialized.
Message timestamps in the bag are the messages' header stamps (sim time in lockstep).

Startup: wait (``ready_timeout_s``) until every topic of ``expect_topics`` has a publisher,
subscribe with the reliability those publishers offer (reliable if all of them are, as
``ros2 bag record`` adapts), then announce readiness on ``/ieds/recorder/progress``
(rosgraph_msgs/Clock, transient local). The progress is the minimum over the recorded streams
(``ieds_common.contract.LOOP_RATE_TOPICS``: state, command, batches, /clock) of the newest
stamp each has reached (a batch reaches the end of its samples); published when it moves, so
in contract v2 about once per batch (every N periods). In lockstep the plant never runs more
than ``recorder_window_periods`` ahead of it, so the bag is lossless at any loop speed;
``queue_depth`` must exceed that window. Bags of v2 topics carry ``ieds.contract: 2``.

Dropped messages are reported: gaps in the publishers' sequence numbers (lost in transport or
overwritten in a full queue) per topic, plus writes the bag refused, in ``/diagnostics``, in the
log at close, and in ``recorder.json`` next to ``metadata.yaml``. A message that comes again as
it was (same stamp, same bytes: a lockstep server re-sending a state nobody answered yet, and
the answer to it) is written once (``repeats_not_written`` in ``recorder.json``).

``/diagnostics``: one component, ``ieds/recorder_node/recorder`` (hardware_id: the bag's
absolute path), published every ``diagnostics_period_s`` and at once when its state changes:
OK ``writing``, WARN when messages were lost in transport or a write was refused, ERROR while
writes fail (``cannot write ...``: disk full, bag gone), OK/WARN ``bag closed`` at the end. One
log line per state change (:class:`ieds_common.diagnostics.DiagnosticsBoard`).

SIGINT/SIGTERM: stop subscribing, take what has already arrived (``drain_s``), close the bag
(summary and metadata.yaml written), exit 0.
"""
from __future__ import annotations

import dataclasses
import json
import os
import sys
import time
from pathlib import Path
from typing import Any

from rclpy.node import Node
from rclpy.utilities import ok as rclpy_ok

from ieds_common import cdr, lockstep
from ieds_common import contract as C
from ieds_common import diagnostics as dg
from ieds_common import node as rn
from ieds_tools.bags.writer import BagWriter
from ieds_tools.errors import BagError

NS = cdr.NS
#: The recorder's diagnostic component (status ``ieds/recorder_node/recorder``).
REC = "recorder"
EXIT_OK, EXIT_ERROR, EXIT_PARAMS = 0, 1, 2
#: Topics that carry a sequence-number stream from a single publisher (gap = loss).
_MULTI_PUBLISHER = {C.DIAGNOSTICS}
#: Streams whose newest stamp holds the progress back (v2, and v1 for a v1 recording).
_PROGRESS_TOPICS = frozenset(C.LOOP_RATE_TOPICS) | frozenset(C.LOOP_RATE_TOPICS_V1)
_BATCHES = (C.CURRENT_ABC_BATCH, C.TORQUE_BATCH)


class TopicState:
    """Per-topic bookkeeping of the recorder."""

    __slots__ = ("name", "count", "latest", "last_seq", "lost", "sub", "loop_rate",
                 "first_seq", "gaps", "last_stamp", "last_data", "repeats")

    def __init__(self, name: str, loop_rate: bool) -> None:
        self.name = name
        self.count = 0
        self.latest = -1
        self.last_seq = 0
        self.lost = 0
        self.sub: Any = None
        self.loop_rate = loop_rate
        self.first_seq = 0
        self.gaps: list[tuple[int, int]] = []   # (after seq, missing), the first few
        self.last_stamp = -1
        self.last_data = b""
        self.repeats = 0       # a message sent again as it was (same stamp, same bytes)


class RecorderNode(rn.FastLogging, Node):
    """The recorder node (module docstring)."""

    def __init__(self, stop: rn.StopFlag) -> None:
        super().__init__("recorder_node")
        self.stop = stop
        d = rn.declare
        self.bag_path = d(self, "bag_path", "", "rosbag2 directory to create (must not exist)",
                          read_only=True)
        self.topic_names = list(d(self, "topics", list(C.CONTRACT_TOPICS),
                                  "topics to record (contract topics)", read_only=True))
        self.expect = list(d(self, "expect_topics", list(C.CONTRACT_TOPICS),
                             "wait for a publisher on each of these before recording",
                             read_only=True))
        self.ready_timeout = d(self, "ready_timeout_s", 30.0,
                               "give up waiting for expect_topics after this long and record "
                               "what is there [s]", lo=0.0, hi=3600.0)
        self.storage = rn.declare_choice(self, "storage", "mcap", ("mcap", "sqlite3"),
                                         "rosbag2 storage plugin", read_only=True)
        self.flush_s = d(self, "flush_interval_s", 1.0,
                         "put the data on disk at least this often (a crash loses at most "
                         "this much) [s]", lo=0.01, hi=3600.0)
        self.depth = d(self, "queue_depth", 1000,
                       "keep-last depth of every subscription (must exceed the plant's "
                       "recorder_window_periods)", lo=1, hi=100000, read_only=True)
        self.drain_s = d(self, "drain_s", 0.3,
                         "on stop: keep taking messages until none came for this long [s]",
                         lo=0.0, hi=60.0)
        self.custom = list(d(self, "custom_data", [""],
                             "key=value pairs stored in metadata.yaml custom_data",
                             read_only=True))
        self.diag_period = d(self, "diagnostics_period_s", 1.0,
                             "period of /diagnostics (steady clock) [s]", lo=0.05, hi=60.0)
        self.progress_period = d(self, "progress_period_s", 0.0,
                                 "minimum wall time between progress messages [s]",
                                 lo=0.0, hi=10.0)
        self.take_interval = d(self, "take_interval_s", 0.002,
                               "after taking messages, let the next ones gather this long "
                               "before waking again [s]: one wake-up per burst instead of one "
                               "per message (a wake-up of the wait set costs about as much as "
                               "a take); below the lockstep window of the plant", lo=0.0,
                               hi=0.1)
        if not self.bag_path:
            raise BagError("recorder_node: parameter bag_path is required")
        unknown = [t for t in self.topic_names
                   if t not in C.CONTRACT_TOPICS and t not in C.CONTRACT_TOPICS_V1]
        if unknown:
            v1 = [t for t in C.CONTRACT_TOPICS_V1 if t not in C.CONTRACT_TOPICS]
            raise BagError(f"recorder_node: not contract topics: {', '.join(unknown)} "
                           f"(known: {', '.join(C.CONTRACT_TOPICS)}; v1: {', '.join(v1)})")
        from rosgraph_msgs.msg import Clock

        self.pub_progress = self.create_publisher(Clock, C.RECORDER_PROGRESS, rn.PROGRESS_QOS)
        self.diag = rn.Diagnostics(self, "ieds/recorder_node", period_s=self.diag_period)
        self.diag.board.add(REC, hardware_id=str(Path(self.bag_path).absolute()))
        self._diag_prev = (time.monotonic(), 0, 0)   # (when, messages, write drops)
        self._last_msg_change = time.monotonic()
        self.m_progress = cdr.clock_layout().buffer()
        self.loop = rn.FastLoop(self)
        self.topics = {t: TopicState(t, t in _PROGRESS_TOPICS) for t in self.topic_names}
        self.writer: BagWriter | None = None
        self.progress = -1
        self.offered: dict[str, list[dict[str, Any]]] = {}

    # ---- startup ---------------------------------------------------------------------------
    def _pubs_of(self, topic: str) -> list[Any]:
        return list(self.get_publishers_info_by_topic(topic))

    def start(self) -> None:
        """Wait for the publishers, open the bag, subscribe, announce readiness."""
        log = self.get_logger()
        want = [t for t in self.expect if t in self.topics]

        def ready() -> bool:
            return all(self._pubs_of(t) for t in want)

        self.diag.board.update(REC, dg.OK, "waiting for publishers", state="waiting",
                               bag=self.bag_path, waiting_for=",".join(want))
        self.diag.publish_board(0)
        if want and not lockstep.wait_until(ready, self.ready_timeout, None, self.stop, 0.01):
            missing = [t for t in want if not self._pubs_of(t)]
            if self.stop:
                return
            log.warning(f"no publisher after {self.ready_timeout} s on: {', '.join(missing)}; "
                        f"recording anyway")
        qos_map = {}
        sub_qos = {}
        for t in self.topic_names:
            infos = self._pubs_of(t)
            spec = C.topic_spec(t)
            if infos:
                # DDS discovery does not carry the history depth: the contract's
                profs = [rn.spec_of(i.qos_profile) for i in infos]
                profs = [dataclasses.replace(p, depth=spec.qos.depth)
                         if p.depth <= 1 < spec.qos.depth else p for p in profs]
                self.offered[t] = [{k: v for k, v in p.as_dict().items() if k != "history"}
                                   for p in profs]
                qos_map[t] = [p.to_rosbags() for p in profs]
                rel = ("reliable" if all(p.reliability == "reliable" for p in profs)
                       else "best_effort")
            else:
                rel = spec.qos.reliability
            sub_qos[t] = rn.qos(rel, self.depth)
        custom = {"ieds.recorder": "recorder_node"}
        for kv in self.custom:
            if kv and "=" in kv:
                k, _, v = kv.partition("=")
                custom[k.strip()] = v.strip()
        self.writer = BagWriter(self.bag_path, self.topic_names, qos=qos_map,
                                storage=self.storage, flush_interval_s=self.flush_s,
                                custom_data=custom)
        for t, st in self.topics.items():
            cls = rn.msg_type(C.topic_spec(t).msgtype)
            st.sub = self.loop.subscribe(cls, t, self._handler(st), sub_qos[t])
        # a loop-rate topic only holds the progress back if someone publishes it
        for t, st in self.topics.items():
            st.loop_rate = st.loop_rate and bool(self._pubs_of(t))
        log.info(f"recording {len(self.topics)} topics to {self.bag_path}")
        self._publish_progress(0)

    def _handler(self, st: TopicState):  # noqa: ANN202 - closure
        writer = self.writer
        if writer is None:       # start() opens the bag before it subscribes
            raise BagError("recorder_node: a subscription before the bag is open")
        topic = st.name
        check_seq = topic not in _MULTI_PUBLISHER
        read_stamp = cdr.read_stamp_ns
        span = cdr.batch_span_ns
        is_batch = topic in _BATCHES

        def on_msg(data: bytes, info: dict | None) -> None:
            try:
                stamp = read_stamp(data)
            except Exception:  # noqa: BLE001 - too short: recorded at time 0, counted
                stamp = 0
            if stamp == st.last_stamp and data == st.last_data:
                st.repeats += 1        # a lockstep server re-sent an unanswered state: once
            else:
                writer.write_raw(topic, stamp, data)
                st.count += 1
                st.last_stamp, st.last_data = stamp, data
                end = stamp + span(data) if is_batch else stamp  # a batch: its samples' end
                if end > st.latest:
                    st.latest = end
            if check_seq and info is not None:
                seq = info.get("publication_sequence_number") or 0
                if seq:
                    if st.last_seq and seq > st.last_seq + 1:
                        st.lost += seq - st.last_seq - 1
                        if len(st.gaps) < 10:
                            st.gaps.append((st.last_seq, seq - st.last_seq - 1))
                    elif not st.last_seq and seq > 1 and st.count == 1:
                        st.lost += seq - 1     # joined late: the first messages are missing
                        st.gaps.append((0, seq - 1))
                    if not st.first_seq:
                        st.first_seq = seq
                    st.last_seq = seq

        return on_msg

    # ---- progress, diagnostics -------------------------------------------------------------
    def _current_progress(self) -> int:
        lat = [st.latest for st in self.topics.values() if st.loop_rate]
        return min(lat) if lat else max((st.latest for st in self.topics.values()), default=-1)

    def _publish_progress(self, stamp: int) -> None:
        m = self.m_progress
        m.set_stamp(max(0, stamp))
        self.pub_progress.publish(m.tobytes())

    def lost(self) -> dict[str, int]:
        return {t: st.lost for t, st in self.topics.items() if st.lost}

    def _stats(self) -> dict[str, Any]:
        w = self.writer
        return {"bag": self.bag_path, "messages": sum(s.count for s in self.topics.values()),
                "lost_in_transport": sum(s.lost for s in self.topics.values()),
                "write_dropped": w.dropped if w else 0,
                "progress_s": max(self.progress, 0) / NS}

    def _bag_bytes(self) -> int:
        """Bytes of the bag's files on disk (what the flushes have put there)."""
        try:
            return sum(e.stat().st_size for e in os.scandir(self.bag_path) if e.is_file())
        except OSError:
            return 0

    def _update_diagnostics(self, state: str = "writing") -> None:
        """The ``recorder`` component from the counters (at the diagnostics period, at once
        when a write is refused, and at close)."""
        w = self.writer
        st = self._stats()
        now = time.monotonic()
        t0, n0, d0 = self._diag_prev
        n, dropped = int(st["messages"]), int(st["write_dropped"])
        if n != n0:
            self._last_msg_change = now
        newest = max((s.latest for s in self.topics.values()), default=-1)
        reason = w.last_drop_reason if w else ""
        values = {**st, "state": state, "bytes": self._bag_bytes(),
                  "messages_per_s": (n - n0) / (now - t0) if now > t0 else 0.0,
                  "progress_lag_s": max(newest - max(self.progress, 0), 0) / NS,
                  "last_message_age_s": now - self._last_msg_change,
                  "last_drop_reason": reason}
        self._diag_prev = (now, n, dropped)
        lost = st["lost_in_transport"]
        if dropped > d0 and reason.startswith("cannot write"):
            level, msg = dg.ERROR, f"cannot write the bag: {reason}"
        elif lost or dropped:
            level, msg = dg.WARN, (f"messages lost: {lost} in transport, {dropped} writes "
                                   f"refused")
        else:
            level, msg = dg.OK, state
        if state == "closed":
            msg = "bag closed" + (f" ({lost} lost in transport, {dropped} writes refused)"
                                  if level else "")
            level = min(level, dg.WARN)
        self.diag.board.update(REC, level, msg, **values)

    # ---- run -------------------------------------------------------------------------------
    def run(self) -> int:
        self.start()
        if self.writer is None:
            return EXIT_OK
        loop = self.loop
        last_pub = 0.0
        last_sent = -1
        next_diag = time.monotonic() + self.diag_period
        idle_resend = 0.0
        writer = self.writer
        dropped = writer.dropped
        self._update_diagnostics()
        try:
            while not self.stop and rclpy_ok(context=self.context):
                n = loop.spin_once(rn.MAX_WAIT_NS)
                now = time.monotonic()
                prog = self._current_progress()
                if prog != last_sent and (n == 0 or now - last_pub >= self.progress_period):
                    self.progress = prog
                    self._publish_progress(prog)
                    last_sent, last_pub = prog, now
                elif n == 0 and now - idle_resend > 0.2:
                    idle_resend = now
                    self._publish_progress(last_sent)
                if now >= next_diag:
                    next_diag = now + self.diag_period
                    dropped = writer.dropped
                    self._update_diagnostics()
                    self.diag.spin(max(prog, 0), force=True)
                    loop.housekeeping(force=True)
                else:
                    if writer.dropped != dropped:
                        # the bag refused a write: published at once if the state changed
                        dropped = writer.dropped
                        self._update_diagnostics()
                        self.diag.spin(max(prog, 0))
                    loop.housekeeping()
                if n and self.take_interval:
                    time.sleep(self.take_interval)   # the next ones gather meanwhile
            # drain what has arrived, then close
            quiet_until = time.monotonic() + self.drain_s
            while time.monotonic() < quiet_until:
                if loop.spin_once(int(0.02 * NS)):
                    quiet_until = time.monotonic() + self.drain_s / 3
        finally:
            self._close()
        return EXIT_OK

    def _close(self) -> None:
        w = self.writer
        if w is None or w.closed:
            return
        summary = w.close()
        self.progress = self._current_progress()
        report = {
            "bag": str(summary.path), "messages": summary.total, "counts": summary.counts,
            "lost_in_transport": self.lost(), "write_dropped": summary.dropped,
            "gaps": {t: st.gaps for t, st in self.topics.items() if st.gaps},
            "repeats_not_written": {t: st.repeats for t, st in self.topics.items()
                                    if st.repeats},
            "write_dropped_by_topic": summary.dropped_by_topic,
            "last_drop_reason": summary.last_drop_reason,
            "offered_qos": self.offered,
            "start_ns": summary.start_ns, "end_ns": summary.end_ns,
        }
        try:
            (Path(self.bag_path) / "recorder.json").write_text(json.dumps(report, indent=2))
        except OSError as exc:
            self.get_logger().error(f"cannot write recorder.json: {exc}")
        lost = sum(self.lost().values())
        msg = (f"bag closed: {summary.total} messages in {summary.path}; lost in transport "
               f"{lost}, write dropped {summary.dropped}")
        (self.get_logger().warning if lost or summary.dropped else self.get_logger().info)(msg)
        print("IEDS_SUMMARY " + json.dumps({"node": "recorder_node", "messages": summary.total,
                                            "lost_in_transport": lost,
                                            "write_dropped": summary.dropped,
                                            "bag": str(summary.path)}), flush=True)
        try:
            self._publish_progress(self.progress)
            self._update_diagnostics("closed")
            self.diag.publish_board(max(self.progress, 0))
            # the closing status must reach the subscribers before the process exits
            rn.wait_all_acked([self.diag.pub], 1.0)
        except Exception:  # noqa: BLE001 - the context may be going down
            pass


def _cleanup(node: RecorderNode) -> None:
    node._close()
    node.loop.destroy()


def main(argv: list[str] | None = None) -> int:
    """Console script ``recorder_node`` (``--ros-args -p bag_path:=bags/NAME``)."""
    return rn.run_node_main("recorder_node", RecorderNode, argv,
                            [(BagError, "error", EXIT_PARAMS)], cleanup=_cleanup)


if __name__ == "__main__":
    sys.exit(main())

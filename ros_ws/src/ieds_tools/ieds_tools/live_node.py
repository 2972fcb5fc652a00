"""rclpy live-view node: the contract topics to a Foxglove WebSocket server, in a process of
its own (``ieds launch … --live``, ``ieds replay BAG --live``; :mod:`ieds_tools.live`).

- On demand: a topic is subscribed only while a Foxglove client subscribes to its channel
  (:class:`ieds_tools.live.server.LiveServer`), and unsubscribed when the last one leaves;
  ``--all`` subscribes every topic from the start (a replay: the player then sees a
  subscriber on each of its topics before it plays).
- Subscriptions are raw (the CDR bytes go to Foxglove as they came) and best effort with a
  deep queue: a best-effort reader never makes a reliable writer wait, so the plant's and the
  bridge's loops see no back-pressure from the viewer; Foxglove gets the receive time as log
  time.
- The process lowers its own priority (``nice`` +10) and takes no real-time priority or CPU
  pin (the launcher's ``IEDS_RT_PRIORITY`` / ``IEDS_CPU_AFFINITY`` are not passed on), so it
  only uses what the loop leaves.
- Control on stdin, one JSON object per line: ``{"status": TEXT, "level": "info"}`` shows the
  run's state; end of input stops the node (the parent is gone).
- Events on stdout: ``IEDS_LIVE {"event": "listening", "port": P, "url": ...}``, a Foxglove
  client's ``{"event": "client_subscribed", "topic": T}`` / ``client_left``, the ROS side's
  ``subscribed`` / ``unsubscribed``, and ``matched`` once a subscription has matched a
  publisher (the reader's side of the match: a best-effort reader drops what a writer sent
  before it, so a replay waits for this, not only for its own publishers' match); at exit
  ``IEDS_SUMMARY`` with the messages forwarded per topic.
"""
from __future__ import annotations

import argparse
import json
import os
import queue
import sys
import threading
import time
from collections.abc import Sequence
from typing import Any

from rclpy.node import Node

from ieds_common import node as rn
from ieds_tools.errors import LiveError
from ieds_tools.live.server import DEFAULT_PORT, LiveServer, parse_topics

#: Best-effort keep-last depth of a live subscription (a burst of a fast replay fits).
QUEUE_DEPTH = 1000
#: Niceness added to the process.
NICE = 10
#: How often unmatched subscriptions are checked for a publisher [ns].
MATCH_CHECK_NS = 10_000_000


def event(kind: str, **fields: Any) -> None:
    """One ``IEDS_LIVE`` line on stdout."""
    print("IEDS_LIVE " + json.dumps({"event": kind, **fields}), flush=True)


class LiveNode(rn.FastLogging, Node):
    """The live-view node (module docstring)."""

    def __init__(self, stop: rn.StopFlag, port: int, topics: Sequence[str] | None,
                 name: str, subscribe_all: bool = False) -> None:
        super().__init__("ieds_live", start_parameter_services=False)
        self.stop = stop
        self.topics = parse_topics(topics)
        self.requests: queue.Queue[tuple[str, Any]] = queue.Queue()
        self.server = LiveServer(port, name=name, topics=self.topics,
                                 on_first_subscriber=lambda t: self.requests.put(("client", t)),
                                 on_last_unsubscribed=lambda t: self.requests.put(("left", t)))
        self.loop = rn.FastLoop(self)
        self.subs: dict[str, Any] = {}
        self.forwarded: dict[str, int] = {t: 0 for t in self.topics}
        self.matched: set[str] = set()
        self._next_match_check = 0
        self.eof = False
        self.keep = subscribe_all
        for t in self.topics if subscribe_all else ():
            self._serve("sub", t)
        threading.Thread(target=self._read_stdin, name="ieds-live-stdin", daemon=True).start()
        event("listening", port=self.server.port, url=self.server.url,
              topics=list(self.topics))

    def _read_stdin(self) -> None:
        for line in sys.stdin:
            line = line.strip()
            if not line:
                continue
            try:
                cmd = json.loads(line)
            except ValueError:
                self.get_logger().warning(f"live: ignoring a control line that is not JSON: "
                                          f"{line[:80]!r}")
                continue
            if isinstance(cmd, dict) and "status" in cmd:
                self.requests.put(("status", cmd))
        self.requests.put(("eof", None))

    def _handler(self, topic: str) -> Any:
        publish = self.server.channels[topic].log
        counts = self.forwarded

        def handle(data: bytes, info: Any) -> None:
            publish(data, log_time=time.time_ns())
            counts[topic] += 1

        return handle

    def _serve(self, kind: str, arg: Any) -> None:
        if kind in ("client", "left"):
            event("client_subscribed" if kind == "client" else "client_left", topic=arg)
            self._serve("sub" if kind == "client" else "unsub", arg)
        elif kind == "sub" and arg not in self.subs:
            cls = rn.msg_type(self.topics[arg])
            self.subs[arg] = self.loop.subscribe(cls, arg, self._handler(arg),
                                                 rn.qos("best_effort", QUEUE_DEPTH))
            event("subscribed", topic=arg)
        elif kind == "unsub" and arg in self.subs and not self.keep:
            sub = self.subs.pop(arg)
            self.matched.discard(arg)
            self.loop.remove(sub)
            self.destroy_subscription(sub)
            event("unsubscribed", topic=arg)
        elif kind == "status":
            level = str(arg.get("level", "info"))
            try:
                self.server.status(str(arg["status"]), level)
            except LiveError as exc:
                self.get_logger().warning(f"live: {exc}")
        elif kind == "eof":
            self.eof = True

    def _check_matched(self) -> None:
        """``matched`` once per subscription that has matched a publisher (every
        :data:`MATCH_CHECK_NS` while one has not)."""
        now = time.monotonic_ns()
        if len(self.matched) == len(self.subs) or now < self._next_match_check:
            return
        self._next_match_check = now + MATCH_CHECK_NS
        for topic, sub in self.subs.items():
            if topic not in self.matched and sub.get_publisher_count() > 0:
                self.matched.add(topic)
                event("matched", topic=topic)

    def run(self) -> int:
        while not self.stop and not self.eof:
            self.loop.spin_once(MATCH_CHECK_NS if len(self.matched) < len(self.subs)
                                else 20_000_000)
            self._check_matched()
            while True:
                try:
                    kind, arg = self.requests.get_nowait()
                except queue.Empty:
                    break
                self._serve(kind, arg)
        return 0

    def close(self) -> None:
        self.server.stop()
        print("IEDS_SUMMARY " + json.dumps({"node": "live_node", "forwarded": self.forwarded,
                                            "port": self.server.port}), flush=True)


def main(argv: Sequence[str] | None = None) -> int:
    """``python -m ieds_tools.live_node [--port P] [--topics T ...] [--name N] [--all]``."""
    p = argparse.ArgumentParser(prog="live_node", description=__doc__.splitlines()[0])
    p.add_argument("--port", type=int, default=DEFAULT_PORT,
                   help=f"WebSocket port on 127.0.0.1 (default {DEFAULT_PORT}; 0: any free)")
    p.add_argument("--topics", nargs="+", default=None, help="contract topics to serve "
                                                             "(default: all)")
    p.add_argument("--name", default="ieds", help="server name shown in Foxglove")
    p.add_argument("--all", action="store_true",
                   help="subscribe every topic from the start (default: on demand)")
    args, ros_args = p.parse_known_args(argv)
    for var in ("IEDS_RT_PRIORITY", "IEDS_CPU_AFFINITY"):
        os.environ.pop(var, None)
    try:
        os.nice(NICE)
    except OSError:
        pass

    def cleanup(node: Node) -> None:
        if isinstance(node, LiveNode):
            node.close()
            node.loop.destroy()

    return rn.run_node_main(
        "live_node", lambda stop: LiveNode(stop, args.port, args.topics, args.name, args.all),
        ["live_node", *ros_args], [(LiveError, "live view", 1)], cleanup=cleanup)


if __name__ == "__main__":
    sys.exit(main())

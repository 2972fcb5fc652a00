"""The live view's Foxglove WebSocket server (the ``foxglove-sdk`` package), ROS-free.

One channel per contract topic (:data:`ieds_common.contract.CONTRACT_TOPICS`, /diagnostics
included), each with its ROS 2 message definition as the schema (``ros2msg``, the text rosbag2
writes into MCAP: :meth:`rosbags` ``generate_msgdef(..., ros_version=2)``) and CDR payloads
(``cdr``), so Foxglove's plot, raw-message and diagnostics panels decode them as they decode a
ROS 2 bag. The payloads are the CDR bytes as they came from DDS, never re-encoded.

Subscriptions are on demand: :class:`LiveServer` calls ``on_first_subscriber(topic)`` when the
first client subscribes to a channel and ``on_last_unsubscribed(topic)`` when the last one
leaves, so a topic nobody looks at costs nothing. The run's state (``running``, the verdict) is
a status message (id :data:`STATUS_ID`), sent again to every client that subscribes.

The server binds 127.0.0.1 only (every server of the suite stays on the machine).
"""
from __future__ import annotations

import threading
from collections.abc import Callable, Sequence
from typing import Any

from ieds_common.contract import CONTRACT_TOPICS, CONTRACT_TOPICS_V1
from ieds_tools.errors import LiveError

HOST = "127.0.0.1"
#: Foxglove's default WebSocket port.
DEFAULT_PORT = 8765
#: Id of the run's status message (replaced, not stacked, when the state changes).
STATUS_ID = "ieds.run"
LEVELS = ("info", "warning", "error")


def ros2msg_schema(msgtype: str) -> bytes:
    """The ROS 2 message definition of ``msgtype`` with its dependencies, as rosbag2 stores it
    in MCAP (schema encoding ``ros2msg``)."""
    from ieds_tools.bags.topics import TYPESTORE

    text, _ = TYPESTORE.generate_msgdef(msgtype, ros_version=2)
    return text.encode()


def live_topics() -> dict[str, str]:
    """Topic -> ROS type of every channel the live view serves: the contract's table (v2),
    then the v1 topics an older bag replays (``ieds replay OLD_BAG --live``)."""
    out = {name: spec.msgtype for name, spec in CONTRACT_TOPICS.items()}
    for name, spec in CONTRACT_TOPICS_V1.items():
        out.setdefault(name, spec.msgtype)
    return out


class LiveServer:
    """A Foxglove WebSocket server with one ``ros2msg``/``cdr`` channel per topic.

    Args:
        port: TCP port on 127.0.0.1 (0: any free port; :attr:`port` says which).
        name: the server's name shown by Foxglove.
        topics: topic -> ROS type (default :func:`live_topics`).
        on_first_subscriber: called with a topic when its first client subscribes (from the
            server's thread: hand the work to your own loop).
        on_last_unsubscribed: called with a topic when its last client left.

    Raises:
        LiveError: the port is taken or the server cannot start.
    """

    def __init__(self, port: int = DEFAULT_PORT, *, name: str = "ieds",
                 topics: dict[str, str] | None = None,
                 on_first_subscriber: Callable[[str], None] | None = None,
                 on_last_unsubscribed: Callable[[str], None] | None = None) -> None:
        import foxglove

        if not 0 <= int(port) <= 65535:
            raise LiveError(f"live view port must be 0-65535, got {port}")
        self._fg = foxglove
        self._ctx = foxglove.Context()
        self._lock = threading.Lock()
        self._subscribers: dict[str, int] = {}
        self._first = on_first_subscriber
        self._last = on_last_unsubscribed
        self._status: tuple[str, str] | None = None
        self.channels: dict[str, Any] = {}
        for topic, msgtype in (topics or live_topics()).items():
            schema = foxglove.Schema(name=msgtype, encoding="ros2msg",
                                     data=ros2msg_schema(msgtype))
            self.channels[topic] = foxglove.Channel(topic, schema=schema,
                                                    message_encoding="cdr",
                                                    context=self._ctx)
        try:
            listener: Any = self      # implements the listener's subscribe callbacks
            self._server = foxglove.start_server(name=name, host=HOST, port=int(port),
                                                 server_listener=listener, context=self._ctx)
        except Exception as exc:  # noqa: BLE001 - the SDK raises its own types
            raise LiveError(f"cannot start the Foxglove server on {HOST}:{port}: "
                            f"{exc}") from None

    @property
    def port(self) -> int:
        return int(self._server.port)

    @property
    def url(self) -> str:
        return f"ws://{HOST}:{self.port}"

    # --- foxglove.websocket.ServerListener ---
    def on_subscribe(self, client: Any, channel: Any) -> None:
        topic = str(channel.topic)
        with self._lock:
            n = self._subscribers.get(topic, 0) + 1
            self._subscribers[topic] = n
            status = self._status
        if n == 1 and self._first is not None:
            self._first(topic)
        if status is not None:
            self._publish_status(*status)

    def on_unsubscribe(self, client: Any, channel: Any) -> None:
        topic = str(channel.topic)
        with self._lock:
            n = max(0, self._subscribers.get(topic, 0) - 1)
            self._subscribers[topic] = n
        if n == 0 and self._last is not None:
            self._last(topic)

    # --- data and status ---
    def subscribed(self) -> list[str]:
        """Topics with at least one client."""
        with self._lock:
            return sorted(t for t, n in self._subscribers.items() if n > 0)

    def publish(self, topic: str, data: bytes, log_time_ns: int | None = None) -> None:
        """Send CDR bytes of ``topic`` to its subscribed clients."""
        self.channels[topic].log(data, log_time=log_time_ns)

    def status(self, message: str, level: str = "info") -> None:
        """Show the run's state (``info``, ``warning`` or ``error``) to every client, now and
        to each client that subscribes later."""
        if level not in LEVELS:
            raise LiveError(f"status level {level!r} must be one of {', '.join(LEVELS)}")
        with self._lock:
            self._status = (message, level)
        self._publish_status(message, level)

    def _publish_status(self, message: str, level: str) -> None:
        lv = self._fg.StatusLevel
        self._server.publish_status(message, {"info": lv.Info, "warning": lv.Warning,
                                              "error": lv.Error}[level], id=STATUS_ID)

    def stop(self) -> None:
        self._server.stop()


def parse_topics(names: Sequence[str] | None) -> dict[str, str]:
    """The live topics restricted to ``names`` (``None``: all).

    Raises:
        LiveError: a name that is not a contract topic.
    """
    every = live_topics()
    if not names:
        return every
    bad = [n for n in names if n not in every]
    if bad:
        raise LiveError(f"not contract topics: {', '.join(bad)} (known: {', '.join(every)})")
    return {n: every[n] for n in names}

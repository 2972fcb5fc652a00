"""Write rosbag2 directories (metadata.yaml + MCAP) with ``rosbags``.

:class:`BagWriter` records message definitions, RIHS01 type hashes and the offered QoS profiles
of every topic (so ``ros2 bag``, Foxglove and PlotJuggler read the bag), counts messages per
topic, counts what it could not write (``dropped``) instead of raising into a subscription
callback, flushes the current MCAP chunk to disk every ``flush_interval_s`` of wall time (a killed
recorder loses at most that, and :mod:`ieds_tools.bags.recover` finds the rest), and
closes idempotently. The ROS recorder node passes the CDR bytes of ``raw=True`` subscriptions
straight through :meth:`BagWriter.write_raw`.

Thread safety: one lock serialises writes and close; a close requested from a signal handler while
a write holds the lock is carried out by that write when it finishes
(:func:`install_signal_close`), so a signal never closes the file in the middle of a record.
"""
from __future__ import annotations

import contextlib
import json
import os
import signal
import threading
import time
from collections.abc import Callable, Iterable, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path

from rosbags.interfaces import Qos
from rosbags.rosbag2 import StoragePlugin, Writer, WriterError

from ieds_common.contract import CONTRACT_KEY, CONTRACT_VERSION, V2_ONLY_TOPICS
from ieds_common.paramfile import load_yaml
from ieds_tools.bags.topics import (
    CONTRACT_TOPICS,
    TYPESTORE,
    TopicSpec,
    serialize,
    topic_spec,
)
from ieds_tools.errors import BagError

__all__ = ["BagWriter", "WriteSummary", "install_signal_close"]

ROSBAG2_VERSION = 9  # rosbag2 metadata version of ROS 2 Jazzy


@dataclass(frozen=True)
class WriteSummary:
    """What a closed :class:`BagWriter` wrote."""

    path: Path
    counts: dict[str, int]
    dropped: int
    dropped_by_topic: dict[str, int]
    last_drop_reason: str
    start_ns: int | None
    end_ns: int | None

    @property
    def total(self) -> int:
        return sum(self.counts.values())


class BagWriter:
    """A rosbag2 MCAP bag being written.

    ``topics``: contract topic names and/or :class:`TopicSpec` rows (default: every contract
    topic). ``qos``: per-topic offered QoS overriding the contract's (a ``Qos`` or a list, e.g.
    what the recorder saw the publishers offer). ``strict``: raise :class:`BagError` on a write
    that cannot be done instead of counting it in ``dropped``. ``storage``: ``"mcap"`` (default)
    or ``"sqlite3"``. ``custom_data`` goes into metadata.yaml; the writer adds
    ``ieds.contract: 2`` when a topic only contract v2 has is registered (unless
    ``custom_data`` names the version) and ``ieds.dropped`` (JSON per topic) at close.
    """

    def __init__(
        self,
        path: str | os.PathLike[str],
        topics: Iterable[str | TopicSpec] | None = None,
        *,
        qos: Mapping[str, Qos | Sequence[Qos]] | None = None,
        storage: str = "mcap",
        flush_interval_s: float | None = 1.0,
        strict: bool = False,
        custom_data: Mapping[str, str] | None = None,
    ) -> None:
        self.path = Path(path)
        self.strict = strict
        self.flush_interval_s = flush_interval_s
        self.counts: dict[str, int] = {}
        self.dropped = 0
        self.dropped_by_topic: dict[str, int] = {}
        self.last_drop_reason = ""
        self.start_ns: int | None = None
        self.end_ns: int | None = None
        # reentrant: a signal handler that interrupts this thread just after it took the lock
        # (or just before it gives it back) can close at once, where a plain lock made
        # request_close wait its 5 s out and give up (the record is not begun, or complete)
        self._lock = threading.RLock()
        self._close_requested = False
        self._after_close: Callable[[], None] | None = None
        self._owner: int | None = None
        self._closed = False
        self._summary: WriteSummary | None = None
        self._specs: dict[str, TopicSpec] = {}
        self._connections: dict[str, object] = {}
        self._qos = dict(qos or {})
        plugin = {"mcap": StoragePlugin.MCAP, "sqlite3": StoragePlugin.SQLITE3}.get(storage)
        if plugin is None:
            raise BagError(f"storage must be 'mcap' or 'sqlite3', got {storage!r}")
        if self.path.exists():
            raise BagError(f"bag {self.path} exists already; not overwriting")
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self._writer = Writer(self.path, version=ROSBAG2_VERSION, storage_plugin=plugin)
        self._version_given = CONTRACT_KEY in (custom_data or {})
        for key, value in (custom_data or {}).items():
            self._writer.set_custom_data(str(key), str(value))
        try:
            self._writer.open()
        except WriterError as exc:
            raise BagError(f"cannot create bag {self.path}: {exc}") from exc
        self._last_flush = time.monotonic()
        for t in CONTRACT_TOPICS.values() if topics is None else topics:
            self.add_topic(t)

    # --- topics ---------------------------------------------------------------------------------

    def add_topic(
        self, topic: str | TopicSpec, msgtype: str | None = None,
        qos: Qos | Sequence[Qos] | None = None,
    ) -> None:
        """Register a topic (a contract name, a :class:`TopicSpec`, or a name plus ``msgtype``)."""
        spec = topic if isinstance(topic, TopicSpec) else topic_spec(topic, msgtype)
        if spec.name in self._specs:
            raise BagError(f"topic {spec.name} added twice to bag {self.path}")
        if spec.msgtype not in TYPESTORE.types:
            raise BagError(f"topic {spec.name}: type {spec.msgtype} unknown to the typestore")
        profiles = qos if qos is not None else self._qos.get(spec.name, spec.qos.to_rosbags())
        if isinstance(profiles, Qos):
            profiles = [profiles]
        with self._locked():
            if self._closed:
                raise BagError(f"bag {self.path} is closed")
            conn = self._writer.add_connection(
                spec.name, spec.msgtype, typestore=TYPESTORE,
                offered_qos_profiles=list(profiles),
            )
            self._specs[spec.name] = spec
            if spec.name in V2_ONLY_TOPICS and not self._version_given:
                self._writer.set_custom_data(CONTRACT_KEY, str(CONTRACT_VERSION))
                self._version_given = True
            self._connections[spec.name] = conn
            self.counts[spec.name] = 0

    @property
    def topics(self) -> dict[str, TopicSpec]:
        return dict(self._specs)

    # --- writing --------------------------------------------------------------------------------

    @contextlib.contextmanager
    def _locked(self):  # noqa: ANN202 - context manager
        with self._lock:
            self._owner = threading.get_ident()
            try:
                yield
            finally:
                self._owner = None

    def _drop(self, topic: str, reason: str) -> bool:
        self.dropped += 1
        self.dropped_by_topic[topic] = self.dropped_by_topic.get(topic, 0) + 1
        self.last_drop_reason = reason
        if self.strict:
            raise BagError(reason)
        return False

    def write_raw(self, topic: str, stamp_ns: int, data: bytes | memoryview) -> bool:
        """Write one CDR-serialized message; True if written, False if dropped (counted)."""
        with self._locked():
            ok = self._write_locked(topic, stamp_ns, data)
        if self._close_requested:
            self._deferred_close()
        return ok

    def _deferred_close(self) -> None:
        self.close()
        after, self._after_close = self._after_close, None
        if after is not None:
            after()

    def _write_locked(self, topic: str, stamp_ns: int, data: bytes | memoryview) -> bool:
        if self._closed:
            return self._drop(topic, f"write to {topic} after bag {self.path} was closed")
        conn = self._connections.get(topic)
        if conn is None:
            return self._drop(topic, f"topic {topic} was not added to bag {self.path}")
        stamp_ns = int(stamp_ns)
        if stamp_ns < 0:
            return self._drop(topic, f"negative stamp {stamp_ns} on {topic}")
        try:
            self._writer.write(conn, stamp_ns, data)
        except (WriterError, OSError, ValueError) as exc:
            return self._drop(topic, f"cannot write {topic} to {self.path}: {exc}")
        self.counts[topic] += 1
        if self.start_ns is None or stamp_ns < self.start_ns:
            self.start_ns = stamp_ns
        if self.end_ns is None or stamp_ns > self.end_ns:
            self.end_ns = stamp_ns
        if self.flush_interval_s is not None:
            now = time.monotonic()
            if now - self._last_flush >= self.flush_interval_s:
                self._flush_locked()
                self._last_flush = now
        return True

    def write(self, topic: str, stamp_ns: int, msg: object) -> bool:
        """Serialize a typestore message (see :mod:`.topics` builders) and write it."""
        spec = self._specs.get(topic)
        if spec is None:
            with self._locked():
                return self._drop(topic, f"topic {topic} was not added to bag {self.path}")
        if getattr(msg, "__msgtype__", None) != spec.msgtype:
            with self._locked():
                return self._drop(
                    topic,
                    f"{topic} takes {spec.msgtype}, got {getattr(msg, '__msgtype__', type(msg))}",
                )
        try:
            data = serialize(msg, spec.msgtype)
        except Exception as exc:  # noqa: BLE001 - any serializer failure is a dropped message
            with self._locked():
                return self._drop(topic, f"cannot serialize {topic}: {exc}")
        return self.write_raw(topic, stamp_ns, data)

    def write_many_raw(
        self, items: Iterable[tuple[str, int, bytes | memoryview]]
    ) -> int:
        """Write ``(topic, stamp_ns, data)`` items under one lock acquisition (in the given
        order); returns how many were written, the rest are counted in ``dropped``."""
        n = 0
        with self._locked():
            for topic, st, data in items:
                n += self._write_locked(topic, st, data)
        if self._close_requested:
            self._deferred_close()
        return n

    def _flush_locked(self) -> None:
        # rosbags' MCAP writer keeps the current chunk in memory until it reaches 1 MiB; close it
        # early so the bytes are on disk (private API of rosbags 0.11: guarded).
        storage = getattr(self._writer, "storage", None)
        chunk = getattr(storage, "chunk", None)
        if chunk is not None and hasattr(storage, "close_chunk") and chunk.bio.tell():
            storage.close_chunk()
        bio = getattr(storage, "bio", None)
        if bio is not None and hasattr(bio, "flush"):
            bio.flush()

    def flush(self) -> None:
        """Put everything written so far on disk (closes the current MCAP chunk)."""
        with self._locked():
            if not self._closed:
                self._flush_locked()

    # --- closing --------------------------------------------------------------------------------

    @property
    def closed(self) -> bool:
        return self._closed

    def request_close(self, after: Callable[[], None] | None = None) -> None:
        """Close as soon as no record is half-written, then call ``after`` (if given).

        Safe in a signal handler: if the interrupted code of this very thread holds the write
        lock, the close (and ``after``) is carried out by that write when it returns; if another
        thread holds it, this waits for it (at most 5 s)."""
        self._close_requested = True
        if self._owner == threading.get_ident():
            self._after_close = after
            return
        if self._lock.acquire(timeout=5.0):
            try:
                self._close_locked()
            finally:
                self._lock.release()
        if after is not None:
            after()

    def close(self) -> WriteSummary:
        """Write the MCAP summary and metadata.yaml; idempotent. Returns the summary."""
        with self._locked():
            self._close_locked()
        assert self._summary is not None
        return self._summary

    def _close_locked(self) -> None:
        if self._closed:
            return
        self._closed = True
        if self.dropped:
            self._writer.set_custom_data("ieds.dropped", json.dumps(self.dropped_by_topic))
            self._writer.set_custom_data("ieds.last_drop_reason", self.last_drop_reason)
        try:
            self._writer.close()
        except Exception as exc:
            with contextlib.suppress(Exception):
                self._writer.abort()
            raise BagError(f"cannot close bag {self.path}: {exc}") from exc
        finally:
            self._summary = self.summary()

    def summary(self) -> WriteSummary:
        return WriteSummary(
            self.path, dict(self.counts), self.dropped, dict(self.dropped_by_topic),
            self.last_drop_reason, self.start_ns, self.end_ns,
        )

    def __enter__(self) -> BagWriter:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def __del__(self) -> None:  # a forgotten writer still leaves a complete bag
        with contextlib.suppress(Exception):
            if not self._closed:
                self.close()


def _raise_keyboard_interrupt() -> None:
    raise KeyboardInterrupt


def install_signal_close(
    writer: BagWriter,
    signals: Sequence[int] = (signal.SIGINT, signal.SIGTERM),
    then: Callable[[int], None] | None = None,
) -> Callable[[], None]:
    """Close ``writer`` when one of ``signals`` arrives, then continue as before.

    After closing, the previous handler runs (a Python handler is called; the default action of
    SIGINT raises KeyboardInterrupt; the default of SIGTERM terminates the process with that
    signal) unless ``then(signum)`` is given, which replaces that step. A signal this process
    ignores (``SIG_IGN``, e.g. SIGINT inherited as ignored by a program started in the
    background of a non-interactive shell) stays ignored: it neither stops the program nor
    closes the bag (closing it while the program goes on writing would drop every later
    message). Must be called from the main thread. Returns a function that restores the
    previous handlers.

    With rclpy: ``rclpy.init()`` installs its SIGINT/SIGTERM handlers in C (Python still sees the
    defaults), and ``signal.signal`` here replaces them. So either init rclpy with
    ``signal_handler_options=SignalHandlerOptions.NO`` and pass ``then=lambda s:
    rclpy.try_shutdown()``, spinning with a timeout (``spin_once(timeout_sec=0.1)``) so the
    Python handler gets to run; or keep rclpy's handlers and call ``writer.close()`` in the
    node's shutdown path (``close`` is idempotent).
    """
    if threading.current_thread() is not threading.main_thread():
        raise BagError("install_signal_close must be called from the main thread")
    previous = {s: signal.getsignal(s) for s in signals}
    previous = {s: h for s, h in previous.items() if h != signal.SIG_IGN}

    def restore() -> None:
        for s, h in previous.items():
            # None: the previous handler was installed from C (e.g. by rclpy); use the default
            signal.signal(s, h if h is not None else signal.SIG_DFL)

    def handler(signum: int, frame: object) -> None:
        if then is not None:
            writer.request_close(lambda: then(signum))
            return
        prev = previous.get(signum)
        if callable(prev):
            writer.request_close(lambda: prev(signum, frame))
        elif signum == signal.SIGINT:
            writer.request_close(_raise_keyboard_interrupt)
        else:  # SIG_DFL: terminate with the signal, as without the handler

            def terminate() -> None:
                restore()
                os.kill(os.getpid(), signum)

            writer.request_close(terminate)

    for s in previous:
        signal.signal(s, handler)
    return restore


def update_custom_data(bag_dir: str | Path, entries: Mapping[str, str]) -> None:
    """Add or replace ``custom_data`` entries in a closed bag's metadata.yaml (atomically).

    Used for facts known only after the recorder closed the bag (the run's verdict).

    Raises:
        BagError: the bag has no readable metadata.yaml (names the path).
    """
    import tempfile

    import yaml

    meta = Path(bag_dir) / "metadata.yaml"
    try:
        data = load_yaml(meta.read_text())
        info = data["rosbag2_bagfile_information"]
    except (OSError, yaml.YAMLError, KeyError, TypeError) as exc:
        raise BagError(f"{meta}: cannot update custom_data ({exc})") from None
    custom = dict(info.get("custom_data") or {})
    custom.update({str(k): str(v) for k, v in entries.items()})
    info["custom_data"] = custom
    fd, tmp = tempfile.mkstemp(prefix=".metadata.", suffix=".yaml", dir=meta.parent)
    try:
        with os.fdopen(fd, "w") as fh:
            yaml.safe_dump(data, fh, sort_keys=False)
        os.replace(tmp, meta)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise

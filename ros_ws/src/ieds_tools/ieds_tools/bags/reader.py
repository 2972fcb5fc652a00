"""Read bags that we or other tools wrote, streaming, in time order.

:class:`BagReader` opens

- a rosbag2 directory (metadata.yaml + MCAP or sqlite3 storage, e.g. from ``ros2 bag record``),
- a bare ``.mcap`` file without metadata.yaml (Foxglove, ``mcap`` CLI, mcap-ros2-support),
- a bare ``.db3`` file,

through ``rosbags`` (:class:`rosbags.highlevel.AnyReader`, which reads chunk by chunk as the
time-ordered merge reaches it: memory stays at a few chunks). A bag cut off mid-write is detected
first (:func:`ieds_tools.bags.recover.inspect_bag`): it raises
:class:`~ieds_bench_bridge.errors.BagTruncatedError` saying what was lost, unless
``recover=True``, in which case the readable part is read by the tolerant sequential scanner and
:attr:`BagReader.health` says what is missing. Bare MCAP files with a profile other than ``ros2``
are read by the scanner too.

Topics: :attr:`BagReader.topics` lists name, type, count and offered QoS; :meth:`BagReader.require`
raises :class:`~ieds_bench_bridge.errors.MissingTopicError` naming what is missing and what the bag
has; extra topics are simply not read. :attr:`BagReader.contract_version` is the interface
contract the bag was recorded in (``ieds.contract`` in its metadata; none: v1); a v1 per-period
topic asked of a v2 bag is there when its v2 message is (``/ieds/state``, ``/ieds/command``:
:func:`ieds_tools.bags.signals.read_topics` reads the v1 signals from them).
"""
from __future__ import annotations

import heapq
import os
import struct
import warnings
from collections.abc import Iterable, Iterator
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
from rosbags.highlevel import AnyReader, AnyReaderError
from rosbags.interfaces import Qos
from rosbags.rosbag2.metadata import parse_qos
from rosbags.typesys import Stores, get_types_from_idl, get_types_from_msg, get_typestore

from ieds_common.contract import (
    CONTRACT_KEY,
    V1_TOPIC_IN_V2,
    V2_ONLY_TOPICS,
    bag_contract_version,
)
from ieds_common.errors import ContractError
from ieds_tools.bags.recover import BagHealth, McapScanner, bag_files, inspect_bag
from ieds_tools.bags.topics import TYPESTORE, decode_cdr
from ieds_tools.errors import BagError, BagTruncatedError, MissingTopicError

__all__ = ["BagMessage", "BagReader", "RawBlock", "TopicInfo", "open_bag"]


@dataclass(frozen=True)
class TopicInfo:
    """One topic of a bag."""

    name: str
    msgtype: str
    count: int
    qos: tuple[Qos, ...] = ()
    msgdef: str = ""
    msgdef_format: str = "ros2msg"  # "ros2msg" | "ros2idl" | ""


@dataclass
class BagMessage:
    """One message: topic, bag (log) time [ns], ROS type, CDR bytes; :meth:`decode` on demand."""

    topic: str
    log_ns: int
    msgtype: str
    data: bytes | memoryview
    _reader: BagReader | None = field(default=None, repr=False)

    def decode(self) -> object:
        """The typestore message (fields as in ROS: ``msg.header.stamp``, ``msg.position``...)."""
        ts = self._reader.typestore if self._reader is not None else TYPESTORE
        return decode_cdr(self.data, self.msgtype, ts)


@dataclass
class RawBlock:
    """Many messages of one topic at once, undecoded: either ``rows`` (an ``(n, L)`` uint8 array
    when every message has the same length L) or ``datas`` (a list of bytes)."""

    topic: str
    msgtype: str
    log_ns: np.ndarray
    rows: np.ndarray | None = None
    datas: list[bytes] | None = None

    def __len__(self) -> int:
        return int(self.log_ns.size)

    def as_bytes(self) -> list[bytes]:
        if self.datas is not None:
            return self.datas
        assert self.rows is not None
        return [r.tobytes() for r in self.rows]


def _typestore_from_defs(defs: Iterable[tuple[str, str, str]]) -> object:
    """A typestore of the definitions a bag carries (falls back to ROS 2 Jazzy's)."""
    ts = get_typestore(Stores.ROS2_JAZZY)
    for msgtype, fmt, text in defs:
        if not text:
            continue
        try:
            if fmt == "ros2msg":
                ts.register(get_types_from_msg(text, msgtype))
            elif fmt in ("ros2idl", "omgidl"):
                sep = "=" * 80 + "\n"
                chunks = text.split(sep)[1:] if text.startswith(sep + "IDL: ") else [text]
                for c in chunks:
                    body = c.split("\n", 1)[1] if c.startswith("IDL:") else c
                    ts.register(get_types_from_idl(body))
        except Exception:  # noqa: BLE001 - keep the Jazzy definition of a type we cannot parse
            continue
    return ts


class BagReader:
    """A bag opened for reading (a context manager; :meth:`close` is idempotent).

    ``recover``: read the readable part of an incomplete bag instead of raising
    :class:`BagTruncatedError`; :attr:`health` then describes the loss and a ``UserWarning``
    repeats it once, so nothing is truncated silently.
    """

    def __init__(self, path: str | os.PathLike[str], *, recover: bool = False) -> None:
        self.path = Path(path)
        self.recover = recover
        storage, files, meta = bag_files(self.path)
        self.storage = storage
        self.files = files
        self.metadata = meta
        self.custom_data: dict[str, str] = dict((meta or {}).get("custom_data") or {})
        self.health: BagHealth | None = None
        self._any: AnyReader | None = None
        self._scan = False
        self.typestore: object = TYPESTORE
        self._topics: dict[str, TopicInfo] = {}
        self.start_ns: int | None = None
        self.end_ns: int | None = None  # stamp of the last message (inclusive)
        self._open()

    # --- opening --------------------------------------------------------------------------------

    def _needs_scan(self) -> bool:
        from ieds_tools.bags.recover import mcap_is_complete

        if any(not f.exists() for f in self.files):
            return True
        if self.storage == "sqlite3":
            return self.path.is_dir() and self.metadata is None
        if self.path.is_dir() and self.metadata is None:
            return True
        return not all(mcap_is_complete(f) for f in self.files)

    def _open(self) -> None:
        if self._needs_scan():
            health = inspect_bag(self.path)
            self.health = health
            if not health.complete:
                if not self.recover:
                    raise BagTruncatedError(
                        health.describe() + " Open it with BagReader(path, recover=True) to "
                        "read what is readable, or write a repaired copy with "
                        "ieds_tools.bags.recover.repair_bag(path, out).",
                        health,
                    )
                warnings.warn(health.describe(), UserWarning, stacklevel=3)
            if self.storage == "sqlite3":
                self._open_anyreader([f for f in self.files if f.exists()][0])
            else:
                self._open_scan()
            return
        target = self.path
        try:
            self._open_anyreader(target)
        except BagError:
            if self.storage != "mcap":
                raise
            self._open_scan()  # e.g. a bare MCAP whose profile is not "ros2"

    def _open_anyreader(self, target: Path) -> None:
        reader = AnyReader([target], default_typestore=TYPESTORE)
        try:
            reader.open()
        except (AnyReaderError, Exception) as exc:  # noqa: BLE001 - one clear error
            raise BagError(f"cannot open bag {self.path}: {exc}") from exc
        self._any = reader
        self.typestore = reader.typestore
        topics: dict[str, TopicInfo] = {}
        for name, info in reader.topics.items():
            qos: list[Qos] = []
            for c in info.connections:
                qos.extend(getattr(c.ext, "offered_qos_profiles", []) or [])
            md = info.msgdef
            fmt = {1: "ros2msg", 2: "ros2idl"}.get(getattr(md.format, "value", 0), "")
            topics[name] = TopicInfo(
                name, info.msgtype or "", info.msgcount, tuple(qos), md.data or "", fmt
            )
        self._topics = topics
        if reader.message_count:
            self.start_ns = reader.start_time
            self.end_ns = reader.end_time - 1

    def _open_scan(self) -> None:
        self._scan = True
        if self.health is None:
            self.health = inspect_bag(self.path)
        h = self.health
        defs: dict[str, tuple[str, str, str]] = {}
        topics: dict[str, TopicInfo] = {}
        for f in self.files:
            if not f.exists():
                continue
            for ch in _all_channels(f):
                sch = ch[1]
                msgtype = sch.name if sch else ""
                if sch is not None:
                    defs[msgtype] = (msgtype, sch.encoding, sch.data.decode(errors="replace"))
                qos: tuple[Qos, ...] = ()
                if "offered_qos_profiles" in ch[0].metadata:
                    try:
                        qos = tuple(parse_qos(ch[0].metadata["offered_qos_profiles"]))
                    except Exception:  # noqa: BLE001 - QoS is informative only
                        qos = ()
                topics[ch[0].topic] = TopicInfo(
                    ch[0].topic, msgtype, h.readable_by_topic.get(ch[0].topic, 0), qos,
                    defs.get(msgtype, ("", "", ""))[2], sch.encoding if sch else "",
                )
        self.typestore = _typestore_from_defs(defs.values())
        self._topics = topics
        self.start_ns = h.first_stamp_ns
        self.end_ns = h.last_stamp_ns

    # --- information ----------------------------------------------------------------------------

    @property
    def topics(self) -> dict[str, TopicInfo]:
        return dict(self._topics)

    @property
    def message_count(self) -> int:
        return sum(t.count for t in self._topics.values())

    @property
    def duration_s(self) -> float:
        if self.start_ns is None or self.end_ns is None:
            return 0.0
        return (self.end_ns - self.start_ns) / 1e9

    @property
    def backend(self) -> str:
        """``"rosbags"`` (AnyReader; indexed block reads for MCAP) or ``"scan"`` (sequential)."""
        return "scan" if self._scan else "rosbags"

    @property
    def recovered(self) -> bool:
        """True if this bag is a repaired copy (``ieds.recovered_from`` in its metadata)."""
        return "ieds.recovered_from" in self.custom_data

    @property
    def complete(self) -> bool:
        return self.health is None or self.health.complete

    @property
    def contract_version(self) -> int:
        """The interface contract of the bag: ``ieds.contract`` of its custom_data; without
        the key 1 (bags from before v2), unless the bag holds a topic only v2 has (a bare MCAP
        file or a repaired copy of a v2 bag, whose metadata did not survive).

        Raises:
            BagError: the key holds something that is not a known version.
        """
        try:
            version = bag_contract_version(self.custom_data)
        except ContractError as exc:
            raise BagError(f"bag {self.path}: {exc}") from None
        if CONTRACT_KEY not in self.custom_data and any(self.has(t) for t in V2_ONLY_TOPICS):
            return 2
        return version

    def has(self, topic: str) -> bool:
        """The topic is in the bag with at least one message."""
        info = self._topics.get(topic)
        return info is not None and info.count > 0

    def source_of(self, topic: str) -> str:
        """The topic that holds ``topic``'s signals here: itself, or for a v1 per-period topic
        absent from a v2 bag its v2 message (``/ieds/state`` or ``/ieds/command``)."""
        if not self.has(topic) and topic in V1_TOPIC_IN_V2 and self.has(V1_TOPIC_IN_V2[topic]):
            return V1_TOPIC_IN_V2[topic]
        return topic

    def require(self, topics: Iterable[str]) -> None:
        """Raise :class:`MissingTopicError` if any of ``topics`` is absent or has no message (a
        v1 per-period topic is present in a v2 bag that has its v2 message)."""
        wanted = list(topics)
        missing = [t for t in wanted if not self.has(self.source_of(t))]
        if missing:
            raise MissingTopicError(str(self.path), missing, sorted(self._topics))

    # --- messages -------------------------------------------------------------------------------

    def messages(
        self,
        topics: Iterable[str] | None = None,
        *,
        start_ns: int | None = None,
        stop_ns: int | None = None,
    ) -> Iterator[BagMessage]:
        """Messages of ``topics`` (default: all) with ``start_ns <= log time < stop_ns``, in time
        order, one at a time (nothing is accumulated). Unknown topics raise MissingTopicError."""
        names = list(self._topics) if topics is None else list(topics)
        absent = [t for t in names if t not in self._topics]
        if absent:
            raise MissingTopicError(str(self.path), absent, sorted(self._topics))
        if self._scan:
            yield from self._scan_messages(set(names), start_ns, stop_ns)
            return
        assert self._any is not None
        conns = [c for c in self._any.connections if c.topic in set(names)]
        if not conns:
            return
        for conn, log, data in self._any.messages(connections=conns, start=start_ns, stop=stop_ns):
            yield BagMessage(conn.topic, log, conn.msgtype, data, self)

    def blocks(
        self,
        topics: Iterable[str],
        *,
        start_ns: int | None = None,
        stop_ns: int | None = None,
        block: int = 4096,
    ) -> Iterator[RawBlock]:
        """Messages of ``topics`` in :class:`RawBlock` s, for vectorised decoding.

        Complete indexed MCAP files (what rosbags and rosbag2 write) are read chunk by chunk
        through their chunk and message indexes: one read per chunk, messages of the wanted
        channels gathered with numpy, nothing decoded in Python. Blocks come in chunk order, so
        across blocks time order holds only per chunk; sort by stamp afterwards if it matters.
        Other bags fall back to :meth:`messages` grouped in ``block`` messages per topic.
        """
        names = list(topics)
        absent = [t for t in names if t not in self._topics]
        if absent:
            raise MissingTopicError(str(self.path), absent, sorted(self._topics))
        if not self._scan and self.storage == "mcap" and self._indexed():
            for f in self.files:
                yield from _indexed_blocks(f, set(names), start_ns, stop_ns)
            return
        pending: dict[str, tuple[str, list[int], list[bytes]]] = {}
        for m in self.messages(names, start_ns=start_ns, stop_ns=stop_ns):
            entry = pending.setdefault(m.topic, (m.msgtype, [], []))
            entry[1].append(m.log_ns)
            entry[2].append(bytes(m.data))
            if len(entry[1]) >= block:
                yield _make_block(m.topic, *pending.pop(m.topic))
        for topic, entry in pending.items():
            yield _make_block(topic, *entry)

    def _indexed(self) -> bool:
        if getattr(self, "_indexed_cache", None) is None:
            from mcap.reader import make_reader

            ok = True
            for f in self.files:
                try:
                    with f.open("rb") as fh:
                        summary = make_reader(fh).get_summary()
                except Exception:  # noqa: BLE001 - no usable index: take the generic path
                    ok = False
                    break
                if summary is None or not summary.chunk_indexes or any(
                    c.compression not in ("", "zstd", "lz4") or not c.message_index_offsets
                    for c in summary.chunk_indexes
                ):
                    ok = False
                    break
            self._indexed_cache = ok
        return self._indexed_cache

    def decoded(
        self, topics: Iterable[str] | None = None, **kw: int | None
    ) -> Iterator[tuple[str, int, object]]:
        """``(topic, log_ns, message)`` like :meth:`messages`, decoded."""
        for m in self.messages(topics, **kw):
            yield m.topic, m.log_ns, m.decode()

    def _scan_messages(
        self, names: set[str], start_ns: int | None, stop_ns: int | None,
        reorder_window_ns: int = 1_000_000_000,
    ) -> Iterator[BagMessage]:
        """Sequential scan in file order, re-sorted through a bounded heap: a message arriving up
        to ``reorder_window_ns`` late is still yielded in time order."""
        heap: list[tuple[int, int, BagMessage]] = []
        seq = 0
        lo = -1 if start_ns is None else start_ns
        hi = 2**63 if stop_ns is None else stop_ns
        for f in self.files:
            if not f.exists():
                continue
            sc = McapScanner(f)
            for cid, log, data in sc.messages():
                ch = sc.channels.get(cid)
                if ch is None or ch.topic not in names or not (lo <= log < hi):
                    continue
                sch = sc.schemas.get(ch.schema_id)
                msg = BagMessage(ch.topic, log, sch.name if sch else "", data, self)
                heapq.heappush(heap, (log, seq, msg))
                seq += 1
                while heap and heap[0][0] <= log - reorder_window_ns:
                    yield heapq.heappop(heap)[2]
        while heap:
            yield heapq.heappop(heap)[2]

    # --- closing --------------------------------------------------------------------------------

    def close(self) -> None:
        if self._any is not None:
            try:
                self._any.close()
            finally:
                self._any = None

    def __enter__(self) -> BagReader:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


def _all_channels(path: Path) -> list[tuple[object, object]]:
    """(channel, schema) of every channel in the readable part of an MCAP file.

    Channels may be declared anywhere (a topic added late), so this scans the whole readable part
    once, without decoding messages."""
    sc = McapScanner(path)
    for _ in sc.messages():
        pass
    return [(ch, sc.schemas.get(ch.schema_id)) for ch in sc.channels.values()]


def _make_block(topic: str, msgtype: str, logs: list[int], datas: list[bytes]) -> RawBlock:
    log_ns = np.asarray(logs, dtype=np.int64)
    n = len(datas)
    if n and all(len(d) == len(datas[0]) for d in datas):
        rows = np.frombuffer(b"".join(datas), dtype=np.uint8).reshape(n, len(datas[0]))
        return RawBlock(topic, msgtype, log_ns, rows=rows)
    return RawBlock(topic, msgtype, log_ns, datas=datas)


_U64 = np.dtype("<u8")

# MCAP byte layout (https://mcap.dev/spec) used by the block reader:
U64 = 8
#: a record's opcode (1 byte) and length (uint64)
RECORD_HEADER = 1 + U64
#: Chunk: message start time, end time, uncompressed size (uint64 each), uncompressed CRC
#: (uint32) -- then the compression string and the records' length
CHUNK_FIXED = 3 * U64 + 4
#: MessageIndex: channel id (uint16) -- then the uint32 byte length of its (time, offset) pairs
INDEX_CHANNEL = 2
#: Message: channel id (uint16), sequence (uint32), log time, publish time (uint64 each)
MESSAGE_FIXED = 2 + 4 + 2 * U64


def _indexed_blocks(
    path: Path, names: set[str], start_ns: int | None, stop_ns: int | None
) -> Iterator[RawBlock]:
    """Blocks of the wanted topics of one indexed MCAP file, a chunk at a time."""
    from mcap.reader import make_reader

    from ieds_tools.bags.recover import _full_decompress

    with path.open("rb") as f:
        summary = make_reader(f).get_summary()
        assert summary is not None
        wanted = {cid: ch for cid, ch in summary.channels.items() if ch.topic in names}
        if not wanted:
            return
        types = {
            cid: (summary.schemas[ch.schema_id].name if ch.schema_id in summary.schemas else "")
            for cid, ch in wanted.items()
        }
        lo = -1 if start_ns is None else start_ns
        hi = 2**63 if stop_ns is None else stop_ns
        for ci in sorted(summary.chunk_indexes, key=lambda c: c.message_start_time):
            if ci.message_end_time < lo or ci.message_start_time >= hi:
                continue
            cids = [cid for cid in wanted if cid in ci.message_index_offsets]
            if not cids:
                continue
            f.seek(ci.chunk_start_offset + RECORD_HEADER + CHUNK_FIXED)
            (clen,) = struct.unpack("<I", f.read(4))     # compression string length
            f.seek(clen + U64, 1)                          # the string, records length
            data = f.read(ci.compressed_size)
            data = _full_decompress(data, ci.compression, ci.uncompressed_size)
            buf = np.frombuffer(data, dtype=np.uint8)
            for cid in cids:
                f.seek(ci.message_index_offsets[cid])
                head = f.read(RECORD_HEADER + INDEX_CHANNEL + 4)
                (nbytes,) = struct.unpack_from("<I", head, RECORD_HEADER + INDEX_CHANNEL)
                pairs = np.frombuffer(f.read(nbytes), dtype=_U64).reshape(-1, 2)
                if pairs.size == 0:
                    continue
                log, off = pairs[:, 0].astype(np.int64), pairs[:, 1].astype(np.int64)
                keep = (log >= lo) & (log < hi)
                if not keep.all():
                    log, off = log[keep], off[keep]
                if log.size == 0:
                    continue
                order = np.argsort(log, kind="stable")
                log, off = log[order], off[order]
                lens = buf[off[:, None] + 1 + np.arange(U64)].copy().view(_U64).reshape(-1)
                dlen = lens.astype(np.int64) - MESSAGE_FIXED
                start = off + RECORD_HEADER + MESSAGE_FIXED
                if np.all(dlen == dlen[0]):
                    rows = buf[start[:, None] + np.arange(int(dlen[0]))]
                    yield RawBlock(wanted[cid].topic, types[cid], log, rows=rows)
                else:
                    datas = [bytes(data[s:s + n]) for s, n in zip(start.tolist(), dlen.tolist())]
                    yield RawBlock(wanted[cid].topic, types[cid], log, datas=datas)


def open_bag(path: str | os.PathLike[str], *, recover: bool = False) -> BagReader:
    """Shorthand for :class:`BagReader`."""
    return BagReader(path, recover=recover)

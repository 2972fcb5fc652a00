"""Detect, measure and recover bags cut off mid-write.

A recorder that is killed (SIGKILL, power loss, full disk) or a copy that is cut short leaves:

- an MCAP file without its summary section and footer (rosbags writes them at close);
- no ``metadata.yaml`` (written at close, after the MCAP);
- a truncated tail: the last record (usually a 1 MiB chunk) cut in the middle.

:func:`inspect_bag` reads the MCAP records sequentially with a tolerant scanner
(:class:`McapScanner`: no index, no CRC check, stops at the first incomplete record) and returns a
:class:`BagHealth`: complete or not, why, how many messages are readable, the last readable stamp,
and what was lost -- exactly (messages, seconds, per topic) when a ``metadata.yaml`` says what the
bag held, otherwise the bytes of the cut record and the time span its header declares. An
uncompressed chunk cut in the middle is parsed up to the cut, so the messages before it are
recovered too (zstd/lz4 chunks: as far as the streaming decompressor gets).

:func:`repair_bag` writes what is readable into a new, complete rosbag2 directory (metadata.yaml +
MCAP with summary) that every tool reads, and records in its metadata where it came from and what
was lost. Nothing is ever truncated silently: :class:`ieds_tools.bags.reader.BagReader`
refuses an incomplete bag unless asked to recover, and then carries the health along.
"""
from __future__ import annotations

import json
import os
import struct
from collections.abc import Iterator
from dataclasses import asdict, dataclass, field
from pathlib import Path

import yaml

from ieds_common.paramfile import load_yaml
from ieds_tools.errors import BagError, NotABagError

__all__ = [
    "BagHealth",
    "McapScanner",
    "bag_files",
    "inspect_bag",
    "mcap_is_complete",
    "read_metadata",
    "repair_bag",
]

MAGIC = b"\x89MCAP0\r\n"
OP_HEADER, OP_FOOTER, OP_SCHEMA, OP_CHANNEL = 0x01, 0x02, 0x03, 0x04
OP_MESSAGE, OP_CHUNK = 0x05, 0x06
OP_DATA_END = 0x0F
_U16 = struct.Struct("<H")
_U32 = struct.Struct("<I")
_U64 = struct.Struct("<Q")
_MSG_HDR = struct.Struct("<HIQQ")  # channel id, sequence, log time, publish time
_CHUNK_HDR = struct.Struct("<QQQI")  # start, end, uncompressed size, crc


@dataclass
class SchemaRec:
    id: int
    name: str
    encoding: str
    data: bytes


@dataclass
class ChannelRec:
    id: int
    schema_id: int
    topic: str
    message_encoding: str
    metadata: dict[str, str]


@dataclass
class ScanStatus:
    """Where and why a sequential MCAP scan ended."""

    complete: bool = False  # footer reached
    data_complete: bool = False  # DataEnd reached: every message is there even if the index isn't
    reason: str = ""
    bytes_total: int = 0
    good_bytes: int = 0  # offset after the last byte that was used
    bytes_missing: int = 0  # bytes the cut record declared but the file does not hold
    messages: int = 0
    first_stamp_ns: int | None = None
    last_stamp_ns: int | None = None
    cut_record_end_ns: int | None = None  # message_end_time declared by a cut chunk's header
    record_bytes: int = 0  # bytes of the message records read (for an estimate of what was lost)


def _str(buf: memoryview, pos: int) -> tuple[str, int]:
    (n,) = _U32.unpack_from(buf, pos)
    pos += 4
    return bytes(buf[pos:pos + n]).decode(), pos + n


def _parse_schema(buf: memoryview) -> SchemaRec:
    (sid,) = _U16.unpack_from(buf, 0)
    name, pos = _str(buf, 2)
    enc, pos = _str(buf, pos)
    (n,) = _U32.unpack_from(buf, pos)
    return SchemaRec(sid, name, enc, bytes(buf[pos + 4:pos + 4 + n]))


def _parse_channel(buf: memoryview) -> ChannelRec:
    cid, sid = struct.unpack_from("<HH", buf, 0)
    topic, pos = _str(buf, 4)
    enc, pos = _str(buf, pos)
    (n,) = _U32.unpack_from(buf, pos)
    pos += 4
    end = pos + n
    meta: dict[str, str] = {}
    while pos < end:
        k, pos = _str(buf, pos)
        v, pos = _str(buf, pos)
        meta[k] = v
    return ChannelRec(cid, sid, topic, enc, meta)


def _partial_decompress(data: bytes, compression: str) -> bytes:
    """As much of a cut compressed chunk as a streaming decompressor yields (best effort)."""
    try:
        if compression == "zstd":
            import zstandard

            return zstandard.ZstdDecompressor().decompressobj().decompress(data)
        if compression == "lz4":
            import lz4.frame

            return lz4.frame.LZ4FrameDecompressor().decompress(data)
    except Exception:  # noqa: BLE001 - a damaged stream yields nothing more
        return b""
    return b""


def _full_decompress(data: bytes, compression: str, size: int) -> bytes:
    if compression == "":
        return data
    if compression == "zstd":
        import zstandard

        return zstandard.ZstdDecompressor().decompress(data, max_output_size=size)
    if compression == "lz4":
        import lz4.frame

        return lz4.frame.decompress(data)
    raise BagError(f"unsupported MCAP chunk compression {compression!r}")


class McapScanner:
    """Sequential, tolerant reader of one MCAP file.

    :meth:`messages` yields ``(channel_id, log_time_ns, data)`` in file order and stops (without
    raising) at the first record that is incomplete or unparseable; :attr:`status` then tells
    where and why. :attr:`schemas` and :attr:`channels` fill up as they are met. Memory: one
    chunk at a time.
    """

    def __init__(self, path: str | os.PathLike[str]) -> None:
        self.path = Path(path)
        self.schemas: dict[int, SchemaRec] = {}
        self.channels: dict[int, ChannelRec] = {}
        self.status = ScanStatus()
        self.counts: dict[int, int] = {}

    def _inner(self, buf: memoryview, base: int, limit: int) -> Iterator[tuple[int, int, bytes]]:
        """Records inside a chunk's (decompressed) data, up to the first incomplete one."""
        pos = 0
        st = self.status
        while pos + 9 <= limit:
            op = buf[pos]
            (length,) = _U64.unpack_from(buf, pos + 1)
            end = pos + 9 + length
            if end > limit:
                break
            msg = self._record(op, buf[pos + 9:end], length)
            if msg is not None:
                yield msg
            pos = end
            if base >= 0:
                st.good_bytes = base + pos

    def _record(self, op: int, body: memoryview, length: int) -> tuple[int, int, bytes] | None:
        """Handle a message, schema or channel record (in or out of chunks); other ops pass.

        Returns:
            ``(channel_id, log_time_ns, data)`` for a message record, else ``None``.
        """
        if op == OP_MESSAGE:
            cid, _seq, log, _pub = _MSG_HDR.unpack_from(body, 0)
            self._count(cid, log, length + 9)
            return cid, log, bytes(body[22:])
        if op == OP_SCHEMA:
            rec = _parse_schema(body)
            self.schemas[rec.id] = rec
        elif op == OP_CHANNEL:
            rec = _parse_channel(body)
            self.channels[rec.id] = rec
        return None

    def _count(self, cid: int, log: int, nbytes: int) -> None:
        st = self.status
        st.messages += 1
        st.record_bytes += nbytes
        self.counts[cid] = self.counts.get(cid, 0) + 1
        if st.first_stamp_ns is None or log < st.first_stamp_ns:
            st.first_stamp_ns = log
        if st.last_stamp_ns is None or log > st.last_stamp_ns:
            st.last_stamp_ns = log

    def messages(self) -> Iterator[tuple[int, int, bytes]]:
        st = self.status
        size = self.path.stat().st_size
        st.bytes_total = size
        with self.path.open("rb") as f:
            magic = f.read(8)
            if magic != MAGIC:
                st.reason = (
                    "file is empty" if not magic else
                    "truncated inside the MCAP magic" if MAGIC.startswith(magic) else
                    "not an MCAP file (bad magic)"
                )
                return
            pos = 8
            st.good_bytes = 8
            while True:
                hdr = f.read(9)
                if len(hdr) == 0:
                    st.reason = (
                        "MCAP ends after its data section without summary/footer"
                        if st.data_complete else
                        "MCAP ends without DataEnd/summary/footer (recorder killed or file cut "
                        "at a record boundary)"
                    )
                    return
                if len(hdr) < 9:
                    st.reason = f"truncated record header at byte {pos}"
                    return
                op = hdr[0]
                (length,) = _U64.unpack_from(hdr, 1)
                avail = size - pos - 9
                if op == OP_CHUNK and length > avail:
                    yield from self._cut_chunk(f, pos, length, avail)
                    return
                if length > avail:
                    st.bytes_missing = length - avail
                    st.reason = (
                        f"truncated {_OPNAMES.get(op, hex(op))} record at byte {pos} "
                        f"({avail} of {length} bytes present)"
                    )
                    return
                if op in (OP_CHUNK, OP_MESSAGE, OP_SCHEMA, OP_CHANNEL, OP_FOOTER):
                    body = memoryview(f.read(length))
                else:
                    f.seek(length, 1)
                    body = None
                try:
                    if op == OP_CHUNK:
                        start, end, usize, _crc = _CHUNK_HDR.unpack_from(body, 0)
                        comp, p = _str(body, 28)
                        (clen,) = _U64.unpack_from(body, p)
                        data = _full_decompress(bytes(body[p + 8:p + 8 + clen]), comp, usize)
                        base = pos + 9 + p + 8 if comp == "" else -1
                        yield from self._inner(memoryview(data), base, len(data))
                    elif op in (OP_MESSAGE, OP_SCHEMA, OP_CHANNEL):
                        msg = self._record(op, body, length)
                        if msg is not None:
                            yield msg
                    elif op == OP_DATA_END:
                        st.data_complete = True
                except (struct.error, UnicodeDecodeError, BagError, ValueError) as exc:
                    kind = _OPNAMES.get(op, hex(op))
                    st.reason = f"unparseable {kind} record at byte {pos}: {exc}"
                    return
                pos += 9 + length
                st.good_bytes = pos
                if op == OP_FOOTER:
                    tail = f.read(8)
                    if tail == MAGIC:
                        st.complete = True
                        st.data_complete = True
                        st.good_bytes = pos + 8
                        st.reason = ""
                    else:
                        st.reason = "footer without closing magic"
                    return

    def _cut_chunk(self, f, pos: int, length: int, avail: int) -> Iterator[tuple[int, int, bytes]]:
        """A chunk record cut by the end of the file: recover the messages before the cut."""
        st = self.status
        st.bytes_missing = length - avail
        st.reason = f"truncated chunk at byte {pos} ({avail} of {length} bytes present)"
        body = memoryview(f.read(avail))
        if len(body) < 28 + 4:
            return
        start, end, usize, _crc = _CHUNK_HDR.unpack_from(body, 0)
        st.cut_record_end_ns = end
        try:
            comp, p = _str(body, 28)
        except (struct.error, UnicodeDecodeError):
            return
        if len(body) < p + 8:
            return
        data = body[p + 8:]
        if comp == "":
            yield from self._inner(data, pos + 9 + p + 8, len(data))
        else:
            raw = _partial_decompress(bytes(data), comp)
            yield from self._inner(memoryview(raw), -1, len(raw))


_OPNAMES = {
    0x01: "Header", 0x02: "Footer", 0x03: "Schema", 0x04: "Channel", 0x05: "Message",
    0x06: "Chunk", 0x07: "MessageIndex", 0x08: "ChunkIndex", 0x09: "Attachment",
    0x0A: "AttachmentIndex", 0x0B: "Statistics", 0x0C: "Metadata", 0x0D: "MetadataIndex",
    0x0E: "SummaryOffset", 0x0F: "DataEnd",
}


def mcap_is_complete(path: str | os.PathLike[str]) -> bool:
    """Cheap check: the file starts with the MCAP magic and ends with a footer + magic."""
    p = Path(path)
    try:
        size = p.stat().st_size
        if size < 8 + 9 + 20 + 8:
            return False
        with p.open("rb") as f:
            if f.read(8) != MAGIC:
                return False
            f.seek(-37, 2)
            tail = f.read(37)
    except OSError:
        return False
    return tail[:9] == b"\x02\x14\x00\x00\x00\x00\x00\x00\x00" and tail[-8:] == MAGIC


# --- bag level ----------------------------------------------------------------------------------


def read_metadata(path: str | os.PathLike[str]) -> dict | None:
    """``rosbag2_bagfile_information`` of a bag directory's metadata.yaml, or None if absent."""
    meta = Path(path) / "metadata.yaml"
    if not meta.is_file():
        return None
    try:
        doc = load_yaml(meta.read_text())
    except (OSError, yaml.YAMLError) as exc:
        raise BagError(f"cannot read {meta}: {exc}") from exc
    info = (doc or {}).get("rosbag2_bagfile_information")
    if not isinstance(info, dict):
        raise BagError(f"{meta} has no rosbag2_bagfile_information")
    return info


def bag_files(path: str | os.PathLike[str]) -> tuple[str, list[Path], dict | None]:
    """``(storage, files, metadata)`` of a bag: a rosbag2 directory or a bare .mcap/.db3 file.

    storage is ``"mcap"`` or ``"sqlite3"``. Without metadata.yaml the directory's ``*.mcap`` (or
    ``*.db3``) files are taken in name order.
    """
    p = Path(path)
    if not p.exists():
        raise BagError(f"bag {p} does not exist")
    if p.is_file():
        storage = {".mcap": "mcap", ".db3": "sqlite3"}.get(p.suffix) or _sniff(p)
        if storage is None:
            raise NotABagError(f"{p} is not a bag: neither a rosbag2 directory nor an MCAP "
                               f"file nor an SQLite database (it starts with "
                               f"{_head(p)[:8]!r})")
        _check_format(p, storage)
        return storage, [p], None
    meta = read_metadata(p)
    if meta is not None:
        storage = str(meta.get("storage_identifier", "")).lower()
        files = [p / f for f in meta.get("relative_file_paths", [])]
        if storage not in ("mcap", "sqlite3"):
            storage = "mcap" if all(f.suffix == ".mcap" for f in files) else "sqlite3"
    else:
        files = sorted(p.glob("*.mcap"))
        storage = "mcap"
        if not files:
            files = sorted(p.glob("*.db3"))
            storage = "sqlite3"
        if not files:
            raise BagError(f"{p} holds no metadata.yaml and no .mcap or .db3 file: not a bag")
    for f in files:
        if f.is_file():
            _check_format(f, storage)
    return storage, files, meta


SQLITE_MAGIC = b"SQLite format 3\x00"


def _head(path: Path) -> bytes:
    with path.open("rb") as f:
        return f.read(16)


def _sniff(path: Path) -> str | None:
    """``"mcap"`` / ``"sqlite3"`` from a file's first bytes, None for anything else."""
    head = _head(path)
    return ("mcap" if head.startswith(MAGIC) else
            "sqlite3" if head.startswith(SQLITE_MAGIC) else None)


def _check_format(path: Path, storage: str) -> None:
    """Refuse a file whose first bytes are not its storage format's: that is no bag cut short
    (those start right, or are shorter than the magic), there is nothing in it to recover.

    Raises:
        NotABagError: naming the file, what it starts with and what it should.
    """
    head = _head(path)
    magic, what = (MAGIC, "an MCAP file") if storage == "mcap" else (SQLITE_MAGIC,
                                                                        "an SQLite database")
    if head.startswith(magic) or magic.startswith(head):       # intact, empty or cut in it
        return
    raise NotABagError(f"{path} is not {what}: it starts with {head[:len(magic)]!r}, "
                       f"{what} with {magic!r}; there is nothing to read, recover or repair")


@dataclass
class BagHealth:
    """Result of :func:`inspect_bag`.

    ``messages_lost`` / ``seconds_lost`` / ``lost_by_topic`` are exact when the bag's
    metadata.yaml says what it held; without it they are ``None`` and ``seconds_lost_min`` (from a
    cut chunk's header) and ``messages_lost_estimate`` (cut bytes / mean message record size) are
    what can be known. Anything a killed recorder had not yet flushed is unknowable.
    """

    path: str
    complete: bool
    messages_readable: int
    bytes_total: int
    bytes_lost: int  # bytes in the files that could not be used (from the break to the end)
    last_stamp_ns: int | None
    reason: str
    first_stamp_ns: int | None = None
    storage: str = "mcap"
    has_metadata: bool = False
    data_complete: bool = False  # every message is readable, only the index/summary is missing
    bytes_missing: int = 0  # bytes a cut record declared that the file does not hold
    messages_expected: int | None = None
    messages_lost: int | None = None
    seconds_lost: float | None = None
    seconds_lost_min: float | None = None
    messages_lost_estimate: int | None = None
    readable_by_topic: dict[str, int] = field(default_factory=dict)
    lost_by_topic: dict[str, int] | None = None
    files: list[str] = field(default_factory=list)

    @property
    def duration_readable_s(self) -> float:
        if self.first_stamp_ns is None or self.last_stamp_ns is None:
            return 0.0
        return (self.last_stamp_ns - self.first_stamp_ns) / 1e9

    def describe(self) -> str:
        """One paragraph for the user: complete or not, why, what is readable, what was lost."""
        if self.complete:
            return (
                f"bag {self.path} is complete: {self.messages_readable} messages, "
                f"{self.duration_readable_s:.3f} s"
            )
        parts = [f"bag {self.path} is INCOMPLETE ({self.reason})."]
        parts.append(
            f"Readable: {self.messages_readable} messages over {self.duration_readable_s:.3f} s"
            + (f" (last stamp {self.last_stamp_ns / 1e9:.6f} s)." if self.last_stamp_ns else ".")
        )
        lost = []
        if self.messages_lost is not None:
            lost.append(f"{self.messages_lost} of {self.messages_expected} messages")
        elif self.messages_lost_estimate is not None:
            lost.append(f"about {self.messages_lost_estimate} messages (estimate)")
        if self.seconds_lost is not None:
            lost.append(f"{self.seconds_lost:.3f} s at the end")
        elif self.seconds_lost_min is not None:
            lost.append(f"at least {self.seconds_lost_min:.3f} s at the end")
        lost.append(f"{self.bytes_lost + self.bytes_missing} bytes")
        parts.append("Lost: " + ", ".join(lost) + ".")
        if not self.has_metadata:
            parts.append(
                "No metadata.yaml: whatever the recorder had not flushed when it stopped "
                "(up to its flush interval) cannot be counted."
            )
        if self.data_complete:
            parts.append("All messages are present; only the index/summary is missing.")
        return " ".join(parts)

    def as_dict(self) -> dict:
        d = asdict(self)
        d["duration_readable_s"] = self.duration_readable_s
        return d


def inspect_bag(path: str | os.PathLike[str]) -> BagHealth:
    """Health of a bag (rosbag2 directory, bare .mcap or .db3). Scans MCAP files sequentially
    only when the cheap checks (metadata.yaml, footers) fail; see the module docstring."""
    storage, files, meta = bag_files(path)
    health = BagHealth(
        path=str(path), complete=False, messages_readable=0, bytes_total=0, bytes_lost=0,
        last_stamp_ns=None, reason="", storage=storage, has_metadata=meta is not None,
        files=[str(f) for f in files],
    )
    is_dir = Path(path).is_dir()
    missing = [f for f in files if not f.exists()]
    if missing:
        health.reason = "missing file(s): " + ", ".join(f.name for f in missing)
        files = [f for f in files if f.exists()]
    health.bytes_total = sum(f.stat().st_size for f in files)
    if meta is not None:
        health.messages_expected = int(meta.get("message_count", 0))
    if storage == "sqlite3":
        return _inspect_sqlite(health, files, meta, is_dir)
    reasons = [health.reason] if health.reason else []
    if is_dir and meta is None:
        reasons.append("metadata.yaml missing (recorder did not close the bag)")
    all_footers = all(mcap_is_complete(f) for f in files) and not missing
    if all_footers and (meta is not None or not is_dir):
        _summarise_complete(health, files)
        health.complete = not reasons
        health.data_complete = True
        health.reason = "; ".join(reasons)
        _losses(health, meta)
        return health
    by_topic: dict[str, int] = {}
    data_complete = True
    last_cut_end = None
    record_bytes = 0
    for f in files:
        sc = McapScanner(f)
        for _ in sc.messages():
            pass
        st = sc.status
        health.messages_readable += st.messages
        health.bytes_lost += st.bytes_total - st.good_bytes
        health.bytes_missing += st.bytes_missing
        for cid, n in sc.counts.items():
            ch = sc.channels.get(cid)
            name = ch.topic if ch else f"<channel {cid}>"
            by_topic[name] = by_topic.get(name, 0) + n
        if st.first_stamp_ns is not None:
            if health.first_stamp_ns is None or st.first_stamp_ns < health.first_stamp_ns:
                health.first_stamp_ns = st.first_stamp_ns
        if st.last_stamp_ns is not None:
            if health.last_stamp_ns is None or st.last_stamp_ns > health.last_stamp_ns:
                health.last_stamp_ns = st.last_stamp_ns
        if st.cut_record_end_ns is not None:
            last_cut_end = max(last_cut_end or 0, st.cut_record_end_ns)
        data_complete &= st.data_complete
        if not st.complete:
            reasons.append(f"{f.name}: {st.reason}")
        record_bytes += st.record_bytes
    health.readable_by_topic = by_topic
    health.data_complete = data_complete
    health.reason = "; ".join(reasons)
    health.complete = not reasons
    if last_cut_end is not None and health.last_stamp_ns is not None:
        health.seconds_lost_min = max(0.0, (last_cut_end - health.last_stamp_ns) / 1e9)
    if health.data_complete:
        health.seconds_lost_min = 0.0
        health.messages_lost_estimate = 0
    elif health.messages_readable and (health.bytes_missing or health.bytes_lost):
        mean = record_bytes / health.messages_readable
        lost_bytes = health.bytes_missing + health.bytes_lost
        health.messages_lost_estimate = int(round(lost_bytes / mean))
    _losses(health, meta)
    return health


def _summarise_complete(health: BagHealth, files: list[Path]) -> None:
    """Counts and stamps of complete MCAP files from their summaries (no full scan)."""
    from mcap.reader import make_reader

    by_topic: dict[str, int] = {}
    for f in files:
        with f.open("rb") as fh:
            summary = make_reader(fh).get_summary()
        if summary is None or summary.statistics is None:
            raise BagError(f"{f}: complete MCAP without statistics")
        stats = summary.statistics
        health.messages_readable += stats.message_count
        for cid, n in stats.channel_message_counts.items():
            name = summary.channels[cid].topic if cid in summary.channels else f"<channel {cid}>"
            by_topic[name] = by_topic.get(name, 0) + n
        if stats.message_count:
            s, e = stats.message_start_time, stats.message_end_time
            _widen(health, s, e)
    health.readable_by_topic = by_topic


def _losses(health: BagHealth, meta: dict | None) -> None:
    """Exact losses from metadata.yaml (what the bag said it held)."""
    if meta is None:
        return
    expected = int(meta.get("message_count", 0))
    health.messages_expected = expected
    health.messages_lost = max(0, expected - health.messages_readable)
    start = int((meta.get("starting_time") or {}).get("nanoseconds_since_epoch", 0))
    dur = int((meta.get("duration") or {}).get("nanoseconds", 0))
    if health.last_stamp_ns is not None and expected:
        health.seconds_lost = max(0.0, (start + dur - health.last_stamp_ns) / 1e9)
    elif expected:
        health.seconds_lost = dur / 1e9
    lost = {}
    for t in meta.get("topics_with_message_count", []):
        name = t["topic_metadata"]["name"]
        n = int(t.get("message_count", 0)) - health.readable_by_topic.get(name, 0)
        if n:
            lost[name] = n
    health.lost_by_topic = lost


def _widen(health: BagHealth, first: int, last: int) -> None:
    if health.first_stamp_ns is None or first < health.first_stamp_ns:
        health.first_stamp_ns = first
    if health.last_stamp_ns is None or last > health.last_stamp_ns:
        health.last_stamp_ns = last


def _inspect_sqlite(
    health: BagHealth, files: list[Path], meta: dict | None, is_dir: bool
) -> BagHealth:
    import sqlite3

    reasons = [health.reason] if health.reason else []
    if is_dir and meta is None:
        reasons.append("metadata.yaml missing (recorder did not close the bag)")
    by_topic: dict[str, int] = {}
    for f in files:
        try:
            con = sqlite3.connect(f"file:{f}?mode=ro", uri=True)
            try:
                rows = con.execute(
                    "SELECT topics.name, COUNT(messages.id), MIN(messages.timestamp), "
                    "MAX(messages.timestamp) FROM messages JOIN topics "
                    "ON messages.topic_id = topics.id GROUP BY topics.name"
                ).fetchall()
            finally:
                con.close()
        except sqlite3.DatabaseError as exc:
            reasons.append(f"{f.name}: unreadable sqlite3 database ({exc})")
            continue
        for name, n, t0, t1 in rows:
            by_topic[name] = by_topic.get(name, 0) + int(n)
            health.messages_readable += int(n)
            if t0 is not None:
                _widen(health, int(t0), int(t1))
    health.readable_by_topic = by_topic
    health.reason = "; ".join(reasons)
    health.complete = not reasons
    health.data_complete = health.complete
    _losses(health, meta)
    return health


# --- repair -------------------------------------------------------------------------------------


def repair_bag(
    src: str | os.PathLike[str], dst: str | os.PathLike[str] | None = None
) -> BagHealth:
    """Copy every readable message of ``src`` into a new complete rosbag2 MCAP bag ``dst``
    (default: ``<src>.recovered``), keeping message definitions and QoS; returns the health of
    ``src`` (what was lost). The new bag's metadata custom_data holds ``ieds.recovered_from`` and
    ``ieds.health`` (JSON)."""
    from rosbags.rosbag2 import StoragePlugin, Writer
    from rosbags.rosbag2.metadata import parse_qos
    from rosbags.typesys import Stores, get_types_from_msg, get_typestore

    src_p = Path(src)
    storage, files, meta = bag_files(src_p)
    if storage != "mcap":
        raise BagError(f"repair handles MCAP bags; {src_p} is {storage}")
    health = inspect_bag(src_p)
    out = Path(dst) if dst is not None else src_p.with_name(src_p.name + ".recovered")
    if out.exists():
        raise BagError(f"{out} exists already; not overwriting")
    writer = Writer(out, version=9, storage_plugin=StoragePlugin.MCAP)
    writer.set_custom_data("ieds.recovered_from", str(src_p.resolve()))
    writer.set_custom_data("ieds.health", json.dumps(health.as_dict()))
    writer.open()
    conns: dict[tuple[str, int], object] = {}
    by_name: dict[tuple[str, str], object] = {}
    try:
        for f in files:
            sc = McapScanner(f)
            for cid, log, data in sc.messages():
                key = (str(f), cid)
                conn = conns.get(key)
                if conn is None:
                    ch = sc.channels.get(cid)
                    if ch is None:
                        continue  # a message before its channel: cannot be typed
                    sch = sc.schemas.get(ch.schema_id)
                    name_key = (ch.topic, sch.name if sch else "unknown")
                    if name_key in by_name:
                        conns[key] = conn = by_name[name_key]
                        writer.write(conn, log, data)
                        continue
                    qos = []
                    if "offered_qos_profiles" in ch.metadata:
                        try:
                            qos = parse_qos(ch.metadata["offered_qos_profiles"])
                        except Exception:  # noqa: BLE001 - QoS is informative only
                            qos = []
                    if sch is not None and sch.encoding == "ros2msg" and sch.data:
                        ts = get_typestore(Stores.EMPTY)
                        ts.register(get_types_from_msg(sch.data.decode(), sch.name))
                        conn = writer.add_connection(
                            ch.topic, sch.name, typestore=ts, offered_qos_profiles=qos
                        )
                    else:
                        ts = get_typestore(Stores.ROS2_JAZZY)
                        conn = writer.add_connection(
                            ch.topic, sch.name if sch else "unknown", typestore=ts,
                            offered_qos_profiles=qos,
                        )
                    conns[key] = by_name[name_key] = conn
                writer.write(conn, log, data)
    except BaseException:
        writer.close()
        raise
    writer.close()
    return health

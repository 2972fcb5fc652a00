"""``ieds_local``: a python-can interface whose buses of one channel talk across the processes of
this machine, over Unix-domain sockets. No ROS.

A stand-in for a CAN bus where none exists (no SocketCAN ``vcan`` on the machine, and python-can's
``virtual`` interface connects the buses of one process only). On a bench PC use ``socketcan`` on
``vcan0``/``can0`` instead; this interface is for emulated benches and tests.

Semantics (those of a CAN bus seen through SocketCAN):

- ``channel`` is a name (``[A-Za-z0-9_.-]``, at most 64 characters). Every bus of a channel is a
  *member*: it listens on a ``SOCK_SEQPACKET`` socket ``<directory>/<channel>/<pid>-<n>.sock``
  (``directory``: ``$IEDS_LOCALBUS_DIR`` or ``/tmp/ieds-can``).
- :meth:`LocalBus.send` broadcasts the frame to every *other* member (a sender does not receive
  its own frame unless ``receive_own_messages=True``; then it comes back with ``is_rx=False``).
  Members are found in the channel directory when it changes (one ``stat`` per send), so a bus
  that joins hears every frame sent after its socket exists.
- Each sender has one connection per receiver: the frames of one sender arrive in the order they
  were sent. Frames of different senders have no common order (a real bus has one, by
  arbitration); the receive stamp is the receiver's ``time.time()`` when it reads the frame.
- A sender never waits for a receiver. A receiver that does not read fills its connection's
  buffer (``send_buffer_bytes``, about 2 700 frames by default); further frames to it are
  dropped and counted in :attr:`LocalBus.tx_dropped` -- as a real receiver loses frames when its
  receive FIFO overflows while the bus goes on. The other members still get them.
- A member that vanished (its process exited, or crashed and left a socket file) is dropped
  silently (``ECONNREFUSED``, ``ENOENT``, ``EPIPE``); a dead socket file is removed.
- Classic frames (up to 8 bytes) and CAN FD frames (up to 64 bytes, valid FD lengths, BRS/ESI
  flags); remote and error frames pass as they are. A bus opened with ``fd=False`` refuses to
  send FD frames (``can.CanOperationError``) and drops FD frames it receives (counted in
  :attr:`LocalBus.rx_fd_dropped`), as a classic controller cannot take part in them.
- Not emulated: bit timing and bus load (frames take no bus time; ``bitrate`` and
  ``data_bitrate`` are accepted and ignored), arbitration, acknowledgement (a lone sender gets
  no error, as on ``vcan``), error counters and bus-off (:attr:`LocalBus.state` is always
  ACTIVE), hardware filters (python-can's software filters apply).

Wire format of one frame (one datagram, little endian): version ``u8`` (1), flags ``u8`` (bit 0
extended id, 1 remote, 2 error, 3 FD, 4 BRS, 5 ESI), dlc ``u8``, reserved ``u8``, arbitration id
``u32``, sender id ``u32``, sender timestamp ``f64`` (``time.time()`` at send) [s], then the data
bytes (the datagram's length gives their number).

Registered with python-can as the plugin interface ``ieds_local`` (entry point group
``can.interface`` in the package's ``setup.cfg``): ``can.Bus(interface="ieds_local",
channel="bench-1")``.
"""
from __future__ import annotations

import collections
import errno
import itertools
import os
import re
import select
import socket
import struct
import threading
import time
from pathlib import Path
from typing import Any

import can
from can.typechecking import AutoDetectedConfig

#: Interface name under which python-can finds this bus (``can.Bus(interface=...)``).
INTERFACE = "ieds_local"
#: Default directory of the channel directories (``$IEDS_LOCALBUS_DIR`` overrides it).
DEFAULT_DIRECTORY = "/tmp/ieds-can"
WIRE_VERSION = 1
#: version, flags, dlc, reserved, arbitration id, sender id, sender timestamp [s]
HEADER = struct.Struct("<BBBBIId")
FLAG_EXTENDED, FLAG_REMOTE, FLAG_ERROR, FLAG_FD, FLAG_BRS, FLAG_ESI = (1 << i for i in range(6))
CLASSIC_MAX_BYTES, FD_MAX_BYTES = 8, 64
FD_LENGTHS = frozenset((*range(9), 12, 16, 20, 24, 32, 48, 64))
#: Default send buffer per connection [bytes]: about 2 700 small frames in flight per receiver.
DEFAULT_SEND_BUFFER_BYTES = 1 << 20
#: A directory changed this recently is scanned again on every send (mtime granularity) [ns].
RECENT_CHANGE_NS = 100_000_000
_CHANNEL_RE = re.compile(r"^[A-Za-z0-9_.-]{1,64}$")
_GONE = (errno.ECONNREFUSED, errno.ENOENT, errno.EPIPE, errno.ECONNRESET, errno.ENOTCONN)
_counter = itertools.count()


#: Frames read from the sockets in one go (the rest on the next receive).
RX_BURST = 64


def encode_frame(msg: can.Message, sender_id: int, timestamp_s: float) -> bytes:
    """One frame as a datagram (module docstring, *Wire format*).

    Raises:
        ValueError: data longer than the frame type allows, or an invalid FD length.
    """
    data = bytes(msg.data or b"")
    if msg.is_fd:
        if len(data) > FD_MAX_BYTES or len(data) not in FD_LENGTHS:
            raise ValueError(f"CAN FD frame 0x{msg.arbitration_id:X}: {len(data)} data bytes is "
                             f"not a valid FD length ({sorted(FD_LENGTHS)})")
    elif len(data) > CLASSIC_MAX_BYTES:
        raise ValueError(f"classic CAN frame 0x{msg.arbitration_id:X}: {len(data)} data bytes "
                         f"(at most {CLASSIC_MAX_BYTES}; is_fd=True for more)")
    limit = 0x1FFFFFFF if msg.is_extended_id else 0x7FF
    if not 0 <= msg.arbitration_id <= limit and not msg.is_error_frame:
        raise ValueError(f"arbitration id 0x{msg.arbitration_id:X} out of range for "
                         f"{'an extended' if msg.is_extended_id else 'a standard'} id")
    flags = ((FLAG_EXTENDED if msg.is_extended_id else 0) | (FLAG_REMOTE if msg.is_remote_frame
             else 0) | (FLAG_ERROR if msg.is_error_frame else 0) | (FLAG_FD if msg.is_fd else 0)
             | (FLAG_BRS if msg.bitrate_switch else 0)
             | (FLAG_ESI if msg.error_state_indicator else 0))
    dlc = msg.dlc if msg.is_remote_frame else len(data)
    return HEADER.pack(WIRE_VERSION, flags, dlc & 0xFF, 0, msg.arbitration_id & 0xFFFFFFFF,
                       sender_id & 0xFFFFFFFF, timestamp_s) + data


def decode_frame(raw: bytes) -> tuple[can.Message, int, float]:
    """A datagram back to ``(message, sender id, sender timestamp [s])``; the message's
    ``timestamp`` is the sender's (the bus replaces it with the receive time).

    Raises:
        ValueError: too short, unknown version, or a data length the flags do not allow.
    """
    if len(raw) < HEADER.size:
        raise ValueError(f"frame of {len(raw)} bytes is shorter than the {HEADER.size}-byte "
                         f"header")
    version, flags, dlc, _, arb_id, sender, stamp_s = HEADER.unpack_from(raw)
    if version != WIRE_VERSION:
        raise ValueError(f"frame wire version {version} (this bus speaks {WIRE_VERSION})")
    data = raw[HEADER.size:]
    is_fd = bool(flags & FLAG_FD)
    if len(data) > (FD_MAX_BYTES if is_fd else CLASSIC_MAX_BYTES):
        raise ValueError(f"frame 0x{arb_id:X}: {len(data)} data bytes")
    msg = can.Message(
        timestamp=stamp_s, arbitration_id=arb_id, is_extended_id=bool(flags & FLAG_EXTENDED),
        is_remote_frame=bool(flags & FLAG_REMOTE), is_error_frame=bool(flags & FLAG_ERROR),
        is_fd=is_fd, bitrate_switch=bool(flags & FLAG_BRS),
        error_state_indicator=bool(flags & FLAG_ESI),
        dlc=dlc if flags & FLAG_REMOTE else len(data), data=data, check=False)
    return msg, sender, stamp_s


def channel_directory(channel: str, directory: str | os.PathLike[str] | None = None) -> Path:
    """The directory of a channel's member sockets.

    Raises:
        ValueError: a channel name that is not ``[A-Za-z0-9_.-]{1,64}``.
    """
    if not isinstance(channel, str) or not _CHANNEL_RE.match(channel) or channel in (".", ".."):
        raise ValueError(f"ieds_local channel {channel!r}: use 1-64 characters of "
                         f"A-Z a-z 0-9 _ . -")
    base = Path(directory or os.environ.get("IEDS_LOCALBUS_DIR") or DEFAULT_DIRECTORY)
    return base / channel


class LocalBus(can.BusABC):
    """A member of a local CAN channel (module docstring).

    Args:
        channel: the channel name; buses of the same name (in any process of this machine,
            same ``directory``) form one bus.
        receive_own_messages: also receive the frames this bus sends (``is_rx=False``).
        fd: CAN FD capable (default True; False: classic only, see the module docstring).
        directory: where the channel directories live (default ``$IEDS_LOCALBUS_DIR`` or
            ``/tmp/ieds-can``).
        send_buffer_bytes: send buffer per receiver connection [bytes]; frames beyond it are
            dropped for that receiver (:attr:`tx_dropped`).
        bitrate: accepted for ``can.Bus`` compatibility, ignored [bit/s].
        data_bitrate: accepted, ignored [bit/s].
        **kwargs: passed to ``can.BusABC`` (``can_filters``, ...).

    Raises:
        can.CanInitializationError: bad channel name, or the socket cannot be created.
    """

    def __init__(self, channel: Any = "ieds_local", can_filters: Any = None, *,
                 receive_own_messages: bool = False, fd: bool = True,
                 directory: str | os.PathLike[str] | None = None,
                 send_buffer_bytes: int = DEFAULT_SEND_BUFFER_BYTES, bitrate: int | None = None,
                 data_bitrate: int | None = None, **kwargs: Any) -> None:
        try:
            self._dir = channel_directory(str(channel), directory)
        except ValueError as exc:
            raise can.CanInitializationError(str(exc)) from None
        self.channel_info = f"ieds_local channel {channel}"
        self._channel = str(channel)
        self.receive_own_messages = bool(receive_own_messages)
        self.fd = bool(fd)
        self._protocol = can.CanProtocol.CAN_FD if self.fd else can.CanProtocol.CAN_20
        self.send_buffer_bytes = int(send_buffer_bytes)
        self.sender_id = int.from_bytes(os.urandom(4), "little")
        self._name = f"{os.getpid()}-{next(_counter)}.sock"
        #: frames not delivered to a receiver whose buffer was full (counted per receiver)
        self.tx_dropped = 0
        #: frames sent (each counted once, whatever the number of receivers)
        self.tx_frames = 0
        #: frames received
        self.rx_frames = 0
        #: datagrams that were no valid frame
        self.rx_invalid = 0
        #: FD frames dropped by a classic-only bus
        self.rx_fd_dropped = 0
        self._lock = threading.Lock()              # the outgoing connections
        self._peers: dict[str, socket.socket] = {}  # socket file name -> connection
        self._dir_mtime_ns = -1
        self._closed = False
        self._listener = socket.socket(socket.AF_UNIX, socket.SOCK_SEQPACKET)
        try:
            self._bind()
        except OSError as exc:
            self._listener.close()
            raise can.CanInitializationError(
                f"ieds_local channel {channel!r}: cannot listen in {self._dir}: {exc}") from exc
        self._poll = select.epoll()
        self._poll.register(self._listener.fileno(), select.EPOLLIN)
        self._by_fd: dict[int, socket.socket] = {}
        self._rr = 0
        self._rx: collections.deque[can.Message] = collections.deque()  # read, not yet taken
        # readable while the queue holds frames, so fileno() (select, asyncio) sees them
        self._rx_evt = os.eventfd(0, os.EFD_NONBLOCK | os.EFD_CLOEXEC)
        self._rx_flag = False
        self._poll.register(self._rx_evt, select.EPOLLIN)
        super().__init__(channel=channel, can_filters=can_filters, **kwargs)

    # -- membership --
    @property
    def path(self) -> Path:
        """This member's socket file."""
        return self._dir / self._name

    def _bind(self) -> None:
        for _ in range(5):     # a concurrent shutdown may remove the empty directory
            self._dir.mkdir(parents=True, exist_ok=True)
            try:
                self._listener.bind(str(self.path))
                break
            except FileNotFoundError:
                continue
            except OSError as exc:
                if exc.errno != errno.EADDRINUSE:
                    raise
                self.path.unlink(missing_ok=True)   # a crashed process of the same pid
        else:
            raise OSError(errno.ENOENT, f"{self._dir} keeps disappearing")
        self._listener.listen(128)
        self._listener.setblocking(False)

    def _refresh_peers(self) -> None:
        """Connect to members that appeared, forget those whose file is gone (lock held)."""
        try:
            st = os.stat(self._dir)
        except FileNotFoundError:
            return
        recent = time.time_ns() - st.st_mtime_ns < RECENT_CHANGE_NS
        if st.st_mtime_ns == self._dir_mtime_ns and not recent:
            return
        self._dir_mtime_ns = st.st_mtime_ns
        try:
            names = {e.name for e in os.scandir(self._dir) if e.name.endswith(".sock")}
        except FileNotFoundError:
            names = set()
        if not self.receive_own_messages:   # else this bus is a receiver of its own frames
            names.discard(self._name)
        for gone in set(self._peers) - names:
            self._peers.pop(gone).close()
        for name in names - set(self._peers):
            conn = socket.socket(socket.AF_UNIX, socket.SOCK_SEQPACKET)
            try:
                conn.setsockopt(socket.SOL_SOCKET, socket.SO_SNDBUF, self.send_buffer_bytes)
                conn.connect(str(self._dir / name))
                conn.shutdown(socket.SHUT_RD)
                conn.setblocking(False)
            except OSError as exc:
                conn.close()
                if exc.errno == errno.ECONNREFUSED:   # a socket file nobody listens on
                    (self._dir / name).unlink(missing_ok=True)
                continue                             # EAGAIN (backlog full): next change
            self._peers[name] = conn

    # -- python-can API --
    def send(self, msg: can.Message, timeout: float | None = None) -> None:
        """Broadcast ``msg`` to every other member (module docstring). Never blocks.

        Raises:
            can.CanOperationError: the bus is shut down, an FD frame on a classic bus, or a
                frame that cannot be encoded.
        """
        if self._closed:
            raise can.CanOperationError(f"{self.channel_info}: bus is shut down")
        if msg.is_fd and not self.fd:
            raise can.CanOperationError(f"{self.channel_info}: CAN FD frame "
                                        f"0x{msg.arbitration_id:X} on a bus opened with fd=False")
        now_s = time.time()
        try:
            raw = encode_frame(msg, self.sender_id, now_s)
        except ValueError as exc:
            raise can.CanOperationError(f"{self.channel_info}: {exc}") from None
        with self._lock:
            self._refresh_peers()
            dead = []
            for name, conn in self._peers.items():
                try:
                    conn.send(raw)
                except BlockingIOError:
                    self.tx_dropped += 1
                except OSError as exc:
                    if exc.errno not in _GONE:
                        raise can.CanOperationError(
                            f"{self.channel_info}: send to member {name}: {exc}") from exc
                    dead.append(name)
            for name in dead:
                self._peers.pop(name).close()
            self.tx_frames += 1

    def _recv_internal(self, timeout: float | None) -> tuple[can.Message | None, bool]:
        if self._rx:                       # read in the same burst as an earlier frame
            return self._take_queued(), False
        deadline = None if timeout is None else time.monotonic() + timeout
        while True:
            wait = -1.0 if deadline is None else max(0.0, deadline - time.monotonic())
            try:
                events = self._poll.poll(wait)
            except InterruptedError:
                events = []
            except (OSError, ValueError):
                if self._closed:
                    return None, False
                raise
            msg = self._read_ready([fd for fd, _ in events])
            if msg is not None:
                return msg, False
            if deadline is not None and time.monotonic() >= deadline:
                return None, False

    def _read_ready(self, fds: list[int]) -> can.Message | None:
        """The frames waiting on the ready sockets (up to :data:`RX_BURST`, one per sender in
        turn, so each sender's order holds), accepting new connections on the way: the first
        is returned, the rest wait in the receive queue. One ``epoll`` per burst, not per
        frame (a tick of the bench emulator sends six or seven at once)."""
        lfd = self._listener.fileno()
        if lfd in fds:
            fds = fds + self._accept()   # a new connection may hold frames already
        ready = [self._by_fd[fd] for fd in fds if fd in self._by_fd]
        if len(ready) > 1:               # round robin over senders from burst to burst
            k = self._rr % len(ready)
            ready = ready[k:] + ready[:k]
            self._rr += 1
        rx, now, n = self._rx, time.time(), 0
        while ready and n < RX_BURST:
            for conn in list(ready):
                try:
                    raw = conn.recv(HEADER.size + FD_MAX_BYTES)
                except BlockingIOError:
                    ready.remove(conn)
                    continue
                except OSError:
                    raw = b""
                if not raw:                       # the sender shut its bus down
                    ready.remove(conn)
                    self._drop_incoming(conn)
                    continue
                try:
                    msg, sender, _ = decode_frame(raw)
                except ValueError:
                    self.rx_invalid += 1
                    continue
                if msg.is_fd and not self.fd:
                    self.rx_fd_dropped += 1
                    continue
                msg.timestamp = now
                msg.channel = self._channel
                msg.is_rx = sender != self.sender_id
                self.rx_frames += 1
                rx.append(msg)
                n += 1
        if len(rx) > 1 and not self._rx_flag:  # fileno() stays readable while frames wait
            os.eventfd_write(self._rx_evt, 1)
            self._rx_flag = True
        return self._take_queued() if rx else None

    def _take_queued(self) -> can.Message:
        msg = self._rx.popleft()
        if not self._rx and self._rx_flag:
            try:
                os.eventfd_read(self._rx_evt)
            except BlockingIOError:
                pass
            self._rx_flag = False
        return msg

    def _accept(self) -> list[int]:
        """Accept the waiting connections of new senders; returns their descriptors."""
        new: list[int] = []
        while True:
            try:
                conn, _ = self._listener.accept()
            except OSError:                  # BlockingIOError: none left
                return new
            conn.setblocking(False)
            self._by_fd[conn.fileno()] = conn
            self._poll.register(conn.fileno(), select.EPOLLIN | select.EPOLLRDHUP)
            new.append(conn.fileno())

    def _drop_incoming(self, conn: socket.socket) -> None:
        fd = conn.fileno()
        self._by_fd.pop(fd, None)
        try:
            self._poll.unregister(fd)
        except (OSError, ValueError):
            pass
        conn.close()

    def fileno(self) -> int:
        """A file descriptor that is readable when a frame (or a new member's connection)
        waits: an epoll descriptor over this member's sockets and the receive queue (frames
        read in one burst, not yet taken; for ``select``/asyncio)."""
        return self._poll.fileno()

    @property
    def state(self) -> can.BusState:
        """Always ACTIVE: this bus has no error counters (module docstring)."""
        return can.BusState.ACTIVE

    @state.setter
    def state(self, new_state: can.BusState) -> None:
        raise NotImplementedError(f"{self.channel_info}: the bus state cannot be set")

    def shutdown(self) -> None:
        """Leave the channel: close every socket, remove this member's socket file and the
        channel directory once it is empty (idempotent)."""
        if self._closed:
            return
        self._closed = True
        super().shutdown()
        with self._lock:
            for conn in self._peers.values():
                conn.close()
            self._peers.clear()
        for conn in list(self._by_fd.values()):
            conn.close()
        self._by_fd.clear()
        self._listener.close()
        self._poll.close()
        os.close(self._rx_evt)
        self._rx.clear()
        self.path.unlink(missing_ok=True)
        try:
            self._dir.rmdir()
        except OSError:
            pass                      # other members, or gone already

    def members(self) -> list[str]:
        """Socket file names of the other members this bus currently sends to."""
        with self._lock:
            self._refresh_peers()
            return sorted(self._peers)

    def stats(self) -> dict[str, int]:
        """Plain counters (frames sent / received / dropped / invalid)."""
        return {"tx_frames": self.tx_frames, "tx_dropped": self.tx_dropped,
                "rx_frames": self.rx_frames, "rx_invalid": self.rx_invalid,
                "rx_fd_dropped": self.rx_fd_dropped}

    @staticmethod
    def _detect_available_configs() -> list[AutoDetectedConfig]:
        base = Path(os.environ.get("IEDS_LOCALBUS_DIR") or DEFAULT_DIRECTORY)
        try:
            return [{"interface": INTERFACE, "channel": d.name}
                    for d in sorted(base.iterdir()) if d.is_dir()]
        except OSError:
            return []

"""Thin python-can glue: open the bus of a profile, receive into codec + core, send periodically,
and write a CAN log (ASC or BLF) beside the bag.

- :func:`open_bus`: ``can.Bus(interface=..., channel=..., bitrate=..., fd=..., data_bitrate=...)``
  from a :class:`BenchProfile`; ``udp_multicast`` is refused here too.
- :class:`FrameListener`: a ``can.Listener`` that decodes every frame with the codec, hands
  accepted frames to the core (and a callback) with hardware and host receive stamps, and turns
  SocketCAN error frames into bus errors (bus-off -> FAULT; "restarted" -> recovery).
- :class:`PeriodicSender`: one message per cycle with a fresh alive counter and CRC, its content
  taken at send time from a callback (so the watchdog acts on every frame). Mode ``bus`` uses
  ``bus.send_periodic(..., modifier_callback=...)``; mode ``thread`` a steady-clock thread of its
  own (also the fallback when the interface cannot send periodically).
- :class:`CanLog`: ``can.Logger`` (``.asc`` -> ASCWriter, ``.blf`` -> BLFWriter), thread-safe,
  logging received and sent frames.
- :class:`HostLoop`: the host side around a :class:`BridgeCore` in one loop (own thread, or
  driven by the bench emulator's tick): the default (profile ``periodic: loop``/``auto``).
- :class:`BenchBus`: the host side with a Notifier and a :class:`PeriodicSender` (profile
  ``periodic: bus``/``thread``).
"""
from __future__ import annotations

import abc
import copy
import math
import threading
import time
import warnings
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Self

import can

from ieds_bench_bridge.can.bridge_core import BridgeCore, BridgeState, BusErrorKind
from ieds_bench_bridge.can.codec import BenchCodec, DecodedFrame, Rejection
from ieds_bench_bridge.can.profile import FORBIDDEN_INTERFACES, BenchProfile
from ieds_bench_bridge.can.schedule import DEFAULT_BURST_FRAMES, TxSchedule
from ieds_bench_bridge.errors import IedsBridgeError

Clock = Callable[[], float]

_pause = time.sleep  # time.sleep(0) releases the GIL

# SocketCAN error frame classes (linux/can/error.h), in the arbitration id of an error frame.
CAN_ERR_TX_TIMEOUT = 0x001
CAN_ERR_LOSTARB = 0x002
CAN_ERR_CRTL = 0x004
CAN_ERR_PROT = 0x008
CAN_ERR_TRX = 0x010
CAN_ERR_ACK = 0x020
CAN_ERR_BUSOFF = 0x040
CAN_ERR_BUSERROR = 0x080
CAN_ERR_RESTARTED = 0x100
# Controller status in data[1] of a CAN_ERR_CRTL frame.
CAN_ERR_CRTL_RX_WARNING = 0x04
CAN_ERR_CRTL_TX_WARNING = 0x08
CAN_ERR_CRTL_RX_PASSIVE = 0x10
CAN_ERR_CRTL_TX_PASSIVE = 0x20
CAN_ERR_CRTL_ACTIVE = 0x40


class StartStop(abc.ABC):
    """What runs between ``start()`` and ``stop()`` (a bus, a loop thread, the emulator) is
    also a context manager: ``with x:`` starts it and stops it, on an exception too."""

    @abc.abstractmethod
    def start(self) -> Self:
        """Start running; returns the object itself."""

    @abc.abstractmethod
    def stop(self) -> None:
        """Stop running (idempotent)."""

    def __enter__(self) -> Self:
        return self.start()

    def __exit__(self, *exc: object) -> None:
        self.stop()


def open_bus(profile: BenchProfile, **overrides: Any) -> can.BusABC:
    """Open the python-can bus a profile describes.

    Args:
        profile: the bench profile.
        **overrides: keyword arguments for ``can.Bus`` that win over the profile's.

    Returns:
        The bus (the caller shuts it down).

    Raises:
        IedsBridgeError: ``udp_multicast`` requested, or python-can cannot open the bus
            (message names interface and channel).
    """
    kwargs: dict[str, Any] = {"interface": profile.interface, "channel": profile.channel}
    if profile.interface == "virtual":
        # the virtual bus has no bit rate; its protocol flag says whether FD frames are expected
        kwargs["protocol"] = can.CanProtocol.CAN_FD if profile.fd else can.CanProtocol.CAN_20
    else:
        kwargs["bitrate"] = profile.bitrate
        if profile.fd:
            kwargs.update(fd=True, data_bitrate=profile.data_bitrate)
    kwargs.update(profile.bus_options)
    kwargs.update(overrides)
    if kwargs.get("interface") in FORBIDDEN_INTERFACES:
        name = kwargs["interface"]
        raise IedsBridgeError(f"interface {name!r} is refused: {FORBIDDEN_INTERFACES[name]}")
    try:
        return can.Bus(**kwargs)
    except Exception as exc:  # python-can and drivers raise many types
        raise IedsBridgeError(
            f"cannot open CAN bus interface={kwargs['interface']!r} "
            f"channel={kwargs['channel']!r}: {exc}"
        ) from exc


@dataclass(frozen=True)
class ReceivedFrame:
    """An accepted frame with both stamps.

    Attributes:
        frame: the decoded frame.
        hw_stamp_s: the interface's timestamp (``can.Message.timestamp``, epoch seconds).
        host_stamp_ns: host receive time (``time.monotonic_ns()``, steady clock).
        is_fd: arrived as a CAN FD frame.
    """

    frame: DecodedFrame
    hw_stamp_s: float
    host_stamp_ns: int
    is_fd: bool


def classify_error_frame(msg: can.Message) -> tuple[BusErrorKind | None, bool, str]:
    """Meaning of a SocketCAN error frame.

    Returns:
        ``(kind, recovered, detail)``: the bus error to report (None if none), whether the
        controller reports it is back (restarted / error-active), and a short description.
    """
    cls = msg.arbitration_id
    data = bytes(msg.data) + bytes(8)
    parts = []
    kind: BusErrorKind | None = None
    recovered = False
    if cls & CAN_ERR_BUSOFF:
        kind = BusErrorKind.BUS_OFF
        parts.append("bus-off")
    if cls & CAN_ERR_RESTARTED:
        recovered = True
        parts.append("controller restarted")
    if cls & CAN_ERR_CRTL:
        ctrl = data[1]
        if ctrl & (CAN_ERR_CRTL_RX_PASSIVE | CAN_ERR_CRTL_TX_PASSIVE):
            kind = kind or BusErrorKind.ERROR_PASSIVE
            parts.append("error passive")
        elif ctrl & (CAN_ERR_CRTL_RX_WARNING | CAN_ERR_CRTL_TX_WARNING):
            kind = kind or BusErrorKind.ERROR_WARNING
            parts.append("error warning")
        if ctrl & CAN_ERR_CRTL_ACTIVE:
            recovered = True
            parts.append("error active")
    if cls & (CAN_ERR_TX_TIMEOUT | CAN_ERR_ACK):
        kind = kind or BusErrorKind.TX_FAILED
        parts.append("no ACK" if cls & CAN_ERR_ACK else "tx timeout")
    if cls & (CAN_ERR_PROT | CAN_ERR_TRX | CAN_ERR_BUSERROR | CAN_ERR_LOSTARB):
        kind = kind or BusErrorKind.RX_ERROR
        parts.append("protocol/transceiver error")
    return kind, recovered, ", ".join(parts) or f"error frame 0x{cls:X}"


class FrameListener(can.Listener):
    """Decode every received frame; feed the core; never raise into the Notifier.

    Args:
        codec: the bench codec (counts every rejection).
        core: the bridge core to feed (None: decode only, e.g. the bench emulator).
        on_frame: called with each :class:`ReceivedFrame` (in the Notifier's thread).
        on_rejection: called with each :class:`Rejection`.
        clock: steady clock for the core [s].
    """

    def __init__(
        self,
        codec: BenchCodec,
        core: BridgeCore | None = None,
        *,
        on_frame: Callable[[ReceivedFrame], None] | None = None,
        on_rejection: Callable[[Rejection], None] | None = None,
        clock: Clock = time.monotonic,
    ) -> None:
        self.codec = codec
        self.core = core
        self.on_frame = on_frame
        self.on_rejection = on_rejection
        self.clock = clock
        self.error_frames = 0
        self.callback_errors = 0
        self.last_rx_s: float | None = None

    def on_message_received(self, msg: can.Message) -> None:
        now_s = self.clock()
        host_ns = time.monotonic_ns()
        try:
            if msg.is_error_frame:
                self.error_frames += 1
                kind, recovered, detail = classify_error_frame(msg)
                if self.core is not None:
                    if kind is not None:
                        self.core.on_bus_error(kind, now_s, detail)
                    if recovered:
                        self.codec.reset()
                        self.core.on_bus_recovered(now_s)
                return
            self.last_rx_s = now_s
            result = self.codec.decode(
                msg.arbitration_id, msg.data, is_fd=msg.is_fd, is_extended_id=msg.is_extended_id
            )
            if isinstance(result, DecodedFrame):
                if self.core is not None:
                    self.core.on_feedback(result, now_s)
                if self.on_frame is not None:
                    self.on_frame(ReceivedFrame(result, msg.timestamp, host_ns, msg.is_fd))
            elif self.on_rejection is not None:
                self.on_rejection(result)
        except Exception:  # a callback bug must not stop reception; it is counted
            self.callback_errors += 1

    def on_error(self, exc: Exception) -> None:
        """The Notifier's bus raised while receiving."""
        if self.core is not None:
            self.core.on_bus_error(BusErrorKind.RX_ERROR, self.clock(), str(exc))


def check_bus_state(bus: can.BusABC, core: BridgeCore, codec: BenchCodec,
                    last_state: can.BusState, now_s: float) -> can.BusState:
    """The interface's bus state into the core: bus-off -> FAULT, error passive -> WARN, and
    ACTIVE again after ERROR -> the recovery (the codec forgets its counters). Returns the
    state read (ACTIVE for interfaces without state support)."""
    try:
        state = bus.state
    except Exception:  # interfaces without state support
        state = can.BusState.ACTIVE
    if state is can.BusState.ERROR:
        core.on_bus_error(BusErrorKind.BUS_OFF, now_s, "interface: bus state ERROR")
    elif state is can.BusState.PASSIVE:
        core.on_bus_error(BusErrorKind.ERROR_PASSIVE, now_s, "error passive")
    elif last_state is can.BusState.ERROR:
        # the interface reports the bus active again: that is the recovery
        codec.reset()
        core.on_bus_recovered(now_s)
    return state


class CanLog(can.Listener):
    """Thread-safe CAN log: ``.asc`` (ASCWriter) or ``.blf`` (BLFWriter) via ``can.Logger``.

    Args:
        path: log file; the suffix picks the format.
    """

    def __init__(self, path: str | Path) -> None:
        self.path = Path(path)
        if self.path.suffix.lower() not in (".asc", ".blf"):
            raise IedsBridgeError(f"CAN log {self.path}: use a .asc or .blf file")
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self._writer = can.Logger(str(self.path))
        self._lock = threading.Lock()
        self._closed = False
        self.frames = 0
        self.errors = 0
        self.last_error = ""

    def _write(self, msg: can.Message) -> None:
        # One bus per log: channel 1. (The writers turn a channel name's trailing digits into a
        # channel number, which overflows for virtual channel names such as "bench-1234567".)
        msg.channel = 0
        with self._lock:
            if self._closed:
                return
            try:
                self._writer.on_message_received(msg)
                self.frames += 1
            except Exception as exc:  # never into the Notifier: it would stop receiving
                self.errors += 1
                self.last_error = str(exc)

    def on_message_received(self, msg: can.Message) -> None:
        self._write(copy.copy(msg))

    def log_tx(self, msg: can.Message) -> None:
        """Log a frame this host sent (marked Tx)."""
        out = copy.copy(msg)
        out.is_rx = False
        out.data = bytearray(msg.data)
        self._write(out)

    def stop(self) -> None:
        """Flush and close (idempotent)."""
        with self._lock:
            if not self._closed:
                self._closed = True
                self._writer.stop()


def can_log_path(directory: str | Path, profile: BenchProfile, stem: str = "can") -> Path | None:
    """Where the CAN log goes beside a bag: ``<directory>/<stem>.<asc|blf>`` (None: no log)."""
    if profile.can_log == "none":
        return None
    return Path(directory) / f"{stem}.{profile.can_log}"


SignalsFn = Callable[[str, float], Mapping[str, Any]]


class PeriodicSender:
    """Send messages at their cycle times with a fresh counter, CRC and content per frame, and
    at once on event (:meth:`send_event`, from the caller's thread).

    Args:
        bus: an open bus.
        codec: encodes (clamping; clamps are counted in the codec's stats).
        cycle_times_s: cycle time per message name [s].
        signals_fn: ``(name, now_s) -> signals`` called for every frame at send time.
        fd: send CAN FD frames (FD-only messages always go as FD).
        brs: bit-rate switch for FD frames.
        mode: ``bus`` (``bus.send_periodic``) or ``thread`` (own steady-clock thread); ``auto`` =
            ``bus``, falling back to ``thread`` if the interface refuses.
        clock: steady clock passed to ``signals_fn`` [s].
        on_sent: called with every frame sent (e.g. :meth:`CanLog.log_tx`).
        on_tx_error: called with the exception when a send fails (thread mode).
        event_names: messages also sent on event (:meth:`send_event`): the own thread's
            schedule (:class:`~ieds_bench_bridge.can.schedule.TxSchedule`) sends them in
            every mode, since a python-can task cannot restart its cycle without a thread
            hand-off.
        burst_frames: frames a message may save up for events (the rate limit, see
            :class:`~ieds_bench_bridge.can.schedule.TxSchedule`).
    """

    def __init__(
        self,
        bus: can.BusABC,
        codec: BenchCodec,
        cycle_times_s: Mapping[str, float],
        signals_fn: SignalsFn,
        *,
        fd: bool = False,
        brs: bool = True,
        mode: str = "auto",
        clock: Clock = time.monotonic,
        on_sent: Callable[[can.Message], None] | None = None,
        on_tx_error: Callable[[Exception], None] | None = None,
        event_names: tuple[str, ...] = (),
        burst_frames: float = DEFAULT_BURST_FRAMES,
    ) -> None:
        if mode not in ("auto", "bus", "thread"):
            raise IedsBridgeError(f"periodic mode must be auto, bus or thread, got {mode!r}")
        for name in cycle_times_s:
            codec.message(name)  # unknown names fail here, not in a send thread
        bad = [n for n in event_names if n not in cycle_times_s]
        if bad:
            raise IedsBridgeError(
                f"PeriodicSender: event message(s) {', '.join(bad)} have no cycle time "
                f"(cyclic: {', '.join(cycle_times_s)})")
        self.bus = bus
        self.codec = codec
        self.cycle_times_s = dict(cycle_times_s)
        self.signals_fn = signals_fn
        self.fd = fd
        self.brs = brs
        self.requested_mode = mode
        self.mode = ""  # the mode actually running
        self.clock = clock
        self.on_sent = on_sent
        self.on_tx_error = on_tx_error
        self.event_names = tuple(event_names)
        self.sent: dict[str, int] = dict.fromkeys(self.cycle_times_s, 0)
        self.fill_errors = 0
        self.tx_errors = 0
        self.last_error = ""
        self.burst_frames = burst_frames
        self.schedule = TxSchedule(self.cycle_times_s, burst_frames)
        self._tasks: dict[str, can.broadcastmanager.CyclicSendTaskABC] = {}
        self._thread: threading.Thread | None = None
        self._own_names: tuple[str, ...] = ()  # the messages the own thread sends
        self._msgs = {name: self._message(name) for name in self.cycle_times_s}
        self._stop = threading.Event()
        self._count_lock = threading.Lock()
        # schedule decision + content + counter + bus.send of one frame are one step under
        # this lock, whichever thread sends: one counter sequence per message on the bus
        self._send_lock = threading.Lock()
        self._kick = threading.Event()         # wake the send thread (schedule changed)
        self._restart_lock = threading.Lock()  # bus mode: one task restart at a time

    def _message(self, name: str) -> can.Message:
        spec = self.codec.message(name)
        is_fd = self.fd or spec.is_fd
        return can.Message(
            arbitration_id=spec.frame_id,
            data=bytearray(spec.length_bytes),
            is_extended_id=spec.is_extended,
            is_fd=is_fd,
            bitrate_switch=is_fd and self.brs,
        )

    def send_event(self, names: tuple[str, ...] | list[str]) -> int:
        """Send ``names`` now from the calling thread (their content just changed), each
        restarting its cycle there, within the schedule's rate limit (a deferred one goes with
        the message's next frame, whose content is taken then). Returns the frames sent.
        Errors are counted, never raised."""
        if not self.mode:
            return 0
        n = 0
        with self._send_lock:
            now = time.perf_counter()
            for name in names:
                if name in self._own_names and self.schedule.event(name, now):
                    n += self._send_locked(name)
        return n

    def send_now(self, name: str) -> None:
        """Send ``name`` at once and restart its cycle there (cyclic and on change: its
        content just changed). Each message keeps one sender, so its alive counter never
        goes backwards on the bus: the own thread's messages are sent from the calling thread
        under the send lock (:meth:`send_event`); bus mode restarts that message's task
        (python-can sends a new task's first frame at once). Errors are counted, never
        raised."""
        if name not in self.cycle_times_s or not self.mode:
            return
        if name in self._own_names:
            self.send_event((name,))
            return
        with self._restart_lock:
            task = self._tasks.get(name)
            if task is None:
                return
            try:
                task.stop()
                thread = getattr(task, "thread", None)
                if thread is not None and thread is not threading.current_thread():
                    thread.join(timeout=1.0)
                self._tasks[name] = self._bus_task(name)
            except Exception as exc:  # noqa: BLE001 - the core hears about it
                with self._count_lock:
                    self.tx_errors += 1
                    self.last_error = f"{name}: {exc}"
                if self.on_tx_error is not None:
                    self.on_tx_error(exc)

    def _fill(self, name: str, msg: can.Message) -> None:
        """Put the current content, counter and CRC into ``msg`` (in place)."""
        try:
            frame = self.codec.encode_frame(name, self.signals_fn(name, self.clock()), clamp=True)
        except Exception as exc:
            with self._count_lock:
                self.fill_errors += 1
                self.last_error = f"{name}: {exc}"
            raise
        msg.data = bytearray(frame.data)
        msg.dlc = len(frame.data)
        msg.timestamp = time.time()
        with self._count_lock:
            self.sent[name] += 1
        if self.on_sent is not None:
            self.on_sent(msg)

    def _send_locked(self, name: str) -> int:
        """Fill and send one frame of ``name`` (the send lock held); 1 if sent."""
        msg = self._msgs[name]
        try:
            self._fill(name, msg)
            self.bus.send(msg)
        except Exception as exc:  # keep sending; the core hears about it
            with self._count_lock:
                self.tx_errors += 1
                self.last_error = f"{name}: {exc}"
            if self.on_tx_error is not None:
                self.on_tx_error(exc)
            return 0
        return 1

    def start(self) -> None:
        """Start sending (``bus`` mode falls back to ``thread`` if the interface refuses)."""
        if self.mode:
            return
        self._stop.clear()
        own: tuple[str, ...] = tuple(self.cycle_times_s)
        mode = "thread"
        if self.requested_mode in ("auto", "bus"):
            try:
                self._start_bus_tasks([n for n in self.cycle_times_s
                                       if n not in self.event_names])
                own = self.event_names
                mode = "bus"
            except (NotImplementedError, can.CanError) as exc:
                self.stop_tasks()
                if self.requested_mode == "bus":
                    raise IedsBridgeError(f"bus.send_periodic failed: {exc}") from exc
        self._own_names = own
        self.schedule = TxSchedule(self.cycle_times_s, self.burst_frames)
        if own:
            self._thread = threading.Thread(target=self._run, name="ieds-can-periodic",
                                            daemon=True)
            self._thread.start()
        self.mode = mode

    def _bus_task(self, name: str) -> can.broadcastmanager.CyclicSendTaskABC:
        msg = self._message(name)

        def modify(m: can.Message, _name: str = name) -> None:
            self._fill(_name, m)

        with warnings.catch_warnings():
            # socketcan warns that a modifier callback makes it use a thread: that is intended
            warnings.simplefilter("ignore")
            return self.bus.send_periodic(msg, self.cycle_times_s[name],
                                          modifier_callback=modify)

    def _start_bus_tasks(self, names: list[str]) -> None:
        for name in names:
            self._tasks[name] = self._bus_task(name)

    def _run(self) -> None:
        names = self._own_names
        sched = self.schedule
        lock, kick, stop = self._send_lock, self._kick, self._stop
        while not stop.is_set():
            with lock:
                now = time.perf_counter()
                for name in sched.due(now, names):
                    self._send_locked(name)
                next_due = sched.next_due_s(names)
            delay = (next_due if next_due is not None else now + 0.01) - time.perf_counter()
            if delay > 0:
                kick.wait(delay)
                kick.clear()

    def dead_tasks(self) -> list[str]:
        """Messages whose ``bus`` mode task thread has stopped (a send raised)."""
        dead = []
        for name, task in self._tasks.items():
            thread = getattr(task, "thread", None)
            if thread is not None and not thread.is_alive():
                dead.append(name)
        return dead

    def stop_tasks(self) -> None:
        for task in self._tasks.values():
            try:
                task.stop()
            except Exception:  # a task of a bus already shut down
                pass
            # python-can's task thread may be inside a send: let it finish before the bus
            # is shut down (else it raises "closed bus" in its thread)
            thread = getattr(task, "thread", None)
            if thread is not None and thread is not threading.current_thread():
                thread.join(timeout=1.0)
        self._tasks.clear()

    def stop(self) -> None:
        """Stop sending (idempotent)."""
        self._stop.set()
        self._kick.set()
        self.stop_tasks()
        if self._thread is not None:
            self._thread.join(timeout=1.0)
            self._thread = None
        self.mode = ""

    def restart(self) -> None:
        """Stop and start again (after the bus came back)."""
        self.stop()
        self.start()


class BenchBus(StartStop):
    """The host side on a bus: receive into codec + core, send the core's frames, log.

    Args:
        profile: the bench profile.
        core: the bridge core (default: a new one from the profile).
        codec: the codec (default: a new one from the profile's DBC).
        bus: an already open bus (default: :func:`open_bus`; then :meth:`stop` shuts it down).
        log_path: CAN log file (``.asc``/``.blf``); None: no log.
        on_frame: called with each accepted :class:`ReceivedFrame`.
        clock: steady clock [s].
        burst_frames: frames a command message may save up for events (rate limit).
    """

    def __init__(
        self,
        profile: BenchProfile,
        *,
        core: BridgeCore | None = None,
        codec: BenchCodec | None = None,
        bus: can.BusABC | None = None,
        log_path: str | Path | None = None,
        on_frame: Callable[[ReceivedFrame], None] | None = None,
        clock: Clock = time.monotonic,
        burst_frames: float = DEFAULT_BURST_FRAMES,
    ) -> None:
        self.profile = profile
        self.burst_frames = burst_frames
        self.codec = codec or profile.codec()
        self.core = core or BridgeCore(profile)
        self.clock = clock
        self._own_bus = bus is None
        self._bus = bus
        self.log_path = Path(log_path) if log_path is not None else None
        self.log: CanLog | None = None
        self.listener = FrameListener(self.codec, self.core, on_frame=on_frame, clock=clock)
        self.notifier: can.Notifier | None = None
        self.sender: PeriodicSender | None = None
        self._fault_seen = False
        self._last_state = can.BusState.ACTIVE

    @property
    def bus(self) -> can.BusABC:
        if self._bus is None:
            raise IedsBridgeError("BenchBus is not started")
        return self._bus

    def start(self) -> Self:
        """Open the bus, start receiving, logging and periodic sending."""
        if self._bus is None:
            self._bus = open_bus(self.profile)
        listeners: list[can.Listener] = [self.listener]
        if self.log_path is not None:
            self.log = CanLog(self.log_path)
            listeners.append(self.log)
        self.notifier = can.Notifier(self._bus, listeners, timeout=0.05)
        self.sender = PeriodicSender(
            self._bus,
            self.codec,
            self.core.config.host_cycle_times_s,
            self.core.frame_signals,
            fd=self.profile.fd,
            brs=self.profile.brs,
            # loop/auto profiles mean HostLoop; a BenchBus built on one picks as before
            mode=self.profile.periodic if self.profile.periodic in ("bus", "thread") else "auto",
            clock=self.clock,
            on_sent=self.log.log_tx if self.log is not None else None,
            on_tx_error=self._on_tx_error,
            event_names=self.core.event_messages,
            burst_frames=self.burst_frames,
        )
        self.sender.start()
        self.core.on_change = self.sender.send_now
        return self

    def send_command_frames(self) -> int:
        """A command just reached the core: its frames (MC_Command, MC_HarmonicVoltage) go
        out now from the calling thread, content from the core (:meth:`PeriodicSender.
        send_event`). Returns the frames sent (0: not started, or rate-limited)."""
        sender = self.sender
        return sender.send_event(self.core.event_messages) if sender is not None else 0

    def _on_tx_error(self, exc: Exception) -> None:
        self.core.on_bus_error(BusErrorKind.TX_FAILED, self.clock(), str(exc))

    def send_once(self, name: str, signals: Mapping[str, Any]) -> None:
        """Send one frame now (counter and CRC filled)."""
        frame = self.codec.encode_frame(name, signals)
        is_fd = self.profile.fd or frame.is_fd
        msg = can.Message(
            arbitration_id=frame.arbitration_id, data=frame.data,
            is_extended_id=self.codec.message(name).is_extended,
            is_fd=is_fd, bitrate_switch=is_fd and self.profile.brs,
        )
        self.bus.send(msg)
        if self.log is not None:
            msg.timestamp = time.time()
            self.log.log_tx(msg)

    def poll(self) -> None:
        """Supervise (call at a few Hz): bus state, dead send tasks, recovery after bus-off."""
        now_s = self.clock()
        self._last_state = check_bus_state(self.bus, self.core, self.codec, self._last_state,
                                           now_s)
        sender = self.sender
        dead = sender.dead_tasks() if sender is not None else []
        if dead:
            self.core.on_bus_error(
                BusErrorKind.TX_FAILED, now_s, f"periodic send stopped: {', '.join(dead)}"
            )
        if self.core.state is BridgeState.FAULT:
            self._fault_seen = True
        elif self._fault_seen:
            # the core left FAULT (error frame "restarted" or recover()): resume sending
            self._fault_seen = False
            if sender is not None:
                sender.restart()
        elif dead and sender is not None:
            sender.restart()

    def recover(self) -> None:
        """Explicit recovery after bus-off (operator or supervisor decision)."""
        self.codec.reset()
        self.core.on_bus_recovered(self.clock())
        self.poll()

    def stats(self) -> dict[str, Any]:
        """Plain counters: codec, sender, listener, log."""
        sender = self.sender
        return bus_stats(self.codec, self.listener, self.log, self.log_path,
                         sent=dict(sender.sent) if sender is not None else {},
                         periodic_mode=sender.mode if sender is not None else "",
                         tx_errors=sender.tx_errors if sender is not None else 0)

    def stop(self) -> None:
        """Stop sending, receiving and logging; shut the bus down if this object opened it."""
        if self.sender is not None:
            self.sender.stop()
        if self.notifier is not None:
            self.notifier.stop(timeout=1.0)
            self.notifier = None
        if self.log is not None:
            self.log.stop()
        if self._own_bus and self._bus is not None:
            self._bus.shutdown()
            self._bus = None


class HostLoop(StartStop):
    """The host side on a bus in one loop: the default hardware path and the one-process bench.

    Each pass sends the host frames the core's schedule says are due
    (:meth:`BridgeCore.frames_due`: content taken at send time, fresh counter and CRC, clamped
    by the codec), then waits on the bus (``bus.recv``: ``select`` on the socket of SocketCAN or
    ``ieds_local``, the queue of python-can's ``virtual`` bus) until the next frame is due or a
    frame arrives, and hands what arrived to a :class:`FrameListener` (decode -> core ->
    ``on_frame``). One thread instead of a Notifier, a send thread and python-can's task threads,
    which queued on one GIL: a frame waited behind the others' work.

    A command's frames (MC_Command, MC_HarmonicVoltage) go out from the thread that delivered the
    command (:meth:`send_command_frames`, the node's DDS callback), and a changed dynamometer
    command from the thread that changed it (:meth:`send_due`): no hand-off to the loop. One lock
    covers schedule, content, counter, CRC and send, so each message keeps one counter sequence.

    Two ways to run it:

    - :meth:`start`: its own thread (``ieds-can-loop``, the caller's scheduling policy and
      priority, so SCHED_FIFO where the node has it);
    - driven: the bench emulator's tick thread calls :meth:`before_tick` (send what is due) and
      :meth:`after_tick` (take what arrived) around every tick (the one-process sim-can bench).

    Args:
        profile: the bench profile.
        core: the bridge core.
        bus: the host's bus (shut down by :meth:`stop`).
        log_path: CAN log (``.asc``/``.blf``) or None.
        on_frame: called with each accepted :class:`ReceivedFrame`.
        clock: steady clock of the schedule and the receive times [s] (lockstep: simulated).
        codec: the codec (default: a new one from the profile's DBC).
        max_wait_s: longest wait on the bus in one pass [s] (a stop is seen within it).
    """

    def __init__(self, profile: BenchProfile, core: BridgeCore, bus: can.BusABC,
                 log_path: str | Path | None = None,
                 on_frame: Callable[[ReceivedFrame], None] | None = None,
                 clock: Clock = time.monotonic, *, codec: BenchCodec | None = None,
                 max_wait_s: float = 0.05) -> None:
        self.profile = profile
        self.core = core
        self.bus: can.BusABC | None = bus
        self.codec = codec or profile.codec()
        self.listener = FrameListener(self.codec, core, on_frame=on_frame, clock=clock)
        self.clock = clock
        self.max_wait_s = max_wait_s
        self.log_path = Path(log_path) if log_path is not None else None
        self.log = CanLog(self.log_path) if self.log_path is not None else None
        self.sent: dict[str, int] = dict.fromkeys(core.config.host_cycle_times_s, 0)
        self.on_sent: Callable[[can.Message], None] | None = None  # every frame sent (tools)
        self.tx_errors = 0
        self.loop_errors = 0
        self.last_error = ""
        self.mode = "driven"
        self._names = tuple(core.config.host_cycle_times_s)
        self._msgs = {n: self._message(n) for n in self._names}
        self._tx_lock = threading.Lock()   # loop / emulator thread (cyclic) vs. DDS (events)
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self._last_state = can.BusState.ACTIVE

    def _message(self, name: str) -> can.Message:
        spec = self.codec.message(name)
        is_fd = self.profile.fd or spec.is_fd
        return can.Message(arbitration_id=spec.frame_id, data=bytearray(spec.length_bytes),
                           is_extended_id=spec.is_extended, is_fd=is_fd,
                           bitrate_switch=is_fd and self.profile.brs)

    # ---- sending ------------------------------------------------------------------------------

    def send_due(self, now_s: float | None = None) -> int:
        """Send the host frames due now (any thread); returns the frames sent."""
        with self._tx_lock:
            if self.bus is None:
                return 0
            now = self.clock() if now_s is None else now_s
            return self._send_locked(self.core.frames_due(now))

    def on_change(self, _name: str) -> None:
        """The core's ``on_change``: a changed message goes out at once (with anything due)."""
        self.send_due()

    def send_command_frames(self) -> int:
        """A command just reached the core: its frames go out now from the calling thread (the
        node's DDS callback), within the core's rate limit (:meth:`BridgeCore.event_frames`).
        Returns the frames sent (0: stopped, or rate-limited)."""
        with self._tx_lock:
            if self.bus is None:
                return 0
            return self._send_locked(self.core.event_frames(self.core.event_messages,
                                                            self.clock()))

    def _send_locked(self, frames: list[tuple[str, dict[str, Any]]]) -> int:
        bus = self.bus
        n = 0
        for name, signals in frames:
            msg = self._msgs[name]
            try:
                frame = self.codec.encode_frame(name, signals, clamp=True)
                msg.data = bytearray(frame.data)
                msg.dlc = len(frame.data)
                msg.timestamp = time.time()
                bus.send(msg)  # type: ignore[union-attr]
            except Exception as exc:  # noqa: BLE001 - keep the bench running; the core hears
                self.tx_errors += 1
                self.last_error = f"{name}: {exc}"
                self.core.on_bus_error(BusErrorKind.TX_FAILED, self.clock(), self.last_error)
                continue
            n += 1
            self.sent[name] += 1
            if self.log is not None:
                self.log.log_tx(msg)
            if self.on_sent is not None:
                self.on_sent(msg)
        return n

    # ---- receiving ----------------------------------------------------------------------------

    def _take(self, msg: can.Message | None, until_s: float = math.inf,
              share_gil: bool = False) -> None:
        """Hand ``msg`` and the frames already waiting to the log and the listener, until none
        waits or the clock reaches ``until_s`` (a host frame is due: a stream of feedback
        faster than it is decoded must not hold the commands back).

        ``share_gil``: let other threads take the GIL between two frames. A ready frame comes
        out of ``bus.recv`` without the GIL being released (python-can's ``virtual`` queue),
        so a burst would otherwise keep the node's DDS thread -- the command path -- waiting a
        GIL switch interval for every step it takes (measured: commands queued 10 ms deep)."""
        bus, listener, log, clock, pause = self.bus, self.listener, self.log, self.clock, _pause
        while msg is not None:
            if log is not None:
                log.on_message_received(msg)
            listener.on_message_received(msg)
            if bus is None or clock() >= until_s:
                return
            if share_gil:
                pause(0)
            msg = bus.recv(0.0)

    # ---- driven by the emulator's thread ------------------------------------------------------

    def before_tick(self, now_s: float) -> None:
        """Send the host frames due at ``now_s`` (called by the emulator's thread)."""
        self.send_due(now_s)

    def after_tick(self, now_s: float) -> None:
        """Take every frame waiting on the host's bus."""
        if self.bus is not None:
            self._take(self.bus.recv(0.0))

    # ---- own thread ---------------------------------------------------------------------------

    def start(self) -> Self:
        """Run the loop in a thread of its own (idempotent)."""
        if self._thread is None or not self._thread.is_alive():
            self._stop.clear()
            self.core.on_change = self.on_change
            self._thread = threading.Thread(target=self._run, name="ieds-can-loop",
                                            daemon=True)
            self._thread.start()
            self.mode = "loop"
        return self

    def _run(self) -> None:
        stop, clock, core = self._stop, self.clock, self.core
        while not stop.is_set():
            bus = self.bus
            if bus is None:
                return
            try:
                self.send_due()
                due = core.next_frame_due_s()
                if due is None:
                    due = clock() + self.max_wait_s
                wait = min(self.max_wait_s, due - clock())
                self._take(bus.recv(max(wait, 0.0)), due, share_gil=True)
            except Exception as exc:  # noqa: BLE001 - a closed bus at stop, or a driver error
                if stop.is_set():
                    return
                self.loop_errors += 1
                self.last_error = f"host loop: {exc}"
                core.on_bus_error(BusErrorKind.RX_ERROR, clock(), self.last_error)
                stop.wait(0.01)

    # ---- supervision --------------------------------------------------------------------------

    def poll(self) -> None:
        """Supervise (a few Hz): bus state, the loop thread, recovery after bus-off."""
        now_s = self.clock()
        if self.bus is None:
            return
        self._last_state = check_bus_state(self.bus, self.core, self.codec, self._last_state,
                                           now_s)
        if self.mode == "loop" and not self._stop.is_set() and (
                self._thread is None or not self._thread.is_alive()):
            self.core.on_bus_error(BusErrorKind.TX_FAILED, now_s, "host loop thread stopped")
            self.start()

    def recover(self) -> None:
        """Explicit recovery after bus-off (operator or supervisor decision)."""
        self.codec.reset()
        self.core.on_bus_recovered(self.clock())

    def stats(self) -> dict[str, Any]:
        """Counters with the keys of :meth:`BenchBus.stats`."""
        mode = "loop (one thread)" if self.mode == "loop" else "shared (emulator thread)"
        return bus_stats(self.codec, self.listener, self.log, self.log_path,
                         sent=dict(self.sent), periodic_mode=mode, tx_errors=self.tx_errors)

    def stop(self) -> None:
        """Stop the loop, close the log and the bus (idempotent)."""
        self._stop.set()
        thread = self._thread
        if thread is not None and thread is not threading.current_thread():
            thread.join(timeout=1.0)
        self._thread = None
        with self._tx_lock:
            if self.log is not None:
                self.log.stop()
                self.log = None
            if self.bus is not None:
                self.bus.shutdown()
                self.bus = None



def bus_stats(codec: Any, listener: Any, log: Any, log_path: Any, *, sent: dict[str, int],
              periodic_mode: str, tx_errors: int) -> dict[str, Any]:
    """The counters a bus owner reports (:meth:`BenchBus.stats` layout, also the bridge's)."""
    return {
        "codec": codec.stats.as_dict(),
        "sent": sent,
        "periodic_mode": periodic_mode,
        "tx_errors": tx_errors,
        "error_frames": listener.error_frames,
        "callback_errors": listener.callback_errors,
        "log_frames": log.frames if log is not None else 0,
        "log_errors": log.errors if log is not None else 0,
        "log_path": str(log_path) if log_path is not None else "",
    }

"""The bridge's host side on the compiled path: the engine's thread on the bus, the safety core
in Python once per state set. No ROS.

The engine (:mod:`~ieds_bench_bridge.can.native`) receives, checks and decodes every frame,
sends the cyclic frames on the host schedule and keeps the latest value of every signal; when
a state set is complete it queues one record and wakes the owner (an rclpy guard condition
through :meth:`NativeHost.set_trigger`, or a wait in :meth:`NativeHost.take_sets`). Python then
runs once per period: :meth:`take_sets` hands the set's frames to
:meth:`BridgeCore.on_feedback_batch` and returns one :class:`SetInfo` per set for the state
topics.

Frames out: the core decides their content (:meth:`BridgeCore.tx_window`), this class pushes
it to the engine whenever it may have changed (a command, a load change, an arming, a state
change) together with the watchdog deadline; the engine applies the deadline and the
staleness of the required feedback at every frame it sends, so torque stops on time even when
the interpreter stalls (and :meth:`BridgeCore.on_tx_expired` hears of it). A command's frames
go out at once from the thread that delivered it (:meth:`send_command_frames`, the rate limit
of the schedule applies), a changed dynamometer command likewise (the core's ``on_change``).

The same object drives the one-process emulated bench in lockstep (``driven=True``: no
thread, :meth:`tick` and :meth:`receive` at simulated times).
"""
from __future__ import annotations

import time
from collections.abc import Callable, Iterable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from ieds_bench_bridge.can import native
from ieds_bench_bridge.can.bridge_core import BridgeCore, BusErrorKind
from ieds_bench_bridge.can.codec import DecodedFrame, _decoded_frame
from ieds_bench_bridge.can.profile import BenchProfile
from ieds_bench_bridge.errors import IedsBridgeError

NS = 1_000_000_000
#: Longest wait of the engine's thread on the bus (a stop is seen within it) [ns].
MAX_WAIT_NS = 20_000_000
Clock = Callable[[], float]


@dataclass(frozen=True)
class SetInfo:
    """One state set, after the core took its frames.

    Attributes:
        complete: every member arrived (False: one came twice, a frame was lost).
        host_ns: host receive time of the set's last frame (steady clock) [ns].
        hw_s: that frame's interface stamp (epoch) [s].
        periods: periods since the previous set, from the reference member's counter.
        members: the set's messages that arrived.
        updated: every message with a new frame since the previous set.
    """

    complete: bool
    host_ns: int
    hw_s: float
    periods: int
    members: frozenset[str]
    updated: frozenset[str]


class NativeHost:
    """The host side on the compiled path (module docstring).

    Args:
        profile: the bench profile.
        core: the bridge core (its ``on_change`` is set here).
        state_set: messages forming one state set.
        set_ref: the member whose counter gives the periods between two sets.
        log_path: CAN log (``.asc``/``.blf``), written by the engine's log thread; None: none.
        hub: the in-process loopback of the one-process bench (None: the profile's bus).
        clock: steady clock [s] (lockstep: simulated).
        driven: no thread of its own (lockstep): :meth:`tick` and :meth:`receive` drive it.
        rt_priority: SCHED_FIFO priority of the engine's thread (0: the normal scheduler;
            kept where FIFO is not permitted).
    """

    mode = "native"

    def __init__(self, profile: BenchProfile, core: BridgeCore, *, state_set: Iterable[str],
                 set_ref: str, log_path: str | Path | None = None, hub: Any = None,
                 clock: Clock = time.monotonic, driven: bool = False,
                 rt_priority: int = 0) -> None:
        eng = native.engine()
        self.profile = profile
        self.core = core
        self.clock = clock
        self.driven = driven
        self.rt_priority_requested = rt_priority
        self.codec = profile.codec()
        self.names = tuple(self.codec.specs)
        self.index = {n: i for i, n in enumerate(self.names)}
        self.signal_names = {n: tuple(s.name for s in self.codec.message(n).signals)
                             for n in self.names}
        self.ep = eng.Endpoint(native.plan(self.codec, profile, self.names),
                               profile.max_counter_delta)
        self.bus_name = native.attach(self.ep, profile, hub)
        idx = self.index
        self.host_names = tuple(core.config.host_cycle_times_s)
        self.ep.set_rx([idx[n] for n in profile.received_by_host])
        self.ep.set_cyclic([idx[n] for n in self.host_names],
                           [core.config.host_cycle_times_s[n] for n in self.host_names])
        self.members = tuple(sorted(state_set, key=idx.__getitem__))
        self.ep.set_state_set([idx[n] for n in self.members], idx[set_ref])
        required = list(profile.arming.required_feedback)
        self.ep.set_guard([idx[n] for n in required],
                          [int(round(profile.staleness_s[n] * NS)) for n in required])
        self.log_path = Path(log_path) if log_path is not None else None
        if self.log_path is not None:
            self.log_path.parent.mkdir(parents=True, exist_ok=True)
            self.ep.open_log(str(self.log_path))
        self._offsets = list(self.ep.value_offsets)
        # per message: its signal names and where its values lie in a record's
        self._slices = [(self.signal_names[n], off, off + len(self.signal_names[n]))
                        for n, off in zip(self.names, self._offsets, strict=True)]
        self._ids = [self.codec.specs[n].frame_id for n in self.names]
        for n in self.host_names:            # the core gives a message's content in this order
            if core.tx_signals(n) != self.signal_names[n]:
                raise IedsBridgeError(f"{n}: the core's signal order {core.tx_signals(n)} is not "
                                  f"the engine's {self.signal_names[n]}")
        self._members: dict[int, frozenset[str]] = {}
        self._updated: dict[tuple[int, ...], frozenset[str]] = {}
        self._fd_index = idx.get("MC_PhaseCurrentFD")
        self.event_names = tuple(n for n in core.event_messages)
        self._event_idx = [idx[n] for n in self.event_names]
        self.tx_errors = 0
        self.rx_errors = 0
        self.expiries: list[str] = []
        self.last_error = ""
        self._records = 0
        #: ROS direct (:class:`~ieds_bench_bridge.direct.DirectPath`): the engine takes the
        #: commands and publishes the states itself
        self.direct: Any = None
        self._status_idx: list[int] | None = None
        if not driven:                    # driven: changed frames go with the next tick
            core.on_change = self._on_change
        self.sync(clock())

    # ---- frames out ---------------------------------------------------------------------------

    def _now_ns(self, now_s: float | None = None) -> int:
        return int(round((self.clock() if now_s is None else now_s) * NS))

    def sync(self, now_s: float | None = None, names: Sequence[str] | None = None) -> None:
        """Push the core's content of ``names`` (default: every host message) and the
        armed window to the engine (after anything that may change them)."""
        now = self.clock() if now_s is None else now_s
        win = self.core.tx_window(now, names)
        ep, idx = self.ep, self.index
        for name, live in win.live.items():
            n, first = ep.set_content(idx[name], live, win.safe[name])
            if n:
                self.codec.stats.clamped[f"{name}.{first}"] = (
                    self.codec.stats.clamped.get(f"{name}.{first}", 0) + n)
        deadline = (int(round(win.deadline_s * NS)) if win.deadline_s is not None
                    else 2**62)
        ep.set_window(int(win.epoch), win.deadline_s is not None, deadline)

    def send_command_frames(self) -> int:
        """A command just reached the core: its frames go out now from the calling thread
        (within the schedule's rate limit). Returns the frames sent."""
        now = self.clock()
        self.sync(now, self.event_names)
        if self.direct is not None:        # laid over the content the engine holds
            values, cmd_s = self.core.command_now()
            return int(self.direct.apply(values,
                                         self._now_ns(cmd_s if cmd_s is not None else now)))
        return int(self.ep.events(self._event_idx, self._now_ns(now)))

    def value_index(self, message: str, signal: str) -> int:
        """Where ``message.signal`` lies in the engine's values (a record's ``values``)."""
        i = self.index[message]
        try:
            return int(self._offsets[i]) + self.signal_names[message].index(signal)
        except ValueError:
            raise IedsBridgeError(f"{message} has no signal {signal!r} "
                                  f"({', '.join(self.signal_names[message])})") from None

    def members_of(self, mask: int) -> frozenset[str]:
        """The set members of a record's ``seen_mask``."""
        members = self._members.get(mask)
        if members is None:
            members = self._members[mask] = frozenset(
                n for k, n in enumerate(self.members) if mask >> k & 1)
        return members

    @property
    def status_indices(self) -> list[int]:
        """The engine's indices of the status messages (faults, states)."""
        if self._status_idx is None:
            self._status_idx = [self.index[n] for n in self.core.status_messages
                                if n in self.index]
        return self._status_idx

    def feed_records(self, watched: Sequence[dict[str, Any]], merged: dict[str, Any] | None
                     ) -> None:
        """ROS direct: the core takes every record with a status frame (a transient fault
        bit) and the newest with the updates of all queued sets; a change of its state goes
        to the frames at once (a fault or an e-stop disarmed)."""
        core = self.core
        before = (core.state, core.counters["arms"])
        for rec in watched:
            self._feed(rec)
        if merged is not None:
            self._feed(merged)
        if (core.state, core.counters["arms"]) != before:
            self.sync()

    def _on_change(self, name: str) -> None:
        """The core's ``on_change``: a changed message goes out at once."""
        now = self.clock()
        self.sync(now)
        self.ep.force(self.index[name], self._now_ns(now))

    def tick(self, now_s: float) -> int:
        """Driven: send the host frames due at ``now_s`` and those whose content changed
        (in the schedule's order, as :meth:`BridgeCore.frames_due`); returns the frames
        sent."""
        changed = [self.index[n] for n in self.core.take_changed()]
        self.sync(now_s)
        return int(self.ep.send_due(self._now_ns(now_s), changed))

    # ---- frames in ----------------------------------------------------------------------------

    def receive(self, now_s: float) -> list[SetInfo]:
        """Driven: take every frame waiting on the bus at ``now_s`` (the receive time) and
        return the sets they completed."""
        self.ep.poll(self._now_ns(now_s), 0)
        return self.take_sets()

    def close_set(self) -> list[SetInfo]:
        """Driven: the tick ended with a set in progress -- queue it as incomplete and return
        it (an empty list: no frame of a new set came)."""
        self.ep.close_set()
        return self.take_sets()

    def take_sets(self, timeout_s: float = 0.0) -> list[SetInfo]:
        """The state sets completed since the last call (waiting up to ``timeout_s`` for the
        first, the GIL released), each after the core took its frames."""
        out: list[SetInfo] = []
        ep = self.ep
        rec = ep.wait_set(timeout_s)
        while rec is not None:
            out.append(self._feed(rec))
            rec = ep.wait_set(0.0)
        return out

    def _feed(self, rec: dict[str, Any]) -> SetInfo:
        names, slices, ids = self.names, self._slices, self._ids
        values = rec["values"].tolist()
        rx_ns = rec["rx_ns"].tolist()
        counters = rec["counters"].tolist()
        frames: list[tuple[DecodedFrame, float]] = []
        updated = tuple(rec["updates"].nonzero()[0].tolist())
        for i in updated:
            sigs, a, b = slices[i]
            frame = _decoded_frame(names[i], ids[i], dict(zip(sigs, values[a:b], strict=True)),
                                   counters[i], 0)
            frames.append((frame, rx_ns[i] / NS))
        self.core.on_feedback_batch(frames)
        self._records += 1
        members = self.members_of(int(rec["seen_mask"]))
        upd = self._updated.get(updated)
        if upd is None:
            upd = self._updated[updated] = frozenset(names[i] for i in updated)
        return SetInfo(bool(rec["complete"]), int(rec["mono_ns"]), float(rec["wall_s"]),
                       int(rec["periods"]), members, upd)

    def set_trigger(self, fn_address: int, arg_address: int) -> None:
        """Call ``fn(arg)`` (C function addresses, e.g. ``rcl_trigger_guard_condition`` on
        the owner's guard condition) whenever a set was queued; 0, 0: none."""
        self.ep.set_trigger(int(fn_address), int(arg_address))

    # ---- supervision --------------------------------------------------------------------------

    def poll(self) -> None:
        """Supervise (a few Hz): bus errors, error frames and expiries into the core."""
        import can

        from ieds_bench_bridge.can.bus import classify_error_frame

        now = self.clock()
        for kind, mono_ns, detail, fid, data, _flags, epoch in self.ep.take_events():
            t = mono_ns / NS if mono_ns > 0 else now
            if kind == native.EVENT_EXPIRED:
                self.expiries.append(detail)
                self.core.on_tx_expired(t, detail, epoch)
                self.sync(now)
            elif kind == native.EVENT_TX_ERROR:
                self.tx_errors += 1
                self.last_error = detail
                self.core.on_bus_error(BusErrorKind.TX_FAILED, now, detail)
            elif kind == native.EVENT_RX_ERROR:
                self.rx_errors += 1
                self.last_error = detail
                self.core.on_bus_error(BusErrorKind.RX_ERROR, now, detail)
            elif kind == native.EVENT_ERROR_FRAME:
                msg = can.Message(arbitration_id=fid, data=data, is_error_frame=True,
                                  is_extended_id=True)
                err, recovered, text = classify_error_frame(msg)
                if err is not None:
                    self.core.on_bus_error(err, now, text)
                if recovered:
                    self.ep.reset_rx()
                    self.core.on_bus_recovered(now)
        self.sync(now)

    def recover(self) -> None:
        """Explicit recovery after bus-off (operator or supervisor decision)."""
        self.ep.reset_rx()
        self.core.on_bus_recovered(self.clock())
        self.sync()

    # ---- thread -------------------------------------------------------------------------------

    def start(self) -> NativeHost:
        """Start the engine's thread (not in driven mode; idempotent)."""
        if not self.driven and not self.ep.running:
            self.ep.start(int(self.rt_priority_requested), MAX_WAIT_NS)
        return self

    @property
    def rt_priority(self) -> int:
        """The engine thread's SCHED_FIFO priority (0: the normal scheduler)."""
        return int(self.ep.rt_priority)

    def stop(self) -> None:
        """Stop the engine's thread (the bus and the log close with the endpoint)."""
        if self.direct is not None:
            self.direct.detach()
        self.ep.set_trigger(0, 0)
        self.ep.stop()

    def close(self) -> None:
        """Stop, close the bus and finish the CAN log (idempotent)."""
        self.stop()
        self.ep = _Closed(self.ep.stats())

    # ---- statistics ---------------------------------------------------------------------------

    def stats(self) -> dict[str, Any]:
        """Counters with the keys of :meth:`HostLoop.stats <ieds_bench_bridge.can.bus.
        HostLoop.stats>` (the codec's in its ``as_dict`` layout), plus the engine's own."""
        st = self.ep.stats()
        accepted, rejected, by_id, lost = native.receive_counters(self.codec, self.names,
                                                                  st["messages"])
        sent: dict[str, int] = {}
        live: dict[str, int] = {}
        for name, m in zip(self.names, st["messages"]):
            if name in self.host_names:
                sent[name] = m["sent"]
                live[name] = m["live_sent"]
        if st["unknown_frames"]:
            rejected["unknown_id"] = rejected.get("unknown_id", 0) + st["unknown_frames"]
        codec = {
            "accepted": accepted, "rejected": rejected, "rejected_by_id": by_id,
            "lost_frames": lost, "encoded": dict(sent), "clamped": dict(self.codec.stats.clamped),
            "total_accepted": sum(accepted.values()), "total_rejected": sum(rejected.values()),
        }
        return {
            "codec": codec, "sent": sent, "live_sent": live,
            "periodic_mode": f"native (compiled engine thread on {self.bus_name})"
                             if not self.driven else "native (driven by the emulated bench)",
            "tx_errors": self.tx_errors + sum(m["tx_errors"] for m in st["messages"]),
            "error_frames": st["error_frames"], "callback_errors": 0,
            "log_frames": st["log_frames"], "log_errors": st["log_errors"],
            "log_path": str(self.log_path) if self.log_path is not None else "",
            "expiries": st["expiries"], "sets_dropped": st["sets_dropped"],
            "tx_dropped": st["tx_dropped"], "rx_invalid": st["rx_invalid"],
            "ros_direct": self.direct is not None or st["states_published"] > 0,
            "states_published_by_engine": st["states_published"],
            "engine_publish_errors": st["publish_errors"],
            "engine_take_errors": st["take_errors"],
            "schedule": {n: dict(zip(("event_sent", "event_deferred", "cyclic_sent"), s))
                         for n, s in zip(self.host_names, st["schedule"])},
        }


class _Closed:
    """A closed endpoint: its last statistics stay readable, every action is a no-op."""

    running = False
    rt_priority = 0

    def __init__(self, stats: dict[str, Any]) -> None:
        self._stats = stats

    def stats(self) -> dict[str, Any]:
        return self._stats

    def __getattr__(self, name: str) -> Callable[..., Any]:
        def noop(*args: Any, **kwargs: Any) -> Any:
            if name in ("wait_set",):
                return None
            if name in ("take_events", "take_rx", "take_forwarded", "rx_times"):
                return []
            if name == "take_commands":
                return {"taken": 0, "disarmed": 0, "forwarded": 0, "last": None,
                        "gaps_ns": [], "latency_ns": [], "stamps": []}
            return 0
        return noop

"""The bench behind the bridge node: the host side on the compiled or the Python path, the
in-process emulator, and the state sets they complete. No ROS.

:class:`BenchSide` builds what the profile and the node's settings ask for and gives the node
one interface whatever the path:

- **compiled path** (``periodic: native``/``auto``, docs/can.md): a
  :class:`~ieds_bench_bridge.can.native_host.NativeHost` (the engine's thread on the bus) and,
  with ``emulator.enabled``, the emulator on the engine too, joined by the in-process loopback;
  sets are queued by the engine and taken by :meth:`BenchSide.take_sets` when the node's wait
  set wakes (:meth:`BenchSide.set_trigger`);
- **Python path**: :class:`~ieds_bench_bridge.can.bus.HostLoop` (or
  :class:`~ieds_bench_bridge.can.bus.BenchBus`) on python-can, sets assembled frame by frame by
  :class:`SetAssembler` in the receiving thread.

Either way every completed set reaches ``on_set`` (a :class:`~ieds_bench_bridge.can.
native_host.SetInfo`), after the safety core took its frames.
"""
from __future__ import annotations

import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

from ieds_bench_bridge.bridge_config import (
    BridgeSettings,
    emulator_config,
    parse_pairs,
    set_reference,
)
from ieds_bench_bridge.can import native
from ieds_bench_bridge.can.bridge_core import BridgeCore
from ieds_bench_bridge.can.bus import BenchBus, HostLoop, ReceivedFrame, open_bus
from ieds_bench_bridge.can.native_host import NativeHost, SetInfo
from ieds_bench_bridge.can.profile import BenchProfile
from ieds_bench_bridge.emulator import BenchEmulator, perturbed_params
from ieds_bench_bridge.errors import BridgeConfigError, IedsBridgeError

OnSet = Callable[[SetInfo], None]


class SetAssembler:
    """The Python path's state sets: one set per period from the frames as they arrive.

    A set is complete when every member arrived; a member that arrives a second time closes
    the set before it (a frame was lost: an incomplete set). The reference member's alive
    counter (counting modulo ``modulo``; None: it has none, every set is one period) gives
    the periods between two sets (lost sets count).
    """

    def __init__(self, members: frozenset[str], ref: str, on_set: OnSet,
                 modulo: int | None = 16) -> None:
        self.members = members
        self.ref = ref
        self.on_set = on_set
        self.modulo = modulo
        self._seen: set[str] = set()
        self._last: ReceivedFrame | None = None
        self._ref_counter: int | None = None
        self._periods = 1

    def on_frame(self, rf: ReceivedFrame) -> None:
        name = rf.frame.name
        if name == self.ref and self.modulo is not None:
            c = rf.frame.counter
            if self._ref_counter is not None:
                self._periods = (c - self._ref_counter) % self.modulo or self.modulo
            self._ref_counter = c
        if name not in self.members:
            return
        if name in self._seen:
            self._emit(False)
        self._seen.add(name)
        self._last = rf
        if len(self._seen) == len(self.members):
            self._emit(True)

    def _emit(self, complete: bool) -> None:
        rf = self._last
        seen, self._seen = frozenset(self._seen), set()
        periods, self._periods = self._periods, 1
        if rf is None:
            return
        self.on_set(SetInfo(complete, rf.host_stamp_ns, rf.hw_stamp_s, periods, seen, seen))

    def flush_incomplete(self) -> bool:
        """Lockstep: the tick ended without completing a set -- close it with what came
        (False: nothing came since the last set)."""
        if not self._seen:
            return False
        self._emit(False)
        return True


class _DrivenHost:
    """The emulator's host hooks onto a NativeHost driven at simulated times (lockstep)."""

    def __init__(self, host: NativeHost, on_set: OnSet) -> None:
        self.host = host
        self.on_set = on_set

    def before_tick(self, now_s: float) -> None:
        self.host.tick(now_s)

    def after_tick(self, now_s: float) -> None:
        for info in self.host.receive(now_s):
            self.on_set(info)


class BenchSide:
    """The host side and the emulator of one configured run (module docstring).

    Args:
        settings: the node's settings.
        profile: the bench profile.
        core: the safety core.
        on_set: called with every completed (or closed incomplete) state set.
        members: the state set's messages.
        log_path: CAN log file, None: none.
        clock: steady clock of the core [s] (lockstep: simulated).
        rt_priority: SCHED_FIFO priority for the compiled path's thread (0: normal).
    """

    def __init__(self, settings: BridgeSettings, profile: BenchProfile, core: BridgeCore,
                 on_set: OnSet, members: frozenset[str], log_path: Path | None,
                 clock: Callable[[], float] = time.monotonic, rt_priority: int = 0) -> None:
        self.settings = s = settings
        self.profile = profile
        self.core = core
        self.on_set = on_set
        self.members = members
        self.log_path = log_path
        self.path, self.why = native.choose_path(profile, in_process_emulator=s.emu_enabled)
        self.emulator: BenchEmulator | None = None
        self.host: NativeHost | HostLoop | BenchBus
        self.assembler: SetAssembler | None = None
        self.feedback_lag_s = 0.0
        ref = set_reference(members, profile)
        emu_params = None
        if s.emu_enabled:
            emu_params = perturbed_params(
                s.emu_params, overrides=parse_pairs(s.emu_sets, "emulator.plant_overrides"),
                scales=parse_pairs(s.emu_scales, "emulator.plant_scales"))
        emu_kw = dict(initial_speed_rad_s=s.emu_speed, initial_load_nm=s.emu_load,
                      road_load=s.emu_road, clock=clock)
        #: the compiled path's in-process loopback of the one-process bench (None: a real bus)
        self.hub: Any = None
        if self.path == "native":
            hub = self.hub = native.engine().LoopbackHub() if s.emu_enabled else None
            self.host = NativeHost(profile, core, state_set=members, set_ref=ref,
                                   log_path=log_path, hub=hub, clock=clock, driven=s.lockstep,
                                   rt_priority=rt_priority)
            if s.emu_enabled:
                hooks = _DrivenHost(self.host, on_set) if s.lockstep else None
                self.emulator = BenchEmulator(profile, emu_params, emulator_config(s), hub=hub,
                                              driven=s.lockstep, host=hooks, **emu_kw)
        else:
            prot = profile.specs[ref].protection
            self.assembler = SetAssembler(members, ref, on_set,
                                          prot.counter_modulo if prot.counter else None)
            shared = s.emu_enabled and (s.lockstep or s.bus_thread == "shared" or (
                s.bus_thread == "auto" and profile.interface == "virtual"))
            bus = open_bus(profile)
            try:
                if shared or profile.periodic in ("auto", "loop", "native"):
                    self.host = HostLoop(profile, core, bus, log_path, self.assembler.on_frame,
                                         clock=clock)
                else:
                    self.host = BenchBus(profile, core=core, bus=bus, log_path=log_path,
                                         on_frame=self.assembler.on_frame)
                    self.host._own_bus = True
                if s.emu_enabled:
                    self.emulator = BenchEmulator(profile, emu_params, emulator_config(s),
                                                  bus=open_bus(profile),
                                                  host=self.host if shared else None, **emu_kw)
                    self.emulator._own_bus = True
            except Exception:
                bus.shutdown()
                raise
        if self.emulator is not None and s.lockstep:
            cfg, period = self.emulator.config, self.emulator.period_s
            lag = cfg.latency_s + cfg.jitter_s
            if lag >= 0.999 * period:
                self.close()
                raise BridgeConfigError(
                    f"mode = lockstep: emulator feedback latency + jitter = {lag * 1e3:.3f} ms "
                    f"must stay below the loop period ({period * 1e3:.3f} ms): a state set must "
                    f"arrive within its period (longer delays: mode = realtime, or "
                    f"run_closed_loop's delay_periods)")
            self.feedback_lag_s = lag

    # ---- description --------------------------------------------------------------------------

    @property
    def shared(self) -> bool:
        """The Python path's host side is driven by the emulator's thread."""
        return self.emulator is not None and self.emulator.host is self.host

    def describe(self) -> str:
        """How the frames go (for the start-up log line)."""
        if self.path == "native":
            assert isinstance(self.host, NativeHost)
            where = ("driven by the lockstep loop" if self.settings.lockstep else
                     f"its thread at SCHED_FIFO {self.host.rt_priority}" if self.host.rt_priority
                     else "its thread on the normal scheduler")
            return f"compiled CAN path ({self.why}; {self.host.bus_name}, {where})"
        if self.shared:
            mode = "shared with the emulator's thread"
        elif isinstance(self.host, BenchBus):
            if self.host.sender is None:        # made by start()
                raise IedsBridgeError("BenchSide.describe: the bus is not started")
            mode = self.host.sender.mode
        else:
            mode = "one Python loop thread"
        return f"Python CAN path ({self.why}; {mode})"

    # ---- running ------------------------------------------------------------------------------

    def start(self) -> None:
        """Start receiving and the cyclic frames (and the emulator's clock, not in lockstep)."""
        if not self.shared and not (self.path == "native" and self.settings.lockstep):
            self.host.start()
        if self.emulator is not None and not self.settings.lockstep:
            self.emulator.start()
        elif self.emulator is not None:
            self.emulator.port.start()           # lockstep: open its bus, no thread

    def set_trigger(self, fn_address: int, arg_address: int) -> bool:
        """Compiled path: wake the node (a C function and its argument, e.g. the rcl guard
        condition trigger) when a set is queued. False on the Python path."""
        if isinstance(self.host, NativeHost) and not self.settings.lockstep:
            self.host.set_trigger(fn_address, arg_address)
            return True
        return False

    def take_sets(self) -> int:
        """Compiled path: hand every queued set to ``on_set``; returns how many."""
        if not isinstance(self.host, NativeHost):
            return 0
        infos = self.host.take_sets()
        for info in infos:
            self.on_set(info)
        return len(infos)

    def command(self) -> int:
        """A command reached the core: its frames go out now (real time)."""
        return self.host.send_command_frames()

    def tick(self, now_s: float) -> None:
        """Lockstep: one emulator tick at ``now_s`` (the host frames due go out first, the
        feedback comes back within the period); a set left in progress is closed
        incomplete (a frame was lost)."""
        emu = self.emulator
        assert emu is not None
        emu.tick(now_s)
        if self.feedback_lag_s > 0.0:
            emu.flush(now_s + self.feedback_lag_s)
        if self.assembler is not None:
            self.assembler.flush_incomplete()
        elif isinstance(self.host, NativeHost):
            for info in self.host.close_set():
                self.on_set(info)

    def poll(self) -> None:
        """Supervise (a few Hz): bus state and errors, the host thread, expiries."""
        self.host.poll()

    def recover(self) -> None:
        self.host.recover()

    def stats(self) -> dict[str, Any]:
        return self.host.stats()

    def close(self) -> None:
        """Stop the emulator, sending, receiving and logging; close the buses (idempotent)."""
        if self.shared and self.emulator is not None:
            self.emulator.stop()              # its thread drives the host side
        if isinstance(self.host, NativeHost):
            self.host.close()
        else:
            self.host.stop()
        if self.emulator is not None:
            self.emulator.stop()

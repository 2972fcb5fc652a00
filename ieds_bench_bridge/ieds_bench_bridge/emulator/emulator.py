"""Bench emulator: the plant behind the bench DBC, answering as the motor controller and the
dynamometer would. No ROS.

One thread (or the caller, through :meth:`BenchEmulator.tick`) runs a steady-clock loop at the
plant's loop period (1 ms). Every tick it

1. takes every frame waiting on its bus and decodes it with its own :class:`BenchCodec`; as real
   ECUs do, it rejects (and counts) frames with a bad CRC, a stale or repeated alive counter, a
   wrong length or an unknown id, and uses only accepted MC_Command, MC_HarmonicVoltage,
   DYN_Command and HOST_Heartbeat frames (after ``command_latency_s``);
2. runs the motor controller's and the dynamometer's state machines (enable, e-stop, command
   timeouts, faults; no torque unless enabled);
3. advances the plant (:class:`ieds_plant.plant.Plant`, with its own, perturbable parameters)
   one loop period with the torque reference and harmonic voltages the MC applies and the load
   the dynamometer applies;
4. encodes the feedback frames that are due (each at its profile cycle time) from the plant's
   output plus configured sensor noise and bias, and sends them after ``latency_s`` plus a
   uniform jitter in ``[0, jitter_s]`` (one sender keeps its order per id), dropping frames
   with probability ``drop_rate`` (the alive counter still advances, so the receiver counts a
   gap).

Start-up hold. Until the MC is enabled (and the dynamometer enabled, or ``dyn_enable_grace_s``
later) the plant does not advance: the emulator reports the initial operating point (speed,
shaft torques and the motor torque of the steady state at ``initial_speed_rad_s`` and
``initial_load_nm``), as a bench that was brought to that point before the host takes over
(the paper's "the motor first operates stably"). Plant time starts at the first enabled period.
``hold_until_enabled=False`` runs the plant from the start (coasting, zero torque).

Motor controller (``mc_state``): STANDBY (no valid command yet), READY (commands, enable 0),
RUNNING (enable 1: power stage on, ``mc_armed=1``), FAULT (a fault flag: power stage off),
ESTOP (the emulated e-stop button, fault ``mc_estop``; latched until cleared). The host's
``estop`` bit (MC_Command or HOST_Heartbeat) switches the power stage off at once without
latching in the MC (the host latches). Own watchdog: enabled and no accepted MC_Command for
``mc_command_timeout_s`` -> ``fault_cmd_timeout``; ``crc_fault_threshold`` rejected command
frames in a row -> ``fault_cmd_crc``. Both clear when an accepted MC_Command with ``enable=0``
arrives (the host has disarmed). Dynamometer (``dyn_state``): OFF (not enabled), READY (mode
OFF), TORQUE_CONTROL (load = ``dyn_load_torque_nm`` / gear ratio on the motor side),
SPEED_CONTROL (a PI speed loop on the wheel speed gives the load), FAULT.

Faults (:meth:`BenchEmulator.set_fault`, :data:`FAULTS`): ``bus_off`` (the emulated nodes fall
silent and ignore the bus; with ``error_frames`` a SocketCAN-style error frame
``CAN_ERR_BUSOFF`` is put on the bus, and ``CAN_ERR_RESTARTED`` when the fault is cleared, as a
SocketCAN host controller reports them), ``frozen_feedback`` (every feedback frame repeats its
last bytes: same counter, same CRC), ``mc_silent`` / ``dyn_silent`` (that node sends nothing),
``bad_crc`` (feedback frames with a corrupted CRC byte), ``mc_overtemp`` (MC fault flag),
``dyn_drive`` (dynamometer drive fault), ``mc_estop`` (latched MC e-stop).

Timestamps: the frame's ``timestamp`` is set by the bus at send time (python-can ``virtual``:
``time.time()``; a hardware interface: its own clock). Times passed to :meth:`tick` come from a
steady clock (``time.monotonic()``).
"""
from __future__ import annotations

import math
import threading
import time
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Self, cast

import can
import numpy as np

from ieds_bench_bridge.can import native
from ieds_bench_bridge.can.bus import (
    CAN_ERR_BUSOFF,
    CAN_ERR_CRTL,
    CAN_ERR_CRTL_ACTIVE,
    CAN_ERR_RESTARTED,
    StartStop,
)
from ieds_bench_bridge.can.codec import DecodedFrame
from ieds_bench_bridge.can.dbc import MessageSpec
from ieds_bench_bridge.can.mapping import (
    BATCH_ROLES,
    HARMONIC_VOLTAGE_ROLES,
    ROLES,
    Binding,
    latest_value,
)
from ieds_bench_bridge.can.profile import BenchProfile
from ieds_bench_bridge.emulator.config import (
    DYN_STATES,
    FAULTS,
    FD_SAMPLES,
    MC_STATES,
    PHASE_CURRENT_KEY,
    Clock,
    EmulatorConfig,
    dyno_bench_params,
)
from ieds_bench_bridge.emulator.feedback import (
    FeedbackMap,
    is_status_message,
    plant_sources,
    sensor_key,
    source_vector,
)
from ieds_bench_bridge.emulator.port import (
    MODE_BAD_CRC,
    MODE_DROP,
    MODE_FROZEN,
    MODE_NORMAL,
    FeedbackEncoder,
    NativePort,
    PythonPort,
)
from ieds_bench_bridge.errors import EmulatorError
from ieds_plant.errors import IedsPlantError
from ieds_plant.params import PlantParams, load_params
from ieds_plant.plant import Plant, PlantOutput

#: The batch roles: (sample, phase).
_BATCH = {role: (k, p) for k, trio in enumerate(BATCH_ROLES) for p, role in enumerate(trio)}
#: Wake-up slack of the tick thread on the normal scheduler (see ``wake_slack_s``) [s].
NORMAL_SCHED_WAKE_SLACK_S = 0.0002


@dataclass
class _Timed:
    """A command frame waiting for its application time."""

    due_s: float
    frame: DecodedFrame


class BenchEmulator(StartStop):
    """The emulated motor controller + dynamometer on a bus (module docstring).

    Args:
        profile: the bench profile (bus, DBC, cycle times of the feedback it sends).
        params: plant parameters of the emulated bench (default: ``paper``).
        config: deviations (latency, noise, faults...).
        bus: an open python-can bus to use (the Python port); with a virtual profile it must
            be in the same process as the bridge.
        hub: the compiled engine's in-process loopback (the one-process bench on the compiled
            path, :mod:`~ieds_bench_bridge.emulator.port`).
        port: ``auto`` (the compiled engine where the profile's path is native and no
            python-can ``bus`` is given, else python-can), ``native`` or ``python``.
        driven: no threads of the port's own (lockstep: the caller ticks and flushes).
        initial_speed_rad_s: motor speed of the initial operating point [rad/s].
        initial_load_nm: external load of the initial operating point, motor side [N·m].
        road_load: the plant's road load model on (False: a dynamometer bench).
        log_path: CAN log of the emulator's side (``.asc``/``.blf``), None: none.
        clock: steady clock [s].
        on_tick: called after every tick with the emulator (tests, benchmarks).
        host: the host side sharing the emulator's thread (one-process virtual bench):
            ``host.before_tick(now_s)`` runs first in every tick (the host sends its due
            frames) and ``host.after_tick(now_s)`` after every flush of feedback frames (the
            host takes what arrived). None: the host runs its own threads.
        rt_priority: SCHED_FIFO priority of the tick thread (:meth:`start`). None: one above
            the starting thread's where that runs under SCHED_FIFO (the emulated bench must
            pre-empt the node's main thread, or its ticks wait behind DDS work), else the
            normal scheduler; 0: the normal scheduler. Where FIFO is not permitted the thread
            keeps the normal scheduler (``stats()["rt_priority"]`` = 0).
        wake_slack_s: the tick thread sleeps to this much before each deadline and then
            yields (``time.sleep(0)``, the GIL released) until the deadline [s]: the
            wake-up latency of the sleep is taken out of the tick's lateness. None: 0 where
            the thread runs under SCHED_FIFO (a sleep there wakes within 50 µs at p99 on
            the 2-core VM, and the yield would spin a core the other real-time threads need),
            else 0.2 ms (the normal scheduler wakes about 0.1 ms late).
    """

    def __init__(
        self,
        profile: BenchProfile,
        params: PlantParams | None = None,
        config: EmulatorConfig | None = None,
        *,
        bus: can.BusABC | None = None,
        hub: Any = None,
        port: str = "auto",
        driven: bool = False,
        initial_speed_rad_s: float = 0.0,
        initial_load_nm: float = 0.0,
        road_load: bool = True,
        log_path: str | Path | None = None,
        clock: Clock = time.monotonic,
        on_tick: Callable[[BenchEmulator], None] | None = None,
        host: Any = None,
        rt_priority: int | None = None,
        wake_slack_s: float | None = None,
    ) -> None:
        self.profile = profile
        self.config = config or EmulatorConfig()
        self.model_params = params if params is not None else load_params("paper", warn=False)
        self.params = (dyno_bench_params(self.model_params) if self.config.dyno_bench
                       else self.model_params)
        self.codec = profile.codec()
        self.clock = clock
        self.on_tick = on_tick
        self.host = host
        if wake_slack_s is not None and not (
                math.isfinite(wake_slack_s) and 0.0 <= wake_slack_s < 0.01):
            raise EmulatorError(f"wake_slack_s = {wake_slack_s!r}: must be in [0, 0.01) s")
        self.rt_priority_requested = rt_priority
        self.rt_priority = 0                 # what the tick thread runs at (set in start())
        self.wake_slack_s = wake_slack_s
        self.log_path = Path(log_path) if log_path is not None else None
        if port not in ("auto", "native", "python"):
            raise EmulatorError(f"port = {port!r}: must be auto, native or python")
        use_native = port == "native" or (port == "auto" and bus is None and (
            hub is not None or native.choose_path(profile)[0] == "native"))
        self.port: PythonPort | NativePort = (
            NativePort(profile, self.codec, hub=hub, log_path=self.log_path, driven=driven)
            if use_native else PythonPort(profile, self.codec, bus=bus, log_path=self.log_path))
        self.port_name = "native" if use_native else "python"
        self.port_description = ""
        self._lock = threading.RLock()
        self._thread: threading.Thread | None = None
        self._stop = threading.Event()
        self._pending_error_frame: str | None = None
        self.plant = Plant(self.params)
        self.period_s = self.plant.loop_period_s
        self.initial = (float(initial_speed_rad_s), float(initial_load_nm), bool(road_load))
        self._check_config(self.config)
        self._cycles = self._feedback_cycles()
        stride = int(round(self.config.sample_period_us * 1e-6 / self.plant.dt_s))
        self._fd_rows = self.plant.n_sub - 1 - stride * np.arange(FD_SAMPLES - 1, -1, -1)
        self._rng = np.random.default_rng(self.config.seed)
        self.faults: set[str] = set(self.config.faults)
        self._map_roles()
        self._map_feedback()
        self.reset()

    # ---- configuration ----------------------------------------------------------------------

    def _check_config(self, cfg: EmulatorConfig) -> None:
        feedback = {
            s.name for n, spec in self.codec.specs.items() if not spec.is_command
            for s in spec.signals
        } | {r.name for r in ROLES.values() if not r.command}
        for key in ("noise", "bias"):
            for sig in getattr(cfg, key):
                if sig != PHASE_CURRENT_KEY and sig not in feedback:
                    raise EmulatorError(
                        f"emulator {key}.{sig}: not a feedback signal of the DBC nor a "
                        f"feedback role (e.g. motor_speed_radps, te_nm, dyn_shaft_torque_nm, "
                        f"wheel_speed_radps, motor_speed, shaft_torque, {PHASE_CURRENT_KEY})"
                    )
        for name in cfg.drop_messages:
            spec = self.codec.specs.get(name)
            if spec is None or spec.is_command:
                raise EmulatorError(f"emulator drop_messages: {name!r} is not a feedback message")
        stride = cfg.sample_period_us * 1e-6 / self.plant.dt_s
        batch = self.profile.bench_map.message_of("phase_batch_a_0")
        if batch in self.profile.cycle_times_s and (
            abs(stride - round(stride)) > 1e-6 or round(stride) * FD_SAMPLES > self.plant.n_sub
        ):
            raise EmulatorError(
                f"emulator sample_period_us = {cfg.sample_period_us}: must be a multiple of the "
                f"plant sub-step {self.plant.dt_s * 1e6:g} µs with {FD_SAMPLES} samples fitting "
                f"in one loop period ({self.period_s * 1e3:g} ms)"
            )

    def _feedback_cycles(self) -> dict[str, int]:
        """Ticks between two frames of each feedback message of the profile."""
        out = {}
        for name in self.profile.received_by_host:
            cycle = self.profile.cycle_times_s[name]
            n = cycle / self.period_s
            if n < 1 - 1e-9 or abs(n - round(n)) > 1e-6 * n:
                raise EmulatorError(
                    f"cycle_times_ms.{name} = {cycle * 1e3:g}: the emulator sends feedback at "
                    f"whole multiples of the plant loop period {self.period_s * 1e3:g} ms"
                )
            out[name] = int(round(n))
        return out

    def _map_roles(self) -> None:
        """What the emulated ECUs read and write, by role (the profile's mapping, once)."""
        bm = self.profile.bench_map
        self.bench_map = bm
        b = bm.bindings
        self._b = b
        self._torque_msg = bm.message_of("torque_command")
        self._command_msgs = frozenset(bm.messages_of(("torque_command",
                                                       *HARMONIC_VOLTAGE_ROLES)))
        self._hv_msg = (bm.message_of(HARMONIC_VOLTAGE_ROLES[0])
                        if bm.has_all(HARMONIC_VOLTAGE_ROLES) else None)
        self._dyn_msg = bm.message_of("dyn_load_torque") or bm.message_of("dyn_speed_setpoint")
        self._hb_msg = bm.message_of("heartbeat_estop")
        specs = bm.specs
        mc_sender = specs[b["inverter_state"].message].sender
        dyn_sender = specs[b["wheel_speed"].message].sender
        received = self.profile.received_by_host
        self._mc_msgs = frozenset(n for n in received if specs[n].sender == mc_sender)
        self._dyn_msgs = frozenset(n for n in received if specs[n].sender == dyn_sender
                                   and n not in self._mc_msgs)
        # per feedback message: (signal, role or None, constant) for every payload signal
        self._plans: dict[str, tuple[tuple[str, str | None, float], ...]] = {}
        self._pages: dict[str, tuple[int, ...]] = {}
        for name in received:
            spec = specs[name]
            roles = {x.signal: x.role for x in bm.roles_in(name)}
            fixed = bm.fixed.get(name, {})
            self._plans[name] = tuple((sig.name, roles.get(sig.name), fixed.get(sig.name, 0.0))
                                      for sig in spec.signals)
            if spec.mux_selector is not None:
                mapped = {x.mux_value for x in bm.roles_in(name) if x.mux_value is not None}
                every = {s.mux_value for s in spec.signals if s.mux_value is not None}
                self._pages[name] = tuple(sorted(mapped or every))
        self._status = frozenset(n for n in received if is_status_message(specs[n], bm))
        self._src = plant_sources(self.config.dyno_bench)

    def _map_feedback(self) -> None:
        """Where every fast feedback value comes from (after a configuration change)."""
        out = self.plant._output()
        self._src = plant_sources(self.config.dyno_bench)
        self._fb = FeedbackMap([self.codec.message(n) for n in self._cycles], self.bench_map,
                               out.vector.size, self._fd_rows, out.batch.shape[1], self.config)

    def configure(self, config: EmulatorConfig) -> None:
        """Replace the deviations at run time (faults listed in it are added)."""
        self._check_config(config)
        stride = int(round(config.sample_period_us * 1e-6 / self.plant.dt_s))
        with self._lock:
            self.config = config
            self._fd_rows = self.plant.n_sub - 1 - stride * np.arange(FD_SAMPLES - 1, -1, -1)
            self.faults |= set(config.faults)
            self._map_feedback()

    def set_fault(self, name: str, active: bool = True) -> None:
        """Inject (or clear) a fault of :data:`FAULTS`."""
        if name not in FAULTS:
            raise EmulatorError(f"unknown fault {name!r} (faults: {', '.join(FAULTS)})")
        with self._lock:
            was = name in self.faults
            if active:
                self.faults.add(name)
            else:
                self.faults.discard(name)
            if name == "bus_off" and was != active:
                self._pending_error_frame = "bus_off" if active else "restarted"
                if not active:
                    # the nodes restart with the bus: counters and command state from scratch
                    self.port.restart()
                    self._pending_cmds.clear()
            self.port.set_silent([n for n in self._cycles if self._silent(n)])

    def clear_fault(self, name: str) -> None:
        """Clear an injected fault."""
        self.set_fault(name, False)

    # ---- state --------------------------------------------------------------------------------

    def reset(self) -> None:
        """Back to the initial operating point, hold, no command (counters and faults kept)."""
        speed, load, road = self.initial
        with self._lock:
            self.plant.reset(speed, load, road)
            self.output = self._initial_output()
            self.running = not self.config.hold_until_enabled
            self.ticks = 0
            self.plant_steps = 0
            #: the newest accepted command signals per message
            self._cmd: dict[str, Mapping[str, float]] = {}
            self._cmd_rx_s: dict[str, float] = {}
            self._pending_cmds: list[_Timed] = []
            self.port.clear()
            self._last_due: dict[int, float] = {}
            self._mc_enabled_since: float | None = None
            self._last_tick_s = -math.inf
            self._mc_fault_flags: set[str] = set()
            self._dyn_fault_flags: set[str] = set()
            self._bad_cmd_run = 0
            self._dyn_integral = 0.0
            self._pending_error_frame = None
            self._page_k: dict[str, int] = {}
            self.applied_torque_nm = 0.0
            self.applied_harmonic_v = np.zeros(4)
            self.applied_load_nm = 0.0
            self.mc_state = MC_STATES["STANDBY"]
            self.dyn_state = DYN_STATES["OFF"]
            self.counters: dict[str, int] = dict.fromkeys(
                (
                    "ticks", "plant_steps", "late_ticks", "skipped_ticks", "commands_accepted",
                    "commands_rejected", "feedback_sent", "feedback_dropped", "tx_errors",
                    "clamped", "error_frames", "plant_errors", "ignored_while_bus_off",
                    "command_ticks", "late_commands",
                ),
                0,
            )
            self._lateness = np.zeros(4096)  # the tick thread's last lateness samples [s]
            self._n_late = 0

    def _initial_output(self) -> PlantOutput:
        """The reset operating point as an output (exact speeds, Te = the static torque)."""
        from ieds_plant import core

        out = self.plant._output()
        y = self.plant.state
        v = out.vector
        v[core.O_VEL:core.O_VEL + 7] = y[7:14]
        v[core.O_WE] = self.params.motor.pole_pairs * y[7]
        v[core.O_EFF] = v[core.O_EFF + 1] + self.params.motor.viscous_b_nms * y[7]
        out.batch[:, 0:3] = out.i_abc
        return out

    @property
    def plant_time_s(self) -> float:
        """Plant time since the first enabled period [s]."""
        return self.plant.t_s

    @property
    def bus(self) -> can.BusABC:
        """The python-can bus of the Python port."""
        bus = getattr(self.port, "bus", None)
        if bus is None:
            raise EmulatorError("the bench emulator is not started, or runs the compiled "
                                "port (no python-can bus)")
        return cast("can.BusABC", bus)

    @property
    def sent(self) -> dict[str, int]:
        """Feedback frames sent per message."""
        return {n: self.port.sent.get(n, 0) for n in self._cycles}

    @property
    def _own_bus(self) -> bool:
        """The Python port shuts its python-can bus down at :meth:`stop`."""
        return bool(getattr(self.port, "own_bus", True))

    @_own_bus.setter
    def _own_bus(self, value: bool) -> None:
        if isinstance(self.port, PythonPort):
            self.port.own_bus = bool(value)

    @property
    def encoder(self) -> FeedbackEncoder:
        """The Python port's feedback encoder."""
        if not isinstance(self.port, PythonPort):
            raise EmulatorError("the compiled port encodes in the engine")
        return self.port.encoder

    # ---- receive ------------------------------------------------------------------------------

    def _receive(self, now_s: float) -> None:
        results, ignored = self.port.receive(now_s, "bus_off" in self.faults)
        self.counters["ignored_while_bus_off"] += ignored
        for result in results:
            if isinstance(result, DecodedFrame):
                self.counters["commands_accepted"] += 1
                if result.name in self._command_msgs:
                    self._bad_cmd_run = 0
                due = now_s + self.config.command_latency_s
                if self.config.command_latency_s > 0.0:
                    self._pending_cmds.append(_Timed(due, result))
                else:
                    self._apply_cmd(result, now_s)
            else:
                self.counters["commands_rejected"] += 1
                if result.name in self._command_msgs:
                    self._bad_cmd_run += 1
                    if self._bad_cmd_run >= self.config.crc_fault_threshold:
                        self._mc_fault_flags.add("fault_cmd_crc")

    def _cmd_value(self, role: str, default: float = 0.0) -> float:
        """The newest accepted command value of ``role`` (``default``: none yet, or not on
        this bench)."""
        v = latest_value(self._b, role, self._cmd)
        return default if v is None else float(v)

    def _cmd_is(self, role: str, state: str) -> bool:
        """The newest command of ``role`` (a state or flag) has the value of ``state``."""
        b = self._b.get(role)
        if b is None or b.message not in self._cmd:
            return False
        return int(round(self._cmd_value(role))) == b.values.get(state)

    def _apply_cmd(self, frame: DecodedFrame, now_s: float) -> None:
        self._cmd[frame.name] = frame.signals
        self._cmd_rx_s[frame.name] = now_s
        enable = self._b["enable_request"]
        if frame.name == enable.message and not self._cmd_is("enable_request", "armed"):
            # the host disarmed: the MC clears its command faults (a fault reset request)
            self._mc_fault_flags.discard("fault_cmd_timeout")
            self._mc_fault_flags.discard("fault_cmd_crc")
        dyn_enable = self._b.get("dyn_enable")
        if dyn_enable is not None and frame.name == dyn_enable.message and self._cmd_is(
                "dyn_enable", "off"):
            self._dyn_fault_flags.discard("dyn_fault_cmd_timeout")

    def _apply_due_commands(self, now_s: float) -> None:
        if not self._pending_cmds:
            return
        keep = []
        for item in self._pending_cmds:
            if item.due_s <= now_s + 1e-9:
                self._apply_cmd(item.frame, now_s)
            else:
                keep.append(item)
        self._pending_cmds = keep

    # ---- the MC and the dyno ------------------------------------------------------------------

    def _fresh(self, name: str, now_s: float, timeout_s: float) -> bool:
        t = self._cmd_rx_s.get(name)
        return t is not None and now_s - t < timeout_s

    def _mc_update(self, now_s: float) -> bool:
        """MC state machine; returns whether the power stage is on."""
        cfg = self.config
        cmd = self._cmd.get(self._torque_msg)   # type: ignore[arg-type]
        if "mc_overtemp" in self.faults:
            self._mc_fault_flags.add("fault_overtemp")
        else:
            self._mc_fault_flags.discard("fault_overtemp")
        host_estop = self._cmd_is("estop_request", "on") or self._cmd_is("heartbeat_estop",
                                                                         "on")
        wants = cmd is not None and self._cmd_is("enable_request", "armed") and not host_estop
        fresh = self._fresh(self._torque_msg, now_s, cfg.mc_command_timeout_s)  # type: ignore[arg-type]
        if wants and not fresh and self.mc_state == MC_STATES["RUNNING"]:
            self._mc_fault_flags.add("fault_cmd_timeout")
        if "mc_estop" in self.faults:
            state = "ESTOP"
        elif self._mc_fault_flags:
            state = "FAULT"
        elif cmd is None or not fresh:
            state = "STANDBY"
        elif wants:
            state = "RUNNING"
        else:
            state = "READY"
        self.mc_state = MC_STATES[state]
        on = state == "RUNNING"
        if on and self._mc_enabled_since is None:
            self._mc_enabled_since = now_s
        elif not on:
            self._mc_enabled_since = None
        return on

    def _dyn_update(self, now_s: float, wheel_speed: float) -> float:
        """Dynamometer state machine; returns the load torque, motor side [N·m]."""
        cfg = self.config
        cmd = self._cmd.get(self._dyn_msg) if self._dyn_msg is not None else None
        if "dyn_drive" in self.faults:
            self._dyn_fault_flags.add("dyn_fault_drive")
        else:
            self._dyn_fault_flags.discard("dyn_fault_drive")
        enabled = cmd is not None and (self._cmd_is("dyn_enable", "on")
                                       if "dyn_enable" in self._b else True)
        fresh = self._dyn_msg is not None and self._fresh(self._dyn_msg, now_s,
                                                          cfg.dyn_command_timeout_s)
        if enabled and not fresh and self.dyn_state in (2, 3):
            self._dyn_fault_flags.add("dyn_fault_cmd_timeout")
        ratio = self.profile.gear_ratio
        if self._dyn_fault_flags:
            self.dyn_state = DYN_STATES["FAULT"]
            return 0.0
        if not enabled or not fresh:
            self.dyn_state = DYN_STATES["OFF"]
            self._dyn_integral = 0.0
            return 0.0
        if "dyn_mode" in self._b:
            mode = self._b["dyn_mode"].state_of(self._cmd_value("dyn_mode"))
        else:                            # the bench's one command says the mode
            mode = "torque" if "dyn_load_torque" in self._b else "speed"
        if mode == "torque":
            self.dyn_state = DYN_STATES["TORQUE_CONTROL"]
            return self._cmd_value("dyn_load_torque") / ratio
        if mode == "speed":
            self.dyn_state = DYN_STATES["SPEED_CONTROL"]
            err = wheel_speed - self._cmd_value("dyn_speed_setpoint")
            self._dyn_integral += err * self.period_s
            wheel_nm = cfg.dyn_speed_kp * err + cfg.dyn_speed_ki * self._dyn_integral
            wheel_nm = max(-3000.0, min(3000.0, wheel_nm))
            return wheel_nm / ratio
        self.dyn_state = DYN_STATES["READY"]
        return 0.0

    # ---- one tick -----------------------------------------------------------------------------

    def tick(self, now_s: float | None = None) -> None:
        """One loop period at ``now_s`` (steady clock): receive, control, plant, feedback."""
        now_s = self.clock() if now_s is None else now_s
        if self.host is not None:
            self.host.before_tick(now_s)
        with self._lock:
            self._receive(now_s)
            self._apply_due_commands(now_s)
            self._send_error_frame()
            mc_on = self._mc_update(now_s)
            load = self._dyn_update(now_s, float(self.output.velocity[5]))
            if not self.running and mc_on:
                dyn_on = self.dyn_state in (DYN_STATES["TORQUE_CONTROL"],
                                            DYN_STATES["SPEED_CONTROL"], DYN_STATES["READY"])
                grace = now_s - (self._mc_enabled_since or now_s) >= self.config.dyn_enable_grace_s
                self.running = dyn_on or grace
            if mc_on:
                # a tick that runs on a command from before the previous tick (none came in the
                # last period): a late command, held as an inverter holds it until its timeout
                self.counters["command_ticks"] += 1
                if self._cmd_rx_s[self._torque_msg] < self._last_tick_s:  # type: ignore[index]
                    self.counters["late_commands"] += 1
                torque = self._cmd_value("torque_command")
                hv_msg = self._hv_msg
                if hv_msg is not None and hv_msg in self._cmd and self._fresh(
                    hv_msg, now_s, self.config.mc_command_timeout_s
                ):
                    hv = np.array([self._cmd_value(r) for r in HARMONIC_VOLTAGE_ROLES])
                else:
                    hv = np.zeros(4)
            else:
                torque, hv = 0.0, np.zeros(4)
            self.applied_torque_nm = torque
            self.applied_harmonic_v = hv
            self.applied_load_nm = load
            if self.running:
                try:
                    self.output = self.plant.step(torque, hv, load)
                    self.plant_steps += 1
                    self.counters["plant_steps"] += 1
                except IedsPlantError:
                    self.counters["plant_errors"] += 1
                    self._mc_fault_flags.add("fault_overcurrent")
                    self.running = False
            self._last_tick_s = now_s
            self._check_limits()
            self._queue_feedback(now_s)
            self.ticks += 1
            self.counters["ticks"] += 1
            self.flush(now_s, notify_host=False)
        if self.host is not None:
            self.host.after_tick(now_s)
        if self.on_tick is not None:
            self.on_tick(self)

    def _check_limits(self) -> None:
        w = abs(float(self.output.velocity[0]))
        if w > 1.05 * 16000 * 2 * math.pi / 60:
            self._mc_fault_flags.add("fault_overspeed")

    # ---- feedback -----------------------------------------------------------------------------

    def _sensor(self, name: str, value: float, role: str | None = None) -> float:
        """A measured value: the true one plus the configured bias and Gaussian noise (keyed
        by the signal, its role, or ``phase_current_a``)."""
        cfg = self.config
        if not (cfg.noise or cfg.bias):
            return value
        key = sensor_key(name, role, cfg)
        b = cfg.bias.get(key)
        if b is not None:
            value += b
        s = cfg.noise.get(key)
        if s:
            value += s * float(self._rng.standard_normal())
        return value

    @property
    def cycles(self) -> dict[str, int]:
        """Feedback message name -> send every N emulator periods (the profile's rates)."""
        return dict(self._cycles)

    def signals(self, name: str) -> dict[str, Any]:
        """The physical signal values feedback message ``name`` carries now."""
        return self._signals(name)

    def _status_value(self, role: str, b: Binding) -> float:
        """The value of a state, flag or setting role from the state machines."""
        kind = ROLES[role].kind
        if role == "inverter_state":
            name = {v: k for k, v in MC_STATES.items()}[self.mc_state].lower()
            vals = b.values
            fallback = {"init": "standby", "estop": "fault"}
            return vals[name] if name in vals else vals[fallback[name]]
        if role == "dyn_state":
            name = {v: k for k, v in DYN_STATES.items()}[self.dyn_state].lower()
            return b.values[name]
        if role == "power_stage_on":
            return b.values["on" if self.mc_state == MC_STATES["RUNNING"] else "off"]
        if role.startswith("mc_fault_"):
            on = f"fault_{role[len('mc_fault_'):]}" in self._mc_fault_flags
            return b.values["on" if on else "off"]
        if role.startswith("dyn_fault_"):
            on = role in self._dyn_fault_flags
            return b.values["on" if on else "off"]
        if role == "dc_bus_voltage":
            return self.params.inverter.v_dc_v
        if role == "inverter_temperature":
            return self.config.inverter_temp_c
        if role == "phase_batch_sample_period":
            return self.config.sample_period_us
        raise EmulatorError(f"role {role} ({kind}) is not a feedback role the emulator sends")

    def _signals(self, name: str) -> dict[str, Any]:
        """Every payload signal of feedback message ``name`` now, by the role it serves (a
        multiplexed message: the next page, its selector set)."""
        plan = self._plans.get(name)
        if plan is None:
            raise EmulatorError(f"{name} is not a feedback message the emulator sends")
        out = self.output
        vec = out.vector
        src = self._src
        b = self._b
        sen = self._sensor
        page = None
        pages = self._pages.get(name)
        if pages:
            k = self._page_k.get(name, 0)
            page = pages[k % len(pages)]
            self._page_k[name] = k + 1
        spec = self.codec.specs[name]
        sig_out: dict[str, Any] = {}
        for (sig, role, const), sspec in zip(plan, spec.signals, strict=True):
            if sig == spec.mux_selector:
                sig_out[sig] = page if page is not None else const
                continue
            if page is not None and sspec.mux_value is not None and sspec.mux_value != page:
                sig_out[sig] = 0.0          # another page: not sent in this frame
                continue
            if role is None:
                sig_out[sig] = const
            elif role in src:
                sig_out[sig] = sen(sig, float(vec[src[role]]), role)
            elif role in _BATCH:
                j, p = _BATCH[role]
                sig_out[sig] = sen(sig, float(out.i_abc_batch[self._fd_rows[j], p]), role)
            else:
                sig_out[sig] = self._status_value(role, b[role])
        return sig_out

    def _silent(self, name: str) -> bool:
        if "bus_off" in self.faults:
            return True
        if "mc_silent" in self.faults and name in self._mc_msgs:
            return True
        return "dyn_silent" in self.faults and name in self._dyn_msgs

    def _queue_feedback(self, now_s: float) -> None:
        cfg = self.config
        frozen = MODE_FROZEN if "frozen_feedback" in self.faults else MODE_NORMAL
        bad = MODE_BAD_CRC if "bad_crc" in self.faults else MODE_NORMAL
        codec, fb = self.codec, self._fb
        out = self.output
        base = None
        rng = self._rng if cfg.noise else None
        batch: list[tuple[MessageSpec, Any, float, int]] = []
        for name, every in self._cycles.items():
            if self.ticks % every:
                continue
            if self._silent(name):
                continue
            spec = codec.message(name)
            if name in self._status:
                sig = self._signals(name)
                values: Any = [sig[s.name] for s in spec.signals]
            else:
                if base is None:
                    base = fb.gather(source_vector(out.vector, out.batch))
                values = base[fb.slices[name]]
                if rng is not None:
                    fb.add_noise(name, values, rng)
            mode = frozen | bad
            drops = cfg.drop_rate > 0.0 and (not cfg.drop_messages or name in cfg.drop_messages)
            if drops and self._rng.random() < cfg.drop_rate:
                self.counters["feedback_dropped"] += 1
                mode |= MODE_DROP           # encoded (the counter advances), never sent
            due = now_s + cfg.latency_s
            if cfg.jitter_s > 0.0 and not mode & MODE_DROP:
                due += cfg.jitter_s * float(self._rng.random())
            if not mode & MODE_DROP:
                due = max(due, self._last_due.get(spec.frame_id, due))  # one sender's order
                self._last_due[spec.frame_id] = due
            batch.append((spec, values, due, mode))
        self.port.queue_many(batch)

    def _send_error_frame(self) -> None:
        kind, self._pending_error_frame = self._pending_error_frame, None
        if kind is None or not self.config.error_frames:
            return
        if kind == "bus_off":
            cls, data = CAN_ERR_BUSOFF, bytes(8)
        else:
            cls = CAN_ERR_RESTARTED | CAN_ERR_CRTL
            data = bytes([0, CAN_ERR_CRTL_ACTIVE]) + bytes(6)
        if self.port.send_error_frame(cls, data):
            self.counters["error_frames"] += 1

    def flush(self, now_s: float | None = None, *, notify_host: bool = True) -> int:
        """Send the queued feedback frames that are due at ``now_s``; returns how many (the
        host sharing the thread then takes them, unless ``notify_host`` is False)."""
        now_s = self.clock() if now_s is None else now_s
        with self._lock:
            n = self.port.flush(now_s, self._silent)
            self.counters["feedback_sent"] += n
        if n and notify_host and self.host is not None:
            self.host.after_tick(now_s)
        return n

    def next_due_s(self) -> float | None:
        """Steady-clock time of the next queued feedback frame (None: queue empty, or the
        compiled port's own thread sends it)."""
        with self._lock:
            return self.port.next_due_s()

    # ---- thread -------------------------------------------------------------------------------

    def start(self) -> Self:
        """Open the bus (unless given) and run the steady-clock loop in a thread (its
        SCHED_FIFO priority: ``rt_priority`` of the constructor)."""
        from ieds_common.environment import current_fifo_priority

        if self._thread is not None:
            return self
        self._stop.clear()
        want = self.rt_priority_requested
        if want is None:
            caller = current_fifo_priority()
            want = caller + 1 if caller > 0 else 0
        # the compiled port's thread sends the feedback at its times: one above the tick
        self.port_description = self.port.start(min(want + 1, 99) if want > 0 else 0)
        started = threading.Event()
        self._thread = threading.Thread(target=self._run, args=(want, started),
                                        name="ieds-bench-emulator", daemon=True)
        self._thread.start()
        started.wait(1.0)                    # rt_priority is known when start() returns
        return self

    def _run(self, rt_priority: int = 0, started: threading.Event | None = None) -> None:
        from ieds_common.environment import apply_thread_rt_priority

        self.rt_priority = apply_thread_rt_priority(rt_priority)
        if started is not None:
            started.set()
        period = self.period_s
        slack = (self.wake_slack_s if self.wake_slack_s is not None
                 else 0.0 if self.rt_priority else NORMAL_SCHED_WAKE_SLACK_S)
        clock, stop, sleep = self.clock, self._stop, time.sleep
        counters = self.counters
        next_tick = clock()
        lateness = self._lateness
        size = lateness.size
        while not stop.is_set():
            now = clock()
            if now >= next_tick:
                late = now - next_tick
                lateness[self._n_late % size] = late
                self._n_late += 1
                if late > 0.5 * period:
                    counters["late_ticks"] += 1
                self.tick(now)
                next_tick += period
                if now - next_tick > 10 * period:  # far behind (suspended?): resynchronise
                    skipped = int((now - next_tick) // period)
                    counters["skipped_ticks"] += skipped
                    next_tick += skipped * period
                continue
            due = self.next_due_s()
            if due is not None and due <= now:
                self.flush(now)
                continue
            # absolute deadline: sleep to just before it, then yield (GIL released) until it
            wake = next_tick if due is None else min(next_tick, due)
            rest = wake - clock()
            if rest > slack:
                sleep(rest - slack)
            while clock() < wake and not stop.is_set():
                sleep(0)

    def stop(self) -> None:
        """Stop the loop, close the log and (if opened here) the bus (idempotent)."""
        self._stop.set()
        if self._thread is not None:
            self._thread.join(timeout=2.0)
            self._thread = None
        self.port.stop()

    # ---- reporting ----------------------------------------------------------------------------

    def status(self) -> dict[str, Any]:
        """A snapshot: states, applied inputs, plant time, faults."""
        with self._lock:
            mc = {v: k for k, v in MC_STATES.items()}[self.mc_state]
            dyn = {v: k for k, v in DYN_STATES.items()}[self.dyn_state]
            return {
                "mc_state": mc,
                "dyn_state": dyn,
                "running": self.running,
                "plant_time_s": self.plant_time_s,
                "applied_torque_nm": self.applied_torque_nm,
                "applied_load_nm": self.applied_load_nm,
                "motor_speed_radps": float(self.output.velocity[0]),
                "faults": sorted(self.faults),
                "mc_fault_flags": sorted(self._mc_fault_flags),
                "dyn_fault_flags": sorted(self._dyn_fault_flags),
            }

    @property
    def tick_lateness(self) -> np.ndarray:
        """The tick thread's lateness of its last (up to 4096) ticks [s] (a copy)."""
        return self._lateness[: min(self._n_late, self._lateness.size)].copy()

    def stats(self) -> dict[str, Any]:
        """Counters (plain types): ticks, plant steps, frames, rejections, tick lateness,
        the tick thread's SCHED_FIFO priority (0: normal scheduler)."""
        with self._lock:
            late = self.tick_lateness
            sent = self.sent
            c = self.counters
            return {
                **c,
                "late_command_pct": (100.0 * c["late_commands"] / c["command_ticks"]
                                     if c["command_ticks"] else 0.0),
                "feedback_sent": sum(sent.values()),
                "clamped": self.port.clamped,
                "sent": sent,
                "codec": self.port.codec_stats(),
                "port": self.port_name,
                "tick_late_ms_p99": float(np.percentile(late, 99) * 1e3) if late.size else 0.0,
                "tick_late_ms_max": float(late.max() * 1e3) if late.size else 0.0,
                "rt_priority": self.rt_priority,
            }


# ---- deterministic closed loop over the bench DBC (no threads, no ROS) ----------------------


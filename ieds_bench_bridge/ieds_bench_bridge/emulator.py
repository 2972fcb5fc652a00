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

import dataclasses
import heapq
import json
import math
import threading
import time
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from types import MappingProxyType
from typing import Any

import can
import numpy as np
import yaml

from ieds_bench_bridge.can.bus import (
    CAN_ERR_BUSOFF,
    CAN_ERR_CRTL,
    CAN_ERR_CRTL_ACTIVE,
    CAN_ERR_RESTARTED,
    CanLog,
    open_bus,
)
from ieds_bench_bridge.can.codec import BenchCodec, DecodedFrame, frame_crc
from ieds_bench_bridge.can.dbc import COUNTER_MODULO, COUNTER_SIGNAL, CRC_SIGNAL, MessageSpec
from ieds_bench_bridge.can.profile import BenchProfile
from ieds_bench_bridge.errors import EmulatorError
from ieds_plant.errors import IedsPlantError
from ieds_plant.params import PlantParams, load_params
from ieds_plant.plant import Plant, PlantOutput

__all__ = [
    "FAULTS",
    "MC_STATES",
    "DYN_STATES",
    "BenchEmulator",
    "EmulatorConfig",
    "dyno_bench_params",
    "emulator_config_from_mapping",
    "load_emulator_config",
    "perturbed_params",
]

Clock = Callable[[], float]

#: Faults that :meth:`BenchEmulator.set_fault` injects.
FAULTS = (
    "bus_off", "frozen_feedback", "mc_silent", "dyn_silent", "bad_crc", "mc_overtemp",
    "dyn_drive", "mc_estop",
)
MC_STATES = {"INIT": 0, "STANDBY": 1, "READY": 2, "RUNNING": 3, "FAULT": 4, "ESTOP": 5}
DYN_STATES = {"OFF": 0, "READY": 1, "TORQUE_CONTROL": 2, "SPEED_CONTROL": 3, "FAULT": 4}
DYN_MODE_OFF, DYN_MODE_TORQUE, DYN_MODE_SPEED = 0, 1, 2
#: Feedback messages sent by the motor controller (the rest of the feedback is the dyno's).
MC_MESSAGES = (
    "MC_Feedback1", "MC_CurrentDQ", "MC_HarmonicCurrent", "MC_PhaseCurrent", "MC_PhaseCurrentFD",
    "MC_Status",
)
DYN_MESSAGES = ("DYN_Feedback", "DYN_VehicleSim", "DYN_Status")
#: Convenience noise/bias key for every phase-current signal.
PHASE_CURRENT_KEY = "phase_current_a"
_FD_SAMPLES = 10
_FD_NAMES = tuple(f"i_{p}_{j}_a" for j in range(_FD_SAMPLES) for p in "abc")


@dataclass(frozen=True)
class EmulatorConfig:
    """How the emulated bench deviates from an ideal one (times in seconds here, ms in YAML).

    Attributes:
        latency_s: feedback: end of the sampled period -> frame on the bus [s].
        jitter_s: extra feedback delay, uniform in ``[0, jitter_s]`` per frame [s].
        command_latency_s: command frame received -> applied by the MC / dyno [s].
        drop_rate: probability that a feedback frame is not sent (its counter advances).
        drop_messages: messages the drops apply to (empty: every feedback message).
        noise: Gaussian sensor noise, standard deviation per feedback signal (physical units;
            ``phase_current_a`` = every phase-current sample).
        bias: constant sensor offset per feedback signal (e.g. ``dyn_shaft_torque_nm: 5.0``,
            a torque-sensor offset).
        seed: random seed of noise, jitter and drops.
        faults: faults active from the start (:data:`FAULTS`).
        mc_command_timeout_s: the MC's own command watchdog while enabled [s].
        dyn_command_timeout_s: the dynamometer's command watchdog while enabled [s].
        crc_fault_threshold: rejected command frames in a row that raise ``fault_cmd_crc``.
        hold_until_enabled: hold the initial operating point until the MC is enabled.
        dyn_enable_grace_s: start anyway this long after the MC was enabled without the dyno [s].
        dyn_speed_kp: dyno speed mode, proportional gain [N·m per rad/s, wheel side].
        dyn_speed_ki: dyno speed mode, integral gain [N·m per rad, wheel side].
        inverter_temp_c: reported inverter temperature [°C].
        error_frames: on bus-off / recovery put SocketCAN-style error frames on the bus.
        sample_period_us: phase-current sample period of MC_PhaseCurrentFD [µs].
        dyno_bench: the plant is a dynamometer bench (:func:`dyno_bench_params`): the
            vehicle's inertia sits on the dynamometer at the half shafts, which is what the
            bench measures (DYN_Feedback and DYN_VehicleSim: both the dyno speed). False: a
            road-load simulation -- the dyno controller emulates tyres and vehicle behind the
            half shafts (the full 7-DOF road vehicle of the paper) and reports the emulated
            vehicle's speed in DYN_VehicleSim.
    """

    latency_s: float = 0.0
    jitter_s: float = 0.0
    command_latency_s: float = 0.0
    drop_rate: float = 0.0
    drop_messages: tuple[str, ...] = ()
    noise: Mapping[str, float] = field(default_factory=dict)
    bias: Mapping[str, float] = field(default_factory=dict)
    seed: int = 0
    faults: tuple[str, ...] = ()
    mc_command_timeout_s: float = 0.1
    dyn_command_timeout_s: float = 0.2
    crc_fault_threshold: int = 3
    hold_until_enabled: bool = True
    dyn_enable_grace_s: float = 0.05
    dyn_speed_kp: float = 2000.0
    dyn_speed_ki: float = 10000.0
    inverter_temp_c: float = 45.0
    error_frames: bool = True
    sample_period_us: int = 100
    dyno_bench: bool = True

    def __post_init__(self) -> None:
        for key in ("latency_s", "jitter_s", "command_latency_s"):
            _check_number(key, getattr(self, key), 0.0, 1.0)
        _check_number("drop_rate", self.drop_rate, 0.0, 1.0)
        for key in ("mc_command_timeout_s", "dyn_command_timeout_s", "dyn_enable_grace_s"):
            _check_number(key, getattr(self, key), 1e-4, 60.0)
        for key in ("dyn_speed_kp", "dyn_speed_ki"):
            _check_number(key, getattr(self, key), 0.0, 1e6)
        _check_number("inverter_temp_c", self.inverter_temp_c, -40.0, 215.0)
        for key in ("crc_fault_threshold", "seed", "sample_period_us"):
            v = getattr(self, key)
            if isinstance(v, bool) or not isinstance(v, int) or v < (0 if key == "seed" else 1):
                raise EmulatorError(f"emulator {key} = {v!r}: must be an int >= 1")
        if self.sample_period_us > 255:
            raise EmulatorError(f"emulator sample_period_us = {self.sample_period_us}: 1..255")
        for key in ("hold_until_enabled", "error_frames", "dyno_bench"):
            if not isinstance(getattr(self, key), bool):
                raise EmulatorError(f"emulator {key} = {getattr(self, key)!r}: true or false")
        for key in ("noise", "bias"):
            m = getattr(self, key)
            if not isinstance(m, Mapping):
                raise EmulatorError(f"emulator {key} = {m!r}: must map signal names to numbers")
            for sig, v in m.items():
                _check_number(f"{key}.{sig}", v, -1e6 if key == "bias" else 0.0, 1e6)
            clean = {str(k): float(v) for k, v in m.items()}
            object.__setattr__(self, key, MappingProxyType(clean))
        object.__setattr__(self, "faults", tuple(self.faults))
        for f in self.faults:
            if f not in FAULTS:
                raise EmulatorError(f"emulator fault {f!r}: must be one of {', '.join(FAULTS)}")
        object.__setattr__(self, "drop_messages", tuple(self.drop_messages))

    def replace(self, **changes: Any) -> EmulatorConfig:
        """A validated copy with some fields changed."""
        return dataclasses.replace(self, **changes)


def _check_number(key: str, value: Any, lo: float, hi: float) -> None:
    if isinstance(value, bool) or not isinstance(value, (int, float)) or not (
        math.isfinite(value) and lo <= value <= hi
    ):
        raise EmulatorError(f"emulator {key} = {value!r}: must be a number in [{lo:g}, {hi:g}]")


_MS_KEYS = {
    "latency_ms": "latency_s", "jitter_ms": "jitter_s", "command_latency_ms": "command_latency_s",
    "mc_command_timeout_ms": "mc_command_timeout_s",
    "dyn_command_timeout_ms": "dyn_command_timeout_s", "dyn_enable_grace_ms": "dyn_enable_grace_s",
}


def emulator_config_from_mapping(raw: Mapping[str, Any] | None) -> EmulatorConfig:
    """Validate an emulator configuration mapping (YAML layout: times in ``*_ms`` keys).

    Raises:
        EmulatorError: unknown key or invalid value (named).
    """
    if raw is None:
        return EmulatorConfig()
    if not isinstance(raw, Mapping):
        raise EmulatorError(f"emulator configuration must be a mapping, got {type(raw).__name__}")
    names = {f.name for f in dataclasses.fields(EmulatorConfig)}
    kwargs: dict[str, Any] = {}
    for key, value in raw.items():
        if key in _MS_KEYS:
            if isinstance(value, bool) or not isinstance(value, (int, float)):
                raise EmulatorError(f"emulator {key} = {value!r}: must be milliseconds")
            kwargs[_MS_KEYS[key]] = value / 1000.0
        elif key in names and key not in _MS_KEYS.values():
            if key in ("faults", "drop_messages"):
                value = tuple(value or ())
            elif key in ("noise", "bias"):
                value = dict(value or {})
            kwargs[key] = value
        else:
            allowed = sorted(set(_MS_KEYS) | (names - set(_MS_KEYS.values())))
            raise EmulatorError(f"emulator: unknown key {key!r} (allowed: {', '.join(allowed)})")
    return EmulatorConfig(**kwargs)


def load_emulator_config(path: str | Path) -> EmulatorConfig:
    """Load an emulator configuration YAML file (an optional top-level ``emulator:`` key).

    Raises:
        EmulatorError: unreadable file, bad YAML or invalid content (the message names the file).
    """
    p = Path(path)
    try:
        raw = yaml.safe_load(p.read_text(encoding="utf-8"))
    except (OSError, yaml.YAMLError) as exc:
        raise EmulatorError(f"{p}: cannot read the emulator configuration: {exc}") from exc
    if isinstance(raw, Mapping) and set(raw) == {"emulator"}:
        raw = raw["emulator"]
    try:
        return emulator_config_from_mapping(raw)
    except EmulatorError as exc:
        raise EmulatorError(f"{p}: {exc}") from exc


def perturbed_params(
    base: str | Path | PlantParams = "paper",
    *,
    overrides: Mapping[str, Any] | None = None,
    scales: Mapping[str, float] | None = None,
) -> PlantParams:
    """Plant parameters of an emulated bench that is not the model.

    Args:
        base: parameter set name, YAML path or parameters.
        overrides: ``{"section.field": value}`` set as given.
        scales: ``{"section.field": factor}``, e.g. ``{"drivetrain.i_m": 1.03,
            "drivetrain.k_a": 0.95}`` for +3 % rotor inertia and -5 % half-shaft stiffness.

    Raises:
        EmulatorError: unknown parameter or an invalid result (from the plant's validation).
    """
    try:
        params = base if isinstance(base, PlantParams) else load_params(base, warn=False)
        flat = params.to_flat()
        changes: dict[str, Any] = dict(overrides or {})
        for key, factor in (scales or {}).items():
            if key not in flat or isinstance(flat[key], (bool, str)) or flat[key] is None:
                raise EmulatorError(f"cannot scale plant parameter {key!r} (not a number)")
            changes[key] = flat[key] * float(factor)
        return params.with_overrides(changes) if changes else params
    except IedsPlantError as exc:
        raise EmulatorError(f"plant parameters: {exc}") from exc


class _FeedbackEncoder:
    """Feedback encoding of the emulated ECUs: clamp/wrap to the DBC ranges, cantools packs.

    The same frames as :meth:`BenchCodec.encode_frame` with ``clamp=True`` (alive counter per
    message, CRC-8 over id + payload) at a fifth of the cost: the ranges are checked once here
    and cantools encodes raw values without re-checking them (``strict=False``). The bridge
    side keeps the strict codec; the tests check that every frame this encoder makes is
    accepted by it.
    """

    def __init__(self, codec: BenchCodec) -> None:
        self.codec = codec
        self._msgs = {m.name: m for m in codec.db.messages}
        self._counter: dict[str, int] = {}
        self.clamped = 0

    def reset(self) -> None:
        """Restart every alive counter at 0 (a node restart)."""
        self._counter.clear()

    def encode(self, spec: MessageSpec, signals: Mapping[str, float]) -> bytes:
        raws: dict[str, int] = {}
        for sig in spec.signals:
            value = float(signals[sig.name])
            if not math.isfinite(value):
                value = 0.0
                self.clamped += 1
            if sig.wraps:
                span = (sig.raw_max - sig.raw_min + 1) * sig.scale
                value = math.fmod(value - sig.minimum, span)
                if value < 0.0:
                    value += span
                raw = round(value / sig.scale) + sig.raw_min
                if raw > sig.raw_max:
                    raw = sig.raw_min
            else:
                raw = round((value - sig.offset) / sig.scale)
                if raw < sig.raw_min:
                    raw = sig.raw_min
                    self.clamped += 1
                elif raw > sig.raw_max:
                    raw = sig.raw_max
                    self.clamped += 1
            raws[sig.name] = raw
        name = spec.name
        counter = self._counter.get(name, 0)
        self._counter[name] = (counter + 1) % COUNTER_MODULO
        raws[COUNTER_SIGNAL] = counter
        raws[CRC_SIGNAL] = 0
        data = bytearray(
            self._msgs[name].encode(raws, scaling=False, padding=False, strict=False)
        )
        data[-1] = frame_crc(spec.frame_id, data)
        return bytes(data)


#: Stamp of the first period of a bag written by :func:`run_closed_loop` (2026-01-01 UTC).
REFERENCE_EPOCH_NS = 1_767_225_600 * 1_000_000_000
#: Inertia left behind the tyre spring on the dynamometer bench [kg·m²].
DYNO_RESIDUAL_INERTIA = 1.0


def dyno_bench_params(params: PlantParams,
                      residual_inertia: float = DYNO_RESIDUAL_INERTIA) -> PlantParams:
    """The plant as a dynamometer bench: the vehicle's inertia moved onto the wheel hubs.

    On the bench the dynamometer replaces wheels, tyres and vehicle at the half shafts and
    emulates the vehicle's inertia (docs/can.md: "the dyno emulates the vehicle on the wheel
    shaft: no tyre"); its speed is the one DYN_Feedback reports. In the 7-DOF model that is
    ``i_w' = i_w + (i_v - r) / 2`` per wheel hub and ``i_v' = r`` (a small residual behind the
    unchanged tyre spring, where the load acts): the total inertia and the half-shaft mode stay,
    the tyre mode (wheel against vehicle) leaves the band of the controller.

    Args:
        params: plant parameters (possibly perturbed).
        residual_inertia: what stays on the vehicle node [kg·m²].
    """
    d = params.drivetrain
    if d.i_v <= residual_inertia:
        return params
    return params.with_overrides({"drivetrain.i_w": d.i_w + (d.i_v - residual_inertia) / 2,
                                  "drivetrain.i_v": residual_inertia})


@dataclass
class _Timed:
    """A command frame waiting for its application time."""

    due_s: float
    frame: DecodedFrame


class BenchEmulator:
    """The emulated motor controller + dynamometer on a bus (module docstring).

    Args:
        profile: the bench profile (bus, DBC, cycle times of the feedback it sends).
        params: plant parameters of the emulated bench (default: ``paper``).
        config: deviations (latency, noise, faults...).
        bus: an open bus to use (default: :func:`open_bus` of the profile in :meth:`start`;
            with a virtual profile it must be in the same process as the bridge).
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
    """

    def __init__(
        self,
        profile: BenchProfile,
        params: PlantParams | None = None,
        config: EmulatorConfig | None = None,
        *,
        bus: can.BusABC | None = None,
        initial_speed_rad_s: float = 0.0,
        initial_load_nm: float = 0.0,
        road_load: bool = True,
        log_path: str | Path | None = None,
        clock: Clock = time.monotonic,
        on_tick: Callable[[BenchEmulator], None] | None = None,
        host: Any = None,
    ) -> None:
        self.profile = profile
        self.config = config or EmulatorConfig()
        self.model_params = params if params is not None else load_params("paper", warn=False)
        self.params = (dyno_bench_params(self.model_params) if self.config.dyno_bench
                       else self.model_params)
        self.codec = BenchCodec(profile.dbc_path, max_counter_delta=profile.max_counter_delta)
        self.encoder = _FeedbackEncoder(self.codec)
        self.clock = clock
        self.on_tick = on_tick
        self.host = host
        self._bus = bus
        self._own_bus = bus is None
        self.log_path = Path(log_path) if log_path is not None else None
        self.log: CanLog | None = None
        self._lock = threading.RLock()
        self._thread: threading.Thread | None = None
        self._stop = threading.Event()
        self.plant = Plant(self.params)
        self.period_s = self.plant.loop_period_s
        self.initial = (float(initial_speed_rad_s), float(initial_load_nm), bool(road_load))
        self._check_config(self.config)
        self._cycles = self._feedback_cycles()
        stride = int(round(self.config.sample_period_us * 1e-6 / self.plant.dt_s))
        self._fd_rows = self.plant.n_sub - 1 - stride * np.arange(_FD_SAMPLES - 1, -1, -1)
        self._rng = np.random.default_rng(self.config.seed)
        self.faults: set[str] = set(self.config.faults)
        self.reset()

    # ---- configuration ----------------------------------------------------------------------

    def _check_config(self, cfg: EmulatorConfig) -> None:
        feedback = {
            s.name for n, spec in self.codec.specs.items() if not spec.is_command
            for s in spec.signals
        }
        for key in ("noise", "bias"):
            for sig in getattr(cfg, key):
                if sig != PHASE_CURRENT_KEY and sig not in feedback:
                    raise EmulatorError(
                        f"emulator {key}.{sig}: not a feedback signal of the DBC "
                        f"(e.g. motor_speed_radps, te_nm, dyn_shaft_torque_nm, "
                        f"wheel_speed_radps, {PHASE_CURRENT_KEY})"
                    )
        for name in cfg.drop_messages:
            spec = self.codec.specs.get(name)
            if spec is None or spec.is_command:
                raise EmulatorError(f"emulator drop_messages: {name!r} is not a feedback message")
        stride = cfg.sample_period_us * 1e-6 / self.plant.dt_s
        if "MC_PhaseCurrentFD" in self.profile.cycle_times_s and (
            abs(stride - round(stride)) > 1e-6 or round(stride) * _FD_SAMPLES > self.plant.n_sub
        ):
            raise EmulatorError(
                f"emulator sample_period_us = {cfg.sample_period_us}: must be a multiple of the "
                f"plant sub-step {self.plant.dt_s * 1e6:g} µs with {_FD_SAMPLES} samples fitting "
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

    def configure(self, config: EmulatorConfig) -> None:
        """Replace the deviations at run time (faults listed in it are added)."""
        self._check_config(config)
        stride = int(round(config.sample_period_us * 1e-6 / self.plant.dt_s))
        with self._lock:
            self.config = config
            self._fd_rows = self.plant.n_sub - 1 - stride * np.arange(_FD_SAMPLES - 1, -1, -1)
            self.faults |= set(config.faults)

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
                    self.codec.reset()
                    self.encoder.reset()
                    self._pending_cmds.clear()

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
            self._cmd: dict[str, DecodedFrame] = {}
            self._cmd_rx_s: dict[str, float] = {}
            self._pending_cmds: list[_Timed] = []
            self._tx_queue: list[tuple[float, int, can.Message, str]] = []
            self._tx_seq = 0
            self._last_due: dict[int, float] = {}
            self._last_data: dict[str, bytes] = {}
            self._mc_enabled_since: float | None = None
            self._mc_fault_flags: set[str] = set()
            self._dyn_fault_flags: set[str] = set()
            self._bad_cmd_run = 0
            self._dyn_integral = 0.0
            self._pending_error_frame: str | None = None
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
                ),
                0,
            )
            self.sent: dict[str, int] = dict.fromkeys(self._cycles, 0)
            self.tick_lateness = np.zeros(0)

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
        if self._bus is None:
            raise EmulatorError("the bench emulator is not started")
        return self._bus

    # ---- receive ------------------------------------------------------------------------------

    def _receive(self, now_s: float) -> None:
        bus = self._bus
        if bus is None:
            return
        while True:
            try:
                msg = bus.recv(timeout=0.0)
            except Exception:  # a bus that is gone: nothing to receive
                return
            if msg is None:
                return
            if self.log is not None:
                self.log.on_message_received(msg)
            if msg.is_error_frame:
                continue
            if "bus_off" in self.faults:
                self.counters["ignored_while_bus_off"] += 1
                continue
            spec = self.codec.message_by_id(msg.arbitration_id)
            if spec is not None and not spec.is_command:
                continue  # another node's feedback (or our own echo)
            result = self.codec.decode(
                msg.arbitration_id, msg.data, is_fd=msg.is_fd, is_extended_id=msg.is_extended_id
            )
            if isinstance(result, DecodedFrame):
                self.counters["commands_accepted"] += 1
                if result.name in ("MC_Command", "MC_HarmonicVoltage"):
                    self._bad_cmd_run = 0
                due = now_s + self.config.command_latency_s
                if self.config.command_latency_s > 0.0:
                    self._pending_cmds.append(_Timed(due, result))
                else:
                    self._apply_cmd(result, now_s)
            else:
                self.counters["commands_rejected"] += 1
                if result.name in ("MC_Command", "MC_HarmonicVoltage"):
                    self._bad_cmd_run += 1
                    if self._bad_cmd_run >= self.config.crc_fault_threshold:
                        self._mc_fault_flags.add("fault_cmd_crc")

    def _apply_cmd(self, frame: DecodedFrame, now_s: float) -> None:
        self._cmd[frame.name] = frame
        self._cmd_rx_s[frame.name] = now_s
        sig = frame.signals
        if frame.name == "MC_Command" and not sig["enable"]:
            # the host disarmed: the MC clears its command faults (a fault reset request)
            self._mc_fault_flags.discard("fault_cmd_timeout")
            self._mc_fault_flags.discard("fault_cmd_crc")
        if frame.name == "DYN_Command" and not sig["dyn_enable"]:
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
        cmd = self._cmd.get("MC_Command")
        hb = self._cmd.get("HOST_Heartbeat")
        if "mc_overtemp" in self.faults:
            self._mc_fault_flags.add("fault_overtemp")
        else:
            self._mc_fault_flags.discard("fault_overtemp")
        host_estop = bool(cmd is not None and cmd.signals["estop"]) or bool(
            hb is not None and hb.signals["host_estop"]
        )
        wants = cmd is not None and bool(cmd.signals["enable"]) and not host_estop
        fresh = self._fresh("MC_Command", now_s, cfg.mc_command_timeout_s)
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
        cmd = self._cmd.get("DYN_Command")
        if "dyn_drive" in self.faults:
            self._dyn_fault_flags.add("dyn_fault_drive")
        else:
            self._dyn_fault_flags.discard("dyn_fault_drive")
        enabled = cmd is not None and bool(cmd.signals["dyn_enable"])
        fresh = self._fresh("DYN_Command", now_s, cfg.dyn_command_timeout_s)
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
        mode = int(cmd.signals["dyn_mode"])
        if mode == DYN_MODE_TORQUE:
            self.dyn_state = DYN_STATES["TORQUE_CONTROL"]
            return float(cmd.signals["dyn_load_torque_nm"]) / ratio
        if mode == DYN_MODE_SPEED:
            self.dyn_state = DYN_STATES["SPEED_CONTROL"]
            err = wheel_speed - float(cmd.signals["dyn_speed_setpoint_radps"])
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
                cmd = self._cmd["MC_Command"]
                torque = float(cmd.signals["torque_ref_nm"])
                hv_frame = self._cmd.get("MC_HarmonicVoltage")
                if hv_frame is not None and self._fresh(
                    "MC_HarmonicVoltage", now_s, self.config.mc_command_timeout_s
                ):
                    s = hv_frame.signals
                    hv = np.array([s["u_d5_v"], s["u_q5_v"], s["u_d7_v"], s["u_q7_v"]])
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

    @property
    def _sensor_active(self) -> bool:
        return bool(self.config.noise or self.config.bias)

    def _sensor(self, name: str, value: float) -> float:
        """A measured value: the true one plus the configured bias and Gaussian noise."""
        cfg = self.config
        if not (cfg.noise or cfg.bias):
            return value
        key = name
        if key not in cfg.bias and key not in cfg.noise and name[:2] == "i_" and (
            name[2:3] in ("a", "b", "c") and name[3:4] == "_"
        ):
            key = PHASE_CURRENT_KEY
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

    def _signals(self, name: str) -> dict[str, Any]:
        out = self.output
        sen = self._sensor
        if name == "MC_Feedback1":
            return {
                "motor_speed_radps": sen("motor_speed_radps", float(out.velocity[0])),
                "te_nm": sen("te_nm", float(out.effort[0])),
                "motor_angle_rad": sen("motor_angle_rad", float(out.position[0])),
            }
        if name == "MC_CurrentDQ":
            return {
                "i_d_a": sen("i_d_a", float(out.i_dq[0])),
                "i_q_a": sen("i_q_a", float(out.i_dq[1])),
                "theta_e_rad": sen("theta_e_rad", out.theta_e),
            }
        if name == "MC_HarmonicCurrent":
            h = out.harmonic_current
            return {
                f"i_{n}_a": sen(f"i_{n}_a", float(h[k]))
                for k, n in enumerate(("d5", "q5", "d7", "q7"))
            }
        if name == "MC_PhaseCurrent":
            i = out.i_abc
            return {f"i_{p}_a": sen(f"i_{p}_a", float(i[k])) for k, p in enumerate("abc")}
        if name == "MC_PhaseCurrentFD":
            batch = out.i_abc_batch
            rows = batch[self._fd_rows]                # oldest first, the last one at the end
            values = rows.ravel().tolist()            # i_a_0, i_b_0, i_c_0, i_a_1, ...
            sig = dict(zip(_FD_NAMES, values, strict=True))
            if self._sensor_active:
                for key in _FD_NAMES:
                    sig[key] = sen(key, sig[key])
            sig["sample_period_us"] = self.config.sample_period_us
            return sig
        if name == "MC_Status":
            flags = self._mc_fault_flags
            return {
                "mc_state": self.mc_state,
                "mc_armed": int(self.mc_state == MC_STATES["RUNNING"]),
                **{
                    f: int(f in flags)
                    for f in (
                        "fault_overcurrent", "fault_overvoltage", "fault_undervoltage",
                        "fault_overtemp", "fault_overspeed", "fault_position_sensor",
                        "fault_cmd_timeout", "fault_cmd_crc",
                    )
                },
                "dc_bus_voltage_v": self.params.inverter.v_dc_v,
                "inverter_temp_c": self.config.inverter_temp_c,
            }
        if name == "DYN_Feedback":
            return {
                "dyn_shaft_torque_nm": sen("dyn_shaft_torque_nm", float(out.effort[5])),
                "wheel_speed_radps": sen("wheel_speed_radps", float(out.velocity[5])),
                "wheel_angle_rad": sen("wheel_angle_rad", float(out.position[5])),
            }
        if name == "DYN_VehicleSim":
            # the vehicle the dyno emulates: on the dyno bench its rotor (the wheel node),
            # in the road-load simulation the model's vehicle behind the tyres
            j = 5 if self.config.dyno_bench else 6
            return {
                "vehicle_speed_radps": sen("vehicle_speed_radps", float(out.velocity[j])),
                "vehicle_angle_rad": sen("vehicle_angle_rad", float(out.position[j])),
            }
        if name == "DYN_Status":
            flags = self._dyn_fault_flags
            return {
                "dyn_state": self.dyn_state,
                **{
                    f: int(f in flags)
                    for f in (
                        "dyn_fault_overspeed", "dyn_fault_overtorque", "dyn_fault_cmd_timeout",
                        "dyn_fault_drive",
                    )
                },
                "dyn_road_load_nm": sen("dyn_road_load_nm", float(out.effort[6])),
            }
        raise EmulatorError(f"{name} is not a feedback message the emulator sends")

    def _silent(self, name: str) -> bool:
        if "bus_off" in self.faults:
            return True
        if "mc_silent" in self.faults and name in MC_MESSAGES:
            return True
        return "dyn_silent" in self.faults and name in DYN_MESSAGES

    def _queue_feedback(self, now_s: float) -> None:
        cfg = self.config
        for name, every in self._cycles.items():
            if self.ticks % every:
                continue
            if self._silent(name):
                continue
            spec = self.codec.message(name)
            if "frozen_feedback" in self.faults and name in self._last_data:
                data = self._last_data[name]
            else:
                data = self.encoder.encode(spec, self._signals(name))
                self._last_data[name] = data
            if "bad_crc" in self.faults:
                data = data[:-1] + bytes([data[-1] ^ 0x5A])
            drops = cfg.drop_rate > 0.0 and (not cfg.drop_messages or name in cfg.drop_messages)
            if drops and self._rng.random() < cfg.drop_rate:
                self.counters["feedback_dropped"] += 1
                continue
            is_fd = self.profile.fd or spec.is_fd
            msg = can.Message(
                arbitration_id=spec.frame_id, data=data, is_extended_id=False, is_fd=is_fd,
                bitrate_switch=is_fd and self.profile.brs,
            )
            due = now_s + cfg.latency_s
            if cfg.jitter_s > 0.0:
                due += cfg.jitter_s * float(self._rng.random())
            due = max(due, self._last_due.get(spec.frame_id, due))  # one sender keeps its order
            self._last_due[spec.frame_id] = due
            heapq.heappush(self._tx_queue, (due, self._tx_seq, msg, name))
            self._tx_seq += 1

    def _send(self, msg: can.Message) -> bool:
        try:
            self.bus.send(msg)
        except Exception:  # a full or closed bus: counted, never fatal for the loop
            self.counters["tx_errors"] += 1
            return False
        if self.log is not None:
            self.log.log_tx(msg)
        return True

    def _send_error_frame(self) -> None:
        kind, self._pending_error_frame = self._pending_error_frame, None
        if kind is None or not self.config.error_frames or self._bus is None:
            return
        if kind == "bus_off":
            cls, data = CAN_ERR_BUSOFF, bytes(8)
        else:
            cls = CAN_ERR_RESTARTED | CAN_ERR_CRTL
            data = bytes([0, CAN_ERR_CRTL_ACTIVE]) + bytes(6)
        msg = can.Message(arbitration_id=cls, data=data, is_error_frame=True, is_extended_id=True)
        if self._send(msg):
            self.counters["error_frames"] += 1

    def flush(self, now_s: float | None = None, *, notify_host: bool = True) -> int:
        """Send the queued feedback frames that are due at ``now_s``; returns how many (the
        host sharing the thread then takes them, unless ``notify_host`` is False)."""
        now_s = self.clock() if now_s is None else now_s
        n = 0
        with self._lock:
            q = self._tx_queue
            while q and q[0][0] <= now_s + 1e-9:
                _, _, msg, name = heapq.heappop(q)
                if self._silent(name):
                    continue  # fell silent while the frame was in flight
                if self._send(msg):
                    self.counters["feedback_sent"] += 1
                    self.sent[name] += 1
                    n += 1
        if n and notify_host and self.host is not None:
            self.host.after_tick(now_s)
        return n

    def next_due_s(self) -> float | None:
        """Steady-clock time of the next queued feedback frame (None: queue empty)."""
        with self._lock:
            return self._tx_queue[0][0] if self._tx_queue else None

    # ---- thread -------------------------------------------------------------------------------

    def start(self) -> BenchEmulator:
        """Open the bus (unless given) and run the steady-clock loop in a thread."""
        if self._thread is not None:
            return self
        if self._bus is None:
            self._bus = open_bus(self.profile)
        if self.log_path is not None and self.log is None:
            self.log = CanLog(self.log_path)
        self._stop.clear()
        self._thread = threading.Thread(target=self._run, name="ieds-bench-emulator", daemon=True)
        self._thread.start()
        return self

    def _run(self) -> None:
        period = self.period_s
        next_tick = self.clock()
        lateness = np.zeros(4096)
        k = 0
        while not self._stop.is_set():
            now = self.clock()
            if now >= next_tick:
                late = now - next_tick
                lateness[k % lateness.size] = late
                k += 1
                if late > 0.5 * period:
                    self.counters["late_ticks"] += 1
                self.tick(now)
                next_tick += period
                if now - next_tick > 10 * period:  # far behind (suspended?): resynchronise
                    skipped = int((now - next_tick) // period)
                    self.counters["skipped_ticks"] += skipped
                    next_tick += skipped * period
                self.tick_lateness = lateness[: min(k, lateness.size)]
                continue
            due = self.next_due_s()
            if due is not None and due <= now:
                self.flush(now)
                continue
            wake = next_tick if due is None else min(next_tick, due)
            self._stop.wait(max(0.0, wake - self.clock()))

    def stop(self) -> None:
        """Stop the loop, close the log and (if opened here) the bus (idempotent)."""
        self._stop.set()
        if self._thread is not None:
            self._thread.join(timeout=2.0)
            self._thread = None
        if self.log is not None:
            self.log.stop()
            self.log = None
        if self._own_bus and self._bus is not None:
            self._bus.shutdown()
            self._bus = None

    def __enter__(self) -> BenchEmulator:
        return self.start()

    def __exit__(self, *exc: object) -> None:
        self.stop()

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

    def stats(self) -> dict[str, Any]:
        """Counters (plain types): ticks, plant steps, frames, rejections, tick lateness."""
        with self._lock:
            late = self.tick_lateness
            return {
                **self.counters,
                "clamped": self.encoder.clamped,
                "sent": dict(self.sent),
                "codec": self.codec.stats.as_dict(),
                "tick_late_ms_p99": float(np.percentile(late, 99) * 1e3) if late.size else 0.0,
                "tick_late_ms_max": float(late.max() * 1e3) if late.size else 0.0,
            }


# ---- deterministic closed loop over the bench DBC (no threads, no ROS) ----------------------

def run_closed_loop(
    scenario: str,
    mode: str = "pd-hci",
    *,
    params: PlantParams | None = None,
    config: EmulatorConfig | None = None,
    profile: str | Path = "bench_sim_can.yaml",
    delay_periods: int = 0,
    feedback: str = "can",
    duration_s: float | None = None,
    record: str | Path | None = None,
    custom_data: Mapping[str, str] | None = None,
    epoch_ns: int = REFERENCE_EPOCH_NS,
    topics: Sequence[str] | None = None,
    batch_window_s: tuple[float, float] | None = None,
) -> dict[str, Any]:
    """The controller core against the emulated bench through the whole CAN path, in lockstep.

    Every loop period: the host (:class:`BridgeCore` + strict codec, as the bridge) sends its due
    frames, the emulator ticks (decodes them, runs the plant, encodes feedback), the host decodes
    the feedback, and :class:`ieds_controller.pdhci.PdHciController` answers the decoded state;
    its command reaches the bus ``delay_periods`` periods later than in the lockstep ROS run
    (0 = the same one-period latency). No threads or wall clock: what differs from the
    simulation is only the bench -- the DBC's quantisation, the dynamometer-bench plant, the
    emulator's deviations and the delay -- which is how the costs of latency and quantisation are
    measured (docs/can.md, "Bridge node and bench emulator").

    Args:
        scenario: scenario name or YAML (initial point, references, metric windows).
        mode: controller mode ``none | pd | hci | pd-hci``.
        params: plant parameters of the model (the controller's; the bench is derived from them
            by :func:`dyno_bench_params` unless the config says otherwise).
        config: emulator deviations (default: an ideal bench).
        profile: bench profile (cycle times; its bus is a private virtual channel here).
        delay_periods: extra command delay [loop periods].
        feedback: ``can`` (decoded frames, what the bridge publishes) or ``exact`` (the
            emulated plant's own outputs; vehicle speed as DYN_VehicleSim reports it): the
            difference is the cost of the feedback quantisation.
        duration_s: override the scenario's duration [s].
        record: write a rosbag2 bag (MCAP) there with what the bridge would publish from the
            decoded frames (joint_states, harmonic_current, current_dq, current_abc and the
            10 kHz current_abc_batch), the controller's commands (motor_torque,
            harmonic_voltage, speed_reference, load_torque on change) and /diagnostics at 1 Hz;
            stamps ``epoch_ns`` + the period index (bench time, wall-clock-like), commands
            stamped with the state they answer.
        custom_data: extra metadata.yaml ``custom_data`` of the bag.
        epoch_ns: stamp of the first period in the bag [ns since the epoch].
        topics: topics to write (default: all of the above).
        batch_window_s: write current_abc_batch only within this plant-time window [s]
            (a small bag; default: always).

    Returns:
        ``{"metrics": {...}, "t_s", "motor_speed_radps", "half_shaft_nm", "torque_ref_nm"}``;
        metrics: speed and half-shaft torque peak-to-peak, mean and fluctuation rate over the
        scenario's ``fluctuation`` window, i_a THD and 5th/7th over its ``thd`` window (10 kHz
        MC_PhaseCurrentFD samples), torque saturation count, bridge state at the end.
    """
    import uuid

    from ieds_bench_bridge.can.bridge_core import BridgeCore
    from ieds_bench_bridge.can.bus import FrameListener
    from ieds_bench_bridge.can.profile import load_profile
    from ieds_controller import metrics as M
    from ieds_controller.pdhci import Measurement, PdHciController
    from ieds_controller.scenarios import load_scenario

    if feedback not in ("can", "exact"):
        raise EmulatorError(f"feedback must be can or exact, got {feedback!r}")
    sc = load_scenario(scenario)
    model = params if params is not None else load_params("paper", warn=False)
    prof = load_profile(profile).with_changes(
        interface="virtual", channel=f"ieds-loop-{uuid.uuid4().hex[:10]}")
    now = [1000.0]
    clock = lambda: now[0]  # noqa: E731 - the simulated steady clock
    emu = BenchEmulator(prof, model, config, bus=open_bus(prof),
                        initial_speed_rad_s=sc.initial_speed_rad_s,
                        initial_load_nm=sc.initial_load_nm, road_load=sc.road_load, clock=clock)
    emu._own_bus = True
    core = BridgeCore(prof)
    codec = BenchCodec(prof.dbc_path, max_counter_delta=prof.max_counter_delta)
    host_bus = open_bus(prof)
    listener = FrameListener(codec, core, clock=clock)
    ctrl = PdHciController(model, mode, emu.period_s)
    period = emu.period_s
    n = int(round((duration_s or sc.duration_s) / period))
    queue: list[tuple[float, tuple[float, ...]]] = []
    t_motor = float(emu.output.effort[1] + model.motor.viscous_b_nms * sc.initial_speed_rad_s)
    ts = np.zeros(n)
    w_m, t_hs, t_ref = np.zeros(n), np.zeros(n), np.zeros(n)
    ia: list[np.ndarray] = []
    saturated = 0
    armed = False
    bag = (_ReferenceBagWriter(record, sc, mode, emu, custom_data, topics, batch_window_s)
           if record is not None else None)
    try:
        for k in range(n):
            t = k * period
            for name, sig in core.frames_due(now[0]):
                frame = codec.encode_frame(name, sig, clamp=True)
                host_bus.send(can.Message(arbitration_id=frame.arbitration_id, data=frame.data,
                                          is_extended_id=False, is_fd=True,
                                          bitrate_switch=True))
            emu.tick(now[0])
            while (msg := host_bus.recv(0.0)) is not None:
                listener.on_message_received(msg)
            js = core.joint_states()
            hc_sig = core.latest("MC_HarmonicCurrent")
            dq = core.latest("MC_CurrentDQ")
            if feedback == "exact" or hc_sig is None or dq is None:
                out = emu.output
                wm, ww, we = float(out.velocity[0]), float(out.velocity[5]), float(out.omega_e)
                wv = ww if emu.config.dyno_bench else float(out.velocity[6])
                hc = np.asarray(out.harmonic_current, dtype=float).copy()
                i_dq = (float(out.i_dq[0]), float(out.i_dq[1]))
            else:
                wm, ww, we = js.velocity[0], js.velocity[5], core.omega_e_radps()
                wv = js.velocity[6]
                hc = np.array([hc_sig["i_d5_a"], hc_sig["i_q5_a"], hc_sig["i_d7_a"],
                               hc_sig["i_q7_a"]])
                i_dq = (dq["i_d_a"], dq["i_q_a"])
            ref, load = sc.speed_ref(t), sc.load_torque(t)
            if k == 0:
                ctrl.reset(Measurement(t, wm, ww, hc, we, ref, load, i_dq,
                                       omega_vehicle_rad_s=wv), torque_nm=t_motor)
            out_c = ctrl.step_values(t, wm, ww, hc, we, ref, load, i_dq, wv)
            saturated += int(bool(out_c[4]))
            queue.append((out_c[0], tuple(out_c[3])))
            torque, hv = queue.pop(0) if len(queue) > delay_periods else (t_motor, (0.0,) * 4)
            core.on_command(torque, hv, now[0])
            core.on_load_torque(load, now[0])
            if not armed:
                armed = core.arm(now[0]).ok
            fd = core.latest("MC_PhaseCurrentFD")
            if fd is not None:
                ia.append(np.array([fd[f"i_a_{j}_a"] for j in range(10)]))
            ts[k], w_m[k], t_hs[k], t_ref[k] = emu.plant_time_s, wm, js.effort[5], out_c[0]
            if bag is not None:
                bag.period(epoch_ns + int(round(k * period * 1e9)), core, out_c, ref, load,
                           now[0], emu.plant_time_s)
            now[0] += period
    finally:
        emu.stop()
        host_bus.shutdown()
        if bag is not None:
            bag.close()
    res: dict[str, Any] = {"scenario": sc.name, "mode": mode, "delay_periods": delay_periods,
                           "feedback": feedback, "bridge_state": core.state.name,
                           "torque_saturated_steps": saturated}
    lo, hi = sc.window("fluctuation") if "fluctuation" in sc.windows else (0.0, sc.duration_s)
    sel = (ts > lo) & (ts <= hi)
    if sel.any():
        fs, fh = M.fluctuation(w_m[sel] * 30 / math.pi), M.fluctuation(t_hs[sel])
        res.update(speed_pp_rpm=fs.peak_to_peak, speed_mean_rpm=fs.mean,
                   speed_fluctuation_pct=fs.rate_pct, half_shaft_pp_nm=fh.peak_to_peak,
                   half_shaft_mean_nm=fh.mean, half_shaft_fluctuation_pct=fh.rate_pct)
    if "thd" in sc.windows and ia:
        t0, t1 = sc.window("thd")
        wave = np.concatenate(ia)
        tw = np.repeat(ts[: len(ia)], 10) - period + np.tile(np.arange(1, 11) * 1e-4, len(ia))
        pick = (tw >= t0) & (tw < t1)
        f1 = sc.initial_speed_rad_s * model.motor.pole_pairs / (2 * math.pi)
        if pick.sum() > 20 and f1 > 0:
            th = M.thd(wave[pick], 1e-4, f1)
            res.update(thd_pct=th.thd_pct, h5_pct=th.harmonics.get(5, math.nan),
                       h7_pct=th.harmonics.get(7, math.nan))
    return {"metrics": res, "t_s": ts, "motor_speed_radps": w_m, "half_shaft_nm": t_hs,
            "torque_ref_nm": t_ref}


class _ReferenceBagWriter:
    """What the bridge and the controller would publish, written with BagWriter (rosbags)."""

    def __init__(self, path: str | Path, scenario: Any, mode: str, emu: BenchEmulator,
                 custom_data: Mapping[str, str] | None, topics: Sequence[str] | None = None,
                 batch_window_s: tuple[float, float] | None = None) -> None:
        from ieds_tools.bags import topics as T
        from ieds_tools.bags.writer import BagWriter

        self.T = T
        every = [T.JOINT_STATES, T.HARMONIC_CURRENT, T.CURRENT_DQ, T.CURRENT_ABC,
                 T.CURRENT_ABC_BATCH, T.MOTOR_TORQUE, T.HARMONIC_VOLTAGE, T.SPEED_REFERENCE,
                 T.LOAD_TORQUE, T.DIAGNOSTICS]
        if topics is not None:
            bad = [t for t in topics if t not in every]
            if bad:
                raise EmulatorError(f"cannot record {', '.join(bad)} (can: {', '.join(every)})")
        self.topics = list(topics) if topics is not None else every
        self.want = set(self.topics)
        self.batch_window = batch_window_s
        cfg = emu.config
        meta = {
            "ieds.source": "bench-emulator (run_closed_loop: the whole CAN path, lockstep)",
            "ieds.scenario": scenario.name, "ieds.controller": mode, "ieds.mode": "bench",
            "ieds.rate_hz": f"{1.0 / emu.period_s:g}",
            "ieds.duration_s": f"{scenario.duration_s:g}",
            "ieds.bench.dyno_bench": str(cfg.dyno_bench).lower(),
            "ieds.bench.plant": json.dumps(_param_diff(emu.model_params)),
            "ieds.bench.emulator": json.dumps({
                "latency_ms": cfg.latency_s * 1e3, "jitter_ms": cfg.jitter_s * 1e3,
                "command_latency_ms": cfg.command_latency_s * 1e3, "drop_rate": cfg.drop_rate,
                "noise": dict(cfg.noise), "bias": dict(cfg.bias), "seed": cfg.seed}),
            **(custom_data or {}),
        }
        self.writer = BagWriter(path, self.topics, flush_interval_s=None, strict=True,
                                custom_data=meta)
        self.last_load: float | None = None
        self.next_diag = 0.0

    def period(self, stamp: int, core: Any, out_c: tuple, ref: float, load: float,
               now_s: float, plant_t_s: float) -> None:
        T, w, want = self.T, self.writer, self.want
        if any(core.latest(n) is None for n in ("MC_Feedback1", "DYN_Feedback", "DYN_Status")):
            return                    # as the bridge: no state before the first feedback
        if T.JOINT_STATES in want:
            js = core.joint_states()
            w.write(T.JOINT_STATES, stamp, T.joint_state_msg(stamp, js.name, js.position,
                                                             js.velocity, js.effort))
        hc = core.latest("MC_HarmonicCurrent")
        if hc is not None and T.HARMONIC_CURRENT in want:
            w.write(T.HARMONIC_CURRENT, stamp, T.joint_state_msg(
                stamp, ("d5", "q5", "d7", "q7"),
                (hc["i_d5_a"], hc["i_q5_a"], hc["i_d7_a"], hc["i_q7_a"]),
                (core.omega_e_radps(),)))
        dq = core.latest("MC_CurrentDQ")
        if dq is not None and T.CURRENT_DQ in want:
            w.write(T.CURRENT_DQ, stamp, T.vector3_stamped(stamp, dq["i_d_a"], dq["i_q_a"],
                                                           dq["theta_e_rad"]))
        fd = core.latest("MC_PhaseCurrentFD")
        if fd is not None and (T.CURRENT_ABC in want or T.CURRENT_ABC_BATCH in want):
            ia = [fd[f"i_a_{j}_a"] for j in range(_FD_SAMPLES)]
            ib = [fd[f"i_b_{j}_a"] for j in range(_FD_SAMPLES)]
            ic = [fd[f"i_c_{j}_a"] for j in range(_FD_SAMPLES)]
            dt_ns = int(fd["sample_period_us"]) * 1000
            if T.CURRENT_ABC in want:
                w.write(T.CURRENT_ABC, stamp, T.vector3_stamped(stamp, ia[-1], ib[-1], ic[-1]))
            win = self.batch_window
            if T.CURRENT_ABC_BATCH in want and (win is None or win[0] <= plant_t_s <= win[1]):
                first = stamp - (_FD_SAMPLES - 1) * dt_ns
                w.write(T.CURRENT_ABC_BATCH, first, T.batch_msg(
                    first, dt_ns, ("i_a", "i_b", "i_c"), ia, ib, ic))
        if load != self.last_load and T.LOAD_TORQUE in want:
            self.last_load = load
            w.write(T.LOAD_TORQUE, stamp, T.wrench_stamped(stamp, torque=(0.0, 0.0, load)))
        if T.SPEED_REFERENCE in want:
            w.write(T.SPEED_REFERENCE, stamp, T.vector3_stamped(stamp, ref, load))
        if T.HARMONIC_VOLTAGE in want:
            w.write(T.HARMONIC_VOLTAGE, stamp, T.joint_state_msg(
                stamp, ("d5", "q5", "d7", "q7"), out_c[3]))
        if T.MOTOR_TORQUE in want:
            w.write(T.MOTOR_TORQUE, stamp, T.wrench_stamped(stamp, (out_c[1], out_c[2], load),
                                                            (0.0, 0.0, out_c[0])))
        if now_s >= self.next_diag and T.DIAGNOSTICS in want:
            self.next_diag = now_s + 1.0
            d = core.diagnostics(now_s)
            w.write(T.DIAGNOSTICS, stamp, T.diagnostic_array(
                stamp, [("ieds/bridge_node", d["level_code"], d["message"], d["values"])],
                hardware_id="bench-emulator"))

    def close(self) -> None:
        self.writer.close()


def _param_diff(params: PlantParams) -> dict[str, Any]:
    """Plant parameters that differ from the paper set (the bench's perturbations)."""
    base = load_params("paper", warn=False).to_flat()
    return {k: v for k, v in params.to_flat().items() if base.get(k) != v and k != "name"}

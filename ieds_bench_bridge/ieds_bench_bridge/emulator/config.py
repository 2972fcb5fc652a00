"""The bench emulator's configuration: how the emulated bench deviates from an ideal one, its
vocabulary (faults, states, messages) and the plant it emulates (perturbed, dynamometer bench).
No ROS.
"""
from __future__ import annotations

import dataclasses
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from pathlib import Path
from types import MappingProxyType
from typing import Any

from ieds_bench_bridge.errors import EmulatorError
from ieds_common.paramfile import check_number, read_yaml_mapping
from ieds_plant.errors import IedsPlantError
from ieds_plant.params import PlantParams, load_params

Clock = Callable[[], float]

#: Faults that :meth:`BenchEmulator.set_fault` injects.
FAULTS = (
    "bus_off", "frozen_feedback", "mc_silent", "dyn_silent", "bad_crc", "mc_overtemp",
    "dyn_drive", "mc_estop",
)
MC_STATES = {"INIT": 0, "STANDBY": 1, "READY": 2, "RUNNING": 3, "FAULT": 4, "ESTOP": 5}
DYN_STATES = {"OFF": 0, "READY": 1, "TORQUE_CONTROL": 2, "SPEED_CONTROL": 3, "FAULT": 4}
#: Convenience noise/bias key for every phase-current signal.
PHASE_CURRENT_KEY = "phase_current_a"
FD_SAMPLES = 10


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
        sample_period_us: phase-current sample period of the batch (MC_PhaseCurrentFD on the
            shipped DBC) [µs].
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
    check_number(key, value, lo, hi, EmulatorError, "emulator")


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
    raw = read_yaml_mapping(p, EmulatorError, "emulator configuration", unwrap=("emulator",))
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



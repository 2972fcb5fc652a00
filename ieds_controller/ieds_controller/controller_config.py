"""Controller configuration: ``config/controller.yaml`` <-> a frozen, validated dataclass.

The YAML uses the ROS 2 parameter-file layout (``/controller_node: ros__parameters: ...``) so the
rclpy node loads the same file with ``--params-file``; nested mappings become dotted ROS
parameter names (``pd.gain``, ``hci.bandwidth_hz``). ROS parameters cannot be null, so "derive
it from the plant" is spelled ``0`` (or a negative number where 0 is a valid value); the field
docs say which.

Usage::

    cfg = load_controller_config()                       # packaged defaults
    cfg = load_controller_config("my.yaml", overrides={"pd.gain": 2.0})
    flat = cfg.to_flat()                                 # {"mode": ..., "pd.gain": ...}
    cfg2 = ControllerConfig.from_flat(flat)              # from ROS parameters
"""
from __future__ import annotations

import dataclasses
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import yaml

from ieds_common.paramfile import check_field, read_yaml_mapping
from ieds_controller.errors import ControllerConfigError

__all__ = [
    "CONTROLLER_MODES",
    "DEFAULT_CONFIG_PATH",
    "ControllerConfig",
    "HciConfig",
    "PdConfig",
    "SpeedConfig",
    "load_controller_config",
]

DEFAULT_CONFIG_PATH = Path(__file__).resolve().parent / "config" / "controller.yaml"
NODE_KEY = "/controller_node"
CONTROLLER_MODES = ("none", "pd", "hci", "pd-hci")
PLANT_MODELS = ("kinematic", "tooth", "table5")
#: PD variants: the paper's law, or it with an order-tracking notch on the correction.
PD_VARIANTS = ("paper", "order_notch")
_SECTION_NAMES = ("pd", "hci", "speed")


def _f(default: Any, unit: str = "-", lo: float | None = None, hi: float | None = None, *,
       lo_open: bool = False, choices: tuple[str, ...] | None = None, doc: str = "") -> Any:
    return field(default=default, metadata={"unit": unit, "lo": lo, "hi": hi,
                                            "lo_open": lo_open, "choices": choices, "doc": doc})


def _check_field(obj: Any, f: dataclasses.Field[Any]) -> None:
    """Type and range check of one field (metadata of :func:`_f`); numbers become floats."""
    check_field(obj, f, ControllerConfigError)


class _Validated:
    """Type and range checks of every field on construction."""

    def __post_init__(self) -> None:
        for f in dataclasses.fields(self):  # type: ignore[arg-type]
            _check_field(self, f)


@dataclass(frozen=True)
class PdConfig(_Validated):
    """PD pole placement and its filters."""

    gain: float = _f(1.5, "N·m per rad/s²", 0.0, lo_open=True,
                     doc="feedback gain on the wheel acceleration (paper: Gain)")
    zeta: float = _f(1.0, "-", 0.0, 10.0, lo_open=True, doc="target damping ratio")
    omega_rad_s: float = _f(0.0, "rad/s", 0.0, 1e4, doc="target natural frequency; 0: plant wn")
    derivative_on: str = _f("error", choices=("error", "feedback", "measurement"),
                            doc="what Kd differentiates: all of e (paper); e without the "
                                "feed-forward part of T_target; -Gain a_v only")
    accel_cutoff_hz: float = _f(100.0, "Hz", 0.0, lo_open=True,
                                doc="acceleration/jerk estimator (3rd-order Butterworth) cut-off")
    deriv_cutoff_hz: float = _f(60.0, "Hz", 0.0, lo_open=True,
                                doc="derivative filter on T_target (derivative_on: error)")
    variant: str = _f("paper", choices=PD_VARIANTS,
                      doc="paper: the paper's PD | order_notch: the measured speed through an "
                          "order-tracking notch at notch_order x the motor rotation")
    notch_order: float = _f(1.0, "-", 0.0, 100.0, lo_open=True,
                            doc="rotation order of the notch (variant order_notch)")
    notch_zeta: float = _f(0.3, "-", 0.0, 5.0, lo_open=True,
                           doc="damping of the notch poles (variant order_notch)")


@dataclass(frozen=True)
class HciConfig(_Validated):
    """Harmonic current injection."""

    mode: str = _f("suppress", choices=("suppress", "ripple"),
                   doc="references zero, or cancel the 6th-order torque ripple")
    bandwidth_hz: float = _f(5.0, "Hz", 0.0, 200.0, lo_open=True,
                             doc="design crossover of the frame current loops")
    decoupling: str = _f("exact", choices=("exact", "paper", "none"),
                         doc="cross-coupling model of the frames")
    coupling_input: str = _f("estimate", choices=("estimate", "measured"),
                             doc="apply the coupling to the regulator state or the measurement")
    inner_loop_resistance_ohm: float = _f(-1.0, "ohm", -1.0, 1e3,
                                          doc="inverter current loop seen as R; <0: from its "
                                              "bandwidth, 0: the loop does not see harmonics")
    lpf_hz: float = _f(0.0, "Hz", 0.0, 1e4, doc="extraction filter cut-off; 0: plant's value")
    lpf_order: float = _f(2.0, "-", 1.0, 2.0,
                          doc="extraction filter assumed: 1 or 2 cascaded first-order stages")
    voltage_limit_v: float = _f(0.0, "V", 0.0, 1e4,
                                doc="|u5|+|u7| limit; 0: headroom Vdc/sqrt(3) - |u_fund| from "
                                    "i_dq (without i_dq: (1 - voltage_margin) Vdc/sqrt(3))")
    emf_feedforward: bool = _f(False, doc="add the PM-harmonic EMF from the plant parameters")
    enable_rpm: float = _f(600.0, "rpm", 0.0, 1e5, doc="run above this motor speed")
    fade_s: float = _f(0.05, "s", 0.0, 10.0, lo_open=True, doc="output fade in/out time")
    ref_filter_hz: float = _f(5.0, "Hz", 0.0, 1e3, lo_open=True,
                              doc="low-pass of i_dq used for ripple references")


@dataclass(frozen=True)
class SpeedConfig(_Validated):
    """Driver / speed loop."""

    bandwidth_hz: float = _f(1.0, "Hz", 0.0, 20.0, lo_open=True, doc="speed-loop crossover")
    integral_ratio: float = _f(0.25, "-", 0.0, 2.0, lo_open=True, doc="PI zero / crossover")
    feedback: str = _f("rigid_body", choices=("rigid_body", "motor", "wheel"),
                       doc="speed fed back (rigid_body: the torsional mode is not seen)")
    load_feedforward: bool = _f(True, doc="feed the known load torque forward")
    inertia_feedforward: bool = _f(True, doc="feed J dw_ref/dt forward")
    ref_rate_filter_hz: float = _f(1.0, "Hz", 0.0, 1e3, lo_open=True,
                                   doc="filter of the reference rate (inertia feed-forward)")
    feedback_filter_hz: float = _f(20.0, "Hz", 0.0, 1e3,
                                   doc="2nd-order low-pass of the speed feedback; 0: none")


@dataclass(frozen=True)
class ControllerConfig(_Validated):
    """Everything :class:`ieds_controller.pdhci.PdHciController` needs besides the plant data."""

    mode: str = _f("pd-hci", choices=CONTROLLER_MODES, doc="which parts are active")
    loop_period_s: float = _f(1e-3, "s", 1e-5, 1.0, doc="controller period")
    plant_model: str = _f("kinematic", choices=PLANT_MODELS,
                          doc="2-DOF reduction for the synthesis: ratio from the base radii, "
                              "from the tooth counts, or the paper's Table 5")
    torque_limit_nm: float = _f(0.0, "N·m", 0.0, 1e5, doc="|T_ref| limit; 0: motor torque_max")
    pd: PdConfig = field(default_factory=PdConfig)
    hci: HciConfig = field(default_factory=HciConfig)
    speed: SpeedConfig = field(default_factory=SpeedConfig)

    def __post_init__(self) -> None:
        for f in dataclasses.fields(self):
            if f.name in _SECTION_NAMES:
                typ = {"pd": PdConfig, "hci": HciConfig, "speed": SpeedConfig}[f.name]
                if not isinstance(getattr(self, f.name), typ):
                    raise ControllerConfigError(
                        f"ControllerConfig.{f.name} must be a {typ.__name__}, "
                        f"got {getattr(self, f.name)!r}")
            else:
                _check_field(self, f)

    # -- conversions --
    def to_dict(self) -> dict[str, Any]:
        """Nested plain dict (the ``ros__parameters`` layout)."""
        return dataclasses.asdict(self)

    def to_flat(self) -> dict[str, Any]:
        """Flat ``{"pd.gain": ...}`` (ROS parameter names)."""
        out: dict[str, Any] = {}
        for k, v in self.to_dict().items():
            if isinstance(v, dict):
                for k2, v2 in v.items():
                    out[f"{k}.{k2}"] = v2
            else:
                out[k] = v
        return out

    def to_yaml(self) -> str:
        """The YAML file text (ROS parameter layout)."""
        return yaml.safe_dump({NODE_KEY: {"ros__parameters": self.to_dict()}}, sort_keys=False)

    def with_overrides(self, overrides: Mapping[str, Any], *, source: str = "overrides"
                       ) -> ControllerConfig:
        """Copy with ``{"section.field" or "field": value}`` applied and validated."""
        nested: dict[str, Any] = self.to_dict()
        for key, val in overrides.items():
            sec, dot, name = key.partition(".")
            if dot:
                if sec not in _SECTIONS or name not in _SECTIONS[sec]:
                    raise ControllerConfigError(f"{source}: unknown parameter {key!r}")
                nested[sec][name] = val
            else:
                if key not in _TOP or key in _SECTIONS:
                    raise ControllerConfigError(f"{source}: unknown parameter {key!r}")
                nested[key] = val
        return config_from_dict(nested, source=source)

    @classmethod
    def from_flat(cls, flat: Mapping[str, Any], *, source: str = "ROS parameters"
                  ) -> ControllerConfig:
        """Build from flat ROS parameter names (missing ones keep their defaults)."""
        return cls().with_overrides(flat, source=source)


_SECTIONS = {"pd": {f.name for f in dataclasses.fields(PdConfig)},
             "hci": {f.name for f in dataclasses.fields(HciConfig)},
             "speed": {f.name for f in dataclasses.fields(SpeedConfig)}}
_TOP = {f.name for f in dataclasses.fields(ControllerConfig)}
_SECTION_TYPES = {"pd": PdConfig, "hci": HciConfig, "speed": SpeedConfig}


def config_from_dict(data: Mapping[str, Any], *, source: str = "<dict>") -> ControllerConfig:
    """Validated config from the nested ``ros__parameters`` mapping; unknown keys are refused.

    Raises:
        ControllerConfigError: naming ``source``, the key and the value.
    """
    if not isinstance(data, Mapping):
        raise ControllerConfigError(f"{source}: parameters must be a mapping, got "
                                    f"{type(data).__name__}")
    kwargs: dict[str, Any] = {}
    for key, val in data.items():
        if key in _SECTION_TYPES:
            if val is None:
                continue
            if not isinstance(val, Mapping):
                raise ControllerConfigError(f"{source}: {key} must be a mapping, got {val!r}")
            unknown = set(val) - _SECTIONS[key]
            if unknown:
                raise ControllerConfigError(
                    f"{source}: unknown key {key}.{sorted(unknown)[0]} "
                    f"(known: {', '.join(sorted(_SECTIONS[key]))})")
            try:
                kwargs[key] = _SECTION_TYPES[key](**dict(val))
            except ControllerConfigError as exc:
                raise ControllerConfigError(f"{source}: {key}: {exc}") from None
        elif key in _TOP:
            kwargs[key] = val
        else:
            raise ControllerConfigError(
                f"{source}: unknown key {key!r} (known: {', '.join(sorted(_TOP))})")
    try:
        return ControllerConfig(**kwargs)
    except ControllerConfigError as exc:
        raise ControllerConfigError(f"{source}: {exc}") from None


def load_controller_config(path: str | Path | None = None, *,
                           overrides: Mapping[str, Any] | None = None) -> ControllerConfig:
    """Load ``controller.yaml`` (the packaged defaults when ``path`` is None).

    The file holds ``/controller_node: {ros__parameters: {...}}`` (ROS layout) or the
    ``ros__parameters`` mapping itself. Keys not given keep their defaults.

    Raises:
        ControllerConfigError: unreadable file, invalid YAML, unknown key or invalid value; the
            message names the file, the key and the value.
    """
    p = DEFAULT_CONFIG_PATH if path is None else Path(path)
    data = read_yaml_mapping(p, ControllerConfigError, "controller config",
                             unwrap=(NODE_KEY, "controller_node"), ros_parameters=True)
    cfg = config_from_dict(data, source=str(p))
    if overrides:
        cfg = cfg.with_overrides(overrides, source=f"{p} (overrides)")
    return cfg

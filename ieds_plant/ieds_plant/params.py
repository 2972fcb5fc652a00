"""Typed, validated plant parameters: the paper's Tables 1-3 plus what the paper leaves out.

One source of truth: frozen dataclasses whose fields carry their unit and valid range in
``metadata``. They load from YAML (``config/paper.yaml``, ``config/consistent.yaml`` or a user
file), flatten to ``section.field`` keys for ROS parameters, and refuse invalid values with a
message naming the field and the value.

Two shipped sets (docs/model.md):

* ``paper``: Table 3's base radii as printed (16.21, 49.88, 30.53, 93.78 mm). They disagree with
  the tooth counts (radius ratios 3.077 / 3.072 vs tooth ratios 3.0 / 2.833) but reproduce
  Table 4 and the paper's mean half-shaft torque (40 N·m x 9.45).
* ``consistent``: base radii computed from z, mn, beta and alpha_n.
"""
from __future__ import annotations

import dataclasses
import math
import warnings
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from ieds_common.paramfile import check_field, read_yaml_mapping
from ieds_plant.errors import ParameterError, ParameterWarning

CONFIG_DIR = Path(__file__).resolve().parent / "config"
BUILTIN_SETS = ("paper", "consistent")
#: A pair whose base-radius ratio and tooth ratio differ by more than this warns.
RATIO_MISMATCH_TOL = 5e-3
#: Transmission-error models of a gear stage (:mod:`ieds_plant.transmission_error`).
TE_MODELS = ("spectrum", "literal")


def _f(default: Any, unit: str, lo: float | None = None, hi: float | None = None,
       *, lo_open: bool = False, doc: str = "") -> Any:
    """A dataclass field with unit and range metadata."""
    return field(default=default,
                 metadata={"unit": unit, "lo": lo, "hi": hi, "lo_open": lo_open, "doc": doc})


class _Validated:
    """Mixin: range-check every numeric field on construction."""

    def __post_init__(self) -> None:
        for f in dataclasses.fields(self):  # type: ignore[arg-type]
            check_field(self, f, ParameterError)
        self._check()

    def _check(self) -> None:
        """Cross-field checks of a section (override)."""


@dataclass(frozen=True)
class MotorParams(_Validated):
    """IPMSM electrical data (Table 1) and motor-side mechanics. dq, amplitude-invariant."""

    ld_h: float = _f(0.9e-3, "H", 0.0, lo_open=True, doc="d-axis inductance Ld")
    lq_h: float = _f(1.8e-3, "H", 0.0, lo_open=True, doc="q-axis inductance Lq")
    psi_f_wb: float = _f(0.150, "Wb", 0.0, lo_open=True, doc="PM flux linkage psi_f")
    pole_pairs: int = _f(4, "-", 1, 64, doc="pole pairs Pn")
    rs_ohm: float = _f(0.035, "ohm", 0.0, lo_open=True, doc="stator resistance Rs")
    torque_max_nm: float = _f(180.0, "N·m", 0.0, lo_open=True,
                              doc="torque limit (Table 1 prints it as 'maximum motor power')")
    current_max_a: float = _f(400.0, "A", 0.0, lo_open=True, doc="phase current limit (peak)")
    viscous_b_nms: float = _f(0.0, "N·m·s/rad", 0.0,
                              doc="viscous friction B of the motor bearing (paper eq. 5)")


@dataclass(frozen=True)
class HarmonicSourceParams(_Validated):
    """Physical sources of the 5th/7th current harmonics and of torque ripple.

    The PM flux linkage of phase a is
    ``psi_f cos(th_e) + psi5 cos(5 th_e + phi5) + psi7 cos(7 th_e + phi7)``; the 5th is a
    negative-sequence and the 7th a positive-sequence set, both a 6th harmonic in dq.
    Cogging torque: ``T_cog sin(N_cog th_m + phi_cog)``. Dead time: see InverterParams.
    """

    psi5_wb: float = _f(0.0047, "Wb", 0.0, doc="5th harmonic PM flux amplitude")
    phi5_rad: float = _f(0.0, "rad", -2 * math.pi, 2 * math.pi, doc="5th harmonic phase")
    psi7_wb: float = _f(0.0006, "Wb", 0.0, doc="7th harmonic PM flux amplitude")
    phi7_rad: float = _f(0.0, "rad", -2 * math.pi, 2 * math.pi, doc="7th harmonic phase")
    cogging_nm: float = _f(0.3, "N·m", 0.0, doc="cogging torque amplitude")
    cogging_order: int = _f(48, "1/rev", 1, 1000,
                            doc="cogging periods per mechanical revolution (LCM(slots, poles))")
    phi_cog_rad: float = _f(0.0, "rad", -2 * math.pi, 2 * math.pi, doc="cogging phase")


@dataclass(frozen=True)
class InverterParams(_Validated):
    """The motor controller: dq PI current loop, voltage limit, dead time (part of the plant)."""

    v_dc_v: float = _f(350.0, "V", 0.0, lo_open=True, doc="DC bus voltage (Table 1 rated voltage)")
    voltage_margin: float = _f(0.75, "-", 0.1, 1.0,
                               doc="share of Vdc/sqrt(3) the fundamental may use (rest: headroom "
                                   "for harmonic injection); beyond it the reference weakens flux")
    f_sample_hz: float = _f(10_000.0, "Hz", 100.0, 1e6,
                            doc="current-loop sampling = PWM frequency (voltage held between)",
                            )
    bandwidth_hz: float = _f(400.0, "Hz", 1.0, 5000.0,
                             doc="current-loop bandwidth; internal-model PI Kp=a L, Ki=a R")
    dead_time_s: float = _f(1.0e-6, "s", 0.0, 20e-6, doc="dead time per switching event")
    dead_time_i_band_a: float = _f(5.0, "A", 0.0, lo_open=True,
                                   doc="current width of the smoothed sign() in the dead-time "
                                       "model (zero-crossing clamp region)")
    harmonic_lpf_hz: float = _f(50.0, "Hz", 0.1, 1000.0,
                                doc="corner of the two cascaded first-order low-pass stages of "
                                    "the harmonic-frame current extraction")


@dataclass(frozen=True)
class DrivetrainParams(_Validated):
    """Table 2: inertias [kg·m²], shaft/tyre stiffness [N·m/rad] and damping [N·m·s/rad].

    ka, ca, kw, cw, Iw are per half shaft / per wheel (two of each).
    """

    i_m: float = _f(0.025, "kg·m²", 0.0, lo_open=True, doc="motor rotor Im")
    i_1: float = _f(6.5e-4, "kg·m²", 0.0, lo_open=True, doc="stage-1 pinion I1")
    i_2: float = _f(2.5e-2, "kg·m²", 0.0, lo_open=True, doc="stage-1 gear I2")
    i_3: float = _f(6.0e-3, "kg·m²", 0.0, lo_open=True, doc="stage-2 pinion I3")
    i_4: float = _f(1.4e-1, "kg·m²", 0.0, lo_open=True, doc="stage-2 gear I4 (with differential)")
    i_w: float = _f(0.9, "kg·m²", 0.0, lo_open=True, doc="wheel Iw (each)")
    i_v: float = _f(160.0, "kg·m²", 0.0, lo_open=True, doc="vehicle Iv (~ m r², at the wheels)")
    k_mot: float = _f(1.2e5, "N·m/rad", 0.0, lo_open=True, doc="motor shaft kmot (= ks1)")
    k_mid: float = _f(2.5e5, "N·m/rad", 0.0, lo_open=True, doc="intermediate shaft kmid (= ks2)")
    k_a: float = _f(8.5e3, "N·m/rad", 0.0, lo_open=True, doc="half shaft ka (each)")
    k_w: float = _f(4.8e4, "N·m/rad", 0.0, lo_open=True, doc="tyre kw (each)")
    c_mot: float = _f(2.5, "N·m·s/rad", 0.0, doc="motor shaft damping")
    c_mid: float = _f(5.0, "N·m·s/rad", 0.0, doc="intermediate shaft damping")
    c_a: float = _f(12.0, "N·m·s/rad", 0.0, doc="half shaft damping (each)")
    c_w: float = _f(25.0, "N·m·s/rad", 0.0, doc="tyre damping (each)")


@dataclass(frozen=True)
class VehicleParams(_Validated):
    """Table 2 vehicle data and the road-load model (docs/model.md)."""

    mass_kg: float = _f(1565.0, "kg", 0.0, lo_open=True, doc="vehicle mass m")
    rolling_f: float = _f(0.013, "-", 0.0, 1.0, doc="rolling resistance coefficient f")
    frontal_area_m2: float = _f(2.25, "m²", 0.0, doc="frontal area A")
    drag_cd: float = _f(0.237, "-", 0.0, 2.0, doc="drag coefficient Cd")
    tyre_radius_m: float = _f(0.315, "m", 0.0, lo_open=True, doc="rolling radius r")
    grade_rad: float = _f(0.0, "rad", -0.5, 0.5, doc="road grade alpha")
    wind_kmh: float = _f(0.0, "km/h", -200.0, 200.0, doc="head wind vw")
    g_m_s2: float = _f(9.81, "m/s²", 0.0, lo_open=True, doc="gravity")
    rolling_v_eps_m_s: float = _f(0.05, "m/s", 0.0, lo_open=True,
                                  doc="speed below which rolling resistance fades in (tanh), so "
                                      "the load is smooth through standstill")


@dataclass(frozen=True)
class GearStageParams(_Validated):
    """One helical gear pair (Table 3) plus the mesh data the paper leaves out.

    Base radii: ``rb_p_mm``/``rb_g_mm`` as given, or ``None`` to compute them from the geometry
    (rb = z mn / (2 cos beta) cos alpha_t, tan alpha_t = tan alpha_n / cos beta).
    Mesh stiffness: ISO 6336-1 method B single-tooth stiffness c' and mesh stiffness
    c_gamma = c' (0.75 eps_alpha + 0.25) per unit face width, times face width for the mean;
    the variation over a mesh period follows the total length of the contact lines in the
    plane of action (see :mod:`ieds_plant.gears`). ``stiffness_scale`` (default 1) is an
    explicit calibration knob, never applied silently.
    """

    z_p: int = _f(23, "-", 5, 500, doc="pinion teeth")
    z_g: int = _f(69, "-", 5, 1000, doc="gear teeth")
    module_mm: float = _f(1.41, "mm", 0.0, lo_open=True, doc="normal module mn")
    helix_deg: float = _f(20.0, "deg", 0.0, 45.0, doc="helix angle at the pitch circle")
    pressure_deg: float = _f(18.0, "deg", 10.0, 35.0, doc="normal pressure angle")
    face_width_mm: float = _f(45.0, "mm", 0.0, lo_open=True, doc="face width b")
    rb_p_mm: float | None = _f(None, "mm", 0.0, lo_open=True, doc="pinion base radius")
    rb_g_mm: float | None = _f(None, "mm", 0.0, lo_open=True, doc="gear base radius")
    e0_um: float = _f(6.0, "µm", 0.0, 1000.0,
                      doc="TE amplitude e0: F'i budget (spectrum) or eq. 10 sine (literal)")
    em_um: float = _f(0.0, "µm", -1000.0, 1000.0, doc="mean mesh error em")
    error_phase_rad: float = _f(0.0, "rad", -2 * math.pi, 2 * math.pi,
                                doc="phase of the mesh-order error (1st mesh harmonic)")
    te_model: str = _f("spectrum", "-", doc="transmission-error model: spectrum | literal "
                       "(eq. 10 as printed); see ieds_plant.transmission_error")
    te_long_wave_share: float | None = _f(None, "-", 0.0, 1.0,
                                          doc="share of e0 in the once-per-revolution "
                                              "components (None: ISO 1328-1 ratio)")
    te_pinion_share: float | None = _f(None, "-", 0.0, 1.0,
                                       doc="pinion's share of the long wave (None: ISO F_p "
                                           "ratio of pinion and gear)")
    te_runout_phase_p_rad: float = _f(0.0, "rad", -2 * math.pi, 2 * math.pi,
                                      doc="phase of the pinion's once-per-revolution TE")
    te_runout_phase_g_rad: float = _f(0.0, "rad", -2 * math.pi, 2 * math.pi,
                                      doc="phase of the gear's once-per-revolution TE")
    te_mesh_h2_ratio: float = _f(0.0, "-", 0.0, 10.0,
                                 doc="2nd mesh harmonic, relative to the 1st (unloaded)")
    te_mesh_h2_phase_rad: float = _f(0.0, "rad", -2 * math.pi, 2 * math.pi,
                                     doc="2nd mesh harmonic phase")
    te_mesh_h3_ratio: float = _f(0.0, "-", 0.0, 10.0,
                                 doc="3rd mesh harmonic, relative to the 1st (unloaded)")
    te_mesh_h3_phase_rad: float = _f(0.0, "rad", -2 * math.pi, 2 * math.pi,
                                     doc="3rd mesh harmonic phase")
    te_am_index: float = _f(0.0, "-", 0.0, 1.0,
                            doc="amplitude modulation of the mesh-order TE by each runout")
    loaded_te_factor: float | None = _f(None, "-", 0.0, 1.0,
                                        doc="loaded-TE factor on the mesh harmonics (None: "
                                            "helical |sinc(h eps_beta)|)")
    backlash_um: float = _f(25.0, "µm", 0.0, 1000.0, doc="half backlash b (line of action)")
    mesh_damping_ratio: float = _f(0.1, "-", 0.0, 1.0,
                                   doc="mesh damping ratio zeta: cg = 2 zeta sqrt(km me)")
    cm_correction: float = _f(0.8, "-", 0.1, 1.5, doc="ISO 6336 theoretical correction CM")
    cr_blank: float = _f(1.0, "-", 0.1, 1.5, doc="ISO 6336 gear blank factor CR (solid)")
    cb_rack: float = _f(1.0, "-", 0.1, 1.5, doc="ISO 6336 basic rack factor CB")
    addendum_coef: float = _f(1.0, "-", 0.5, 1.5, doc="addendum coefficient ha*")
    stiffness_scale: float = _f(1.0, "-", 0.01, 100.0,
                                doc="explicit calibration factor on the ISO mean stiffness")
    time_varying: bool = _f(True, "-", doc="time-varying mesh stiffness on/off")

    def _check(self) -> None:
        if self.te_model not in TE_MODELS:
            raise ParameterError(f"GearStageParams.te_model = {self.te_model!r} is not a "
                                 f"transmission-error model (one of: {', '.join(TE_MODELS)})")
        if (self.rb_p_mm is None) != (self.rb_g_mm is None):
            raise ParameterError(
                "GearStageParams: give both rb_p_mm and rb_g_mm or neither "
                f"(got rb_p_mm={self.rb_p_mm!r}, rb_g_mm={self.rb_g_mm!r})")

    @property
    def tooth_ratio(self) -> float:
        """z_g / z_p."""
        return self.z_g / self.z_p

    @property
    def alpha_t_rad(self) -> float:
        """Transverse pressure angle from tan(alpha_t) = tan(alpha_n)/cos(beta)."""
        return math.atan(math.tan(math.radians(self.pressure_deg))
                         / math.cos(math.radians(self.helix_deg)))

    def pitch_radius_mm(self, z: int) -> float:
        """Pitch radius z mn / (2 cos beta) [mm]."""
        return z * self.module_mm / (2.0 * math.cos(math.radians(self.helix_deg)))

    def geometric_base_radius_mm(self, z: int) -> float:
        """Base radius from the gear geometry [mm]."""
        return self.pitch_radius_mm(z) * math.cos(self.alpha_t_rad)

    @property
    def base_radii_m(self) -> tuple[float, float]:
        """(rb_p, rb_g) used by the dynamics [m]: as given, or from the geometry."""
        if self.rb_p_mm is not None and self.rb_g_mm is not None:
            return self.rb_p_mm * 1e-3, self.rb_g_mm * 1e-3
        return (self.geometric_base_radius_mm(self.z_p) * 1e-3,
                self.geometric_base_radius_mm(self.z_g) * 1e-3)

    @property
    def radius_ratio(self) -> float:
        """rb_g / rb_p of the radii the dynamics use."""
        rp, rg = self.base_radii_m
        return rg / rp


@dataclass(frozen=True)
class SolverParams(_Validated):
    """Fixed-step integration: RK4 sub-steps inside one loop period."""

    dt_s: float = _f(25e-6, "s", 1e-7, 1e-3,
                     doc="RK4 sub-step; 25 µs puts omega dt = 0.68 on the 4.3 kHz mode")
    loop_period_s: float = _f(1e-3, "s", 1e-5, 1.0, doc="loop period (one plant chunk)")

    def _check(self) -> None:
        n = self.loop_period_s / self.dt_s
        if abs(n - round(n)) > 1e-6 * n:
            raise ParameterError(
                f"SolverParams: loop_period_s = {self.loop_period_s!r} s must be a whole number "
                f"of sub-steps dt_s = {self.dt_s!r} s (ratio {n:.6g})")

    @property
    def substeps(self) -> int:
        """Sub-steps per loop period."""
        return int(round(self.loop_period_s / self.dt_s))


@dataclass(frozen=True)
class PlantParams:
    """The whole plant: every section, validated together."""

    motor: MotorParams = field(default_factory=MotorParams)
    harmonics: HarmonicSourceParams = field(default_factory=HarmonicSourceParams)
    inverter: InverterParams = field(default_factory=InverterParams)
    drivetrain: DrivetrainParams = field(default_factory=DrivetrainParams)
    vehicle: VehicleParams = field(default_factory=VehicleParams)
    stage1: GearStageParams = field(default_factory=GearStageParams)
    stage2: GearStageParams = field(default_factory=lambda: GearStageParams(
        z_p=30, z_g=85, module_mm=2.16, helix_deg=20.4, pressure_deg=20.0, face_width_mm=48.0,
        e0_um=8.0, backlash_um=35.0))
    solver: SolverParams = field(default_factory=SolverParams)
    name: str = "custom"

    def __post_init__(self) -> None:
        per_sample = 1.0 / (self.inverter.f_sample_hz * self.solver.dt_s)
        if abs(per_sample - round(per_sample)) > 1e-6 * per_sample or round(per_sample) < 1:
            raise ParameterError(
                f"inverter.f_sample_hz = {self.inverter.f_sample_hz!r} Hz: its period must be a "
                f"whole number of solver.dt_s = {self.solver.dt_s!r} s (ratio {per_sample:.6g})")

    # ---- derived quantities -------------------------------------------------------------
    @property
    def i1(self) -> float:
        """Stage-1 tooth ratio z2/z1."""
        return self.stage1.tooth_ratio

    @property
    def i2(self) -> float:
        """Stage-2 tooth ratio z4/z3."""
        return self.stage2.tooth_ratio

    @property
    def ig(self) -> float:
        """Overall tooth ratio i1 i2."""
        return self.i1 * self.i2

    @property
    def kinematic_ratio(self) -> float:
        """Overall ratio of the base radii the dynamics use (rb2/rb1)(rb4/rb3)."""
        return self.stage1.radius_ratio * self.stage2.radius_ratio

    def ratio_mismatches(self) -> list[str]:
        """Human-readable warnings for each pair whose radius ratio and tooth ratio differ."""
        out = []
        for name, st in (("stage1", self.stage1), ("stage2", self.stage2)):
            rr, tr = st.radius_ratio, st.tooth_ratio
            if abs(rr / tr - 1.0) > RATIO_MISMATCH_TOL:
                out.append(
                    f"{name}: base-radius ratio {rr:.4f} disagrees with tooth ratio "
                    f"{st.z_g}/{st.z_p} = {tr:.4f} ({100 * (rr / tr - 1):+.2f} %); the dynamics "
                    f"use the radii")
        return out

    def to_flat(self) -> dict[str, Any]:
        """Flatten to ``{"section.field": value}`` (ROS parameter names)."""
        flat: dict[str, Any] = {"name": self.name}
        for sec in SECTIONS:
            obj = getattr(self, sec)
            for f in dataclasses.fields(obj):
                flat[f"{sec}.{f.name}"] = getattr(obj, f.name)
        return flat

    def to_dict(self) -> dict[str, Any]:
        """Nested plain dict (the YAML layout)."""
        d: dict[str, Any] = {"name": self.name}
        for sec in SECTIONS:
            d[sec] = dataclasses.asdict(getattr(self, sec))
        return d

    def with_overrides(self, overrides: Mapping[str, Any]) -> PlantParams:
        """Return a copy with ``{"section.field": value}`` overrides applied and re-validated."""
        nested: dict[str, dict[str, Any]] = {}
        for key, val in overrides.items():
            sec, _, fname = key.partition(".")
            if sec not in SECTIONS or not fname:
                raise ParameterError(
                    f"unknown parameter {key!r} (sections: {', '.join(SECTIONS)})")
            names = {f.name for f in dataclasses.fields(getattr(self, sec))}
            if fname not in names:
                raise ParameterError(
                    f"unknown parameter {key!r}; {sec} has: {', '.join(sorted(names))}")
            nested.setdefault(sec, {})[fname] = val
        kwargs = {sec: dataclasses.replace(getattr(self, sec), **vals)
                  for sec, vals in nested.items()}
        return dataclasses.replace(self, **kwargs)


SECTIONS = ("motor", "harmonics", "inverter", "drivetrain", "vehicle", "stage1", "stage2",
            "solver")
_SECTION_TYPES = {"motor": MotorParams, "harmonics": HarmonicSourceParams,
                  "inverter": InverterParams, "drivetrain": DrivetrainParams,
                  "vehicle": VehicleParams, "stage1": GearStageParams, "stage2": GearStageParams,
                  "solver": SolverParams}


def params_from_dict(data: Mapping[str, Any], *, source: str = "<dict>",
                     base: PlantParams | None = None, warn: bool = True) -> PlantParams:
    """Build validated parameters from a nested mapping (the YAML layout).

    Sections and fields not given keep the values of ``base`` (default: the built-in defaults).

    Raises:
        ParameterError: unknown section/field, wrong type or out-of-range value; the message
            names the source, the key and the value.
    """
    if not isinstance(data, Mapping):
        raise ParameterError(f"{source}: top level must be a mapping of sections, got "
                             f"{type(data).__name__}")
    base = base or PlantParams()
    kwargs: dict[str, Any] = {}
    for sec, vals in data.items():
        if sec == "name":
            kwargs["name"] = str(vals)
            continue
        if sec not in _SECTION_TYPES:
            raise ParameterError(f"{source}: unknown section {sec!r} "
                                 f"(expected one of: {', '.join(SECTIONS)})")
        if vals is None:
            continue
        if not isinstance(vals, Mapping):
            raise ParameterError(f"{source}: section {sec!r} must be a mapping, got {vals!r}")
        cur = getattr(base, sec)
        names = {f.name for f in dataclasses.fields(cur)}
        for k in vals:
            if k not in names:
                raise ParameterError(f"{source}: unknown field {sec}.{k} "
                                     f"(known: {', '.join(sorted(names))})")
        try:
            kwargs[sec] = dataclasses.replace(cur, **dict(vals))
        except ParameterError as exc:
            raise ParameterError(f"{source}: {exc}") from None
    try:
        params = dataclasses.replace(base, **kwargs)
    except ParameterError as exc:
        raise ParameterError(f"{source}: {exc}") from None
    if warn:
        for msg in params.ratio_mismatches():
            warnings.warn(f"{source}: {msg}", ParameterWarning, stacklevel=2)
    return params


def load_params(spec: str | Path = "paper", *, warn: bool = True) -> PlantParams:
    """Load a parameter set: ``"paper"``, ``"consistent"`` or a YAML file path.

    A user file may hold only the fields it changes; the rest come from ``paper`` unless the
    file says ``base: consistent``.
    """
    spec_s = str(spec)
    if spec_s in BUILTIN_SETS:
        path = CONFIG_DIR / f"{spec_s}.yaml"
    else:
        path = Path(spec_s)
        if not path.is_file():
            raise ParameterError(f"parameter set {spec_s!r} is neither a built-in set "
                                 f"({', '.join(BUILTIN_SETS)}) nor a readable file")
    data = read_yaml_mapping(path, ParameterError, "parameter set")
    base_name = data.pop("base", None)
    base = None
    if base_name is not None:
        if base_name not in BUILTIN_SETS or base_name == spec_s:
            raise ParameterError(f"{path}: base must be one of {BUILTIN_SETS}, got {base_name!r}")
        base = load_params(base_name, warn=False)
    data.setdefault("name", spec_s if spec_s in BUILTIN_SETS else path.stem)
    return params_from_dict(data, source=str(path), base=base, warn=warn)

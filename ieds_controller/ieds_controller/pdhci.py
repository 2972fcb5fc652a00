"""The PD-HCI supervisory controller: speed loop -> PD pole placement -> T_ref, plus HCI voltages.

One :meth:`PdHciController.step` per loop period (1 kHz default), ROS-free: the rclpy node and
the offline runner both wrap it. Data flow::

    speed_ref, w_m, w_wheel, load --> SpeedLoop --> T_target --> PdController --> T_ref
    harmonic_current, w_e, i_dq  --> HarmonicCurrentController --> harmonic_v (d5, q5, d7, q7)

Modes: ``none`` (T_ref = T_target, zero harmonic voltage), ``pd``, ``hci``, ``pd-hci``. The speed
loop runs in every mode (it is the "driver"); its gains are designed for the torque path of the
mode (with or without PD), so the mean speed response is alike in all four.

Gains are synthesised in the constructor from the plant parameters and the configuration
(:mod:`ieds_controller.synthesis`); build a new controller when the parameters change. The 2-DOF
model for the synthesis is chosen by ``config.plant_model`` (default ``kinematic``: the ratio of
the base radii, which is what the plant's dynamics use). Speeds are converted between wheel and
motor with the plant's kinematic ratio whatever the synthesis model.

Frame convention of the harmonic quantities: :mod:`ieds_plant.frames` (dq5 turned by
-6 theta_e, dq7 by +6 theta_e from dq; ``x_h = R(-phi_h) x_dq``).
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from typing import NamedTuple

import numpy as np

from ieds_controller.controller_config import CONTROLLER_MODES, ControllerConfig
from ieds_controller.errors import ControllerConfigError
from ieds_controller.hci import HarmonicCurrentController
from ieds_controller.pd import PdController
from ieds_controller.speed_loop import SpeedLoop
from ieds_controller.synthesis import (
    HciGains,
    PdGains,
    SpeedPiGains,
    rigid_body_weights,
    synthesize_hci,
    synthesize_pd,
    synthesize_speed_pi,
)
from ieds_plant.params import PlantParams
from ieds_plant.reduction import Reduction2Dof, reduce_2dof

__all__ = ["Command", "Measurement", "PdHciController", "Saturation"]

_ZERO4 = (0.0, 0.0, 0.0, 0.0)


def _vec4(name: str, value) -> np.ndarray:
    arr = np.array(value, dtype=float)
    if arr.shape != (4,):
        raise ControllerConfigError(f"{name} must be 4 numbers (d5, q5, d7, q7), got {value!r}")
    for x in arr.tolist():
        if not math.isfinite(x):
            raise ControllerConfigError(f"{name} must be finite, got {value!r}")
    arr.flags.writeable = False
    return arr


@dataclass(frozen=True)
class Measurement:
    """What the controller reads every loop period.

    Attributes:
        t_s: time stamp [s].
        omega_m_rad_s: motor speed [rad/s].
        omega_wheel_rad_s: wheel speed [rad/s].
        harmonic_current: ``(d5, q5, d7, q7)`` low-pass-filtered frame currents [A], shape (4,).
        omega_e_rad_s: electrical speed [rad/s].
        speed_ref_rad_s: motor-speed reference [rad/s].
        load_torque_nm: known (commanded) load torque, motor side [N·m] (feed-forward).
        i_dq_a: fundamental ``(i_d, i_q)`` [A] or ``None`` (needed by HCI ``ripple`` mode).
        omega_vehicle_rad_s: vehicle (dynamometer) speed at the wheels [rad/s] or ``None``.
            When given, the controller uses the vehicle-side speed of the 2-DOF model,
            ``(2 Iw w_wheel + Iv w_vehicle)/(2 Iw + Iv)``, in which the wheel-against-vehicle
            mode (~40 Hz, tyres) cancels; without it the wheel speed (that mode included).
    """

    t_s: float
    omega_m_rad_s: float
    omega_wheel_rad_s: float
    harmonic_current: np.ndarray
    omega_e_rad_s: float
    speed_ref_rad_s: float
    load_torque_nm: float = 0.0
    i_dq_a: tuple[float, float] | None = None
    omega_vehicle_rad_s: float | None = None

    def __post_init__(self) -> None:
        wv = self.omega_vehicle_rad_s
        if wv is not None and not math.isfinite(wv):
            raise ControllerConfigError(
                f"Measurement.omega_vehicle_rad_s must be finite, got {wv!r}")
        for name in ("t_s", "omega_m_rad_s", "omega_wheel_rad_s", "omega_e_rad_s",
                     "speed_ref_rad_s", "load_torque_nm"):
            v = getattr(self, name)
            if not math.isfinite(v):
                raise ControllerConfigError(f"Measurement.{name} must be finite, got {v!r}")
        object.__setattr__(self, "harmonic_current",
                           _vec4("Measurement.harmonic_current", self.harmonic_current))
        if self.i_dq_a is not None:
            idq = (float(self.i_dq_a[0]), float(self.i_dq_a[1]))
            if len(self.i_dq_a) != 2 or not all(map(math.isfinite, idq)):
                raise ControllerConfigError(
                    f"Measurement.i_dq_a must be two finite currents, got {self.i_dq_a!r}")
            object.__setattr__(self, "i_dq_a", idq)


@dataclass(frozen=True)
class Saturation:
    """Which limits were active in a step.

    Attributes:
        torque: -1 / 0 / +1: T_ref at -T_max / inside / +T_max.
        speed_loop: T_target at the speed loop's limit.
        harmonic_voltage: the HCI voltage limit was active.
    """

    torque: int = 0
    speed_loop: bool = False
    harmonic_voltage: bool = False

    @property
    def any(self) -> bool:
        """Any limit active."""
        return bool(self.torque) or self.speed_loop or self.harmonic_voltage


@dataclass(frozen=True)
class Command:
    """What the controller sends every loop period.

    Attributes:
        t_s: time stamp of the measurement it answers [s].
        torque_ref_nm: T_ref to the motor controller [N·m].
        torque_target_nm: T_target from the speed loop (diagnostic) [N·m].
        pd_correction_nm: T_ref - T_target (diagnostic) [N·m].
        harmonic_v: ``(d5, q5, d7, q7)`` frame voltages [V], shape (4,).
        saturated: active limits.
        wheel_accel_rad_s2: the PD's wheel-acceleration estimate [rad/s²].
        speed_feedback_rad_s: the speed the speed loop regulated [rad/s].
        hci_active: the harmonic regulator is running.
    """

    t_s: float
    torque_ref_nm: float
    torque_target_nm: float
    pd_correction_nm: float
    harmonic_v: np.ndarray
    saturated: Saturation
    wheel_accel_rad_s2: float = 0.0
    speed_feedback_rad_s: float = 0.0
    hci_active: bool = False

    def __post_init__(self) -> None:
        object.__setattr__(self, "harmonic_v", _vec4("Command.harmonic_v", self.harmonic_v))


def reduction_for(params: PlantParams, plant_model: str) -> Reduction2Dof:
    """The 2-DOF reduction a ``plant_model`` name selects (kinematic / tooth / table5)."""
    if plant_model == "kinematic":
        return reduce_2dof(params, use_tooth_ratio=False)
    if plant_model == "tooth":
        return reduce_2dof(params, use_tooth_ratio=True)
    if plant_model == "table5":
        return Reduction2Dof.table5()
    raise ControllerConfigError(f"plant_model must be kinematic, tooth or table5, "
                                f"got {plant_model!r}")


class StepValues(NamedTuple):
    """What :meth:`PdHciController.step_values` returns, one period's command in plain numbers."""

    torque_ref_nm: float
    torque_target_nm: float
    pd_correction_nm: float
    harmonic_v: tuple[float, float, float, float]
    torque_saturation: int          # -1 / 0 / +1
    speed_loop_saturated: bool
    harmonic_saturated: bool
    wheel_accel_rad_s2: float
    speed_feedback_rad_s: float
    hci_active: bool


class PdHciController:
    """Speed loop + PD pole placement + harmonic current injection (module docstring).

    Args:
        params: plant parameters (motor, inverter, drivetrain, ratios).
        mode: ``none | pd | hci | pd-hci``; ``None``: ``config.mode``.
        loop_period_s: loop period [s]; ``None``: ``config.loop_period_s``.
        config: controller configuration (default: the packaged ``controller.yaml``).
    """

    def __init__(self, params: PlantParams, mode: str | None = None,
                 loop_period_s: float | None = None, *,
                 config: ControllerConfig | None = None) -> None:
        if config is None:
            from ieds_controller.controller_config import load_controller_config

            config = load_controller_config()
        over = {}
        if mode is not None:
            over["mode"] = mode
        if loop_period_s is not None:
            over["loop_period_s"] = loop_period_s
        if over:
            config = config.with_overrides(over, source="PdHciController arguments")
        if config.mode not in CONTROLLER_MODES:
            raise ControllerConfigError(f"mode must be one of {CONTROLLER_MODES}, "
                                        f"got {config.mode!r}")
        self.params, self.config = params, config
        self.mode = config.mode
        self.dt = config.loop_period_s
        self.pd_active = self.mode in ("pd", "pd-hci")
        self.hci_active = self.mode in ("hci", "pd-hci")
        self.reduction = reduction_for(params, config.plant_model)
        red = self.reduction
        pdc, hc, sc = config.pd, config.hci, config.speed
        self.torque_limit_nm = config.torque_limit_nm or params.motor.torque_max_nm
        self.pd_gains: PdGains = synthesize_pd(
            red, gain=pdc.gain, zeta=pdc.zeta, omega_rad_s=pdc.omega_rad_s or None)
        pd_for_speed = self.pd_gains if self.pd_active else None
        self.speed_gains: SpeedPiGains = synthesize_speed_pi(
            red, pd_for_speed, bandwidth_hz=sc.bandwidth_hz, integral_ratio=sc.integral_ratio,
            loop_period_s=self.dt, derivative_on=pdc.derivative_on,
            deriv_cutoff_hz=pdc.deriv_cutoff_hz, feedback=sc.feedback,
            feedback_filter_hz=sc.feedback_filter_hz)
        self.hci_gains: HciGains = synthesize_hci(
            params, bandwidth_hz=hc.bandwidth_hz, loop_period_s=self.dt,
            inner_loop_resistance_ohm=(None if hc.inner_loop_resistance_ohm < 0
                                       else hc.inner_loop_resistance_ohm),
            lpf_hz=hc.lpf_hz or None, lpf_order=int(hc.lpf_order),
            voltage_limit_v=hc.voltage_limit_v or None)
        self.pd = PdController(self.pd_gains, self.torque_limit_nm, self.dt,
                               accel_cutoff_hz=pdc.accel_cutoff_hz,
                               deriv_cutoff_hz=pdc.deriv_cutoff_hz,
                               derivative_on=pdc.derivative_on, enabled=self.pd_active,
                               notch_order=(pdc.notch_order if pdc.variant == "order_notch"
                                            else 0.0), notch_zeta=pdc.notch_zeta)
        d = params.drivetrain
        self._vw = 2.0 * d.i_w / (2.0 * d.i_w + d.i_v)      # wheel share of the vehicle side
        self.ratio = params.kinematic_ratio
        dc = 1.0 + self.pd_gains.kp if self.pd_active else 1.0
        self.speed = SpeedLoop(self.speed_gains, self.torque_limit_nm / dc, self.dt,
                               pd=pd_for_speed, ratio=self.ratio,
                               load_feedforward=sc.load_feedforward,
                               inertia_feedforward=sc.inertia_feedforward,
                               ref_rate_filter_hz=sc.ref_rate_filter_hz,
                               feedback_filter_hz=sc.feedback_filter_hz)
        self.hci = HarmonicCurrentController(
            params.motor, params.harmonics, self.hci_gains, loop_period_s=self.dt, mode=hc.mode,
            decoupling=hc.decoupling, coupling_input=hc.coupling_input,
            emf_feedforward=hc.emf_feedforward, enable_rpm=hc.enable_rpm, fade_s=hc.fade_s,
            ref_filter_hz=hc.ref_filter_hz,
            bus_limit_v=(params.inverter.v_dc_v / math.sqrt(3.0) if hc.voltage_limit_v == 0
                         else None))
        # speed feedback weights (motor units), with the plant's kinematic ratio
        if sc.feedback == "rigid_body":
            wm, _ = rigid_body_weights(red)
            self._w_m, self._w_w = wm, (1.0 - wm) * self.ratio
        elif sc.feedback == "motor":
            self._w_m, self._w_w = 1.0, 0.0
        else:
            self._w_m, self._w_w = 0.0, self.ratio
        self._pd_dc = dc
        self._last_sat = 0
        self._started = False

    # -- helpers --
    def vehicle_side_speed(self, omega_wheel_rad_s: float,
                           omega_vehicle_rad_s: float | None = None) -> float:
        """Speed of the 2-DOF model's vehicle-side inertia [rad/s] (see :class:`Measurement`)."""
        if omega_vehicle_rad_s is None:
            return omega_wheel_rad_s
        return self._vw * omega_wheel_rad_s + (1.0 - self._vw) * omega_vehicle_rad_s

    def speed_feedback(self, omega_m_rad_s: float, omega_wheel_rad_s: float,
                       omega_vehicle_rad_s: float | None = None) -> float:
        """The speed the speed loop regulates, in motor units [rad/s]."""
        wv = self.vehicle_side_speed(omega_wheel_rad_s, omega_vehicle_rad_s)
        return self._w_m * omega_m_rad_s + self._w_w * wv

    def summary(self) -> dict:
        """Gains and settings as a JSON-ready dict."""
        pg, sg, hg = self.pd_gains, self.speed_gains, self.hci_gains
        red = self.reduction
        return {
            "mode": self.mode, "loop_period_s": self.dt,
            "plant_model": self.config.plant_model,
            "reduction": {"Ime": red.Ime, "Ive": red.Ive, "ke": red.ke, "ce": red.ce,
                          "ig": red.ig, "wn_rad_s": red.wn, "xi": red.xi},
            "pd": {"Kp": pg.kp, "Kd": pg.kd, "Gain": pg.gain, "zeta": pg.zeta,
                   "omega_rad_s": pg.omega, "active": self.pd_active},
            "speed": {"Kp_nms_per_rad": sg.kp_nms_per_rad, "Ki_nm_per_rad": sg.ki_nm_per_rad,
                      "bandwidth_hz": sg.bandwidth_hz, "phase_margin_deg": sg.phase_margin_deg,
                      "gain_margin_db": sg.gain_margin_db,
                      "feedback": self.config.speed.feedback},
            "hci": {"integral_rate_rad_s": hg.integral_rate_rad_s, "prop_ratio": hg.prop_ratio,
                    "kp_l_v_per_a": hg.kp_l_v_per_a, "r_model_ohm": hg.r_model_ohm,
                    "l_model_h": hg.l_model_h, "kp_v_per_a": hg.kp_v_per_a,
                    "ki_v_per_as": hg.ki_v_per_as, "crossover_hz": hg.crossover_hz,
                    "phase_margin_deg": hg.phase_margin_deg,
                    "voltage_limit_v": hg.voltage_limit_v, "mode": self.config.hci.mode,
                    "active": self.hci_active},
            "torque_limit_nm": self.torque_limit_nm,
        }

    # -- state --
    def reset(self, meas: Measurement | None = None, *, torque_nm: float = 0.0,
              harmonic_v=None) -> None:
        """Restart cleanly. With a measurement the restart is bumpless.

        Args:
            meas: the current measurement: filters start at its speeds (estimated acceleration
                0), the speed integrator is set so the first T_ref equals ``torque_nm``.
            torque_nm: torque being applied now [N·m].
            harmonic_v: harmonic voltages being applied now [V] (default zero).
        """
        self._last_sat = 0
        if meas is None:
            self.pd.reset(0.0, 0.0)
            self.speed.reset(0.0, 0.0, 0.0, 0.0)
            self.hci.reset(None)
            self._started = False
            return
        t_target = torque_nm / self._pd_dc
        fb = self.speed_feedback(meas.omega_m_rad_s, meas.omega_wheel_rad_s)
        self.speed.reset(meas.speed_ref_rad_s, fb, t_target, meas.load_torque_nm)
        self.pd.reset(meas.omega_wheel_rad_s, t_target)
        self.hci.reset(harmonic_v if self.hci_active else None,
                       omega_e_rad_s=meas.omega_e_rad_s)
        self._started = True

    def step(self, meas: Measurement) -> Command:
        """One loop period: the command answering ``meas``."""
        (t_ref, t_tgt, corr, hv, sat_t, sat_s, sat_h, acc, fb,
         hon) = self.step_values(meas.t_s, meas.omega_m_rad_s, meas.omega_wheel_rad_s,
                                 meas.harmonic_current, meas.omega_e_rad_s,
                                 meas.speed_ref_rad_s, meas.load_torque_nm, meas.i_dq_a,
                                 meas.omega_vehicle_rad_s)
        return Command(t_s=meas.t_s, torque_ref_nm=t_ref, torque_target_nm=t_tgt,
                       pd_correction_nm=corr, harmonic_v=hv,
                       saturated=Saturation(sat_t, sat_s, sat_h), wheel_accel_rad_s2=acc,
                       speed_feedback_rad_s=fb, hci_active=hon)

    def step_values(self, t_s: float, omega_m_rad_s: float, omega_wheel_rad_s: float,
                    harmonic_current, omega_e_rad_s: float, speed_ref_rad_s: float,
                    load_torque_nm: float = 0.0, i_dq_a=None,
                    omega_vehicle_rad_s: float | None = None) -> StepValues:
        """:meth:`step` on plain numbers, without building the dataclasses (offline runner).

        Inputs are not validated (the caller guarantees finite values).

        Returns:
            :class:`StepValues` (a named tuple: cheap, and unpackable in the order above).
        """
        if not self._started:
            self.reset(Measurement(t_s, omega_m_rad_s, omega_wheel_rad_s, harmonic_current,
                                   omega_e_rad_s, speed_ref_rad_s, load_torque_nm,
                                   omega_vehicle_rad_s=omega_vehicle_rad_s))
        if omega_vehicle_rad_s is None:
            wv = omega_wheel_rad_s
        else:
            wv = self._vw * omega_wheel_rad_s + (1.0 - self._vw) * omega_vehicle_rad_s
        fb = self._w_m * omega_m_rad_s + self._w_w * wv
        sp = self.speed.step(speed_ref_rad_s, fb, load_torque_nm, self._last_sat)
        pdo = self.pd.step(sp.torque_target_nm, wv, sp.feedforward_nm, omega_m_rad_s)
        self._last_sat = pdo.saturation
        if self.hci_active:
            ho = self.hci.step(harmonic_current, omega_e_rad_s, i_dq_a)
            hv, hsat, hon = ho.harmonic_v, ho.saturated, ho.active
        else:
            hv, hsat, hon = _ZERO4, False, False
        return StepValues(pdo.torque_ref_nm, sp.torque_target_nm, pdo.correction_nm, hv,
                          pdo.saturation, sp.saturated, hsat, pdo.wheel_accel_rad_s2, fb, hon)

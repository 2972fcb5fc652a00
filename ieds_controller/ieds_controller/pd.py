"""Discrete PD pole-placement torque controller at the loop rate.

Law (paper Fig. 14; docs/architecture.md, *Controller*), on the vehicle-side speed w_v of the
2-DOF model (the wheel speed, or the inertia-weighted wheel/vehicle speed when the vehicle speed
is measured, see :class:`ieds_controller.pdhci.Measurement`):

    e     = T_target - Gain a_v                    a_v = w_v' (estimated) [rad/s²]
    T_ref = sat(T_target + Kp e + Kd e')           e' = D{T_target} - Gain j_v,  j_v = w_v''

``derivative_on="error"`` (default) keeps the derivative of T_target in e' (the paper's literal
``(Kp + Kd s) e``); ``"feedback"`` differentiates only the speed loop's feedback part of
T_target (not its load/inertia feed-forward); ``"measurement"`` drops it (e' = -Gain j_v). All
have the same closed-loop poles (same feedback path); they differ in what T_target steps and the
speed loop's output do.
On the 2-DOF model of the ``paper`` set with a 1 Hz speed loop in front (load reversal
40 -> -40 N·m, 2 % band of the half-shaft torque step) ``error`` settles in 0.07 s
(uncontrolled 1.8 s), ``measurement`` in 0.35 s -- the slower tail is the speed loop removing
the momentum the PD's transient left, which the derivative of the speed PI's output does quickly
in the error form. On the 7-DOF plant (``ieds simulate load_reversal``, its metrics: torque
+-2 % of the step, speed oscillation 3-40 Hz within 3 rpm): torque 1.13 -> 0.09 s, speed
1.33 -> 0.13 s with ``error`` (f_d = 60 Hz); ``feedback`` and ``measurement`` settle 3-4x
slower -- the derivative of the load feed-forward step is a useful kick that reverses the shaft
torque sooner. The price of ``error``: the derivative also acts on the speed PI's output, so
the speed loop's gain margin drops from ~44 dB to ~19 dB (with the 60 Hz derivative filter and
the 20 Hz feedback filter; :func:`ieds_controller.synthesis.synthesize_speed_pi`) and
speed-sensor noise reaches T_ref through Kp_w Kd/tau -- hence the speed loop's feedback
low-pass (:mod:`.speed_loop`). On a bench with a noisy speed signal consider ``measurement``.

Filters (Tustin, cut-offs pre-warped):

* acceleration and jerk: one third-order Butterworth low-pass on the speed,
  ``w_f = wa^3/((s + wa)(s^2 + wa s + wa^2)) w_v`` (default f_a = 100 Hz), whose state is
  ``(w_f, a_v, j_v)`` (:class:`AccelJerkEstimator`). Relative degree 3 keeps the jerk path
  rolling off, and Tustin puts a triple zero at the 500 Hz Nyquist frequency: the ``paper``
  set's third drivetrain mode (~488 Hz, excited by the stage-2 mesh at 3000 rpm) sits just
  below it, and a first design (2nd-order acceleration filter + differentiated acceleration)
  made the loop oscillate there at +-T_max on the 7-DOF plant (spill-over).
* derivative of T_target (``error``/``feedback``): ``s/(tau s + 1)``, ``tau = 1/(2 pi f_d)``,
  f_d = 60 Hz. It shapes the kick a load feed-forward step gives: on the 7-DOF plant
  (``ieds simulate load_reversal``, official metrics) the half-shaft torque settles in
  0.09-0.11 s for f_d = 50-65 Hz, 0.20 s at 70-80 Hz and 0.28-0.33 s at 100-150 Hz.

Phase lag of the acceleration estimate at 1 kHz against the ideal derivative
(:meth:`AccelJerkEstimator.phase_lag_deg`, tested): 10.7 deg at 9.6 Hz (the Table 5 mode,
60.2 rad/s), 12.9 deg at 11.6 Hz (the ``paper`` set's kinematic reduction, 73.2 rad/s). Jerk
gain at 487 Hz: 5.6e3 (rad/s³)/(rad/s), 64 dB below the ideal second derivative (2 pi 487)².
A critically damped double pole is sensitive to such lags: in the discrete closed loop on the
2-DOF model (ZOH, filters, 0-1 period of extra delay; ``test_pd.py``) the target double pole
at -wn becomes a dominant real pole near -0.6 wn (Table 5: -37 rad/s; ``paper`` set: -43 rad/s)
plus faster ones -- no overshoot; the torsional mode decays with a time constant of ~25 ms
instead of the plant's ~0.5 s.

Torque limit ``|T_ref| <= torque_max``; the PD has no integrator, so saturation needs no
anti-windup here (the speed loop in front has one and is told when T_ref saturates).
:meth:`PdController.reset` re-initialises the filters from the current measurement (estimated
acceleration 0, derivative 0), so a restarted node continues without a torque jump.
"""
from __future__ import annotations

import cmath
import math
from dataclasses import dataclass

import numpy as np

from ieds_controller.errors import ControllerConfigError
from ieds_controller.synthesis import PdGains

__all__ = ["DERIVATIVE_ON", "AccelJerkEstimator", "FilteredDerivative", "PdController",
           "PdOutput", "WheelAccelEstimator"]

DERIVATIVE_ON = ("error", "feedback", "measurement")


def _check_filter(name: str, f_hz: float, dt: float) -> None:
    if not (math.isfinite(f_hz) and f_hz > 0):
        raise ControllerConfigError(f"{name} must be > 0 Hz, got {f_hz!r}")
    if not (math.isfinite(dt) and dt > 0):
        raise ControllerConfigError(f"loop period must be > 0 s, got {dt!r}")
    if f_hz >= 0.45 / dt:
        raise ControllerConfigError(
            f"{name} = {f_hz!r} Hz must be below 0.45 x the loop rate ({0.45 / dt:g} Hz)")


class WheelAccelEstimator:
    """Second-order filtered derivative of the wheel speed (Tustin, pre-warped).

    Args:
        cutoff_hz: filter natural frequency f_a [Hz].
        zeta: filter damping ratio [-].
        dt: sample period [s].
    """

    def __init__(self, cutoff_hz: float = 100.0, zeta: float = 0.7, dt: float = 1e-3) -> None:
        _check_filter("acceleration filter cut-off", cutoff_hz, dt)
        if not (math.isfinite(zeta) and zeta > 0):
            raise ControllerConfigError(f"acceleration filter zeta must be > 0, got {zeta!r}")
        self.cutoff_hz, self.zeta, self.dt = float(cutoff_hz), float(zeta), float(dt)
        w = 2.0 / dt * math.tan(math.pi * cutoff_hz * dt)       # pre-warped
        h = 0.5 * dt
        # x' = A x + B u, A = [[0, 1], [-w², -2 z w]], B = [0, w²]; trapezoidal step
        a11, a12, a21, a22 = 0.0, 1.0, -w * w, -2.0 * zeta * w
        # M = I - A h, N = I + A h
        m11, m12, m21, m22 = 1.0 - a11 * h, -a12 * h, -a21 * h, 1.0 - a22 * h
        det = m11 * m22 - m12 * m21
        i11, i12, i21, i22 = m22 / det, -m12 / det, -m21 / det, m11 / det
        n11, n12, n21, n22 = 1.0 + a11 * h, a12 * h, a21 * h, 1.0 + a22 * h
        self._ad = (i11 * n11 + i12 * n21, i11 * n12 + i12 * n22,
                    i21 * n11 + i22 * n21, i21 * n12 + i22 * n22)
        bh = w * w * h              # B h = [0, w² h]
        self._bd = (i12 * bh, i22 * bh)
        self.reset(0.0)

    def reset(self, omega: float) -> None:
        """Steady state at the wheel speed ``omega`` [rad/s] (estimate 0)."""
        self._x1, self._x2, self._u = float(omega), 0.0, float(omega)

    @property
    def value(self) -> float:
        """Last acceleration estimate [rad/s²]."""
        return self._x2

    def step(self, omega: float) -> float:
        """Feed the wheel speed sample [rad/s]; return the acceleration estimate [rad/s²]."""
        ad, bd = self._ad, self._bd
        us = self._u + omega
        x1 = ad[0] * self._x1 + ad[1] * self._x2 + bd[0] * us
        x2 = ad[2] * self._x1 + ad[3] * self._x2 + bd[1] * us
        self._x1, self._x2, self._u = x1, x2, omega
        return x2

    def frequency_response(self, f_hz: float) -> complex:
        """Discrete response acceleration-estimate / speed at ``f_hz`` [1/s]."""
        z = cmath.exp(2j * math.pi * f_hz * self.dt)
        ad, bd = self._ad, self._bd
        # X (z I - Ad) = Bd (1 + z^-1) U z ... x[k+1] = Ad x[k] + Bd (u[k] + u[k+1])
        m11, m12, m21, m22 = z - ad[0], -ad[1], -ad[2], z - ad[3]
        det = m11 * m22 - m12 * m21
        g = 1.0 + z
        x2 = (-m21 * bd[0] * g + m11 * bd[1] * g) / det
        return x2

    def phase_lag_deg(self, f_hz: float) -> float:
        """Phase lag against the ideal derivative ``j 2 pi f`` at ``f_hz`` [deg]."""
        h = self.frequency_response(f_hz) / (2j * math.pi * f_hz)
        return -math.degrees(cmath.phase(h))

    def gain_error(self, f_hz: float) -> float:
        """``|H / (j w)| - 1`` at ``f_hz`` [-]."""
        return abs(self.frequency_response(f_hz) / (2j * math.pi * f_hz)) - 1.0


class AccelJerkEstimator:
    """Acceleration and jerk of a sampled speed from one third-order low-pass (Tustin).

    The speed passes ``w_f = wa^3/((s + wa)(s^2 + wa s + wa^2)) w`` (third-order Butterworth,
    pre-warped at ``cutoff_hz``); its state is ``(w_f, w_f', w_f'')``, so the acceleration and the
    jerk come out of the same filter. Relative degree 3 means the jerk path still rolls off at high
    frequency (~wa^3/s) and the Tustin map puts a triple zero at the Nyquist frequency -- needed
    because the 7-DOF drivetrain has modes near the 500 Hz Nyquist frequency of a 1 kHz loop
    (the ``paper`` set's third mode, ~460-490 Hz) that a differentiated, lightly filtered
    acceleration would destabilise (spill-over), see :class:`PdController`.

    Args:
        cutoff_hz: Butterworth cut-off f_a [Hz].
        dt: sample period [s].
    """

    def __init__(self, cutoff_hz: float = 100.0, dt: float = 1e-3) -> None:
        _check_filter("acceleration filter cut-off", cutoff_hz, dt)
        self.cutoff_hz, self.dt = float(cutoff_hz), float(dt)
        w = 2.0 / dt * math.tan(math.pi * cutoff_hz * dt)
        # (s + w)(s² + w s + w²) = s³ + 2w s² + 2w² s + w³
        a = np.array([[0.0, 1.0, 0.0], [0.0, 0.0, 1.0], [-w**3, -2.0 * w * w, -2.0 * w]])
        b = np.array([0.0, 0.0, w**3])
        h = 0.5 * dt
        m_inv = np.linalg.inv(np.eye(3) - a * h)
        self._ad = tuple(float(v) for v in (m_inv @ (np.eye(3) + a * h)).ravel())
        self._bd = tuple(float(v) for v in (m_inv @ b * h))
        self.reset(0.0)

    def reset(self, omega: float) -> None:
        """Steady state at speed ``omega`` (acceleration and jerk 0).

        The filter runs on the deviation from this speed, so a constant speed gives exactly 0.
        """
        self._w0 = float(omega)
        self._x = [0.0, 0.0, 0.0]
        self._u = 0.0

    def step(self, omega: float) -> tuple[float, float]:
        """Feed a speed sample [rad/s]; return ``(acceleration [rad/s²], jerk [rad/s³])``."""
        ad, bd, (x1, x2, x3) = self._ad, self._bd, self._x
        omega = omega - self._w0
        us = self._u + omega
        n1 = ad[0] * x1 + ad[1] * x2 + ad[2] * x3 + bd[0] * us
        n2 = ad[3] * x1 + ad[4] * x2 + ad[5] * x3 + bd[1] * us
        n3 = ad[6] * x1 + ad[7] * x2 + ad[8] * x3 + bd[2] * us
        self._x = [n1, n2, n3]
        self._u = omega
        return n2, n3

    def frequency_response(self, f_hz: float) -> tuple[complex, complex]:
        """Discrete responses (acceleration/speed, jerk/speed) at ``f_hz``."""
        z = cmath.exp(2j * math.pi * f_hz * self.dt)
        ad = np.array(self._ad).reshape(3, 3)
        x = np.linalg.solve(z * np.eye(3) - ad, np.array(self._bd) * (1.0 + z))
        return complex(x[1]), complex(x[2])

    def phase_lag_deg(self, f_hz: float) -> float:
        """Phase lag of the acceleration against the ideal ``j 2 pi f`` at ``f_hz`` [deg]."""
        acc, _ = self.frequency_response(f_hz)
        return -math.degrees(cmath.phase(acc / (2j * math.pi * f_hz)))


class FilteredDerivative:
    """``s/(tau s + 1)`` by Tustin with the pole pre-warped; cut-off ``1/(2 pi tau)``.

    Args:
        cutoff_hz: derivative filter cut-off f_d [Hz].
        dt: sample period [s].
    """

    def __init__(self, cutoff_hz: float = 150.0, dt: float = 1e-3) -> None:
        _check_filter("derivative filter cut-off", cutoff_hz, dt)
        self.cutoff_hz, self.dt = float(cutoff_hz), float(dt)
        w = 2.0 / dt * math.tan(math.pi * cutoff_hz * dt)
        tau = 1.0 / w
        self._b = 2.0 / (2.0 * tau + dt)
        self._a = (2.0 * tau - dt) / (2.0 * tau + dt)
        self.reset(0.0)

    def reset(self, x: float) -> None:
        """Steady state at input ``x`` (output 0)."""
        self._x, self._y = float(x), 0.0

    def step(self, x: float) -> float:
        """Feed a sample; return the filtered derivative [unit of x per s]."""
        y = self._b * (x - self._x) + self._a * self._y
        self._x, self._y = x, y
        return y

    def frequency_response(self, f_hz: float) -> complex:
        """Discrete response at ``f_hz``."""
        zi = cmath.exp(-2j * math.pi * f_hz * self.dt)
        return self._b * (1.0 - zi) / (1.0 - self._a * zi)

    def phase_lag_deg(self, f_hz: float) -> float:
        """Phase lag against the ideal derivative at ``f_hz`` [deg]."""
        return -math.degrees(cmath.phase(self.frequency_response(f_hz) / (2j * math.pi * f_hz)))


class OrderNotch:
    """Order-tracking notch: a biquad whose centre follows ``order`` x the motor rotation.

    ``H(s) = (s² + w0²)/(s² + 2 zeta w0 s + w0²)`` discretised by Tustin with the centre
    pre-warped, re-tuned every period from the measured motor speed (so the notch follows a
    run-up). Centres at or above 0.45 of the sampling rate pass the signal unchanged.

    Args:
        order: rotation order of the centre (1: once per motor revolution).
        zeta: damping of the notch poles (width: about 2 zeta f0 at -3 dB).
        dt: loop period [s].
    """

    def __init__(self, order: float, zeta: float = 0.3, dt: float = 1e-3) -> None:
        if not (math.isfinite(order) and order > 0):
            raise ControllerConfigError(f"notch order must be > 0, got {order!r}")
        if not (math.isfinite(zeta) and zeta > 0):
            raise ControllerConfigError(f"notch zeta must be > 0, got {zeta!r}")
        self.order, self.zeta, self.dt = float(order), float(zeta), float(dt)
        self.reset()

    def reset(self, x: float = 0.0) -> None:
        """Start in the steady state of a constant input ``x`` (DC gain 1)."""
        self._x1 = self._x2 = self._y1 = self._y2 = float(x)

    def _coeffs(self, f0_hz: float) -> tuple[float, float, float, float]:
        w0 = 2.0 * math.pi * f0_hz
        k = w0 / math.tan(0.5 * w0 * self.dt)
        a0 = k * k + 2.0 * self.zeta * w0 * k + w0 * w0
        b0 = (k * k + w0 * w0) / a0
        b1 = 2.0 * (w0 * w0 - k * k) / a0
        a2 = (k * k - 2.0 * self.zeta * w0 * k + w0 * w0) / a0
        return b0, b1, b1, a2      # b2 = b0 and a1 = b1 for this notch

    def step(self, x: float, omega_motor_rad_s: float) -> float:
        """Filter one sample at the notch centre of the current motor speed."""
        f0 = self.order * abs(omega_motor_rad_s) / (2.0 * math.pi)
        if f0 <= 1e-3 or f0 >= 0.45 / self.dt:
            y = x
        else:
            b0, b1, a1, a2 = self._coeffs(f0)
            y = b0 * (x + self._x2) + b1 * self._x1 - a1 * self._y1 - a2 * self._y2
        self._x2, self._x1, self._y2, self._y1 = self._x1, x, self._y1, y
        return y

    def frequency_response(self, f_hz: float, omega_motor_rad_s: float) -> complex:
        """H(e^{j w dt}) at ``f_hz`` with the centre of a steady motor speed."""
        f0 = self.order * abs(omega_motor_rad_s) / (2.0 * math.pi)
        if f0 <= 1e-3 or f0 >= 0.45 / self.dt:
            return 1.0 + 0.0j
        b0, b1, a1, a2 = self._coeffs(f0)
        zi = cmath.exp(-2j * math.pi * f_hz * self.dt)
        return (b0 + b1 * zi + b0 * zi * zi) / (1.0 + a1 * zi + a2 * zi * zi)


@dataclass(frozen=True)
class PdOutput:
    """One PD step.

    Attributes:
        torque_ref_nm: saturated torque reference T_ref [N·m].
        correction_nm: T_ref - T_target (after saturation) [N·m].
        wheel_accel_rad_s2: acceleration estimate a_w [rad/s²].
        saturation: -1 / 0 / +1: T_ref limited at -T_max / not / +T_max.
    """

    torque_ref_nm: float
    correction_nm: float
    wheel_accel_rad_s2: float
    saturation: int


class PdController:
    """The discrete PD law of the module docstring.

    Args:
        gains: PD gains (:func:`ieds_controller.synthesis.synthesize_pd`).
        torque_limit_nm: |T_ref| limit [N·m].
        dt: loop period [s].
        accel_cutoff_hz: cut-off of the third-order acceleration/jerk estimator [Hz].
        deriv_cutoff_hz: cut-off of the derivative filter on T_target (``"error"``) [Hz].
        derivative_on: ``"error"`` (paper), ``"feedback"`` or ``"measurement"``.
        enabled: ``False`` makes T_ref = T_target (the estimator still runs, so enabling later
            is bumpless).
        notch_order: ``0`` (the paper's PD) or the rotation order of an order-tracking notch on
            the measured speed (``variant: order_notch``; docs/transmission_error.md).
        notch_zeta: damping of that notch.
    """

    def __init__(self, gains: PdGains, torque_limit_nm: float, dt: float = 1e-3, *,
                 accel_cutoff_hz: float = 100.0, deriv_cutoff_hz: float = 60.0,
                 derivative_on: str = "error", enabled: bool = True,
                 notch_order: float = 0.0, notch_zeta: float = 0.3) -> None:
        if derivative_on not in DERIVATIVE_ON:
            raise ControllerConfigError(
                f"derivative_on must be one of {DERIVATIVE_ON}, got {derivative_on!r}")
        if not (math.isfinite(torque_limit_nm) and torque_limit_nm > 0):
            raise ControllerConfigError(f"torque limit must be > 0 N·m, got {torque_limit_nm!r}")
        self.gains = gains
        self.torque_limit_nm = float(torque_limit_nm)
        self.dt = float(dt)
        self.derivative_on = derivative_on
        self.enabled = bool(enabled)
        self.accel = AccelJerkEstimator(accel_cutoff_hz, dt)
        self.deriv = FilteredDerivative(deriv_cutoff_hz, dt)
        self.notch = OrderNotch(notch_order, notch_zeta, dt) if notch_order > 0 else None
        self.reset(0.0, 0.0)

    def reset(self, omega_rad_s: float, torque_target_nm: float = 0.0,
              torque_ff_nm: float = 0.0) -> None:
        """Bumpless restart at the current speed (acceleration, jerk, derivative start at 0)."""
        self.accel.reset(omega_rad_s)
        self.deriv.reset(torque_target_nm - (torque_ff_nm if self.derivative_on == "feedback"
                                             else 0.0))
        if self.notch is not None:
            self.notch.reset(omega_rad_s)

    def step(self, torque_target_nm: float, omega_rad_s: float,
             torque_ff_nm: float = 0.0, omega_motor_rad_s: float = 0.0) -> PdOutput:
        """One loop period.

        Args:
            torque_target_nm: T_target [N·m].
            omega_rad_s: measured vehicle-side (wheel) speed [rad/s].
            torque_ff_nm: the feed-forward part of T_target (``"feedback"`` does not
                differentiate it) [N·m].
            omega_motor_rad_s: measured motor speed [rad/s] (centre of the order notch).
        """
        if self.notch is not None:
            # the measured speed through the notch: the PD does not see (so does not answer)
            # the order it is centred on; a load step's ramp in speed passes unchanged
            omega_rad_s = self.notch.step(omega_rad_s, omega_motor_rad_s)
        a, j = self.accel.step(omega_rad_s)
        g = self.gains
        e = torque_target_nm - g.gain * a
        de = -g.gain * j
        don = self.derivative_on
        if don == "error":
            de += self.deriv.step(torque_target_nm)
        elif don == "feedback":
            de += self.deriv.step(torque_target_nm - torque_ff_nm)
        if self.enabled:
            t = torque_target_nm + g.kp * e + g.kd * de
        else:
            t = torque_target_nm
        lim = self.torque_limit_nm
        sat = 0
        if t > lim:
            t, sat = lim, 1
        elif t < -lim:
            t, sat = -lim, -1
        return PdOutput(t, t - torque_target_nm, a, sat)

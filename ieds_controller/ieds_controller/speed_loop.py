"""Driver / speed loop: T_target from a motor-speed reference (low bandwidth PI + feed-forward).

``T_target = sat(Kp_w (w_ref - w_fb) + I + T_ff)``, ``I' = Ki_w (w_ref - w_fb)``.

Feedback ``w_fb`` (chosen by the caller, :class:`ieds_controller.pdhci.PdHciController`): the
rigid-body speed ``(Ime w_m + (Ive/ig) w_wheel)/J`` by default, which the torsional mode does not
move (:func:`ieds_controller.synthesis.rigid_body_weights`), so this loop neither damps the
9.6 Hz (Table 5) / 11.6 Hz (``paper`` set) mode nor destabilises it: the uncontrolled case keeps
the plant's own light damping, as in the paper, and the damping the PD adds is the PD's alone.
For contrast (2-DOF model, ``paper`` set, :func:`ieds_controller.synthesis.speed_loop_poles`,
tested): a 1 Hz PI on the *motor* speed (Kp_w ~ 11 N·m·s/rad, about 2.5 times the critical
damping 2 Ime wn ~ 4.5 of the motor-side inertia) removes the resonance altogether (poles -356,
-2.6, -6.9 +- 2.7j): it would do the PD's job and more, by pinning the motor; even at 0.3 Hz it
moves the mode from -2.1 +- 73j to -56 +- 45j. A PI on the *wheel* speed sees the resonance at
-180 deg with a peak of ~1/(2 xi) and is unstable above ~0.5 Hz. The bandwidth (default 1 Hz) is
kept low anyway: the loop only has to hold the mean speed.

Feed-forward (known quantities, no feedback): the load torque the dynamometer is commanded to
(motor side) and the inertia torque of the reference ramp, ``T_m* = T_load + J w_ref'``, mapped
through the PD's static law so that T_ref equals T_m* in steady state and at constant
acceleration: ``T_ff = (T_m* + Kp Gain a_w*)/(1 + Kp)`` with ``a_w* = w_ref'/ig`` (Kp = 0 without
PD). ``w_ref'`` is a first-order-filtered difference of the reference (cut-off
``ref_rate_filter_hz``, default 1 Hz), so a reference step does not make an impulse and a ramp
corner does not make a T_target step: with the PD's derivative on the error (the paper's form)
a 10 Hz filter let the run-up's ramp corners kick T_ref to +-T_max on the 7-DOF plant; at 1 Hz
T_ref stays within -18..66 N·m.

Feedback filter: the feedback passes a second-order Butterworth low-pass (``feedback_filter_hz``,
default 20 Hz; 0 disables it) before the PI. The loop needs only ~1 Hz, and the measured speeds
carry drivetrain vibration (in the ``paper`` set the stage-2 mesh at 3000 rpm, 487.5 Hz, sits on
the third mode) that the PD's derivative of T_target (``derivative_on: error``) would otherwise
amplify into T_ref. Filtering the rigid-body combination keeps the torsional mode unobservable
(filter and linear combination commute); it costs ~4 deg of phase at a 1 Hz crossover.

Anti-windup: conditional integration -- the integrator holds while the output is at its limit
(``torque_limit_nm``, normally T_max/(1 + Kp)) or while T_ref downstream is saturated
(``downstream_saturation``) in the direction the error would drive it. :meth:`SpeedLoop.reset`
presets the integrator so that the first output equals a given torque (bumpless restart).
"""
from __future__ import annotations

import math
from dataclasses import dataclass

from ieds_controller.errors import ControllerConfigError
from ieds_controller.synthesis import PdGains, SpeedPiGains
from ieds_plant.frames import lpf2_coeffs

__all__ = ["SpeedLoop", "SpeedLoopOutput"]


@dataclass(frozen=True)
class SpeedLoopOutput:
    """One speed-loop step.

    Attributes:
        torque_target_nm: T_target after the limit [N·m].
        feedforward_nm: the feed-forward part T_ff [N·m].
        integrator_nm: integrator state I [N·m].
        ref_rate_rad_s2: filtered reference rate w_ref' [rad/s²].
        saturated: the output limit was active.
    """

    torque_target_nm: float
    feedforward_nm: float
    integrator_nm: float
    ref_rate_rad_s2: float
    saturated: bool


class SpeedLoop:
    """Speed PI with load and inertia feed-forward (module docstring).

    Args:
        gains: PI gains (:func:`ieds_controller.synthesis.synthesize_speed_pi`).
        torque_limit_nm: |T_target| limit [N·m].
        dt: loop period [s].
        pd: PD gains active downstream (for the feed-forward mapping), or ``None``.
        ratio: overall ratio motor/wheel used for the wheel-acceleration target [-].
        load_feedforward: add the known load torque.
        inertia_feedforward: add J w_ref'.
        ref_rate_filter_hz: cut-off of the reference-rate filter [Hz].
        feedback_filter_hz: cut-off of the feedback low-pass [Hz] (0: none).
    """

    def __init__(self, gains: SpeedPiGains, torque_limit_nm: float, dt: float = 1e-3, *,
                 pd: PdGains | None = None, ratio: float = 1.0, load_feedforward: bool = True,
                 inertia_feedforward: bool = True, ref_rate_filter_hz: float = 1.0,
                 feedback_filter_hz: float = 20.0) -> None:
        for name, v in (("torque_limit_nm", torque_limit_nm), ("dt", dt), ("ratio", ratio),
                        ("ref_rate_filter_hz", ref_rate_filter_hz)):
            if not (math.isfinite(v) and v > 0):
                raise ControllerConfigError(f"speed loop {name} must be > 0, got {v!r}")
        self.gains = gains
        self.torque_limit_nm = float(torque_limit_nm)
        self.dt = float(dt)
        self.pd = pd
        self.ratio = float(ratio)
        self.load_feedforward = bool(load_feedforward)
        self.inertia_feedforward = bool(inertia_feedforward)
        self._rate_alpha = 1.0 - math.exp(-2.0 * math.pi * ref_rate_filter_hz * dt)
        if not (math.isfinite(feedback_filter_hz) and 0.0 <= feedback_filter_hz < 0.45 / dt):
            raise ControllerConfigError(
                f"speed loop feedback_filter_hz must be in [0, {0.45 / dt:g}) Hz, "
                f"got {feedback_filter_hz!r}")
        self.feedback_filter_hz = float(feedback_filter_hz)
        self._fb_b = lpf2_coeffs(feedback_filter_hz, dt) if feedback_filter_hz > 0 else None
        self.reset(0.0, 0.0)

    def feedforward(self, load_torque_nm: float, ref_rate_rad_s2: float) -> float:
        """``T_ff`` for a load torque [N·m] and a reference rate [rad/s²] (module docstring)."""
        t_m = (load_torque_nm if self.load_feedforward else 0.0)
        a_w = 0.0
        if self.inertia_feedforward:
            t_m += self.gains.inertia_kgm2 * ref_rate_rad_s2
            a_w = ref_rate_rad_s2 / self.ratio
        if self.pd is None:
            return t_m
        return (t_m + self.pd.kp * self.pd.gain * a_w) / (1.0 + self.pd.kp)

    def reset(self, speed_ref_rad_s: float, speed_fb_rad_s: float,
              torque_target_nm: float = 0.0, load_torque_nm: float = 0.0) -> None:
        """Bumpless restart: the next output (same inputs) equals ``torque_target_nm``."""
        self._ref_prev = float(speed_ref_rad_s)
        self._rate = 0.0
        self._fb = [float(speed_fb_rad_s)] * 4          # x1, x2, y1, y2 of the biquad
        ff = self.feedforward(load_torque_nm, 0.0)
        err = speed_ref_rad_s - speed_fb_rad_s
        self._int = float(torque_target_nm) - ff - self.gains.kp_nms_per_rad * err

    @property
    def integrator_nm(self) -> float:
        """Integrator state [N·m]."""
        return self._int

    def step(self, speed_ref_rad_s: float, speed_fb_rad_s: float, load_torque_nm: float = 0.0,
             downstream_saturation: int = 0) -> SpeedLoopOutput:
        """One loop period.

        Args:
            speed_ref_rad_s: motor-speed reference [rad/s].
            speed_fb_rad_s: speed feedback in motor units [rad/s].
            load_torque_nm: known load torque, motor side [N·m] (feed-forward).
            downstream_saturation: -1/0/+1 from the torque limit after the PD (previous step).
        """
        raw = (speed_ref_rad_s - self._ref_prev) / self.dt
        self._ref_prev = speed_ref_rad_s
        self._rate += self._rate_alpha * (raw - self._rate)
        ff = self.feedforward(load_torque_nm, self._rate)
        if self._fb_b is not None:
            b0, b1, b2, a1, a2 = self._fb_b
            x1, x2, y1, y2 = self._fb
            y = b0 * speed_fb_rad_s + b1 * x1 + b2 * x2 - a1 * y1 - a2 * y2
            self._fb = [speed_fb_rad_s, x1, y, y1]
            speed_fb_rad_s = y
        err = speed_ref_rad_s - speed_fb_rad_s
        g = self.gains
        p = g.kp_nms_per_rad * err
        new_int = self._int + g.ki_nm_per_rad * self.dt * err
        out = p + new_int + ff
        lim = self.torque_limit_nm
        sat = out > lim or out < -lim
        push = 1 if err > 0 else (-1 if err < 0 else 0)
        if (sat and (1 if out > 0 else -1) == push) or (downstream_saturation and
                                                         downstream_saturation == push):
            new_int = self._int          # hold
            out = p + new_int + ff
        self._int = new_int
        if out > lim:
            out = lim
        elif out < -lim:
            out = -lim
        return SpeedLoopOutput(out, ff, self._int, self._rate, sat)

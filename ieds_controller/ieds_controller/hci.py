"""Harmonic current injection (HCI): PI regulators in the dq5/dq7 frames with cross-coupling.

Frames (:mod:`ieds_plant.frames`): dq5 is turned by phi5 = -6 theta_e from dq, dq7 by
phi7 = +6 theta_e; a dq vector appears in frame h as ``x_h = R(-phi_h) x_dq``. Complex notation
below: ``x = x_d + j x_q``; ``J`` (90 deg rotation) is multiplication by ``j``; the saliency
matrix ``diag(1, -1)`` is complex conjugation. The plant's motor controller rotates and low-pass
filters the currents and rotates our voltages back (``u_dq += R(phi5) u5 + R(phi7) u7``); this
module sees DC frame quantities only, at the loop rate.

Harmonic-frame model (derivation)
---------------------------------
Motor in dq: ``u = Rs i + d(psi)/dt + w_e J psi``, ``psi = L i + psi_PM(theta_e)``,
``L = diag(Ld, Lq) = L0 + dL conj`` with ``L0 = (Ld + Lq)/2``, ``dL = (Ld - Lq)/2``.
A 5th-harmonic current is ``i = exp(-j 6 theta) I5`` in dq (I5 DC in dq5), a 7th
``i = exp(+j 6 theta) I7``. Then ``L i = L0 exp(-j6th) I5 + dL exp(+j6th) conj(I5)``, and
``d/dt + j w_e`` gives ``-j5 w_e L0 exp(-j6th) I5 + j7 w_e dL exp(+j6th) conj(I5)``: the first
term is DC in dq5, the second is DC in **dq7** (the saliency couples the two frames) and AC
(12 w_e) in dq5. Likewise for I7. The PM flux harmonics of phase a,
``psi5 cos(5 th + phi5) + psi7 cos(7 th + phi7)``, are ``Psi5 = psi5 exp(-j phi5)`` in dq5 and
``Psi7 = psi7 exp(+j phi7)`` in dq7 and induce ``-j5 w_e Psi5`` and ``+j7 w_e Psi7``. Keeping the
DC parts (the frames' steady state; ``R`` = Rs plus any resistance-like reaction of the inner
current loop):

    u5 = R I5 + L0 I5' - j5 w_e (L0 I5 + dL conj(I7) + Psi5)
    u7 = R I7 + L0 I7' + j7 w_e (L0 I7 + dL conj(I5) + Psi7)

In real components (the ``"exact"`` decoupling):

    u_d5 = R i_d5 + 5 w_e L0 i_q5 - 5 w_e dL i_q7    u_q5 = R i_q5 - 5 w_e L0 i_d5 - 5 w_e dL i_d7
    u_d7 = R i_d7 - 7 w_e L0 i_q7 + 7 w_e dL i_q5    u_q7 = R i_q7 + 7 w_e L0 i_d7 + 7 w_e dL i_d5

The signs of the self terms are those of the paper's eq. (19)-(20) (docs/architecture.md,
*Controller*: ``u_d5 = Rs i_d5 + 5 w_e Lq i_q5``, ``u_q5 = Rs i_q5 - 5 w_e Ld i_d5``, ``u_d7 = Rs
i_d7 - 7 w_e Lq i_q7``, ``u_q7 = Rs i_q7 + 7 w_e Ld i_d7``), so they hold in this frame convention;
the paper's Lq/Ld in place of L0 and the missing 5th-7th saliency coupling are the dq-frame
analogy, exact only for Ld = Lq. ``decoupling="paper"`` uses the paper's terms, ``"exact"``
(default) the ones above, ``"none"`` nothing. Tested in ``test/test_hci.py`` against a dq-level
simulation.

Regulator
---------
A complex-vector PI (gains: :func:`ieds_controller.synthesis.synthesize_hci`). Per loop period,
with ``e_h = i_h* - i_h`` (measured, filtered frame currents):

    z_h  += w_c T e_h                             (integrator, a current [A])
    eps_h = i_h* + k e_h + z_h                    (the regulator's current estimate)
    u_h   = R_h eps_h + X_h(eps_5, eps_7) + k_L e_h  (+ the PM EMF if ``emf_feedforward``)

``X_h`` are the cross-coupling terms above (``decoupling``), applied to the estimate: the paper's
"PI regulator with cross-product terms" with the products taken on the regulator's own state,
because on the filtered measured currents (``coupling_input="measured"``, kept for comparison)
the reactance 5 w_e L0 ~ 4-9 Ohm feeds back through the 50 Hz filter's lag and the loop goes
unstable. ``R_h eps`` contains ``R_h i*``, the resistive feed-forward of the reference; at steady
state ``u_h`` is the model voltage of :func:`harmonic_voltage_model` for ``i_h = i_h*`` plus
whatever the integrator learns (EMF, dead-time, model error).

Output limit ``|u5| + |u7| <= limit`` (the peak of the injected voltage: the three vectors
rotate against each other, so the peak of the sum is the sum of the magnitudes), both scaled
together. With ``bus_limit_v`` (the inverter's linear range, Vdc/sqrt(3)) the limit is the
headroom the fundamental leaves, ``bus_limit_v - |u_fund|``, with ``|u_fund|`` from the steady dq
model at the measured (low-pass-filtered) fundamental currents; without it, or before ``i_dq``
has been seen, the fixed ``gains.voltage_limit_v``. Anti-windup: the integrators advance only
up to the limit (interpolated) and hold while the output is limited and the error would push it
further.
Below ``enable_rpm`` (with 10 % hysteresis) the frames no longer separate the fundamental from
the harmonics (6 f_e approaches the filter cut-off), so the regulator is disabled: its output
ramps to zero over ``fade_s`` and its integrators reset; above, it fades in the same way.

Modes
-----
``suppress``: references zero (the paper's THD result).
``ripple``: references that cancel the 6th-order torque ripple caused by the flux harmonics, to
first order. Torque (co-energy, amplitude-invariant):
``Te = 1.5 Pn [Re{e(theta) conj(i_dq)} + (Ld - Lq) i_d i_q]`` with
``e = exp(-j theta) d(psi_PM,ab)/d(theta) = j psi_f - j5 psi5 exp(-j(6 th + phi5)) + j7 psi7
exp(+j(6 th + phi7))``. With ``i_dq = i0 + exp(-j6th) I5 + exp(+j6th) I7`` the 6th-order part is
``1.5 Pn Re{A exp(j 6 th)}``, exactly (products of two harmonic quantities give DC and 12th):

    A = alpha conj(I5) + conj(alpha) I7 + j E,
    alpha = (Ld - Lq) i_q0 + j (psi_f + (Ld - Lq) i_d0)
    E = 5 psi5 exp(j phi5) i0 + 7 psi7 exp(j phi7) conj(i0)      (i0 = i_d0 + j i_q0)

A = 0 is one complex equation in two complex unknowns; the minimum-current solution (least
``|I5|^2 + |I7|^2``, i.e. least copper loss) is

    I5* = j alpha conj(E) / (2 |alpha|^2),     I7* = -j alpha E / (2 |alpha|^2)

The 12th-order ripple (second order) and the cogging torque (order 12 per electrical
revolution for 48 slots / 8 poles) remain. The injected 5th and 7th currents raise the current
THD: that is the trade-off ``ripple`` shows against ``suppress``.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from ieds_controller.errors import ControllerConfigError
from ieds_controller.synthesis import HciGains
from ieds_plant.params import HarmonicSourceParams, MotorParams

__all__ = [
    "DECOUPLING",
    "HCI_MODES",
    "HarmonicCurrentController",
    "HciOutput",
    "analytic_torque",
    "cross_coupling",
    "harmonic_emf",
    "harmonic_voltage_model",
    "ripple_references",
    "torque_6th_phasor",
]

HCI_MODES = ("suppress", "ripple")
DECOUPLING = ("exact", "paper", "none")


# ---- model --------------------------------------------------------------------------------------
def harmonic_emf(omega_e: float, harmonics: HarmonicSourceParams) -> tuple[complex, complex]:
    """PM-flux-harmonic EMF in the frames: ``(-j5 w_e Psi5, +j7 w_e Psi7)`` [V]."""
    psi5 = harmonics.psi5_wb * complex(math.cos(harmonics.phi5_rad), -math.sin(harmonics.phi5_rad))
    psi7 = harmonics.psi7_wb * complex(math.cos(harmonics.phi7_rad), math.sin(harmonics.phi7_rad))
    return -5j * omega_e * psi5, 7j * omega_e * psi7


def cross_coupling(i5: complex, i7: complex, omega_e: float, motor: MotorParams,
                   decoupling: str = "exact") -> tuple[complex, complex]:
    """Speed-dependent coupling voltages of the frames (module docstring), without R and EMF.

    Args:
        i5, i7: frame currents ``d + j q`` [A].
        omega_e: electrical speed [rad/s].
        motor: Ld, Lq.
        decoupling: ``"exact"``, ``"paper"`` or ``"none"``.

    Returns:
        ``(x5, x7)`` [V] (complex ``d + j q``).
    """
    if decoupling == "exact":
        l0 = 0.5 * (motor.ld_h + motor.lq_h)
        dl = 0.5 * (motor.ld_h - motor.lq_h)
        x5 = -5j * omega_e * (l0 * i5 + dl * i7.conjugate())
        x7 = 7j * omega_e * (l0 * i7 + dl * i5.conjugate())
        return x5, x7
    if decoupling == "paper":
        w5, w7 = 5.0 * omega_e, 7.0 * omega_e
        x5 = complex(w5 * motor.lq_h * i5.imag, -w5 * motor.ld_h * i5.real)
        x7 = complex(-w7 * motor.lq_h * i7.imag, w7 * motor.ld_h * i7.real)
        return x5, x7
    if decoupling == "none":
        return 0j, 0j
    raise ControllerConfigError(f"decoupling must be one of {DECOUPLING}, got {decoupling!r}")


def harmonic_voltage_model(i5: complex, i7: complex, omega_e: float, motor: MotorParams,
                           harmonics: HarmonicSourceParams | None = None,
                           r_extra_ohm: float = 0.0) -> tuple[complex, complex]:
    """Steady-state frame voltages that hold DC frame currents I5, I7 (module docstring).

    Args:
        i5, i7: frame currents [A].
        omega_e: electrical speed [rad/s].
        motor: Rs, Ld, Lq.
        harmonics: PM flux harmonics (``None``: no EMF term).
        r_extra_ohm: extra resistance-like term (inner current loop) [ohm].

    Returns:
        ``(u5, u7)`` [V].
    """
    r = motor.rs_ohm + r_extra_ohm
    x5, x7 = cross_coupling(i5, i7, omega_e, motor, "exact")
    u5, u7 = r * i5 + x5, r * i7 + x7
    if harmonics is not None:
        e5, e7 = harmonic_emf(omega_e, harmonics)
        u5, u7 = u5 + e5, u7 + e7
    return u5, u7


def _alpha_e(i_d0: float, i_q0: float, motor: MotorParams,
             harmonics: HarmonicSourceParams) -> tuple[complex, complex]:
    dldq = motor.ld_h - motor.lq_h
    alpha = complex(dldq * i_q0, motor.psi_f_wb + dldq * i_d0)
    i0 = complex(i_d0, i_q0)
    e = (5.0 * harmonics.psi5_wb * complex(math.cos(harmonics.phi5_rad),
                                           math.sin(harmonics.phi5_rad)) * i0
         + 7.0 * harmonics.psi7_wb * complex(math.cos(harmonics.phi7_rad),
                                             math.sin(harmonics.phi7_rad)) * i0.conjugate())
    return alpha, e


def torque_6th_phasor(i_d0: float, i_q0: float, i5: complex, i7: complex, motor: MotorParams,
                      harmonics: HarmonicSourceParams) -> complex:
    """Phasor P of the 6th-order torque ``Re{P exp(j 6 theta_e)}`` [N·m] (module docstring)."""
    alpha, e = _alpha_e(i_d0, i_q0, motor, harmonics)
    a = alpha * i5.conjugate() + alpha.conjugate() * i7 + 1j * e
    return 1.5 * motor.pole_pairs * a


def ripple_references(i_d0: float, i_q0: float, motor: MotorParams,
                      harmonics: HarmonicSourceParams) -> tuple[complex, complex]:
    """Minimum-current frame references ``(I5*, I7*)`` [A] that cancel the 6th-order torque."""
    alpha, e = _alpha_e(i_d0, i_q0, motor, harmonics)
    den = 2.0 * (alpha.real**2 + alpha.imag**2)
    if den <= 0.0:
        return 0j, 0j
    return 1j * alpha * e.conjugate() / den, -1j * alpha * e / den


def analytic_torque(theta_e, i_d, i_q, motor: MotorParams,
                    harmonics: HarmonicSourceParams) -> np.ndarray:
    """Electromagnetic torque from dq currents and the PM flux with 5th/7th harmonics [N·m].

    ``Te = 1.5 Pn [Re{e(theta) conj(i_dq)} + (Ld - Lq) i_d i_q]`` (module docstring; cogging
    not included). Arrays broadcast.
    """
    th = np.asarray(theta_e, float)
    i = np.asarray(i_d, float) + 1j * np.asarray(i_q, float)
    h = harmonics
    e = (1j * motor.psi_f_wb - 5j * h.psi5_wb * np.exp(-1j * (6 * th + h.phi5_rad))
         + 7j * h.psi7_wb * np.exp(1j * (6 * th + h.phi7_rad)))
    return 1.5 * motor.pole_pairs * (np.real(e * np.conj(i))
                                     + (motor.ld_h - motor.lq_h) * i.real * i.imag)


# ---- regulator ----------------------------------------------------------------------------------
@dataclass(frozen=True)
class HciOutput:
    """One step of the harmonic regulator.

    Attributes:
        harmonic_v: ``(d5, q5, d7, q7)`` frame voltage commands [V].
        saturated: the voltage limit was active.
        active: the regulator is enabled (speed above the threshold or fading).
        reference_a: ``(d5, q5, d7, q7)`` current references [A].
    """

    harmonic_v: tuple[float, float, float, float]
    saturated: bool
    active: bool
    reference_a: tuple[float, float, float, float]


class HarmonicCurrentController:
    """Regulators of the 5th and 7th harmonic frame currents (module docstring).

    Args:
        motor: motor parameters (Rs, Ld, Lq, psi_f, Pn).
        harmonics: flux harmonics (for ``ripple`` references and the optional EMF feed-forward).
        gains: regulator gains and voltage limit (:func:`ieds_controller.synthesis.
            synthesize_hci`).
        loop_period_s: sample period [s].
        mode: ``"suppress"`` or ``"ripple"``.
        decoupling: ``"exact"``, ``"paper"`` or ``"none"``.
        coupling_input: ``"estimate"`` (default) or ``"measured"`` (the unstable literal form).
        emf_feedforward: add the PM-harmonic EMF computed from ``harmonics``.
        enable_rpm: motor speed above which the regulator runs [rpm] (hysteresis 10 %).
        fade_s: fade-in/out time of the output [s].
        ref_filter_hz: low-pass on the fundamental currents (ripple references, headroom) [Hz].
        bus_limit_v: inverter voltage range Vdc/sqrt(3) [V] for the dynamic limit, or ``None``
            for the fixed ``gains.voltage_limit_v``.
    """

    def __init__(self, motor: MotorParams, harmonics: HarmonicSourceParams, gains: HciGains, *,
                 loop_period_s: float = 1e-3, mode: str = "suppress",
                 decoupling: str = "exact", coupling_input: str = "estimate",
                 emf_feedforward: bool = False, enable_rpm: float = 600.0, fade_s: float = 0.05,
                 ref_filter_hz: float = 5.0, bus_limit_v: float | None = None) -> None:
        if mode not in HCI_MODES:
            raise ControllerConfigError(f"HCI mode must be one of {HCI_MODES}, got {mode!r}")
        if decoupling not in DECOUPLING:
            raise ControllerConfigError(
                f"HCI decoupling must be one of {DECOUPLING}, got {decoupling!r}")
        if coupling_input not in ("estimate", "measured"):
            raise ControllerConfigError(
                f"HCI coupling_input must be 'estimate' or 'measured', got {coupling_input!r}")
        for name, v in (("loop_period_s", loop_period_s), ("fade_s", fade_s),
                        ("ref_filter_hz", ref_filter_hz)):
            if not (math.isfinite(v) and v > 0):
                raise ControllerConfigError(f"HCI {name} must be > 0, got {v!r}")
        if not (math.isfinite(enable_rpm) and enable_rpm >= 0):
            raise ControllerConfigError(f"HCI enable_rpm must be >= 0, got {enable_rpm!r}")
        self.motor, self.harmonics, self.gains = motor, harmonics, gains
        self.dt = float(loop_period_s)
        self.mode, self.decoupling = mode, decoupling
        self.coupling_input = coupling_input
        self.emf_feedforward = bool(emf_feedforward)
        # electrical speed thresholds [rad/s]
        self._w_on = enable_rpm * math.pi / 30.0 * motor.pole_pairs
        self._w_off = 0.9 * self._w_on
        self._fade_step = self.dt / fade_s
        self._ref_alpha = 1.0 - math.exp(-2.0 * math.pi * ref_filter_hz * self.dt)
        if bus_limit_v is not None and not (math.isfinite(bus_limit_v) and bus_limit_v > 0):
            raise ControllerConfigError(f"HCI bus_limit_v must be > 0 V, got {bus_limit_v!r}")
        self.bus_limit_v = bus_limit_v
        self.reset()

    # -- model --
    def model_voltage(self, eps5: complex, eps7: complex,
                      omega_e: float) -> tuple[complex, complex]:
        """``Z_h(eps)``: frame voltages of the regulator's impedance model [V]."""
        r = self.gains.r_model_ohm
        x5, x7 = cross_coupling(eps5, eps7, omega_e, self.motor, self.decoupling)
        return r * eps5 + x5, r * eps7 + x7

    # -- state --
    def reset(self, harmonic_v=None, *, omega_e_rad_s: float = 0.0,
              enabled: bool | None = None) -> None:
        """Clear the integrators, or preset them so the output equals ``harmonic_v``.

        Args:
            harmonic_v: ``(d5, q5, d7, q7)`` voltages applied now, for a bumpless restart [V].
            omega_e_rad_s: electrical speed now (the impedance model depends on it) [rad/s].
            enabled: start enabled (fade 1) or disabled (fade 0); default: enabled iff a
                non-zero ``harmonic_v`` is given.
        """
        if harmonic_v is None:
            v = (0.0, 0.0, 0.0, 0.0)
        else:
            v = tuple(float(x) for x in harmonic_v)
            if len(v) != 4 or not all(math.isfinite(x) for x in v):
                raise ControllerConfigError(
                    f"harmonic_v must be 4 finite voltages (d5, q5, d7, q7), got {harmonic_v!r}")
        self._z5 = self._z7 = 0j
        if any(v):
            # solve Z_h(z) (+ EMF) = v for the integrator states (4x4 real, linear)
            w = float(omega_e_rad_s)
            cols = []
            for k in range(4):
                unit = [0.0] * 4
                unit[k] = 1.0
                u5, u7 = self.model_voltage(complex(unit[0], unit[1]), complex(unit[2], unit[3]),
                                            w)
                cols.append([u5.real, u5.imag, u7.real, u7.imag])
            rhs = np.array(v)
            if self.emf_feedforward:
                m5, m7 = harmonic_emf(w, self.harmonics)
                rhs = rhs - np.array([m5.real, m5.imag, m7.real, m7.imag])
            z = np.linalg.solve(np.array(cols).T, rhs)
            self._z5, self._z7 = complex(z[0], z[1]), complex(z[2], z[3])
        on = any(v) if enabled is None else bool(enabled)
        self._enabled = on
        self._fade = 1.0 if on else 0.0
        self._i0 = None            # filtered fundamental (i_d, i_q) for ripple references
        self._ref5 = 0j
        self._ref7 = 0j

    @property
    def references(self) -> tuple[complex, complex]:
        """Current frame references ``(I5*, I7*)`` [A]."""
        return self._ref5, self._ref7

    @property
    def enabled(self) -> bool:
        """Whether the regulator is enabled (speed above the threshold)."""
        return self._enabled

    def _update_refs(self, i_dq) -> None:
        if i_dq is not None:
            i_d, i_q = float(i_dq[0]), float(i_dq[1])
            if self._i0 is None:
                self._i0 = [i_d, i_q]
            else:
                a = self._ref_alpha
                self._i0[0] += a * (i_d - self._i0[0])
                self._i0[1] += a * (i_q - self._i0[1])
        if self.mode != "ripple":
            self._ref5 = self._ref7 = 0j
        elif self._i0 is not None:
            self._ref5, self._ref7 = ripple_references(self._i0[0], self._i0[1], self.motor,
                                                       self.harmonics)

    def voltage_limit(self, omega_e_rad_s: float) -> float:
        """The current limit on ``|u5| + |u7|`` [V] (module docstring)."""
        if self.bus_limit_v is None or self._i0 is None:
            return self.gains.voltage_limit_v
        m = self.motor
        i_d, i_q = self._i0
        w = omega_e_rad_s
        u_d = m.rs_ohm * i_d - w * m.lq_h * i_q
        u_q = m.rs_ohm * i_q + w * (m.ld_h * i_d + m.psi_f_wb)
        return max(0.0, self.bus_limit_v - math.sqrt(u_d * u_d + u_q * u_q))

    def _output(self, e5, e7, z5, z7, r5, r7, i5, i7, w):
        g = self.gains
        k = g.prop_ratio
        eps5, eps7 = r5 + k * e5 + z5, r7 + k * e7 + z7
        if self.coupling_input == "estimate":
            u5, u7 = self.model_voltage(eps5, eps7, w)
        else:
            x5, x7 = cross_coupling(i5, i7, w, self.motor, self.decoupling)
            u5, u7 = g.r_model_ohm * eps5 + x5, g.r_model_ohm * eps7 + x7
        u5, u7 = u5 + g.kp_l_v_per_a * e5, u7 + g.kp_l_v_per_a * e7
        if self.emf_feedforward:
            m5, m7 = harmonic_emf(w, self.harmonics)
            u5, u7 = u5 + m5, u7 + m7
        return u5, u7

    def step(self, harmonic_current, omega_e_rad_s: float, i_dq=None) -> HciOutput:
        """One loop period.

        Args:
            harmonic_current: measured ``(d5, q5, d7, q7)`` frame currents [A].
            omega_e_rad_s: electrical speed [rad/s].
            i_dq: fundamental ``(i_d, i_q)`` [A] (used by ``ripple``; the last value is kept).

        Returns:
            The voltage command and flags.
        """
        hc = harmonic_current.tolist() if isinstance(harmonic_current, np.ndarray) \
            else harmonic_current
        i5 = complex(hc[0], hc[1])
        i7 = complex(hc[2], hc[3])
        w = float(omega_e_rad_s)
        aw = abs(w)
        if self._enabled and aw < self._w_off:
            self._enabled = False
        elif not self._enabled and aw >= self._w_on:
            self._enabled = True
        self._update_refs(i_dq)
        r5, r7 = self._ref5, self._ref7
        refs = (r5.real, r5.imag, r7.real, r7.imag)
        if self._enabled:
            self._fade = min(1.0, self._fade + self._fade_step)
        else:
            self._fade = max(0.0, self._fade - self._fade_step)
            if self._fade == 0.0:
                self._z5 = self._z7 = 0j
                return HciOutput((0.0, 0.0, 0.0, 0.0), False, False, refs)
        e5, e7 = r5 - i5, r7 - i7
        if self._enabled:
            kdt = self.gains.integral_rate_rad_s * self.dt
            n5, n7 = self._z5 + kdt * e5, self._z7 + kdt * e7
        else:                       # fading out: hold the integrators
            n5, n7 = self._z5, self._z7
        u5, u7 = self._output(e5, e7, n5, n7, r5, r7, i5, i7, w)
        lim = self.voltage_limit(w)
        mag = abs(u5) + abs(u7)
        saturated = mag > lim
        if saturated:
            # anti-windup: integrate only up to the limit (the output is affine in the
            # integrator and |u5| + |u7| convex, so interpolate between the old and new value)
            o5, o7 = self._output(e5, e7, self._z5, self._z7, r5, r7, i5, i7, w)
            m0 = abs(o5) + abs(o7)
            if m0 < lim:
                lam = (lim - m0) / (mag - m0)
                n5 = self._z5 + lam * (n5 - self._z5)
                n7 = self._z7 + lam * (n7 - self._z7)
                u5, u7 = self._output(e5, e7, n5, n7, r5, r7, i5, i7, w)
            elif m0 < mag:
                n5, n7, u5, u7 = self._z5, self._z7, o5, o7
            mag = abs(u5) + abs(u7)
            if mag > lim:
                scale = lim / mag
                u5, u7 = u5 * scale, u7 * scale
        self._z5, self._z7 = n5, n7
        f = self._fade
        return HciOutput((f * u5.real, f * u5.imag, f * u7.real, f * u7.imag), saturated, True,
                         refs)

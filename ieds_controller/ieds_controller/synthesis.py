"""Gain synthesis of the PD-HCI controller: pure functions of the plant parameters.

Nothing here keeps state; call again when the parameters change and the gains follow.

PD pole placement (paper Section 3.2, docs/architecture.md, *Controller*)
-----------------------------------------------------------
Plant (2-DOF reduction, motor torque -> wheel angular acceleration):
``G(s) = (b1 s + b0)/(s^2 + a1 s + a0)`` with ``a1 = 2 xi wn``, ``a0 = wn^2``.
Controller: ``e = T_target - Gain w_v'``, ``T_ref = T_target + (Kp + Kd s) e``.
With ``w_v' = G T_ref`` the closed loop from T_target to w_v' is ``G (1 + C)/(1 + Gain C G)``:

    num = Kd b1 s^2 + ((1 + Kp) b1 + Kd b0) s + (1 + Kp) b0
    den = (1 + Gain Kd b1) s^2 + (a1 + Gain (Kp b1 + Kd b0)) s + (a0 + Gain Kp b0)

Matching the normalised ``den`` to ``s^2 + 2 zeta w s + w^2`` gives two linear equations:

    Gain b1 Kp + Gain (b0 - 2 zeta w b1) Kd = 2 zeta w - a1
    Gain b0 Kp - Gain w^2 b1 Kd            = w^2 - a0

solved exactly (:func:`synthesize_pd_coeffs`). Default target: zeta = 1 at w = wn of the plant,
so the closed loop keeps the plant's frequency scale and becomes critically damped (the paper's
``s^2 + 120.41 s + 3628.4``; its sentence about (s + 5.51)^2 contradicts its own gains).
With the derivative on the measurement only (``derivative_on="measurement"``, no Kd kick on
T_target steps) ``den`` is the same and ``num = (1 + Kp)(b1 s + b0)``.

HCI regulator design (harmonic frames)
--------------------------------------
Each harmonic frame is, for the supervisory loop, ``i_h/u_h = 1/(Z_h + L_h s)`` followed by the
extraction low-pass filter ``wf/(s + wf)`` and a transport delay of 1.5 loop periods (one period
of computation/hold plus half a period of zero-order hold). ``Z_h = R_h + X_h(w_e)`` is the
static frame impedance: ``L_h = (Ld + Lq)/2`` (the saliency part averages out, or couples the
5th and 7th frames, see :mod:`ieds_controller.hci`); ``X_h`` = the speed-dependent cross-coupling
(``-j5 w_e L_h`` in dq5, ``+j7 w_e L_h`` in dq7, plus the saliency coupling);
``R_h = Rs + R_inner``, where ``R_inner`` is the inverter current loop's proportional gain as
seen by the harmonic currents: the plant's dq PI (``Kp = a L``, ``a = 2 pi f_bw``) acts on every
current it measures and its integral part is negligible at 6 f_e, so it looks like a resistance
``a L_h`` (default; set ``inner_loop_resistance_ohm = 0`` for an inverter whose fundamental loop
does not see the harmonics).

The regulator is a complex-vector PI: it integrates the current error into a current-like
estimate and applies the impedance model to it, ``u_h = Z_h(i* + k e + z) + k_L e``,
``z' = w_c e``. The cross-coupling thus acts on the regulator's own (noise-free, lag-free)
state, not on the filtered measured currents -- feeding the measured currents through the
reactance (the literal reading of the paper's Fig. 11) makes the loop unstable behind a 50 Hz
extraction filter (``test_hci.py`` shows it). With ``Z_h`` right, the loop is
``(k + w_c/s) wf/(s + wf)`` (electrical pole fast) and ``k = w_c/wf`` cancels the filter pole,
leaving an integrator of crossover ``w_c = 2 pi f_c``. If ``R_h/L_h < wf`` (slow electrical
pole) ``k = 0`` and ``k_L = w_c L_h`` places the zero on the electrical pole instead.

Default f_c = 5 Hz (PM ~85 deg, GM > 20 dB on the model; converges in ~0.15 s). It is chosen
for robustness against what the supervisory loop cannot know about the inverter: in the dq-level
test bench (``test_hci.py``: dq PI at 10 kHz with one sample of delay, 1st- or 2nd-order 50 Hz
extraction, 1500/3000 rpm) it converges whether the inverter loop sees the harmonic currents or
not and with either decoupling; at 10 Hz the combination "inverter loop blind to harmonics +
2nd-order extraction filter" goes unstable.

Speed (driver) loop
-------------------
PI ``T_target = Kp_w (w_ref - w_fb) + Ki_w int(...)`` on the rigid-body (centre-of-inertia) speed
in motor units ``w_fb = (Ime w_m + (Ive/ig) w_wheel)/J``, ``J = Ime + Ive/ig^2``. The shaft
torque cancels in ``J dw_fb/dt = T_m - T_L/ig`` exactly, so the torsional mode is unobservable
from ``w_fb``: the driver loop neither damps nor destabilises it (a motor-speed loop of the same
bandwidth would act as a large motor-side damper; a wheel-speed loop sees the resonance peak at
-180 deg). Plant: ``P(s) = T_ref/T_target (s) / (J s)``, with the PD loop's
``T_ref/T_target = (1 + C)/(1 + Gain C G)`` when PD is on (1 otherwise). Design: PI zero at
``integral_ratio w_c`` and ``|PI P|(j w_c) = 1``; phase and gain margins are evaluated on the
same model with 1.5 loop periods of delay.
"""
from __future__ import annotations

import cmath
import math
from dataclasses import dataclass

import numpy as np

from ieds_controller.errors import SynthesisError
from ieds_plant.params import PlantParams
from ieds_plant.reduction import PAPER_TF_TABLE5, Reduction2Dof

__all__ = [
    "ClosedLoop",
    "HciGains",
    "PAPER_PD",
    "PAPER_TF_TABLE5",
    "PdGains",
    "SpeedPiGains",
    "analysis_summary",
    "closed_loop",
    "closed_loop_poles",
    "closed_loop_tf",
    "loop_margins",
    "pd_dc_gain",
    "rigid_body_inertia",
    "rigid_body_weights",
    "synthesize_hci",
    "synthesize_pd",
    "synthesize_pd_coeffs",
    "synthesize_speed_pi",
    "SPEED_FEEDBACKS",
    "speed_feedback_row",
    "speed_loop_poles",
    "torque_ref_over_target",
    "two_dof_discrete",
    "two_dof_speed_response",
    "two_dof_state_space",
]

#: The paper's gains and final closed-loop denominator s² + 120.41 s + 3628.4.
PAPER_PD = {"Kp": 1.51, "Kd": 0.46, "Gain": 1.5, "den": (1.0, 120.41, 3628.4)}
#: Transport delay of the supervisory loop in loop periods (compute/hold + half a ZOH period).
LOOP_DELAY_PERIODS = 1.5


def _positive(name: str, value: float) -> None:
    if not (isinstance(value, (int, float)) and math.isfinite(value) and value > 0):
        raise SynthesisError(f"{name} must be a positive finite number, got {value!r}")


def _finite(name: str, value: float) -> None:
    if not (isinstance(value, (int, float)) and math.isfinite(value)):
        raise SynthesisError(f"{name} must be a finite number, got {value!r}")


# ---- PD pole placement --------------------------------------------------------------------------
@dataclass(frozen=True)
class PdGains:
    """PD pole-placement gains.

    Attributes:
        kp: proportional gain Kp [-] (e is a torque-like signal: T_target - Gain w_v').
        kd: derivative gain Kd [s].
        gain: feedback gain ``Gain`` on the wheel angular acceleration [N·m per rad/s²].
        zeta: target damping ratio [-].
        omega: target natural frequency [rad/s].
    """

    kp: float
    kd: float
    gain: float
    zeta: float
    omega: float

    def __post_init__(self) -> None:
        for name in ("kp", "kd"):
            _finite(f"PdGains.{name}", getattr(self, name))
        for name in ("gain", "zeta", "omega"):
            _positive(f"PdGains.{name}", getattr(self, name))

    @property
    def target_den(self) -> tuple[float, float, float]:
        """Target characteristic polynomial ``(1, 2 zeta omega, omega^2)``."""
        return 1.0, 2.0 * self.zeta * self.omega, self.omega**2

    def target_poles(self) -> list[complex]:
        """Roots of :attr:`target_den`."""
        return _quad_roots(*self.target_den)


def _quad_roots(a: float, b: float, c: float) -> list[complex]:
    disc = cmath.sqrt(b * b - 4.0 * a * c)
    r1, r2 = (-b + disc) / (2 * a), (-b - disc) / (2 * a)
    return sorted([complex(r1), complex(r2)], key=lambda z: (z.real, z.imag))


def synthesize_pd_coeffs(b1: float, b0: float, a1: float, a0: float, *, gain: float = 1.5,
                         zeta: float = 1.0, omega_rad_s: float | None = None) -> PdGains:
    """PD gains for the plant ``(b1 s + b0)/(s^2 + a1 s + a0)`` (see the module docstring).

    Args:
        b1, b0: numerator coefficients [rad/s² per N·m, times s and 1].
        a1, a0: denominator coefficients 2 xi wn [1/s] and wn² [1/s²].
        gain: feedback gain on the wheel acceleration (the paper's Gain = 1.5).
        zeta: target damping ratio.
        omega_rad_s: target natural frequency [rad/s]; ``None``: the plant's wn = sqrt(a0).

    Returns:
        The gains; the closed-loop denominator equals the target exactly (up to rounding).

    Raises:
        SynthesisError: non-positive inputs, a singular system, or a solution that makes the
            leading coefficient ``1 + Gain Kd b1`` non-positive (improper closed loop).
    """
    for name, v in (("b0", b0), ("a0", a0), ("gain", gain), ("zeta", zeta)):
        _positive(name, v)
    for name, v in (("b1", b1), ("a1", a1)):
        _finite(name, v)
        if v < 0:
            raise SynthesisError(f"{name} must be >= 0, got {v!r}")
    w = math.sqrt(a0) if omega_rad_s is None else omega_rad_s
    _positive("omega_rad_s", w)
    m = np.array([[gain * b1, gain * (b0 - 2.0 * zeta * w * b1)],
                  [gain * b0, -gain * w * w * b1]])
    rhs = np.array([2.0 * zeta * w - a1, w * w - a0])
    det = float(np.linalg.det(m))
    if abs(det) < 1e-12 * max(1.0, float(np.abs(m).max()) ** 2):
        raise SynthesisError(
            f"PD synthesis is singular for b1={b1!r}, b0={b0!r}, target zeta={zeta!r}, "
            f"omega={w!r} rad/s (det = {det:.3g})")
    kp, kd = (float(v) for v in np.linalg.solve(m, rhs))
    lead = 1.0 + gain * kd * b1
    if lead <= 0:
        raise SynthesisError(
            f"PD synthesis gives Kd = {kd:.4g} s, leading coefficient 1 + Gain Kd b1 = {lead:.3g}"
            f" <= 0 for target zeta={zeta!r}, omega={w!r} rad/s: choose a larger omega/zeta")
    return PdGains(kp=kp, kd=kd, gain=float(gain), zeta=float(zeta), omega=float(w))


def synthesize_pd(red: Reduction2Dof, gain: float = 1.5, zeta: float = 1.0,
                  omega_rad_s: float | None = None) -> PdGains:
    """PD gains for a 2-DOF reduction (Table 5 or :func:`ieds_plant.reduction.reduce_2dof`).

    Args:
        red: the reduced plant (b1, b0, 2 xi wn, wn²).
        gain: feedback gain on the wheel acceleration.
        zeta: target damping ratio.
        omega_rad_s: target natural frequency [rad/s]; ``None``: the plant's wn.
    """
    return synthesize_pd_coeffs(red.b1, red.b0, red.two_xi_wn, red.wn2, gain=gain, zeta=zeta,
                                omega_rad_s=omega_rad_s)


def _coeffs(plant: Reduction2Dof | dict) -> tuple[float, float, float, float]:
    if isinstance(plant, Reduction2Dof):
        return plant.b1, plant.b0, plant.two_xi_wn, plant.wn2
    return float(plant["b1"]), float(plant["b0"]), float(plant["a1"]), float(plant["a0"])


def closed_loop_tf(plant: Reduction2Dof | dict, gains: PdGains, *,
                   derivative_on: str = "error") -> tuple[np.ndarray, np.ndarray]:
    """Closed loop wheel acceleration / T_target, normalised so ``den[0] = 1``.

    Args:
        plant: a reduction or a mapping with ``b1, b0, a1, a0``.
        gains: PD gains.
        derivative_on: ``"error"`` (the paper's ``(Kp + Kd s) e``) or ``"measurement"``.

    Returns:
        ``(num, den)`` coefficient arrays, highest power first (length 3 each).
    """
    b1, b0, a1, a0 = _coeffs(plant)
    kp, kd, g = gains.kp, gains.kd, gains.gain
    den = np.array([1.0 + g * kd * b1, a1 + g * (kp * b1 + kd * b0), a0 + g * kp * b0])
    if derivative_on == "error":
        num = np.array([kd * b1, (1.0 + kp) * b1 + kd * b0, (1.0 + kp) * b0])
    elif derivative_on in ("measurement", "feedback"):   # from T_target's feed-forward part
        num = np.array([0.0, (1.0 + kp) * b1, (1.0 + kp) * b0])
    else:
        raise SynthesisError(f"derivative_on must be 'error', 'feedback' or 'measurement', "
                             f"got {derivative_on!r}")
    return num / den[0], den / den[0]


def closed_loop(plant: Reduction2Dof | dict, gains: PdGains, *,
                derivative_on: str = "error") -> ClosedLoop:
    """Closed loop wheel acceleration / T_target with its poles (unpacks as ``num, den``)."""
    num, den = closed_loop_tf(plant, gains, derivative_on=derivative_on)
    return ClosedLoop(num=tuple(float(v) for v in num), den=tuple(float(v) for v in den),
                      poles=tuple(_quad_roots(*den)))


def closed_loop_poles(plant: Reduction2Dof | dict, gains: PdGains) -> list[complex]:
    """Poles of :func:`closed_loop_tf` (sorted by real, then imaginary part)."""
    return list(closed_loop(plant, gains).poles)


@dataclass(frozen=True)
class ClosedLoop:
    """A closed-loop transfer function ``num/den`` (highest power first) and its poles."""

    num: tuple[float, ...]
    den: tuple[float, ...]
    poles: tuple[complex, ...]

    def __iter__(self):
        """Unpack as ``num, den``."""
        return iter((np.array(self.num), np.array(self.den)))


def pd_dc_gain(gains: PdGains | None) -> float:
    """Static T_ref / T_target at constant speed (w_v' = 0, e' = 0): ``1 + Kp`` (1 without PD)."""
    return 1.0 if gains is None else 1.0 + gains.kp


def torque_ref_over_target(plant: Reduction2Dof | dict, gains: PdGains | None, s: complex, *,
                           derivative_on: str = "error", deriv_tau_s: float = 0.0) -> complex:
    """Frequency response T_ref / T_target of the PD loop at complex frequency ``s``.

    ``(1 + C)/(1 + Gain C G)`` (derivative on error) or ``(1 + Kp)/(1 + Gain C G)`` (the speed
    PI's path when the derivative acts on the measurement only), with
    ``C = Kp + Kd s/(tau s + 1)``.
    """
    if gains is None:
        return 1.0 + 0j
    b1, b0, a1, a0 = _coeffs(plant)
    g = (b1 * s + b0) / (s * s + a1 * s + a0)
    c = gains.kp + gains.kd * s / (deriv_tau_s * s + 1.0)
    # speed-PI path: "feedback" differentiates the PI output like "error"
    top = 1.0 + c if derivative_on in ("error", "feedback") else 1.0 + gains.kp
    return top / (1.0 + gains.gain * c * g)


# ---- loop margins -------------------------------------------------------------------------------
def loop_margins(loop, w_lo: float, w_hi: float, n: int = 20000) -> dict[str, float]:
    """Crossover, phase margin and gain margin of an open loop ``loop(w) -> complex``.

    Evaluated on a logarithmic grid from ``w_lo`` to ``w_hi`` [rad/s]; the first gain crossover
    and the phase crossings of -180 deg (unwrapped) above it are used.

    Returns:
        ``{"crossover_rad_s", "phase_margin_deg", "gain_margin_db"}`` (gain margin inf if the
        phase never reaches -180 deg in the range).
    """
    w = np.logspace(math.log10(w_lo), math.log10(w_hi), n)
    try:
        lw = np.asarray(loop(w), dtype=complex)         # vectorised loop functions
        if lw.shape != w.shape:
            raise TypeError
    except (TypeError, ValueError):
        lw = np.array([loop(x) for x in w], dtype=complex)
    mag = np.abs(lw)
    ph = np.unwrap(np.angle(lw))
    below = np.nonzero(mag < 1.0)[0]
    if below.size == 0 or below[0] == 0:
        raise SynthesisError(f"no gain crossover between {w_lo:g} and {w_hi:g} rad/s")
    k = int(below[0])
    wc = float(w[k])
    pm = math.degrees(float(ph[k])) + 180.0
    # bring the phase margin into (-180, 180]
    pm = (pm + 180.0) % 360.0 - 180.0
    gm = math.inf
    ph_deg = np.degrees(ph) - math.degrees(float(ph[k])) + (pm - 180.0)
    cross = np.nonzero((ph_deg[k:-1] > -180.0) & (ph_deg[k + 1:] <= -180.0))[0]
    if cross.size:
        j = k + int(cross[0])
        gm = -20.0 * math.log10(float(mag[j]))
    return {"crossover_rad_s": wc, "phase_margin_deg": pm, "gain_margin_db": gm}


# ---- HCI ----------------------------------------------------------------------------------------
@dataclass(frozen=True)
class HciGains:
    """Harmonic-frame regulator gains (same for the 5th and 7th frames; see :mod:`.hci`).

    The regulator is ``u_h = Z_h(eps) + kp_l e``, ``eps = i* + prop_ratio e + z``,
    ``z' = integral_rate e``, with ``Z_h`` the frame impedance model (``r_model_ohm`` plus the
    speed-dependent cross-coupling). At standstill this is a PI with
    ``Kp = r_model prop_ratio + kp_l`` [V/A] and ``Ki = r_model integral_rate`` [V/(A s)].

    Attributes:
        integral_rate_rad_s: integrator rate w_c of the current estimate [1/s].
        prop_ratio: proportional part of the current estimate, w_c/w_f or 0 [-].
        kp_l_v_per_a: inductive proportional gain w_c L_h or 0 [V/A].
        r_model_ohm: frame resistance of the model R_h = Rs + R_inner [ohm].
        l_model_h: frame inductance L_h = (Ld + Lq)/2 [H].
        lpf_hz: extraction low-pass filter cut-off assumed [Hz].
        bandwidth_hz: design crossover f_c [Hz].
        crossover_hz: predicted crossover at standstill frame model, with delay [Hz].
        phase_margin_deg: predicted phase margin of that loop [deg].
        voltage_limit_v: limit on |u5| + |u7| [V].
    """

    integral_rate_rad_s: float
    prop_ratio: float
    kp_l_v_per_a: float
    r_model_ohm: float
    l_model_h: float
    lpf_hz: float
    bandwidth_hz: float
    crossover_hz: float
    phase_margin_deg: float
    voltage_limit_v: float

    def __post_init__(self) -> None:
        for name in ("integral_rate_rad_s", "prop_ratio", "kp_l_v_per_a", "r_model_ohm",
                     "l_model_h", "lpf_hz", "bandwidth_hz", "voltage_limit_v"):
            v = getattr(self, name)
            if not (isinstance(v, (int, float)) and math.isfinite(v) and v >= 0):
                raise SynthesisError(f"HciGains.{name} must be finite and >= 0, got {v!r}")

    @property
    def kp_v_per_a(self) -> float:
        """Equivalent proportional gain at standstill [V/A]."""
        return self.r_model_ohm * self.prop_ratio + self.kp_l_v_per_a

    @property
    def ki_v_per_as(self) -> float:
        """Equivalent integral gain at standstill [V/(A s)]."""
        return self.r_model_ohm * self.integral_rate_rad_s


def synthesize_hci(params: PlantParams, *, bandwidth_hz: float = 5.0,
                   loop_period_s: float = 1e-3, inner_loop_resistance_ohm: float | None = None,
                   lpf_hz: float | None = None, lpf_order: int = 1,
                   voltage_limit_v: float | None = None) -> HciGains:
    """Design the harmonic-frame regulator (module docstring) from motor and inverter data.

    Args:
        params: plant parameters (motor Rs, Ld, Lq; inverter bandwidth, LPF, Vdc, margin).
        bandwidth_hz: design crossover of the harmonic current loops [Hz].
        loop_period_s: supervisory loop period [s] (delay model 1.5 periods).
        inner_loop_resistance_ohm: R_inner; ``None``: ``2 pi f_bw (Ld + Lq)/2`` of the inverter
            current loop.
        lpf_hz: extraction filter cut-off; ``None``: ``params.inverter.harmonic_lpf_hz``.
        lpf_order: extraction filter as 1 or 2 cascaded first-order stages at ``lpf_hz`` (the
            plant uses 2), for the margins.
        voltage_limit_v: limit on |u5| + |u7|; ``None``: the voltage headroom the fundamental
            leaves, ``(1 - voltage_margin) Vdc/sqrt(3)``.
    """
    _positive("bandwidth_hz", bandwidth_hz)
    _positive("loop_period_s", loop_period_s)
    m, inv = params.motor, params.inverter
    l_h = 0.5 * (m.ld_h + m.lq_h)
    r_inner = 2.0 * math.pi * inv.bandwidth_hz * l_h if inner_loop_resistance_ohm is None \
        else float(inner_loop_resistance_ohm)
    if not (math.isfinite(r_inner) and r_inner >= 0):
        raise SynthesisError(f"inner_loop_resistance_ohm must be >= 0, got {r_inner!r}")
    r_h = m.rs_ohm + r_inner
    f_lpf = inv.harmonic_lpf_hz if lpf_hz is None else float(lpf_hz)
    _positive("lpf_hz", f_lpf)
    if lpf_order not in (1, 2):
        raise SynthesisError(f"lpf_order must be 1 or 2, got {lpf_order!r}")
    wf = 2.0 * math.pi * f_lpf
    wc = 2.0 * math.pi * bandwidth_hz
    if r_h / l_h > wf:           # zero on the filter pole
        kpr, kpl = wc / wf, 0.0
    else:                        # zero on the electrical pole
        kpr, kpl = 0.0, wc * l_h
    td = LOOP_DELAY_PERIODS * loop_period_s

    def loop(w: float) -> complex:
        s = 1j * w
        c = r_h * (kpr + wc / s) + kpl
        filt = (wf / (s + wf)) ** lpf_order
        return c / (r_h + l_h * s) * filt * np.exp(-s * td)

    mg = loop_margins(loop, 1e-2, math.pi / loop_period_s)
    vlim = ((1.0 - inv.voltage_margin) * inv.v_dc_v / math.sqrt(3.0)
            if voltage_limit_v is None else float(voltage_limit_v))
    return HciGains(integral_rate_rad_s=wc, prop_ratio=kpr, kp_l_v_per_a=kpl, r_model_ohm=r_h,
                    l_model_h=l_h, lpf_hz=f_lpf, bandwidth_hz=float(bandwidth_hz),
                    crossover_hz=mg["crossover_rad_s"] / (2 * math.pi),
                    phase_margin_deg=mg["phase_margin_deg"], voltage_limit_v=vlim)


# ---- speed loop ---------------------------------------------------------------------------------
def rigid_body_inertia(red: Reduction2Dof) -> float:
    """Total inertia in motor units ``J = Ime + Ive/ig^2`` [kg·m²]."""
    return red.Ime + red.Ive / red.ig**2


def rigid_body_weights(red: Reduction2Dof) -> tuple[float, float]:
    """Weights ``(w_m, w_w)`` of ``w_fb = w_m omega_m + w_w omega_wheel`` (motor units).

    ``w_m = Ime/J``, ``w_w = Ive/(ig J)``; ``w_m + w_w/ig = 1`` (a rigid rotation, w_v = w_m/ig,
    reads the motor speed) and the torsional mode, ``Ime w_m + (Ive/ig) w_v = 0``, reads 0.
    """
    j = rigid_body_inertia(red)
    return red.Ime / j, red.Ive / (red.ig * j)


@dataclass(frozen=True)
class SpeedPiGains:
    """Speed (driver) PI gains.

    Attributes:
        kp_nms_per_rad: proportional gain [N·m per rad/s].
        ki_nm_per_rad: integral gain [N·m per rad].
        bandwidth_hz: design crossover [Hz].
        inertia_kgm2: rigid-body inertia J in motor units [kg·m²].
        phase_margin_deg: phase margin on the 2-DOF model with delay [deg].
        gain_margin_db: gain margin [dB] (inf if none).
    """

    kp_nms_per_rad: float
    ki_nm_per_rad: float
    bandwidth_hz: float
    inertia_kgm2: float
    phase_margin_deg: float
    gain_margin_db: float

    def __post_init__(self) -> None:
        for name in ("kp_nms_per_rad", "ki_nm_per_rad", "bandwidth_hz", "inertia_kgm2"):
            v = getattr(self, name)
            if not (math.isfinite(v) and v >= 0):
                raise SynthesisError(f"SpeedPiGains.{name} must be finite and >= 0, got {v!r}")


SPEED_FEEDBACKS = ("rigid_body", "motor", "wheel")


def two_dof_state_space(red: Reduction2Dof) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """State space of the 2-DOF model (paper eq. 24): ``x = [w_m, w_v, theta]``.

    ``x' = A x + B T_m + E T_L``; theta = shaft twist on the vehicle side (w_m/ig - w_v).

    Returns:
        ``(A (3, 3), B (3,), E (3,))``.
    """
    ig, ce, ke, im, iv = red.ig, red.ce, red.ke, red.Ime, red.Ive
    a = np.array([[-ce / (im * ig**2), ce / (im * ig), -ke / (im * ig)],
                  [ce / (iv * ig), -ce / iv, ke / iv],
                  [1.0 / ig, -1.0, 0.0]])
    return a, np.array([1.0 / im, 0.0, 0.0]), np.array([0.0, -1.0 / iv, 0.0])


def two_dof_discrete(red: Reduction2Dof, dt_s: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Exact zero-order-hold discretisation of :func:`two_dof_state_space`.

    Returns:
        ``(Ad (3, 3), Bd (3,), Ed (3,))`` with ``x[k+1] = Ad x[k] + Bd T_m[k] + Ed T_L[k]``.
    """
    import scipy.linalg  # here, not at the top: 0.35 s of every controller node start-up

    a, b, e = two_dof_state_space(red)
    big = np.zeros((5, 5))
    big[:3, :3] = a
    big[:3, 3] = b
    big[:3, 4] = e
    m = scipy.linalg.expm(big * dt_s)
    return m[:3, :3], m[:3, 3], m[:3, 4]


def speed_feedback_row(red: Reduction2Dof, feedback: str) -> np.ndarray:
    """Output row C (3,) of the speed feedback in motor units for :func:`two_dof_state_space`."""
    if feedback == "rigid_body":
        wm, ww = rigid_body_weights(red)
        return np.array([wm, ww, 0.0])
    if feedback == "motor":
        return np.array([1.0, 0.0, 0.0])
    if feedback == "wheel":
        return np.array([0.0, red.ig, 0.0])
    raise SynthesisError(f"speed feedback must be one of {SPEED_FEEDBACKS}, got {feedback!r}")


def two_dof_speed_response(red: Reduction2Dof, s):
    """``(w_m/T_m, w_v/T_m)`` of the 2-DOF model at complex frequency ``s`` (arrays allowed).

    With the shaft torque ``T_s = (ke + ce s)/s (w_m/ig - w_v)``: ``Ime s w_m = T_m - T_s/ig``,
    ``Ive s w_v = T_s``.
    """
    s = np.asarray(s, dtype=complex)
    k = (red.ke + red.ce * s) / s
    d = 1.0 + k / (red.Ime * s * red.ig**2) + k / (red.Ive * s)
    ts = k / (red.Ime * s * red.ig * d)             # T_s / T_m
    return (1.0 - ts / red.ig) / (red.Ime * s), ts / (red.Ive * s)


def _speed_plant(red: Reduction2Dof, feedback: str):
    c = speed_feedback_row(red, feedback)

    def resp(s):
        wm, wv = two_dof_speed_response(red, s)
        return c[0] * wm + c[1] * wv
    return resp


def synthesize_speed_pi(red: Reduction2Dof, pd: PdGains | None = None, *,
                        bandwidth_hz: float = 1.0, integral_ratio: float = 0.25,
                        loop_period_s: float = 1e-3, derivative_on: str = "error",
                        deriv_cutoff_hz: float | None = None,
                        feedback: str = "rigid_body",
                        feedback_filter_hz: float = 0.0) -> SpeedPiGains:
    """Speed PI (module docstring): PI zero at ``integral_ratio w_c``, ``|PI P|(j w_c) = 1``.

    Args:
        red: 2-DOF reduction (inertias, ratio; b1, b0 for the PD loop).
        pd: PD gains when PD is active (changes T_ref/T_target), else ``None``.
        bandwidth_hz: crossover [Hz].
        integral_ratio: PI zero / crossover.
        loop_period_s: loop period for the delay model [s].
        derivative_on: PD derivative placement (``"error"`` or ``"measurement"``).
        deriv_cutoff_hz: PD derivative filter cut-off for the margins (``None``: ideal).
        feedback: ``"rigid_body"`` (default), ``"motor"`` or ``"wheel"`` speed.
        feedback_filter_hz: second-order Butterworth on the feedback (0: none), for the margins.

    Returns:
        Gains and the margins of the loop with the 2-DOF model (torsional mode included).
    """
    _positive("bandwidth_hz", bandwidth_hz)
    _positive("integral_ratio", integral_ratio)
    j = rigid_body_inertia(red)
    wc = 2.0 * math.pi * bandwidth_hz
    td = LOOP_DELAY_PERIODS * loop_period_s
    mech = _speed_plant(red, feedback)
    tau = 0.0 if deriv_cutoff_hz is None else 1.0 / (2.0 * math.pi * deriv_cutoff_hz)

    wfb = 2.0 * math.pi * feedback_filter_hz

    def plant(w: float) -> complex:
        s = 1j * w
        filt = 1.0 if wfb <= 0 else wfb * wfb / (s * s + math.sqrt(2.0) * wfb * s + wfb * wfb)
        return (torque_ref_over_target(red, pd, s, derivative_on=derivative_on,
                                       deriv_tau_s=tau) * mech(s) * filt * np.exp(-s * td))

    wi = integral_ratio * wc
    # rigid-body magnitude at w_c (the torsional mode must not set the gain)
    rigid = abs(torque_ref_over_target(red, pd, 1j * wc, derivative_on=derivative_on,
                                       deriv_tau_s=tau)) / (j * wc)
    kp = 1.0 / (rigid * abs(1.0 + wi / (1j * wc)))
    ki = kp * wi
    mg = loop_margins(lambda w: (kp + ki / (1j * w)) * plant(w), 1e-3, math.pi / loop_period_s)
    return SpeedPiGains(kp_nms_per_rad=kp, ki_nm_per_rad=ki, bandwidth_hz=float(bandwidth_hz),
                        inertia_kgm2=j, phase_margin_deg=mg["phase_margin_deg"],
                        gain_margin_db=mg["gain_margin_db"])


def speed_loop_poles(red: Reduction2Dof, gains: SpeedPiGains,
                     feedback: str = "rigid_body") -> list[complex]:
    """Closed-loop poles of the speed PI on the 2-DOF model without PD (ideal, continuous).

    States ``[w_m, w_v, theta, I]``; shows what the driver loop alone does to the torsional
    mode (rigid-body feedback: the mode's poles stay the plant's own).
    """
    a, b, _ = two_dof_state_space(red)
    c = speed_feedback_row(red, feedback)
    kp, ki = gains.kp_nms_per_rad, gains.ki_nm_per_rad
    acl = np.zeros((4, 4))
    acl[:3, :3] = a - kp * np.outer(b, c)
    acl[:3, 3] = b
    acl[3, :3] = -ki * c
    return sorted((complex(v) for v in np.linalg.eigvals(acl)), key=lambda z: (z.real, z.imag))


# ---- summary for `ieds analyze` -----------------------------------------------------------------
def _pole_list(poles) -> list[list[float]]:
    return [[float(p.real), float(p.imag)] for p in poles]


def analysis_summary(params: PlantParams | None = None, *, gain: float = 1.5, zeta: float = 1.0,
                     omega_rad_s: float | None = None) -> dict:
    """JSON-ready PD synthesis results for ``ieds analyze --json``.

    Keys: ``pd_gains_table5`` (``Kp``, ``Kd``, ``Gain``), ``closed_loop_poles_table5`` (list of
    [re, im]), the same for the paper's printed rounded transfer function
    (``*_paper_tf``), the paper's own gains, and, when ``params`` is given, for our reductions
    (``*_ours_tooth`` with ig = i1 i2, ``*_ours_kinematic`` with the base-radius ratio).
    """
    out: dict = {}
    cases: list[tuple[str, Reduction2Dof | dict]] = [("table5", Reduction2Dof.table5()),
                                                     ("paper_tf", dict(PAPER_TF_TABLE5))]
    if params is not None:
        from ieds_plant.reduction import reduce_2dof

        cases += [("ours_tooth", reduce_2dof(params, use_tooth_ratio=True)),
                  ("ours_kinematic", reduce_2dof(params, use_tooth_ratio=False))]
    for name, plant in cases:
        b1, b0, a1, a0 = _coeffs(plant)
        g = synthesize_pd_coeffs(b1, b0, a1, a0, gain=gain, zeta=zeta, omega_rad_s=omega_rad_s)
        cl = closed_loop(plant, g)
        out[f"pd_gains_{name}"] = {"Kp": g.kp, "Kd": g.kd, "Gain": g.gain, "zeta": g.zeta,
                                   "omega_rad_s": g.omega}
        out[f"closed_loop_poles_{name}"] = _pole_list(cl.poles)
        out[f"closed_loop_tf_{name}"] = {"num": list(cl.num), "den": list(cl.den)}
    paper = PdGains(kp=PAPER_PD["Kp"], kd=PAPER_PD["Kd"], gain=PAPER_PD["Gain"], zeta=1.0,
                    omega=math.sqrt(PAPER_TF_TABLE5["a0"]))
    cl = closed_loop(dict(PAPER_TF_TABLE5), paper)
    out["pd_gains_paper"] = {"Kp": paper.kp, "Kd": paper.kd, "Gain": paper.gain}
    out["closed_loop_poles_paper_gains"] = _pole_list(cl.poles)
    out["closed_loop_den_paper_printed"] = list(PAPER_PD["den"])
    return out

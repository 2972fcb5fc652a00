"""Reference-frame transforms of the drive: abc <-> alpha-beta <-> dq <-> dq5 / dq7, and filters.

Pure functions, no state. Two flavours of every transform:

* numpy versions (``clarke``, ``park``, ``dq_to_harmonic`` ...): take scalars or arrays of any
  matching shape (broadcasting) and return a tuple of arrays;
* scalar versions (``*_scalar``, ``lpf*_step``, ``lpf*_alpha``/``lpf2_coeffs``): positional float
  arguments, ``math`` only, no calls to other Python functions, return floats or tuples of
  floats -- so ``numba.njit`` compiles each one unchanged (the plant core wraps them; tested).

Conventions (docs/model.md, docs/architecture.md; the plant and the controller use exactly these):

* **Clarke, amplitude-invariant**: ``alpha = (2 a - b - c)/3``, ``beta = (b - c)/sqrt(3)``, zero
  sequence ``(a + b + c)/3``. A balanced set of amplitude A gives a vector of length A.
* **Park**: theta_e = electrical angle of the d axis from phase a. As complex numbers
  ``x_dq = exp(-j theta_e) x_ab``, i.e. ``x_dq = R(-theta_e) x_ab`` with
  ``R(phi) = [[cos phi, -sin phi], [sin phi, cos phi]]``:
  ``d = alpha cos(theta_e) + beta sin(theta_e)``, ``q = -alpha sin(theta_e) + beta cos(theta_e)``.
* **Harmonic frames**: the dq5 frame is turned by ``phi5 = -6 theta_e`` relative to dq (so it
  turns at -5 omega_e relative to the stator), the dq7 frame by ``phi7 = +6 theta_e`` (turns at
  +7 omega_e). A dq vector appears in frame h as ``x_h = R(-phi_h) x_dq``:
  ``x_5 = R(+6 theta_e) x_dq``, ``x_7 = R(-6 theta_e) x_dq``; back: ``x_dq = R(phi_h) x_h``.

Check (tested in ``test/test_frames.py``): a 5th-harmonic phase current set
``i_a = I5 cos(5 theta_e + th5)``, ``i_b = I5 cos(5 (theta_e - 2 pi/3) + th5)``, ... is a negative
sequence: in alpha-beta ``I5 exp(-j(5 theta_e + th5))``, in dq ``I5 exp(-j(6 theta_e + th5))``,
in dq5 the constant ``I5 exp(-j th5)`` = (I5 cos th5, -I5 sin th5). The 7th,
``i_a = I7 cos(7 theta_e + th7)`` (positive sequence), is ``I7 exp(+j(6 theta_e + th7))`` in dq and
the constant (I7 cos th7, I7 sin th7) in dq7. Each harmonic appears in the other one's frame at
12 omega_e, and the fundamental (DC in dq) at 6 omega_e in both: the extraction low-pass filter
must reject those.

Extraction filter (documented numbers, see :func:`lpf1_gain` / :func:`lpf2_gain`): at 3000 rpm
(f_e = 200 Hz, P_n = 4) the unwanted components are at 6 f_e = 1200 Hz (fundamental) and
12 f_e = 2400 Hz (the other harmonic). A first-order LPF at 50 Hz passes 4.2 % and 2.1 % of them;
a second-order Butterworth at 50 Hz passes 0.17 % and 0.043 %. Sampling the filtered frame
currents at the 1 kHz loop rate aliases what passes (1200 Hz -> 200 Hz; at 2500 rpm 6 f_e = 1 kHz
aliases to DC), so the second-order filter is the recommended default for the plant.
"""
from __future__ import annotations

import math

import numpy as np

SQRT3 = math.sqrt(3.0)
TWO_PI_3 = 2.0 * math.pi / 3.0

__all__ = [
    "HARMONIC_ORDERS",
    "abc_to_dq",
    "abc_to_dq_scalar",
    "clarke",
    "clarke_scalar",
    "dq_to_abc",
    "dq_to_abc_scalar",
    "dq_to_dq57",
    "dq_to_dq57_scalar",
    "dq_to_harmonic",
    "dq_to_harmonic_scalar",
    "dq57_to_dq",
    "dq57_to_dq_scalar",
    "harmonic_frame_angle",
    "harmonic_to_dq",
    "harmonic_to_dq_scalar",
    "inv_clarke",
    "inv_clarke_scalar",
    "inv_park",
    "inv_park_scalar",
    "lpf1_alpha",
    "lpf1_filter",
    "lpf1_gain",
    "lpf1_step",
    "lpf2_coeffs",
    "lpf2_filter",
    "lpf2_gain",
    "lpf2_step",
    "park",
    "park_scalar",
    "rotate",
    "rotate_scalar",
]

#: Harmonic frames used by the HCI and the multiple of theta_e by which each is turned from dq.
HARMONIC_ORDERS = {5: -6, 7: 6}


# ---- numpy versions ---------------------------------------------------------------------------
def clarke(a, b, c):
    """Amplitude-invariant Clarke transform.

    Args:
        a, b, c: phase quantities (scalars or broadcastable arrays).

    Returns:
        ``(alpha, beta, zero)``, same shape as the broadcast inputs.
    """
    a, b, c = np.asarray(a, float), np.asarray(b, float), np.asarray(c, float)
    return (2.0 * a - b - c) / 3.0, (b - c) / SQRT3, (a + b + c) / 3.0


def inv_clarke(alpha, beta, zero=0.0):
    """Inverse amplitude-invariant Clarke transform.

    Returns:
        ``(a, b, c)``: ``a = alpha + z``, ``b = -alpha/2 + sqrt(3)/2 beta + z``,
        ``c = -alpha/2 - sqrt(3)/2 beta + z``.
    """
    alpha, beta, zero = np.asarray(alpha, float), np.asarray(beta, float), np.asarray(zero, float)
    half = 0.5 * SQRT3 * beta
    return alpha + zero, -0.5 * alpha + half + zero, -0.5 * alpha - half + zero


def rotate(x, y, phi):
    """Rotate the vector (x, y) by the angle phi [rad]: ``R(phi) (x, y)``."""
    cs, sn = np.cos(phi), np.sin(phi)
    x, y = np.asarray(x, float), np.asarray(y, float)
    return cs * x - sn * y, sn * x + cs * y


def park(alpha, beta, theta_e):
    """alpha-beta -> dq: ``(d, q) = R(-theta_e) (alpha, beta)``; theta_e [rad]."""
    return rotate(alpha, beta, -np.asarray(theta_e, float))


def inv_park(d, q, theta_e):
    """dq -> alpha-beta: ``(alpha, beta) = R(theta_e) (d, q)``; theta_e [rad]."""
    return rotate(d, q, theta_e)


def abc_to_dq(a, b, c, theta_e):
    """Phase quantities -> ``(d, q, zero)`` (amplitude-invariant)."""
    alpha, beta, zero = clarke(a, b, c)
    d, q = park(alpha, beta, theta_e)
    return d, q, zero


def dq_to_abc(d, q, theta_e, zero=0.0):
    """dq (+ zero sequence) -> ``(a, b, c)``."""
    alpha, beta = inv_park(d, q, theta_e)
    return inv_clarke(alpha, beta, zero)


def harmonic_frame_angle(theta_e, order: int):
    """Angle phi_h of the harmonic frame relative to dq [rad]: -6 theta_e (5th), +6 theta_e (7th).

    Any order not a multiple of 3 is accepted: ``phi_h = (s h - 1) theta_e`` with s = +1 for a
    positive-sequence order (h = 1, 7, 13, ...) and s = -1 for a negative one (5, 11, ...).

    Raises:
        ValueError: order < 1 or a multiple of 3 (zero sequence: no dq frame).
    """
    if order < 1 or order % 3 == 0:
        raise ValueError(f"harmonic order must be >= 1 and not a multiple of 3, got {order!r}")
    sign = 1 if order % 3 == 1 else -1
    return (sign * order - 1) * np.asarray(theta_e, float)


def dq_to_harmonic(d, q, theta_e, order: int):
    """dq -> frame of harmonic ``order``: ``x_h = R(-phi_h) x_dq``."""
    return rotate(d, q, -harmonic_frame_angle(theta_e, order))


def harmonic_to_dq(dh, qh, theta_e, order: int):
    """Frame of harmonic ``order`` -> dq: ``x_dq = R(phi_h) x_h``."""
    return rotate(dh, qh, harmonic_frame_angle(theta_e, order))


def dq_to_dq57(d, q, theta_e):
    """dq -> ``(d5, q5, d7, q7)``: the same dq vector seen in the dq5 and dq7 frames."""
    d5, q5 = dq_to_harmonic(d, q, theta_e, 5)
    d7, q7 = dq_to_harmonic(d, q, theta_e, 7)
    return d5, q5, d7, q7


def dq57_to_dq(d5, q5, d7, q7, theta_e):
    """Sum of a dq5-frame and a dq7-frame vector, expressed in dq: ``R(phi5) x5 + R(phi7) x7``."""
    a_d, a_q = harmonic_to_dq(d5, q5, theta_e, 5)
    b_d, b_q = harmonic_to_dq(d7, q7, theta_e, 7)
    return a_d + b_d, a_q + b_q


# ---- scalar versions (math only, numba-friendly) ----------------------------------------------
def clarke_scalar(a: float, b: float, c: float) -> tuple[float, float, float]:
    """Scalar :func:`clarke`: ``(alpha, beta, zero)``."""
    return (2.0 * a - b - c) / 3.0, (b - c) / SQRT3, (a + b + c) / 3.0


def inv_clarke_scalar(alpha: float, beta: float, zero: float) -> tuple[float, float, float]:
    """Scalar :func:`inv_clarke`: ``(a, b, c)``."""
    half = 0.5 * SQRT3 * beta
    return alpha + zero, -0.5 * alpha + half + zero, -0.5 * alpha - half + zero


def rotate_scalar(x: float, y: float, phi: float) -> tuple[float, float]:
    """Scalar :func:`rotate`: ``R(phi) (x, y)``."""
    cs = math.cos(phi)
    sn = math.sin(phi)
    return cs * x - sn * y, sn * x + cs * y


def park_scalar(alpha: float, beta: float, theta_e: float) -> tuple[float, float]:
    """Scalar :func:`park`: ``(d, q)``."""
    cs = math.cos(theta_e)
    sn = math.sin(theta_e)
    return cs * alpha + sn * beta, -sn * alpha + cs * beta


def inv_park_scalar(d: float, q: float, theta_e: float) -> tuple[float, float]:
    """Scalar :func:`inv_park`: ``(alpha, beta)``."""
    cs = math.cos(theta_e)
    sn = math.sin(theta_e)
    return cs * d - sn * q, sn * d + cs * q


def abc_to_dq_scalar(a: float, b: float, c: float, theta_e: float) -> tuple[float, float, float]:
    """Scalar :func:`abc_to_dq`: ``(d, q, zero)``."""
    alpha = (2.0 * a - b - c) / 3.0
    beta = (b - c) / SQRT3
    cs = math.cos(theta_e)
    sn = math.sin(theta_e)
    return cs * alpha + sn * beta, -sn * alpha + cs * beta, (a + b + c) / 3.0


def dq_to_abc_scalar(d: float, q: float, theta_e: float,
                     zero: float) -> tuple[float, float, float]:
    """Scalar :func:`dq_to_abc`: ``(a, b, c)``."""
    cs = math.cos(theta_e)
    sn = math.sin(theta_e)
    alpha = cs * d - sn * q
    beta = sn * d + cs * q
    half = 0.5 * SQRT3 * beta
    return alpha + zero, -0.5 * alpha + half + zero, -0.5 * alpha - half + zero


def dq_to_harmonic_scalar(d: float, q: float, theta_e: float, k: float) -> tuple[float, float]:
    """Scalar dq -> harmonic frame turned by ``phi_h = k theta_e`` (k = -6: dq5, k = +6: dq7)."""
    cs = math.cos(k * theta_e)
    sn = math.sin(k * theta_e)
    return cs * d + sn * q, -sn * d + cs * q


def harmonic_to_dq_scalar(dh: float, qh: float, theta_e: float, k: float) -> tuple[float, float]:
    """Scalar harmonic frame (``phi_h = k theta_e``) -> dq."""
    cs = math.cos(k * theta_e)
    sn = math.sin(k * theta_e)
    return cs * dh - sn * qh, sn * dh + cs * qh


def dq_to_dq57_scalar(d: float, q: float, theta_e: float) -> tuple[float, float, float, float]:
    """Scalar :func:`dq_to_dq57`: ``(d5, q5, d7, q7)`` (one cos/sin pair for both frames)."""
    cs = math.cos(6.0 * theta_e)
    sn = math.sin(6.0 * theta_e)
    # dq5: R(+6 theta) x ; dq7: R(-6 theta) x
    return cs * d - sn * q, sn * d + cs * q, cs * d + sn * q, -sn * d + cs * q


def dq57_to_dq_scalar(d5: float, q5: float, d7: float, q7: float,
                      theta_e: float) -> tuple[float, float]:
    """Scalar :func:`dq57_to_dq`: ``R(-6 theta) x5 + R(+6 theta) x7``."""
    cs = math.cos(6.0 * theta_e)
    sn = math.sin(6.0 * theta_e)
    return (cs * d5 + sn * q5 + cs * d7 - sn * q7,
            -sn * d5 + cs * q5 + sn * d7 + cs * q7)


# ---- extraction low-pass filters ----------------------------------------------------------------
def lpf1_alpha(fc_hz: float, dt_s: float) -> float:
    """First-order LPF coefficient, step-invariant: ``alpha = 1 - exp(-2 pi fc dt)``.

    Use with :func:`lpf1_step`: ``y += alpha (x - y)``.
    """
    return 1.0 - math.exp(-2.0 * math.pi * fc_hz * dt_s)


def lpf1_step(y: float, x: float, alpha: float) -> float:
    """One step of the first-order LPF: returns ``y + alpha (x - y)``."""
    return y + alpha * (x - y)


def lpf1_gain(f_hz: float, fc_hz: float) -> float:
    """Amplitude gain of the continuous first-order LPF at f: ``1/sqrt(1 + (f/fc)^2)``."""
    return 1.0 / math.sqrt(1.0 + (f_hz / fc_hz) ** 2)


def lpf2_coeffs(fc_hz: float, dt_s: float, zeta: float = math.sqrt(0.5)
                ) -> tuple[float, float, float, float, float]:
    """Second-order LPF ``wc^2/(s^2 + 2 zeta wc s + wc^2)``, Tustin with pre-warping at fc.

    Returns:
        ``(b0, b1, b2, a1, a2)`` of ``y[k] = b0 x[k] + b1 x[k-1] + b2 x[k-2] - a1 y[k-1]
        - a2 y[k-2]`` (unit DC gain; zeta = 1/sqrt(2) is Butterworth).
    """
    w = 2.0 / dt_s * math.tan(math.pi * fc_hz * dt_s)   # pre-warped wc
    k = 2.0 / dt_s
    a0 = k * k + 2.0 * zeta * w * k + w * w
    b0 = w * w / a0
    return b0, 2.0 * b0, b0, 2.0 * (w * w - k * k) / a0, (k * k - 2.0 * zeta * w * k + w * w) / a0


def lpf2_step(x: float, x1: float, x2: float, y1: float, y2: float, b0: float, b1: float,
              b2: float, a1: float, a2: float) -> float:
    """One step of the biquad of :func:`lpf2_coeffs` (x1, x2, y1, y2: previous in/out)."""
    return b0 * x + b1 * x1 + b2 * x2 - a1 * y1 - a2 * y2


def lpf2_gain(f_hz: float, fc_hz: float, zeta: float = math.sqrt(0.5)) -> float:
    """Amplitude gain of the continuous second-order LPF at f."""
    r = f_hz / fc_hz
    return 1.0 / math.sqrt((1.0 - r * r) ** 2 + (2.0 * zeta * r) ** 2)


def lpf1_filter(x, fc_hz: float, dt_s: float, y0=None) -> np.ndarray:
    """Filter a signal (first axis = time) with the first-order LPF; ``y0``: initial state."""
    x = np.asarray(x, float)
    a = lpf1_alpha(fc_hz, dt_s)
    y = np.empty_like(x)
    state = np.zeros_like(x[0]) if y0 is None else np.asarray(y0, float) + 0.0 * x[0]
    for k in range(x.shape[0]):
        state = state + a * (x[k] - state)
        y[k] = state
    return y


def lpf2_filter(x, fc_hz: float, dt_s: float, zeta: float = math.sqrt(0.5),
                y0=None) -> np.ndarray:
    """Filter a sampled signal (first axis = time) with the biquad; starts at rest at ``y0``."""
    x = np.asarray(x, float)
    b0, b1, b2, a1, a2 = lpf2_coeffs(fc_hz, dt_s, zeta)
    init = np.zeros_like(x[0]) if y0 is None else np.asarray(y0, float) + 0.0 * x[0]
    x1 = x2 = init
    y1 = y2 = init
    y = np.empty_like(x)
    for k in range(x.shape[0]):
        yk = b0 * x[k] + b1 * x1 + b2 * x2 - a1 * y1 - a2 * y2
        x2, x1 = x1, x[k]
        y2, y1 = y1, yk
        y[k] = yk
    return y

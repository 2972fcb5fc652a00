"""Metrics of the paper's Section 4 (pure numpy, no ROS).

Section 4.1 (one run):

- fluctuation rate ``(max - min) / mean`` in percent (torque and speed ripple),
  :func:`fluctuation`;
- total harmonic distortion ``THD = sqrt(sum_{n>=2} P_n^2) / P_1`` (the standard definition; the
  paper's printed formula lost its root) and the harmonic amplitudes, by one FFT over the largest
  whole number of fundamental periods that fits the record, :func:`thd`;
- settling time after a load step, overshoot, peak acceleration.

Section 4.2 (two aligned signals): MAE, RMSE, maximum absolute error and R², :func:`error_metrics`.

Conventions. Signals are 1-D arrays; times are seconds. A *window* ``(t0, t1)`` keeps samples
with ``t0 <= t <= t1``. Errors raised on purpose are :class:`ieds_controller.errors.MetricsError`
and say what was wrong with which input.

Settling-time definition (chosen so it works for a signal that keeps oscillating after a step,
e.g. a lightly damped torsional mode riding on the half-shaft torque):

1. the *final value* is the mean of the signal over a final window (default: the last 20 % of the
   record after the event) -- the mean, not the last sample, so steady ripple does not bias it;
2. the *band* is either absolute (``band_abs``, in the signal's unit) or relative (``band_rel``)
   to a *scale*: ``"step"`` = |final value - initial value| (initial value = mean over a window
   before the event; default), or ``"final"`` = |final value| (the classic ±2 % of final value);
3. the settling time is the time from the event to the **last time the signal is outside the
   band** (i.e. the first sample after which it stays inside for the rest of the record). If the
   signal is still outside at the last sample, it has not settled: ``settled=False`` and
   ``time_s=inf``.

A steady ripple larger than the band never settles by this definition; choose the band above the
steady half peak-to-peak (the result reports ``steady_half_pp`` to make that visible).
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from ieds_controller.errors import MetricsError

__all__ = [
    "ErrorMetrics",
    "Fluctuation",
    "OvershootResult",
    "SettlingResult",
    "ThdResult",
    "error_metrics",
    "estimate_fundamental",
    "fluctuation",
    "fluctuation_rate",
    "harmonic_amplitudes",
    "overshoot",
    "peak_acceleration",
    "settling_time",
    "thd",
    "window",
]


def _as_1d(x: object, name: str) -> np.ndarray:
    arr = np.asarray(x, dtype=float)
    if arr.ndim != 1:
        raise MetricsError(f"{name} must be 1-D, got shape {arr.shape}")
    if arr.size == 0:
        raise MetricsError(f"{name} is empty")
    if not np.all(np.isfinite(arr)):
        bad = int(np.count_nonzero(~np.isfinite(arr)))
        raise MetricsError(f"{name} has {bad} non-finite samples")
    return arr


def window(
    t: object, x: object, t0: float | None, t1: float | None
) -> tuple[np.ndarray, np.ndarray]:
    """Return ``(t, x)`` restricted to ``t0 <= t <= t1`` (``None`` = open end).

    Raises :class:`MetricsError` if the window holds no sample.
    """
    t = np.asarray(t, dtype=float)
    x = np.asarray(x, dtype=float)
    if t.shape != x.shape:
        raise MetricsError(f"time and signal shapes differ: {t.shape} vs {x.shape}")
    mask = np.ones(t.shape, dtype=bool)
    if t0 is not None:
        mask &= t >= t0
    if t1 is not None:
        mask &= t <= t1
    if not mask.any():
        span = f"{t[0]:.6g}..{t[-1]:.6g} s" if t.size else "empty"
        raise MetricsError(f"window {t0}..{t1} s holds no sample (signal spans {span})")
    return t[mask], x[mask]


# --- Section 4.1: fluctuation rate --------------------------------------------------------------


@dataclass(frozen=True)
class Fluctuation:
    """Ripple of a signal over a window: ``rate_pct = (max - min) / mean * 100``."""

    rate_pct: float
    peak_to_peak: float
    mean: float
    max: float
    min: float
    n: int


def fluctuation(x: object) -> Fluctuation:
    """Fluctuation rate of ``x`` (the paper's T_rip and n_rip): ``(max - min) / mean`` in %.

    The mean must be non-zero; a negative mean (e.g. a reversed torque) gives a negative rate, so
    the sign is not hidden. Raises :class:`MetricsError` on an empty signal or a zero mean.
    """
    arr = _as_1d(x, "signal")
    mean = float(arr.mean())
    xmax, xmin = float(arr.max()), float(arr.min())
    if mean == 0.0:
        raise MetricsError("fluctuation rate undefined: the signal's mean is 0")
    pp = xmax - xmin
    return Fluctuation(100.0 * pp / mean, pp, mean, xmax, xmin, int(arr.size))


def fluctuation_rate(x: object) -> float:
    """``(max - min) / mean`` of ``x`` in percent."""
    return fluctuation(x).rate_pct


# --- Section 4.1: THD ---------------------------------------------------------------------------


@dataclass(frozen=True)
class ThdResult:
    """THD of a waveform.

    ``thd_pct`` = sqrt(sum_{n=2..n_max} P_n^2) / P_1 * 100; ``harmonics`` maps the order n (2..)
    to P_n / P_1 in percent; ``fundamental_amp`` is P_1 (peak amplitude, the signal's unit).
    ``n_periods`` whole periods over ``n_samples`` samples were analysed (``window_s`` long).
    """

    thd_pct: float
    fundamental_amp: float
    harmonics: dict[int, float] = field(default_factory=dict)
    f1_hz: float = 0.0
    n_periods: int = 0
    n_samples: int = 0
    window_s: float = 0.0

    def harmonic_pct(self, order: int) -> float:
        """P_order / P_1 in percent (0 if the order was beyond Nyquist or n_max)."""
        return self.harmonics.get(order, 0.0)


def _whole_period_samples(n_avail: int, dt_s: float, f1_hz: float) -> tuple[int, int]:
    """(periods, samples): the largest whole number of periods that fits ``n_avail`` samples."""
    samples_per_period = 1.0 / (f1_hz * dt_s)
    periods = int(math.floor(n_avail / samples_per_period + 1e-9))
    while periods >= 1:
        n = int(round(periods * samples_per_period))
        if n <= n_avail:
            return periods, n
        periods -= 1
    raise MetricsError(
        f"record of {n_avail} samples x {dt_s:.6g} s = {n_avail * dt_s:.6g} s is shorter than one "
        f"period of the fundamental ({1.0 / f1_hz:.6g} s at {f1_hz:.6g} Hz)"
    )


def harmonic_amplitudes(
    signal: object, dt_s: float, f1_hz: float, n_max: int = 40
) -> tuple[np.ndarray, int, int]:
    """Peak amplitudes of orders 0..n_max by one FFT over whole fundamental periods.

    Returns ``(amps, periods, samples)``; ``amps[n]`` is the amplitude of order n (``amps[0]`` is
    the DC value), NaN for orders above Nyquist. The window is the *first* ``samples`` samples,
    the largest whole number of periods that fits; order n then falls on FFT bin ``n * periods``
    (exactly when a period is a whole number of samples, else the nearest bin).
    """
    x = _as_1d(signal, "signal")
    if not (dt_s > 0 and math.isfinite(dt_s)):
        raise MetricsError(f"sample period must be > 0, got {dt_s!r}")
    if not (f1_hz > 0 and math.isfinite(f1_hz)):
        raise MetricsError(f"fundamental frequency must be > 0, got {f1_hz!r}")
    if n_max < 1:
        raise MetricsError(f"n_max must be >= 1, got {n_max}")
    periods, n = _whole_period_samples(x.size, dt_s, f1_hz)
    spec = np.fft.rfft(x[:n])
    amps = np.full(n_max + 1, np.nan)
    df = 1.0 / (n * dt_s)
    for order in range(n_max + 1):
        k = int(round(order * f1_hz / df))
        if k >= spec.size or (order > 0 and order * f1_hz >= 0.5 / dt_s):
            continue
        scale = 1.0 / n if k == 0 or (n % 2 == 0 and k == n // 2) else 2.0 / n
        amps[order] = abs(spec[k]) * scale
    return amps, periods, n


def thd(signal: object, dt_s: float, f1_hz: float, n_max: int = 40) -> ThdResult:
    """THD (standard definition) and harmonic amplitudes of ``signal`` sampled every ``dt_s``.

    The FFT runs over the largest whole number of periods of ``f1_hz`` that fits the record (so
    there is no leakage when a period is a whole number of samples); orders 2..n_max below Nyquist
    count. Raises :class:`MetricsError` if the record is shorter than one period or the
    fundamental is zero.
    """
    amps, periods, n = harmonic_amplitudes(signal, dt_s, f1_hz, n_max)
    p1 = float(amps[1])
    if not p1 > 0:
        raise MetricsError(f"fundamental amplitude at {f1_hz:.6g} Hz is 0: THD undefined")
    harmonics = {
        order: float(100.0 * amps[order] / p1)
        for order in range(2, n_max + 1)
        if np.isfinite(amps[order])
    }
    total = math.sqrt(sum((v / 100.0) ** 2 for v in harmonics.values()))
    return ThdResult(100.0 * total, p1, harmonics, f1_hz, periods, n, n * dt_s)


def estimate_fundamental(signal: object, dt_s: float, f_min_hz: float = 0.0) -> float:
    """Frequency [Hz] of the largest spectral peak above ``f_min_hz`` (Hann window, 8x zero
    padding, parabolic interpolation of the log magnitude). For THD when the electrical
    frequency is not recorded; accurate to a small fraction of 1/(record length)."""
    x = _as_1d(signal, "signal")
    if x.size < 8:
        raise MetricsError(f"need >= 8 samples to estimate a frequency, got {x.size}")
    xw = (x - x.mean()) * np.hanning(x.size)
    nfft = 1 << int(math.ceil(math.log2(x.size * 8)))
    mag = np.abs(np.fft.rfft(xw, nfft))
    freqs = np.fft.rfftfreq(nfft, dt_s)
    mag[freqs < f_min_hz] = 0.0
    mag[0] = 0.0
    k = int(np.argmax(mag))
    if k == 0 or mag[k] == 0.0:
        raise MetricsError("signal has no spectral peak (constant?)")
    if 0 < k < mag.size - 1 and mag[k - 1] > 0 and mag[k + 1] > 0:
        a, b, c = np.log(mag[k - 1]), np.log(mag[k]), np.log(mag[k + 1])
        den = a - 2 * b + c
        delta = 0.5 * (a - c) / den if den != 0 else 0.0
    else:
        delta = 0.0
    return float((k + delta) * (freqs[1] - freqs[0]))


# --- Section 4.1: step response -----------------------------------------------------------------


@dataclass(frozen=True)
class SettlingResult:
    """Settling of a signal after an event (see the module docstring for the definition)."""

    time_s: float  # from the event to the last exit from the band; inf if not settled
    settled: bool
    final_value: float
    initial_value: float
    band: float  # half-width of the band, signal units
    t_last_exit_s: float  # absolute time of the last sample outside the band (event if none)
    steady_half_pp: float  # half peak-to-peak in the final window (ripple the band must exceed)


def _post_event(
    t: np.ndarray, x: np.ndarray, t_event: float, final_window_s: float | None
) -> tuple[np.ndarray, np.ndarray, np.ndarray, float]:
    after = t >= t_event
    if not after.any():
        raise MetricsError(f"no sample at or after the event time {t_event:.6g} s")
    ta, xa = t[after], x[after]
    span = ta[-1] - t_event
    fw = 0.2 * span if final_window_s is None else float(final_window_s)
    if fw <= 0 and final_window_s is not None:
        raise MetricsError(f"final window must be > 0 s, got {final_window_s}")
    final_mask = ta >= ta[-1] - fw
    final = float(xa[final_mask].mean())
    return ta, xa, final_mask, final


def _pre_event_value(
    t: np.ndarray, x: np.ndarray, t_event: float, pre_window_s: float | None
) -> float:
    before = t < t_event
    if pre_window_s is not None:
        before &= t >= t_event - pre_window_s
    if not before.any():
        raise MetricsError(
            f"no sample before the event at {t_event:.6g} s to take the initial value from "
            "(give band_abs, or reference='final')"
        )
    return float(x[before].mean())


def settling_time(
    t: object,
    x: object,
    t_event: float,
    *,
    band_abs: float | None = None,
    band_rel: float = 0.02,
    reference: str = "step",
    final_window_s: float | None = None,
    pre_window_s: float | None = None,
) -> SettlingResult:
    """Settling time of ``x(t)`` after an event at ``t_event`` (module docstring: definition).

    ``band_abs`` (signal units) wins over ``band_rel``; ``band_rel`` multiplies the step size
    (``reference="step"``, default ±2 % of |final - initial|) or |final| (``reference="final"``).
    ``pre_window_s`` limits the samples before the event used for the initial value (default:
    all of them); ``final_window_s`` is the length of the final window (default 20 % of the
    record after the event).
    """
    ta_all = _as_1d(t, "time")
    xa_all = _as_1d(x, "signal")
    if ta_all.shape != xa_all.shape:
        raise MetricsError(f"time and signal shapes differ: {ta_all.shape} vs {xa_all.shape}")
    ta, xa, final_mask, final = _post_event(ta_all, xa_all, t_event, final_window_s)
    need_initial = band_abs is None and reference == "step"
    try:
        initial = _pre_event_value(ta_all, xa_all, t_event, pre_window_s)
    except MetricsError:
        if need_initial:
            raise
        initial = float("nan")
    if band_abs is not None:
        band = float(band_abs)
    elif reference == "step":
        band = band_rel * abs(final - initial)
    elif reference == "final":
        band = band_rel * abs(final)
    else:
        raise MetricsError(f"reference must be 'step' or 'final', got {reference!r}")
    if not band > 0:
        raise MetricsError(
            f"settling band is {band:.6g} (reference {reference!r}, final {final:.6g}, initial "
            f"{initial:.6g}): the step is zero; give band_abs"
        )
    steady = xa[final_mask]
    half_pp = 0.5 * float(steady.max() - steady.min())
    outside = np.abs(xa - final) > band
    if not outside.any():
        return SettlingResult(0.0, True, final, initial, band, float(t_event), half_pp)
    last = int(np.flatnonzero(outside)[-1])
    if last == xa.size - 1:
        return SettlingResult(math.inf, False, final, initial, band, float(ta[last]), half_pp)
    # it re-enters the band between sample `last` and `last + 1`: interpolate the crossing
    x0, x1 = xa[last] - final, xa[last + 1] - final
    edge = band if x0 > 0 else -band
    frac = (x0 - edge) / (x0 - x1) if x0 != x1 else 0.0
    t_cross = float(ta[last] + np.clip(frac, 0.0, 1.0) * (ta[last + 1] - ta[last]))
    return SettlingResult(t_cross - t_event, True, final, initial, band, float(ta[last]), half_pp)


@dataclass(frozen=True)
class OvershootResult:
    """Overshoot beyond the final value in the direction of the step."""

    pct: float  # amount / |final - initial| * 100 (0 if the signal never passes the final value)
    amount: float  # signal units
    t_peak_s: float
    initial_value: float
    final_value: float


def overshoot(
    t: object,
    x: object,
    t_event: float,
    *,
    initial: float | None = None,
    final: float | None = None,
    pre_window_s: float | None = None,
    final_window_s: float | None = None,
) -> OvershootResult:
    """Overshoot of a step response: the largest excursion past the final value, in the
    direction of the step, as a percentage of the step size. Initial/final values default to the
    means before the event and over the final window (as :func:`settling_time`)."""
    ta_all = _as_1d(t, "time")
    xa_all = _as_1d(x, "signal")
    if ta_all.shape != xa_all.shape:
        raise MetricsError(f"time and signal shapes differ: {ta_all.shape} vs {xa_all.shape}")
    ta, xa, _, fin = _post_event(ta_all, xa_all, t_event, final_window_s)
    fin = fin if final is None else float(final)
    ini = _pre_event_value(ta_all, xa_all, t_event, pre_window_s) if initial is None else initial
    step = fin - ini
    if step == 0:
        raise MetricsError("overshoot undefined: the step (final - initial) is 0")
    excess = (xa - fin) * np.sign(step)
    k = int(np.argmax(excess))
    amount = max(0.0, float(excess[k]))
    return OvershootResult(100.0 * amount / abs(step), amount, float(ta[k]), float(ini), fin)


def peak_acceleration(
    t: object, v: object, *, smooth_s: float = 0.0, t0: float | None = None,
    t1: float | None = None,
) -> float:
    """Largest |dv/dt| of a velocity signal (central differences, ``np.gradient``).

    ``smooth_s`` > 0 first applies a centred moving average of that length (odd number of
    samples), which a noisy measured speed needs; the window ``t0..t1`` is applied after
    differentiation so the edges use real neighbours.
    """
    ta = _as_1d(t, "time")
    va = _as_1d(v, "velocity")
    if ta.size < 3:
        raise MetricsError(f"need >= 3 samples to differentiate, got {ta.size}")
    if np.any(np.diff(ta) <= 0):
        raise MetricsError("time must be strictly increasing")
    if smooth_s > 0:
        dt = float(np.median(np.diff(ta)))
        k = max(1, int(round(smooth_s / dt)) | 1)
        if k > 1:
            pad = k // 2
            vp = np.pad(va, pad, mode="edge")
            va = np.convolve(vp, np.ones(k) / k, mode="valid")
    acc = np.gradient(va, ta)
    _, accw = window(ta, acc, t0, t1)
    return float(np.max(np.abs(accw)))


# --- Section 4.2: agreement of two aligned signals ----------------------------------------------


@dataclass(frozen=True)
class ErrorMetrics:
    """Agreement of ``y`` with the reference ``ref`` on the same samples.

    ``r2 = 1 - SS_res / SS_tot`` with SS_tot about the reference's mean (the coefficient of
    determination of y as a predictor of ref). A constant reference gives r2 = 1 if the errors are
    all zero, else NaN (undefined).
    """

    mae: float
    rmse: float
    max_error: float
    r2: float
    n: int
    mean_error: float  # mean of (y - ref): a steady offset shows here

    def as_dict(self) -> dict[str, float]:
        return {
            "mae": self.mae,
            "rmse": self.rmse,
            "max_error": self.max_error,
            "r2": self.r2,
            "n": self.n,
            "mean_error": self.mean_error,
        }


def error_metrics(ref: object, y: object) -> ErrorMetrics:
    """MAE, RMSE, maximum absolute error and R² of ``y`` against ``ref`` (same length)."""
    a = _as_1d(ref, "reference")
    b = _as_1d(y, "signal")
    if a.shape != b.shape:
        raise MetricsError(f"signals differ in length: {a.size} vs {b.size}")
    e = b - a
    ss_res = float(np.dot(e, e))
    d = a - a.mean()
    ss_tot = float(np.dot(d, d))
    if ss_tot > 0:
        r2 = 1.0 - ss_res / ss_tot
    else:
        r2 = 1.0 if ss_res == 0 else float("nan")
    ae = np.abs(e)
    return ErrorMetrics(
        mae=float(ae.mean()),
        rmse=math.sqrt(ss_res / a.size),
        max_error=float(ae.max()),
        r2=r2,
        n=int(a.size),
        mean_error=float(e.mean()),
    )

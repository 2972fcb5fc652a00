"""Metrics against independent formulas on synthetic signals."""
from __future__ import annotations

import math
import statistics

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from ieds_controller.errors import MetricsError
from ieds_controller.metrics import (
    error_metrics,
    estimate_fundamental,
    fluctuation,
    fluctuation_rate,
    overshoot,
    peak_acceleration,
    settling_time,
    thd,
    window,
)


def _lstsq_amplitudes(x: np.ndarray, dt: float, f1: float, orders: list[int]) -> dict[int, float]:
    """Independent amplitudes: least-squares fit of sin/cos at exact n*f1 over the record."""
    t = np.arange(x.size) * dt
    cols = [np.ones_like(t)]
    for n in orders:
        cols += [np.cos(2 * np.pi * n * f1 * t), np.sin(2 * np.pi * n * f1 * t)]
    coef, *_ = np.linalg.lstsq(np.column_stack(cols), x, rcond=None)
    return {n: math.hypot(coef[1 + 2 * i], coef[2 + 2 * i]) for i, n in enumerate(orders)}


# --- fluctuation ---------------------------------------------------------------------------------


def test_fluctuation_of_sine_on_offset_is_2a_over_mean():
    # 50 Hz at 20 kHz: 400 samples per period, the peaks fall on samples 100 and 300
    t = np.arange(4000) / 20000.0
    x = 379.56 + 5.9 * np.sin(2 * np.pi * 50 * t)
    f = fluctuation(x)
    assert f.peak_to_peak == pytest.approx(11.8, rel=1e-9)
    assert f.mean == pytest.approx(379.56, rel=1e-9)
    assert f.rate_pct == pytest.approx(100 * 11.8 / 379.56, rel=1e-9)
    assert fluctuation_rate(x) == f.rate_pct


def test_fluctuation_rejects_zero_mean_and_empty():
    with pytest.raises(MetricsError, match="mean is 0"):
        fluctuation([-1.0, 1.0])
    with pytest.raises(MetricsError, match="empty"):
        fluctuation([])


def test_window_selects_inclusive_range_and_reports_empty():
    t = np.arange(10.0)
    tw, xw = window(t, 2 * t, 2.0, 4.0)
    assert list(tw) == [2.0, 3.0, 4.0] and list(xw) == [4.0, 6.0, 8.0]
    with pytest.raises(MetricsError, match="holds no sample"):
        window(t, t, 20.0, 30.0)


# --- THD -----------------------------------------------------------------------------------------


def test_thd_of_paper_like_current_matches_formula():
    dt, f1 = 1 / 20000.0, 200.0  # 100 samples per period
    t = np.arange(int(0.05 / dt)) * dt
    a1, h5, h7 = 100.0, 0.0828, 0.0168
    x = (
        a1 * np.sin(2 * np.pi * f1 * t + 0.3)
        + h5 * a1 * np.sin(2 * np.pi * 5 * f1 * t - 1.0)
        + h7 * a1 * np.sin(2 * np.pi * 7 * f1 * t + 2.0)
        + 3.0  # DC must not count
    )
    r = thd(x, dt, f1)
    assert r.n_periods == 10 and r.n_samples == 1000
    assert r.fundamental_amp == pytest.approx(a1, rel=1e-9)
    assert r.harmonic_pct(5) == pytest.approx(8.28, rel=1e-9)
    assert r.harmonic_pct(7) == pytest.approx(1.68, rel=1e-9)
    assert r.thd_pct == pytest.approx(100 * math.hypot(h5, h7), rel=1e-9)
    assert r.harmonic_pct(3) == pytest.approx(0.0, abs=1e-9)


def test_thd_window_is_largest_whole_number_of_periods():
    dt, f1 = 1e-4, 50.0  # 200 samples per period
    n = int(10.6 * 200)
    t = np.arange(n) * dt
    x = np.sin(2 * np.pi * f1 * t) + 0.1 * np.sin(2 * np.pi * 3 * f1 * t)
    r = thd(x, dt, f1)
    assert (r.n_periods, r.n_samples) == (10, 2000)
    assert r.window_s == pytest.approx(0.2)
    assert r.thd_pct == pytest.approx(10.0, rel=1e-9)


def test_thd_with_non_integer_samples_per_period_against_least_squares():
    dt, f1 = 1 / 20000.0, 213.7  # 93.59 samples per period: some leakage is unavoidable
    t = np.arange(2000) * dt
    amps = {1: 50.0, 5: 3.0, 7: 1.2, 11: 0.4}
    x = sum(a * np.cos(2 * np.pi * n * f1 * t + 0.1 * n) for n, a in amps.items())
    r = thd(x, dt, f1)
    fit = _lstsq_amplitudes(x[: r.n_samples], dt, f1, list(range(1, 14)))
    ref = math.sqrt(sum(fit[n] ** 2 for n in range(2, 14))) / fit[1] * 100
    assert r.thd_pct == pytest.approx(ref, rel=0.02)
    assert r.harmonic_pct(5) == pytest.approx(6.0, rel=0.02)


@settings(max_examples=25, deadline=None)
@given(
    a5=st.floats(0.0, 0.2),
    a7=st.floats(0.0, 0.2),
    a11=st.floats(0.0, 0.1),
    phase=st.floats(-math.pi, math.pi),
    periods=st.integers(2, 12),
)
def test_thd_property_sum_of_harmonics(a5, a7, a11, phase, periods):
    dt, f1 = 1 / 10000.0, 100.0
    t = np.arange(periods * 100 + 37) * dt  # a partial period at the end is cut off
    x = np.sin(2 * np.pi * f1 * t + phase)
    for n, a in ((5, a5), (7, a7), (11, a11)):
        x = x + a * np.sin(2 * np.pi * n * f1 * t + n * phase)
    r = thd(x, dt, f1)
    assert r.n_periods == periods
    assert r.thd_pct == pytest.approx(100 * math.sqrt(a5**2 + a7**2 + a11**2), abs=1e-7)


def test_thd_ignores_orders_above_nyquist_and_rejects_short_records():
    dt, f1 = 1e-3, 100.0  # Nyquist 500 Hz: only orders 2..4 exist
    t = np.arange(100) * dt
    r = thd(np.sin(2 * np.pi * f1 * t), dt, f1, n_max=40)
    assert set(r.harmonics) == {2, 3, 4}
    with pytest.raises(MetricsError, match="shorter than one period"):
        thd(np.ones(5), dt, f1)
    with pytest.raises(MetricsError, match="fundamental amplitude"):
        thd(np.ones(100), dt, f1)


def test_estimate_fundamental_is_accurate():
    dt = 1 / 20000.0
    t = np.arange(1000) * dt
    x = np.sin(2 * np.pi * 201.3 * t) + 0.08 * np.sin(2 * np.pi * 5 * 201.3 * t)
    assert estimate_fundamental(x, dt) == pytest.approx(201.3, abs=0.5)


# --- settling time and overshoot -------------------------------------------------------------


def test_settling_time_of_first_order_step_is_tau_ln50():
    dt, tau, te = 1e-4, 0.05, 0.2
    t = np.arange(int(2.0 / dt)) * dt
    x = np.where(t < te, 0.0, 10.0 * (1 - np.exp(-(t - te) / tau)))
    r = settling_time(t, x, te)  # ±2 % of the step
    assert r.settled
    assert r.final_value == pytest.approx(10.0, abs=1e-6)
    assert r.band == pytest.approx(0.2, rel=1e-6)
    assert r.time_s == pytest.approx(tau * math.log(50), abs=2 * dt)


def test_settling_time_of_decaying_oscillation_with_steady_ripple():
    # load step with a lightly damped mode (tau = 0.6 s, 11 Hz) and a steady 100 Hz ripple
    dt, te, tau, ripple = 1e-3, 3.0, 0.6, 0.01
    t = np.arange(int(12.0 / dt)) * dt
    s = np.clip(t - te, 0.0, None)
    osc = np.where(t >= te, np.exp(-s / tau) * np.cos(2 * np.pi * 11 * s), 1.0)
    x = -1.0 + 2.0 * (t >= te) - 2.0 * osc * (t >= te) + ripple * np.sin(2 * np.pi * 100 * t)
    # final -1 -> +1 ... (step 2), band ±0.05 absolute: envelope 2e^{-s/tau} meets 0.05 +- ripple
    r = settling_time(t, x, te, band_abs=0.05)
    lo, hi = tau * math.log(2 / (0.05 + ripple)), tau * math.log(2 / (0.05 - ripple))
    assert r.settled and lo - 0.1 <= r.time_s <= hi
    assert r.steady_half_pp == pytest.approx(ripple, rel=0.05)
    # relative band ±2 % of the step (= ±0.04) gives the same story
    r2 = settling_time(t, x, te, pre_window_s=1.0)
    assert r2.band == pytest.approx(0.04, rel=0.02)
    assert tau * math.log(2 / (0.04 + ripple)) - 0.1 <= r2.time_s <= tau * math.log(2 / 0.03)


def test_settling_time_not_settled_and_zero_step():
    t = np.linspace(0, 1, 1001)
    x = np.where(t < 0.5, 0.0, 1.0) + (t > 0.999) * 5.0
    r = settling_time(t, x, 0.5, band_abs=0.1, final_window_s=0.2)
    assert not r.settled and r.time_s == math.inf
    with pytest.raises(MetricsError, match="step is zero"):
        settling_time(t, np.ones_like(t), 0.5)


def test_overshoot_of_second_order_step_matches_formula():
    zeta, wn, te = 0.3, 2 * np.pi * 5, 0.1
    t = np.arange(0, 3.0, 1e-5)
    s = np.clip(t - te, 0, None)
    wd = wn * math.sqrt(1 - zeta**2)
    k = zeta / math.sqrt(1 - zeta**2)
    y = 1 - np.exp(-zeta * wn * s) * (np.cos(wd * s) + k * np.sin(wd * s))
    x = 2.0 + 3.0 * y
    r = overshoot(t, x, te, initial=2.0, final=5.0)
    assert r.pct == pytest.approx(100 * math.exp(-math.pi * k), rel=1e-4)
    assert r.t_peak_s - te == pytest.approx(math.pi / wd, abs=1e-4)
    # downward step: same percentage
    r_down = overshoot(t, 5.0 - 3.0 * y, te)
    assert r_down.pct == pytest.approx(r.pct, rel=1e-3)


def test_peak_acceleration_of_sine():
    t = np.arange(0, 1, 1e-4)
    v = 3.0 * np.sin(2 * np.pi * 2 * t)
    assert peak_acceleration(t, v) == pytest.approx(3.0 * 2 * np.pi * 2, rel=1e-5)
    rng = np.random.default_rng(1)
    noisy = v + rng.normal(0, 1e-4, v.size)
    assert peak_acceleration(t, noisy, smooth_s=0.01) == pytest.approx(12 * np.pi, rel=0.02)


# --- error metrics ---------------------------------------------------------------------------


def test_error_metrics_identical_signals():
    x = np.sin(np.linspace(0, 10, 500))
    m = error_metrics(x, x)
    assert (m.mae, m.rmse, m.max_error, m.r2) == (0.0, 0.0, 0.0, 1.0)


def test_error_metrics_against_direct_formulas():
    rng = np.random.default_rng(7)
    ref = np.cumsum(rng.normal(size=300))
    y = ref + rng.normal(0.2, 0.5, ref.size)
    m = error_metrics(ref, y)
    errs = [b - a for a, b in zip(ref.tolist(), y.tolist())]
    mean_ref = statistics.fmean(ref.tolist())
    assert m.mae == pytest.approx(statistics.fmean(abs(e) for e in errs), rel=1e-12)
    assert m.rmse == pytest.approx(math.sqrt(statistics.fmean(e * e for e in errs)), rel=1e-12)
    assert m.max_error == pytest.approx(max(abs(e) for e in errs), rel=1e-12)
    ss_tot = sum((a - mean_ref) ** 2 for a in ref.tolist())
    assert m.r2 == pytest.approx(1 - sum(e * e for e in errs) / ss_tot, rel=1e-12)
    assert m.mean_error == pytest.approx(statistics.fmean(errs), rel=1e-12)


def test_error_metrics_constant_offset_and_constant_reference():
    x = np.linspace(0, 1, 101)
    m = error_metrics(x, x + 0.5)
    assert m.mae == pytest.approx(0.5) and m.max_error == pytest.approx(0.5)
    assert m.r2 == pytest.approx(1 - 0.25 / np.var(x))
    assert error_metrics(np.ones(5), np.ones(5)).r2 == 1.0
    assert math.isnan(error_metrics(np.ones(5), np.ones(5) * 2).r2)
    with pytest.raises(MetricsError, match="differ in length"):
        error_metrics(np.ones(5), np.ones(4))

"""Frame transforms (abc/alpha-beta/dq/dq5/dq7) and the harmonic extraction ("HCI test")."""
from __future__ import annotations

import math

import numpy as np
import pytest

from ieds_plant import frames as fr

PN = 4
RPM = 3000.0
FE = RPM / 60.0 * PN                 # 200 Hz electrical
WE = 2.0 * math.pi * FE
DT = 20e-6                           # plant sub-step: the current-loop-rate samples


def _phase_set(amp: float, order: int, theta: np.ndarray, phase: float) -> np.ndarray:
    """Phase currents of harmonic ``order``; phase b lags by 2 pi/3 in theta."""
    return np.stack([amp * np.cos(order * (theta - k * fr.TWO_PI_3) + phase) for k in range(3)])


def test_clarke_park_round_trip_and_amplitude_invariance() -> None:
    rng = np.random.default_rng(1)
    theta = rng.uniform(-10, 10, 200)
    d, q, z = rng.normal(size=(3, 200))
    a, b, c = fr.dq_to_abc(d, q, theta, z)
    d2, q2, z2 = fr.abc_to_dq(a, b, c, theta)
    np.testing.assert_allclose([d2, q2, z2], [d, q, z], atol=1e-12)
    # amplitude invariance: a balanced set of amplitude 7 is a dq vector of length 7
    th = np.linspace(0, 2 * np.pi, 50)
    ia, ib, ic = _phase_set(7.0, 1, th, 0.3)
    dd, qq, zz = fr.abc_to_dq(ia, ib, ic, th)
    np.testing.assert_allclose(np.hypot(dd, qq), 7.0, atol=1e-12)
    np.testing.assert_allclose(zz, 0.0, atol=1e-12)
    # fundamental i_a = I cos(theta + g) is the DC dq vector (I cos g, I sin g)
    np.testing.assert_allclose(dd, 7 * math.cos(0.3), atol=1e-12)
    np.testing.assert_allclose(qq, 7 * math.sin(0.3), atol=1e-12)


def test_scalar_versions_match_numpy() -> None:
    rng = np.random.default_rng(2)
    for _ in range(50):
        a, b, c, th, z = rng.normal(size=5) * 3
        assert fr.clarke_scalar(a, b, c) == pytest.approx(tuple(map(float, fr.clarke(a, b, c))))
        assert fr.inv_clarke_scalar(a, b, z) == pytest.approx(
            tuple(map(float, fr.inv_clarke(a, b, z))))
        assert fr.park_scalar(a, b, th) == pytest.approx(tuple(map(float, fr.park(a, b, th))))
        assert fr.inv_park_scalar(a, b, th) == pytest.approx(
            tuple(map(float, fr.inv_park(a, b, th))))
        assert fr.abc_to_dq_scalar(a, b, c, th) == pytest.approx(
            tuple(map(float, fr.abc_to_dq(a, b, c, th))))
        assert fr.dq_to_abc_scalar(a, b, th, z) == pytest.approx(
            tuple(map(float, fr.dq_to_abc(a, b, th, z))))
        assert fr.dq_to_dq57_scalar(a, b, th) == pytest.approx(
            tuple(map(float, fr.dq_to_dq57(a, b, th))))
        assert fr.dq57_to_dq_scalar(a, b, c, z, th) == pytest.approx(
            tuple(map(float, fr.dq57_to_dq(a, b, c, z, th))))
        assert fr.dq_to_harmonic_scalar(a, b, th, -6.0) == pytest.approx(
            tuple(map(float, fr.dq_to_harmonic(a, b, th, 5))))
        assert fr.harmonic_to_dq_scalar(a, b, th, 6.0) == pytest.approx(
            tuple(map(float, fr.harmonic_to_dq(a, b, th, 7))))


def test_harmonic_frame_angles_and_round_trip() -> None:
    th = np.linspace(0, 3, 7)
    np.testing.assert_allclose(fr.harmonic_frame_angle(th, 5), -6 * th)
    np.testing.assert_allclose(fr.harmonic_frame_angle(th, 7), 6 * th)
    np.testing.assert_allclose(fr.harmonic_frame_angle(th, 11), -12 * th)
    np.testing.assert_allclose(fr.harmonic_frame_angle(th, 13), 12 * th)
    np.testing.assert_allclose(fr.harmonic_frame_angle(th, 1), 0 * th)
    for bad in (0, 3, 6, -5):
        with pytest.raises(ValueError, match="order"):
            fr.harmonic_frame_angle(th, bad)
    d5, q5 = fr.dq_to_harmonic(1.0, 2.0, th, 5)
    d, q = fr.harmonic_to_dq(d5, q5, th, 5)
    np.testing.assert_allclose([d, q], [np.ones(7), 2 * np.ones(7)], atol=1e-12)
    assert fr.HARMONIC_ORDERS == {5: -6, 7: 6}


@pytest.mark.parametrize("order, own, other", [(5, 0, 1), (7, 1, 0)])
def test_pure_harmonic_is_dc_in_its_frame(order: int, own: int, other: int) -> None:
    """A pure 5th (7th) phase-current set is DC in dq5 (dq7) and AC at 12 omega_e in the other."""
    amp, ph = 6.95, 0.7
    t = np.arange(0, 0.05, DT)
    th = WE * t + 0.2
    ia, ib, ic = _phase_set(amp, order, th, ph)
    d, q, z = fr.abc_to_dq(ia, ib, ic, th)
    np.testing.assert_allclose(z, 0.0, atol=1e-12)
    frames = fr.dq_to_dq57(d, q, th)
    xh = np.stack(frames[2 * own: 2 * own + 2])
    sign = -1 if order == 5 else 1
    expected = [amp * math.cos(ph), sign * amp * math.sin(ph)]
    np.testing.assert_allclose(xh[0], expected[0], atol=1e-9)
    np.testing.assert_allclose(xh[1], expected[1], atol=1e-9)
    # in the other frame it is a vector of the same length turning at 12 omega_e
    xo = np.stack(frames[2 * other: 2 * other + 2])
    np.testing.assert_allclose(np.hypot(*xo), amp, atol=1e-9)
    ang = np.unwrap(np.arctan2(xo[1], xo[0]))
    rate = np.polyfit(t, ang, 1)[0]
    assert rate == pytest.approx(sign * 12 * WE, rel=1e-9)


def _extract(ia, ib, ic, th, fc, order_lpf):
    d, q, _ = fr.abc_to_dq(ia, ib, ic, th)
    x = np.stack(fr.dq_to_dq57(d, q, th), axis=1)
    if order_lpf == 1:
        return fr.lpf1_filter(x, fc, DT)
    return fr.lpf2_filter(x, fc, DT)


def test_hci_extraction_rejects_the_other_harmonic_and_the_fundamental() -> None:
    """Must-show "HCI test": fundamental + 5th + 7th in; after rotation + LPF only the DC values.

    The leak of each unwanted component equals the filter's gain at its frequency (12 f_e for the
    other harmonic, 6 f_e for the fundamental): 2.1 % / 4.2 % for a first-order LPF at 50 Hz at
    3000 rpm (documented, above 1 %), below 1 % for the second-order filter the plant should use.
    """
    i1, i5, i7 = 84.0, 6.95, 1.41
    t = np.arange(0, 0.4, DT)
    th = WE * t
    cur = (_phase_set(i1, 1, th, 1.9) + _phase_set(i5, 5, th, 0.4)
           + _phase_set(i7, 7, th, -1.1))
    fc = 50.0
    steady = t > 0.25        # 12.5 time constants of the first-order filter
    want = np.array([i5 * math.cos(0.4), -i5 * math.sin(0.4),
                     i7 * math.cos(-1.1), i7 * math.sin(-1.1)])
    for order_lpf, gain_fn in ((1, fr.lpf1_gain), (2, fr.lpf2_gain)):
        y = _extract(*cur, th, fc, order_lpf)[steady]
        np.testing.assert_allclose(y.mean(axis=0), want, atol=0.02 * i1 * gain_fn(6 * FE, fc))
        ripple = y - y.mean(axis=0)
        # predicted leak: fundamental at 6 f_e plus the other harmonic at 12 f_e
        g6, g12 = gain_fn(6 * FE, fc), gain_fn(12 * FE, fc)
        pred5 = i1 * g6 + i7 * g12
        pred7 = i1 * g6 + i5 * g12
        amp5 = np.max(np.hypot(ripple[:, 0], ripple[:, 1]))
        amp7 = np.max(np.hypot(ripple[:, 2], ripple[:, 3]))
        assert amp5 == pytest.approx(pred5, rel=0.05)
        assert amp7 == pytest.approx(pred7, rel=0.05)
    # documented numbers
    assert fr.lpf1_gain(12 * FE, fc) == pytest.approx(0.0208, abs=2e-4)
    assert fr.lpf1_gain(6 * FE, fc) == pytest.approx(0.0416, abs=2e-4)
    assert fr.lpf2_gain(12 * FE, fc) < 1e-3
    assert fr.lpf2_gain(6 * FE, fc) < 2e-3


@pytest.mark.parametrize("order, other", [(5, 7), (7, 5)])
def test_other_harmonic_rejected_below_one_percent(order: int, other: int) -> None:
    """Pure 5th (7th): the other frame's filtered output is < 1 % of the amplitude (2nd order),
    and the first-order filter's leak equals its analytic gain at 12 f_e (2.1 % at 3000 rpm)."""
    amp = 5.0
    t = np.arange(0, 0.3, DT)
    th = WE * t
    cur = _phase_set(amp, order, th, 0.3)
    idx = {5: slice(0, 2), 7: slice(2, 4)}[other]
    steady = t > 0.2
    y2 = _extract(*cur, th, 50.0, 2)[steady][:, idx]
    assert np.max(np.hypot(y2[:, 0], y2[:, 1])) < 0.01 * amp
    y1 = _extract(*cur, th, 50.0, 1)[steady][:, idx]
    leak1 = np.max(np.hypot(y1[:, 0], y1[:, 1])) / amp
    assert leak1 == pytest.approx(fr.lpf1_gain(12 * FE, 50.0), rel=0.03)
    # the first-order filter meets 1 % once 12 f_e > ~100 fc, i.e. above ~6250 rpm
    assert fr.lpf1_gain(12 * 6300 / 60 * PN, 50.0) < 0.01


def test_lpf_discretisations_match_continuous_gain() -> None:
    dt = 1e-4
    for f in (5.0, 50.0, 400.0):
        t = np.arange(0, 2.0, dt)
        x = np.sin(2 * np.pi * f * t)
        for filt, gain in ((fr.lpf1_filter, fr.lpf1_gain), (fr.lpf2_filter, fr.lpf2_gain)):
            y = filt(x, 50.0, dt)[t > 1.0]
            assert np.max(np.abs(y)) == pytest.approx(gain(f, 50.0), rel=0.03)
    # unit DC gain and the scalar step functions
    b = fr.lpf2_coeffs(50.0, dt)
    assert (b[0] + b[1] + b[2]) / (1 + b[3] + b[4]) == pytest.approx(1.0)
    y = 0.0
    a = fr.lpf1_alpha(50.0, dt)
    for _ in range(10000):
        y = fr.lpf1_step(y, 2.0, a)
    assert y == pytest.approx(2.0)
    y1 = y2 = x1 = x2 = 0.0
    for _ in range(10000):
        yk = fr.lpf2_step(3.0, x1, x2, y1, y2, *b)
        x2, x1, y2, y1 = x1, 3.0, y1, yk
    assert y1 == pytest.approx(3.0)


def test_scalar_versions_compile_with_numba() -> None:
    import inspect

    import numba
    names = ["clarke_scalar", "inv_clarke_scalar", "rotate_scalar", "park_scalar",
             "inv_park_scalar", "abc_to_dq_scalar", "dq_to_abc_scalar", "dq_to_harmonic_scalar",
             "harmonic_to_dq_scalar", "dq_to_dq57_scalar", "dq57_to_dq_scalar", "lpf1_step",
             "lpf2_step", "lpf1_alpha", "lpf2_coeffs"]
    for name in names:
        py = getattr(fr, name)
        args = [0.3 + 0.1 * i for i in range(len(inspect.signature(py).parameters))]
        if name in ("lpf1_alpha",):
            args = [50.0, 1e-4]
        if name == "lpf2_coeffs":
            args = [50.0, 1e-4, 0.7]
        assert numba.njit(py)(*args) == pytest.approx(py(*args)), name

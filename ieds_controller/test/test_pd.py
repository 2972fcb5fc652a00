"""Discrete PD: acceleration estimator, derivative filter, static law, limits, bumpless reset,
and the discrete closed loop on the 2-DOF model."""
from __future__ import annotations

import math

import numpy as np
import pytest

from ieds_controller.errors import ControllerConfigError
from ieds_controller.pd import FilteredDerivative, PdController, WheelAccelEstimator
from ieds_controller.synthesis import synthesize_pd, two_dof_discrete
from ieds_plant.reduction import Reduction2Dof

DT = 1e-3



def test_estimator_tracks_a_ramp_and_sine() -> None:
    est = WheelAccelEstimator(100.0, 0.7, DT)
    est.reset(30.0)
    for k in range(1, 400):
        a = est.step(30.0 + 2.5 * k * DT)
    assert a == pytest.approx(2.5, rel=1e-6)
    # sine at the Table 5 mode: amplitude right, phase lag as documented
    f = 60.2 / (2 * math.pi)
    t = np.arange(0, 2.0, DT)
    w = 0.3 * np.sin(2 * np.pi * f * t)
    est.reset(0.0)
    out = np.array([est.step(x) for x in w])
    ideal = 0.3 * 2 * np.pi * f * np.cos(2 * np.pi * f * t)
    tail = t > 1.0
    assert np.max(np.abs(out[tail])) == pytest.approx(np.max(np.abs(ideal[tail])), rel=0.01)
    lag = est.phase_lag_deg(f)
    assert 7.0 < lag < 8.0                 # documented 7.5 deg
    assert 8.5 < est.phase_lag_deg(11.64) < 9.6
    assert abs(est.gain_error(f)) < 1e-3
    # the measured lag of the time response agrees with the frequency response
    c = np.sum(out[tail] * np.exp(-2j * np.pi * f * t[tail]))
    ci = np.sum(ideal[tail] * np.exp(-2j * np.pi * f * t[tail]))
    assert -math.degrees(np.angle(c / ci)) == pytest.approx(lag, abs=0.2)


def test_derivative_filter() -> None:
    d = FilteredDerivative(150.0, DT)
    d.reset(5.0)
    assert d.step(5.0) == 0.0
    for k in range(1, 200):
        y = d.step(5.0 + 3.0 * k * DT)
    assert y == pytest.approx(3.0, rel=1e-6)
    assert 3.0 < d.phase_lag_deg(9.6) < 3.8           # documented 3.4 deg
    # pre-warped pole: at f_d the response is the analog one at the warped frequency,
    # |H/(j w)| = (tan(w T/2)/(w T/2))/sqrt(2)
    x = math.pi * 150.0 * DT
    h = d.frequency_response(150.0) / (2j * math.pi * 150.0)
    assert abs(h) == pytest.approx(math.tan(x) / x / math.sqrt(2), rel=1e-9)
    assert abs(d.frequency_response(9.6) / (2j * math.pi * 9.6)) == pytest.approx(1.0, abs=3e-3)


def test_filter_arguments_validated() -> None:
    with pytest.raises(ControllerConfigError, match="below 0.45"):
        WheelAccelEstimator(600.0, 0.7, DT)
    with pytest.raises(ControllerConfigError, match="zeta"):
        WheelAccelEstimator(100.0, 0.0, DT)
    with pytest.raises(ControllerConfigError, match="> 0 Hz"):
        FilteredDerivative(-1.0, DT)
    g = synthesize_pd(Reduction2Dof.table5())
    with pytest.raises(ControllerConfigError, match="derivative_on"):
        PdController(g, 180.0, DT, derivative_on="both")
    with pytest.raises(ControllerConfigError, match="torque limit"):
        PdController(g, 0.0, DT)


@pytest.mark.parametrize("don", ["error", "measurement"])
def test_static_law_limits_and_bumpless_reset(don: str) -> None:
    g = synthesize_pd(Reduction2Dof.table5())
    pd = PdController(g, 180.0, DT, derivative_on=don)
    pd.reset(35.0, 20.0)
    # constant speed and target: T_ref = (1 + Kp) T_target from the first step on (no jump)
    for _ in range(5):
        out = pd.step(20.0, 35.0)
        assert out.torque_ref_nm == pytest.approx((1 + g.kp) * 20.0, rel=1e-12)
        assert out.saturation == 0 and out.wheel_accel_rad_s2 == 0.0
    assert out.correction_nm == pytest.approx(g.kp * 20.0)
    # saturation both ways
    assert pd.step(150.0, 35.0).saturation == 1
    pd.reset(35.0, -150.0)
    o = pd.step(-150.0, 35.0)
    assert o.saturation == -1 and o.torque_ref_nm == -180.0
    # disabled: T_ref = T_target
    pd2 = PdController(g, 180.0, DT, derivative_on=don, enabled=False)
    pd2.reset(10.0, 0.0)
    assert pd2.step(33.0, 12.0).torque_ref_nm == 33.0


def test_target_step_kick_depends_on_derivative_placement() -> None:
    g = synthesize_pd(Reduction2Dof.table5())
    for don in ("error", "measurement"):
        pd = PdController(g, 1e6, DT, derivative_on=don)
        pd.reset(30.0, 10.0)
        pd.step(10.0, 30.0)
        jump = pd.step(20.0, 30.0).torque_ref_nm - (1 + g.kp) * 10.0
        if don == "measurement":
            assert jump == pytest.approx((1 + g.kp) * 10.0)       # proportional only
        else:
            assert jump > (1 + g.kp) * 10.0 + 100                 # the derivative kick


def _closed_loop_matrix(red: Reduction2Dof, pd: PdController, extra_delay: int) -> np.ndarray:
    """Linear map of the discrete loop state (plant, estimator, derivative filter, delay)."""
    ad, bd, _ = two_dof_discrete(red, DT)
    pd.reset(0.0, 0.0)

    def step(z: np.ndarray) -> np.ndarray:
        xp = z[:3]
        pd.accel._x = [z[3], z[4], z[5]]
        pd.accel._u = z[6]
        pd.deriv._x, pd.deriv._y = z[7], z[8]
        t = pd.step(0.0, xp[1]).torque_ref_nm
        buf = list(z[9:])
        applied = t
        if extra_delay:
            applied, buf = buf[0], buf[1:] + [t]
        xn = ad @ xp + bd * applied
        return np.r_[xn, pd.accel._x, pd.accel._u, pd.deriv._x, pd.deriv._y, buf]

    n = 9 + extra_delay
    return np.column_stack([step(np.eye(n)[k]) for k in range(n)])


@pytest.mark.parametrize("which", ["table5", "paper"])
@pytest.mark.parametrize("extra_delay", [0, 1])
def test_discrete_closed_loop_on_the_2dof_model(which: str, extra_delay: int, red_paper) -> None:
    """With the filters and ZOH (plus one period of delay) the loop stays stable and damped."""
    red = Reduction2Dof.table5() if which == "table5" else red_paper
    g = synthesize_pd(red)
    pd = PdController(g, 1e9, DT)
    ev = np.linalg.eigvals(_closed_loop_matrix(red, pd, extra_delay))
    assert np.all(np.abs(ev) < 1.0 + 1e-9)            # stable (one rigid-body pole at z = 1)
    ev = ev[np.abs(ev) > 1e-12]
    s = np.log(ev.astype(complex)) / DT
    slow = sorted((p for p in s if 1.0 < abs(p) < 4 * red.wn), key=abs)
    # no lightly damped pole is left near the torsional mode
    for p in slow:
        assert -p.real / abs(p) > 0.4, slow
    dom = slow[0]
    assert abs(dom.imag) < 1e-6 and -0.65 * red.wn < dom.real < -0.45 * red.wn
    # the open plant's mode was xi ~ 0.03
    assert red.xi < 0.04


def test_step_response_of_the_discrete_loop_settles_fast(red_paper) -> None:
    """Torque step into the 2-DOF plant: with PD the shaft torque settles ~10x faster."""
    red = red_paper
    ad, bd, _ = two_dof_discrete(red, DT)
    g = synthesize_pd(red)
    res = {}
    for enabled in (False, True):
        pd = PdController(g, 1e9, DT, enabled=enabled)
        x = np.zeros(3)
        pd.reset(0.0, 0.0)
        shaft = []
        for _ in range(3000):
            t = pd.step(10.0, x[1]).torque_ref_nm
            x = ad @ x + bd * t
            shaft.append(red.ke * x[2])
        shaft = np.array(shaft)
        final = shaft[-300:].mean()
        outside = np.nonzero(np.abs(shaft - final) > 0.05 * abs(final))[0]
        res[enabled] = (outside[-1] + 1) * DT if outside.size else 0.0
    assert res[False] > 1.0 and res[True] < 0.15, res


def test_accel_jerk_estimator() -> None:
    from ieds_controller.pd import AccelJerkEstimator

    est = AccelJerkEstimator(100.0, DT)
    est.reset(50.0)
    assert est.step(50.0) == (0.0, 0.0)            # exact steady state
    # a parabola w = 50 + 2 t + 1.5 t²: a = w' = 2 + 3 t, j = w'' = 3
    for k in range(1, 600):
        t = k * DT
        a, j = est.step(50.0 + 0.5 * 3.0 * t * t + 2.0 * t)
    assert j == pytest.approx(3.0, rel=1e-6)
    group_delay = 2.0 / (2 * math.pi * 100.0)        # 3rd-order Butterworth at DC: 2/wa
    assert a == pytest.approx(2.0 + 3.0 * (599 * DT - group_delay), rel=1e-3)
    # documented phase lags and the roll-off near Nyquist
    assert 10.0 < est.phase_lag_deg(9.6) < 11.5
    assert 12.0 < est.phase_lag_deg(11.64) < 13.8
    _, j487 = est.frequency_response(487.0)
    assert abs(j487) < 1e-3 * (2 * math.pi * 487.0) ** 2
    _, jlow = est.frequency_response(5.0)
    assert abs(jlow) == pytest.approx((2 * math.pi * 5.0) ** 2, rel=0.01)


def test_feedback_derivative_skips_the_feedforward_part() -> None:
    g = synthesize_pd(Reduction2Dof.table5())
    pd = PdController(g, 1e6, DT, derivative_on="feedback")
    pd.reset(30.0, 10.0, torque_ff_nm=10.0)
    pd.step(10.0, 30.0, 10.0)
    # a feed-forward step: proportional only
    jump = pd.step(20.0, 30.0, 20.0).torque_ref_nm - (1 + g.kp) * 10.0
    assert jump == pytest.approx((1 + g.kp) * 10.0)
    # a step of the feedback (speed-PI) part: the derivative kick
    jump2 = pd.step(25.0, 30.0, 20.0).torque_ref_nm - (1 + g.kp) * 20.0
    assert jump2 > (1 + g.kp) * 5.0 + 100


# ---- order-tracking notch (variant order_notch) ---------------------------------------------
def test_order_notch_removes_its_order_and_passes_the_torsional_band():
    from ieds_controller.pd import OrderNotch

    dt, w_m = 1e-3, 2 * math.pi * 50.0          # 3000 rpm: 1x order at 50 Hz
    notch = OrderNotch(1.0, 0.3, dt)
    assert abs(notch.frequency_response(50.0, w_m)) < 1e-9        # pre-warped: exact zero
    assert abs(notch.frequency_response(11.3, w_m)) > 0.95        # mode 1 keeps its damping
    assert abs(abs(notch.frequency_response(0.0, w_m)) - 1.0) < 1e-12
    # time domain: a 50 Hz sine dies out, a 10 Hz sine passes with the predicted gain
    t = np.arange(4000) * dt
    for f, expect in ((50.0, 0.0), (10.0, abs(notch.frequency_response(10.0, w_m)))):
        notch.reset()
        y = np.array([notch.step(math.sin(2 * math.pi * f * tk), w_m) for tk in t])
        np.testing.assert_allclose(0.5 * np.ptp(y[-1000:]), expect, atol=2e-3)


def test_order_notch_follows_the_motor_speed_and_bypasses_near_nyquist():
    from ieds_controller.pd import OrderNotch

    notch = OrderNotch(1.0, 0.3, 1e-3)
    assert abs(notch.frequency_response(30.0, 2 * math.pi * 30.0)) < 1e-9
    assert notch.frequency_response(100.0, 2 * math.pi * 460.0) == 1.0   # above 0.45 fs
    assert notch.step(0.7, 2 * math.pi * 460.0) == 0.7


def test_pd_variant_is_validated():
    from ieds_controller.controller_config import PdConfig

    assert PdConfig().variant == "paper"
    with pytest.raises(ControllerConfigError, match="variant"):
        PdConfig(variant="notchy")

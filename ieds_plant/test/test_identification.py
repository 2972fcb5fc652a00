"""System identification core: synthetic oracles.

The "bench" is the plant itself with known deviations (inertia scale, half-shaft stiffness, a
fractional command delay, a start hold, sensor offsets, Gaussian noise of known size); the fit
starts from the nominal parameters and must find them. The uncertainty is checked against an
analytic oracle (the offset of a channel with white noise sigma over N samples has standard
deviation sigma/sqrt(N)), and a parameter with no effect on the run (the aerodynamic drag with the
road load off) must come out not identifiable.
"""
from __future__ import annotations

import math

import numpy as np
import pytest

from ieds_plant import identification as I
from ieds_plant.errors import IdentificationError
from ieds_plant.params import load_params

RPM = 60.0 / (2.0 * math.pi)
N = 900                      # 0.9 s at 1 kHz
STEP = 250                   # load step at 0.25 s
TRUE = {"inertia": 1.03, "k_a": 0.95, "delay": 2.4, "lag": 5,
        "offset_torque": 3.0, "offset_speed": 0.5}
NOISE = {"motor_speed": 0.2, "half_shaft_torque": 1.0}


def _inputs() -> I.ReplayInputs:
    t = np.full(N, 40.0)
    t[STEP + 60:] = -20.0    # a torque step after the load step: excites the drivetrain twice
    load = np.where(np.arange(N) < STEP, 40.0, -40.0)
    return I.ReplayInputs(t, load, 3000.0 / RPM, 40.0, road_load=False)


CHANNELS = (I.Channel("motor_speed", "velocity", 0, gain=RPM, unit="rpm"),
            I.Channel("half_shaft_torque", "effort", 5, unit="N*m"),
            I.Channel("acceleration", "derivative", 6, gain=0.315, offset=False, unit="m/s^2"))


@pytest.fixture(scope="module")
def bench():
    base = load_params("paper", warn=False)
    d = base.drivetrain
    truth = base.with_overrides({"drivetrain.i_m": d.i_m * TRUE["inertia"],
                                 "drivetrain.i_w": d.i_w * TRUE["inertia"],
                                 "drivetrain.i_v": d.i_v * TRUE["inertia"],
                                 "drivetrain.k_a": d.k_a * TRUE["k_a"]})
    inp = _inputs()
    out = I.replay(truth, inp, delay_periods=TRUE["delay"], start_lag=TRUE["lag"])
    rng = np.random.default_rng(7)
    clean = {ch.name: I.channel_prediction(ch, out, 1e-3) for ch in CHANNELS}
    vals = {
        "motor_speed": clean["motor_speed"] + TRUE["offset_speed"]
        + NOISE["motor_speed"] * rng.standard_normal(N),
        "half_shaft_torque": clean["half_shaft_torque"] + TRUE["offset_torque"]
        + NOISE["half_shaft_torque"] * rng.standard_normal(N),
        "acceleration": clean["acceleration"],
    }
    return base, inp, I.Measurements(CHANNELS, vals, 1e-3)


def test_recovers_known_deviations_delay_hold_and_offsets(bench):
    base, inp, meas = bench
    fps = [I.fit_parameter(base, "drivetrain.i_m+i_w+i_v"), I.fit_parameter(base,
                                                                            "drivetrain.k_a")]
    res = I.fit(base, inp, meas, fps)
    assert res.start_lags == (TRUE["lag"],) and res.start_zeros == (0,)
    s_in, s_k = res.scales["drivetrain.i_m+i_w+i_v"], res.scales["drivetrain.k_a"]
    for est, true in ((s_in, TRUE["inertia"]), (s_k, TRUE["k_a"])):
        assert est.value == pytest.approx(true, rel=3e-3)
        assert est.ci95[0] <= true <= est.ci95[1]
        assert est.identifiable, est.reason
    assert res.group_values["drivetrain.i_v"] == pytest.approx(
        base.drivetrain.i_v * s_in.value)
    assert res.parameters["drivetrain.k_a"].value == pytest.approx(
        base.drivetrain.k_a * s_k.value)
    assert res.delay_periods.value == pytest.approx(TRUE["delay"], abs=0.05)
    off = res.offsets["half_shaft_torque"]
    assert off.value == pytest.approx(TRUE["offset_torque"], abs=0.25)
    assert res.offsets["motor_speed"].value == pytest.approx(TRUE["offset_speed"], abs=0.05)
    assert "acceleration" not in res.offsets          # a derivative has no offset
    # the residual RMS is the noise put in
    for name, sd in NOISE.items():
        assert res.rms[name] == pytest.approx(sd, rel=0.1)
    # analytic oracle: offset of white noise sigma over N samples -> sigma / sqrt(N), within
    # the colour inflation and the small coupling with the other unknowns
    assert off.std == pytest.approx(NOISE["half_shaft_torque"] / math.sqrt(N), rel=0.5)
    assert res.correlation.shape == (len(res.names),) * 2
    assert np.allclose(np.diag(res.correlation), 1.0)


def test_unexcited_parameter_is_not_identifiable(bench):
    base, inp, meas = bench
    fps = [I.fit_parameter(base, "drivetrain.k_a"), I.fit_parameter(base, "vehicle.drag_cd")]
    res = I.fit(base, inp, meas, fps, start_lag=TRUE["lag"], delay0=2.0, max_nfev=12)
    cd = res.parameters["vehicle.drag_cd"]
    assert not cd.identifiable
    assert "flat direction" in cd.reason
    assert not math.isfinite(cd.std)
    assert res.parameters["drivetrain.k_a"].identifiable
    assert not res.identifiable


def test_multi_start_goes_through_the_given_map(bench):
    base, inp, meas = bench
    calls = []

    def my_map(fn, items):
        items = list(items)
        calls.append(len(items))
        return [fn(it) for it in items]

    res = I.fit(base, inp, meas, [I.fit_parameter(base, "drivetrain.k_a")],
                start_lag=TRUE["lag"], delay0=2.0, starts=2, mapper=my_map, max_nfev=15)
    assert calls == [2]
    assert len(res.starts) == 2


def test_replay_delay_is_a_shift_of_the_commands():
    base = load_params("paper", warn=False)
    inp = _inputs()
    a = I.replay(base, inp, delay_periods=3.0, n=400)
    shifted = I.ReplayInputs(np.r_[[inp.torque_ref_nm[0]] * 2, inp.torque_ref_nm[:-2]],
                             np.r_[[inp.load_torque_nm[0]] * 2, inp.load_torque_nm[:-2]],
                             inp.initial_speed_rad_s, inp.initial_load_nm, road_load=False)
    b = I.replay(base, shifted, delay_periods=1.0, n=400)
    assert np.allclose(a.velocity, b.velocity) and np.allclose(a.effort, b.effort)
    held = I.replay(base, inp, start_lag=7, n=20)
    assert np.all(held.velocity[:7, 0] == held.velocity[0, 0])


@pytest.mark.parametrize("key, words", [
    ("drivetrain.nope", "unknown parameter"),
    ("gearbox.k_a", "unknown parameter"),
    ("stage1.z_p", "cannot be fitted"),
    ("solver.dt_s", "cannot be fitted"),
    ("vehicle.grade_rad", "nominal value is 0.0"),
])
def test_bad_keys_are_named(key, words):
    with pytest.raises(IdentificationError, match=words) as exc:
        I.fit_parameter(load_params("paper", warn=False), key)
    assert key.split("+")[0] in str(exc.value)


def test_mismatched_inputs_are_refused(bench):
    base, inp, meas = bench
    short = I.Measurements(CHANNELS, {k: v[:100] for k, v in meas.values.items()}, 1e-3)
    with pytest.raises(IdentificationError, match="samples"):
        I.fit(base, inp, short, [])
    with pytest.raises(IdentificationError, match="fitted twice"):
        I.fit(base, inp, meas, [I.fit_parameter(base, "drivetrain.k_a")] * 2)


# ---- intervals: the HAC sandwich against analytic oracles ----------------------------------


def _ar1_cov(n: int, rho: float, sigma: float) -> np.ndarray:
    """Covariance of a stationary AR(1) series with innovation std sigma (analytic)."""
    lag = np.abs(np.subtract.outer(np.arange(n), np.arange(n)))
    return sigma ** 2 / (1 - rho ** 2) * rho ** lag


def test_long_run_covariance_is_the_bartlett_sum_of_autocovariances():
    rng = np.random.default_rng(3)
    g = rng.standard_normal((300, 2))
    lags = 7
    direct = g.T @ g
    for lag in range(1, lags + 1):
        w = 1 - lag / (lags + 1)
        gam = g[lag:].T @ g[:-lag]
        direct = direct + w * (gam + gam.T)
    np.testing.assert_allclose(I.long_run_covariance(g, lags), direct, rtol=1e-10, atol=1e-10)
    np.testing.assert_allclose(I.long_run_covariance(g, 0), g.T @ g, rtol=1e-12)


def test_hac_interval_of_a_regression_with_ar1_errors_matches_the_analytic_one():
    """OLS slope of a smooth regressor with AR(1) errors (rho 0.9): the exact variance is
    (X'X)^-1 X' Sigma X (X'X)^-1; the HAC estimate (Andrews bandwidth) must match it within
    25 % on average over replications, and its 95 % intervals must cover at least 85 %."""
    n, rho, sigma = 2000, 0.9, 1.0
    t = np.linspace(0, 1, n)
    x = np.stack([np.ones(n), np.sin(2 * np.pi * 3 * t)], axis=1)
    a_inv = np.linalg.inv(x.T @ x)
    exact = a_inv @ x.T @ _ar1_cov(n, rho, sigma) @ x @ a_inv
    rng = np.random.default_rng(11)
    ratios, hits = [], 0
    for _ in range(120):
        e = np.empty(n)
        e[0] = rng.standard_normal() * sigma / math.sqrt(1 - rho ** 2)
        for i in range(1, n):
            e[i] = rho * e[i - 1] + sigma * rng.standard_normal()
        beta = a_inv @ x.T @ e                      # truth 0
        r = e - x @ beta
        g = x * r[:, None]
        cov = a_inv @ I.long_run_covariance(g, I.hac_bandwidth(g)) @ a_inv
        ratios.append(math.sqrt(cov[1, 1] / exact[1, 1]))
        hits += abs(beta[1]) <= 1.96 * math.sqrt(cov[1, 1])
    assert np.mean(ratios) == pytest.approx(1.0, abs=0.25)
    assert hits / 120 >= 0.85
    # the white-noise sandwich would claim far too little
    white = a_inv @ (x.T @ (x * sigma ** 2 / (1 - rho ** 2))) @ a_inv
    assert math.sqrt(white[1, 1] / exact[1, 1]) < 0.4


def test_hac_bandwidth_grows_with_the_colour():
    rng = np.random.default_rng(5)
    white = rng.standard_normal((5000, 1))
    assert I.hac_bandwidth(white) == I.HAC_MIN_LAGS
    ar = np.empty(5000)
    ar[0] = 0.0
    for i in range(1, 5000):
        ar[i] = 0.97 * ar[i - 1] + rng.standard_normal()
    lag = I.hac_bandwidth(ar[:, None])
    assert I.HAC_MIN_LAGS < lag <= int(I.HAC_MAX_FRACTION * 5000)


def test_design_of_a_second_identical_recording_halves_the_variance(bench):
    """Oracle: the same commands recorded again add the same information: every interval
    shrinks by 1/sqrt(2), the correlations stay."""
    base, inp, meas = bench
    fps = [I.fit_parameter(base, "drivetrain.i_m+i_w+i_v"), I.fit_parameter(base,
                                                                            "drivetrain.k_a")]
    res = I.fit(base, inp, meas, fps, start_lag=TRUE["lag"], max_nfev=20)
    info = I.design_information(base, inp, CHANNELS, fps, res, period_s=1e-3)
    assert info.shape == (len(res.names),) * 2
    # the fit's own information, replayed without the start hold: nearly the same
    np.testing.assert_allclose(np.diag(info)[:3], np.diag(res.information)[:3], rtol=0.05)
    pred = I.predict_design(res, [res.information])
    for nm in res.names:
        assert pred.std_ratio[nm] == pytest.approx(1 / math.sqrt(2), rel=1e-6)
    assert pred.max_abs_correlation[1] == pytest.approx(pred.max_abs_correlation[0], rel=1e-6)
    with pytest.raises(IdentificationError, match="not the fit's"):
        I.design_information(base, inp, CHANNELS, fps[::-1], res, period_s=1e-3)


def test_a_structure_error_along_a_correlated_pair_is_not_called_identified(bench):
    """The bench's rotor inertia alone is 6 % off; fitted with one common scale on rotor,
    wheels and vehicle, the estimate of k_a is biased along its correlation with the inertia:
    its interval must either hold the truth or the verdict must say it is not separately
    identifiable (never a tight interval beside the truth)."""
    base, inp, _ = bench
    d = base.drivetrain
    truth = base.with_overrides({"drivetrain.i_m": d.i_m * 1.06, "drivetrain.k_a": d.k_a * 0.91})
    out = I.replay(truth, inp, delay_periods=2.0)
    rng = np.random.default_rng(17)
    vals = {ch.name: I.channel_prediction(ch, out, 1e-3) for ch in CHANNELS}
    vals["motor_speed"] = vals["motor_speed"] + 0.2 * rng.standard_normal(N)
    vals["half_shaft_torque"] = vals["half_shaft_torque"] + rng.standard_normal(N)
    meas = I.Measurements(CHANNELS, vals, 1e-3)
    tied = [I.fit_parameter(base, "drivetrain.i_m+i_w+i_v"), I.fit_parameter(base,
                                                                             "drivetrain.k_a")]
    res = I.fit(base, inp, meas, tied, start_lag=0, delay0=2.0, record_word="bag")
    ka = res.parameters["drivetrain.k_a"]
    true_ka = 0.91 * d.k_a
    assert (ka.ci95[0] <= true_ka <= ka.ci95[1]) or (
        not ka.identifiable and "not separately identifiable from this bag" in ka.reason)
    assert res.misfit["motor_speed"]["systematic"] > res.misfit["motor_speed"]["noise"]
    # the rotor and the load side apart: the truth, within its interval
    split = [I.fit_parameter(base, "drivetrain.i_m"), I.fit_parameter(base, "drivetrain.i_w+i_v"),
             I.fit_parameter(base, "drivetrain.k_a")]
    res2 = I.fit(base, inp, meas, split, start_lag=0, delay0=2.0)
    for key, true in (("drivetrain.i_m", 1.06 * d.i_m), ("drivetrain.k_a", true_ka)):
        e = res2.parameters[key]
        assert e.value == pytest.approx(true, rel=5e-3)
        assert e.ci95[0] <= true <= e.ci95[1]
    assert res2.misfit["motor_speed"]["systematic"] < 0.5 * res2.misfit["motor_speed"]["noise"]

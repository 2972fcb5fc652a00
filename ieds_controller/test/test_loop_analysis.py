"""Tests of :mod:`ieds_controller.loop_analysis` against independent oracles.

(a) undamped resonances = :func:`ieds_plant.analysis.modal.natural_frequencies_hz`;
(b) quasi-static TE response = the hand-derived rigid two-body motion of the mesh;
(c) the closed loop from ``1/(1 + L)`` = a time-domain simulation of the same linear sampled
    loop (exact-exponential plant, the real :class:`ieds_controller.pd.PdController` stepping);
(d) finite, positive margins for both PD variants.
"""
from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest
import scipy.linalg

from ieds_controller import loop_analysis as la
from ieds_controller.controller_config import DEFAULT_CONFIG_PATH, load_controller_config
from ieds_controller.pdhci import PdHciController
from ieds_plant.analysis.modal import natural_frequencies_hz


@pytest.fixture(scope="module")
def params(paper):
    return paper


@pytest.fixture(scope="module")
def configs():
    cfg = load_controller_config(DEFAULT_CONFIG_PATH)
    cfg = dataclasses.replace(cfg, mode="pd", pd=dataclasses.replace(cfg.pd, variant="paper"))
    notch = dataclasses.replace(cfg, pd=dataclasses.replace(cfg.pd, variant="order_notch"))
    return {"none": dataclasses.replace(cfg, mode="none"), "paper": cfg, "order_notch": notch}


def test_undamped_resonances_match_modal(params) -> None:
    f = la.resonances_hz(la.linear_drivetrain(params, damped=False))
    np.testing.assert_allclose(f, natural_frequencies_hz(params), rtol=5e-3)
    # and the peaks of the undamped frequency response sit there: |H| grows without bound
    fm = natural_frequencies_hz(params)[:2]
    h = la.linear_drivetrain(params, damped=False).frequency_response(fm * (1 + 1e-7))
    assert np.all(np.abs(h[:, 0, 0]) > 1e3 * np.abs(
        la.linear_drivetrain(params, damped=False).frequency_response(fm * 1.1)[:, 0, 0]))


def test_quasi_static_te_response_is_rigid_two_body_motion(params) -> None:
    """Below mode 1 the chain moves as two rigid bodies joined by the stiff mesh.

    Stage 1: side a = motor + pinion 1 (Ja = Im + I1, angle θa); side b = everything after the
    mesh reflected to gear 1 (Jb = I2 + I3 + (I4 + 2 Iw + Iv)(r3/r4)²). The mesh imposes
    cos β (r1 θa - r2 θb) = e, the mesh force is the only torque: Ja θa'' = -r1 F,
    Jb θb'' = r2 F. Hence θa = r1 Jb e/(cos β (r1² Jb + r2² Ja)), θb = -r2 Ja e/(cos β (...)),
    the half shafts carry T = (2 Iw + Iv)(r3/r4) θb'' = ω² (2 Iw + Iv)(r3/r4) r2 Ja e/(cos β ...)
    and the motor speed is jω θa.
    """
    d = params.drivetrain
    r1, r2 = params.stage1.base_radii_m
    r3, r4 = params.stage2.base_radii_m
    cb = math.cos(math.radians(params.stage1.helix_deg))
    ja = d.i_m + d.i_1
    jb = d.i_2 + d.i_3 + (d.i_4 + 2 * d.i_w + d.i_v) * (r3 / r4) ** 2
    den = cb * (r1**2 * jb + r2**2 * ja)
    f = 0.1
    w = 2 * math.pi * f
    torque = w**2 * (2 * d.i_w + d.i_v) * (r3 / r4) * r2 * ja / den       # N·m per m, real
    speed = 1j * w * r1 * jb / den                                         # rad/s per m
    h = la.linear_drivetrain(params).frequency_response(f)[0]
    # (f / f1)² ~ 7e-5 and the damping terms ~ω c/k ~ 1e-5: 1e-3 covers both
    np.testing.assert_allclose(h[0, 1], torque, rtol=1e-3)
    np.testing.assert_allclose(h[1, 1], speed, rtol=1e-3)
    # the same through sensitivity() without feedback, in N·m/µm and rpm/µm
    s = la.sensitivity(params, dataclasses.replace(
        load_controller_config(DEFAULT_CONFIG_PATH), mode="none"), f, "stage1")
    np.testing.assert_allclose(s.torque_closed[0], torque * 1e-6, rtol=1e-3)
    np.testing.assert_allclose(s.speed_closed[0], speed * 1e-6 * 60 / (2 * math.pi), rtol=1e-3)


def _simulate(params, config, f_hz: float, source: str, duration_s: float = 4.0,
              n_sub: int = 10) -> tuple[complex, complex]:
    """Linear sampled loop in the time domain; returns (torque, motor speed) per µm of TE.

    Plant: the continuous linear model with a current-loop lag and a sine generator for the
    TE, advanced exactly (matrix exponential) over sub-steps; the controller: the real
    ``PdController`` stepped at the loop rate on the period-mean wv (as ``run_scenario``).
    """
    a0, b0, c0 = la.linear_drivetrain(params).state_space()
    n = a0.shape[0]
    wl = 2 * math.pi * params.inverter.bandwidth_hz
    w = 2 * math.pi * f_hz
    j = 1 if source == "stage1" else 2
    amp = 1e-6
    nx = n + 3                       # (θ, ω), Te, sine generator (ξ1 = e, ξ2 = e'/ω)
    a = np.zeros((nx + 1, nx + 1))   # last column: the held T_ref
    a[:n, :n] = a0
    a[:n, n] = b0[:, 0]
    a[:n, n + 1] = b0[:, j]
    a[:n, n + 2] = w * b0[:, j + 2]
    a[n, n] = -wl
    a[n, nx] = wl
    a[n + 1, n + 2] = w
    a[n + 2, n + 1] = -w
    dt = config.loop_period_s
    phi = scipy.linalg.expm(a * dt / n_sub)
    x = np.zeros(nx + 1)
    x[n + 2] = amp                   # e = amp sin(ωt)
    pd = PdHciController(params, config.mode, dt, config=config).pd
    pd.reset(0.0, 0.0)
    active = config.mode in ("pd", "pd-hci")
    w_m = 3000 / 60 * 2 * math.pi
    c_wv = c0[3, n // 2:n]           # measured-speed weights on the angles
    k_steps = int(round(duration_s / dt))
    y = np.empty((k_steps * n_sub, 2))
    th_prev = x[:n // 2].copy()
    for k in range(k_steps):
        wv = float(c_wv @ (x[:n // 2] - th_prev)) / dt
        th_prev = x[:n // 2].copy()
        u = pd.step(0.0, wv, 0.0, w_m).torque_ref_nm if active else 0.0
        x[nx] = u
        for i in range(n_sub):
            x = phi @ x
            y[k * n_sub + i] = c0[:2] @ x[:n]
    t = np.arange(1, k_steps * n_sub + 1) * dt / n_sub
    keep = t > duration_s - 1.0
    reg = np.column_stack([np.sin(w * t[keep]), np.cos(w * t[keep]), np.ones(keep.sum())])
    coef = np.linalg.lstsq(reg, y[keep], rcond=None)[0]
    resp = (coef[0] + 1j * coef[1]) / (amp * 1e6)
    return complex(resp[0]), complex(resp[1] * 60 / (2 * math.pi))


@pytest.mark.parametrize("variant", ["none", "paper", "order_notch"])
@pytest.mark.parametrize("f_hz", [16.25, 50.0])
def test_closed_loop_matches_time_domain_simulation(params, configs, variant, f_hz) -> None:
    cfg = configs[variant]
    s = la.sensitivity(params, cfg, f_hz, "stage1")
    torque, speed = _simulate(params, cfg, f_hz, "stage1")
    # same linear loop both ways: they agree to ~1e-7; 1e-4 leaves room for the transient
    # left in the last second of the 4 s run (the open loop decays slowest)
    np.testing.assert_allclose(s.torque_closed[0], torque, rtol=1e-4)
    np.testing.assert_allclose(s.speed_closed[0], speed, rtol=1e-4)


def test_pd_trend_at_the_rotation_lines(params, configs) -> None:
    """Paper PD: intermediate-shaft line (16.25 Hz) attenuated, pinion-1 line (50 Hz) amplified
    in the half-shaft torque; the order notch removes the 50 Hz change (its zero is there)."""
    lines = la.rotation_lines_hz(params)
    np.testing.assert_allclose([lines["pinion1"], lines["intermediate"], lines["output"]],
                               [50.0, 16.25, 5.29], rtol=2e-3)
    f = np.array([lines["intermediate"], lines["pinion1"]])
    paper = la.sensitivity(params, configs["paper"], f, "stage1")
    notch = la.sensitivity(params, configs["order_notch"], f, "stage1")
    r_paper = np.abs(paper.torque_closed / paper.torque_open)
    r_notch = np.abs(notch.torque_closed / notch.torque_open)
    assert r_paper[0] < 0.5 and r_paper[1] > 1.2
    assert r_notch[0] < 0.5
    np.testing.assert_allclose(r_notch[1], 1.0, atol=1e-6)
    np.testing.assert_allclose(np.abs(notch.speed_closed[1] / notch.speed_open[1]), 1.0,
                               atol=1e-6)


def _line_amplitudes(run, freqs: tuple[float, ...]) -> np.ndarray:
    """Amplitude of the half-shaft torque at each frequency over t >= 1 s (LS fit) [N·m]."""
    keep = run.t_s >= 1.0
    t, y = run.t_s[keep], run.effort[keep, 5]
    amp = []
    for f in freqs:
        reg = np.column_stack([np.sin(2 * np.pi * f * t), np.cos(2 * np.pi * f * t),
                               np.ones_like(t), t])
        c = np.linalg.lstsq(reg, y, rcond=None)[0]
        amp.append(math.hypot(c[0], c[1]))
    return np.array(amp)


def test_nonlinear_plant_follows_the_linear_prediction(params, configs) -> None:
    """``run_scenario`` (nonlinear 7-DOF plant, time-varying mesh, speed loop, 3 s at 3000 rpm):
    the PD/none ratio of the half-shaft torque lines at 16.25 and 50 Hz follows the linear
    sensitivity ratio within 15 % (the linear model leaves out the speed loop and the mesh
    stiffness variation); the order notch leaves the 50 Hz line within 5 % of uncontrolled."""
    from ieds_controller.scenarios import load_scenario
    from ieds_controller.simulate import run_scenario

    sc = load_scenario("steady_3000rpm_40Nm")
    freqs = (16.25, 50.0)
    amp = {v: _line_amplitudes(run_scenario(params, sc, configs[v].mode, config=configs[v]),
                               freqs)
           for v in ("none", "paper", "order_notch")}
    for v in ("paper", "order_notch"):
        s = la.sensitivity(params, configs[v], np.array(freqs), "stage1")
        predicted = np.abs(s.torque_closed / s.torque_open)
        np.testing.assert_allclose(amp[v] / amp["none"], predicted, rtol=0.15)
    assert amp["paper"][0] < 0.5 * amp["none"][0] and amp["paper"][1] > 1.2 * amp["none"][1]
    np.testing.assert_allclose(amp["order_notch"][1], amp["none"][1], rtol=0.05)


@pytest.mark.parametrize("variant", ["paper", "order_notch"])
def test_margins_finite_and_positive(params, configs, variant) -> None:
    mg = la.margins(params, configs[variant])
    for v in (mg.gain_margin_db, mg.phase_margin_deg, mg.delay_margin_ms, mg.crossover_hz,
              mg.modulus_margin):
        assert math.isfinite(v) and v > 0
    # delay margin is the phase margin at its crossover in time: consistent by definition
    assert mg.delay_margin_ms <= 1e3 * math.radians(mg.phase_margin_deg) / (
        2 * math.pi * mg.crossover_hz) + 1e-9


def test_no_feedback_mode_is_open_loop(params, configs) -> None:
    s = la.sensitivity(params, configs["none"], [16.25, 50.0], "stage2")
    np.testing.assert_allclose(s.torque_closed, s.torque_open, rtol=0, atol=0)
    assert np.all(s.loop == 0)
    with pytest.raises(ValueError):
        la.sensitivity(params, configs["paper"], 10.0, "stage3")


def test_plot_writes_png(params, configs, tmp_path) -> None:
    out = la.plot_loop(params, {"none": configs["none"], "paper PD": configs["paper"],
                                "order_notch PD": configs["order_notch"]}, tmp_path)
    assert out["loop_sensitivity"].name == "loop_sensitivity.png"
    assert out["loop_sensitivity"].stat().st_size > 10_000

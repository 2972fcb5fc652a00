"""PD pole placement, HCI and speed-loop synthesis (Table 5 gains and poles)."""
from __future__ import annotations

import dataclasses
import math
import warnings

import control
import numpy as np
import pytest

from ieds_controller import synthesis as syn
from ieds_controller.errors import SynthesisError
from ieds_plant.params import load_params
from ieds_plant.reduction import Reduction2Dof, reduce_2dof


@pytest.fixture(scope="module")
def paper():
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        return load_params("paper")


def _independent_closed_loop(b1, b0, a1, a0, g: syn.PdGains):
    """python-control: w_v'/T_target for T_ref = T_target + C e, e = T_target - Gain w_v'.

    w_v' = G T_ref = G (1 + C) T_target - G Gain C w_v'  =>  feedback(G, Gain C) (1 + C).
    """
    plant = control.tf([b1, b0], [1.0, a1, a0])
    c = control.tf([g.kd, g.kp], [1.0])
    return control.feedback(plant, g.gain * c) * (1 + c)


def _assert_poles_equal(got, want, scale: float, tol: float = 1e-6) -> None:
    def key(z: complex) -> tuple[float, float]:
        return round(z.real / scale, 6), z.imag

    got = sorted((complex(p) for p in got), key=key)
    want = sorted((complex(p) for p in want), key=key)
    assert len(got) == len(want)
    # a double root is ill-conditioned (error ~ sqrt(eps) |p|): compare relative to the scale
    for a, b in zip(got, want):
        assert abs(a - b) / scale < tol, (got, want)


def test_table5_gains_match_the_paper_within_5_percent() -> None:
    red = Reduction2Dof.table5()
    g = syn.synthesize_pd(red, gain=1.5, zeta=1.0)
    assert g.kp == pytest.approx(1.51, rel=0.05)
    assert g.kd == pytest.approx(0.46, rel=0.05)
    assert g.omega == pytest.approx(red.wn)
    # the paper's printed (rounded) transfer function gives 1.56 / 0.470
    tf = syn.PAPER_TF_TABLE5
    g2 = syn.synthesize_pd_coeffs(tf["b1"], tf["b0"], tf["a1"], tf["a0"], gain=1.5, zeta=1.0)
    assert g2.kp == pytest.approx(1.5598, abs=1e-3)
    assert g2.kd == pytest.approx(0.4703, abs=1e-3)
    assert g2.kp == pytest.approx(1.51, rel=0.05) and g2.kd == pytest.approx(0.46, rel=0.05)
    # and the closed loop is the paper's s^2 + 120.41 s + 3628.4 (to its printed digits)
    num, den = syn.closed_loop_tf(tf, g2)
    np.testing.assert_allclose(den, syn.PAPER_PD["den"], rtol=1e-3)


def test_table5_closed_loop_poles_equal_target_checked_with_python_control() -> None:
    red = Reduction2Dof.table5()
    g = syn.synthesize_pd(red)
    cl = _independent_closed_loop(red.b1, red.b0, red.two_xi_wn, red.wn2, g)
    target = g.target_poles()
    assert target == [complex(-red.wn, 0)] * 2 or all(
        abs(p + red.wn) < 1e-9 * red.wn for p in target)
    _assert_poles_equal(control.poles(cl), target, red.wn)
    _assert_poles_equal(syn.closed_loop_poles(red, g), target, red.wn)
    # same transfer function as ours (normalised)
    num_pc = np.array(cl.num[0][0], float)
    den_pc = np.array(cl.den[0][0], float)
    num, den = syn.closed_loop(red, g)
    np.testing.assert_allclose(den_pc / den_pc[0], den, rtol=1e-12)
    np.testing.assert_allclose(num_pc / den_pc[0], num, rtol=1e-12)
    # characteristic polynomial equals the target polynomial (well conditioned: 1e-12)
    np.testing.assert_allclose(den, g.target_den, rtol=1e-12)


@pytest.mark.parametrize("zeta, omega", [(0.7, 40.0), (1.0, 90.0), (0.5, 60.0), (2.0, 30.0)])
def test_arbitrary_targets_are_placed_exactly(zeta: float, omega: float) -> None:
    red = Reduction2Dof.table5()
    g = syn.synthesize_pd(red, gain=1.5, zeta=zeta, omega_rad_s=omega)
    cl = _independent_closed_loop(red.b1, red.b0, red.two_xi_wn, red.wn2, g)
    _assert_poles_equal(control.poles(cl), g.target_poles(), omega, tol=1e-6)
    assert np.allclose(syn.closed_loop(red, g).den, g.target_den, rtol=1e-12)


def test_our_reductions_of_the_paper_set(paper) -> None:
    for tooth in (True, False):
        red = reduce_2dof(paper, use_tooth_ratio=tooth)
        g = syn.synthesize_pd(red)
        cl = _independent_closed_loop(red.b1, red.b0, red.two_xi_wn, red.wn2, g)
        _assert_poles_equal(control.poles(cl), [complex(-red.wn, 0)] * 2, red.wn)
        assert 1.0 < g.kp < 2.0 and 0.2 < g.kd < 0.6


def test_gains_follow_parameter_changes(paper) -> None:
    red = reduce_2dof(paper, use_tooth_ratio=False)
    stiffer = dataclasses.replace(paper, drivetrain=dataclasses.replace(paper.drivetrain,
                                                                        k_a=2 * 8.5e3))
    red2 = reduce_2dof(stiffer, use_tooth_ratio=False)
    g1, g2 = syn.synthesize_pd(red), syn.synthesize_pd(red2)
    assert red2.wn > red.wn and g2.omega == pytest.approx(red2.wn)
    assert (g1.kp, g1.kd) != pytest.approx((g2.kp, g2.kd))
    _assert_poles_equal(syn.closed_loop_poles(red2, g2), [complex(-red2.wn, 0)] * 2, red2.wn)


def test_derivative_on_measurement_has_the_same_poles() -> None:
    red = Reduction2Dof.table5()
    g = syn.synthesize_pd(red)
    n_e, d_e = syn.closed_loop_tf(red, g, derivative_on="error")
    n_m, d_m = syn.closed_loop_tf(red, g, derivative_on="measurement")
    np.testing.assert_allclose(d_e, d_m)
    assert n_m[0] == 0.0 and n_e[0] > 0
    assert n_m[2] == pytest.approx(n_e[2])           # same static gain
    with pytest.raises(SynthesisError, match="derivative_on"):
        syn.closed_loop_tf(red, g, derivative_on="both")


def test_invalid_synthesis_inputs_are_refused() -> None:
    with pytest.raises(SynthesisError, match="b0"):
        syn.synthesize_pd_coeffs(0.1, -1.0, 3.0, 3600.0)
    with pytest.raises(SynthesisError, match="gain"):
        syn.synthesize_pd_coeffs(0.1, 180.0, 3.0, 3600.0, gain=0.0)
    with pytest.raises(SynthesisError, match="omega"):
        syn.synthesize_pd_coeffs(0.1, 180.0, 3.0, 3600.0, omega_rad_s=float("nan"))
    with pytest.raises(SynthesisError, match="a1"):
        syn.synthesize_pd_coeffs(0.1, 180.0, -3.0, 3600.0)
    with pytest.raises(SynthesisError, match="PdGains.gain"):
        syn.PdGains(kp=1.0, kd=0.1, gain=-1.0, zeta=1.0, omega=60.0)
    # a target whose damping needs 1 + Gain Kd b1 <= 0 (improper closed loop) is refused
    with pytest.raises(SynthesisError, match="leading coefficient"):
        syn.synthesize_pd_coeffs(0.17, 185.96, 3.35, 3628.46, zeta=10.0, omega_rad_s=100.0)


def test_analysis_summary_for_ieds_analyze(paper) -> None:
    s = syn.analysis_summary(paper)
    assert set(s["pd_gains_table5"]) >= {"Kp", "Kd", "Gain"}
    assert s["pd_gains_table5"]["Gain"] == 1.5
    poles = s["closed_loop_poles_table5"]
    assert len(poles) == 2 and all(len(p) == 2 for p in poles)
    assert poles[0][0] == pytest.approx(-60.2368, abs=1e-3)
    for key in ("pd_gains_paper_tf", "pd_gains_ours_tooth", "pd_gains_ours_kinematic",
                "closed_loop_poles_paper_gains", "closed_loop_den_paper_printed"):
        assert key in s
    import json
    json.dumps(s)       # JSON-ready
    # the paper's own gains do not place a double pole exactly (their rounding): near it
    pg = s["closed_loop_poles_paper_gains"]
    assert all(abs(complex(*p) + 60.2) < 15 for p in pg)


def test_hci_design_both_branches(paper) -> None:
    g = syn.synthesize_hci(paper)
    m = paper.motor
    l0 = 0.5 * (m.ld_h + m.lq_h)
    r_inner = 2 * math.pi * paper.inverter.bandwidth_hz * l0
    assert g.r_model_ohm == pytest.approx(m.rs_ohm + r_inner)
    assert g.l_model_h == pytest.approx(l0)
    wc, wf = 2 * math.pi * 5.0, 2 * math.pi * paper.inverter.harmonic_lpf_hz
    # R/L = 2540 rad/s > wf: zero on the filter pole
    assert g.prop_ratio == pytest.approx(wc / wf) and g.kp_l_v_per_a == 0.0
    assert g.integral_rate_rad_s == pytest.approx(wc)
    assert g.ki_v_per_as == pytest.approx(wc * g.r_model_ohm)
    assert g.crossover_hz == pytest.approx(5.0, rel=0.05)
    assert g.phase_margin_deg > 80
    assert syn.synthesize_hci(paper, lpf_order=2).phase_margin_deg > 80
    with pytest.raises(SynthesisError, match="lpf_order"):
        syn.synthesize_hci(paper, lpf_order=3)
    vlim = (1 - paper.inverter.voltage_margin) * paper.inverter.v_dc_v / math.sqrt(3)
    assert g.voltage_limit_v == pytest.approx(vlim)
    # an inverter loop blind to harmonics: slow electrical pole, zero on it
    g0 = syn.synthesize_hci(paper, inner_loop_resistance_ohm=0.0)
    assert g0.prop_ratio == 0.0 and g0.kp_l_v_per_a == pytest.approx(wc * l0)
    assert g0.phase_margin_deg > 60
    with pytest.raises(SynthesisError):
        syn.synthesize_hci(paper, bandwidth_hz=0.0)
    with pytest.raises(SynthesisError):
        syn.synthesize_hci(paper, inner_loop_resistance_ohm=-1.0)


def test_loop_margins_on_a_known_loop() -> None:
    # L = 100/(s (s + 10)): crossover ~7.86 rad/s, PM 51.8 deg, no -180 crossing
    mg = syn.loop_margins(lambda w: 100 / (1j * w * (1j * w + 10)), 0.01, 1000)
    assert mg["crossover_rad_s"] == pytest.approx(7.86, rel=1e-2)
    assert mg["phase_margin_deg"] == pytest.approx(51.8, abs=0.3)
    assert mg["gain_margin_db"] == math.inf
    # with 0.1 s delay the phase crosses -180: finite gain margin
    mg = syn.loop_margins(lambda w: 1 / (1j * w) * np.exp(-0.1j * w), 0.01, 100)
    assert mg["phase_margin_deg"] == pytest.approx(90 - math.degrees(0.1), abs=0.2)
    assert mg["gain_margin_db"] == pytest.approx(-20 * math.log10(1 / (math.pi / 2 / 0.1)),
                                                 abs=0.1)

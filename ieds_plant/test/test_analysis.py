"""Modal analysis, mesh calibration, critical speeds and the 2-DOF reduction vs the paper."""
from __future__ import annotations

import math

import numpy as np
import pytest
import scipy.signal
import yaml

from ieds_plant.analysis.campbell import (
    PAPER_CRITICAL_SPEEDS_RPM,
    critical_speed_rpm,
    critical_speeds_rpm,
    excitation_orders,
    order_key,
)
from ieds_plant.analysis.modal import (
    DOF_NAMES,
    TABLE4_HZ,
    Dof,
    calibrate_mesh_stiffness,
    iso_params,
    mass_matrix,
    modal_analysis,
    stiffness_matrix,
)
from ieds_plant.analysis.report import format_report, run_analysis, to_json_dict
from ieds_plant.errors import ParameterError
from ieds_plant.gears import mesh_stiffness
from ieds_plant.params import CONFIG_DIR, load_params
from ieds_plant.reduction import TABLE5, Reduction2Dof, reduce_2dof

T4 = np.array(TABLE4_HZ)


@pytest.fixture(scope="module")
def paper():
    return load_params("paper", warn=False)


@pytest.fixture(scope="module")
def consistent():
    return load_params("consistent", warn=False)


def _rel(a, b):
    return np.asarray(a) / np.asarray(b) - 1.0


# ---- modal analysis -----------------------------------------------------------------------
def test_dof_order_defined_once():
    assert DOF_NAMES == ("motor", "stage1_pinion", "stage1_gear", "stage2_pinion",
                         "stage2_gear", "wheel", "vehicle")
    assert [int(d) for d in Dof] == list(range(7))


def test_calibration_regression_natural_frequencies_vs_table4(paper):
    """A calibration regression, not agreement: the mesh stiffness scales of paper.yaml are
    fitted to Table 4 (modes 4-6), so this checks that the fit still holds."""
    f = modal_analysis(paper).frequencies_hz
    assert f.shape == (6,) and np.all(np.diff(f) > 0)
    err = np.abs(_rel(f, T4))
    assert np.all(err[:2] < 0.03), err
    assert np.all(err[2:] < 0.10), err


def test_iso_alone_misses_modes_4_to_6(paper):
    """Regression of the documented ISO 6336 numbers (scale 1): mode 5 is far off."""
    f = modal_analysis(iso_params(paper)).frequencies_hz
    np.testing.assert_allclose(f, [11.565, 40.321, 464.55, 998.66, 2408.2, 3855.4], rtol=1e-3)
    assert abs(_rel(f[4], T4[4])) > 0.3


def test_rigid_body_mode(paper):
    m = modal_analysis(paper)
    assert m.rigid_frequency_hz < 1e-3
    refl = m.rigid_shape * m.motor_side_ratio
    np.testing.assert_allclose(refl, refl[0], rtol=1e-6)
    # K annihilates a rigid rotation
    assert np.max(np.abs(m.stiffness @ (1.0 / m.motor_side_ratio))) < 1e-6 * np.abs(
        m.stiffness).max()


def test_mode_shapes_m_orthonormal(paper):
    m = modal_analysis(paper)
    phi = np.column_stack([m.rigid_shape, m.shapes])
    np.testing.assert_allclose(phi.T @ m.mass @ phi, np.eye(7), atol=1e-9)
    kk = phi.T @ m.stiffness @ phi
    np.testing.assert_allclose(kk, np.diag(m.eigenvalues_rad2_s2),
                               atol=1e-9 * m.eigenvalues_rad2_s2.max())
    s = m.shapes_motor_side()
    np.testing.assert_allclose(np.abs(s).max(axis=0), 1.0)
    assert np.all(s[np.argmax(np.abs(s), axis=0), range(6)] > 0)


@pytest.mark.parametrize("name", ["paper", "consistent"])
def test_independent_eigenvalues(name):
    """Assemble K entry by entry from the equations of motion; solve M^-1/2 K M^-1/2."""
    p = load_params(name, warn=False)
    d = p.drivetrain
    r1, r2 = p.stage1.base_radii_m
    r3, r4 = p.stage2.base_radii_m
    c1 = mesh_stiffness(p.stage1).mean_n_per_m * math.cos(math.radians(p.stage1.helix_deg))
    c2 = mesh_stiffness(p.stage2).mean_n_per_m * math.cos(math.radians(p.stage2.helix_deg))
    k = np.zeros((7, 7))
    k[0, 0], k[0, 1] = d.k_mot, -d.k_mot
    k[1, 1], k[1, 2] = d.k_mot + c1 * r1**2, -c1 * r1 * r2
    k[2, 2], k[2, 3] = c1 * r2**2 + d.k_mid, -d.k_mid
    k[3, 3], k[3, 4] = d.k_mid + c2 * r3**2, -c2 * r3 * r4
    k[4, 4], k[4, 5] = c2 * r4**2 + 2 * d.k_a, -2 * d.k_a
    k[5, 5], k[5, 6] = 2 * d.k_a + 2 * d.k_w, -2 * d.k_w
    k[6, 6] = 2 * d.k_w
    k = np.triu(k) + np.triu(k, 1).T
    inertia = np.array([d.i_m, d.i_1, d.i_2, d.i_3, d.i_4, 2 * d.i_w, d.i_v])
    np.testing.assert_allclose(stiffness_matrix(p), k, rtol=1e-12, atol=1e-6)
    np.testing.assert_allclose(np.diag(mass_matrix(p)), inertia)
    s = 1.0 / np.sqrt(inertia)
    lam = np.linalg.eigvalsh(s[:, None] * k * s[None, :])
    f_ref = np.sqrt(np.clip(lam[1:], 0, None)) / (2 * math.pi)
    np.testing.assert_allclose(modal_analysis(p).frequencies_hz, f_ref, rtol=1e-9)
    assert abs(lam[0]) < 1e-6 * lam[-1]


def test_stiffness_matrix_rejects_bad_mesh_stiffness(paper):
    with pytest.raises(ParameterError, match=r"mesh_n_per_m.*-1"):
        stiffness_matrix(paper, (-1.0, 1e9))


# ---- calibration --------------------------------------------------------------------------
@pytest.fixture(scope="module")
def fit(paper):
    return calibrate_mesh_stiffness(paper)


def test_paper_yaml_scales_are_the_fit(fit):
    """paper.yaml's two stiffness_scale values are computed by the calibration, not typed."""
    raw = yaml.safe_load((CONFIG_DIR / "paper.yaml").read_text())
    assert raw["stage1"]["stiffness_scale"] == pytest.approx(fit.scale1, rel=2e-5)
    assert raw["stage2"]["stiffness_scale"] == pytest.approx(fit.scale2, rel=2e-5)
    assert fit.max_err < 0.10


def test_calibration_result(paper, fit):
    s1, s2, freqs, max_err = fit     # a 4-tuple
    assert (s1, s2) == (fit.scale1, fit.scale2)
    np.testing.assert_allclose(freqs, modal_analysis(paper).frequencies_hz, rtol=1e-4)
    assert max_err == pytest.approx(np.max(np.abs(_rel(freqs[2:], T4[2:]))))
    assert max_err == pytest.approx(0.087, abs=1e-3)


def test_calibration_ignores_incoming_scales(paper, fit):
    other = calibrate_mesh_stiffness(paper.with_overrides({"stage1.stiffness_scale": 3.0}))
    assert other.scale1 == pytest.approx(fit.scale1, rel=1e-6)
    assert other.scale2 == pytest.approx(fit.scale2, rel=1e-6)
    assert calibrate_mesh_stiffness(iso_params(paper)).scale1 == pytest.approx(fit.scale1,
                                                                                rel=1e-6)


def test_calibration_is_minimax(paper, fit):
    """No nearby pair of scales has a smaller worst error over modes 3-6."""
    base = iso_params(paper)
    for d1 in (-0.01, 0.0, 0.01):
        for d2 in (-0.01, 0.0, 0.01):
            if d1 == d2 == 0.0:
                continue
            p = base.with_overrides({"stage1.stiffness_scale": fit.scale1 * (1 + d1),
                                     "stage2.stiffness_scale": fit.scale2 * (1 + d2)})
            err = np.max(np.abs(_rel(modal_analysis(p).frequencies_hz[2:], T4[2:])))
            assert err > fit.max_err


def test_calibration_rejects_bad_input(paper):
    with pytest.raises(ParameterError, match=r"target.*-5"):
        calibrate_mesh_stiffness(paper, target=(1, 2, 3, 4, 5, -5))
    with pytest.raises(ParameterError, match=r"modes.*\(7,"):
        calibrate_mesh_stiffness(paper, modes=(7, 3))


def test_consistent_is_pure_iso(consistent):
    assert consistent.stage1.stiffness_scale == consistent.stage2.stiffness_scale == 1.0


def test_report_always_shows_iso_frequencies(paper):
    res = run_analysis("paper")
    iso = modal_analysis(iso_params(paper)).frequencies_hz
    data = to_json_dict(res)
    np.testing.assert_allclose(data["natural_frequencies_iso_hz"], iso)
    np.testing.assert_allclose(data["mesh_stiffness_iso_n_per_m"]["stage1"],
                               mesh_stiffness(iso_params(paper).stage1).mean_n_per_m)
    text = format_report(res)
    assert "ISO only" in text
    for f in iso:
        assert f"{f:.2f}" in text
    for t in TABLE4_HZ:
        assert f"{t:.2f}" in text


def test_report_calibrate_now(paper, fit):
    res = run_analysis(iso_params(paper), calibrate_mesh=True)
    assert res.calibration is not None
    assert res.params.stage1.stiffness_scale == pytest.approx(fit.scale1)
    text = format_report(res)
    assert "fitting" in text and f"{fit.scale1:.6g}" in text and f"{fit.scale2:.6g}" in text


def test_report_captures_ratio_warnings():
    res = run_analysis("paper")
    assert len(res.warnings) == 2
    assert "3.0771" in res.warnings[0] and "3.0000" in res.warnings[0]
    assert "3.0717" in res.warnings[1] and "2.8333" in res.warnings[1]
    assert run_analysis("consistent").warnings == ()


# ---- critical speeds ----------------------------------------------------------------------
def test_critical_speeds_formula(paper):
    f = modal_analysis(paper).frequencies_hz
    orders = excitation_orders(paper)
    table = critical_speeds_rpm(f, orders)
    keys = {o.key for o in orders}
    stage2_mesh = paper.stage2.z_p / paper.stage1.radius_ratio
    assert keys == {"11", "34", "24", "23", order_key(stage2_mesh)}
    for o in orders:
        np.testing.assert_allclose(table[o.key], 60.0 * f / o.order, rtol=1e-12)
    assert critical_speed_rpm(11.28, 11) == pytest.approx(61.527, abs=1e-3)
    with pytest.raises(ParameterError, match="order"):
        critical_speed_rpm(10.0, 0.0)


def test_paper_critical_speeds_are_60_fn_over_r():
    """The speeds in the paper's text follow n* = 60 fn / r (Pn drops out), to 0.1 %
    (809.27 for order 34 / mode 3 is 0.07 % off) - except 7828.73 (order 34 / mode 6)."""
    for key, speeds in PAPER_CRITICAL_SPEEDS_RPM.items():
        for j, n in enumerate(speeds):
            if n is None:
                continue
            expected = 60.0 * T4[j] / int(key)
            if key == "34" and j == 5:
                assert n / expected - 1 > 0.02      # inconsistent with Table 4's 4319.99
            else:
                assert n == pytest.approx(expected, rel=1e-3), (key, j)


def test_consistent_stage2_mesh_order(consistent):
    keys = [o.key for o in excitation_orders(consistent)]
    assert "10" in keys     # z3 / i1 = 30 / 3


# ---- 2-DOF reduction and transfer function ------------------------------------------------
def test_reduction_from_table2(paper):
    red = reduce_2dof(paper)
    assert red.Ive == 161.8
    assert red.ke == pytest.approx(TABLE5["ke"], rel=0.01)
    assert red.ke == pytest.approx(TABLE5["ke"], rel=5e-4)
    assert red.Ime == pytest.approx(0.0310, abs=1e-4)
    assert red.ce == pytest.approx(10.86, abs=0.01)
    assert red.ig == pytest.approx(8.5)


def test_table5_transfer_function():
    t5 = Reduction2Dof.table5()
    num, den = t5.transfer_function()
    np.testing.assert_allclose(num, [0.17, 185.96], rtol=0.01)
    np.testing.assert_allclose(den, [1.0, 3.35, 3628.46], rtol=0.01)
    poles = sorted(t5.poles(), key=lambda p: p.imag)
    assert poles[1].real == pytest.approx(-1.68, abs=0.01)
    assert poles[1].imag == pytest.approx(60.2, abs=0.05)
    assert poles[0] == pytest.approx(poles[1].conjugate())
    assert t5.xi == pytest.approx(0.028, abs=5e-4)
    assert 2 * t5.xi == pytest.approx(0.0556, abs=2e-4)    # the paper's printed "xi"


def test_transfer_function_matches_state_space():
    """The paper's state-space model (x = [wm, wv, theta]) gives s G(s) = b1 s + b0 / den."""
    t5 = Reduction2Dof.table5()
    ime, ive, ke, ce, ig = t5.Ime, t5.Ive, t5.ke, t5.ce, t5.ig
    a = np.array([[-ce / (ime * ig**2), ce / (ime * ig), -ke / (ime * ig)],
                  [ce / (ive * ig), -ce / ive, ke / ive],
                  [1.0 / ig, -1.0, 0.0]])
    b = np.array([[1.0 / ime], [0.0], [0.0]])
    c = np.array([[0.0, 1.0, 0.0]])
    num_ss, den_ss = scipy.signal.ss2tf(a, b, c, np.zeros((1, 1)))
    num, den = t5.transfer_function()
    # wv/Tm = (b1 s + b0) / (s (s² + a1 s + a0))
    np.testing.assert_allclose(den_ss, np.r_[den, 0.0], rtol=1e-9, atol=1e-9)
    np.testing.assert_allclose(num_ss[0][-2:], num, rtol=1e-9)
    assert abs(num_ss[0][0]) < 1e-9 and abs(num_ss[0][1]) < 1e-9


def test_json_report_keys():
    data = to_json_dict(run_analysis("paper"))
    assert len(data["natural_frequencies_hz"]) == 6
    assert data["transfer_function_table5"]["den"][0] == 1.0
    assert set(data["reduction_from_table2"]) == {"Ime", "Ive", "ke", "ce", "ig"}
    assert data["damping_ratio_table5"] == pytest.approx(0.0278, abs=1e-4)

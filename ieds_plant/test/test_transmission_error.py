"""Transmission-error model: each component against an analytic case or the standard's formula."""
from __future__ import annotations

import math
import warnings

import numpy as np
import pytest

from ieds_plant import core
from ieds_plant.params import GearStageParams, load_params
from ieds_plant.plant import MESH_TABLE_SAMPLES
from ieds_plant.transmission_error import (
    helical_loaded_factor,
    iso1328_deviations,
    te_spectrum,
    te_table,
    te_value,
)


def _paper():
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        return load_params("paper")


def test_iso1328_grade5_formulas_by_hand():
    """Stage-1 pinion: d = 23 x 1.41 / cos 20° = 34.51 mm, K = 0.4 (eps_gamma > 4)."""
    d = 23 * 1.41 / math.cos(math.radians(20.0))
    dev = iso1328_deviations(23, 1.41, 20.0, eps_gamma=5.1)
    f_pt = 0.3 * (1.41 + 0.4 * d**0.5) + 4.0
    f_a = 3.2 * 1.41**0.5 + 0.22 * d**0.5 + 0.7
    np.testing.assert_allclose([dev.f_pt_um, dev.f_alpha_um, dev.f_p_um, dev.f_i_tooth_um],
                               [f_pt, f_a, 0.3 * 1.41 + 1.25 * d**0.5 + 7.0,
                                0.4 * (4.3 + f_pt + f_a)], rtol=1e-12)
    assert dev.f_i_total_um == pytest.approx(dev.f_p_um + dev.f_i_tooth_um)
    # one grade coarser multiplies every value by sqrt(2); K rises below eps_gamma = 4
    assert iso1328_deviations(23, 1.41, 20.0, 5.1, grade=6).f_p_um == pytest.approx(
        dev.f_p_um * math.sqrt(2.0))
    low = iso1328_deviations(23, 1.41, 20.0, eps_gamma=2.0)
    assert low.f_i_tooth_um == pytest.approx(0.2 * 6.0 / 2.0 * (4.3 + f_pt + f_a))


def test_helical_loaded_factor_is_the_contact_line_average():
    """|sinc|: 1 for spur, 0 at whole overlap ratios, and the numerical average otherwise."""
    assert helical_loaded_factor(0.0, 1) == 1.0
    assert helical_loaded_factor(2.0, 1) == pytest.approx(0.0, abs=1e-12)
    eb = 2.47
    s = np.linspace(0.0, eb, 200001)          # positions along one contact line [pitches]
    avg = abs(np.trapezoid(np.sin(2 * np.pi * (s + 0.3)), s) / eb)
    # the average over the line of sin(2 pi (u + s)) has amplitude |sinc(eps_beta)|
    amp = max(abs(np.trapezoid(np.sin(2 * np.pi * (s + u)), s) / eb)
              for u in np.linspace(0, 1, 101))
    assert amp == pytest.approx(helical_loaded_factor(eb, 1), rel=1e-3)
    assert avg <= amp + 1e-9


def test_budget_split_adds_up_to_e0_per_gear():
    st = _paper().stage2
    spec = te_spectrum(st.__class__(**{**st.__dict__, "te_long_wave_share": None,
                                       "te_pinion_share": None}))
    e0 = st.e0_um * 1e-6
    total = spec.runout_p_m + spec.runout_g_m + sum(spec.mesh_unloaded_m)
    assert total == pytest.approx(2.0 * e0)          # each gear carries e0
    assert 0.6 < spec.long_wave_share < 0.9            # F'i is dominated by the long wave
    assert spec.mesh_m[0] == pytest.approx(spec.mesh_unloaded_m[0] * spec.loaded_factor[0])


def test_literal_is_eq10_as_printed():
    st = GearStageParams(te_model="literal", e0_um=6.0, em_um=0.5, error_phase_rad=0.3)
    spec = te_spectrum(st)
    assert not spec.has_long_wave
    th = np.linspace(0.0, 2 * np.pi / st.z_p, 7)
    np.testing.assert_allclose(te_value(spec, st.z_p, th, 0.0),
                               0.5e-6 + 6e-6 * np.sin(st.z_p * th + 0.3), rtol=1e-12)


def test_kernel_lookup_matches_direct_evaluation():
    """The tabulated TE and its time derivative equal the closed form (1024 rows: < 1e-4)."""
    st = GearStageParams(e0_um=8.0, te_long_wave_share=0.7, te_pinion_share=0.4,
                         te_runout_phase_p_rad=0.4, te_runout_phase_g_rad=-1.1,
                         te_am_index=0.3, te_mesh_h2_ratio=0.5, loaded_te_factor=0.8)
    spec = te_spectrum(st)
    table = te_table(spec, st.z_p, np.full(8, 1e9), MESH_TABLE_SAMPLES)
    rng = np.random.default_rng(1)
    for th_p, th_g, w_p, w_g in rng.uniform([-50, -50, -400, -100], [50, 50, 400, 100],
                                            (20, 4)):
        k, e, edot = core.transmission_error(table, float(st.z_p), float(spec.long_wave_mask),
                                                th_p, th_g, w_p, w_g)
        h = 1e-7
        e_ref = te_value(spec, st.z_p, th_p, th_g)
        edot_ref = (te_value(spec, st.z_p, th_p + h * w_p, th_g + h * w_g)
                    - te_value(spec, st.z_p, th_p - h * w_p, th_g - h * w_g)) / (2 * h)
        assert k == pytest.approx(1e9)
        amp = 2 * st.e0_um * 1e-6
        assert abs(e - e_ref) < 1e-4 * amp
        assert abs(edot - edot_ref) < 2e-3 * amp * (abs(w_p) * st.z_p + abs(w_g))


@pytest.mark.parametrize("component", ["pinion runout", "gear runout", "mesh order"])
def test_each_component_on_a_rigid_pair_gives_the_kinematic_speed_ripple(component):
    """A stiff mesh driven at constant pinion speed: r_g w_g = r_p w_p - (de/dt) / cos b, so a
    component A sin(n th) of angular speed n w gives a gear-speed ripple A n w / (cos b r_g)."""
    kw = {"pinion runout": dict(te_long_wave_share=1.0, te_pinion_share=1.0),
          "gear runout": dict(te_long_wave_share=1.0, te_pinion_share=0.0),
          "mesh order": dict(te_long_wave_share=0.0, loaded_te_factor=1.0)}[component]
    st = GearStageParams(e0_um=5.0, rb_p_mm=16.0, rb_g_mm=48.0, backlash_um=0.0, **kw)
    spec = te_spectrum(st)
    table = te_table(spec, st.z_p, np.full(8, 1e9), MESH_TABLE_SAMPLES)
    rp, rg = st.base_radii_m
    cb = math.cos(math.radians(st.helix_deg))
    ig, k, wp = 0.05, 1e10, 100.0
    cg = 2 * 0.2 * math.sqrt(k * ig / rg**2)
    dt = 2e-6
    # one whole revolution of the slowest body involved, after a settling revolution
    rev = 2 * math.pi / (wp * rp / rg if component == "gear runout" else wp)
    n_rev = int(round(rev / dt))
    th_g, w_g = 0.0, rp * wp / rg
    ws = np.empty(2 * n_rev)
    for i in range(2 * n_rev):          # semi-implicit Euler, pinion angle prescribed
        th_p = wp * i * dt
        _, e, edot = core.transmission_error(table, float(st.z_p), float(spec.long_wave_mask),
                                             th_p, th_g, wp, w_g)
        f = core.mesh(k, e, edot, rp, rg, cb, 0.0, cg, th_p, th_g, wp, w_g)
        w_g += dt * rg * f / ig
        th_g += dt * w_g
        ws[i] = w_g
    tail = ws[n_rev:]
    amp, rate = {"pinion runout": (spec.runout_p_m, wp),
                 "gear runout": (spec.runout_g_m, rp * wp / rg),
                 "mesh order": (spec.mesh_m[0], st.z_p * wp)}[component]
    assert amp > 0
    # a mesh-order line at 366 Hz sits well below the 3.4 kHz mesh mode (+1.2 % dynamic gain)
    np.testing.assert_allclose(0.5 * np.ptp(tail), amp * rate / (cb * rg), rtol=0.03)
    np.testing.assert_allclose(tail.mean(), rp * wp / rg, rtol=1e-6)


def test_bad_model_name_is_refused():
    with pytest.raises(ValueError, match="te_model = 'sine'"):
        GearStageParams(te_model="sine")


def test_kernel_mask_skips_only_empty_blocks():
    """Each block switched on alone gives the closed form; the mask names exactly those blocks."""
    cases = [dict(te_pinion_share=1.0), dict(te_pinion_share=0.0),
             dict(te_pinion_share=0.3, te_am_index=0.5, loaded_te_factor=1.0,
                  te_long_wave_share=0.6)]
    for kw in cases:
        st = GearStageParams(e0_um=4.0, **{"te_long_wave_share": 1.0, **kw})
        spec = te_spectrum(st)
        table = te_table(spec, st.z_p, np.full(8, 1e9), MESH_TABLE_SAMPLES)
        want = ((core.TE_LW_PINION if spec.runout_p_m else 0)
                | (core.TE_LW_GEAR if spec.runout_g_m else 0)
                | (core.TE_LW_MODULATION if spec.am_index else 0))
        assert spec.long_wave_mask == want
        for th_p, th_g in ((0.3, 1.7), (-4.0, 2.2)):
            _, e, _ = core.transmission_error(table, float(st.z_p), float(want), th_p, th_g,
                                              1.0, 1.0)
            assert abs(e - te_value(spec, st.z_p, th_p, th_g)) < 1e-4 * 8e-6

"""Gear geometry and ISO 6336 mesh stiffness against independent formulas."""
from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest

from ieds_plant.gears import TABLE_SAMPLES, mesh_damping, mesh_geometry, mesh_stiffness
from ieds_plant.params import GearStageParams, load_params


@pytest.fixture(scope="module")
def stages():
    p = load_params("paper", warn=False)
    return {"stage1": p.stage1, "stage2": p.stage2}


def _roll_angle_contact_ratios(st: GearStageParams) -> tuple[float, float]:
    """eps_alpha from the roll angles z (tan alpha_a - tan alpha_t) / 2 pi; eps_beta from
    b tan(beta_b) / p_bt."""
    beta = math.radians(st.helix_deg)
    alpha_t = math.atan(math.tan(math.radians(st.pressure_deg)) / math.cos(beta))
    mt = st.module_mm / math.cos(beta)
    eps_a = 0.0
    for z in (st.z_p, st.z_g):
        d = z * mt
        da = d + 2 * st.module_mm
        alpha_a = math.acos(d * math.cos(alpha_t) / da)
        eps_a += z * (math.tan(alpha_a) - math.tan(alpha_t))
    eps_a /= 2 * math.pi
    beta_b = math.atan(math.tan(beta) * math.cos(alpha_t))
    p_bt = math.pi * mt * math.cos(alpha_t)
    eps_b = st.face_width_mm * math.tan(beta_b) / p_bt
    return eps_a, eps_b


@pytest.mark.parametrize("name", ["stage1", "stage2"])
def test_contact_ratios_independent(stages, name):
    st = stages[name]
    g = mesh_geometry(st)
    eps_a, eps_b = _roll_angle_contact_ratios(st)
    assert g.eps_alpha == pytest.approx(eps_a, rel=1e-9)
    assert g.eps_beta == pytest.approx(eps_b, rel=1e-9)
    assert 1.0 < g.eps_alpha < 2.0
    assert g.eps_gamma == pytest.approx(g.eps_alpha + g.eps_beta)


@pytest.mark.parametrize("name", ["stage1", "stage2"])
def test_geometry_uses_tooth_data(stages, name):
    st = stages[name]
    g = mesh_geometry(st)
    assert g.rb_p_m * 1e3 == pytest.approx(st.geometric_base_radius_mm(st.z_p), rel=1e-12)
    assert g.rb_g_m / g.rb_p_m == pytest.approx(st.tooth_ratio, rel=1e-12)
    assert g.centre_distance_m == pytest.approx(g.r_p_m + g.r_g_m)


def test_spur_table_is_two_level_square_wave():
    spur = GearStageParams(helix_deg=0.0)
    ms = mesh_stiffness(spur)
    g = ms.geometry
    assert g.eps_beta == 0.0
    levels = np.unique(np.round(ms.table / ms.mean_n_per_m, 9))
    assert len(levels) == 2
    lo, hi = levels * ms.mean_n_per_m
    assert hi / lo == pytest.approx(2.0, rel=1e-9)       # two pairs vs one pair in contact
    duty = np.mean(np.isclose(ms.table, hi))
    assert duty == pytest.approx(g.eps_alpha - 1.0, abs=2.0 / TABLE_SAMPLES)
    assert ms.table.mean() == pytest.approx(ms.mean_n_per_m, rel=1e-12)
    assert ms.table.shape == (TABLE_SAMPLES,)


@pytest.mark.parametrize("name", ["stage1", "stage2"])
def test_helical_table_mean_and_variation(stages, name):
    ms = mesh_stiffness(stages[name])
    assert ms.table.mean() == pytest.approx(ms.mean_n_per_m, rel=1e-12)
    assert 0.0 <= ms.variation_pct < 20.0


def test_iso_mean_stiffness_formula(stages):
    """ISO 6336-1 method B: q', c', c_gamma = c' (0.75 eps_alpha + 0.25), km = c_gamma b."""
    st = stages["stage1"]
    beta = math.radians(st.helix_deg)
    zn1, zn2 = st.z_p / math.cos(beta) ** 3, st.z_g / math.cos(beta) ** 3
    c_prime = 0.8 * math.cos(beta) / (0.04723 + 0.15551 / zn1 + 0.25791 / zn2)
    ms = mesh_stiffness(dataclasses.replace(st, stiffness_scale=1.0))
    assert ms.c_prime == pytest.approx(c_prime, rel=1e-12)
    c_gamma = c_prime * (0.75 * ms.geometry.eps_alpha + 0.25)
    assert ms.mean_n_per_m == pytest.approx(c_gamma * st.face_width_mm * 1e6, rel=1e-12)
    assert 5e8 < ms.mean_n_per_m < 2e9


def test_stiffness_scale_is_linear():
    base = GearStageParams()
    k1 = mesh_stiffness(base).mean_n_per_m
    k2 = mesh_stiffness(GearStageParams(stiffness_scale=1.5)).mean_n_per_m
    assert k2 == pytest.approx(1.5 * k1, rel=1e-12)


def test_constant_table_when_not_time_varying():
    ms = mesh_stiffness(GearStageParams(time_varying=False))
    assert np.all(ms.table == ms.mean_n_per_m)


def test_mesh_damping_formula(stages):
    st = stages["stage1"]
    km, ip, ig = 1e9, 6.5e-4, 2.5e-2
    rp, rg = st.base_radii_m
    me = 1.0 / (rp**2 / ip + rg**2 / ig)
    expected = 2 * st.mesh_damping_ratio * math.sqrt(km * me / math.cos(math.radians(20.0)))
    assert mesh_damping(st, km, ip, ig) == pytest.approx(expected, rel=1e-12)

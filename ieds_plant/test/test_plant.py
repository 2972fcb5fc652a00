"""Physics tests of the plant core: each can fail if the model or the integrator is wrong."""
from __future__ import annotations

import math
import warnings

import numpy as np
import pytest

from ieds_plant import core
from ieds_plant.errors import SimulationError
from ieds_plant.params import load_params
from ieds_plant.plant import Plant

RPM = math.pi / 30.0


@pytest.fixture(scope="module")
def paper():
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        return load_params("paper")


def _smooth(params, **extra):
    """No backlash, no mesh error, constant mesh stiffness (a smooth ODE)."""
    ov = {"stage1.backlash_um": 0.0, "stage2.backlash_um": 0.0, "stage1.e0_um": 0.0,
          "stage2.e0_um": 0.0, "stage1.time_varying": False, "stage2.time_varying": False}
    ov.update(extra)
    return params.with_overrides(ov)


def test_energy_conserved_undamped_unforced(paper):
    """Free vibration of the undamped mechanics keeps its energy (RK4 at the default step)."""
    params = _smooth(paper, **{
        "drivetrain.c_mot": 0.0, "drivetrain.c_mid": 0.0, "drivetrain.c_a": 0.0,
        "drivetrain.c_w": 0.0, "stage1.mesh_damping_ratio": 0.0,
        "stage2.mesh_damping_ratio": 0.0})
    plant = Plant(params, electrical=False)
    # loaded shape (twisted shafts, compressed meshes) released with no load: free vibration
    plant.reset(omega_m_rad_s=0.0, load_torque_nm=150.0, road_load=False)
    e0 = plant.energy_j()
    energies = [plant.step(0.0, None, 0.0) and plant.energy_j() for _ in range(1000)]
    drift = np.max(np.abs(np.array(energies) - e0)) / e0
    assert e0 > 1.0
    assert drift < 1e-6, f"relative energy drift {drift:.3e} over 1 s"


def test_step_halving_converges(paper):
    """Halving the RK4 step changes a 1 s response (torque step, smooth model) by < 1e-4."""
    outs = []
    for dt in (25e-6, 12.5e-6):
        plant = Plant(_smooth(paper, **{"solver.dt_s": dt}))
        plant.reset(omega_m_rad_s=2000 * RPM, load_torque_nm=20.0, road_load=True)
        w, t = [], []
        for k in range(1000):
            o = plant.step(20.0 if k < 100 else 60.0, None, 20.0)
            w.append(o.velocity[0])
            t.append(o.effort[5])
        outs.append((np.array(w), np.array(t)))
    (w1, t1), (w2, t2) = outs
    dw = np.max(np.abs(w1 - w2)) / np.ptp(w2)
    dt_ = np.max(np.abs(t1 - t2)) / np.ptp(t2)
    assert dw < 1e-4 and dt_ < 1e-4, f"speed {dw:.2e}, shaft torque {dt_:.2e} (relative to range)"


def test_backlash_dead_zone_width():
    """f(x) is zero exactly on |x| <= b and has unit slope outside."""
    b = 25e-6
    xs = np.linspace(-3 * b, 3 * b, 601)
    f = np.array([core.backlash(x, b) for x in xs])
    inside = np.abs(xs) <= b
    assert np.all(f[inside] == 0.0)
    np.testing.assert_allclose(f[xs > b], xs[xs > b] - b, atol=1e-18)
    np.testing.assert_allclose(f[xs < -b], xs[xs < -b] + b, atol=1e-18)
    # the zero set spans 2b (to the grid resolution)
    zero = xs[f == 0.0]
    np.testing.assert_allclose(zero.max() - zero.min(), 2 * b, rtol=0.02)


def test_mesh_force_zero_inside_backlash_band(paper):
    """In the plant's mesh law, a relative displacement inside the band transmits no force."""
    b = 40e-6
    k, cg, cb, rp, rg = 9e8, 0.0, math.cos(math.radians(20)), 0.016, 0.05
    for x in (-0.9 * b, 0.0, 0.5 * b, 0.99 * b):
        th_p = x / (cb * rp)
        assert core.mesh(k, 0.0, 0.0, rp, rg, cb, b, cg, th_p, 0.0, 0.0, 0.0) == 0.0
    th_p = 2 * b / (cb * rp)
    np.testing.assert_allclose(core.mesh(k, 0.0, 0.0, rp, rg, cb, b, cg, th_p, 0.0, 0.0, 0.0),
                               k * b, rtol=1e-12)


def test_steady_40nm_3000rpm_half_shaft_torque(paper):
    """A steady 40 N·m at 3000 rpm gives 2 Ta ≈ mean Te x kinematic ratio (9.45) within 1 %."""
    plant = Plant(paper)
    plant.reset(omega_m_rad_s=3000 * RPM, load_torque_nm=40.0, road_load=False)
    ts, te, w = [], [], []
    for _ in range(500):
        o = plant.step(40.0, None, 40.0)
        ts.append(o.effort[5])
        te.append(o.effort[0])
        w.append(o.velocity[0])
    ratio = paper.kinematic_ratio
    np.testing.assert_allclose(ratio, 9.452, rtol=1e-3)
    np.testing.assert_allclose(np.mean(ts), np.mean(te) * ratio, rtol=0.01)
    np.testing.assert_allclose(np.mean(te), 40.0, rtol=0.02)
    np.testing.assert_allclose(np.mean(w), 3000 * RPM, rtol=0.002)


def test_dq_abc_round_trip():
    """Inverse Park (core) followed by an independent Park transform returns i_d, i_q."""
    rng = np.random.default_rng(1)
    for _ in range(50):
        i_d, i_q, th = rng.normal(0, 100), rng.normal(0, 100), rng.uniform(-10, 10)
        ia, ib, ic = core.dq_to_abc(i_d, i_q, th)
        assert abs(ia + ib + ic) < 1e-9
        angles = np.array([th, th - 2 * math.pi / 3, th + 2 * math.pi / 3])
        iabc = np.array([ia, ib, ic])
        d = 2 / 3 * np.sum(iabc * np.cos(angles))
        q = -2 / 3 * np.sum(iabc * np.sin(angles))
        np.testing.assert_allclose([d, q], [i_d, i_q], atol=1e-9)


def test_flux_harmonics_make_5th_and_7th_currents(paper):
    """PM-flux harmonics give 5th/7th phase-current harmonics; without sources there are none."""
    def spectrum(params):
        plant = Plant(params)
        plant.reset(3000 * RPM, 40.0, road_load=False)
        ia = []
        for k in range(300):
            o = plant.step(40.0, None, 40.0)
            if k >= 250:
                ia.append(o.i_abc_batch[:, 0])
        x = np.concatenate(ia)                        # 50 ms = 10 electrical periods
        amp = np.abs(np.fft.rfft(x)) / len(x) * 2
        f = np.fft.rfftfreq(len(x), plant.dt_s)
        h = [amp[np.argmin(np.abs(f - n * 200.0))] for n in (1, 5, 7)]
        return np.array(h), o
    h, o = spectrum(paper)
    assert h[1] / h[0] > 0.03 and h[2] / h[0] > 0.005
    # the harmonic-frame currents seen by the controller are non-zero DC values
    assert np.hypot(*o.harmonic_current[:2]) > 1.0
    quiet = paper.with_overrides({"harmonics.psi5_wb": 0.0, "harmonics.psi7_wb": 0.0,
                                  "inverter.dead_time_s": 0.0, "harmonics.cogging_nm": 0.0})
    hq, oq = spectrum(quiet)
    assert hq[1] / hq[0] < 0.002 and hq[2] / hq[0] < 0.002
    assert np.max(np.abs(oq.harmonic_current)) < 0.2


def test_harmonic_voltage_injection_cancels_harmonic_current(paper):
    """A DC dq5 voltage command moves the DC dq5 current (the injection path is wired right)."""
    # a huge vehicle inertia holds the speed, so the electrical response alone is compared
    plant = Plant(_smooth(paper, **{"inverter.dead_time_s": 0.0, "drivetrain.i_v": 1e7}))
    plant.reset(3000 * RPM, 40.0, road_load=False)
    for _ in range(200):
        base = plant.step(40.0, None, 40.0).harmonic_current.copy()
    for _ in range(200):
        o = plant.step(40.0, np.array([5.0, 0.0, 0.0, 0.0]), 40.0)
    moved = o.harmonic_current - base
    # 5 V at 5 w_e: |i| ~ V / (5 w_e L) ~ 0.4-1 A. The saliency (Lq = 2 Ld) couples the
    # negative-sequence injection into the dq7 frame as well, so only the total is bounded.
    assert 0.2 < np.linalg.norm(moved) < 3.0
    for _ in range(200):
        o2 = plant.step(40.0, np.array([10.0, 0.0, 0.0, 0.0]), 40.0)
    # linear: twice the voltage, twice the change (within 5 %)
    np.testing.assert_allclose(o2.harmonic_current - base, 2 * moved, rtol=0.05, atol=0.02)


def test_nonfinite_input_refused_with_value(paper):
    plant = Plant(paper)
    with pytest.raises(SimulationError, match="nan"):
        plant.step(float("nan"), None, 0.0)
    with pytest.raises(SimulationError, match="inf"):
        plant.step(0.0, np.array([0.0, math.inf, 0.0, 0.0]), 0.0)


def test_chunk_length_is_loop_period(paper):
    plant = Plant(paper.with_overrides({"solver.loop_period_s": 2e-3}))
    o = plant.step(0.0, None, 0.0)
    assert o.i_abc_batch.shape == (plant.n_sub, 3)
    assert plant.n_sub == round(2e-3 / paper.solver.dt_s)
    np.testing.assert_allclose(o.t_s, 2e-3)

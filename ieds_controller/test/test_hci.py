"""Harmonic current injection: frame model signs, decoupling, regulator, ripple references.

The strongest checks run the regulator against a dq-level motor simulation (below, independent
of the regulator's own model): PM flux with 5th/7th harmonics, the inverter's dq PI current loop
at 10 kHz with one sample of delay, the frame rotation + low-pass extraction of
:mod:`ieds_plant.frames`, and the supervisory loop at 1 kHz.
"""
from __future__ import annotations

import cmath
import dataclasses
import math
import warnings

import numpy as np
import pytest

from ieds_controller.errors import ControllerConfigError
from ieds_controller.hci import (
    HarmonicCurrentController,
    analytic_torque,
    cross_coupling,
    harmonic_emf,
    harmonic_voltage_model,
    ripple_references,
    torque_6th_phasor,
)
from ieds_controller.synthesis import synthesize_hci
from ieds_plant import frames as fr


@pytest.fixture(scope="module")
def params():
    from ieds_plant.params import load_params

    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        p = load_params("paper")
    # fixed flux harmonics (the shipped calibration may change): 3.1 % / 0.4 % of psi_f
    h = dataclasses.replace(p.harmonics, psi5_wb=0.0047, phi5_rad=0.4, psi7_wb=0.0006,
                            phi7_rad=-1.0)
    return dataclasses.replace(p, harmonics=h)


# ---- independent dq-level simulation ----------------------------------------------------------
class DqSim:
    """Motor electrics in dq at constant speed, inverter dq PI, harmonic extraction (10 kHz)."""

    def __init__(self, p, rpm: float, i_ref: complex, *, inner_sees: bool = True,
                 lpf_order: int = 2, fs: float = 10e3, substeps: int = 4) -> None:
        self.m, self.h = p.motor, p.harmonics
        self.we = rpm * math.pi / 30 * self.m.pole_pairs
        self.ts, self.sub = 1 / fs, substeps
        self.ref = i_ref
        a = 2 * math.pi * p.inverter.bandwidth_hz
        self.kpd, self.kpq, self.ki = a * self.m.ld_h, a * self.m.lq_h, a * self.m.rs_ohm
        self.intd = self.intq = 0.0
        self.i, self.t = i_ref, 0.0
        self.u_ab = self.u_next = 0j
        self.inner_sees, self.lpf_order = inner_sees, lpf_order
        self.alpha = fr.lpf1_alpha(p.inverter.harmonic_lpf_hz, self.ts)
        self.b = fr.lpf2_coeffs(p.inverter.harmonic_lpf_hz, self.ts)
        self.y = np.zeros(4)
        self.x1, self.x2, self.y1, self.y2 = (np.zeros(4) for _ in range(4))
        self.uh = (0.0, 0.0, 0.0, 0.0)
        self.delta = 1.5 * self.we * self.ts

    def _psi(self, th: float) -> complex:
        h = self.h
        return (self.m.psi_f_wb + h.psi5_wb * cmath.exp(-1j * (6 * th + h.phi5_rad))
                + h.psi7_wb * cmath.exp(1j * (6 * th + h.phi7_rad)))

    def _dpsi(self, th: float) -> complex:
        h = self.h
        return (-6j * h.psi5_wb * cmath.exp(-1j * (6 * th + h.phi5_rad))
                + 6j * h.psi7_wb * cmath.exp(1j * (6 * th + h.phi7_rad)))

    def _f(self, i: complex, t: float) -> complex:
        m, th = self.m, self.we * t
        u = self.u_ab * cmath.exp(-1j * th)
        li = complex(m.ld_h * i.real, m.lq_h * i.imag)
        v = u - m.rs_ohm * i - 1j * self.we * (li + self._psi(th)) - self.we * self._dpsi(th)
        return complex(v.real / m.ld_h, v.imag / m.lq_h)

    def _sample(self) -> None:
        m, th, i = self.m, self.we * self.t, self.i
        x = np.array(fr.dq_to_dq57_scalar(i.real, i.imag, th))
        if self.lpf_order == 1:
            self.y = self.y + self.alpha * (x - self.y)
        else:
            b = self.b
            yk = b[0] * x + b[1] * self.x1 + b[2] * self.x2 - b[3] * self.y1 - b[4] * self.y2
            self.x2, self.x1, self.y2, self.y1, self.y = self.x1, x, self.y1, yk, yk
        fb = i
        if not self.inner_sees:
            hd, hq = fr.dq57_to_dq_scalar(*self.y, th)
            fb = i - complex(hd, hq)
        e = self.ref - fb
        self.intd += self.ki * self.ts * e.real
        self.intq += self.ki * self.ts * e.imag
        ud = self.kpd * e.real + self.intd - self.we * m.lq_h * self.ref.imag
        uq = self.kpq * e.imag + self.intq + self.we * (m.ld_h * self.ref.real + m.psi_f_wb)
        hd, hq = fr.dq57_to_dq_scalar(*self.uh, th + self.delta)
        self.u_ab = self.u_next
        self.u_next = complex(ud + hd, uq + hq) * cmath.exp(1j * (th + self.delta))

    def run_ms(self) -> list[complex]:
        """One 1 ms loop period; returns the dq currents at the 10 kHz samples."""
        out = []
        for _ in range(int(round(1e-3 / self.ts))):
            self._sample()
            out.append(self.i)
            h = self.ts / self.sub
            for _ in range(self.sub):
                i, t = self.i, self.t
                k1 = self._f(i, t)
                k2 = self._f(i + 0.5 * h * k1, t + 0.5 * h)
                k3 = self._f(i + 0.5 * h * k2, t + 0.5 * h)
                k4 = self._f(i + h * k3, t + h)
                self.i = i + h / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
                self.t = t + h
        return out


def _run(params, *, rpm=1500.0, t_s=0.6, on_ms=150, mode="suppress", design_r=None,
         inner_sees=True, coupling_input="estimate", decoupling="exact", lpf_order=2,
         i_ref=complex(-30.0, 60.0)):
    sim = DqSim(params, rpm, i_ref, inner_sees=inner_sees, lpf_order=lpf_order)
    g = synthesize_hci(params, inner_loop_resistance_ohm=design_r, voltage_limit_v=500.0)
    c = HarmonicCurrentController(params.motor, params.harmonics, g, mode=mode,
                                  decoupling=decoupling, coupling_input=coupling_input)
    c.reset(enabled=True)
    ys, idq = [], []
    for k in range(int(t_s * 1000)):
        if k >= on_ms:
            sim.uh = c.step(sim.y, sim.we, (sim.i.real, sim.i.imag)).harmonic_v
        idq.extend(sim.run_ms())
        ys.append(sim.y.copy())
        if not np.all(np.isfinite(sim.y)) or np.max(np.abs(sim.y)) > 1e4:
            break
    return np.array(ys), np.array(idq), sim, c


# ---- model and signs -----------------------------------------------------------------------
def test_frame_model_matches_the_dq_equations(params) -> None:
    """Sign check of the cross-coupling: the DC frame voltages of u = Rs i + L i' + w J L i
    + EMF, computed numerically in dq over one 6th-harmonic period and rotated with the frames
    module, equal :func:`harmonic_voltage_model`."""
    m, h = params.motor, params.harmonics
    rng = np.random.default_rng(5)
    for _ in range(5):
        i5 = complex(*rng.normal(size=2) * 5)
        i7 = complex(*rng.normal(size=2) * 2)
        we = rng.uniform(200, 2500)
        th = np.linspace(0, 2 * np.pi / 6, 600, endpoint=False)
        i = np.exp(-6j * th) * i5 + np.exp(6j * th) * i7
        di = we * (-6j * np.exp(-6j * th) * i5 + 6j * np.exp(6j * th) * i7)

        def lmap(x):
            return m.ld_h * x.real + 1j * m.lq_h * x.imag

        psi_h = (h.psi5_wb * np.exp(-1j * (6 * th + h.phi5_rad))
                 + h.psi7_wb * np.exp(1j * (6 * th + h.phi7_rad)))
        dpsi_h = we * (-6j * h.psi5_wb * np.exp(-1j * (6 * th + h.phi5_rad))
                       + 6j * h.psi7_wb * np.exp(1j * (6 * th + h.phi7_rad)))
        u = m.rs_ohm * i + lmap(di) + 1j * we * (lmap(i) + psi_h) + dpsi_h
        d5, q5, d7, q7 = fr.dq_to_dq57(u.real, u.imag, th)
        u5_num, u7_num = complex(d5.mean(), q5.mean()), complex(d7.mean(), q7.mean())
        u5, u7 = harmonic_voltage_model(i5, i7, we, m, h)
        assert abs(u5 - u5_num) < 1e-9 * (1 + abs(u5))
        assert abs(u7 - u7_num) < 1e-9 * (1 + abs(u7))
        # self terms: the paper's signs (docs/architecture.md) with L0 for Lq/Ld (tested by
        # components)
        l0, dl = 0.5 * (m.ld_h + m.lq_h), 0.5 * (m.ld_h - m.lq_h)
        x5, x7 = cross_coupling(i5, i7, we, m, "exact")
        assert x5.real == pytest.approx(5 * we * l0 * i5.imag - 5 * we * dl * i7.imag)
        assert x5.imag == pytest.approx(-5 * we * l0 * i5.real - 5 * we * dl * i7.real)
        assert x7.real == pytest.approx(-7 * we * l0 * i7.imag + 7 * we * dl * i5.imag)
        assert x7.imag == pytest.approx(7 * we * l0 * i7.real + 7 * we * dl * i5.real)
        p5, p7 = cross_coupling(i5, i7, we, m, "paper")
        assert p5 == pytest.approx(complex(5 * we * m.lq_h * i5.imag, -5 * we * m.ld_h * i5.real))
        assert p7 == pytest.approx(complex(-7 * we * m.lq_h * i7.imag, 7 * we * m.ld_h * i7.real))
        e5, e7 = harmonic_emf(we, h)
        assert e5 == pytest.approx(-5j * we * h.psi5_wb * cmath.exp(-1j * h.phi5_rad))
        assert e7 == pytest.approx(7j * we * h.psi7_wb * cmath.exp(1j * h.phi7_rad))


def test_feedforward_gives_zero_error_in_the_steady_state_model(params) -> None:
    """With the exact decoupling, the regulator at zero integrator and i = i* outputs exactly
    the model voltage that holds i* (so the equilibrium has zero error); the paper's Lq/Ld form
    leaves a residual when Ld != Lq and none when Ld = Lq."""
    g = synthesize_hci(params, voltage_limit_v=1e4)
    r_inner = g.r_model_ohm - params.motor.rs_ohm
    we = 1257.0
    for decoupling, m in (("exact", params.motor),
                          ("paper", params.motor),
                          ("paper", dataclasses.replace(params.motor, ld_h=1.35e-3,
                                                        lq_h=1.35e-3))):
        c = HarmonicCurrentController(m, params.harmonics, g, mode="ripple",
                                      decoupling=decoupling)
        c.reset(enabled=True)
        out = c.step((0, 0, 0, 0), we, (-40.0, 70.0))
        r5, r7 = c.references
        assert abs(r5) > 0.5
        c.reset(enabled=True)
        c._update_refs((-40.0, 70.0))
        out = c.step((r5.real, r5.imag, r7.real, r7.imag), we, (-40.0, 70.0))
        want5, want7 = harmonic_voltage_model(r5, r7, we, m, None, r_extra_ohm=r_inner)
        got5 = complex(out.harmonic_v[0], out.harmonic_v[1])
        got7 = complex(out.harmonic_v[2], out.harmonic_v[3])
        res = abs(got5 - want5) + abs(got7 - want7)
        if decoupling == "exact" or m.ld_h == m.lq_h:
            assert res < 1e-9
        else:
            assert res > 0.1


def _averaged_plant_run(params, dist5: complex, dist7: complex, *, t_s=0.6, vlim=500.0,
                        drop_at_ms=None, we=1257.0):
    """Frame-level averaged model (R_h + L0 s + X) with the LPF and a constant disturbance."""
    m = params.motor
    g = synthesize_hci(params, voltage_limit_v=vlim)
    c = HarmonicCurrentController(m, params.harmonics, g)
    c.reset(enabled=True)
    l0 = 0.5 * (m.ld_h + m.lq_h)
    r = g.r_model_ohm
    i5 = i7 = 0j
    y = [0j, 0j]
    dt, n = 5e-5, 20
    a = fr.lpf1_alpha(params.inverter.harmonic_lpf_hz, dt)
    u5 = u7 = 0j
    log = []

    def f(i5, i7, d5, d7):
        x5, x7 = cross_coupling(i5, i7, we, m, "exact")
        return (u5 - r * i5 - x5 - d5) / l0, (u7 - r * i7 - x7 - d7) / l0

    for k in range(int(t_s * 1000)):
        d5, d7 = (dist5, dist7) if drop_at_ms is None or k < drop_at_ms else (0j, 0j)
        for _ in range(n):          # RK4: the frames rotate at 5-7 w_e relative to each other
            k1 = f(i5, i7, d5, d7)
            k2 = f(i5 + 0.5 * dt * k1[0], i7 + 0.5 * dt * k1[1], d5, d7)
            k3 = f(i5 + 0.5 * dt * k2[0], i7 + 0.5 * dt * k2[1], d5, d7)
            k4 = f(i5 + dt * k3[0], i7 + dt * k3[1], d5, d7)
            i5 += dt / 6 * (k1[0] + 2 * k2[0] + 2 * k3[0] + k4[0])
            i7 += dt / 6 * (k1[1] + 2 * k2[1] + 2 * k3[1] + k4[1])
            y[0] += a * (i5 - y[0])
            y[1] += a * (i7 - y[1])
        out = c.step((y[0].real, y[0].imag, y[1].real, y[1].imag), we)
        u5 = complex(out.harmonic_v[0], out.harmonic_v[1])
        u7 = complex(out.harmonic_v[2], out.harmonic_v[3])
        log.append((abs(y[0]), abs(y[1]), abs(u5) + abs(u7), out.saturated, abs(c._z5)))
    return np.array(log, dtype=float), g


def test_pi_drives_a_constant_disturbance_to_zero(params) -> None:
    log, g = _averaged_plant_run(params, 20.0 - 12j, -4.0 + 3j)
    assert log[20:100, 0].max() > 0.5                      # the disturbance acts ...
    assert log[-50:, 0].max() < 1e-3 and log[-50:, 1].max() < 1e-3       # ... and is removed
    assert log[-1, 2] == pytest.approx(abs(20 - 12j) + abs(-4 + 3j), rel=1e-3)
    # ~ integrator of crossover 5 Hz: 1 % after ~ 5 / (2 pi 5) s
    k = np.nonzero(log[:, 0] > 0.01 * log[:, 0].max())[0][-1]
    assert k * 1e-3 < 0.25


def test_voltage_limit_and_anti_windup(params) -> None:
    log, g = _averaged_plant_run(params, 40.0 + 0j, 10.0 + 0j, vlim=30.0, drop_at_ms=300)
    sat = log[:300]
    assert sat[-50:, 3].all()                              # limited ...
    assert np.all(log[:, 2] <= 30.0 + 1e-9)                # ... at the limit
    assert sat[-1, 4] < 2 * sat[100, 4]                    # integrator does not wind up
    after = log[300:]
    k = np.nonzero(after[:, 0] > 0.05)[0]
    assert k.size and k[-1] * 1e-3 < 0.3                   # recovers quickly after the drop


def test_enable_threshold_fade_and_reset(params) -> None:
    g = synthesize_hci(params)
    c = HarmonicCurrentController(params.motor, params.harmonics, g, enable_rpm=600.0,
                                  fade_s=0.01)
    c.reset()
    we_low = 500 * math.pi / 30 * 4
    we_high = 700 * math.pi / 30 * 4
    out = c.step((3.0, 1.0, 0.0, 0.0), we_low)
    assert not out.active and out.harmonic_v == (0.0, 0.0, 0.0, 0.0)
    mags = [np.abs(c.step((3.0, 1.0, 0.0, 0.0), we_high).harmonic_v).max() for _ in range(15)]
    assert mags[0] > 0 and mags[0] < mags[9] * 0.2          # fades in over 10 ms
    assert c.enabled
    # hysteresis: 560 rpm (> 90 % of 600) keeps it on, 530 rpm switches it off and fades out
    c.step((3.0, 1.0, 0.0, 0.0), 560 * math.pi / 30 * 4)
    assert c.enabled
    outs = [c.step((3.0, 1.0, 0.0, 0.0), 530 * math.pi / 30 * 4) for _ in range(12)]
    assert not c.enabled and not outs[-1].active and outs[-1].harmonic_v == (0, 0, 0, 0)
    # bumpless preset: the first output equals the voltage being applied
    v = (3.0, -20.0, 1.5, 2.0)
    c.reset(v, omega_e_rad_s=we_high)
    out = c.step((0.0, 0.0, 0.0, 0.0), we_high)
    assert out.harmonic_v == pytest.approx(v, abs=1e-9)
    with pytest.raises(ControllerConfigError):
        c.reset((1.0, 2.0))
    with pytest.raises(ControllerConfigError, match="mode"):
        HarmonicCurrentController(params.motor, params.harmonics, g, mode="boost")
    with pytest.raises(ControllerConfigError, match="decoupling"):
        HarmonicCurrentController(params.motor, params.harmonics, g, decoupling="magic")


# ---- ripple references ----------------------------------------------------------------------
def _harmonic_amp(sig: np.ndarray, order: int) -> float:
    n = sig.size
    return 2 * abs(np.fft.rfft(sig)[order]) / n


def test_analytic_torque_matches_abc_coenergy(params) -> None:
    m, h = params.motor, params.harmonics
    th = np.linspace(0, 2 * np.pi, 2400, endpoint=False)
    i_dq = -35 + 80j + np.exp(-6j * th) * (2 - 1j) + np.exp(6j * th) * (0.5 + 0.7j)
    ia, ib, ic = fr.dq_to_abc(i_dq.real, i_dq.imag, th)

    def psi_phase(k, t):
        x = t - k * fr.TWO_PI_3
        return (m.psi_f_wb * np.cos(x) + h.psi5_wb * np.cos(5 * x + h.phi5_rad)
                + h.psi7_wb * np.cos(7 * x + h.phi7_rad))

    eps = 1e-6
    dpsi = [(psi_phase(k, th + eps) - psi_phase(k, th - eps)) / (2 * eps) for k in range(3)]
    te_pm = m.pole_pairs * (ia * dpsi[0] + ib * dpsi[1] + ic * dpsi[2])
    te_rel = 1.5 * m.pole_pairs * (m.ld_h - m.lq_h) * i_dq.real * i_dq.imag
    te = analytic_torque(th, i_dq.real, i_dq.imag, m, h)
    np.testing.assert_allclose(te, te_pm + te_rel, atol=1e-6)
    # fundamental part is the textbook formula
    te0 = analytic_torque(th, -35.0, 80.0, dataclasses.replace(m), dataclasses.replace(
        h, psi5_wb=0.0, psi7_wb=0.0))
    np.testing.assert_allclose(te0, 1.5 * 4 * (m.psi_f_wb * 80 + (m.ld_h - m.lq_h) * -35 * 80))


@pytest.mark.parametrize("i0", [complex(0, 60), complex(-60, 90), complex(-120, 40)])
def test_ripple_references_cancel_the_6th_order_torque(params, i0: complex) -> None:
    m, h = params.motor, params.harmonics
    th = np.linspace(0, 2 * np.pi, 1200, endpoint=False)

    def torque(i5, i7):
        i = i0 + np.exp(-6j * th) * i5 + np.exp(6j * th) * i7
        return analytic_torque(th, i.real, i.imag, m, h)

    t_sup = torque(0j, 0j)
    a6 = _harmonic_amp(t_sup, 6)
    assert a6 == pytest.approx(abs(torque_6th_phasor(i0.real, i0.imag, 0j, 0j, m, h)),
                               rel=1e-9)
    assert a6 > 0.1
    r5, r7 = ripple_references(i0.real, i0.imag, m, h)
    t_rip = torque(r5, r7)
    assert _harmonic_amp(t_rip, 6) < 1e-9 * a6              # exact: products are DC and 12th
    assert abs(torque_6th_phasor(i0.real, i0.imag, r5, r7, m, h)) < 1e-12
    # what remains (12th order) is second order: well below the removed 6th
    assert _harmonic_amp(t_rip, 12) < 0.1 * a6
    # minimum-norm: adding a null-space direction makes the currents larger
    alpha = complex((m.ld_h - m.lq_h) * i0.imag, m.psi_f_wb + (m.ld_h - m.lq_h) * i0.real)
    for z in (1.0, 1j, -0.5 + 0.3j):
        # alpha u + conj(alpha) v is unchanged along (conj(alpha), -alpha) z
        u, v = (r5.conjugate() + alpha.conjugate() * z, r7 - alpha * z)
        assert abs(torque_6th_phasor(i0.real, i0.imag, u.conjugate(), v, m, h)) < 1e-9
        assert abs(u) ** 2 + abs(v) ** 2 > abs(r5) ** 2 + abs(r7) ** 2


# ---- against the dq-level simulation ----------------------------------------------------------
@pytest.mark.parametrize("case", [
    {"rpm": 1500.0},
    {"rpm": 3000.0},
    {"rpm": 1500.0, "inner_sees": False},
    {"rpm": 1500.0, "inner_sees": False, "design_r": 0.0},
    {"rpm": 1500.0, "decoupling": "paper"},
    {"rpm": 1500.0, "lpf_order": 1},
])
def test_suppress_removes_the_harmonics_in_the_dq_simulation(params, case) -> None:
    ys, _, sim, c = _run(params, **case)
    before = np.abs(ys[100:150]).mean(axis=0)
    after = ys[-100:].mean(axis=0)
    assert before.max() > 1.0                        # 5th/7th present without HCI
    tol = 0.02 if case.get("lpf_order", 2) == 2 else 0.2
    assert np.abs(after).max() < tol, (before, after)


def test_coupling_on_measured_currents_is_unstable(params) -> None:
    """The literal form (cross terms on the filtered measured currents) diverges behind the
    50 Hz extraction filter; the estimate form (default) converges -- the design choice."""
    ys, _, _, _ = _run(params, coupling_input="measured", t_s=0.6)
    assert np.abs(ys[-20:]).max() > 20.0


def test_ripple_mode_in_the_dq_simulation(params) -> None:
    """Ripple mode reaches its references and removes the 6th-order torque (analytic torque of
    the simulated currents); suppress mode removes the current harmonics instead."""
    res = {}
    for mode in ("suppress", "ripple"):
        ys, idq, sim, c = _run(params, mode=mode, t_s=0.7)
        t = np.arange(idq.size) * sim.ts
        th = sim.we * t
        seg = slice(idq.size - 2000, idq.size)       # last 0.2 s (whole 6th periods at 1500 rpm)
        te = analytic_torque(th[seg], idq[seg].real, idq[seg].imag, params.motor, params.harmonics)
        n6 = int(round(6 * sim.we / (2 * np.pi) * 0.2))
        res[mode] = (_harmonic_amp(te, n6), ys[-100:].mean(axis=0), c.references)
        pre = slice(1000, 1500)
        te0 = analytic_torque(th[pre], idq[pre].real, idq[pre].imag, params.motor,
                              params.harmonics)
        res["none"] = _harmonic_amp(te0, int(round(6 * sim.we / (2 * np.pi) * 0.05)))
    r5, r7 = res["ripple"][2]
    got = res["ripple"][1]
    assert got == pytest.approx([r5.real, r5.imag, r7.real, r7.imag], abs=0.05)
    assert res["ripple"][0] < 0.1 * res["suppress"][0]
    assert res["ripple"][0] < 0.1 * res["none"]


def test_dynamic_voltage_limit_is_the_headroom_of_the_fundamental(params) -> None:
    g = synthesize_hci(params)
    bus = params.inverter.v_dc_v / math.sqrt(3)
    c = HarmonicCurrentController(params.motor, params.harmonics, g, bus_limit_v=bus)
    c.reset(enabled=True)
    we = 3000 * math.pi / 30 * 4
    assert c.voltage_limit(we) == g.voltage_limit_v            # no i_dq seen yet: fixed value
    c.step((0.0, 0.0, 0.0, 0.0), we, (-45.0, 34.0))
    m = params.motor
    u = complex(m.rs_ohm * -45 - we * m.lq_h * 34,
                m.rs_ohm * 34 + we * (m.ld_h * -45 + m.psi_f_wb))
    assert c.voltage_limit(we) == pytest.approx(bus - abs(u))
    assert 30.0 < c.voltage_limit(we) < 50.0                   # ~42 V at 3000 rpm, 40 N·m
    # a large disturbance current: the output is held at the headroom
    for _ in range(300):
        out = c.step((8.0, -3.0, 1.0, 0.5), we, (-45.0, 34.0))
    assert out.saturated
    assert abs(complex(*out.harmonic_v[:2])) + abs(complex(*out.harmonic_v[2:])) == \
        pytest.approx(bus - abs(u), rel=1e-9)
    with pytest.raises(ControllerConfigError, match="bus_limit_v"):
        HarmonicCurrentController(params.motor, params.harmonics, g, bus_limit_v=0.0)

"""Speed (driver) loop: PI design, rigid-body feedback, feed-forward, anti-windup, reset."""
from __future__ import annotations

import numpy as np
import pytest

from ieds_controller import synthesis as syn
from ieds_controller.errors import ControllerConfigError, SynthesisError
from ieds_controller.speed_loop import SpeedLoop

DT = 1e-3


@pytest.fixture(scope="module")
def red(red_paper):
    """The paper set's 2-DOF reduction (conftest)."""
    return red_paper


def test_design_hits_the_crossover_with_margins(red) -> None:
    for pd in (None, syn.synthesize_pd(red)):
        for don in ("error", "measurement"):
            g = syn.synthesize_speed_pi(red, pd, bandwidth_hz=1.0, derivative_on=don,
                                        deriv_cutoff_hz=150.0)
            assert g.inertia_kgm2 == pytest.approx(red.Ime + red.Ive / red.ig**2)
            assert g.ki_nm_per_rad == pytest.approx(g.kp_nms_per_rad * 0.25 * 2 * np.pi)
            assert g.phase_margin_deg > 60
            assert g.gain_margin_db > (6.0 if (pd is not None and don == "error") else 30.0)
    # without PD, rigid-body plant 1/(J s): Kp = w_c J / |1 + wi/(j w_c)|
    g = syn.synthesize_speed_pi(red, None, bandwidth_hz=1.0)
    wc = 2 * np.pi
    assert g.kp_nms_per_rad == pytest.approx(wc * g.inertia_kgm2 / abs(1 + 0.25 / 1j))
    with pytest.raises(SynthesisError, match="speed feedback"):
        syn.synthesize_speed_pi(red, None, feedback="encoder")


def test_rigid_body_feedback_leaves_the_torsional_mode_alone(red) -> None:
    """The driver loop on the rigid-body speed does not move the torsional poles at all; on the
    motor speed it damps them away; on the wheel speed it destabilises them above ~0.5 Hz."""
    plant = red.poles()
    for bw in (0.5, 1.0, 2.0):
        g = syn.synthesize_speed_pi(red, None, bandwidth_hz=bw)
        poles = syn.speed_loop_poles(red, g, "rigid_body")
        tors = [p for p in poles if abs(p.imag) > 30]
        assert len(tors) == 2
        for p in tors:
            assert min(abs(p - q) for q in plant) < 1e-9 * abs(p)
        slow = [p for p in poles if abs(p.imag) <= 30]
        assert all(p.real < 0 for p in slow)
    g1 = syn.synthesize_speed_pi(red, None, bandwidth_hz=1.0, feedback="motor")
    m = syn.speed_loop_poles(red, g1, "motor")
    assert not any(abs(p.imag) > 30 and -p.real / abs(p) < 0.3 for p in m)   # mode damped
    gw = syn.synthesize_speed_pi(red, None, bandwidth_hz=1.0, feedback="wheel")
    assert max(p.real for p in syn.speed_loop_poles(red, gw, "wheel")) > 0    # unstable
    assert gw.gain_margin_db < 0
    gw3 = syn.synthesize_speed_pi(red, None, bandwidth_hz=0.3, feedback="wheel")
    assert max(p.real for p in syn.speed_loop_poles(red, gw3, "wheel")) < 0
    # weights: a rigid rotation reads the motor speed, the mode is not seen
    wm, ww = syn.rigid_body_weights(red)
    assert wm + ww / red.ig == pytest.approx(1.0)
    # a torsional motion (zero momentum: Ime w_m + Ive/ig w_v = 0) reads zero
    w_m, w_v = 1.0, -red.Ime * red.ig / red.Ive
    assert wm * w_m + ww * w_v == pytest.approx(0.0, abs=1e-12)


def _rigid_sim(loop: SpeedLoop, j: float, n: int, ref, load, *, sat_fn=None, w0=0.0):
    """Rigid-body plant J w' = T - load, ZOH at 1 kHz."""
    w, out = w0, []
    last_sat = 0
    for k in range(n):
        t = k * DT
        o = loop.step(ref(t), w, load(t), last_sat)
        tq = o.torque_target_nm
        if sat_fn is not None:
            tq, last_sat = sat_fn(tq)
        w += DT / j * (tq - load(t))
        out.append((t, w, o.torque_target_nm, o.integrator_nm, o.saturated))
    return np.array(out, dtype=float)


def test_tracks_ramp_and_rejects_unknown_load(red) -> None:
    g = syn.synthesize_speed_pi(red, None, bandwidth_hz=1.0)
    j = g.inertia_kgm2
    ramp = 20.0        # rad/s²
    for fb_hz, tol in ((0.0, 0.05), (20.0, 0.3)):
        loop = SpeedLoop(g, 180.0, DT, ratio=red.ig, feedback_filter_hz=fb_hz,
                         ref_rate_filter_hz=10.0)
        loop.reset(0.0, 0.0)
        res = _rigid_sim(loop, j, 6000, lambda t: ramp * min(t, 4.0), lambda t: 0.0)
        # inertia feed-forward: the ramp is followed with a small error (the feedback filter's
        # group delay, sqrt(2)/(2 pi 20 Hz) = 11 ms, costs 0.22 rad/s at 20 rad/s²), then held
        err = ramp * np.minimum(res[:, 0] + DT, 4.0) - res[:, 1]
        assert abs(err[3500]) < tol and abs(err[-1]) < 0.01
    # an unknown load step (no feed-forward) is integrated away
    loop2 = SpeedLoop(g, 180.0, DT, ratio=red.ig, load_feedforward=False)
    loop2.reset(100.0, 100.0)
    res2 = _rigid_sim(loop2, j, 8000, lambda t: 100.0, lambda t: 30.0 if t > 1.0 else 0.0,
                      w0=100.0)
    assert res2[1500, 1] < 99.0                              # it dips ...
    assert abs(res2[-1, 1] - 100.0) < 1e-3                   # ... and recovers
    assert res2[-1, 2] == pytest.approx(30.0, rel=1e-3)


def test_load_feedforward_is_exact_through_the_pd_static_law(red) -> None:
    pd = syn.synthesize_pd(red)
    g = syn.synthesize_speed_pi(red, pd)
    loop = SpeedLoop(g, 1e3, DT, pd=pd, ratio=red.ig)
    # constant speed: T_ref = (1 + Kp) T_target must equal the load
    assert (1 + pd.kp) * loop.feedforward(40.0, 0.0) == pytest.approx(40.0)
    # constant acceleration a_m: T_ref = (1 + Kp) T_target - Kp Gain a_w = load + J a_m
    a_m = 12.0
    t_target = loop.feedforward(40.0, a_m)
    t_ref = (1 + pd.kp) * t_target - pd.kp * pd.gain * a_m / red.ig
    assert t_ref == pytest.approx(40.0 + g.inertia_kgm2 * a_m)
    no = SpeedLoop(g, 1e3, DT, pd=pd, ratio=red.ig, load_feedforward=False,
                   inertia_feedforward=False)
    assert no.feedforward(40.0, a_m) == 0.0


def test_anti_windup_limits_overshoot(red) -> None:
    g = syn.synthesize_speed_pi(red, None, bandwidth_hz=1.0)
    j = g.inertia_kgm2
    lim = 30.0
    loop = SpeedLoop(g, lim, DT, ratio=red.ig, inertia_feedforward=False)
    loop.reset(0.0, 0.0)
    res = _rigid_sim(loop, j, 8000, lambda t: 100.0, lambda t: 0.0)
    assert res[:1000, 4].all()                               # saturated while accelerating
    assert np.all(np.abs(res[:, 2]) <= lim + 1e-9)
    over = res[:, 1].max() - 100.0
    assert over < 3.0                                        # small overshoot (PI zero only)
    assert abs(res[-1, 1] - 100.0) < 0.05
    # downstream saturation (T_ref at its limit after the PD) also holds the integrator
    loop2 = SpeedLoop(g, 1e3, DT, ratio=red.ig, inertia_feedforward=False)
    loop2.reset(0.0, 0.0)
    res2 = _rigid_sim(loop2, j, 8000, lambda t: 100.0, lambda t: 0.0,
                      sat_fn=lambda tq: (max(-lim, min(lim, tq)), int(np.sign(tq))
                                         if abs(tq) > lim else 0))
    assert res2[:, 1].max() - 100.0 < 3.0
    assert abs(res2[:1000, 3]).max() < 1e-9                  # integrator held at 0


def test_bumpless_reset_and_validation(red) -> None:
    g = syn.synthesize_speed_pi(red, None)
    loop = SpeedLoop(g, 180.0, DT, ratio=red.ig)
    loop.reset(300.0, 299.5, torque_target_nm=37.0, load_torque_nm=40.0)
    out = loop.step(300.0, 299.5, 40.0)
    # first output equals the preset torque up to one integration step
    assert out.torque_target_nm == pytest.approx(37.0, abs=g.ki_nm_per_rad * DT * 0.5 + 1e-9)
    assert out.feedforward_nm == pytest.approx(40.0)
    for bad in ({"torque_limit_nm": 0.0}, {"dt": -1.0}, {"ratio": 0.0}):
        kwargs = {"torque_limit_nm": 180.0, "dt": DT, "ratio": red.ig} | bad
        with pytest.raises(ControllerConfigError):
            SpeedLoop(g, kwargs["torque_limit_nm"], kwargs["dt"], ratio=kwargs["ratio"])


def test_closed_form_2dof_response_matches_state_space(red) -> None:
    a, b, _ = syn.two_dof_state_space(red)
    for s in (0.3j, 5j, 70j, 73.1j, 500j, -1 + 20j):
        x = np.linalg.solve(s * np.eye(3) - a, b)
        wm, wv = syn.two_dof_speed_response(red, s)
        assert complex(wm) == pytest.approx(complex(x[0]), rel=1e-9)
        assert complex(wv) == pytest.approx(complex(x[1]), rel=1e-9)

"""PdHciController: modes, bumpless reset, validation, and the load reversal on the 2-DOF model."""
from __future__ import annotations

import math
import time
import warnings

import numpy as np
import pytest

from ieds_controller.controller_config import CONTROLLER_MODES
from ieds_controller.errors import ControllerConfigError
from ieds_controller.pdhci import Command, Measurement, PdHciController, reduction_for
from ieds_controller.scenarios import load_scenario
from ieds_controller.synthesis import two_dof_discrete
from ieds_plant.params import load_params

DT = 1e-3
W0 = 3000 * math.pi / 30


@pytest.fixture(scope="module")
def params():
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        return load_params("paper")


def _meas(t=0.0, wm=W0, ww=None, hc=(0.0, 0.0, 0.0, 0.0), ref=W0, load=40.0, idq=None):
    ww = wm / 9.452068 if ww is None else ww
    return Measurement(t, wm, ww, np.array(hc), 4 * wm, ref, load, idq)


def test_modes(params) -> None:
    hc = (2.0, -1.0, 0.5, 0.3)
    for mode in CONTROLLER_MODES:
        c = PdHciController(params, mode)
        c.reset(_meas(), torque_nm=40.0)
        cmd = c.step(_meas(hc=hc))
        assert isinstance(cmd, Command)
        assert cmd.torque_ref_nm == pytest.approx(40.0, rel=1e-6)   # bumpless, steady
        if mode in ("none", "hci"):
            assert cmd.pd_correction_nm == 0.0
            assert cmd.torque_ref_nm == cmd.torque_target_nm
        else:
            assert cmd.pd_correction_nm == pytest.approx(c.pd_gains.kp * cmd.torque_target_nm)
        if mode in ("none", "pd"):
            assert np.all(cmd.harmonic_v == 0.0) and not cmd.hci_active
        else:
            assert cmd.hci_active and np.any(cmd.harmonic_v != 0.0)
        assert not cmd.saturated.any
    with pytest.raises(ControllerConfigError, match="mode"):
        PdHciController(params, "pid")


def test_step_and_step_values_agree(params) -> None:
    a, b = PdHciController(params), PdHciController(params)
    rng = np.random.default_rng(3)
    for k in range(200):
        m = _meas(t=k * DT, wm=W0 + rng.normal(), hc=rng.normal(size=4), load=40.0)
        ca = a.step(m)
        vb = b.step_values(m.t_s, m.omega_m_rad_s, m.omega_wheel_rad_s, m.harmonic_current,
                           m.omega_e_rad_s, m.speed_ref_rad_s, m.load_torque_nm)
        assert ca.torque_ref_nm == vb[0] and tuple(ca.harmonic_v) == tuple(vb[3])


def test_measurement_and_command_validation() -> None:
    with pytest.raises(ControllerConfigError, match="harmonic_current"):
        Measurement(0.0, 1.0, 1.0, np.zeros(3), 4.0, 1.0)
    with pytest.raises(ControllerConfigError, match="omega_m_rad_s"):
        Measurement(0.0, float("nan"), 1.0, np.zeros(4), 4.0, 1.0)
    with pytest.raises(ControllerConfigError, match="harmonic_current"):
        Measurement(0.0, 1.0, 1.0, [0, 0, float("inf"), 0], 4.0, 1.0)
    m = Measurement(0.0, 1.0, 1.0, [1, 2, 3, 4], 4.0, 1.0, i_dq_a=(1, 2))
    assert m.harmonic_current.dtype == float and not m.harmonic_current.flags.writeable
    assert m.i_dq_a == (1.0, 2.0)


def test_reduction_choice(params) -> None:
    assert reduction_for(params, "table5").ig == 8.5
    assert reduction_for(params, "tooth").ig == pytest.approx(8.5)
    assert reduction_for(params, "kinematic").ig == pytest.approx(params.kinematic_ratio)
    with pytest.raises(ControllerConfigError):
        reduction_for(params, "guess")
    s = PdHciController(params).summary()
    assert s["pd"]["Kp"] > 1 and s["speed"]["feedback"] == "rigid_body"
    assert s["hci"]["phase_margin_deg"] > 60


def _run_2dof(params, mode: str, scenario: str = "load_reversal"):
    """The controller on the linear 2-DOF model of the same parameters (no road load)."""
    sc = load_scenario(scenario)
    c = PdHciController(params, mode)
    red = c.reduction
    ad, bd, ed = two_dof_discrete(red, DT)
    w0 = sc.initial_speed_rad_s
    x = np.array([w0, w0 / red.ig, red.ig * sc.initial_load_nm / red.ke])
    log = []
    for k in range(sc.n_steps):
        t = k * DT
        load = sc.load_torque(t)
        m = Measurement(t, x[0], x[1], np.zeros(4), 4 * x[0], sc.speed_ref(t), load)
        if k == 0:
            c.reset(m, torque_nm=sc.initial_load_nm)
        cmd = c.step(m)
        x = ad @ x + bd * cmd.torque_ref_nm + ed * red.ig * load
        shaft = red.ke * x[2] + red.ce * (x[0] / red.ig - x[1])
        log.append((t, x[0], x[1], cmd.torque_ref_nm, shaft))
    return np.array(log)


def _settling(t, y, t_ev, band):
    final = y[t > t[-1] - 0.6].mean()
    out = np.nonzero((np.abs(y - final) > band) & (t >= t_ev))[0]
    return t[out[-1]] - t_ev if out.size else 0.0


def test_load_reversal_on_the_2dof_model(params) -> None:
    """40 -> -40 N·m at 3 s: PD shortens the settling of motor speed and half-shaft torque by
    far more than 80 % and does not change the vehicle-speed trajectory noticeably."""
    runs = {m: _run_2dof(params, m) for m in ("none", "pd")}
    t = runs["none"][:, 0]
    step = 80.0 * params.kinematic_ratio
    res = {}
    for m, log in runs.items():
        res[m] = (_settling(t, log[:, 1], 3.0, 0.02 * 30.0),        # speed: 2 % of 30 rad/s
                  _settling(t, log[:, 4], 3.0, 0.02 * step))       # torque: 2 % of the step
    assert res["none"][0] > 1.0 and res["none"][1] > 1.0
    assert res["pd"][0] < 0.2 * res["none"][0] and res["pd"][1] < 0.2 * res["none"][1]
    assert res["pd"][1] < 0.25
    # peak half-shaft torque after the step is smaller
    post = t >= 3.0
    assert runs["pd"][post, 4].min() > 0.7 * runs["none"][post, 4].min()
    # vehicle speed trajectory: within 0.5 % of the uncontrolled one
    dv = np.abs(runs["pd"][:, 2] - runs["none"][:, 2]).max()
    assert dv < 0.005 * runs["none"][:, 2].mean()
    # and the speed holds its reference in steady state before the step
    pre = (t > 2.0) & (t < 3.0)
    assert np.abs(runs["pd"][pre, 1] - W0).max() < 0.05


def test_bumpless_restart_mid_run(params) -> None:
    c = PdHciController(params, "pd-hci")
    c.reset(_meas(), torque_nm=40.0)
    for k in range(500):
        cmd = c.step(_meas(t=k * DT, hc=(1.0, 0.5, 0.2, 0.1)))
    t_before, v_before = cmd.torque_ref_nm, cmd.harmonic_v.copy()
    # node restart: new controller, reset from the current measurement and applied commands
    c2 = PdHciController(params, "pd-hci")
    c2.reset(_meas(t=0.5, hc=(1.0, 0.5, 0.2, 0.1)), torque_nm=t_before, harmonic_v=v_before)
    cmd2 = c2.step(_meas(t=0.501, hc=(1.0, 0.5, 0.2, 0.1)))
    assert cmd2.torque_ref_nm == pytest.approx(t_before, abs=0.05)
    np.testing.assert_allclose(cmd2.harmonic_v, v_before, atol=0.05 * np.abs(v_before).max())


def test_step_is_fast_enough_for_the_realtime_factor(params) -> None:
    """Budget: the closed-loop runner needs RTF >= 20 (50 us per 1 ms period, plant included)."""
    c = PdHciController(params)
    hc = np.array([1.0, 0.5, 0.2, 0.1])
    c.reset(_meas())
    n = 3000
    t0 = time.perf_counter()
    for k in range(n):
        c.step_values(k * DT, W0, W0 / 9.45, hc, 4 * W0, W0, 40.0)
    per_step = (time.perf_counter() - t0) / n
    assert per_step < 100e-6          # typically ~10 us; loose bound for slow CI machines


def test_vehicle_speed_measurement_is_used_when_given(params) -> None:
    c = PdHciController(params)
    d = params.drivetrain
    share = 2 * d.i_w / (2 * d.i_w + d.i_v)
    assert c.vehicle_side_speed(30.0) == 30.0
    assert c.vehicle_side_speed(30.0, 32.0) == pytest.approx(share * 30 + (1 - share) * 32)
    # rigid rotation reads the motor speed whichever speeds are given
    wv = W0 / params.kinematic_ratio
    assert c.speed_feedback(W0, wv) == pytest.approx(W0)
    assert c.speed_feedback(W0, wv, wv) == pytest.approx(W0)
    m = Measurement(0.0, W0, wv, np.zeros(4), 4 * W0, W0, 40.0, omega_vehicle_rad_s=wv)
    c.reset(m, torque_nm=40.0)
    assert c.step(m).torque_ref_nm == pytest.approx(40.0)
    with pytest.raises(ControllerConfigError, match="omega_vehicle_rad_s"):
        Measurement(0.0, W0, wv, np.zeros(4), 4 * W0, W0, 40.0, omega_vehicle_rad_s=float("nan"))

"""Ripple decomposition: switches remove what they say; spectra sit on the predicted lines."""
from __future__ import annotations

import math

import numpy as np
import pytest

from ieds_controller.ripple_sources import SOURCES, amplitude_spectrum, explain, predicted_lines
from ieds_controller.scenarios import load_scenario


def test_amplitude_spectrum_of_a_sine():
    dt = 1e-3
    t = np.arange(4000) * dt
    f, a = amplitude_spectrum(3.0 + 2.0 * np.sin(2 * np.pi * 50.0 * t), dt)
    k = int(np.argmax(a))
    assert f[k] == pytest.approx(50.0, abs=0.3)
    np.testing.assert_allclose(a[k], 2.0, rtol=0.02)   # Hann, amplitude-corrected


def test_lines_follow_the_kinematics(paper):
    w = 3000.0 * math.pi / 30.0
    lines = {ln.label: ln.f_hz for ln in predicted_lines(paper, w)}
    r1, r2 = paper.stage1.base_radii_m
    assert lines["1x motor"] == pytest.approx(50.0)
    assert lines["1x intermediate"] == pytest.approx(50.0 * r1 / r2)
    assert lines["mesh 1"] == pytest.approx(23 * 50.0)
    assert lines["6th electrical"] == pytest.approx(6 * 4 * 50.0)


def test_breakdown_removes_and_isolates_sources(paper):
    sources = {k: SOURCES[k] for k in ("TE stage 2", "PM-flux harmonics")}
    b = explain(paper, load_scenario("steady_3000rpm_40Nm"), "none", sources=sources)
    # with every listed source off, only the unlisted ones (stage-1 TE, TVMS, ...) remain
    assert b.none["torque_fluctuation_pct"] < b.all_sources["torque_fluctuation_pct"]
    # PM-flux harmonics drive the motor torque ripple, not the shaft; TE the other way round
    assert b.alone["PM-flux harmonics"]["te_ripple_pct"] > 10 * b.removed[
        "PM-flux harmonics"]["te_ripple_pct"]
    assert b.removed["TE stage 2"]["torque_fluctuation_pct"] < 0.6 * b.all_sources[
        "torque_fluctuation_pct"]
    # the largest half-shaft torque line is the intermediate shaft's once-per-revolution
    f, a = b.spectra["half_shaft_torque"]
    lines = {ln.label: ln.f_hz for ln in b.lines}
    assert abs(f[np.argmax(a * (f > 1.0))] - lines["1x intermediate"]) < 1.0


def test_ripple_mode_cancels_the_6th_order_when_the_voltage_is_there(paper):
    """350 V: the references need more voltage than the fundamental leaves, and the cut stays
    partial; with a bus that leaves the voltage, ripple mode removes >= 80 % of the 6th order."""
    from ieds_controller.ripple_sources import ripple_tradeoff, ripple_voltage_budget

    head, req = ripple_voltage_budget(paper, 40.0, 3000.0 * math.pi / 30.0)
    assert req > head > 0
    pts = ripple_tradeoff(paper, load_scenario("steady_3000rpm_40Nm"), (350.0, 700.0))
    assert pts[0].required_v > pts[0].headroom_v and pts[0].te_6th_reduction_pct < 50.0
    assert pts[1].required_v < pts[1].headroom_v and pts[1].te_6th_reduction_pct >= 80.0

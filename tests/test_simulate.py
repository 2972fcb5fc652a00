"""Offline closed loop (plant + controller cores): the CLI's JSON contract and basic physics."""
from __future__ import annotations

import json
import subprocess
import sys

import numpy as np
import pytest

from ieds_controller.paper_results import metric_keys, run_metrics
from ieds_controller.scenarios import load_scenario
from ieds_controller.simulate import run_scenario


@pytest.fixture(scope="module")
def steady_runs(paper):
    scn = load_scenario("steady_3000rpm_40Nm")
    return scn, {m: run_scenario(paper, scn, m) for m in ("none", "pd-hci")}


def test_steady_run_holds_speed_and_torque(paper, steady_runs):
    scn, runs = steady_runs
    for run in runs.values():
        m = run_metrics(run, scn, paper)
        assert sorted(m) == sorted(metric_keys(scn))     # what a campaign may put limits on
        np.testing.assert_allclose(m["speed_mean_rpm"], 3000.0, rtol=1e-3)
        # 40 N·m motor side through the printed radii (9.45), both half shafts
        np.testing.assert_allclose(m["torque_mean_nm"], 40.0 * paper.kinematic_ratio, rtol=0.02)
        assert run.i_abc_full.shape == (len(run.t_s) * 40, 3)


def test_calibration_regression_uncontrolled_steady_state(paper, steady_runs):
    """Fitted quantities (psi5/psi7 to the 5th/7th, the TE split to torque and motor speed):
    a regression of the calibrations, not agreement; the THD follows from the model."""
    scn, runs = steady_runs
    m = run_metrics(runs["none"], scn, paper)
    assert abs(m["thd_pct"] - 8.693) < 1.5
    assert abs(m["harmonic_5_pct"] - 8.28) < 1.5
    assert abs(m["harmonic_7_pct"] - 1.68) < 0.7
    assert abs(m["torque_fluctuation_pct"] - 3.11) < 0.6
    assert abs(m["speed_fluctuation_pct"] - 0.10) < 0.04


def test_pd_hci_prediction_steady_state(paper, steady_runs):
    """Predicted (nothing fitted on a controlled run): torque fluctuation >= 20 % below
    uncontrolled (paper -37 %), THD <= the paper's 1.77 %."""
    scn, runs = steady_runs
    none = run_metrics(runs["none"], scn, paper)
    ctl = run_metrics(runs["pd-hci"], scn, paper)
    assert ctl["torque_fluctuation_pct"] <= 0.8 * none["torque_fluctuation_pct"]
    assert ctl["thd_pct"] <= 1.77


def test_order_notch_keeps_the_torque_benefit_without_the_motor_speed_penalty(paper,
                                                                              steady_runs):
    import dataclasses

    from ieds_controller.controller_config import DEFAULT_CONFIG_PATH, load_controller_config

    scn, runs = steady_runs
    base = load_controller_config(DEFAULT_CONFIG_PATH)
    cfg = dataclasses.replace(base, pd=dataclasses.replace(base.pd, variant="order_notch"))
    notch = run_metrics(run_scenario(paper, scn, "pd-hci", config=cfg), scn, paper)
    none = run_metrics(runs["none"], scn, paper)
    pd = run_metrics(runs["pd-hci"], scn, paper)
    assert pd["speed_fluctuation_pct"] > 2.0 * none["speed_fluctuation_pct"]   # the penalty
    assert notch["speed_fluctuation_pct"] < 1.15 * none["speed_fluctuation_pct"]
    assert notch["torque_fluctuation_pct"] < pd["torque_fluctuation_pct"]


def test_pd_hci_efficacy_on_the_load_reversal_in_the_7dof_model(paper):
    """PD-HCI against uncontrolled (not against itself): settling >= 80 % shorter, peak reverse
    half-shaft torque lower, vehicle speed within 0.1 km/h."""
    scn = load_scenario("load_reversal")
    runs = {m: run_scenario(paper, scn, m) for m in ("none", "pd-hci")}
    none, ctl = (run_metrics(runs[m], scn, paper) for m in ("none", "pd-hci"))
    assert sorted(none) == sorted(metric_keys(scn))      # what a campaign may put limits on
    for key in ("settling_time_torque_s", "settling_time_speed_s"):
        assert ctl[key] <= 0.2 * none[key], key
    assert ctl["peak_half_shaft_torque_nm"] < none["peak_half_shaft_torque_nm"]
    dv = np.max(np.abs(runs["pd-hci"].vehicle_speed_kmh - runs["none"].vehicle_speed_kmh))
    assert dv < 0.1


def test_hci_lowers_thd(paper, steady_runs):
    scn, runs = steady_runs
    none = run_metrics(runs["none"], scn, paper)
    ctl = run_metrics(runs["pd-hci"], scn, paper)
    assert ctl["thd_pct"] < 0.5 * none["thd_pct"]
    assert ctl["harmonic_5_pct"] < 0.5 * none["harmonic_5_pct"]


def test_cli_json_contract(tmp_path):
    out = subprocess.run(
        [sys.executable, "-m", "ieds_tools.cli", "simulate", "steady_3000rpm_40Nm",
         "--controller", "pd-hci", "--json", "--out", str(tmp_path)],
        capture_output=True, text=True, timeout=300, check=True)
    obj = json.loads(out.stdout)
    for key in ("torque_fluctuation_pct", "speed_fluctuation_pct", "thd_pct", "harmonic_5_pct",
                "harmonic_7_pct"):
        assert np.isfinite(obj["metrics"][key])
    assert (tmp_path / "steady_3000rpm_40Nm_figure17.png").stat().st_size > 10_000
    assert obj["runs"]["pd-hci"]["controller"]["pd"]["Gain"] == 1.5


def test_bad_controller_mode_is_a_clear_error():
    out = subprocess.run(
        [sys.executable, "-m", "ieds_tools.cli", "simulate", "steady_3000rpm_40Nm",
         "--controller", "pid"], capture_output=True, text=True, timeout=120)
    assert out.returncode == 1
    assert "'pid'" in out.stderr and "pd-hci" in out.stderr


@pytest.mark.slow
def test_pd_hci_against_none_on_the_load_reversal_in_the_7dof_model(paper):
    """Efficacy in the full 7-DOF model (not only on the 2-DOF design model): on the paper's
    load reversal, PD-HCI settles the speed and the half-shaft torque much faster than no
    active damping and lowers the half-shaft torque peak (Section 4.1, Figure 17). Margins leave
    room for model changes: today 1.37 s -> 0.13 s (speed), 1.18 s -> 0.11 s (torque),
    1012 -> 533 N·m (peak)."""
    scn = load_scenario("load_reversal")
    m = {mode: run_metrics(run_scenario(paper, scn, mode), scn, paper)
         for mode in ("none", "pd-hci")}
    none, pdhci = m["none"], m["pd-hci"]
    assert pdhci["settling_time_speed_s"] < 0.5 * none["settling_time_speed_s"], m
    assert pdhci["settling_time_torque_s"] < 0.5 * none["settling_time_torque_s"], m
    assert pdhci["peak_half_shaft_torque_nm"] < 0.8 * none["peak_half_shaft_torque_nm"], m

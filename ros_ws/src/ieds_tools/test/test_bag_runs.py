"""Runs rebuilt from bags (what ``ieds demo`` computes its metrics from): a v2 bag and a v1 bag
of the same run give the same run, and the shipped reference bag (v1, a bench recording) reads
as v1."""
from __future__ import annotations

import numpy as np
import pytest

from ieds_tools.bag_runs import run_from_bag
from ieds_tools.bags.reader import BagReader
from ieds_tools.benchmarks.calibrate import REFERENCE_BAG
from ieds_tools.benchmarks.compare import write_synthetic_bag


def test_v1_and_v2_bags_of_one_run_give_the_same_run(tmp_path) -> None:
    write_synthetic_bag(tmp_path / "v2", 1.0, seed=7, contract=2)
    write_synthetic_bag(tmp_path / "v1", 1.0, seed=7, contract=1)
    a, b = run_from_bag(tmp_path / "v2"), run_from_bag(tmp_path / "v1")
    assert a.t_s.size == 1000 and a.i_abc_full.shape == (20_000, 3)
    for field in ("t_s", "velocity", "effort", "speed_ref_rad_s", "load_torque_nm",
                  "i_abc_full", "torque_full"):
        np.testing.assert_array_equal(getattr(a, field), getattr(b, field), err_msg=field)
    assert a.batch_dt_s == b.batch_dt_s and a.full_t0_s == b.full_t0_s


def test_the_shipped_reference_bag_reads_as_v1() -> None:
    with BagReader(REFERENCE_BAG) as r:
        assert r.contract_version == 1
        assert "/ieds/drivetrain/joint_states" in r.topics and "/ieds/state" not in r.topics
        n_states = r.topics["/ieds/drivetrain/joint_states"].count
    run = run_from_bag(REFERENCE_BAG)
    assert run.t_s.size == n_states and np.all(np.diff(run.t_s) > 0)
    # the bench measures the motor, wheel and vehicle speeds (the others are NaN there)
    assert np.isfinite(run.velocity[:, [0, 5, 6]]).all()
    assert np.isfinite(run.speed_ref_rad_s).all()
    # a bench bag has no full-rate torque: the loop-rate one on the current's time base
    assert run.torque_full.shape == (run.i_abc_full.shape[0], 3)


def test_a_bench_bag_without_a_phase_current_batch(tmp_path) -> None:
    """A classic-CAN bench records no current_abc_batch: the run is the loop-rate one, its
    phase currents NaN, and the Section 4.1 metrics carry NaN for the THD only."""
    import math

    from ieds_common import cdr
    from ieds_common import contract as C
    from ieds_controller.paper_results import steady_metrics
    from ieds_tools.bags.writer import BagWriter

    buf = cdr.state_buffer()
    nan = math.nan
    n = 3000
    with BagWriter(tmp_path / "classic", [C.STATE]) as w:
        for k in range(n):
            t = k * 1e-3
            wm = 314.0 + 2.0 * math.sin(2 * math.pi * 30 * t)
            vel = (wm, nan, nan, nan, nan, wm / 8.5, wm / 8.5)
            eff = (40.0, nan, nan, nan, nan, 378.0 + 4.0 * math.sin(2 * math.pi * 30 * t),
                   nan)
            stamp = 1_000_000 * (k + 1)
            w.write_raw(C.STATE, stamp, cdr.fill_state(
                buf, stamp, (nan,) * 7, vel, eff, (nan, nan), nan, (nan,) * 3, (nan,) * 4,
                4 * wm))
    run = run_from_bag(tmp_path / "classic")
    assert run.t_s.size == n and run.batch_dt_s == pytest.approx(1e-3, rel=1e-9)
    assert np.isnan(run.i_abc_full).all() and run.i_abc_full.shape == (n, 3)
    np.testing.assert_allclose(run.torque_full[:, 2], run.effort[:, 5])
    m = steady_metrics(t_s=run.t_s, motor_speed_rad_s=run.velocity[:, 0],
                       wheel_speed_motor_side_rad_s=run.velocity[:, 5] * 8.5,
                       t_full_s=run.t_full_s, half_shaft_full_nm=run.torque_full[:, 2],
                       i_a_full_a=run.i_abc_full[:, 0], full_dt_s=run.batch_dt_s,
                       omega_e_rad_s=run.velocity[:, 0] * 4, window=(1.0, 2.0),
                       thd_window=(1.0, 1.05))
    assert math.isnan(m["thd_pct"]) and math.isnan(m["harmonic_5_pct"])
    # the half-shaft torque: 8 N·m peak to peak around 378 N·m (loop-rate samples)
    assert m["torque_pp_nm"] == pytest.approx(8.0, abs=0.05)
    assert m["torque_fluctuation_pct"] == pytest.approx(100 * 8.0 / 378.0, rel=0.01)

"""Runs rebuilt from bags (what ``ieds demo`` computes its metrics from): a v2 bag and a v1 bag
of the same run give the same run, and the shipped reference bag (v1, a bench recording) reads
as v1."""
from __future__ import annotations

import numpy as np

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

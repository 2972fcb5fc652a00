"""``ieds bench``: the table says which measured value meets its target."""
from __future__ import annotations

import argparse

from ieds_tools.commands import bench


def test_verdicts_follow_the_targets() -> None:
    assert bench.verdict("plant_realtime_factor", 52.0) == "target >= 50: met"
    assert bench.verdict("plant_realtime_factor", 49.9) == "target >= 50: MISSED"
    assert bench.verdict("ros_realtime_deadline_miss_pct", 0.41) == "target < 1: met"
    assert bench.verdict("ros_realtime_deadline_miss_pct", 1.0) == "target < 1: MISSED"
    assert bench.verdict("ros_lockstep_vs_pingpong", 0.38) == "target >= 0.5: MISSED"
    assert bench.verdict("compare_10min_s", 4.0) == ""


def test_table_prints_values_and_verdicts(monkeypatch, capsys) -> None:
    import ieds_tools.benchmarks.plant as plant_bench

    monkeypatch.setattr(plant_bench, "run", lambda quick: {"plant_realtime_factor": 51.5,
                                                          "plant_dt_us": 25.0})
    args = argparse.Namespace(json=False, quick=True, only=["plant"])
    assert bench.main(args) == 0
    out = capsys.readouterr().out.splitlines()
    assert out[0].split() == ["plant_dt_us", "25"]
    assert out[1].split()[:2] == ["plant_realtime_factor", "51.5"]
    assert out[1].endswith("target >= 50: met")


def test_at_most_targets_include_their_bound() -> None:
    # "at most 30 % of a core": 30.0 meets it, 30.01 does not
    assert bench.verdict("simcan2p_cpu_pct_bridge", 30.0) == "target <= 30: met"
    assert bench.verdict("simcan2p_cpu_pct_bridge", 30.01) == "target <= 30: MISSED"

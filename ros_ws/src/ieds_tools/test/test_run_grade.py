"""Run grading: limits, verdicts, profile limits, and the verdict in a bag's metadata."""
from __future__ import annotations

import pytest

from ieds_tools.run_grade import EXIT_INVALID_RUN, RunLimits, grade_run, timing_hints


def test_realtime_misses_beyond_the_limit_make_the_run_invalid():
    plant = {"deadline_miss_pct": 51.6, "command_timeouts": 259, "command_age_ms_p99": 25.9}
    v = grade_run({"plant_node": plant}, "realtime")
    assert not v.valid and len(v.reasons) == 3
    assert "deadline misses [%] = 51.6 > limit deadline_miss_pct = 1" in v.reasons[0]
    assert v.metadata() == {"ieds.run.valid": "false", "ieds.run.reasons": "; ".join(v.reasons)}
    ok = grade_run({"plant_node": {"deadline_miss_pct": 0.06, "command_timeouts": 0,
                                   "command_age_ms_p99": 1.1}}, "realtime")
    assert ok.valid and ok.metadata()["ieds.run.valid"] == "true"
    assert EXIT_INVALID_RUN not in (0, 1, 2, 3, 4, 124, 130)


def test_lockstep_is_graded_on_integrity_not_on_wall_clock():
    summaries = {"plant_node": {"deadline_miss_pct": 80.0},      # wall clock: irrelevant
                 "recorder_node": {"lost_in_transport": 0, "write_dropped": 0}}
    assert grade_run(summaries, "lockstep").valid
    summaries["recorder_node"]["lost_in_transport"] = 3
    v = grade_run(summaries, "lockstep")
    assert not v.valid and "recorder_node: messages lost in transport = 3" in v.reasons[0]
    bridge = {"incomplete_sets": 2, "frames_lost": 0, "emulator.skipped_ticks": 9}
    v = grade_run({"bridge_node": bridge}, "lockstep")
    assert [r.split(" = ")[0] for r in v.reasons] == ["bridge_node: incomplete state sets"]
    assert not grade_run({"bridge_node": bridge}, "realtime", RunLimits.from_mapping(
        {"incomplete_sets": 5}, "test")).valid


def test_limits_from_a_profile_are_checked():
    lim = RunLimits.from_mapping({"deadline_miss_pct": 0.5, "skipped_ticks": 0}, "p.yaml")
    assert lim.deadline_miss_pct == 0.5
    assert lim.command_age_ms_p99 == RunLimits().command_age_ms_p99
    with pytest.raises(ValueError, match="p.yaml: unknown run limit 'deadline'"):
        RunLimits.from_mapping({"deadline": 1}, "p.yaml")
    with pytest.raises(ValueError, match="deadline_miss_pct must be a number >= 0, got -1"):
        RunLimits.from_mapping({"deadline_miss_pct": -1}, "p.yaml")


def test_verdict_goes_into_the_bag_metadata(tmp_path):
    """Written after the recorder closed the bag; the metadata read back as plain YAML and
    through rosbags, and by ieds compare's warning."""
    from rosbags.rosbag2 import Reader

    from ieds_tools.bags import topics as T
    from ieds_tools.bags.writer import BagWriter, update_custom_data
    from ieds_tools.commands.compare import invalid_run_warnings

    bag = tmp_path / "b"
    with BagWriter(bag, [T.LOAD_TORQUE], custom_data={"ieds.scenario": "x"}):
        pass
    v = grade_run({"plant_node": {"deadline_miss_pct": 7.5}}, "realtime")
    update_custom_data(bag, v.metadata())
    with Reader(bag) as r:           # the rewritten metadata still opens in rosbags
        assert r.message_count == 0
    import yaml

    custom = yaml.safe_load((bag / "metadata.yaml").read_text())[
        "rosbag2_bagfile_information"]["custom_data"]
    assert custom["ieds.scenario"] == "x" and custom["ieds.run.valid"] == "false"
    assert "deadline misses" in custom["ieds.run.reasons"]
    warn = invalid_run_warnings({"A": str(bag)})
    assert len(warn) == 1 and "broke its limits" in warn[0] and "7.5" in warn[0]


def test_timing_hints_name_throttling_and_jitter() -> None:
    budget = (950_000, 1_000_000)             # the kernel's default: 50 ms stop per second
    throttled = {"plant_node": {"command_age_ms_max": 47.1, "deadline_miss_pct": 0.9}}
    (hint,) = timing_hints(throttled, "realtime", budget)
    assert "47.1 ms (plant_node.command_age_ms_max)" in hint and "throttling" in hint
    assert "950000 us of every 1000000 us" in hint and "50 ms" in hint
    # the longest of the nodes' stalls counts (the emulator's tick here)
    both = {"bridge_node": {"main_loop_gap_ms_max": 3.0},
            "bench_emulator": {"emulator.tick_late_ms_max": 49.3}}
    assert "bench_emulator.emulator.tick_late_ms_max" in timing_hints(both, "realtime",
                                                                       budget)[0]
    # a longer stall elsewhere (a node's loop held up for 0.5 s) does not hide the 50 ms ones
    both["bridge_node"]["main_loop_gap_ms_max"] = 500.0
    assert "49.3 ms (bench_emulator" in timing_hints(both, "realtime", budget)[0]
    # unlimited budget: a 47 ms stall is no throttling (and too long to be timer jitter)
    assert timing_hints(throttled, "realtime", (-1, 1_000_000)) == []
    # a stall of a few ms: the machine's wake-up jitter
    (jitter,) = timing_hints({"plant_node": {"command_age_ms_max": 12.2}}, "realtime", budget)
    assert "12.2 ms" in jitter and "jitter" in jitter
    assert timing_hints(throttled, "lockstep", budget) == []
    assert timing_hints({"plant_node": {"command_age_ms_max": 0.4}}, "realtime", budget) == []

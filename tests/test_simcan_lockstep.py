"""``ieds launch sim-can`` in lockstep: controller node -> DDS -> bridge node -> CAN frames on a
python-can virtual bus -> bench emulator (road-load simulation) -> feedback frames -> bridge ->
DDS -> controller, one loop period per answer. Its bag must give the paper's PD-HCI metrics of
the lockstep ROS run (= the offline runner, bit-identical: test_ros_nodes.py) within 10 %,
compared like with like: the simulated run sampled as the bench samples (torque at the loop
rate, phase currents at 10 kHz; ``bag_runs.bench_sampled``).
"""
from __future__ import annotations

import json
import math
import os
import subprocess
import sys
import warnings
from collections import Counter
from pathlib import Path

import mcap_ros2.reader as mcap_ros2_reader
import pytest

from ieds_tools.launch import RunOptions, load_profile, run_options


def _env(domain: int) -> dict[str, str]:
    """LOCALHOST and the test's domain (the ``ros_domain_id`` fixture)."""
    return dict(os.environ, ROS_AUTOMATIC_DISCOVERY_RANGE="LOCALHOST",
                ROS_DOMAIN_ID=str(domain), PYTHONUNBUFFERED="1")


def _counts(bag: Path) -> Counter:
    """Messages per topic through mcap_ros2 (independent of our reader)."""
    (mcap,) = bag.glob("*.mcap")
    return Counter(m.channel.topic for m in mcap_ros2_reader.read_ros2_messages(str(mcap)))


def test_sim_can_runs_in_lockstep_and_hil_in_real_time() -> None:
    simcan = run_options(RunOptions(scenario="load_reversal", controller="pd-hci",
                                    mode="lockstep", record="/tmp/x"), load_profile("sim-can"))
    b, c, r = simcan["bridge_node"], simcan["controller_node"], simcan["recorder_node"]
    assert b["mode"] == "lockstep" and b["duration_s"] == 6.0
    assert b["emulator.scenario"] == "load_reversal" and b["wait_for_recorder"] is True
    assert c["use_sim_time"] is True
    assert "/clock" in r["expect_topics"] and "/ieds/drivetrain/torque_batch" not in (
        r["expect_topics"])
    rt = run_options(RunOptions(mode="realtime"), load_profile("sim-can"))
    assert rt["bridge_node"]["mode"] == "realtime"
    hil = run_options(RunOptions(mode="lockstep"), load_profile("hil"))
    assert "mode" not in hil["bridge_node"] and hil["controller_node"]["use_sim_time"] is False


@pytest.mark.ros
def test_sim_can_lockstep_reproduces_the_lockstep_ros_run(tmp_path, ros_domain_id) -> None:
    from ieds_controller.paper_results import run_metrics
    from ieds_controller.scenarios import load_scenario
    from ieds_controller.simulate import run_scenario
    from ieds_plant.params import load_params
    from ieds_tools.bag_runs import bench_sampled, run_from_bag

    p = subprocess.run([sys.executable, "-m", "ieds_tools.cli", "launch", "sim-can",
                        "--no-progress", "--scenario", "load_reversal", "--controller",
                        "pd-hci", "--record", "lr", "--bag-dir", str(tmp_path)],
                       env=_env(ros_domain_id), capture_output=True, text=True, timeout=300)
    assert p.returncode == 0, p.stderr[-3000:]
    log = (tmp_path / "lr.launch" / "bridge_node.log").read_text()
    summary = json.loads(next(line for line in log.splitlines()
                              if line.startswith("IEDS_SUMMARY "))[len("IEDS_SUMMARY "):])
    assert summary["mode"] == "lockstep" and summary["lockstep_periods"] == 6000
    assert summary["incomplete_sets"] == 0 and summary["frames_rx_rejected"] == 0
    assert summary["frames_lost"] == 0 and summary["counters"]["watchdog_trips"] == 0
    assert summary["emulator.dyn_state"] == "TORQUE_CONTROL"
    assert summary["counters"]["event_frames"] >= 2      # the load step went out at once
    assert (tmp_path / "lr.can.blf").stat().st_size > 100_000
    # the bag reads back with an independent reader; /clock drives the controller
    n = _counts(tmp_path / "lr")
    # a state set the controller has not answered within 100 ms is published again (best
    # effort may lose it): every re-send is counted, none is a new period
    assert n["/clock"] == 6001
    assert n["/ieds/drivetrain/joint_states"] == 6001 + summary["lockstep_republished"]
    assert n["/ieds/command/motor_torque"] == n["/ieds/motor/current_abc_batch"] == 6001

    sc = load_scenario("load_reversal")
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        params = load_params("paper")
    ref = run_metrics(bench_sampled(run_scenario(params, sc, "pd-hci")), sc, params)
    got = run_metrics(run_from_bag(tmp_path / "lr", scenario=sc.name), sc, params)
    # measured: torque fluctuation +4.1 %, speed 0.0 %, THD +6.4 %, settling -0.9 % / 0.0 %,
    # peak -0.2 % (latency: the same one period; quantisation: 0.01 N·m, 12.5 mA, 0.1 urad/s)
    for key in ("torque_fluctuation_pct", "speed_fluctuation_pct", "thd_pct",
                "settling_time_torque_s", "settling_time_speed_s", "peak_half_shaft_torque_nm"):
        assert math.isfinite(got[key]), key
        assert abs(got[key] - ref[key]) <= 0.10 * abs(ref[key]), (key, got[key], ref[key])


@pytest.mark.ros
def test_sim_can_lockstep_refuses_feedback_slower_than_a_period(tmp_path,
                                                              ros_domain_id) -> None:
    p = subprocess.run([sys.executable, "-m", "ieds_tools.cli", "launch", "sim-can",
                        "--no-progress", "--scenario", "steady_3000rpm_40Nm", "--duration",
                        "0.2", "--set", "bridge_node:emulator.latency_ms=2",
                        "--log-dir", str(tmp_path)],
                       env=_env(ros_domain_id), capture_output=True, text=True, timeout=120)
    assert p.returncode == 2, p.stderr[-2000:]
    assert "latency + jitter = 2.000 ms must stay below the loop period" in p.stderr

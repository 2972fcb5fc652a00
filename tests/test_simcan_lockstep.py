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
    assert summary["can_path"] == "native"        # the profile's default: the compiled path
    assert summary["incomplete_sets"] == 0 and summary["frames_rx_rejected"] == 0
    assert summary["frames_lost"] == 0 and summary["counters"]["watchdog_trips"] == 0
    assert summary["emulator.dyn_state"] == "TORQUE_CONTROL"
    assert summary["counters"]["event_frames"] >= 2      # the load step went out at once
    assert (tmp_path / "lr.can.blf").stat().st_size > 100_000
    # the bag reads back with an independent reader (contract v2: one state and one command
    # per period; /clock and the phase-current batches every 10 periods, the last batch
    # shorter at the end of the run)
    n = _counts(tmp_path / "lr")
    # a state set the controller has not answered within 100 ms is published again: every
    # re-send is counted, none is a new period
    republished = summary["lockstep_republished"]
    assert n["/ieds/state"] == 6001 + republished
    # one answer per period (a re-sent state may be answered again, with its stamp)
    assert 6001 <= n["/ieds/command"] <= 6001 + republished
    (mcap,) = (tmp_path / "lr").glob("*.mcap")
    stamps = {(m.ros_msg.header.stamp.sec, m.ros_msg.header.stamp.nanosec)
              for m in mcap_ros2_reader.read_ros2_messages(str(mcap), topics=["/ieds/command"])}
    assert len(stamps) == 6001
    assert n["/clock"] == 601 and n["/ieds/motor/current_abc_batch"] == 601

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


def _frames(log: Path) -> list[tuple[bool, int, bytes]]:
    """Every frame of a CAN log (direction, id, bytes), by python-can's reader."""
    import can

    return [(m.is_rx, m.arbitration_id, bytes(m.data)) for m in can.LogReader(str(log))]


@pytest.mark.ros
def test_sim_can_lockstep_frames_are_the_same_on_both_paths_and_every_run(
        tmp_path, ros_domain_id) -> None:
    """Lockstep sim-can is deterministic down to the bytes: two runs on the compiled path and
    one on the Python path (the profile's ``periodic: loop``) put the same frames on the bus
    in the same order, both directions (the CAN logs read back with python-can)."""
    import yaml

    from ieds_bench_bridge.can.profile import CONFIG_DIR

    doc = yaml.safe_load((CONFIG_DIR / "bench_sim_can.yaml").read_text())
    doc["periodic"] = "loop"
    python_profile = tmp_path / "bench_sim_can_python.yaml"
    python_profile.write_text(yaml.safe_dump(doc, sort_keys=False))   # the frame order
    logs = {}
    for run, extra in (("native1", []), ("native2", []),
                       ("python", ["--set", f"bridge_node:profile={python_profile}"])):
        p = subprocess.run([sys.executable, "-m", "ieds_tools.cli", "launch", "sim-can",
                            "--no-progress", "--scenario", "load_reversal", "--controller",
                            "pd-hci", "--duration", "0.4", "--record", run, "--bag-dir",
                            str(tmp_path), *extra],
                           env=_env(ros_domain_id), capture_output=True, text=True, timeout=300)
        assert p.returncode == 0, (run, p.stderr[-3000:])
        log = (tmp_path / f"{run}.launch" / "bridge_node.log").read_text()
        assert ("compiled CAN path" if run.startswith("native") else "Python CAN path") in log
        logs[run] = _frames(tmp_path / f"{run}.can.blf")
    assert len(logs["native1"]) > 400 * 8                # both directions, every period
    for run in ("native2", "python"):
        first = next((i for i, (a, b) in enumerate(zip(logs["native1"], logs[run])) if a != b),
                     None)
        assert first is None and len(logs[run]) == len(logs["native1"]), (run, first)

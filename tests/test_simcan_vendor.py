"""``ieds launch sim-can --bench-profile``: the controller against the example vendor bench
(docs/can.md, "Bringing your own bench") through the whole ROS and CAN path in lockstep. The CAN
FD variant reproduces the shipped bench (same loop, other layout: ``ieds compare`` R² ≥ 0.99 on
motor speed and half-shaft torque through the load reversal); the classic variant runs its
4 ms state sets on the 1 ms loop without a lost set, and its bag has no phase-current batch."""
from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest


def _env(domain: int) -> dict[str, str]:
    return dict(os.environ, ROS_AUTOMATIC_DISCOVERY_RANGE="LOCALHOST",
                ROS_DOMAIN_ID=str(domain), PYTHONUNBUFFERED="1")


def _launch(tmp_path: Path, name: str, domain: int, *extra: str) -> dict:
    p = subprocess.run([sys.executable, "-m", "ieds_tools.cli", "launch", "sim-can",
                        "--no-progress", "--scenario", "load_reversal", "--record", name,
                        "--bag-dir", str(tmp_path), *extra],
                       env=_env(domain), capture_output=True, text=True, timeout=400)
    assert p.returncode == 0, p.stderr[-3000:]
    log = (tmp_path / f"{name}.launch" / "bridge_node.log").read_text()
    summary = json.loads(next(line for line in log.splitlines()
                              if line.startswith("IEDS_SUMMARY "))[len("IEDS_SUMMARY "):])
    summary["_log"] = log
    return summary


@pytest.mark.ros
def test_example_fd_bench_reproduces_the_shipped_bench(tmp_path, ros_domain_id) -> None:
    from ieds_tools.bags.compare import CompareOptions, compare_bags

    # through the load step at 3 s and its first half second
    a = _launch(tmp_path, "shipped", ros_domain_id, "--controller", "pd-hci",
                "--duration", "3.5")
    b = _launch(tmp_path, "vendor", ros_domain_id, "--controller", "pd-hci",
                "--duration", "3.5", "--bench-profile", "bench_vendor_fd.yaml")
    assert b["profile"] == "vendor-example-fd" and b["can_path"] == "native"
    for s in (a, b):
        assert s["incomplete_sets"] == 0 and s["frames_rx_rejected"] == 0
        assert s["frames_lost"] == 0 and s["counters"]["watchdog_trips"] == 0
    assert "bench vendor-example-fd: no wheel angle on this bench" in b["_log"]
    res, _, _ = compare_bags(tmp_path / "shipped", tmp_path / "vendor",
                             CompareOptions(align="load-step"))
    d = res.as_dict()["signals"]
    assert d["motor_speed"]["r2"] >= 0.99, d["motor_speed"]
    assert d["half_shaft_torque"]["r2"] >= 0.99, d["half_shaft_torque"]


@pytest.mark.ros
def test_example_classic_bench_runs_its_slower_sets(tmp_path, ros_domain_id) -> None:
    s = _launch(tmp_path, "classic", ros_domain_id, "--controller", "none",
                "--duration", "0.4", "--bench-profile", "bench_vendor_classic")
    assert s["profile"] == "vendor-example-classic" and s["lockstep_periods"] == 400
    # a 4 ms state set on the 1 ms loop: the periods between two sets hold the newest values
    assert s["incomplete_sets"] == 0 and s["frames_lost"] == 0
    assert s["sets_published"] >= 400
    assert "no phase-current batch on this bench" in s["_log"]
    from ieds_tools.bags.reader import BagReader

    with BagReader(tmp_path / "classic") as r:
        assert "/ieds/motor/current_abc_batch" not in r.topics
        assert r.topics["/ieds/state"].count >= 400

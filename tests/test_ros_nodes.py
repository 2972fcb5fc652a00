"""End to end over DDS: the real plant, controller and recorder nodes as processes.

The loop closes (the speed reaches the set point, every command answers a state with its
stamp, the load steps at the scenario's instant), the bag reads back with an independent reader
(``mcap_ros2``), lockstep runs are reproducible, and SIGINT leaves a complete bag.
"""
from __future__ import annotations

import json
import math
import signal
import subprocess
import sys
import time
from collections import defaultdict
from pathlib import Path

import mcap_ros2.reader as mcap_ros2_reader
import numpy as np
import pytest
import yaml

pytestmark = pytest.mark.ros

RPM = math.pi / 30
#: Controller mode of the loop tests.
LOOP_CONTROLLER = "pd-hci"
SCENARIO = {
    "name": "ros_test_step", "description": "1000 -> 1100 rpm, load 20 -> 10 N·m",
    "duration_s": 1.2, "road_load": False,
    "initial": {"speed_rpm": 1000.0, "load_torque_nm": 20.0},
    "speed_reference": [{"t_s": 0.0, "speed_rpm": 1000.0}, {"t_s": 0.1, "speed_rpm": 1000.0},
                        {"t_s": 0.4, "speed_rpm": 1100.0}],
    "load_torque": [{"t_s": 0.0, "torque_nm": 20.0}, {"t_s": 0.6, "torque_nm": 10.0}],
}
#: Contract v2 (docs/interfaces.md), typed out: the test's independent copy of the names.
CONTRACT = ["/clock", "/ieds/state", "/ieds/command", "/ieds/motor/current_abc_batch",
            "/ieds/drivetrain/torque_batch", "/ieds/bench/load_torque", "/diagnostics"]
STATE = "/ieds/state"
COMMAND = "/ieds/command"
#: Indices in the v2 messages (the names are checked below).
I_T_REF, I_OMEGA_REF, U_D5 = 0, 8, 4
N_BATCH = 10


def ieds_launch(args: list[str], env: dict[str, str], **kw) -> subprocess.Popen:
    return subprocess.Popen([sys.executable, "-m", "ieds_tools.cli", "launch", "sim",
                             "--no-progress", *args], env=env, stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True, **kw)


def read_bag(bag: Path) -> dict[str, list]:
    """{topic: [(stamp_ns, log_time_ns, msg)]} through mcap_ros2 (independent of our reader)."""
    mcaps = sorted(bag.glob("*.mcap"))
    assert len(mcaps) == 1, list(bag.iterdir())
    out: dict[str, list] = defaultdict(list)
    for m in mcap_ros2_reader.read_ros2_messages(str(mcaps[0])):
        msg = m.ros_msg
        t = msg.header.stamp if hasattr(msg, "header") else msg.clock
        out[m.channel.topic].append((t.sec * 10**9 + t.nanosec, m.log_time_ns, msg))
    return out


def write_scenario(path: Path, **changes) -> Path:
    data = dict(SCENARIO, **changes)
    path.write_text(yaml.safe_dump(data))
    return path


@pytest.fixture(scope="module")
def lockstep_bag(tmp_path_factory, module_ros_domain_id, ros_env):
    tmp = tmp_path_factory.mktemp("ros_nodes")
    sc = write_scenario(tmp / "scenario.yaml")
    env = ros_env(module_ros_domain_id)
    p = ieds_launch(["--scenario", str(sc), "--controller", LOOP_CONTROLLER, "--mode",
                     "lockstep", "--record", "run1", "--bag-dir", str(tmp)], env)
    out, err = p.communicate(timeout=180)
    assert p.returncode == 0, err[-3000:]
    return tmp / "run1", err, sc, tmp


def test_lockstep_loop_closes_and_bag_reads_back(lockstep_bag) -> None:
    bag, err, _, _ = lockstep_bag
    assert "scenario complete" in err
    assert (bag / "metadata.yaml").is_file()
    data = read_bag(bag)
    assert set(CONTRACT) <= set(data), sorted(set(CONTRACT) - set(data))
    n = 1200
    js = data[STATE]
    st = np.array([s for s, _, _ in js])
    # plant time: state 0 is one period after the reset (as in the offline runner)
    assert len(js) == n + 1 and np.all(np.diff(st) == 1_000_000) and st[0] == 1_000_000
    m = js[5][2]
    assert list(m.name) == ["motor", "stage1_pinion", "stage1_gear", "stage2_pinion",
                            "stage2_gear", "wheel", "vehicle", "i_d", "i_q", "theta_e", "i_a",
                            "i_b", "i_c", "i_d5", "i_q5", "i_d7", "i_q7", "omega_e"]
    assert len(m.position) == len(m.velocity) == len(m.effort) == 18
    assert np.all(np.isnan(m.velocity[7:])) and np.all(np.isnan(m.effort[7:]))
    # every command answers a state, with its stamp, exactly once: one message per period
    cmd = data[COMMAND]
    assert [s for s, _, _ in cmd] == st.tolist()
    assert list(cmd[0][2].name) == ["t_ref", "t_target", "pd_correction", "load_assumed",
                                    "u_d5", "u_q5", "u_d7", "u_q7", "omega_ref",
                                    "load_scenario"]
    assert len(cmd[0][2].velocity) == len(cmd[0][2].effort) == 0
    # /clock every batch (10 periods) and at the end, not every period
    assert [s for s, _, _ in data["/clock"]] == st[N_BATCH - 1::N_BATCH].tolist() + [st[-1]]
    # bag time is the header stamp (sim time)
    assert all(s == t for s, t, _ in js)
    # the speed reaches the set point
    w = np.array([m.velocity[0] for _, _, m in js])
    ref = np.array([m.position[I_OMEGA_REF] for _, _, m in cmd])
    assert ref[-1] == pytest.approx(1100 * RPM)
    assert abs(w[-200:].mean() / (1100 * RPM) - 1) < 0.01, w[-200:].mean() / RPM
    # commands answer the states: T_ref follows the speed error (more torque on the ramp)
    tq = np.array([m.position[I_T_REF] for _, _, m in cmd])
    assert tq[250:400].mean() > tq[:100].mean() + 5.0
    # the dynamometer load steps exactly at 0.6 s (stamp <= t rule, lockstep determinism)
    loads = [(s, m.wrench.torque.z) for s, _, m in data["/ieds/bench/load_torque"]]
    assert loads == [(1_000_000, 20.0), (600_000_000, 10.0)]
    assert all(m.position[3] == (20.0 if s < 600_000_000 else 10.0) for s, _, m in cmd)
    tl = np.array([m.effort[6] for _, _, m in js])
    k = int(np.argmax(np.abs(tl - tl[590]) > 0.5 * abs(tl[590]) * 0.5))
    assert st[k] == 601_000_000, (k, tl[595:605])     # the period that starts at 0.600 s
    # batches: 10 periods of 40 samples of 25 us per message, stamped at their first sample,
    # contiguous; the last one (1 period) shorter
    for topic in ("/ieds/motor/current_abc_batch", "/ieds/drivetrain/torque_batch"):
        b = data[topic]
        assert len(b) == n // N_BATCH + 1
        assert [s for s, _, _ in b] == (st[::N_BATCH] - 1_000_000).tolist()
        m = b[10][2]
        assert m.header.frame_id == "dt_ns=25000"
        assert len(m.position) == len(m.velocity) == len(m.effort) == 40 * N_BATCH
        assert len(b[-1][2].position) == 40
    tb = data["/ieds/drivetrain/torque_batch"]
    assert tb[-1][2].velocity[-1] == pytest.approx(w[-1], rel=0.01)
    # the state's i_a is the phase current at its stamp: the next period's first sample
    ab = data["/ieds/motor/current_abc_batch"]
    ia_full = np.concatenate([np.asarray(m.position) for _, _, m in ab])
    assert ia_full.size == 40 * (n + 1)
    ia = np.array([m.position[10] for _, _, m in js])
    np.testing.assert_array_equal(ia[:-1], ia_full[40::40])
    # recorder: nothing lost; QoS and definitions in the metadata; the contract's version
    rep = json.loads((bag / "recorder.json").read_text())
    assert rep["lost_in_transport"] == {} and rep["write_dropped"] == 0
    meta = yaml.safe_load((bag / "metadata.yaml").read_text())["rosbag2_bagfile_information"]
    topics = {t["topic_metadata"]["name"]: t for t in meta["topics_with_message_count"]}
    assert topics[STATE]["message_count"] == n + 1
    qos = topics[COMMAND]["topic_metadata"]["offered_qos_profiles"]
    assert qos[0]["reliability"] == "reliable" and qos[0]["depth"] == 100
    assert topics["/clock"]["topic_metadata"]["type"] == "rosgraph_msgs/msg/Clock"
    assert meta["custom_data"]["ieds.mode"] == "lockstep"
    assert meta["custom_data"]["ieds.contract"] == "2"
    # diagnostics of every node
    names = {s.name for _, _, m in data["/diagnostics"] for s in m.status}
    assert {"ieds/plant_node", "ieds/controller_node"} <= names


def test_lockstep_bag_reruns_exactly_and_reads_like_the_offline_tools(lockstep_bag) -> None:
    """The readers of v2: ``ieds replay --rerun-controller`` on the node's bag finds no
    difference (the controller core fed what the node was fed), and ``ieds compare`` of the
    bag with itself extracts every signal."""
    from ieds_tools.bags.compare import CompareOptions, compare_bags
    from ieds_tools.replay import rerun_controller

    bag, _, _, _ = lockstep_bag
    res = rerun_controller(bag)
    assert res.passed and res.n_answered == 1201, res.as_dict()
    assert max(c.max_abs for c in res.channels.values()) == 0.0
    cmp, _, _ = compare_bags(bag, bag, CompareOptions(align="none"))
    assert all(s["max_error"] == 0.0 for s in cmp.signals.values())
    assert cmp.metrics["a"]["thd_ia"]["gaps"] == 0


def test_lockstep_runs_are_reproducible(lockstep_bag, ros_domain_id, ros_env) -> None:
    bag, _, sc, tmp = lockstep_bag
    env = ros_env(ros_domain_id)
    p = ieds_launch(["--scenario", str(sc), "--controller", LOOP_CONTROLLER, "--duration",
                     "0.7", "--record", "run2", "--bag-dir", str(tmp)], env)
    _, err = p.communicate(timeout=180)
    assert p.returncode == 0, err[-3000:]
    a = read_bag(bag)
    b = read_bag(tmp / "run2")
    for topic in (STATE, COMMAND):
        xa = [(s, bytes(np.asarray(m.effort if topic == STATE else m.position, float)))
              for s, _, m in a[topic][:701]]
        xb = [(s, bytes(np.asarray(m.effort if topic == STATE else m.position, float)))
              for s, _, m in b[topic]]
        assert len(xb) == 701 and xa == xb, topic     # bit for bit


def test_lockstep_bag_equals_the_offline_runner(tmp_path, ros_domain_id, ros_env) -> None:
    """The nodes run the same controller as the library: bit-identical to ``run_scenario``
    (so the bag's Section 4.1 metrics equal ``ieds simulate``'s, not just within 5 %)."""
    import warnings

    from ieds_controller.scenarios import load_scenario
    from ieds_controller.simulate import run_scenario
    from ieds_plant.params import load_params

    env = ros_env(ros_domain_id)
    p = ieds_launch(["--scenario", "steady_3000rpm_40Nm", "--controller", "pd-hci",
                     "--duration", "0.4", "--record", "same", "--bag-dir", str(tmp_path)], env)
    _, err = p.communicate(timeout=180)
    assert p.returncode == 0, err[-3000:]
    data = read_bag(tmp_path / "same")
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        run = run_scenario(load_params("paper"), load_scenario("steady_3000rpm_40Nm"),
                           "pd-hci")
    js = data[STATE]
    cmd = data[COMMAND]
    n = len(js) - 1
    assert n == 400
    # bag state k (stamp (k + 1) ms) is the offline output k - 1; command k answers state k.
    # Same cores, same inputs: equal to rounding. (Bit-identical with a warm numba cache; a
    # cold cache may compile the fast-math kernel in another process with last-bit
    # differences, which the loop then carries: 1e-6 relative bounds that over 0.4 s.)
    tol = {"rtol": 1e-6, "atol": 1e-6}
    np.testing.assert_allclose(np.array([m.effort[:7] for _, _, m in js[1:]]),
                               run.effort[:n], **tol)
    np.testing.assert_allclose(np.array([m.position[I_T_REF] for _, _, m in cmd[:n]]),
                               run.torque_ref_nm[:n], **tol)
    np.testing.assert_allclose(np.array([m.position[U_D5:U_D5 + 4] for _, _, m in cmd[:n]]),
                               run.harmonic_v[:n], **tol)
    assert [s for s, _, _ in js[1:]] == [int(round(t * 1e9)) for t in run.t_s[:n]]


def test_sigint_leaves_a_complete_bag(tmp_path, ros_domain_id, ros_env) -> None:
    sc = write_scenario(tmp_path / "scenario.yaml", duration_s=30.0)
    env = ros_env(ros_domain_id)
    p = ieds_launch(["--scenario", str(sc), "--controller", LOOP_CONTROLLER, "--mode",
                     "realtime", "--record", "cut", "--bag-dir", str(tmp_path)], env)
    log = tmp_path / "cut.launch" / "plant_node.log"
    end = time.monotonic() + 60
    while time.monotonic() < end and "IEDS_PROGRESS" not in (
            log.read_text() if log.exists() else ""):
        time.sleep(0.2)
    time.sleep(1.5)
    p.send_signal(signal.SIGINT)
    _, err = p.communicate(timeout=60)
    assert p.returncode == 130, err[-3000:]
    bag = tmp_path / "cut"
    meta = yaml.safe_load((bag / "metadata.yaml").read_text())["rosbag2_bagfile_information"]
    data = read_bag(bag)                      # the whole file reads: summary written
    counts = {t["topic_metadata"]["name"]: t["message_count"]
              for t in meta["topics_with_message_count"]}
    assert {k: len(v) for k, v in data.items()} == {k: v for k, v in counts.items() if v}
    js = data[STATE]
    assert len(js) > 500
    assert "/clock" not in counts                       # real time: wall stamps, no /clock
    st = np.array([s for s, _, _ in js])
    assert abs(st[0] / 1e9 - time.time()) < 600         # wall time
    diag = [s for _, _, m in data["/diagnostics"] for s in m.status
            if s.name == "ieds/plant_node"]
    keys = {kv.key for s in diag for kv in s.values}
    assert {"deadline_miss_pct", "command_age_ms_p99", "late_commands", "overruns",
            "command_timeouts"} <= keys
    rep = json.loads((bag / "recorder.json").read_text())
    assert rep["messages"] == sum(counts.values())


def test_pingpong_baseline_runs(ros_domain_id, ros_env) -> None:
    """The benchmark's transport baseline (bare rclpy ping-pong, two processes)."""
    from ieds_tools.benchmarks.ros import pingpong

    env = ros_env(ros_domain_id)
    for variant in ("raw", "typed"):
        assert pingpong(variant, 200, env=env, timeout_s=60) > 50.0

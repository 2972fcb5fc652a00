"""Managed nodes, from the outside: an rclpy lifecycle client (lifecycle_msgs services) against
the nodes ``ieds launch`` started and brought up itself.

- ``ieds launch sim --mode realtime``: the plant node lists ``lifecycle_msgs/srv/GetState``
  (also through ``ieds lifecycle``); deactivated it holds (no state published), activated it
  resumes and the run completes in full; its /diagnostics components carry their hardware ids;
- ``ieds launch sim-can --mode realtime``: the bridge node lists the services; taken from active
  to inactive, the MC_Command frames on the bus (its CAN log, read back with python-can and
  decoded with cantools from the DBC) go to zero torque with ``enable`` off while their alive
  counter keeps counting; activated again, it re-arms and torque flows;
- a transition the node refuses (a missing bench profile) ends the launch with exit code 2 and
  the node's reason.
"""
from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest
from sensor_msgs.msg import JointState

from ieds_common import contract as C
from ieds_common import node as rn
from ieds_tools.lifecycle_client_node import LifecycleClient

pytestmark = pytest.mark.ros


def _env(domain: int) -> dict[str, str]:
    env = dict(os.environ)
    env.update(ROS_DOMAIN_ID=str(domain), ROS_AUTOMATIC_DISCOVERY_RANGE="LOCALHOST",
               PYTHONUNBUFFERED="1")
    return env


def _launch(domain: int, log_dir: Path, *args: str) -> subprocess.Popen[str]:
    return subprocess.Popen(
        [sys.executable, "-m", "ieds_tools.cli", "launch", *args, "--no-progress",
         "--log-dir", str(log_dir)], env=_env(domain), stdout=subprocess.PIPE,
        stderr=subprocess.STDOUT, text=True)


def _stop(proc: subprocess.Popen) -> None:
    """A failed test stops its launcher the polite way (it stops its nodes), then kills."""
    if proc.poll() is None:
        proc.send_signal(signal.SIGINT)
        try:
            proc.communicate(timeout=30)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.communicate()


def _wait_state(lc: LifecycleClient, node: str, state: str, timeout_s: float) -> str:
    """Ask until ``node`` is in ``state`` or ``timeout_s`` passed; a query left unanswered (a
    node busy starting on a loaded machine: the client's own 5 s) is asked again."""
    from ieds_tools.errors import LifecycleError

    end = time.monotonic() + timeout_s
    got = ""
    while time.monotonic() < end:
        try:
            got = lc.get_state(node)
        except LifecycleError as exc:
            if time.monotonic() >= end:
                raise
            got = str(exc)
            continue
        if got == state:
            return got
        time.sleep(0.1)
    return got


def _summary(log: Path) -> dict:
    for line in reversed(log.read_text().splitlines()):
        if "IEDS_SUMMARY " in line:
            return json.loads(line.split("IEDS_SUMMARY ", 1)[1])
    raise AssertionError(f"no IEDS_SUMMARY in {log}")


def test_plant_node_is_managed_during_launch_sim_and_pauses_when_inactive(
        tmp_path, ros_domain_id) -> None:
    dom = ros_domain_id
    # real time: the run's length is wall time, whatever the machine's speed (a lockstep run
    # may be over before the client has looked)
    proc = _launch(dom, tmp_path, "sim", "--scenario", "steady_3000rpm_40Nm", "--controller",
                   "pd-hci", "--mode", "realtime", "--duration", "10")
    try:
        with LifecycleClient(dom, "lifecycle_test_client") as lc:
            lc.wait_for("plant_node", 60.0)
            services = lc.services("plant_node")
            assert services.get("/plant_node/get_state") == ["lifecycle_msgs/srv/GetState"]
            assert "lifecycle_msgs/srv/ChangeState" in services["/plant_node/change_state"]
            assert _wait_state(lc, "plant_node", "active", 120.0) == "active"
            assert set(lc.available_transitions("plant_node")) == {"deactivate", "shutdown"}
            diag = _collect_diagnostics(lc)
            stamps: list[int] = []                           # of the states received
            sub = lc.node.create_subscription(
                JointState, C.STATE,                         # best effort: real time's QoS
                lambda m: stamps.append(m.header.stamp.sec * 10**9 + m.header.stamp.nanosec),
                rn.qos("best_effort", 10))
            assert _spin_until(lc, lambda: stamps, 60.0)     # running
            assert lc.change_state("plant_node", "deactivate") == "inactive"
            t_off = time.time_ns()       # inactive from here: no state stamped later (+ a period)
            _spin_count(lc, [], 1.3)     # watch for one (messages on the way arrive meanwhile)
            held = [s for s in stamps if s > t_off + 1_000_000]
            assert not held, f"{len(held)} states published while inactive"
            # the command line does the same (what a user types) -- while the plant is
            # inactive, so the run cannot end before a command line starting slowly on a
            # loaded machine has looked (it once did, 10 s of run being all the window)
            cli = subprocess.run([sys.executable, "-m", "ieds_tools.cli", "lifecycle",
                                  "plant_node", "list", "--domain-id", str(dom), "--json"],
                                 env=_env(dom), capture_output=True, text=True, timeout=60)
            assert cli.returncode == 0, cli.stderr
            listed = json.loads(cli.stdout)
            assert (listed["node"], listed["state"]) == ("plant_node", "inactive"), listed
            assert set(listed["transitions"]) == {"activate", "cleanup", "shutdown"}, listed
            assert lc.change_state("plant_node", "activate") == "active"
            t_on = time.time_ns()
            assert _spin_until(lc, lambda: stamps[-1] > t_on, 60.0)      # resumed
            lc.node.destroy_subscription(sub)
            _spin_count(lc, [], 1.5)                         # a diagnostics period or two
        # one status per component (dds_loop, watchdog) beside the node's summary
        loop, wd = diag.get("ieds/plant_node/dds_loop"), diag.get("ieds/plant_node/watchdog")
        assert loop and wd, sorted(diag)
        assert loop[-1][2] == f"dds:ROS_DOMAIN_ID={dom}", loop[-1]
        # OK, or WARN with deadline misses (this machine's timing); never ERROR or STALE
        assert loop[-1][0] in (0, 1) and "deadline_misses" in loop[-1][3], loop[-1]
        assert (loop[-1][0] == 1) == ("deadline misses since" in loop[-1][1])
        levels = {lv: m for lv, m, _, _ in wd}
        assert levels.get(0) == "commands fresh", wd[-1]                 # seen OK
        assert set(levels) <= {0, 1, 2}
        assert all((lv == 2) == m.startswith("commands timed out") for lv, m, _, _ in wd)
        out, _ = proc.communicate(timeout=240)
    finally:
        _stop(proc)
    assert proc.returncode in (0, 5), out[-3000:]          # 5: graded invalid (timing here)
    st = _summary(tmp_path / "plant_node.log")
    assert st["steps"] == 10_000 and st["pauses"] == 1, st     # the whole run, one pause
    # the watchdog component counts the supervisor's timeouts: never more than the run had
    assert int(wd[-1][3]["command_timeouts"]) <= st["command_timeouts"]
    assert st["lifecycle"] == "active"


def _collect_diagnostics(lc: LifecycleClient) -> dict[str, list[tuple[int, str, str, dict]]]:
    """Subscribe the client to /diagnostics: status name -> [(level, message, hardware_id,
    values)] as they come (while the client spins)."""
    from diagnostic_msgs.msg import DiagnosticArray

    seen: dict[str, list[tuple[int, str, str, dict]]] = {}

    def on_diag(msg: DiagnosticArray) -> None:
        for st in msg.status:
            level = st.level[0] if isinstance(st.level, bytes) else int(st.level)
            seen.setdefault(st.name, []).append(
                (level, st.message, st.hardware_id, {kv.key: kv.value for kv in st.values}))

    lc.node.create_subscription(DiagnosticArray, C.DIAGNOSTICS, on_diag, rn.DIAGNOSTICS_QOS)
    return seen


def _spin_until(lc: LifecycleClient, cond, timeout_s: float) -> bool:
    """Spin the client until ``cond()`` or ``timeout_s`` (a hang detector)."""
    end = time.monotonic() + timeout_s
    while time.monotonic() < end and not cond():
        lc.executor.spin_once(timeout_sec=0.05)
    return bool(cond())


def _spin_count(lc: LifecycleClient, counts: list[int], seconds: float) -> int:
    """Spin the client for ``seconds``; the number of messages that came meanwhile."""
    n0 = len(counts)
    end = time.monotonic() + seconds
    while time.monotonic() < end:
        lc.executor.spin_once(timeout_sec=0.05)
    return len(counts) - n0


@pytest.fixture(scope="module")
def bridge_lifecycle_run(tmp_path_factory, module_ros_domain_id):
    """``ieds launch sim-can --mode realtime`` (10 s): once the bridge has armed, deactivated
    for 1 s, then activated again; its MC_Command frames from the CAN log, the times around
    the inactive second, its /diagnostics components."""
    import can
    import cantools

    from ieds_bench_bridge.can.profile import CONFIG_DIR

    dom = module_ros_domain_id
    tmp = tmp_path_factory.mktemp("bridge_lifecycle")
    blf = tmp / "bridge.blf"
    proc = _launch(dom, tmp, "sim-can", "--scenario", "steady_3000rpm_40Nm",
                   "--controller", "pd-hci", "--mode", "realtime", "--duration", "10",
                   "--set", f"bridge_node:can_log_path={blf}",
                   "--set", "bridge_node:end_on_trip=false",
                   # a watchdog trip at the start (a process starting cold on a fresh clone
                   # held the commands up 0.1-0.3 s once in CI) re-arms: this test is of the
                   # lifecycle, the watchdog has its own (tests/test_bridge_ros.py)
                   "--set", "bridge_node:auto_arm=always")
    try:
        with LifecycleClient(dom, "lifecycle_test_client") as lc:
            lc.wait_for("bridge_node", 60.0)
            services = lc.services("bridge_node")
            assert services.get("/bridge_node/get_state") == ["lifecycle_msgs/srv/GetState"]
            assert _wait_state(lc, "bridge_node", "active", 120.0) == "active"
            diag = _collect_diagnostics(lc)
            end = time.monotonic() + 60.0               # armed, torque flowing (the first
            while time.monotonic() < end and not any(  # commands may come late here)
                    m == "armed: commands fresh"
                    for _, m, _, _ in diag.get("ieds/bridge_node/watchdog", [])):
                _spin_count(lc, [], 0.2)
            _spin_count(lc, [], 0.5)
            assert lc.change_state("bridge_node", "deactivate") == "inactive"
            t_off = time.time()                        # deactivated by now
            assert "activate" in lc.available_transitions("bridge_node")
            _spin_count(lc, [], 1.0)
            t_on = time.time()                         # still inactive
            assert lc.change_state("bridge_node", "activate") == "active"
            _spin_count(lc, [], 1.5)
        out, _ = proc.communicate(timeout=240)
    finally:
        _stop(proc)
    assert proc.returncode in (0, 5), out[-3000:]          # 5: graded invalid (timing here)
    db = cantools.database.load_file(str(CONFIG_DIR / "ieds_bench.dbc"))
    cmd = db.get_message_by_name("MC_Command")
    frames = []
    with can.BLFReader(str(blf)) as reader:
        for msg in reader:
            if msg.arbitration_id == cmd.frame_id and not msg.is_rx:
                frames.append((msg.timestamp, cmd.decode(msg.data, decode_choices=False)))
    return {"frames": frames, "t_off": t_off, "t_on": t_on, "diag": diag}


def test_bridge_node_deactivate_zeroes_torque_frames_counters_keep_counting(
        bridge_lifecycle_run) -> None:
    run = bridge_lifecycle_run
    frames, t_off, t_on, diag = run["frames"], run["t_off"], run["t_on"], run["diag"]
    assert frames, "no MC_Command frames in the CAN log"
    before = [d for t, d in frames if t < t_off]
    inactive = [d for t, d in frames if t_off < t < t_on]
    after = [d for t, d in frames if t > t_on + 1.0]
    assert any(abs(d["torque_ref_nm"]) > 1.0 and d["enable"] == 1 for d in before)
    # inactive: the frames go on at zero torque, disabled, their alive counter counting
    assert inactive, "no frames while inactive"
    assert all(d["torque_ref_nm"] == 0 and d["enable"] == 0 for d in inactive)
    counters = [int(d["counter"]) for d in inactive]
    steps = {(b - a) % 16 for a, b in zip(counters, counters[1:])}
    assert steps <= {1}, f"alive counter steps while inactive: {sorted(steps)}"
    # active again: re-armed (auto_arm once per activation), torque flows
    assert any(abs(d["torque_ref_nm"]) > 1.0 and d["enable"] == 1 for d in after)
    # /diagnostics: one status per component, with its hardware id
    for name in ("can_bus", "mc_link", "dyno_link", "watchdog", "dds_loop"):
        assert diag.get(f"ieds/bridge_node/{name}"), (name, sorted(diag))
    bus = diag["ieds/bridge_node/can_bus"][-1]
    assert bus[2].startswith("virtual:ieds-") and int(bus[3]["frames_tx"]) > 0, bus
    assert diag["ieds/bridge_node/mc_link"][-1][2].startswith("motor controller@virtual:")
    lifecycle = [v["lifecycle"] for _, _, _, v in diag["ieds/bridge_node/dds_loop"]]
    assert "inactive" in lifecycle and lifecycle[-1] == "active", lifecycle


@pytest.mark.realtime
def test_bridge_node_inactive_frames_timing(bridge_lifecycle_run, timing) -> None:
    # inactive, the frames go on at their cycle (the emulator's thread drives the one-process
    # bench); the schedule leaves at most burst + margin cycles between two frames
    from ieds_bench_bridge.can.profile import load_profile
    from ieds_bench_bridge.can.schedule import BACKSTOP_MARGIN_FRAMES, DEFAULT_BURST_FRAMES

    run = bridge_lifecycle_run
    cycle_s = load_profile("bench_sim_can.yaml").cycle_times_s["MC_Command"]
    max_gap = DEFAULT_BURST_FRAMES + BACKSTOP_MARGIN_FRAMES
    window_s = run["t_on"] - run["t_off"]
    n = sum(1 for t, _ in run["frames"] if run["t_off"] < t < run["t_on"])
    timing.check(n > window_s / cycle_s / max_gap - 1,
                 f"frames while inactive at >= 1/{max_gap:g} of their {cycle_s * 1e3:g} ms cycle",
                 f"{n} frames in {window_s:.2f} s")


def test_a_refused_transition_ends_the_launch_with_the_nodes_reason(
        tmp_path, ros_domain_id) -> None:
    proc = _launch(ros_domain_id, tmp_path, "sim-can", "--scenario", "steady_3000rpm_40Nm",
                   "--duration", "0.5", "--set", "bridge_node:profile=no_such_bench.yaml")
    out, _ = proc.communicate(timeout=180)
    assert proc.returncode == 2, out[-3000:]
    assert "configure failed" in out and "no_such_bench.yaml" in out, out[-3000:]
    assert "[launch] ok" not in out


def test_plant_node_cleanup_before_the_run_then_configure_again_runs(
        tmp_path, ros_domain_id) -> None:
    """configure -> cleanup -> configure -> activate on a plant node started on its own: the
    cleanup (served inside the node's loop) drops and re-creates the topics without taking the
    loop down, and the run then publishes states, answers its services and ends by itself."""
    from ieds_controller.controller_node import __file__ as ctrl_file

    dom = ros_domain_id
    log = (tmp_path / "plant.log").open("w")
    ctrl = subprocess.Popen(                 # the plant's real time waits for a controller
        [sys.executable, "-m", "ieds_controller.controller_node", "--ros-args", "-r",
         "__node:=controller_node", "--params-file",
         str(Path(ctrl_file).parent / "config" / "controller.yaml")], env=_env(dom),
        stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    proc = subprocess.Popen(
        [sys.executable, "-m", "ieds_plant.plant_node", "--ros-args", "-r",
         "__node:=plant_node", "-p", "lifecycle.autostart:=false", "-p", "mode:=realtime",
         "-p", "duration_s:=3.0"], env=_env(dom), stdout=log, stderr=subprocess.STDOUT,
        text=True)
    try:
        with LifecycleClient(dom, "lifecycle_test_client") as lc:
            lc.wait_for("plant_node", 60.0)
            assert lc.get_state("plant_node") == "unconfigured"
            assert lc.change_state("plant_node", "configure") == "inactive"
            assert lc.change_state("plant_node", "cleanup") == "unconfigured"
            assert lc.change_state("plant_node", "configure") == "inactive"
            counts: list[int] = []
            lc.node.create_subscription(JointState, C.STATE, lambda m: counts.append(1),
                                        rn.qos("best_effort", 10))
            assert lc.change_state("plant_node", "activate") == "active"
            # states flow once the plant has found its controller (real time waits for it:
            # its start-up on a loaded machine once took longer than a fixed 1.5 s window)
            assert _spin_until(lc, lambda: len(counts) > 100, 60.0), len(counts)
            assert lc.get_state("plant_node") == "active"  # services still served
        assert proc.wait(timeout=60) in (0, 5)            # 5: graded invalid (no controller)
    finally:
        _stop(proc)
        _stop(ctrl)
        log.close()
    st = _summary(tmp_path / "plant.log")
    assert st["steps"] == 3000 and st["lifecycle"] == "active", st

"""Faults over DDS with the real nodes as processes.

Real time: the controller is killed mid-run -> the plant reports it in /diagnostics within three
loop periods (steady clock), the torque ramps to the fallback (zero), and when the controller
comes back the torque returns without a step larger than :data:`STEP_BOUND_NM`.
Lockstep: a controller that disappears ends the run after ``lockstep_timeout_s`` with a clear
message and exit code 3; one that never appears, after ``startup_timeout_s`` with exit code 4.
"""
from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from collections import defaultdict
from pathlib import Path

import mcap_ros2.reader as mcap_ros2_reader
import numpy as np
import pytest

pytestmark = pytest.mark.ros

W0 = 1000 * 3.141592653589793 / 30
PERIOD_MS = 1.0
RAMP_NM_PER_S = 400.0
#: Largest change of the torque applied to the motor controller between two periods from the
#: kill until the torque has caught up with the restarted controller [N·m]: the fallback and
#: resume ramps are 400 N·m/s = 0.4 N·m per period (the plant reports it: fault_max_step_nm).
STEP_BOUND_NM = 0.4 + 1e-9
#: The same seen in the electromagnetic torque (independent of the plant's report): the change
#: of its 20-period means between consecutive windows (ripple averaged out) [N·m].
WINDOW = 20
WINDOW_STEP_BOUND_NM = RAMP_NM_PER_S * WINDOW * 1e-3 + 4.0   # + the ripple left in the means
SMOOTH = 5


def smooth(x: np.ndarray) -> np.ndarray:
    return np.convolve(x, np.ones(SMOOTH) / SMOOTH, mode="valid")


def ros_env(domain: int, rt_priority: int = 0) -> dict[str, str]:
    """LOCALHOST, the test's domain (the ``ros_domain_id`` fixture) and an optional SCHED_FIFO
    priority for the nodes."""
    env = dict(os.environ)
    env["ROS_AUTOMATIC_DISCOVERY_RANGE"] = "LOCALHOST"
    env["ROS_DOMAIN_ID"] = str(domain)
    env["PYTHONUNBUFFERED"] = "1"
    if rt_priority:
        env["IEDS_RT_PRIORITY"] = str(rt_priority)
    return env


def _fifo_allowed() -> bool:
    try:
        return subprocess.run(["chrt", "-f", "1", "true"], capture_output=True).returncode == 0
    except OSError:
        return False


def start(module: str, params: dict, env: dict, log: Path) -> subprocess.Popen:
    args = [sys.executable, "-m", module, "--ros-args"]
    for k, v in params.items():
        val = ("true" if v else "false") if isinstance(v, bool) else str(v)
        args += ["-p", f"{k}:={val}"]
    return subprocess.Popen(args, env=env, stdout=open(log, "w"), stderr=subprocess.STDOUT)


def wait_for_line(log: Path, text: str, timeout: float) -> bool:
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        if log.exists() and text in log.read_text():
            return True
        time.sleep(0.05)
    return False


def stop(p: subprocess.Popen, timeout: float = 20.0) -> int:
    if p.poll() is None:
        p.send_signal(signal.SIGINT)
    try:
        return p.wait(timeout)
    except subprocess.TimeoutExpired:
        p.kill()
        return p.wait()


PLANT = {"initial_speed_rad_s": W0, "initial_load_nm": 20.0, "road_load": False,
         "fallback": "zero_ramp", "fallback_ramp_nm_per_s": RAMP_NM_PER_S,
         "resume_ramp_nm_per_s": RAMP_NM_PER_S, "command_timeout_ms": 2.0 * PERIOD_MS,
         "progress_period_s": 0.2}
CONTROLLER = {"mode": "pd-hci", "speed_reference_rad_s": W0, "load_torque_nm": 20.0}


@pytest.mark.realtime
def test_realtime_controller_killed_then_back(tmp_path, ros_domain_id) -> None:
    env = ros_env(ros_domain_id, 20 if _fifo_allowed() else 0)
    bag = tmp_path / "fault"
    plant = start("ieds_plant.plant_node", {**PLANT, "mode": "realtime", "duration_s": 7.0,
                                            "wait_for_recorder": True},
                  env, tmp_path / "plant.log")
    rec_topics = "[/ieds/state,/ieds/command,/ieds/bench/load_torque,/diagnostics]"
    recorder = start("ieds_tools.recorder_node",
                     {"bag_path": str(bag), "topics": rec_topics, "expect_topics": rec_topics},
                     {**env, "IEDS_RT_PRIORITY": "5" if env.get("IEDS_RT_PRIORITY") else ""},
                     tmp_path / "rec.log")
    ctrl = start("ieds_controller.controller_node", CONTROLLER, env, tmp_path / "ctrl1.log")
    try:
        assert wait_for_line(tmp_path / "plant.log", "IEDS_PROGRESS", 60), \
            (tmp_path / "plant.log").read_text()[-2000:]
        time.sleep(1.5)
        kill_ns = time.monotonic_ns()          # CLOCK_MONOTONIC: the plant's steady clock
        ctrl.kill()
        ctrl.wait()
        time.sleep(1.0)
        back_ns = time.monotonic_ns()
        ctrl = start("ieds_controller.controller_node", CONTROLLER, env,
                     tmp_path / "ctrl2.log")
        assert plant.wait(60) == 0, (tmp_path / "plant.log").read_text()[-3000:]
    finally:
        for p in (ctrl, plant):
            stop(p)
        rec_code = stop(recorder)      # checked below: an assert here would hide the failure
    assert rec_code == 0, (tmp_path / "rec.log").read_text()[-2000:]
    data = defaultdict(list)
    for m in mcap_ros2_reader.read_ros2_messages(str(next(bag.glob("*.mcap")))):
        msg = m.ros_msg
        data[m.channel.topic].append((msg.header.stamp.sec * 10**9 + msg.header.stamp.nanosec,
                                      msg))
    events = []
    for _, arr in data["/diagnostics"]:
        for s in arr.status:
            kv = {x.key: x.value for x in s.values}
            if s.name == "ieds/plant_node" and "event" in kv:
                events.append((int(kv["event_steady_ns"]), kv, s.level, s.message))
    timeouts = [e for e in events if e[1]["event"] == "timeout"]
    assert timeouts, events
    # the first timeout after the kill: reported within three periods of the last command
    ev_ns, kv, level, message = min((e for e in timeouts if e[0] > kill_ns),
                                    key=lambda e: e[0])
    assert level in (2, b"\x02") and "no command" in message
    last_rx = int(kv["last_command_steady_ns"])
    assert last_rx <= kill_ns + 2_000_000          # a command in flight while SIGKILL lands
    latency_periods = (ev_ns - last_rx) / (PERIOD_MS * 1e6)
    assert latency_periods <= 3.0, kv
    assert (ev_ns - kill_ns) / 1e6 <= 3 * PERIOD_MS + 2.0, kv
    assert int(kv["published_steady_ns"]) - ev_ns < PERIOD_MS * 1e6, kv   # same period
    # torque falls to the fallback (zero ramp at 400 N·m/s: 20 N·m in 50 ms)
    js = data["/ieds/state"]
    st = np.array([s for s, _ in js])
    te = np.array([m.effort[0] for _, m in js])
    # real time: stamps are wall time (not sim time); steady -> stamp via the event's stamp
    assert st[0] > 1000 * 10**9
    ev_stamp = next(s for s, arr in data["/diagnostics"] for x in arr.status
                    if any(k.key == "event_steady_ns" and int(k.value) == ev_ns
                           for k in x.values))
    i_ev = int(np.searchsorted(st, ev_stamp))
    ts = smooth(te)                                  # ts[i] = mean of te[i:i + SMOOTH]
    assert ts[i_ev - 10] == pytest.approx(20.0, abs=2.0)
    assert np.all(np.abs(ts[i_ev + 100:i_ev + 800]) < 1.0), ts[i_ev + 90:i_ev + 110]
    # ... and returns without a jump when the controller is back
    resumed = [e for e in events if e[1]["event"] == "resumed" and e[0] > back_ns]
    done = [e for e in events if e[1]["event"] == "resume_done" and e[0] > back_ns]
    assert resumed and done, events
    r_stamp = next(s for s, arr in data["/diagnostics"] for x in arr.status
                   if any(k.key == "event_steady_ns" and int(k.value) == resumed[0][0]
                          for k in x.values))
    assert r_stamp > ev_stamp
    # while the controller is dead the plant reports the fault in /diagnostics (1 Hz), and once
    # the 20 N·m ramp is done (50 ms at 400 N·m/s, 100 ms allowed) with no torque applied
    fault_diag = [(s, {x.key: x.value for x in d.values}) for s, arr in data["/diagnostics"]
                  for d in arr.status if d.name == "ieds/plant_node"]
    dead = [(s, d) for s, d in fault_diag if ev_stamp + 100_000_000 < s < r_stamp]
    assert dead and all(d.get("state") == "fault" and float(d["applied_torque_nm"]) == 0.0
                        for _, d in dead), dead
    done_kv = done[0][1]
    plant_step = float(done_kv["fault_max_step_nm"])
    d_stamp = next(s for s, arr in data["/diagnostics"] for x in arr.status
                   if any(k.key == "event_steady_ns" and int(k.value) == done[0][0]
                          for k in x.values))
    i_d = int(np.searchsorted(st, d_stamp))
    seg = te[i_ev:i_d + 1]            # kill -> caught up: the torque the plant shapes
    means = seg[:seg.size // WINDOW * WINDOW].reshape(-1, WINDOW).mean(axis=1)
    win_step = np.abs(np.diff(means)).max()
    print(f"fault: detect {latency_periods:.2f} periods after the last command, "
          f"{(ev_ns - kill_ns) / 1e6:.2f} ms after the kill; applied torque max step "
          f"{plant_step:.3f} N·m/period; Te {WINDOW}-period means max step {win_step:.2f} N·m")
    assert plant_step <= STEP_BOUND_NM, done_kv
    assert win_step <= WINDOW_STEP_BOUND_NM, means
    wm = np.array([m.velocity[0] for _, m in js])
    print(f"end: Te {te[-500:].mean():.2f} N·m, speed {wm[-500:].mean() / W0:.4f} x reference")
    later = [e for e in timeouts if e[0] > done[0][0]]
    if later and abs(wm[-200:].mean() / W0 - 1) >= 0.02:
        # the machine stalled the loop again after the recovery (the plant fell back to zero
        # torque once more): how fast the speed comes back is not this test's to judge then
        pytest.skip(f"{len(later)} command timeouts after the resume (machine stalls): speed "
                    f"{wm[-200:].mean() / W0:.4f} x reference at the end not checkable")
    assert abs(wm[-200:].mean() / W0 - 1) < 0.02           # the loop holds the speed again
    # the restarted controller answers again (its integrators start from the measured torque;
    # with the PD the first T_ref also carries the correction of the oscillating drivetrain,
    # which is why the plant ramps to the command instead of jumping to it)
    tq = data["/ieds/command"]
    assert any(s >= r_stamp - 5_000_000 for s, _ in tq)
    rep = json.loads((bag / "recorder.json").read_text())
    assert rep["write_dropped"] == 0


def test_lockstep_missing_controller_ends_the_run(tmp_path, ros_domain_id) -> None:
    env = ros_env(ros_domain_id)
    plant = start("ieds_plant.plant_node", {**PLANT, "mode": "lockstep", "duration_s": 600.0,
                                            "lockstep_timeout_s": 1.0},
                  env, tmp_path / "plant.log")
    ctrl = start("ieds_controller.controller_node", {**CONTROLLER, "use_sim_time": True},
                 env, tmp_path / "ctrl.log")
    try:
        assert wait_for_line(tmp_path / "plant.log", "IEDS_PROGRESS", 60), \
            (tmp_path / "plant.log").read_text()[-2000:]
        ctrl.kill()
        ctrl.wait()
        t0 = time.monotonic()
        code = plant.wait(30)              # never a hang
        elapsed = time.monotonic() - t0
    finally:
        stop(plant)
        stop(ctrl)
    log = (tmp_path / "plant.log").read_text()
    assert code == 3, log[-2000:]
    assert 0.9 <= elapsed <= 6.0
    assert "lockstep: no answer to the state at t =" in log
    assert "is controller_node running" in log


def test_controller_never_starts(tmp_path, ros_domain_id) -> None:
    prof = tmp_path / "plant_only.yaml"
    prof.write_text("profile: plant_only\nprimary: plant_node\nnodes:\n"
                    "  - {name: plant_node, package: ieds_plant, executable: plant_node,\n"
                    "     parameters: ['ieds_plant:config/plant_node.yaml']}\n")
    res = subprocess.run([sys.executable, "-m", "ieds_tools.cli", "launch", str(prof),
                          "--no-progress", "--duration", "1.0",
                          "--set", "plant_node:startup_timeout_s=1.5"],
                         env=ros_env(ros_domain_id), capture_output=True, text=True, timeout=120)
    assert res.returncode == 4, res.stderr[-2000:]
    assert "controller_node did not appear within startup_timeout_s = 1.5 s" in res.stderr

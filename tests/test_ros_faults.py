"""Faults over DDS with the real nodes as processes.

Real time: the controller is killed mid-run -> the plant reports it in /diagnostics within three
loop periods (steady clock), the torque ramps to the fallback (zero), and when the controller
comes back the torque returns without a step larger than :data:`STEP_BOUND_NM`.
Lockstep: a controller that disappears ends the run after ``lockstep_timeout_s`` with a clear
message and exit code 3; one that never appears, after ``startup_timeout_s`` with exit code 4.
"""
from __future__ import annotations

import json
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


def wait_for_line(log: Path, text: str, timeout: float, after: int = 0) -> bool:
    """Wait until ``log`` holds ``text`` more than ``after`` times."""
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        if log.exists() and log.read_text().count(text) > after:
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


#: Longest wait for a node to come up or finish (process start, DDS discovery, the plant's 7 s
#: run): a hang detector, not a bound.
HANG_S = 60.0


def _stamp_of(diag: list, ev_ns: int) -> int:
    """The /diagnostics stamp of the report that carries the event at steady time ``ev_ns``."""
    return next(s for s, arr in diag for x in arr.status
                if any(k.key == "event_steady_ns" and int(k.value) == ev_ns for k in x.values))


#: What the plant logs when the torque has caught up with the restarted controller.
CAUGHT_UP = "torque caught up with the command"
#: Held after that before the run ends, for the speed to settle (the timing test checks it).
HOLD_S = 1.5


@pytest.fixture(scope="module")
def fault_run(tmp_path_factory, module_ros_domain_id, ros_env):
    """Real time: plant, recorder and controller; the controller is SIGKILLed after 1.5 s of
    progress and started again 1 s later; the run ends (SIGINT) :data:`HOLD_S` after the torque
    has caught up with it -- not at a fixed time, which a controller starting slowly on a
    loaded machine missed. The bag read back (mcap_ros2), the plant's events, the kill and
    restart times (CLOCK_MONOTONIC: the plant's steady clock)."""
    tmp = tmp_path_factory.mktemp("fault")
    env = ros_env(module_ros_domain_id, 20 if _fifo_allowed() else 0)
    bag = tmp / "fault"
    log = tmp / "plant.log"
    plant = start("ieds_plant.plant_node", {**PLANT, "mode": "realtime", "duration_s": 120.0,
                                            "wait_for_recorder": True},
                  env, log)
    # what the plant publishes (it waits for a subscriber on each) and what it takes
    rec_topics = ("[/ieds/state,/ieds/command,/ieds/bench/load_torque,/diagnostics,"
                  "/ieds/motor/current_abc_batch,/ieds/drivetrain/torque_batch]")
    recorder = start("ieds_tools.recorder_node",
                     {"bag_path": str(bag), "topics": rec_topics, "expect_topics": rec_topics},
                     {**env, "IEDS_RT_PRIORITY": "5" if env.get("IEDS_RT_PRIORITY") else ""},
                     tmp / "rec.log")
    ctrl = start("ieds_controller.controller_node", CONTROLLER, env, tmp / "ctrl1.log")
    try:
        assert wait_for_line(log, "IEDS_PROGRESS", HANG_S), log.read_text()[-2000:]
        time.sleep(1.5)
        kill_ns = time.monotonic_ns()          # CLOCK_MONOTONIC: the plant's steady clock
        ctrl.kill()
        ctrl.wait()
        time.sleep(1.0)
        back_ns = time.monotonic_ns()
        caught_up = log.read_text().count(CAUGHT_UP)      # (a stall before the kill may have)
        ctrl = start("ieds_controller.controller_node", CONTROLLER, env, tmp / "ctrl2.log")
        assert wait_for_line(log, CAUGHT_UP, HANG_S, after=caught_up), (
            "plant:\n" + "\n".join(x for x in log.read_text().splitlines()
                                    if "IEDS_PROGRESS" not in x)[-3000:]
            + "\nrestarted controller:\n" + (tmp / "ctrl2.log").read_text()[-3000:])
        time.sleep(HOLD_S)
        plant.send_signal(signal.SIGINT)
        plant_code = plant.wait(HANG_S)
    finally:
        for p in (ctrl, plant):
            stop(p)
        rec_code = stop(recorder)      # checked below: an assert here would hide the failure
    assert plant_code == 0, log.read_text()[-3000:]
    assert rec_code == 0, (tmp / "rec.log").read_text()[-2000:]
    data = defaultdict(list)
    for m in mcap_ros2_reader.read_ros2_messages(str(next(bag.glob("*.mcap")))):
        msg = m.ros_msg
        data[m.channel.topic].append((msg.header.stamp.sec * 10**9 + msg.header.stamp.nanosec,
                                      msg))
    events = []
    for _, arr in data["/diagnostics"]:
        for st in arr.status:
            kv = {x.key: x.value for x in st.values}
            if st.name == "ieds/plant_node" and "event" in kv:
                events.append((int(kv["event_steady_ns"]), kv, st.level, st.message))
    return {"data": data, "events": events, "kill_ns": kill_ns, "back_ns": back_ns,
            "recorder": json.loads((bag / "recorder.json").read_text())}


def _first_timeout_after_the_kill(run: dict) -> tuple[int, dict, object, str]:
    timeouts = [e for e in run["events"] if e[1]["event"] == "timeout"]
    assert timeouts, run["events"]
    after = [e for e in timeouts if e[0] > run["kill_ns"]]
    assert after, timeouts
    return min(after, key=lambda e: e[0])


def test_realtime_controller_killed_then_back(fault_run) -> None:
    run = fault_run
    data, events = run["data"], run["events"]
    ev_ns, kv, level, message = _first_timeout_after_the_kill(run)
    assert level in (2, b"\x02") and "no command" in message
    # torque falls to the fallback (zero ramp at 400 N·m/s: 20 N·m in 50 ms)
    js = data["/ieds/state"]
    st = np.array([s for s, _ in js])
    te = np.array([m.effort[0] for _, m in js])
    # real time: stamps are wall time (not sim time); steady -> stamp via the event's stamp
    assert st[0] > 1000 * 10**9
    ev_stamp = _stamp_of(data["/diagnostics"], ev_ns)
    i_ev = int(np.searchsorted(st, ev_stamp))
    ts = smooth(te)                                  # ts[i] = mean of te[i:i + SMOOTH]
    assert ts[i_ev - 10] == pytest.approx(20.0, abs=2.0)
    # 100 periods after the event (the 50-period ramp done) to 800 (the controller is back
    # after >= 1000: 1 s asleep + its start-up)
    assert np.all(np.abs(ts[i_ev + 100:i_ev + 800]) < 1.0), ts[i_ev + 90:i_ev + 110]
    # ... and returns without a jump when the controller is back
    resumed = [e for e in events if e[1]["event"] == "resumed" and e[0] > run["back_ns"]]
    done = [e for e in events if e[1]["event"] == "resume_done" and e[0] > run["back_ns"]]
    assert resumed and done, events
    r_stamp = _stamp_of(data["/diagnostics"], resumed[0][0])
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
    i_d = int(np.searchsorted(st, _stamp_of(data["/diagnostics"], done[0][0])))
    seg = te[i_ev:i_d + 1]            # kill -> caught up: the torque the plant shapes
    means = seg[:seg.size // WINDOW * WINDOW].reshape(-1, WINDOW).mean(axis=1)
    win_step = np.abs(np.diff(means)).max()
    print(f"fault: applied torque max step {plant_step:.3f} N·m/period; Te {WINDOW}-period "
          f"means max step {win_step:.2f} N·m")
    assert plant_step <= STEP_BOUND_NM, done_kv
    assert win_step <= WINDOW_STEP_BOUND_NM, means
    # the restarted controller answers again (its integrators start from the measured torque;
    # with the PD the first T_ref also carries the correction of the oscillating drivetrain,
    # which is why the plant ramps to the command instead of jumping to it)
    tq = data["/ieds/command"]
    assert any(s >= r_stamp - 5_000_000 for s, _ in tq)
    assert run["recorder"]["write_dropped"] == 0


@pytest.mark.realtime
def test_realtime_controller_killed_then_back_timing(fault_run, timing) -> None:
    run = fault_run
    ev_ns, kv, _, _ = _first_timeout_after_the_kill(run)
    kill_ns = run["kill_ns"]
    # the first timeout after the kill: reported within three periods of the last command
    # (command_timeout_periods = 2, noticed at the next period), in the same period
    last_rx = int(kv["last_command_steady_ns"])
    latency_periods = (ev_ns - last_rx) / (PERIOD_MS * 1e6)
    numbers = (f"last command {(last_rx - kill_ns) / 1e6:+.2f} ms from the kill, timeout "
               f"{latency_periods:.2f} periods after it and {(ev_ns - kill_ns) / 1e6:.2f} ms "
               f"after the kill, published {(int(kv['published_steady_ns']) - ev_ns) / 1e6:.2f}"
               f" ms after it")
    timing.check(last_rx <= kill_ns + 2_000_000, "the last command not after the kill + 2 ms "
                 "(a command in flight while SIGKILL lands)", numbers)
    timing.check(latency_periods <= 3.0 and (ev_ns - kill_ns) / 1e6 <= 3 * PERIOD_MS + 2.0,
                 "timeout within 3 periods of the last command and 3 periods + 2 ms of the kill",
                 numbers)
    timing.check(int(kv["published_steady_ns"]) - ev_ns < PERIOD_MS * 1e6,
                 "timeout published in the period it was found", numbers)
    # the loop holds the speed again once the controller is back (unless the machine stalled
    # the loop again after the recovery: command timeouts after the resume)
    events = run["events"]
    done = [e for e in events if e[1]["event"] == "resume_done" and e[0] > run["back_ns"]]
    later = [e for e in events if e[1]["event"] == "timeout" and done and e[0] > done[0][0]]
    wm = np.array([m.velocity[0] for _, m in run["data"]["/ieds/state"]])
    ratio = wm[-200:].mean() / W0
    timing.check(abs(ratio - 1) < 0.02, "speed within 2 % of the reference at the end",
                 f"speed {ratio:.4f} x reference; {len(later)} command timeouts after the "
                 f"resume")


@pytest.fixture(scope="module")
def lockstep_kill_run(tmp_path_factory, module_ros_domain_id, ros_env):
    """Lockstep with ``lockstep_timeout_s`` 1 s: the controller is SIGKILLed once the plant
    runs; the plant's exit code, log and how long after the kill it ended."""
    tmp = tmp_path_factory.mktemp("lockstep_kill")
    env = ros_env(module_ros_domain_id)
    log = tmp / "plant.log"
    plant = start("ieds_plant.plant_node", {**PLANT, "mode": "lockstep", "duration_s": 600.0,
                                            "lockstep_timeout_s": 1.0}, env, log)
    ctrl = start("ieds_controller.controller_node", {**CONTROLLER, "use_sim_time": True},
                 env, tmp / "ctrl.log")
    try:
        assert wait_for_line(log, "IEDS_PROGRESS", HANG_S), log.read_text()[-2000:]
        ctrl.kill()
        ctrl.wait()
        t0 = time.monotonic()
        code = plant.wait(HANG_S)          # never a hang
        elapsed = time.monotonic() - t0
    finally:
        stop(plant)
        stop(ctrl)
    return {"code": code, "elapsed_s": elapsed, "log": log.read_text()}


def test_lockstep_missing_controller_ends_the_run(lockstep_kill_run) -> None:
    run = lockstep_kill_run
    assert run["code"] == 3, run["log"][-2000:]
    # not before its 1 s timeout (the wait for the answer began at most a period before the
    # kill; 0.1 s for the kill to be seen here)
    assert run["elapsed_s"] >= 0.9, run["elapsed_s"]
    assert "lockstep: no answer to the state at t =" in run["log"]
    assert "is controller_node running" in run["log"]


@pytest.mark.realtime
def test_lockstep_missing_controller_ends_the_run_timing(lockstep_kill_run, timing) -> None:
    # the timeout (1 s) and an orderly shutdown (the recorder's wait, rclpy): 6 s
    elapsed = lockstep_kill_run["elapsed_s"]
    timing.check(elapsed <= 6.0, "the run ends within 6 s of the kill (lockstep_timeout_s 1 s)",
                 f"{elapsed:.2f} s")


def test_controller_never_starts(tmp_path, ros_domain_id, ros_env) -> None:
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

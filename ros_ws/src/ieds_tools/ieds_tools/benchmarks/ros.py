"""ROS benchmarks: transport baseline, lockstep speed, real-time deadlines (``ieds bench``).

All in one run, on one domain of its own (``ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST``):

- ``ros_pingpong_round_trips_per_s``: bare rclpy ping-pong between two processes with the
  contract's (v2) messages (a ``/ieds/state`` JointState out, a ``/ieds/command`` JointState
  back), reliable keep-last 100, the fastest bare way
  (serialized bytes and a wait set). Also ``..._typed_...`` (message objects, wait set),
  ``..._executor_...`` (message objects, ``SingleThreadedExecutor.spin_once``) and
  ``..._best_effort_...`` (raw, best effort).
- ``ros_lockstep_steps_per_s``: plant + PD-HCI controller nodes in lockstep (steady scenario),
  loop rate measured by the plant; ``ros_lockstep_vs_pingpong`` is its ratio to the ping-pong
  rate (target >= 0.5) and ``ros_lockstep_recorded_steps_per_s`` the same with the recorder
  (lossless flow control). Lockstep runs as ``ieds launch`` runs it: plant and controller
  pinned to CPUs of their own (``--pin-cpus auto``), so the ping-pong peers of the ratio are
  pinned the same way (like with like); ``..._unpinned_...`` are one round of each unpinned.
- ``ros_realtime_deadline_miss_pct`` and ``ros_command_age_p99_ms``: 60 s at 1 kHz in real time
  with the recorder on (``quick``: 5 s); ``ros_realtime_recorder_lost`` counts messages the
  recorder missed.
- ``ros_rt_priority``: the SCHED_FIFO priority the processes ran at (0: normal scheduler).
- ``sim_rt_cpu_pct_{plant,controller,recorder,launcher}``: CPU of each process (% of one
  core, from ``/proc``, as the launcher reports it) over a 10 s real-time ``sim`` run with the
  recorder, at 1 kHz.
- ``machine_timer_miss_pct`` / ``machine_timer_late_p99_ms``: the machine's own floor, side by
  side -- a bare 1 kHz sleep loop at the same priority (no ROS, no work) for 20 s (quick: 3 s),
  counting wake-ups more than half a period late (the plant's overrun rule). On this 2-vCPU
  VM it is not zero even idle, and ``ros_realtime_deadline_miss_pct`` cannot go below it.

No rclpy import here: the peers are separate processes (:mod:`.pingpong_node` and the
nodes through :mod:`ieds_tools.launch`).
"""
from __future__ import annotations

import os
import shutil
import subprocess
import sys
import tempfile
from pathlib import Path
from typing import Any

from ieds_tools.launch import RunOptions, launch
from ieds_tools.run_grade import EXIT_INVALID_RUN

#: Length of the real-time run whose CPU per process is reported [s].
SIM_RT_CPU_S = 10.0


def _env(domain: int | None = None) -> dict[str, str]:
    from ieds_common.environment import claim_domain_id, local_ros_env

    env = local_ros_env(domain_id=domain if domain is not None else claim_domain_id())
    env.setdefault("PYTHONUNBUFFERED", "1")
    return env


def pingpong(variant: str, n: int, reliability: str = "reliable",
             env: dict[str, str] | None = None, timeout_s: float = 120.0,
             pin: bool = False) -> float:
    """Round trips per second of one ping-pong variant (two fresh processes; ``pin``: ping
    and pong on the first two CPUs, as ``ieds launch`` pins plant and controller)."""
    env = env or _env()
    ping_env, pong_env = dict(env), dict(env)
    cpus = sorted(os.sched_getaffinity(0))
    if pin and len(cpus) >= 2:
        ping_env["IEDS_CPU_AFFINITY"], pong_env["IEDS_CPU_AFFINITY"] = str(cpus[0]), str(cpus[1])
    base = [sys.executable, "-m", f"{__package__}.pingpong_node"]
    args = ["--variant", variant, "-n", str(n), "--reliability", reliability,
            "--timeout", str(timeout_s)]
    pong = subprocess.Popen(base + ["--role", "pong"] + args, env=pong_env,
                            stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    try:
        out = subprocess.run(base + ["--role", "ping"] + args, env=ping_env, capture_output=True,
                             text=True, timeout=timeout_s + 30)
    finally:
        try:
            pong.wait(timeout=10)
        except subprocess.TimeoutExpired:
            pong.kill()
            pong.wait()
    for line in out.stdout.splitlines():
        if line.startswith("IEDS_PINGPONG "):
            return float(line.split()[1])
    raise RuntimeError(f"ping-pong {variant} failed: {out.stderr.strip()[-500:]}")


def fifo_allowed() -> bool:
    """SCHED_FIFO is permitted here (root or CAP_SYS_NICE)."""
    try:
        return subprocess.run(["chrt", "-f", "1", "true"], capture_output=True,
                              timeout=10).returncode == 0
    except (OSError, subprocess.SubprocessError):
        return False


def _sim_run(env: dict[str, str], record: bool, timeout_s: float, **options: Any
             ) -> dict[str, Any]:
    """Plant summary (+ the recorder's losses and count) of one ``sim`` run of the steady
    scenario; ``options`` go to :class:`RunOptions`."""
    tmp = Path(tempfile.mkdtemp(prefix="ieds-bench-ros-"))
    try:
        opts = RunOptions(scenario="steady_3000rpm_40Nm",
                          record=str(tmp / "bag") if record else None, **options)
        res = launch("sim", opts, tmp / "logs", env=env, progress=False, timeout_s=timeout_s)
        # a run graded invalid (beyond its limits) is still a measurement: its numbers say why
        if res.returncode not in (0, EXIT_INVALID_RUN):
            raise RuntimeError(f"{opts.mode} run failed: {res.message}")
        out = dict(res.summary("plant_node") or {})
        out["run_valid"] = bool(res.verdict and res.verdict.valid)
        out["cpu_pct"] = {name: c.pct for name, c in res.cpu.items()}
        rec = res.summary("recorder_node") or {}
        out["recorder_lost"] = rec.get("lost_in_transport", 0)
        out["recorder_messages"] = rec.get("messages", 0)
        return out
    finally:
        shutil.rmtree(tmp, ignore_errors=True)


def lockstep(duration_s: float, record: bool, env: dict[str, str],
             controller: str = "pd-hci", rt_priority: int = 0,
             pin_cpus: str = "auto") -> dict[str, Any]:
    """Plant summary of a lockstep run of the steady scenario (optionally recorded)."""
    return _sim_run(env, record, 120 + 20 * duration_s, controller=controller, mode="lockstep",
                    duration_s=duration_s, rt_priority=rt_priority, pin_cpus=pin_cpus)


def realtime(duration_s: float, env: dict[str, str], rate_hz: float = 1000.0,
             rt_priority: int = 0) -> dict[str, Any]:
    """Plant summary of a real-time run with the recorder on."""
    return _sim_run(env, True, 120 + 2 * duration_s, controller="pd-hci", mode="realtime",
                    duration_s=duration_s, rate_hz=rate_hz, rt_priority=rt_priority)


_TIMER_LOOP = """
import os, sys, time
prio, n = int(sys.argv[1]), int(sys.argv[2])
if prio:
    os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(prio))
period = 1_000_000
t = time.monotonic_ns() + period
late = []
for _ in range(n):
    while (now := time.monotonic_ns()) < t:
        time.sleep((t - now) / 1e9)
    late.append(now - t)
    t += period
late.sort()
print(100.0 * sum(v > period // 2 for v in late) / n, late[int(0.99 * n)] / 1e6)
"""


def machine_timer(duration_s: float, rt_priority: int) -> tuple[float, float]:
    """(% of 1 kHz wake-ups > 0.5 ms late, p99 lateness [ms]) of a bare sleep loop."""
    n = int(duration_s * 1000)
    out = subprocess.run([sys.executable, "-c", _TIMER_LOOP, str(rt_priority), str(n)],
                         capture_output=True, text=True, timeout=duration_s + 30)
    if out.returncode != 0:
        raise RuntimeError(f"timer loop failed: {out.stderr.strip()[-300:]}")
    miss, p99 = out.stdout.split()
    return float(miss), float(p99)


def run(quick: bool) -> dict[str, float]:
    """The ROS benchmark numbers (module docstring).

    The machine may be shared: ping-pong and lockstep alternate for a few rounds and the
    medians are reported (the ratio is the median of the per-round ratios). All processes
    run under SCHED_FIFO (``ros_rt_priority``) when that is permitted, the ping-pong peers
    included, so the comparison stays like with like.
    """
    import statistics

    prio = 20 if fifo_allowed() else 0
    env = _env()
    pp_env = dict(env, IEDS_RT_PRIORITY=str(prio)) if prio else env
    n = 2000 if quick else 5000
    res: dict[str, float] = {"ros_rt_priority": float(prio)}
    pps, lss, ratios = [], [], []
    for _ in range(2 if quick else 3):
        pp = pingpong("raw", n, env=pp_env, pin=True)
        ls = float(lockstep(2.0 if quick else 4.0, False, env, rt_priority=prio)
                   .get("steps_per_s") or 0.0)
        pps.append(pp)
        lss.append(ls)
        ratios.append(ls / pp if pp else 0.0)
    res["ros_pingpong_round_trips_per_s"] = statistics.median(pps)
    res["ros_lockstep_steps_per_s"] = statistics.median(lss)
    res["ros_lockstep_vs_pingpong"] = statistics.median(ratios)
    res["ros_pingpong_unpinned_round_trips_per_s"] = pingpong("raw", n, env=pp_env)
    res["ros_lockstep_unpinned_steps_per_s"] = float(
        lockstep(2.0 if quick else 4.0, False, env, rt_priority=prio, pin_cpus="off")
        .get("steps_per_s") or 0.0)
    res["ros_pingpong_typed_round_trips_per_s"] = pingpong("typed", n, env=pp_env)
    res["ros_pingpong_executor_round_trips_per_s"] = pingpong("executor", n // 2, env=pp_env)
    res["ros_pingpong_best_effort_round_trips_per_s"] = pingpong("raw", n, "best_effort",
                                                                 env=pp_env)
    lr = lockstep(2.0 if quick else 4.0, True, env, rt_priority=prio)
    res["ros_lockstep_recorded_steps_per_s"] = float(lr.get("steps_per_s") or 0.0)
    res["ros_lockstep_recorder_lost"] = float(lr.get("recorder_lost") or 0)
    res["machine_timer_miss_pct"], res["machine_timer_late_p99_ms"] = machine_timer(
        3.0 if quick else 20.0, prio)
    rt = realtime(5.0 if quick else 60.0, env, rt_priority=prio)
    res["ros_realtime_duration_s"] = float(rt.get("sim_time_s") or 0.0)
    res["ros_realtime_deadline_miss_pct"] = float(rt.get("deadline_miss_pct") or 0.0)
    res["ros_realtime_late_commands"] = float(rt.get("late_commands") or 0)
    res["ros_realtime_overruns"] = float(rt.get("overruns") or 0)
    res["ros_realtime_command_timeouts"] = float(rt.get("command_timeouts") or 0)
    res["ros_command_age_p99_ms"] = float(rt.get("command_age_ms_p99") or 0.0)
    res["ros_command_age_p50_ms"] = float(rt.get("command_age_ms_p50") or 0.0)
    res["ros_round_trip_p99_ms"] = float(rt.get("round_trip_ms_p99") or 0.0)
    res["ros_realtime_recorder_lost"] = float(rt.get("recorder_lost") or 0)
    cpu = realtime(SIM_RT_CPU_S, env, rt_priority=prio)["cpu_pct"]
    for name, key in (("plant_node", "plant"), ("controller_node", "controller"),
                      ("recorder_node", "recorder"), ("launcher", "launcher")):
        res[f"sim_rt_cpu_pct_{key}"] = float(cpu.get(name, float("nan")))
    return res


if __name__ == "__main__":
    import json

    print(json.dumps(run(quick="--quick" in sys.argv), indent=2))

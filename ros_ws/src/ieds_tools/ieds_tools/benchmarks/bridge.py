"""Benchmark: the bench bridge on python-can's virtual bus (ROS command in -> CAN frame out).

``run(quick)`` starts a fresh process (its own ``ROS_DOMAIN_ID``, LOCALHOST discovery) that
runs :func:`ieds_tools.benchmarks.latency_node.measure_latency`: the bridge node on the hardware
path (BenchBus: Notifier + PeriodicSender) with pre-encoded feedback frames at the bench
profile's rates answering in the same process (the virtual bus connects buses of one process
only; :class:`~ieds_tools.benchmarks.latency_node.FeedbackReplayer`), and a stand-in
controller in a third process publishing distinct torque commands at 1 kHz. Each command's
latency is its publication stamp -> the send time of the first MC_Command frame that carries
it or a newer command (DDS transport + bridge + the wait for the next 1 ms periodic frame).

The bridge sends a command's MC_Command and MC_HarmonicVoltage frames when the command
arrives, on the DDS thread (docs/can.md, "Command latency"), the cyclic frames stay as the
backstop. The processes run under SCHED_FIFO at the default priority of a real-time bench run
where the machine permits it (``bridge_rt_priority``; as ``ieds launch --mode realtime``).

Results: ``bridge_latency_p50_ms`` / ``_p99_ms`` / ``_max_ms``, ``bridge_frames_per_s`` (the
frames the bridge sent, cyclic + on event) against ``bridge_frames_nominal_per_s`` (the
host-sent messages' cycle times; ``bridge_frames_pct_of_nominal``, and
``bridge_frames_over_budget_pct`` above it), the event frames and the events the rate limit
deferred, the bridge-internal part (command taken -> frame computed) and, in full runs, the
one-process sim-can path with the bench emulator in the bridge's process
(``bridge_simcan_*``) and the hardware path on the normal scheduler
(``bridge_normal_sched_*``, where FIFO was used). quick=True measures 3 s, else 10 s.
"""
from __future__ import annotations

import json
import os
import subprocess
import sys

__all__ = ["run"]



def _measure(duration_s: float, bus_thread: str, domain: int,
             feedback: str = "replay", rt_priority: int = 0) -> dict[str, float]:
    env = dict(os.environ)
    env.setdefault("ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST")
    env["ROS_DOMAIN_ID"] = str(domain)
    proc = subprocess.run([sys.executable, "-m", f"{__package__}.latency_node", "--duration",
                           str(duration_s), "--bus-thread", bus_thread, "--feedback", feedback,
                           "--rt-priority", str(rt_priority)],
                          env=env, capture_output=True, text=True, timeout=duration_s + 120)
    for line in proc.stdout.splitlines():
        if line.startswith("IEDS_BENCH "):
            return json.loads(line[len("IEDS_BENCH "):])
    raise RuntimeError(f"bridge benchmark failed (exit {proc.returncode}): "
                       f"{(proc.stderr or proc.stdout)[-2000:]}")


def rt_priority_of_a_bench_run() -> int:
    """The SCHED_FIFO priority ``ieds launch --mode realtime`` gives a bench where the machine
    permits it (:data:`~ieds_common.environment.DEFAULT_RT_PRIORITY`), else 0."""
    from ieds_common.environment import DEFAULT_RT_PRIORITY, sched_fifo_permitted

    return DEFAULT_RT_PRIORITY if sched_fifo_permitted(DEFAULT_RT_PRIORITY)[0] else 0


def run(quick: bool = False) -> dict[str, float]:
    """Measure (see the module docstring); returns the ``bridge_*`` keys."""
    from ieds_common.environment import claim_domain_id

    duration = 3.0 if quick else 10.0
    rt = rt_priority_of_a_bench_run()
    out = _measure(duration, "separate", claim_domain_id(), rt_priority=rt)
    if not quick:
        shared = _measure(duration, "shared", claim_domain_id(), "emulator", rt_priority=rt)
        out["bridge_simcan_latency_p99_ms"] = shared["bridge_latency_p99_ms"]
        out["bridge_simcan_frames_per_s"] = shared["bridge_frames_per_s"]
        out["bridge_simcan_frames_pct_of_nominal"] = shared["bridge_frames_pct_of_nominal"]
        if rt:                 # the same on the normal scheduler, for comparison (no target)
            normal = _measure(duration, "separate", claim_domain_id())
            out["bridge_normal_sched_latency_p99_ms"] = normal["bridge_latency_p99_ms"]
            out["bridge_normal_sched_frames_pct_of_nominal"] = normal[
                "bridge_frames_pct_of_nominal"]
    return out

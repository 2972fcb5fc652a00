"""Benchmark: the bench bridge on python-can's virtual bus (ROS command in -> CAN frame out).

``run(quick)`` starts a fresh process (its own ``ROS_DOMAIN_ID``, LOCALHOST discovery) that
runs :func:`ieds_tools.benchmarks.latency_node.measure_latency`: the bridge node on the hardware
path (BenchBus: Notifier + PeriodicSender) with pre-encoded feedback frames at the bench
profile's rates answering in the same process (the virtual bus connects buses of one process
only; :class:`~ieds_tools.benchmarks.latency_node.FeedbackReplayer`), and a stand-in
controller in a third process publishing distinct torque commands at 1 kHz. Each command's
latency is its publication stamp -> the send time of the first MC_Command frame that carries
it or a newer command (DDS transport + bridge + the wait for the next 1 ms periodic frame).

Results: ``bridge_latency_p99_ms`` and ``bridge_frames_per_s`` (frames sent + accepted by the
bridge per second at the profile's rates; nominal 7310/s), plus the p50/max, the
bridge-internal part (command taken -> frame computed) and, in full runs, the one-process
sim-can path with the bench emulator in the bridge's process
(``bridge_simcan_latency_p99_ms``, ``bridge_simcan_frames_per_s``). quick=True measures 3 s,
else 10 s.
"""
from __future__ import annotations

import json
import os
import subprocess
import sys

__all__ = ["run"]



def _measure(duration_s: float, bus_thread: str, domain: int,
             feedback: str = "replay") -> dict[str, float]:
    env = dict(os.environ)
    env.setdefault("ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST")
    env["ROS_DOMAIN_ID"] = str(domain)
    proc = subprocess.run([sys.executable, "-m", f"{__package__}.latency_node", "--duration",
                           str(duration_s), "--bus-thread", bus_thread, "--feedback", feedback],
                          env=env, capture_output=True, text=True, timeout=duration_s + 120)
    for line in proc.stdout.splitlines():
        if line.startswith("IEDS_BENCH "):
            return json.loads(line[len("IEDS_BENCH "):])
    raise RuntimeError(f"bridge benchmark failed (exit {proc.returncode}): "
                       f"{(proc.stderr or proc.stdout)[-2000:]}")


def run(quick: bool = False) -> dict[str, float]:
    """Measure (see the module docstring); returns the ``bridge_*`` keys."""
    duration = 3.0 if quick else 10.0
    domain = 150 + os.getpid() % 40
    out = _measure(duration, "separate", domain)
    if not quick:
        shared = _measure(duration, "shared", domain + 40, "emulator")
        out["bridge_simcan_latency_p99_ms"] = shared["bridge_latency_p99_ms"]
        out["bridge_simcan_frames_per_s"] = shared["bridge_frames_per_s"]
    return out

"""Benchmark: real-time sim-can keeps wall time.

``run(quick)`` runs ``ieds launch sim-can --mode realtime`` (the bridge node with the bench
emulator in its process, the PD-HCI controller, ``steady_3000rpm_40Nm``) for 10 s of plant time
(3 s quick) in a fresh launcher process on its own ``ROS_DOMAIN_ID``, and reads the bridge's
end-of-run summary (``IEDS_SUMMARY`` in its log):

- ``simcan_realtime_skipped_ticks``: emulator ticks given up because the tick thread fell more
  than 10 periods behind (target 0);
- ``simcan_realtime_late_ticks_pct``: ticks that started more than half a period late, in % of
  all ticks; ``simcan_realtime_tick_late_ms_p99`` / ``_max``: their lateness;
- ``simcan_realtime_rt_priority`` / ``simcan_realtime_emulator_rt_priority``: the SCHED_FIFO
  priority of the bridge's process and of the emulator's tick thread (one above; 0: the normal
  scheduler), ``simcan_realtime_exit_code`` (0: the run completed within its limits).

The run uses the launcher's default for real time (SCHED_FIFO at the default priority where
the machine permits it). Full runs repeat it on the normal scheduler (``--rt-priority 0``) for
comparison: ``simcan_normal_sched_*`` (no target).

The two-process bench (``ieds launch sim-can-2p``: the emulator as a process of its own on the
``ieds_local`` bus) is measured the same way, its emulator's numbers read from the emulator
process's summary: ``simcan2p_realtime_*`` (and ``simcan2p_normal_sched_*`` in full runs).

The two-process run records a bag (as ``make soak`` does), and the launcher's CPU per process
over it gives ``simcan2p_cpu_pct_{bridge,emulator,controller,recorder,launcher}`` (% of one
core, ``/proc``).

Both profiles also report the bridge's ``*_latency_cmd_to_frame_ms_p99`` (ROS command -> CAN
frame), ``*_frames_tx_per_s`` / ``*_frames_rx_per_s`` (frames the bridge sent / accepted per
second of run time) and ``*_watchdog_trips`` / ``*_feedback_lost`` (disarms). The runs keep
going after a watchdog trip (``end_on_trip`` false: the bridge disarms, the emulator keeps
ticking), so the timing numbers always cover the whole duration; a trip is reported, not
hidden.
"""
from __future__ import annotations

import json
import os
import subprocess
import sys
import tempfile
from pathlib import Path
from typing import Any

__all__ = ["run"]

SCENARIO = "steady_3000rpm_40Nm"


def _summary(log: Path) -> dict[str, Any]:
    for line in reversed(log.read_text(errors="replace").splitlines()):
        at = line.find("IEDS_SUMMARY ")
        if at >= 0:
            return dict(json.loads(line[at + len("IEDS_SUMMARY "):]))
    raise RuntimeError(f"no IEDS_SUMMARY in {log}: {log.read_text(errors='replace')[-2000:]}")


#: Processes of a bench run and their short names in the ``*_cpu_pct_*`` keys.
CPU_NAMES = {"bridge_node": "bridge", "bench_emulator": "emulator",
             "controller_node": "controller", "recorder_node": "recorder",
             "launcher": "launcher"}


def measure(duration_s: float, rt_priority: int | None, domain: int,
            profile: str = "sim-can", record: bool = False) -> dict[str, float]:
    """One real-time run of ``profile`` (``sim-can`` or ``sim-can-2p``); ``rt_priority`` None =
    the launcher's default; ``record``: with the recorder (a bag in a temporary directory).
    The launcher's CPU per process over the run comes back as ``cpu_pct_<process>``."""
    env = dict(os.environ)
    env.setdefault("ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST")
    env["ROS_DOMAIN_ID"] = str(domain)
    with tempfile.TemporaryDirectory(prefix="ieds-bench-simcan-") as tmp:
        cmd = [sys.executable, "-m", "ieds_tools.cli", "launch", profile, "--mode", "realtime",
               "--scenario", SCENARIO, "--controller", "pd-hci", "--duration", str(duration_s),
               "--no-progress", "--log-dir", tmp, "--set", "bridge_node:end_on_trip=false"]
        if rt_priority is not None:
            cmd += ["--rt-priority", str(rt_priority)]
        if record:
            cmd += ["--record", "bench", "--bag-dir", tmp]
        proc = subprocess.run(cmd, env=env, capture_output=True, text=True,
                              timeout=duration_s + 180)
        log = Path(tmp) / "bridge_node.log"
        if not log.is_file():
            raise RuntimeError(f"sim-can launch failed (exit {proc.returncode}): "
                               f"{(proc.stderr or proc.stdout)[-2000:]}")
        s = _summary(log)
        emu_log = Path(tmp) / "bench_emulator.log"
        if emu_log.is_file():             # sim-can-2p: the emulator's own summary
            s.update({k: v for k, v in _summary(emu_log).items() if k.startswith("emulator.")})
        cpu_file = Path(tmp) / "cpu.json"
        cpu = json.loads(cpu_file.read_text()) if cpu_file.is_file() else {}
    run_s = float(s.get("run_time_s", 0) or 0)
    counters = s.get("counters") if isinstance(s.get("counters"), dict) else {}
    ticks = float(s.get("emulator.ticks", 0) or 0)
    late = float(s.get("emulator.late_ticks", 0) or 0)
    return {
        "skipped_ticks": float(s.get("emulator.skipped_ticks", 0) or 0),
        "late_ticks_pct": 100.0 * late / ticks if ticks else float("nan"),
        "ticks": ticks,
        "tick_late_ms_p99": float(s.get("emulator.tick_late_ms_p99", 0) or 0),
        "tick_late_ms_max": float(s.get("emulator.tick_late_ms_max", 0) or 0),
        "plant_time_s": float(s.get("run_time_s", 0) or 0),
        "emulator_rt_priority": float(s.get("emulator.rt_priority", 0) or 0),
        "exit_code": float(proc.returncode),
        "latency_cmd_to_frame_ms_p99": float(s.get("latency_cmd_to_frame_ms_p99", "nan")),
        "frames_tx_per_s": float(s.get("frames_tx", 0) or 0) / run_s if run_s else float("nan"),
        "frames_rx_per_s": (float(s.get("frames_rx_accepted", 0) or 0) / run_s if run_s
                            else float("nan")),
        "watchdog_trips": float((counters or {}).get("watchdog_trips", 0) or 0),
        "feedback_lost": float((counters or {}).get("feedback_lost", 0) or 0),
        **{f"cpu_pct_{CPU_NAMES.get(name, name)}": float(c["pct"]) for name, c in cpu.items()},
    }


def run(quick: bool = False) -> dict[str, float]:
    """Measure (see the module docstring); returns the ``simcan_*`` keys."""
    from ieds_common.environment import claim_domain_id
    from ieds_tools.benchmarks.bridge import rt_priority_of_a_bench_run

    duration = 3.0 if quick else 10.0
    out = {f"simcan_realtime_{k}": v
           for k, v in measure(duration, None, claim_domain_id()).items()}
    out["simcan_realtime_rt_priority"] = float(rt_priority_of_a_bench_run())
    two = measure(duration, None, claim_domain_id(), "sim-can-2p", record=True)
    out.update({f"simcan2p_realtime_{k}": v for k, v in two.items()
                if not k.startswith("cpu_pct_")})
    # CPU per process of the recorded two-process run (the soak's setup), % of one core
    out.update({f"simcan2p_{k}": v for k, v in two.items() if k.startswith("cpu_pct_")})
    if not quick:
        normal = measure(duration, 0, claim_domain_id())
        out.update({f"simcan_normal_sched_{k}": v for k, v in normal.items()})
        normal2 = measure(duration, 0, claim_domain_id(), "sim-can-2p")
        out.update({f"simcan2p_normal_sched_{k}": v for k, v in normal2.items()})
    return out

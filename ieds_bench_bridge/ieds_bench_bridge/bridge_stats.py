"""The bridge's run statistics: counters of the ROS side, the flat statistics of
``/diagnostics`` and of the summary line. No ROS."""
from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

from ieds_bench_bridge.bench_side import BenchSide
from ieds_bench_bridge.stamps import StampSmoother
from ieds_common import stats


@dataclass
class RunCounters:
    """What the node counts while it runs (reset at every configure)."""

    sets: int = 0
    incomplete_sets: int = 0
    commands: int = 0
    loads: int = 0
    bad_messages: int = 0
    publish_errors: int = 0
    commands_inactive: int = 0
    republished: int = 0
    steps: int = 0
    loop_gap_max_s: float = 0.0
    hw_delay: stats.RingStats = field(default_factory=stats.RingStats)
    cmd_gap: stats.RingStats = field(default_factory=stats.RingStats)
    latency: stats.RingStats = field(default_factory=stats.RingStats)


def run_stats(c: RunCounters, *, profile: Any, bench: BenchSide | None,
              smoother: StampSmoother | None, mode: str, lifecycle: str, auto_arm: str,
              lockstep: dict[str, Any] | None = None, closed: bool = False) -> dict[str, Any]:
    """The flat statistics (``/diagnostics`` key-values, the summary line)."""
    ms = 1e6
    st: dict[str, Any] = {
        "profile": profile.name,
        "interface": profile.interface,
        "channel": str(profile.channel),
        "bus_load_pct": round(profile.bus_load.load_pct, 2) if profile.bus_load else "",
        "sets_published": c.sets,
        "incomplete_sets": c.incomplete_sets,
        "ros_commands": c.commands,
        "ros_load_commands": c.loads,
        "bad_messages": c.bad_messages,
        "publish_errors": c.publish_errors,
        "latency_cmd_to_frame_ms_p50": c.latency.percentile(50) / ms,
        "latency_cmd_to_frame_ms_p99": c.latency.percentile(99) / ms,
        "latency_cmd_to_frame_ms_max": c.latency.max / ms,
        "hw_to_host_ms_p50": c.hw_delay.percentile(50) / ms,
        "hw_to_host_ms_p99": c.hw_delay.percentile(99) / ms,
        "hw_to_host_ms_max": c.hw_delay.max / ms,
        "stamp_correction_ms_p50": smoother.correction.percentile(50) / ms if smoother else 0.0,
        "stamp_correction_ms_p99": smoother.correction.percentile(99) / ms if smoother else 0.0,
        "stamp_resyncs": smoother.resyncs if smoother else 0,
        "command_gap_ms_p99": c.cmd_gap.percentile(99) / ms,
        "command_gap_ms_max": c.cmd_gap.max / ms,
        "main_loop_gap_ms_max": c.loop_gap_max_s * 1e3,
        "auto_arm": auto_arm,
        "mode": mode,
        "lifecycle": lifecycle,
        "ros_commands_inactive": c.commands_inactive,
    }
    if lockstep is not None:
        st.update(lockstep)
    if bench is None:
        return st
    st["watchdog_trips"] = bench.core.counters["watchdog_trips"]
    st["can_path"] = bench.path
    bs = bench.stats()
    codec = bs["codec"]
    st["frames_rx_accepted"] = codec["total_accepted"]
    st["frames_rx_rejected"] = codec["total_rejected"]
    for reason, n in codec["rejected"].items():
        st[f"rejected.{reason}"] = n
    st["frames_lost"] = sum(codec["lost_frames"].values())
    st["frames_tx"] = sum(bs["sent"].values())
    st["tx_errors"] = bs["tx_errors"]
    st["periodic_mode"] = bs["periodic_mode"]
    st["can_log"] = bs["log_path"]
    st["can_log_frames"] = bs["log_frames"]
    for key in ("expiries", "sets_dropped", "tx_dropped"):
        if key in bs:
            st[f"engine.{key}"] = bs[key]
    emu = bench.emulator
    if emu is not None and not closed:
        for k, v in emu.status().items():
            st[f"emulator.{k}"] = ",".join(v) if isinstance(v, list) else v
        est = emu.stats()
        for k in ("ticks", "late_ticks", "skipped_ticks", "late_command_pct", "rt_priority",
                  "feedback_sent", "feedback_dropped", "commands_rejected", "tick_late_ms_p99",
                  "tick_late_ms_max", "port"):
            st[f"emulator.{k}"] = est[k]
    return st

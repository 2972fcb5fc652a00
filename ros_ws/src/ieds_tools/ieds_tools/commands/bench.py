"""``ieds bench``: run every benchmark module and print one table (or one JSON object)."""
from __future__ import annotations

import argparse
import importlib
import json
import pkgutil
import sys
import time

from ieds_tools import benchmarks

NAME = "bench"
HELP = "measure speed targets (plant real-time factor, speedups, ROS/CAN rates) in one run"


#: The speed targets: key -> (">=" | "<=" | "<", bound). The table says met / MISSED.
TARGETS: dict[str, tuple[str, float]] = {
    "plant_realtime_factor": (">=", 50.0),
    "plant_te_spectrum_cost_ratio": (">=", 0.90),
    "plant_vs_scipy_speedup": (">=", 50.0),
    "closed_loop_realtime_factor": (">=", 20.0),
    "ros_lockstep_steps_per_s": (">=", 1000.0),        # the loop rate
    "ros_lockstep_vs_pingpong": (">=", 0.5),
    "ros_lockstep_recorded_steps_per_s": (">=", 2500.0),   # lossless, with the recorder
    "ros_realtime_deadline_miss_pct": ("<", 1.0),
    "sweep_scaling_2_workers": (">=", 1.7),           # on this 2-core machine
    "sweep_overhead_per_sample_pct": ("<", 5.0),
    "calibrate_reference_s": ("<", 60.0),             # one 6 s bag on one core
    "calibrate_coverage_95": (">=", 0.85),            # 20 emulated benches, i_m and k_a
    "calibrate_error_pct_max": ("<", 1.5),
    # ROS command -> CAN frame, the bridge's frames at (not above) the nominal rate
    "bridge_latency_p99_ms": ("<", 0.5),
    "bridge_frames_pct_of_nominal": (">=", 99.5),
    "bridge_frames_over_budget_pct": ("<", 1.0),
    "simcan_realtime_skipped_ticks": ("<", 1.0),       # none: 10 s of real-time sim-can
    "simcan_realtime_late_ticks_pct": ("<", 1.0),
    # the 1 kHz chain in two processes within the machine's real-time budget: the bridge at
    # most 30 % of a core, the emulator never skipping a tick
    "simcan2p_cpu_pct_bridge": ("<=", 30.0),
    "simcan2p_realtime_skipped_ticks": ("<", 1.0),
    # campaigns: two lockstep runs side by side on 2 cores; the live view costs the loop
    # nothing that breaks its limits
    "campaign_scaling_2_workers": (">=", 1.6),
    "live_rt_deadline_miss_pct_with": ("<", 1.0),
    "live_rt_exit_code_with": ("<=", 0.0),          # the real-time run with --live valid
}


def verdict(key: str, value: float) -> str:
    """``"target >= 50: met"`` for a key with a target, else ``""``."""
    if key not in TARGETS or not isinstance(value, (int, float)):
        return ""
    op, bound = TARGETS[key]
    ok = {">=": value >= bound, "<=": value <= bound, "<": value < bound}[op]
    return f"target {op} {bound:g}: {'met' if ok else 'MISSED'}"


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--json", action="store_true", help="print one JSON object")
    p.add_argument("--quick", action="store_true", help="shorter runs (smoke test)")
    p.add_argument("--only", nargs="*", default=None, help="benchmark modules to run")


def main(args: argparse.Namespace) -> int:
    results: dict[str, float] = {}
    names = [m.name for m in pkgutil.iter_modules(benchmarks.__path__)
             if not m.name.startswith("_")]
    for name in sorted(names):
        if args.only and name not in args.only:
            continue
        mod = importlib.import_module(f"{benchmarks.__name__}.{name}")
        if not callable(getattr(mod, "run", None)):
            continue          # a benchmark's helper process module (latency_node, pingpong_node)
        t0 = time.perf_counter()
        print(f"[bench] {name} ...", file=sys.stderr, flush=True)
        out = mod.run(quick=args.quick)
        print(f"[bench] {name} done in {time.perf_counter() - t0:.1f} s", file=sys.stderr)
        results.update(out)
    if args.json:
        print(json.dumps(results, indent=2, sort_keys=True))
    else:
        width = max((len(k) for k in results), default=10)
        for key, val in sorted(results.items()):
            shown = f"{val:.6g}" if isinstance(val, float) else str(val)
            print(f"{key:<{width}}  {shown:>12}  {verdict(key, val)}".rstrip())
    return 0

"""``ieds compare A B``: the paper's Section 4.2 comparison of two bags (+ Section 4.1 metrics)."""
from __future__ import annotations

import argparse
import json
import math
import sys
from pathlib import Path

NAME = "compare"
HELP = (
    "compare two bags like the paper's Section 4.2: align on the speed command, remove the "
    "torque offset, resample, MAE/RMSE/max error/R2 per signal, plus Section 4.1 metrics"
)


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("a", help="reference bag (e.g. the simulation): rosbag2 dir, .mcap or .db3")
    p.add_argument("b", help="bag to compare with A (e.g. the bench)")
    p.add_argument(
        "--align", choices=["speed-command", "load-step", "none"], default="speed-command",
        help="time alignment: start of the speed command (default), of the load step, or none",
    )
    p.add_argument(
        "--align-threshold", type=float, default=None, metavar="X",
        help="the command 'starts' when it leaves its initial value by more than X "
             "(reference units; default 1%% of its range)",
    )
    p.add_argument(
        "--remove-offset", nargs="*", default=[], metavar="SIGNAL",
        help="remove B's steady offset from these signals: torque (half-shaft torque), "
             "motor_speed, vehicle_speed, acceleration, all (default: none)",
    )
    p.add_argument("--offset-window", nargs=2, type=float, metavar=("T0", "T1"),
                   help="steady window for the offset [s, A's time axis] (default: standstill "
                        "before the command, else the last 20%% of the overlap)")
    p.add_argument("--window", nargs=2, type=float, metavar=("T0", "T1"),
                   help="compare only within T0..T1 [s, A's time axis] (default: whole overlap)")
    p.add_argument("--metrics-window", nargs=2, type=float, metavar=("T0", "T1"),
                   help="Section 4.1 window (default 2.0 2.5 if covered, else the last 0.5 s)")
    p.add_argument("--thd-window", nargs=2, type=float, metavar=("T0", "T1"),
                   help="THD window of i_a (default: first 50 ms of the metrics window)")
    p.add_argument("--r-tyre", type=float, default=None,
                   help="tyre radius [m] (default: the paper parameter set's)")
    p.add_argument("--accel-window", type=float, default=0.02, metavar="S",
                   help="Savitzky-Golay window of the acceleration derivative [s] (0.02)")
    p.add_argument("--pole-pairs", type=int, default=None,
                   help="THD fundamental from motor speed when omega_e is not in the bag")
    p.add_argument("--recover", action="store_true",
                   help="read the readable part of a bag cut off mid-write (the loss is reported)")
    p.add_argument("--json", action="store_true", help="print one JSON object")
    p.add_argument("--out", metavar="DIR", help="write compare.json and Figure-20-like plots here")


def _fmt(x: object, width: int = 10) -> str:
    if isinstance(x, (int, float)) and not isinstance(x, bool):
        if isinstance(x, float) and (math.isnan(x) or math.isinf(x)):
            return f"{x!s:>{width}}"
        return f"{x:>{width}.4f}" if abs(x) >= 1e-3 or x == 0 else f"{x:>{width}.3e}"
    return f"{x!s:>{width}}"


def _table(d: dict) -> str:
    from ieds_tools.bags.compare import PAPER_SECTION_4_2, SIGNALS

    lines = [f"A: {d['a']}", f"B: {d['b']}"]
    for key in ("a", "b"):
        h = d["health"].get(key, {})
        if h.get("lost"):
            lines.append(f"WARNING {key.upper()}: {h['lost']}")
    al = d["align"]
    if al["mode"] == "none":
        lines.append("alignment: none")
    else:
        lines.append(
            f"alignment on the {al['mode']}: starts at A {al['t_start_a']:.4f} s, "
            f"B {al['t_start_b']:.4f} s -> B delayed by {al['delay_s']:+.4f} s (shifted back)"
        )
    for name, off in d["offsets"].items():
        lines.append(
            f"offset removed from B's {name}: {off['offset']:+.4f} {off['unit']} "
            f"(mean B-A over {off['window'][0]:.3f}..{off['window'][1]:.3f} s, {off['why']})"
        )
    lines.append(f"compared on {d['n_points']} samples of A in {d['window'][0]:.3f}.."
                 f"{d['window'][1]:.3f} s")
    lines.append("")
    head = (f"{'signal':<18} {'unit':<6} {'MAE':>10} {'RMSE':>10} {'max err':>10} {'R2':>10}"
            f" | paper: {'MAE':>8} {'RMSE':>8} {'max':>8} {'R2':>7}")
    lines += [head, "-" * len(head)]
    for name in SIGNALS:
        s = d["signals"][name]
        p = PAPER_SECTION_4_2[name]
        lines.append(
            f"{name:<18} {s['unit']:<6} {_fmt(s['mae'])} {_fmt(s['rmse'])} "
            f"{_fmt(s['max_error'])} {_fmt(s['r2'])} |        {p['mae']:>8.4f} {p['rmse']:>8.4f} "
            f"{p['max_error']:>8.4f} {p['r2']:>7.4f}"
        )
    m = d.get("metrics") or {}
    if m:
        lines.append("")
        w = m["a"]["window"]
        lines.append(f"Section 4.1 metrics, {w[0]:.3f}..{w[1]:.3f} s (A's axis):")
        lines.append(f"{'':<40} {'A':>12} {'B':>12}")

        def row(label: str, key: str, field: str) -> None:
            va = m["a"].get(key, {}).get(field, m["a"].get(key, {}).get("error", "-"))
            vb = m["b"].get(key, {}).get(field, m["b"].get(key, {}).get("error", "-"))
            if isinstance(va, str) or isinstance(vb, str):
                lines.append(f"{label:<40} {str(va)[:40]:>12} {str(vb)[:40]:>12}")
            else:
                lines.append(f"{label:<40} {va:>12.4f} {vb:>12.4f}")

        row("half-shaft torque fluctuation [%]", "half_shaft_torque", "fluctuation_pct")
        row("half-shaft torque peak-to-peak [N*m]", "half_shaft_torque", "peak_to_peak")
        row("half-shaft torque mean [N*m]", "half_shaft_torque", "mean")
        row("motor speed fluctuation [%]", "motor_speed", "fluctuation_pct")
        row("motor speed peak-to-peak [rpm]", "motor_speed", "peak_to_peak")
        row("i_a THD [%]", "thd_ia", "thd_pct")
        row("i_a 5th harmonic [% of fundamental]", "thd_ia", "h5_pct")
        row("i_a 7th harmonic [% of fundamental]", "thd_ia", "h7_pct")
        src = m["a"].get("half_shaft_torque", {}).get("source", "")
        lines.append(f"(fluctuations from {src}; the paper's definitions and our differences: "
                     f"docs/architecture.md, *Controller*, and docs/results.md)")
    return "\n".join(lines)


def _jsonable(x: object) -> object:
    if isinstance(x, float) and (math.isnan(x) or math.isinf(x)):
        return None
    if isinstance(x, dict):
        return {k: _jsonable(v) for k, v in x.items()}
    if isinstance(x, (list, tuple)):
        return [_jsonable(v) for v in x]
    return x


def invalid_run_warnings(bags: dict[str, str]) -> list[str]:
    """One line per bag whose run broke its limits (metadata ``ieds.run.valid: false``)."""
    from ieds_tools.bags.reader import BagReader

    out = []
    for label, path in bags.items():
        try:
            with BagReader(path, recover=True) as reader:
                custom = reader.custom_data
        except Exception:  # noqa: BLE001 - unreadable metadata is reported by the comparison
            continue
        if custom.get("ieds.run.valid") == "false":
            out.append(f"{label} ({path}) is from a run that broke its limits, its numbers are "
                       f"not a valid recording: {custom.get('ieds.run.reasons', '?')}")
    return out


def main(args: argparse.Namespace) -> int:
    import warnings

    from ieds_tools.bags.compare import CompareOptions, compare_bags, plot_overlay
    from ieds_tools.bags.signals import R_TYRE_M

    opts = CompareOptions(
        align=args.align,
        align_threshold=args.align_threshold,
        remove_offset=tuple(args.remove_offset or ()),
        offset_window=tuple(args.offset_window) if args.offset_window else None,
        window=tuple(args.window) if args.window else None,
        metrics_window=tuple(args.metrics_window) if args.metrics_window else None,
        thd_window=tuple(args.thd_window) if args.thd_window else None,
        r_tyre=args.r_tyre if args.r_tyre is not None else R_TYRE_M,
        accel_window_s=args.accel_window,
        recover=args.recover,
        pole_pairs=args.pole_pairs,
    )
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", UserWarning)  # the loss is in the output, see below
        res, sa, sb = compare_bags(args.a, args.b, opts)
    d = _jsonable(res.as_dict())
    for key in ("a", "b"):
        lost = d["health"].get(key, {}).get("lost")
        if lost:
            print(f"ieds compare: {key.upper()} recovered: {lost}", file=sys.stderr)
    d["invalid_runs"] = invalid_run_warnings({"A": args.a, "B": args.b})
    for line in d["invalid_runs"]:
        print(f"ieds compare: WARNING: {line}", file=sys.stderr)
    if args.out:
        out = Path(args.out)
        out.mkdir(parents=True, exist_ok=True)
        (out / "compare.json").write_text(json.dumps(d, indent=2))
        plot_overlay(sa, sb, res, out / "compare_overlay.png",
                     labels=(Path(args.a).name or "A", Path(args.b).name or "B"))
        (out / "compare.txt").write_text(_table(d) + "\n")
    if args.json:
        print(json.dumps(d, indent=2))
    else:
        print(_table(d))
        if args.out:
            print(f"\nwrote {Path(args.out) / 'compare.json'}, compare_overlay.png, compare.txt")
    return 0

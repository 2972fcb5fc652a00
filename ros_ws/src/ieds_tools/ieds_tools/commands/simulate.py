"""``ieds simulate SCENARIO``: the paper's closed-loop results offline, beside the paper's."""
from __future__ import annotations

import argparse
import dataclasses
import json
import math
import sys
import warnings
from pathlib import Path
from typing import Any

from ieds_controller.controller_config import CONTROLLER_MODES
from ieds_tools.commands import add_params_argument

NAME = "simulate"
HELP = "run a scenario offline (plant + controller cores), table vs the paper, plots, JSON"

MODES = CONTROLLER_MODES

#: (metric key, label, unit, paper key or None, format)
ROWS = (
    ("torque_fluctuation_pct", "half-shaft torque fluctuation", "%", True, ".2f"),
    ("torque_pp_nm", "  peak-to-peak", "N·m", True, ".2f"),
    ("torque_mean_nm", "  mean (both half shafts)", "N·m", True, ".1f"),
    ("speed_fluctuation_pct", "motor speed fluctuation (paper's)", "%", True, ".3f"),
    ("speed_pp_rpm", "  peak-to-peak", "rpm", True, ".2f"),
    ("half_shaft_speed_fluctuation_pct", "half-shaft speed fluct. (motor side)", "%", False,
     ".3f"),
    ("thd_pct", "i_a THD", "%", True, ".2f"),
    ("harmonic_5_pct", "  5th harmonic", "%", True, ".2f"),
    ("harmonic_7_pct", "  7th harmonic", "%", True, ".2f"),
    ("te_ripple_pct", "motor torque Te ripple (pp/mean)", "%", False, ".1f"),
    ("te_6th_nm", "  Te 6th electrical order", "N·m", False, ".2f"),
    ("settling_time_torque_s", "settling, half-shaft torque", "s", True, ".3f"),
    ("settling_time_speed_s", "settling, speed oscillation", "s", True, ".3f"),
    ("half_shaft_torque_min_nm", "half-shaft torque min after step", "N·m", True, ".0f"),
    ("half_shaft_torque_max_nm", "half-shaft torque max after step", "N·m", True, ".0f"),
    ("speed_min_rpm", "motor speed min after step", "rpm", False, ".0f"),
    ("accel_min_m_s2", "vehicle accel. min after step", "m/s²", True, ".2f"),
)


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("scenario", help="built-in scenario name (steady_3000rpm_40Nm, "
                                    "load_reversal, runup) or a scenario YAML file")
    p.add_argument("--controller", nargs="+", default=["none", "pd-hci"],
                   help="controller mode(s): none pd hci pd-hci, or 'all' (default: none pd-hci)")
    add_params_argument(p, "plant parameter set")
    p.add_argument("--controller-config", default=None, help="controller YAML (default packaged)")
    p.add_argument("--json", action="store_true",
                   help="print one JSON object: 'metrics' of the last mode, 'runs' of all")
    p.add_argument("--out", default=None, help="directory for the plots (Figures 17/18)")
    p.add_argument("--quiet", action="store_true", help="no progress line")
    p.add_argument("--pd-variant", choices=("paper", "order_notch"), default=None,
                   help="PD variant (default: the controller config's, paper): order_notch "
                        "adds an order-tracking notch at the motor rotation (docs/results.md)")
    p.add_argument("--explain", action="store_true",
                   help="decompose the steady ripple by source (each alone / each removed) "
                        "and label the torque and speed spectra; with --out: a plot")
    p.add_argument("--calibrate-te", action="store_true",
                   help="re-fit the transmission-error split on the uncontrolled steady run "
                        "(3.11 %% torque, 0.10 %% motor speed) and print the values for the "
                        "parameter file; runs nothing else")


def _modes(values: list[str]) -> list[str]:
    out: list[str] = []
    for v in values:
        for m in (MODES if v == "all" else (v,)):
            if m not in MODES:
                from ieds_controller.errors import ControllerConfigError
                raise ControllerConfigError(f"--controller {m!r}: expected one of "
                                            f"{', '.join(MODES)} or 'all'")
            if m not in out:
                out.append(m)
    return out


def format_table(scenario: str, metrics: dict[str, dict[str, float]]) -> str:
    """Ours per mode beside the paper's values (uncontrolled and PD-HCI)."""
    from ieds_controller.paper_results import PAPER_SECTION_4_1

    modes = list(metrics)
    head = f"{'metric':38s} {'unit':5s}" + "".join(f"{m:>10s}" for m in modes)
    head += f"{'paper none':>12s}{'paper PD-HCI':>14s}"
    lines = [f"Scenario {scenario}: ours vs paper Section 4.1", head, "-" * len(head)]
    for key, label, unit, has_paper, fmt in ROWS:
        if not any(key in metrics[m] for m in modes):
            continue
        row = f"{label:38s} {unit:5s}"
        for m in modes:
            v = metrics[m].get(key)
            row += f"{v:>10{fmt}}" if v is not None else f"{'-':>10s}"
        for pm, width in (("none", 12), ("pd-hci", 14)):
            pv = PAPER_SECTION_4_1[pm].get(key) if has_paper else None
            row += f"{pv:>{width}{fmt}}" if pv is not None else f"{'-':>{width}s}"
        lines.append(row)
    return "\n".join(lines)


def comparison_notes(metrics: dict[str, dict[str, float]]) -> list[str]:
    """Relative changes of PD-HCI against the uncontrolled run, as the paper states them."""
    notes = []
    if "none" not in metrics:
        return notes
    base = metrics["none"]
    for m, mm in metrics.items():
        if m == "none":
            continue
        parts = []
        for key, label in (("torque_fluctuation_pct", "torque fluctuation"),
                           ("speed_fluctuation_pct", "speed fluctuation"),
                           ("thd_pct", "THD"), ("settling_time_torque_s", "torque settling"),
                           ("settling_time_speed_s", "speed settling")):
            if key in mm and key in base and base[key] > 0:
                parts.append(f"{label} {100 * (mm[key] / base[key] - 1):+.1f} %")
        if "vehicle_speed_max_diff_kmh" in mm:
            parts.append(f"vehicle speed max |Δ| {mm['vehicle_speed_max_diff_kmh']:.3f} km/h")
        if parts:
            notes.append(f"{m} vs none: " + ", ".join(parts))
    return notes


def main(args: argparse.Namespace) -> int:
    import numpy as np

    from ieds_controller.controller_config import DEFAULT_CONFIG_PATH, load_controller_config
    from ieds_controller.paper_results import run_metrics
    from ieds_controller.scenarios import load_scenario
    from ieds_controller.simulate import run_scenario, stderr_progress
    from ieds_plant.params import load_params

    modes = _modes(args.controller)
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        params = load_params(args.params)
    if args.calibrate_te:
        return _calibrate_te(params, args.json)
    scenario = load_scenario(args.scenario)
    config = load_controller_config(args.controller_config or DEFAULT_CONFIG_PATH)
    if args.pd_variant:
        config = dataclasses.replace(config, pd=dataclasses.replace(config.pd,
                                                                    variant=args.pd_variant))
    if args.explain:
        return _explain(params, scenario, modes, config, args)
    runs: dict[str, Any] = {}
    metrics: dict[str, dict[str, float]] = {}
    for m in modes:
        prog = None if (args.quiet or args.json) else stderr_progress(f"{scenario.name} [{m}]")
        run = run_scenario(params, scenario, m, config=config, progress=prog)
        runs[m] = run
        metrics[m] = run_metrics(run, scenario, params)
        metrics[m]["realtime_factor"] = run.realtime_factor
    if "none" in runs:
        base = runs["none"].vehicle_speed_kmh
        for m, run in runs.items():
            if m != "none":
                metrics[m]["vehicle_speed_max_diff_kmh"] = float(
                    np.max(np.abs(run.vehicle_speed_kmh - base)))
    plots: dict[str, str] = {}
    if args.out:
        from ieds_controller.plots import write_run_plots

        plots = {k: str(v) for k, v in write_run_plots(runs, scenario, Path(args.out)).items()}
    if args.json:
        obj = {"scenario": scenario.name, "params": params.name, "modes": modes,
               "metrics": metrics[modes[-1]],
               "runs": {m: {"metrics": metrics[m], "controller": runs[m].summary}
                        for m in modes},
               "warnings": [str(w.message) for w in caught], "plots": plots}
        print(json.dumps(obj, indent=2, default=_json_default))
        return 0
    for w in caught:
        print(f"warning: {w.message}", file=sys.stderr)
    print(format_table(scenario.name, metrics))
    for note in comparison_notes(metrics):
        print("  " + note)
    for name, path in plots.items():
        print(f"  plot {name}: {path}")
    return 0


def _explain(params: Any, scenario: Any, modes: list[str], config: Any,
             args: argparse.Namespace) -> int:
    """``--explain``: ripple by source per controller mode (ieds_controller.ripple_sources)."""
    from ieds_controller.ripple_sources import explain, format_breakdown

    if "fluctuation" not in (scenario.windows or {}):
        print(f"ieds simulate --explain: scenario {scenario.name!r} has no steady "
              "'fluctuation' window", file=sys.stderr)
        return 2
    out: dict[str, Any] = {}
    for m in modes:
        def say(label: str, m: str = m) -> None:
            if not (args.quiet or args.json):
                print(f"  explain [{m}]: {label:40s}", end="\r", file=sys.stderr, flush=True)

        b = explain(params, scenario, m, config=config, progress=say)
        plot = None
        if args.out:
            from ieds_controller.plots import plot_ripple_breakdown

            plot = str(plot_ripple_breakdown(b, Path(args.out) / f"ripple_sources_{m}.png"))
        out[m] = {"all_sources": b.all_sources, "alone": b.alone, "removed": b.removed,
                  "no_source": b.none, "lines": [ln.__dict__ for ln in b.lines], "plot": plot}
        if not args.json:
            print(file=sys.stderr)
            print(format_breakdown(b))
            print("  lines: " + ", ".join(f"{ln.label} {ln.f_hz:.2f} Hz" for ln in b.lines))
            if plot:
                print(f"  plot: {plot}")
    if args.out:
        from ieds_controller.loop_analysis import plot_loop

        variants = {"no PD": dataclasses.replace(config, mode="none")}
        variants |= {f"PD {v}": dataclasses.replace(
            config, mode="pd-hci", pd=dataclasses.replace(config.pd, variant=v))
            for v in ("paper", "order_notch")}
        for name, path in plot_loop(params, variants, Path(args.out)).items():
            out[name] = str(path)
            if not args.json:
                print(f"  plot {name}: {path}")
    if args.json:
        print(json.dumps({"scenario": scenario.name, "params": params.name, "explain": out},
                         indent=2, default=_json_default))
    return 0


def _calibrate_te(params: Any, as_json: bool) -> int:
    """``--calibrate-te``: the fit of ieds_controller.te_calibration, printed for paper.yaml."""
    from ieds_controller.te_calibration import calibrate_transmission_error

    def show(n: int, m: dict[str, float]) -> None:
        if not as_json:
            print(f"  run {n:3d}: torque {m['torque_fluctuation_pct']:.3f} %, motor speed "
                  f"{m['speed_fluctuation_pct']:.4f} %", end="\r", file=sys.stderr, flush=True)

    fit = calibrate_transmission_error(params, progress=show)
    if as_json:
        print(json.dumps({"fitted": fit.values, "iso": fit.iso, "metrics": fit.metrics,
                          "targets": fit.targets, "runs": fit.evaluations}, indent=2))
        return 0
    print(file=sys.stderr)
    print(f"transmission-error split fitted on the uncontrolled steady run ({fit.evaluations} "
          "runs):")
    for key, val in fit.values.items():
        print(f"  {key}: {val:.4f}   (ISO 1328-1: {fit.iso[key]:.4f})")
    for key, val in fit.metrics.items():
        print(f"  {key}: {val:.4f} (paper {fit.targets[key]})")
    print("  (stage2.te_long_wave_share takes stage1's value)")
    return 0


def _json_default(o: Any) -> Any:
    try:
        return float(o)
    except (TypeError, ValueError):
        return str(o) if not isinstance(o, float) or math.isfinite(o) else None

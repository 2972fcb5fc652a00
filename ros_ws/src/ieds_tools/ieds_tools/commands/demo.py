"""``ieds demo``: the main job, on embedded defaults, no hardware.

1. The drivetrain analysis (Tables 4 and 5, Campbell diagram, mode shapes, pole-zero map).
2. The paper's two scenarios with each controller mode (none, PD, HCI, PD-HCI), each run over
   ROS 2 (plant node and controller node as separate processes, lockstep, Fast DDS on
   localhost) by ``ieds launch``, recording a rosbag2 (MCAP) under ``bags/``.
3. ``bags/report/README.md``: the paper's Section 4.1 table beside ours computed from the bags,
   the offline ``ieds simulate`` metrics of the same runs beside them (the nodes run the same
   cores), and the Figure 17/18 plots from the bags.
"""
from __future__ import annotations

import argparse
import contextlib
import io
import json
import math
import subprocess
import sys
import time
import warnings
from pathlib import Path

from ieds_tools.commands import add_params_argument

NAME = "demo"
HELP = "run the paper's analysis and scenarios over ROS, record bags, write bags/report/"

SCENARIOS = ("steady_3000rpm_40Nm", "load_reversal")
#: The ablation: every controller mode of the paper (none, PD, HCI, PD-HCI).
MODES = ("none", "pd", "hci", "pd-hci")


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--out", default="bags/report", help="report directory (default bags/report)")
    p.add_argument("--bag-dir", default="bags", help="where the bags go (default bags)")
    add_params_argument(p)
    p.add_argument("--skip-ros", action="store_true",
                   help="analysis and offline runs only (no ROS processes)")


def _say(msg: str) -> None:
    print(f"[demo {time.strftime('%H:%M:%S')}] {msg}", file=sys.stderr, flush=True)


def _analysis(out: Path, params: str) -> list[str]:
    from ieds_plant.analysis.plots import write_plots
    from ieds_plant.analysis.report import format_report, run_analysis

    (out / "analysis").mkdir(parents=True, exist_ok=True)
    _say(f"1/3 modal analysis, Campbell diagram, 2-DOF reduction ({params})")
    with contextlib.redirect_stderr(io.StringIO()), warnings.catch_warnings():
        warnings.simplefilter("ignore")
        result = run_analysis(params)
    plots = write_plots(result, out / "analysis")
    lines = ["## 1. Drivetrain analysis (paper Tables 4 and 5)", "", "```", format_report(result),
             "```", ""]
    lines += [f"![{name}](analysis/{Path(path).name})" for name, path in plots.items()]
    return lines + [""]


def _launch(scenario: str, mode: str, bag_dir: str, name: str) -> float:
    cmd = [sys.executable, "-m", "ieds_tools.cli", "launch", "sim", "--scenario",
           scenario, "--controller", mode, "--mode", "lockstep", "--record", name,
           "--bag-dir", bag_dir, "--overwrite"]
    t0 = time.perf_counter()
    proc = subprocess.run(cmd, text=True)
    if proc.returncode != 0:
        from ieds_bench_bridge.errors import IedsBridgeError

        raise IedsBridgeError(f"ieds launch {scenario} --controller {mode} failed with exit "
                              f"code {proc.returncode} (logs in {bag_dir}/{name}.launch)")
    return time.perf_counter() - t0


def _fmt(v: object, fmt: str = ".3f") -> str:
    if v is None or (isinstance(v, float) and not math.isfinite(v)):
        return "-"
    return format(v, fmt) if isinstance(v, (int, float)) else str(v)


def _scenario_section(scenario, bag_runs: dict, sim_metrics: dict, bag_metrics: dict,
                      out: Path, offline_only: bool = False) -> list[str]:
    """The report section of one scenario: bag and offline columns, or with ``offline_only``
    (``--skip-ros``: no bags) the offline runs alone, labelled so."""
    from ieds_controller.paper_results import PAPER_SECTION_4_1
    from ieds_controller.plots import write_run_plots
    from ieds_tools.commands.simulate import ROWS, comparison_notes

    lines = [f"### {scenario.name}", "", scenario.description.strip(), ""]
    sources = [("offline", sim_metrics)] if offline_only else [("bag", bag_metrics),
                                                                ("offline", sim_metrics)]
    head = "| metric | unit | " + " | ".join(f"{m} ({src})" for src, _ in sources
                                            for m in MODES) + " | paper none | paper PD-HCI |"
    lines += [head, "|" + "---|" * (head.count("|") - 1)]
    for key, label, unit, has_paper, fmt in ROWS:
        if not any(key in sources[0][1][m] for m in MODES):
            continue
        cells = [_fmt(met[m].get(key), fmt) for _, met in sources for m in MODES]
        cells += [_fmt(PAPER_SECTION_4_1[p].get(key) if has_paper else None, fmt)
                  for p in ("none", "pd-hci")]
        lines.append(f"| {label.strip()} | {unit} | " + " | ".join(cells) + " |")
    lines.append("")
    for note in comparison_notes(sources[0][1]):
        lines.append(f"- from the {'offline runs' if offline_only else 'bags'}, {note}")
    # bag vs offline agreement (the nodes run the same cores); none without bags
    worst = []
    for m in MODES if not offline_only else ():
        for key, *_ in ROWS:
            a, b = bag_metrics[m].get(key), sim_metrics[m].get(key)
            if isinstance(a, float) and isinstance(b, float) and abs(b) > 1e-9:
                worst.append((abs(a / b - 1), m, key))
    if worst:
        w = max(worst)
        lines.append(f"- bag vs offline metrics: largest relative difference "
                     f"{100 * w[0]:.2f} % ({w[1]}, {w[2]})")
    plots = write_run_plots(bag_runs, scenario, out)
    lines.append("")
    lines += [f"![{k}]({Path(v).name})" for k, v in plots.items()]
    return lines + [""]


def main(args: argparse.Namespace) -> int:
    from ieds_controller.paper_results import run_metrics
    from ieds_controller.scenarios import load_scenario
    from ieds_controller.simulate import run_scenario
    from ieds_plant.params import load_params
    from ieds_tools.bag_runs import run_from_bag

    t_start = time.perf_counter()
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    lines = ["# IEDS HIL demo report", "",
             f"Generated by `ieds demo` on {time.strftime('%Y-%m-%d %H:%M')} with the "
             f"`{args.params}` parameter set. Definitions of every metric: "
             "`ieds_controller/paper_results.py`; model: `docs/model.md`.", ""]
    lines += _analysis(out, args.params)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        params = load_params(args.params)
    how = ("`--skip-ros`: the offline runs only (`ieds simulate`, the nodes' cores without "
           "ROS); no bags were recorded." if args.skip_ros else
           "Each run: `ieds launch sim --mode lockstep` (plant node + controller node + "
           "recorder over ROS 2), metrics computed from the recorded bag; the offline "
           "columns run the same cores without ROS (`ieds simulate`).")
    lines += ["## 2. The paper's Section 4.1 scenarios", "", how, ""]
    summary: dict = {}
    for i, name in enumerate(SCENARIOS):
        scenario = load_scenario(name)
        bag_runs, bag_metrics, sim_metrics = {}, {}, {}
        for mode in MODES:
            bag = f"demo_{name}_{mode.replace('-', '')}"
            if not args.skip_ros:
                k, total = len(MODES) * i + MODES.index(mode) + 1, len(MODES) * len(SCENARIOS)
                _say(f"2/3 [{k}/{total}] ROS lockstep run {name} "
                     f"--controller {mode} -> {args.bag_dir}/{bag}")
                wall = _launch(name, mode, args.bag_dir, bag)
                _say(f"      done in {wall:.1f} s; reading the bag")
                run = run_from_bag(Path(args.bag_dir) / bag, mode=mode, scenario=name,
                                   tyre_radius_m=params.vehicle.tyre_radius_m)
            _say(f"      offline run {name} --controller {mode}")
            sim = run_scenario(params, scenario, mode)
            sim_metrics[mode] = run_metrics(sim, scenario, params)
            if args.skip_ros:                # no bag: the plots show the offline run
                bag_runs[mode] = sim
                continue
            bag_runs[mode] = run
            bag_metrics[mode] = run_metrics(run, scenario, params)
        summary[name] = ({"offline": sim_metrics} if args.skip_ros
                         else {"bag": bag_metrics, "offline": sim_metrics})
        lines += _scenario_section(scenario, bag_runs, sim_metrics, bag_metrics, out,
                                   offline_only=args.skip_ros)
    lines += ["## 3. Where we differ from the paper, and why", "",
              "See `docs/results.md` for the discussion of each difference.", ""]
    (out / "README.md").write_text("\n".join(lines) + "\n")
    (out / "metrics.json").write_text(json.dumps(summary, indent=2, default=float))
    _say(f"3/3 report written to {out / 'README.md'} ({time.perf_counter() - t_start:.0f} s)")
    return 0

"""``ieds demo``: the main job. Analysis report now; the ROS scenario runs join it as they land."""
from __future__ import annotations

import argparse
import contextlib
import io
import json
import sys
import time
from pathlib import Path

NAME = "demo"
HELP = "run the paper's analysis (and scenarios, when available) and write bags/report/"


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--out", default="bags/report", help="report directory (default bags/report)")
    p.add_argument("--params", default="paper", help="parameter set or YAML file")


def _say(msg: str) -> None:
    print(f"[demo {time.strftime('%H:%M:%S')}] {msg}", file=sys.stderr, flush=True)


def main(args: argparse.Namespace) -> int:
    from ieds_plant.analysis.plots import write_plots
    from ieds_plant.analysis.report import format_report, run_analysis, to_json_dict

    out = Path(args.out)
    (out / "analysis").mkdir(parents=True, exist_ok=True)
    _say(f"modal analysis, Campbell diagram, 2-DOF reduction ({args.params})")
    buf = io.StringIO()
    with contextlib.redirect_stderr(buf):
        result = run_analysis(args.params)
    text = format_report(result)
    plots = write_plots(result, out / "analysis")
    (out / "analysis" / "analysis.json").write_text(
        json.dumps(to_json_dict(result), indent=2, default=float))
    lines = ["# IEDS HIL demo report", "", "## Drivetrain analysis (paper Tables 4 and 5)", "",
             "```", text, "```", ""]
    lines += [f"![{name}](analysis/{Path(path).name})" for name, path in plots.items()]
    (out / "README.md").write_text("\n".join(lines) + "\n")
    print(text)
    _say(f"report written to {out / 'README.md'}")
    return 0

"""``ieds analyze``: modal analysis, Campbell diagram, 2-DOF reduction and transfer function.

Prints a table with the paper's values (Tables 4 and 5) beside ours, or with ``--json`` one JSON
object (see :func:`ieds_plant.analysis.report.to_json_dict`). ``--out DIR`` writes
``campbell.png``, ``mode_shapes.png`` and ``pole_zero.png``. ``--calibrate-mesh`` fits both
stages' ``stiffness_scale`` to Table 4 (explicitly, and says so) and analyses with the fit.
"""
from __future__ import annotations

import argparse
import json
import sys
import warnings

NAME = "analyze"
HELP = ("drivetrain analysis: natural frequencies, Campbell diagram, critical speeds, 2-DOF "
        "reduction, transfer function (paper's Tables 4-5 beside ours)")


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--params", default="paper", metavar="paper|consistent|FILE",
                   help="parameter set (default: paper)")
    p.add_argument("--out", metavar="DIR", default=None,
                   help="write campbell.png, mode_shapes.png, pole_zero.png into DIR (created)")
    p.add_argument("--json", action="store_true", help="print one JSON object instead of tables")
    p.add_argument("--calibrate-mesh", action="store_true",
                   help="fit stage1/stage2 stiffness_scale to Table 4 modes 3-6 (minimax of the "
                        "relative error) and analyse with the fitted scales")


def main(args: argparse.Namespace) -> int:
    from ieds_plant.analysis.report import format_report, run_analysis, to_json_dict

    if args.calibrate_mesh and not args.json:
        print("ieds analyze: --calibrate-mesh: fitting stage1.stiffness_scale and "
              "stage2.stiffness_scale to Table 4 (modes 3-6) ...", flush=True)
    with warnings.catch_warnings(record=True) as caught:
        if args.json:   # nothing on stderr: every warning goes into the JSON object
            warnings.simplefilter("always")
        else:
            warnings.simplefilter("default")
        result = run_analysis(args.params, calibrate_mesh=args.calibrate_mesh)
        plots = {}
        if args.out:
            from ieds_plant.analysis.plots import write_plots

            plots = write_plots(result, args.out)
    others = [f"{w.category.__name__}: {w.message}" for w in caught]
    if args.json:
        data = to_json_dict(result)
        data["warnings"] = data["warnings"] + others
        data["plots"] = {k: str(v) for k, v in plots.items()}
        print(json.dumps(data, indent=2, allow_nan=False))
        return 0
    for w in others:
        print(f"ieds analyze: warning: {w}", file=sys.stderr)
    print(format_report(result))
    if plots:
        print("")
        print("Plots:")
        for path in plots.values():
            print(f"  {path}")
    return 0

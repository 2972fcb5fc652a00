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

from ieds_tools.commands import add_params_argument

NAME = "analyze"
HELP = ("drivetrain analysis: natural frequencies, Campbell diagram, critical speeds, 2-DOF "
        "reduction, transfer function (paper's Tables 4-5 beside ours)")


def add_arguments(p: argparse.ArgumentParser) -> None:
    add_params_argument(p)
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
    # PD pole-placement synthesis: the controller package owns it, the plant's
    # analysis must not import the controller, so it is merged here.
    from ieds_controller.synthesis import analysis_summary

    pd = analysis_summary(result.params)
    if args.json:
        data = to_json_dict(result)
        data.update(pd)
        data["warnings"] = data["warnings"] + others
        data["plots"] = {k: str(v) for k, v in plots.items()}
        print(json.dumps(data, indent=2, allow_nan=False))
        return 0
    for w in others:
        print(f"ieds analyze: warning: {w}", file=sys.stderr)
    print(format_report(result))
    print("")
    print(format_pd(pd))
    if plots:
        print("")
        print("Plots:")
        for path in plots.values():
            print(f"  {path}")
    return 0


def format_pd(pd: dict) -> str:
    """PD gains and closed-loop poles for Table 5 and ours, beside the paper's Kp, Kd."""
    lines = ["PD pole placement (Gain = 1.5, ξ = 1 at the plant's ωn;",
             "paper: Kp = 1.51, Kd = 0.46, closed loop s² + 120.41 s + 3628.4)",
             f"{'plant':22s} {'Kp':>8s} {'Kd':>8s}  closed-loop poles"]
    for key, label in (("table5", "Table 5"), ("paper_tf", "Table 5 TF as printed"),
                       ("ours_tooth", "ours (ig = 8.5)"),
                       ("ours_kinematic", "ours (radii, 9.45)")):
        g = pd.get(f"pd_gains_{key}")
        if g is None:
            continue
        poles = ", ".join(f"{re:.2f}{im:+.2f}j" for re, im in pd[f"closed_loop_poles_{key}"])
        lines.append(f"{label:22s} {g['Kp']:8.4f} {g['Kd']:8.4f}  {poles}")
    if "closed_loop_poles_paper_gains" in pd:
        poles = ", ".join(f"{re:.2f}{im:+.2f}j" for re, im in pd["closed_loop_poles_paper_gains"])
        lines.append(f"{'paper gains on Table 5':22s} {1.51:8.4f} {0.46:8.4f}  {poles}")
    return "\n".join(lines)

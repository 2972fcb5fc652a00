"""``ieds calibrate BAG [BAG ...]``: fit plant parameters, the feedback delay and the sensor
offsets to bench bags; write a calibrated parameter file (docs/calibration.md)."""
from __future__ import annotations

import argparse
import contextlib
import json
import math
import sys
import time
from collections.abc import Callable, Iterable, Iterator
from pathlib import Path
from typing import Any

NAME = "calibrate"
HELP = ("calibrate the plant to a bench from its bags: replay the recorded commands, fit "
        "parameters + delay + sensor offsets with 95 %% intervals, write a parameter file")


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("bags", nargs="+", metavar="BAG",
                   help="bench bag(s): rosbag2 dir, .mcap or .db3 (several: one shared fit)")
    p.add_argument("--params", default="paper", metavar="SET",
                   help="starting parameter set: paper, consistent or a YAML path (paper)")
    p.add_argument("--fit", default="", metavar="KEY[,KEY...]",
                   help="dotted keys to fit, e.g. drivetrain.i_m,drivetrain.k_a; a+b+c ties keys "
                        "to one scale factor (the delay and the offsets are always fitted)")
    p.add_argument("--inertia", choices=("scale", "separate"), default="scale",
                   help="scale (default): an inertia key (drivetrain.i_m, i_w, i_v) fits one "
                        "common scale of all three; separate: each key alone")
    p.add_argument("--out", default=None, metavar="FILE.yaml",
                   help="calibrated parameter file (default: calibrated_<first bag>.yaml)")
    p.add_argument("--report", default=None, metavar="DIR",
                   help="also write report.md, calibration.json and before/after overlays here")
    p.add_argument("--starts", type=int, default=1, metavar="N",
                   help="multi-start: N starting points (default 1: the nominal set)")
    where = p.add_mutually_exclusive_group()
    where.add_argument("--workers", type=int, default=None, metavar="N",
                       help="run the starts on a local Dask cluster of N worker processes "
                            "(127.0.0.1; the sweep engine's)")
    where.add_argument("--scheduler", default=None, metavar="ADDRESS",
                       help="run the starts on an existing Dask cluster (tcp://HOST:PORT)")
    p.add_argument("--recover", action="store_true",
                   help="use the readable part of a bag cut off mid-write")
    p.add_argument("--json", action="store_true", help="print one JSON object")


@contextlib.contextmanager
def _mapper(args: argparse.Namespace) -> Iterator[Callable[..., Iterable[Any]]]:
    """``map``, or the multi-start on Dask (``--workers``: a local cluster, ``--scheduler``)."""
    if not args.workers and not args.scheduler:
        yield map
        return
    from distributed import Client

    from ieds_uq.engine import start_local_cluster

    cluster = None
    if args.scheduler:
        client = Client(args.scheduler, timeout="15s")
    else:
        cluster, client = start_local_cluster(int(args.workers))

    def dask_map(fn: Callable[..., Any], items: Iterable[Any]) -> list[Any]:
        return list(client.gather(client.map(fn, list(items), pure=False)))

    try:
        yield dask_map
    finally:
        client.close()
        if cluster is not None:
            cluster.close()


def _jsonable(x: object) -> object:
    """Strict JSON: non-finite floats become null."""
    if isinstance(x, float):
        return x if math.isfinite(x) else None
    if isinstance(x, dict):
        return {str(k): _jsonable(v) for k, v in x.items()}
    if isinstance(x, (list, tuple)):
        return [_jsonable(v) for v in x]
    return x


def _table(d: Any) -> str:
    lines = [f"bags: {', '.join(d['bags'])} (start: {d['params']})"]
    for k, e in d["fitted"].items():
        ci = e["ci95"]
        lines.append(f"  {k:<22} {e['value']:.6g} (nominal {e['nominal']:.6g}), 95 % "
                     f"{ci[0]:.6g} .. {ci[1]:.6g}"
                     + ("" if e["identifiable"] else f"  NOT IDENTIFIABLE: {e['reason']}"))
    dl = d["delay_ms"]
    lines.append(f"  {'delay [ms]':<22} {dl['value']:.4f}, 95 % {dl['ci95'][0]:.4f} .. "
                 f"{dl['ci95'][1]:.4f} (lockstep {dl['lockstep_ms']:g})")
    for k, e in d["offsets"].items():
        lines.append(f"  {'offset ' + k:<22} {e['value']:+.4g} {e['unit']}, 95 % "
                     f"{e['ci95'][0]:+.4g} .. {e['ci95'][1]:+.4g}")
    before = d["before"] if isinstance(d["before"], list) else [d["before"]]
    after = d["after"] if isinstance(d["after"], list) else [d["after"]]
    for i, (b, a) in enumerate(zip(before, after)):
        lines.append(f"R² before -> after{f' (bag {i})' if len(before) > 1 else ''}: " + ", ".join(
            f"{n} {b[n]['r2']:.4f} -> {a[n]['r2']:.5f}" for n in b))
    lines.append(f"wrote {d['out']}" + (f"; report in {d['report']}" if d.get("report") else ""))
    return "\n".join(lines)


def main(args: argparse.Namespace) -> int:
    from ieds_tools.calibrate import calibrate

    out = args.out or f"calibrated_{Path(args.bags[0]).stem or 'bench'}.yaml"
    keys = [k for k in args.fit.split(",") if k.strip()]
    t0 = time.perf_counter()

    def progress(msg: str) -> None:
        print(f"[calibrate {time.perf_counter() - t0:5.1f} s] {msg}", file=sys.stderr,
              flush=True)

    with _mapper(args) as mapper:
        cal = calibrate(args.bags, params=args.params, fit=keys, inertia=args.inertia, out=out,
                        report_dir=args.report, starts=args.starts, recover=args.recover,
                        progress=progress, mapper=mapper)
    d = _jsonable(cal.as_dict())
    progress(f"done: {cal.result.evaluations} replays")
    if args.json:
        print(json.dumps(d, indent=2))
    else:
        print(_table(d))
    return 0

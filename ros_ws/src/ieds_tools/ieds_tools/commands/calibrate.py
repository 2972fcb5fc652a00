"""``ieds calibrate BAG [BAG ...]``: fit plant parameters, the feedback delay and the sensor
offsets to bench bags; write a calibrated parameter file (docs/calibration.md).
``ieds calibrate --self-test N [--seed S]``: the coverage study on N emulated benches."""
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

from ieds_tools.commands import add_params_argument

NAME = "calibrate"
HELP = ("calibrate the plant to a bench from its bags: replay the recorded commands, fit "
        "parameters + delay + sensor offsets with 95 %% intervals, write a parameter file")


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("bags", nargs="*", metavar="BAG",
                   help="bench bag(s): rosbag2 dir, .mcap or .db3 (several: one shared fit)")
    add_params_argument(p, "starting parameter set")
    p.add_argument("--fit", default="", metavar="KEY[,KEY...]",
                   help="dotted keys to fit, e.g. drivetrain.i_m,drivetrain.k_a; a+b+c ties keys "
                        "to one scale factor (the delay and the offsets are always fitted)")
    p.add_argument("--inertia", choices=("rotor-load", "scale", "separate"),
                   default="rotor-load",
                   help="rotor-load (default): an inertia key (drivetrain.i_m, i_w, i_v) fits "
                        "the rotor i_m and the load side i_w+i_v; scale: one common factor on "
                        "all three; separate: each key alone")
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
    p.add_argument("--suggest", nargs="*", default=None, metavar="SCENARIO",
                   help="rank manoeuvres a further bag could be of (default: the shipped "
                        "scenarios not in the bags) by how well they would separate the fitted "
                        "parameters; done anyway when one is not separately identifiable")
    p.add_argument("--json", action="store_true", help="print one JSON object")
    st = p.add_argument_group("coverage study (no bag)")
    st.add_argument("--self-test", type=int, default=None, metavar="N",
                    help="record N benches with the bench emulator (deviations drawn from "
                         "documented ranges), calibrate each, print bias, RMS error and "
                         "interval coverage per parameter, plot error against interval")
    st.add_argument("--seed", type=int, default=1, metavar="S",
                    help="seed of the self-test's draws (bench i: (S, i); default 1)")
    st.add_argument("--scenario", default="load_reversal",
                    help="the self-test benches' manoeuvre (scenario name or YAML)")
    st.add_argument("--duration", type=float, default=None, metavar="S",
                    help="shorten the self-test benches' runs [s]")


@contextlib.contextmanager
def dask_mapper(workers: int | None = None, scheduler: str | None = None
                ) -> Iterator[Callable[..., Iterable[Any]]]:
    """A ``map``-like callable for the multi-start and the self-test: builtin ``map`` without
    ``workers`` and ``scheduler``; else the sweep engine's Dask cluster (``workers`` local
    single-thread processes on 127.0.0.1, or the cluster at ``scheduler``). Its results come
    lazily in the order of the items, each as soon as it is done (progress per item)."""
    if not workers and not scheduler:
        yield map
        return
    from distributed import Client

    from ieds_uq.engine import start_local_cluster

    cluster = None
    if scheduler:
        client = Client(scheduler, timeout="15s")
    else:
        cluster, client = start_local_cluster(int(workers or 1))

    def dask_map(fn: Callable[..., Any], items: Iterable[Any]) -> Iterator[Any]:
        for fut in client.map(fn, list(items), pure=False):
            yield fut.result()

    try:
        yield dask_map
    finally:
        client.close()
        if cluster is not None:
            cluster.close()


@contextlib.contextmanager
def _mapper(args: argparse.Namespace) -> Iterator[Callable[..., Iterable[Any]]]:
    """:func:`dask_mapper` of ``--workers`` / ``--scheduler``."""
    with dask_mapper(args.workers, args.scheduler) as mapper:
        yield mapper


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
    lines = [f"bags: {', '.join(d['bags'])} (start: {d['params']}, inertia {d['inertia']})"]
    for k, e in d["fitted"].items():
        ci = e["ci95"]
        lines.append(f"  {k:<22} {e['value']:.6g} (nominal {e['nominal']:.6g}), 95 % "
                     f"{ci[0]:.6g} .. {ci[1]:.6g}"
                     + ("" if e["identifiable"] else f"  NOT IDENTIFIABLE: {e['reason']}"))
        if e.get("note"):
            lines.append(f"  {'':<22} note: {e['note']}")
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
    lines.append("residual after (noise + systematic RMS): " + ", ".join(
        f"{n} {m['noise']:.3g} + {m['systematic']:.3g} {m['unit']}"
        for n, m in d["misfit"].items()))
    for row in d.get("suggestion") or []:
        now, then = row["max_abs_correlation"]
        ratios = ", ".join(f"{k} x{v:.2g}" for k, v in row["ci95_ratio"].items())
        lines.append(f"a further bag of {row['scenario']}: largest |r| {now:.3f} -> {then:.3f}; "
                     f"intervals {ratios}")
    lines.append(f"wrote {d['out']}" + (f"; report in {d['report']}" if d.get("report") else ""))
    return "\n".join(lines)


def _self_test(args: argparse.Namespace, progress: Callable[[str], None]) -> int:
    from ieds_tools.calibrate_selftest import self_test, table

    report = Path(args.report or "calibrate_self_test")
    with _mapper(args) as mapper:
        st = self_test(args.self_test, args.seed, scenario=args.scenario,
                       duration_s=args.duration, mapper=mapper,
                       plot=report / "error_vs_interval.png", progress=progress)
    report.mkdir(parents=True, exist_ok=True)
    d = _jsonable(st.as_dict())
    (report / "self_test.json").write_text(json.dumps(d, indent=2))
    text = table(st)
    (report / "self_test.txt").write_text(text + "\n")
    progress(f"done: {report}/self_test.json, {st.plot}")
    if args.json:
        print(json.dumps(d, indent=2))
    else:
        print(text)
        print(f"wrote {report}/self_test.json, {report}/self_test.txt, {st.plot}")
    return 0 if not st.failed else 1


def main(args: argparse.Namespace) -> int:
    from ieds_tools.calibrate import calibrate
    from ieds_tools.errors import CalibrationError

    t0 = time.perf_counter()

    def progress(msg: str) -> None:
        print(f"[calibrate {time.perf_counter() - t0:5.1f} s] {msg}", file=sys.stderr,
              flush=True)

    if args.self_test is not None:
        if args.bags:
            raise CalibrationError("--self-test records its own benches: give no BAG")
        return _self_test(args, progress)
    if not args.bags:
        raise CalibrationError("give one or more bench bags (or --self-test N)")
    out = args.out or f"calibrated_{Path(args.bags[0]).stem or 'bench'}.yaml"
    keys = [k for k in args.fit.split(",") if k.strip()]
    # --suggest [SCENARIO...]: always (those, or the shipped ones); absent: when needed
    suggest = (args.suggest or True) if args.suggest is not None else None
    with _mapper(args) as mapper:
        cal = calibrate(args.bags, params=args.params, fit=keys, inertia=args.inertia, out=out,
                        report_dir=args.report, starts=args.starts, recover=args.recover,
                        progress=progress, mapper=mapper, suggest=suggest)
    d = _jsonable(cal.as_dict())
    progress(f"done: {cal.result.evaluations} replays")
    if args.json:
        print(json.dumps(d, indent=2))
    else:
        print(_table(d))
    return 0

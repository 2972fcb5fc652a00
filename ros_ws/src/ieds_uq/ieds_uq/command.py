"""``ieds sweep [SPEC.yaml]``: a parameter sweep / UQ study on Dask (``ieds_uq.engine``).

The ``ieds`` command module (``ieds_tools/commands/sweep.py``) only forwards here.
"""
from __future__ import annotations

import argparse
import json
import math
import sys
from pathlib import Path
from typing import Any

HELP = ("uncertainty quantification: sample uncertain parameters, run modal/2-DOF/closed-loop "
        "outputs on a Dask cluster, Parquet results, report with Sobol indices")


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("spec", nargs="?", default=None,
                   help="sweep spec YAML (default: the packaged default_sweep.yaml)")
    p.add_argument("--samples", type=int, default=None,
                   help="N: sample count (base N of a Saltelli sweep), overrides the spec")
    g = p.add_mutually_exclusive_group()
    g.add_argument("--workers", type=int, default=None,
                   help="local worker processes on 127.0.0.1 (default: the core count)")
    g.add_argument("--scheduler", default=None,
                   help="run on an existing cluster: the scheduler address tcp://HOST:PORT")
    p.add_argument("--out", default=None,
                   help="results directory (default: bags/sweep/<spec name>)")
    p.add_argument("--resume", action="store_true",
                   help="finish the sweep in --out without recomputing a stored sample")
    p.add_argument("--batch-size", type=int, default=None, help="samples per task (default auto)")
    p.add_argument("--no-report", action="store_true", help="results only, no report.md/plots")
    p.add_argument("--json", action="store_true",
                   help="print one JSON object: rows, failed, results, report (and timing)")
    p.add_argument("--quiet", action="store_true", help="no progress line")


def main(args: argparse.Namespace) -> int:
    from ieds_uq.engine import run_sweep
    from ieds_uq.errors import IedsUqError
    from ieds_uq.spec import load_spec

    try:
        spec = load_spec(args.spec)
        if args.samples is not None:
            spec = spec.with_samples(args.samples)
        if args.workers is not None and args.workers < 1:
            raise IedsUqError(f"--workers must be >= 1, got {args.workers}")
        out = Path(args.out) if args.out else Path("bags") / "sweep" / spec.name
        res = run_sweep(spec, out, workers=args.workers, scheduler=args.scheduler,
                        resume=args.resume, batch_size=args.batch_size,
                        progress=not args.quiet, report=not args.no_report)
    except IedsUqError as exc:
        print(f"ieds sweep: error: {exc}", file=sys.stderr)
        return 1
    if args.json:
        print(json.dumps(_finite(res.to_dict()), default=_json_default))
    else:
        print(f"sweep {spec.name}: {res.rows} rows ({res.failed} failed, {res.computed} computed, "
              f"{res.resumed} resumed) on {res.workers} workers, {res.samples_per_s:.2f} "
              f"samples/s, batch {res.batch_size}")
        if res.results:
            print(f"  results: {res.results}")
        if res.report:
            print(f"  report:  {res.report}")
        if res.lost:
            print(f"  {res.lost} samples lost: run again with --resume")
    return 0 if res.lost == 0 else 1


def _finite(d: dict[str, Any]) -> dict[str, Any]:
    """NaN/inf as null (strict JSON)."""
    return {k: (None if isinstance(v, float) and not math.isfinite(v) else v)
            for k, v in d.items()}


def _json_default(o: Any) -> Any:
    return str(o)

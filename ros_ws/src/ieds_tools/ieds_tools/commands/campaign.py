"""``ieds campaign FILE.yaml | NAME``: run a bench test campaign, one verdict per case, JUnit
and Markdown reports (:mod:`ieds_tools.campaign`)."""
from __future__ import annotations

import argparse
import json
import os
import sys
from pathlib import Path

NAME = "campaign"
HELP = ("run a test campaign (cases with pass criteria: metric limits, signal windows, a "
        "reference bag): verdicts, JUnit XML, report with plots; exit 0 only if all pass")
#: Exit codes: a case not as predicted, an invalid campaign file.
EXIT_FAILED, EXIT_BAD_FILE = 1, 2


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("campaign", nargs="?", default=None,
                   help="campaign YAML, or a packaged campaign by name (paper)")
    p.add_argument("--out", default=None, metavar="DIR",
                   help="results: per case its bag, logs, result.json and plots; report.md "
                        "(default bags/campaign/<name>)")
    p.add_argument("--junit", default=None, metavar="FILE.xml", help="write JUnit XML here")
    p.add_argument("--resume", action="store_true",
                   help="skip the cases already done in --out with the same inputs (case, "
                        "parameters, code version)")
    p.add_argument("--stop-on-fail", action="store_true",
                   help="start no further run after a case that is not as predicted")
    g = p.add_mutually_exclusive_group()
    g.add_argument("--workers", type=int, default=None,
                   help="parallel lockstep runs on a local Dask cluster (default: the core "
                        "count; 1: one at a time); real-time and hil runs are always alone")
    g.add_argument("--scheduler", default=None, metavar="ADDR",
                   help="run the lockstep runs on an existing Dask cluster (tcp://HOST:PORT; "
                        "its workers must see --out at the same path)")
    p.add_argument("--check", action="store_true",
                   help="only load and check the campaign file, print its cases")
    p.add_argument("--list", action="store_true", help="list the packaged campaigns")
    p.add_argument("--json", action="store_true", help="print one JSON object at the end")
    p.add_argument("--quiet", action="store_true", help="no progress line")


def main(args: argparse.Namespace) -> int:
    from ieds_tools.campaign import load_campaign, packaged_campaigns, run_campaign
    from ieds_tools.campaign.report import write_junit, write_markdown
    from ieds_tools.errors import CampaignError

    if args.list or args.campaign is None:
        for name in packaged_campaigns():
            print(name)
        return 0 if args.list else EXIT_BAD_FILE
    try:
        camp = load_campaign(args.campaign)
    except CampaignError as exc:
        print(f"ieds campaign: invalid campaign: {exc}", file=sys.stderr)
        return EXIT_BAD_FILE
    if args.check:
        for c in camp.cases:
            n = len(c.metrics) + len(c.signals) + (len(c.reference.limits) if c.reference
                                                   else 0)
            print(f"{c.id}: {c.profile} {c.mode}{'' if c.lockstep else ' (real time)'} "
                  f"{c.controller} {c.scenario}, {n} limit(s)"
                  + (f", expected to fail: {c.expect_fail}" if c.expect_fail else ""))
        return 0
    out = Path(args.out) if args.out else Path("bags") / "campaign" / camp.name
    workers = args.workers if args.workers is not None else (os.cpu_count() or 1)
    res = run_campaign(camp, out, workers=workers, scheduler=args.scheduler,
                       resume=args.resume, stop_on_fail=args.stop_on_fail,
                       progress=not args.quiet)
    res.files["report"] = str(write_markdown(res))
    if args.junit:
        res.files["junit"] = str(write_junit(res, args.junit))
    (res.out_dir / "campaign.json").write_text(json.dumps(res.to_dict(), indent=2,
                                                          default=str))
    if args.json:
        print(json.dumps(res.to_dict(), indent=2, default=str))
    else:
        for r in res.results:
            mark = "ok  " if r.as_predicted else "FAIL"
            print(f"{mark} {r.id}: {r.outcome}{' (resumed)' if r.resumed else ''}: "
                  f"{r.reason}")
        print(res.summary_line())
        for name, path in res.files.items():
            print(f"  {name}: {path}")
    if not res.ok:
        bad = [r for r in res.results if not r.as_predicted]
        print(f"ieds campaign: {len(bad)} case(s) not as predicted: "
              + "; ".join(f"{r.id} ({r.outcome}: {r.reason})" for r in bad), file=sys.stderr)
        return EXIT_FAILED
    return 0

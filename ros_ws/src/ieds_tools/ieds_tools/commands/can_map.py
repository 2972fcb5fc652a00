"""``ieds can-map``: bring your own bench. ``ieds can-map DBC`` lists a vendor DBC's messages and
signals (units, ranges, cycle times, senders) and writes a skeleton mapping with the roles it
can guess marked as guesses; ``ieds can-map --check PROFILE`` validates a bench profile and its
mapping without starting anything (docs/can.md, "Bringing your own bench")."""
from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path
from typing import Any

NAME = "can-map"
HELP = ("list a vendor DBC and write a skeleton bench mapping (roles guessed from units and "
        "names), or --check a bench profile and its mapping")


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("dbc", nargs="?", default=None,
                   help="the vendor's DBC: list it and guess a mapping")
    p.add_argument("--out", default=None, metavar="FILE.yaml",
                   help="write the skeleton mapping here (default: print it after the listing)")
    p.add_argument("--force", action="store_true", help="replace an existing --out file")
    p.add_argument("--check", default=None, metavar="PROFILE",
                   help="validate a bench profile (a packaged name such as "
                        "bench_vendor_fd.yaml, or a path) with its DBC and mapping: roles, "
                        "units, ranges, protection, bus load; nothing is started")
    p.add_argument("--json", action="store_true", help="--check: the result as JSON")


def check_report(profile: Any) -> dict[str, Any]:
    """What ``--check`` found: the bench, its bus, each role's signal and unit, each message's
    protection, what the bench lacks."""
    from ieds_bench_bridge.can.mapping import ROLES

    bm = profile.bench_map
    roles = {}
    for name, b in bm.bindings.items():
        role = ROLES[name]
        entry: dict[str, Any] = {"message": b.message, "signal": b.signal}
        if role.kind in ("enum", "flag"):
            entry["values"] = dict(b.values)
        else:
            lo, hi = bm.role_range(name)
            entry.update(unit=b.dbc_unit, si_unit=role.si_unit, factor=b.factor,
                         offset=b.offset, range=[lo, hi])
        if b.mux_value is not None:
            entry["page"] = b.mux_value
        roles[name] = entry
    load = profile.bus_load
    return {
        "profile": profile.name,
        "source": str(profile.source) if profile.source else None,
        "dbc": str(profile.dbc_path),
        "mapping": bm.source,
        "host_node": bm.host_node,
        "interface": f"{profile.interface}:{profile.channel}",
        "bus": load.bus_description() if load else "",
        "bus_load_pct": round(load.load_pct, 2) if load else None,
        "bus_load_limit_pct": profile.bus_load_limit_pct,
        "frames_per_s": load.frames_per_s if load else None,
        "roles": roles,
        "protection": {n: profile.specs[n].protection.describe()
                       for n in profile.cycle_times_s},
        "lacks": list(profile.notes),
        "warnings": list(profile.warnings),
    }


def _print_check(rep: dict[str, Any]) -> None:
    print(f"bench profile {rep['profile']} ({rep['source'] or 'built in code'}): valid")
    print(f"  DBC {rep['dbc']}, mapping {rep['mapping']}, host node {rep['host_node']}")
    print(f"  bus {rep['interface']}, {rep['bus']}: {rep['bus_load_pct']:.1f} % of the bus (limit "
          f"{rep['bus_load_limit_pct']:g} %), {rep['frames_per_s']:g} frames/s")
    print("  roles:")
    batch = [r for n, r in rep["roles"].items() if n.startswith("phase_batch_") and "values"
             not in r and n != "phase_batch_sample_period"]
    for name, r in rep["roles"].items():
        if name.startswith("phase_batch_") and name not in ("phase_batch_a_0",
                                                            "phase_batch_sample_period"):
            continue
        if name == "phase_batch_a_0":
            print(f"    {'phase_current_batch':<26} {r['message']}: {len(batch) // 3} samples "
                  f"x (a, b, c), {r['unit'] or '-'} -> {r['si_unit']}, [{r['range'][0]:.6g}, "
                  f"{r['range'][1]:.6g}]")
            continue
        where = f"{r['message']}.{r['signal']}" + (f" (page {r['page']})" if "page" in r
                                                    else "")
        if "values" in r:
            vals = ", ".join(f"{k} = {v}" for k, v in r["values"].items())
            print(f"    {name:<26} {where}  [{vals}]")
        else:
            conv = ("" if (r["factor"], r["offset"]) == (1.0, 0.0) else
                    f" x {r['factor']:.6g}" + (f" {r['offset']:+.6g}" if r["offset"] else ""))
            print(f"    {name:<26} {where}  {r['unit'] or '-'}{conv} -> {r['si_unit']}, "
                  f"[{r['range'][0]:.6g}, {r['range'][1]:.6g}]")
    print("  protection:")
    for name, text in rep["protection"].items():
        print(f"    {name:<26} {text}")
    for note in rep["lacks"]:
        print(f"  lacks: {note}")
    for w in rep["warnings"]:
        print(f"  warning: {w}")


def main(args: argparse.Namespace) -> int:
    import warnings

    if args.check is not None:
        from ieds_bench_bridge.can.profile import load_profile

        with warnings.catch_warnings():
            warnings.simplefilter("ignore")         # they are in the report
            profile = load_profile(args.check)
        rep = check_report(profile)
        if args.json:
            print(json.dumps(rep, indent=2))
        else:
            _print_check(rep)
        return 0
    if args.dbc is None:
        print("ieds can-map: give a DBC to list and map, or --check PROFILE", file=sys.stderr)
        return 2
    from ieds_bench_bridge.can.dbc import load_dbc
    from ieds_bench_bridge.can.skeleton import describe, skeleton

    db = load_dbc(args.dbc, bench_rules=False)
    text = skeleton(db, Path(args.dbc).name)
    print(describe(db))
    if args.out is None:
        print()
        print(text, end="")
        return 0
    out = Path(args.out)
    if out.exists() and not args.force:
        print(f"ieds can-map: {out} exists (--force replaces it)", file=sys.stderr)
        return 1
    out.write_text(text)
    print(f"\nieds can-map: wrote the skeleton mapping {out}: check every `guess`, fill in what "
          f"is marked `required`, then `ieds can-map --check` your bench profile",
          file=sys.stderr)
    return 0

"""``ieds bag-info BAG``: topics, counts, duration, QoS and complete/truncated/recovered status."""
from __future__ import annotations

import argparse
import json
import sys

NAME = "bag-info"
HELP = "show a bag's topics, counts, duration and whether it is complete, truncated or recovered"


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("bag", help="rosbag2 directory, bare .mcap or .db3 file")
    p.add_argument("--json", action="store_true", help="print one JSON object")
    p.add_argument("--repair", metavar="OUT",
                   help="write what is readable of an incomplete bag into a new complete bag OUT")


def _qos_text(qos: tuple) -> str:
    if not qos:
        return "-"
    q = qos[0]
    rel = getattr(q.reliability, "name", str(q.reliability)).lower()
    dur = getattr(q.durability, "name", str(q.durability)).lower()
    return f"{rel}/{dur}/depth {q.depth}"


def main(args: argparse.Namespace) -> int:
    from ieds_tools.bags.reader import BagReader
    from ieds_tools.bags.recover import inspect_bag, repair_bag

    health = inspect_bag(args.bag)
    if args.repair:
        repair_bag(args.bag, args.repair)
    import warnings

    with warnings.catch_warnings():
        warnings.simplefilter("ignore", UserWarning)
        reader = BagReader(args.bag, recover=True)
    with reader:
        topics = reader.topics
        status = (
            "complete" if health.complete else
            "incomplete (all messages present, index missing)" if health.data_complete else
            "TRUNCATED"
        )
        info = {
            "path": str(args.bag),
            "storage": reader.storage,
            "files": [str(f) for f in reader.files],
            "status": status,
            "complete": health.complete,
            "recovered_copy": reader.recovered,
            "recovered_from": reader.custom_data.get("ieds.recovered_from"),
            "contract": _contract(reader),
            "messages": reader.message_count,
            "start_s": None if reader.start_ns is None else reader.start_ns / 1e9,
            "duration_s": reader.duration_s,
            "topics": {
                name: {"type": t.msgtype, "count": t.count, "qos": _qos_text(t.qos)}
                for name, t in sorted(topics.items())
            },
            "health": health.as_dict(),
        }
    if args.repair:
        info["repaired_to"] = args.repair
    if args.json:
        print(json.dumps(info, indent=2, default=str))
        return 0 if health.complete else 3
    print(f"bag:       {info['path']}  ({info['storage']}, {len(info['files'])} file(s))")
    print(f"status:    {status}" + ("  [recovered copy of "
                                    f"{info['recovered_from']}]" if reader.recovered else ""))
    if not health.complete:
        print(f"           {health.describe()}")
    print(f"contract:  v{info['contract']}" if info["contract"] else
          "contract:  unknown (ieds.contract holds no known version)")
    start = "-" if info["start_s"] is None else f"{info['start_s']:.6f} s"
    print(f"messages:  {info['messages']}   start: {start}   duration: "
          f"{info['duration_s']:.3f} s")
    width = max((len(n) for n in topics), default=10)
    print(f"\n{'topic':<{width}}  {'type':<34} {'count':>9}  offered QoS")
    for name, t in sorted(topics.items()):
        print(f"{name:<{width}}  {t.msgtype:<34} {t.count:>9}  {_qos_text(t.qos)}")
    if args.repair:
        print(f"\nrepaired copy written to {args.repair}", file=sys.stderr)
    return 0 if health.complete else 3


def _contract(reader: object) -> int | None:
    """The interface contract of the bag (docs/interfaces.md; no ``ieds.contract``: v1), or
    None for a value that is not a known version."""
    from ieds_tools.errors import BagError

    try:
        return int(reader.contract_version)  # type: ignore[attr-defined]
    except BagError:
        return None

"""``ieds lifecycle NODE [ACTION]``: get or change a managed node's lifecycle state.

The ``ros2 lifecycle get / set / list`` of this suite (the machine has no ``ros2`` CLI):
``ieds lifecycle bridge_node deactivate --domain-id 42`` takes a running bridge from active to
inactive (torque to zero, the cyclic frames go on); ``activate`` brings it back (arm again).
The domain id is the one ``ieds launch`` prints at start.
"""
from __future__ import annotations

import argparse
import json
import os

NAME = "lifecycle"
HELP = ("get or change the lifecycle state of a managed node (plant_node, bridge_node): get, "
        "list, configure, activate, deactivate, cleanup, shutdown")
ACTIONS = ("get", "list", "configure", "activate", "deactivate", "cleanup", "shutdown")


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("node", help="node name, e.g. bridge_node or plant_node")
    p.add_argument("action", nargs="?", default="get", choices=ACTIONS,
                   help="get (default): the state; list: the transitions possible now; or a "
                        "transition")
    p.add_argument("--domain-id", type=int, default=None,
                   help="ROS domain of the run (default: $ROS_DOMAIN_ID; ieds launch prints "
                        "its own)")
    p.add_argument("--timeout", type=float, default=10.0, metavar="S",
                   help="wait this long for the node's services and each answer [s] (10)")
    p.add_argument("--json", action="store_true", help="print one JSON object")


def main(args: argparse.Namespace) -> int:
    from ieds_tools.errors import LifecycleError
    from ieds_tools.lifecycle_client_node import LifecycleClient

    domain = args.domain_id
    if domain is None:
        env = os.environ.get("ROS_DOMAIN_ID", "")
        if not env.strip():
            raise LifecycleError("no --domain-id and no ROS_DOMAIN_ID: give the domain id "
                                 "ieds launch printed")
        domain = int(env)
    with LifecycleClient(domain) as lc:
        lc.wait_for(args.node, args.timeout)
        out: dict[str, object] = {"node": args.node}
        if args.action == "get":
            out["state"] = lc.get_state(args.node, args.timeout)
        elif args.action == "list":
            out["state"] = lc.get_state(args.node, args.timeout)
            out["transitions"] = lc.available_transitions(args.node, args.timeout)
        else:
            out["transition"] = args.action
            out["state"] = lc.change_state(args.node, args.action, max(args.timeout, 30.0))
    if args.json:
        print(json.dumps(out))
    elif args.action == "list":
        print(f"{args.node}: {out['state']}; possible: {', '.join(out['transitions'])}")  # type: ignore[arg-type]
    else:
        print(f"{args.node}: {out['state']}")
    return 0

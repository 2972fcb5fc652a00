"""``ieds replay BAG``: republish a bag over ROS 2 with /clock, or re-run the controller on it.

- ``ieds replay BAG [--rate R] [--topics ...] [--loop] [--recover]``: what ``ros2 bag play``
  does (:mod:`ieds_tools.replay_node`).
- ``ieds replay BAG --rerun-controller [--controller MODE] [--params SET] [--tol-nm X]
  [--tol-v X] [--json]``: feed the recorded states through the controller core offline and
  compare its commands with the recorded ones (:func:`ieds_tools.replay.
  rerun_controller`). Exit status 0 if every channel is within its tolerance, 4 if not.

rclpy is imported only for playback.
"""
from __future__ import annotations

import argparse
import json
import sys

from ieds_controller.controller_config import CONTROLLER_MODES
from ieds_tools.commands import add_live_argument
from ieds_tools.playback_args import add_playback_arguments

NAME = "replay"
HELP = (
    "republish a bag over ROS 2 with /clock at R x real time (like ros2 bag play), or "
    "--rerun-controller: run the controller core on the recorded states and compare commands"
)
EXIT_MISMATCH = 4


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("bag", help="rosbag2 directory, bare .mcap or .db3 file")
    add_playback_arguments(p)
    g = p.add_argument_group("controller re-run (offline, no ROS)")
    g.add_argument("--rerun-controller", action="store_true",
                   help="run the controller core on the recorded states and compare its "
                        "commands with the recorded ones (exit 4 if they differ)")
    g.add_argument("--controller", choices=CONTROLLER_MODES, default=None,
                   help="controller mode (default: the one recorded in the bag)")
    g.add_argument("--params", metavar="SET", default=None,
                   help="plant parameter set the gains are synthesised for: paper, "
                        "consistent or a YAML path (default: recorded, else paper)")
    g.add_argument("--controller-config", metavar="YAML", default=None,
                   help="controller.yaml to use (default: the recorded configuration, else "
                        "the packaged defaults)")
    g.add_argument("--tol-nm", type=float, default=1e-6, metavar="X",
                   help="pass threshold of the torque channels [N*m] (default 1e-6)")
    g.add_argument("--tol-v", type=float, default=1e-6, metavar="X",
                   help="pass threshold of the harmonic-voltage channels [V] (default 1e-6)")
    g.add_argument("--warmup", type=float, default=0.0, metavar="S",
                   help="leave the first S seconds out of the comparison (bags that start "
                        "after the controller did)")
    p.add_argument("--json", action="store_true",
                   help="print one JSON object (re-run report, or the playback summary)")
    add_live_argument(p, "the replay", "; playback starts when a client subscribes "
                                       "(--wait-subscribers S: at most S s)")


def _rerun(args: argparse.Namespace) -> int:
    import warnings

    from ieds_tools.replay import RerunOptions, format_rerun, rerun_controller

    opts = RerunOptions(
        controller=args.controller, params=args.params,
        controller_config=args.controller_config, tol_nm=args.tol_nm, tol_v=args.tol_v,
        warmup_s=args.warmup, recover=args.recover, start_s=args.start, stop_s=args.stop,
    )
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always", UserWarning)
        res = rerun_controller(args.bag, opts)
    for w in caught:
        print(f"ieds replay: WARNING: {w.message}", file=sys.stderr)
    if args.json:
        print(json.dumps(res.as_dict(), indent=2))
    else:
        print(format_rerun(res))
    return 0 if res.passed else EXIT_MISMATCH


def main(args: argparse.Namespace) -> int:
    if args.rerun_controller:
        return _rerun(args)
    if args.live is not None:
        from ieds_tools.live.process import replay_with_live

        return replay_with_live(args)
    from ieds_tools.replay_node import play_from_args

    return play_from_args(args)

"""The playback options of ``ieds replay`` and ``python -m ieds_tools.replay_node``.

Kept apart from :mod:`ieds_tools.replay.playback`: ``ieds`` builds every subcommand's parser at
start, and the playback module imports the bag tools (rosbags' type stores, ~0.4 s), which every
``ieds`` command (``ieds launch`` included) then paid before doing anything.
"""
from __future__ import annotations

import argparse


def add_playback_arguments(p: argparse.ArgumentParser) -> None:
    """Playback options (shared by ``ieds replay`` and ``python -m ieds_tools.replay_node``)."""
    p.add_argument("--rate", type=float, default=1.0, metavar="R",
                   help="R x real time (default 1); 0 = as fast as possible")
    p.add_argument("--topics", nargs="+", metavar="TOPIC",
                   help="replay only these topics (default: every topic of the bag)")
    p.add_argument("--loop", action="store_true", help="start again at the end (Ctrl-C stops)")
    p.add_argument("--recover", action="store_true",
                   help="play the readable part of a bag cut off mid-write (the loss is shown)")
    p.add_argument("--start", type=float, default=0.0, metavar="S",
                   help="skip the first S seconds of the bag")
    p.add_argument("--stop", type=float, default=None, metavar="S",
                   help="stop S seconds after the bag's first message")
    p.add_argument("--no-clock", action="store_true",
                   help="do not drive /clock (a recorded /clock is then republished)")
    p.add_argument("--clock-hz", type=float, default=100.0, metavar="F",
                   help="/clock advances at least F times per bag second during gaps "
                        "(default 100; it is also published at every message time)")
    p.add_argument("--wait-subscribers", type=float, default=0.0, metavar="S",
                   help="wait up to S seconds until every replayed topic has a subscriber")
    p.add_argument("--delay", type=float, default=0.0, metavar="S",
                   help="wait S seconds before playing (discovery)")
    p.add_argument("--queue", type=int, default=1000, metavar="N",
                   help="publisher history of volatile topics: at least N messages (default "
                        "1000), so samples lost in a burst at --rate 0 can be resent to "
                        "reliable subscribers")
    p.add_argument("--domain-id", type=int, default=None, metavar="N",
                   help="ROS_DOMAIN_ID for the player (default: the environment's)")
    p.add_argument("--quiet", action="store_true", help="no progress line")

"""Bags: the contract topic table, a rosbag2/MCAP writer, a streaming reader, recovery of bags
cut off mid-write, the Section 4.2 signal extraction and the bag comparison. ROS-free (rosbags,
mcap, numpy); the recorder node and the replay command build on it.

Import the submodules directly (``from ieds_tools.bags.writer import BagWriter``); this
package re-exports the main names lazily so ``import ieds_tools.bags`` stays cheap.
"""
from __future__ import annotations

import importlib

_EXPORTS = {
    "BagWriter": "writer",
    "WriteSummary": "writer",
    "install_signal_close": "writer",
    "BagReader": "reader",
    "BagMessage": "reader",
    "TopicInfo": "reader",
    "open_bag": "reader",
    "BagHealth": "recover",
    "inspect_bag": "recover",
    "repair_bag": "recover",
    "CONTRACT_TOPICS": "topics",
    "TopicSpec": "topics",
    "BagSignals": "signals",
    "extract_signals": "signals",
    "CompareOptions": "compare",
    "CompareResult": "compare",
    "compare_bags": "compare",
    "compare_signals": "compare",
}

__all__ = sorted(_EXPORTS)


def __getattr__(name: str) -> object:
    mod = _EXPORTS.get(name)
    if mod is None:
        raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
    return getattr(importlib.import_module(f"{__name__}.{mod}"), name)

"""Load the compiled plant core ahead of need (ROS-free).

Importing numba and loading the core from its cache takes about half a second; the plant node
starts it on a thread of its own before rclpy, while it waits for its configure, which then
only joins the thread and builds the real plant.
"""
from __future__ import annotations

import threading
import time

from ieds_plant.params import PlantParams


def _preload_core(params: PlantParams) -> None:
    """Import and load the compiled plant core (numba and its cache) on a throw-away plant
    while the node starts and waits for its configure; configure builds the real one. A
    failure here is left for configure to report."""
    t0 = time.monotonic()
    try:
        from ieds_plant.plant import Plant

        plant = Plant(params)
        plant.step(plant.reset(100.0, 0.0), None, 0.0)
    except Exception:  # noqa: BLE001, S110 - configure repeats it and reports
        pass
    _PRELOAD_S.append(time.monotonic() - t0)


_PRELOADS: list[threading.Thread] = []
_PRELOAD_S: list[float] = []      # how long the load took [s]


def preload_core(params: PlantParams) -> threading.Thread:
    """Start :func:`_preload_core` on a thread of its own (once per process)."""
    if not _PRELOADS:
        t = threading.Thread(target=_preload_core, args=(params,), daemon=True,
                             name="ieds-preload")
        t.start()
        _PRELOADS.append(t)
    return _PRELOADS[0]


def preload_seconds() -> float:
    """How long the preload took [s] (0 before it finished)."""
    return sum(_PRELOAD_S)

"""Closed-loop benchmark: the 6 s load-reversal scenario with PD-HCI, offline (plant + controller
cores), simulated seconds per wall second."""
from __future__ import annotations

import warnings

from ieds_controller.scenarios import load_scenario
from ieds_controller.simulate import run_scenario
from ieds_plant.params import load_params


def run(quick: bool = False) -> dict[str, float]:
    """Return ``closed_loop_realtime_factor`` (best of 2 runs after a warm-up)."""
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        params = load_params("paper")
    scenario = load_scenario("load_reversal")
    run_scenario(params, scenario, "pd-hci")                 # warm-up (numba cache load)
    best = max(run_scenario(params, scenario, "pd-hci").realtime_factor
               for _ in range(1 if quick else 2))
    return {"closed_loop_realtime_factor": best}

"""Calibration of the transmission-error split on the *uncontrolled* steady run only.

The paper gives e0 (6 / 8 µm) and nothing about how that budget is spread over the spectrum
(:mod:`ieds_plant.transmission_error`). Three numbers are left free, each bounded:

* ``te_long_wave_share`` (both stages): the share of each gear's budget in its once-per-revolution
  component, in [0.5, 1.0]. F'i = F_p + f'i is dominated by the long wave (ISO 1328-1 puts
  F_p / F'i at 0.71-0.75 for these gears at every grade), and a loaded helical pair transmits
  even less of the tooth-to-tooth part.
* ``stage1.te_pinion_share`` and ``stage2.te_pinion_share``: how the long wave divides between
  pinion and gear, in [0, 1]. ISO's F_p ratio (about 0.42) describes the gears as cut; as
  mounted, the runout is set by the shafts and bearing seats, which the paper does not give.

They are fitted, with phases 0 (components aligned: the worst case the tolerance budget stands
for), to the paper's uncontrolled half-shaft torque fluctuation (3.11 %) and motor speed
fluctuation (0.10 %) at 3000 rpm / 40 N·m, by bounded least squares on the relative errors,
with a weak pull (weight ``PRIOR_WEIGHT``) towards the ISO split so the three-for-two fit has
one answer. Nothing is fitted on a controlled run: PD, HCI and PD-HCI results are predictions.
"""
from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from ieds_controller.paper_results import PAPER_SECTION_4_1, run_metrics
from ieds_controller.scenarios import Scenario, load_scenario
from ieds_controller.simulate import run_scenario
from ieds_plant.params import PlantParams
from ieds_plant.transmission_error import iso_split

#: Fitted keys, in the order of the parameter vector.
FIT_KEYS = ("te_long_wave_share", "stage1.te_pinion_share", "stage2.te_pinion_share")
LOWER = np.array([0.5, 0.0, 0.0])
UPPER = np.array([1.0, 1.0, 1.0])
#: Weight of the pull towards the ISO split (relative to one unit of relative target error).
PRIOR_WEIGHT = 0.05
#: The calibration's targets: the paper's uncontrolled Section 4.1 values.
TARGETS = {k: PAPER_SECTION_4_1["none"][k]
           for k in ("torque_fluctuation_pct", "speed_fluctuation_pct")}
CALIBRATION_SCENARIO = "steady_3000rpm_40Nm"


@dataclass(frozen=True)
class TeFit:
    """Result of :func:`calibrate_transmission_error`.

    Attributes:
        values: fitted parameter-file keys and values (``stageN.field``).
        iso: the ISO split the fit starts from and is pulled towards (same keys).
        metrics: uncontrolled torque and speed fluctuation at the fit [%].
        targets: the paper's values [%].
        evaluations: closed-loop runs used.
    """

    values: dict[str, float]
    iso: dict[str, float]
    metrics: dict[str, float]
    targets: dict[str, float]
    evaluations: int


def te_overrides(x: np.ndarray | list[float]) -> dict[str, float]:
    """Parameter-file overrides of a fit vector (see ``FIT_KEYS``)."""
    return {"stage1.te_long_wave_share": float(x[0]), "stage2.te_long_wave_share": float(x[0]),
            "stage1.te_pinion_share": float(x[1]), "stage2.te_pinion_share": float(x[2])}


def iso_vector(params: PlantParams) -> np.ndarray:
    """The ISO 1328-1 split as a fit vector (mean long-wave share of the two stages)."""
    (l1, p1), (l2, p2) = iso_split(params.stage1), iso_split(params.stage2)
    return np.array([0.5 * (l1 + l2), p1, p2])


def uncontrolled_fluctuation(params: PlantParams, scenario: Scenario) -> dict[str, float]:
    """Torque and motor speed fluctuation [%] of the uncontrolled steady run."""
    run = run_scenario(params, scenario, "none")
    m = run_metrics(run, scenario, params)
    return {k: float(m[k]) for k in TARGETS}


def calibrate_transmission_error(params: PlantParams, *, x0: np.ndarray | None = None,
                                 progress: Callable[[int, dict[str, float]], None] | None = None
                                 ) -> TeFit:
    """Fit the TE split (``FIT_KEYS``) to the paper's uncontrolled steady state.

    Args:
        params: the parameter set (its TE model must be ``spectrum`` on both stages; its
            current split values are ignored unless given as ``x0``).
        x0: start vector (default: the ISO split).
        progress: called after each closed-loop run with its count and metrics.
    """
    from scipy.optimize import least_squares

    scenario = load_scenario(CALIBRATION_SCENARIO)
    prior = iso_vector(params)
    count = [0]

    def residual(x: np.ndarray) -> np.ndarray:
        m = uncontrolled_fluctuation(params.with_overrides(te_overrides(x)), scenario)
        count[0] += 1
        if progress is not None:
            progress(count[0], m)
        rel = [m[k] / TARGETS[k] - 1.0 for k in TARGETS]
        return np.concatenate([rel, PRIOR_WEIGHT * (x - prior)])

    start = np.clip(prior if x0 is None else np.asarray(x0, float), LOWER, UPPER)
    fit = least_squares(residual, start, bounds=(LOWER, UPPER), diff_step=0.03,
                        xtol=1e-4, ftol=1e-6, max_nfev=60)
    x = fit.x
    final = uncontrolled_fluctuation(params.with_overrides(te_overrides(x)), scenario)
    names = ("stage1.te_long_wave_share", "stage1.te_pinion_share", "stage2.te_pinion_share")
    return TeFit(values=dict(zip(names, (float(x[0]), float(x[1]), float(x[2])), strict=True)),
                 iso=dict(zip(names, (float(v) for v in prior), strict=True)),
                 metrics=final, targets=dict(TARGETS), evaluations=count[0] + 1)

"""Calibration regression: paper.yaml's TE split is the fit on the uncontrolled run, not typed.

The fit uses the uncontrolled steady state only; the controlled results are predictions
(tests/test_simulate.py checks them against the paper).
"""
from __future__ import annotations

import numpy as np
import pytest

from ieds_controller.te_calibration import (
    LOWER,
    TARGETS,
    UPPER,
    calibrate_transmission_error,
    iso_vector,
)


@pytest.fixture(scope="module")
def fit(paper):
    return calibrate_transmission_error(paper)


def test_shipped_te_split_equals_the_fit(paper, fit):
    stored = {"stage1.te_long_wave_share": paper.stage1.te_long_wave_share,
              "stage1.te_pinion_share": paper.stage1.te_pinion_share,
              "stage2.te_pinion_share": paper.stage2.te_pinion_share}
    assert paper.stage2.te_long_wave_share == paper.stage1.te_long_wave_share
    for key, val in fit.values.items():
        assert stored[key] == pytest.approx(val, abs=0.01), key


def test_fit_starts_from_iso_and_stays_in_bounds(paper, fit):
    x = np.array(list(fit.values.values()))
    assert np.all(x >= LOWER - 1e-12) and np.all(x <= UPPER + 1e-12)
    np.testing.assert_allclose(list(fit.iso.values()), iso_vector(paper), rtol=1e-12)


def test_calibration_regression_uncontrolled_within_tolerance(fit):
    """Fitted quantities (not predictions): torque 3.11 ± 0.6 %, motor speed 0.10 ± 0.04 %."""
    assert abs(fit.metrics["torque_fluctuation_pct"] - TARGETS["torque_fluctuation_pct"]) < 0.6
    assert abs(fit.metrics["speed_fluctuation_pct"] - TARGETS["speed_fluctuation_pct"]) < 0.04

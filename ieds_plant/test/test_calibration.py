"""The harmonic-source defaults are the output of the documented fit, not typed-in numbers."""
from __future__ import annotations

import warnings

import numpy as np

from ieds_plant.calibration import calibrate_harmonic_sources, steady_spectrum
from ieds_plant.params import load_params


def _paper():
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        return load_params("paper")


def test_shipped_flux_harmonics_equal_the_fit():
    params = _paper()
    psi5, psi7, spec = calibrate_harmonic_sources(params)
    np.testing.assert_allclose([params.harmonics.psi5_wb, params.harmonics.psi7_wb],
                               [psi5, psi7], rtol=1e-4)
    np.testing.assert_allclose([spec.harmonic_5_pct, spec.harmonic_7_pct], [8.28, 1.68],
                               atol=1e-3)


def test_calibration_regression_uncontrolled_spectrum():
    """A calibration regression, not agreement: psi5/psi7 are fitted to the paper's 5th/7th, so
    THD 8.69 ± 1.5 %, 5th 8.28 ± 1.5 %, 7th 1.68 ± 0.7 % (its tolerances) checks the fit."""
    spec = steady_spectrum(_paper())
    assert abs(spec.thd_pct - 8.693) < 1.5
    assert abs(spec.harmonic_5_pct - 8.28) < 1.5
    assert abs(spec.harmonic_7_pct - 1.68) < 0.7


def test_dead_time_cannot_carry_the_5th_current():
    """Re-fitting psi5 with 3x the dead time moves it by < 5 %: the 400 Hz current loop leaves
    the 5th current set by the harmonic voltage, and dead time supplies only a few volts."""
    params = _paper()
    psi5_2us = params.harmonics.psi5_wb
    psi5_6us, _, spec = calibrate_harmonic_sources(
        params.with_overrides({"inverter.dead_time_s": 3.0 * params.inverter.dead_time_s}))
    assert abs(psi5_6us / psi5_2us - 1.0) < 0.05
    assert abs(spec.harmonic_5_pct - 8.28) < 1e-2

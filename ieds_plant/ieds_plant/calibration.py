"""Calibration of the harmonic sources the paper does not specify.

The paper gives the uncontrolled phase-current spectrum at 3000 rpm / 40 N·m (5th 8.28 %,
7th 1.68 % of the fundamental, THD 8.693 %) but not its cause. The model's sources are physical:
PM-flux harmonics psi5, psi7 (back-EMF harmonics) and the inverter dead time. This module fits
psi5 and psi7 (with the dead time fixed at its configured value) so the simulated uncontrolled
spectrum matches the paper's 5th and 7th; the THD then follows from the model (the rest of the
paper's THD, about 2 %, would need 11th/13th sources the paper does not describe).

Saliency (Lq = 2 Ld) couples the negative-sequence 5th into a 7th current, so psi5 alone already
makes a 7th of about 45 % of the 5th; the fitted psi7 is in anti-phase (phi7 = pi) to bring the
7th down to the paper's 1.68 %.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from ieds_plant.params import PlantParams
from ieds_plant.plant import Plant

#: Paper, Section 4.1: uncontrolled i_a spectrum at 3000 rpm, 40 N·m [% of the fundamental].
PAPER_UNCONTROLLED_SPECTRUM = {"harmonic_5_pct": 8.28, "harmonic_7_pct": 1.68, "thd_pct": 8.693}


@dataclass(frozen=True)
class Spectrum:
    """Phase-current spectrum of a steady operating point.

    Attributes:
        fundamental_a: fundamental amplitude [A].
        harmonic_5_pct: 5th harmonic [% of fundamental].
        harmonic_7_pct: 7th harmonic [% of fundamental].
        thd_pct: sqrt(sum_{n=2..40} P_n²)/P_1 [%].
    """

    fundamental_a: float
    harmonic_5_pct: float
    harmonic_7_pct: float
    thd_pct: float


def steady_spectrum(params: PlantParams, speed_rpm: float = 3000.0, torque_nm: float = 40.0,
                    settle_s: float = 0.25, window_periods: int = 10) -> Spectrum:
    """Open-loop steady state (torque reference = load), spectrum of i_a over whole periods."""
    plant = Plant(params)
    w = speed_rpm * math.pi / 30.0
    plant.reset(w, torque_nm, road_load=False)
    f1 = params.motor.pole_pairs * speed_rpm / 60.0
    n_settle = int(round(settle_s / plant.loop_period_s))
    n_win = int(math.ceil(window_periods / f1 / plant.loop_period_s))
    chunks = []
    for k in range(n_settle + n_win):
        out = plant.step(torque_nm, None, torque_nm)
        if k >= n_settle:
            chunks.append(out.i_abc_batch[:, 0])
    x = np.concatenate(chunks)
    n = int(round(window_periods / f1 / plant.dt_s))
    x = x[-n:]
    spec = np.abs(np.fft.rfft(x)) / len(x) * 2.0
    df = 1.0 / (len(x) * plant.dt_s)
    amp = np.array([spec[int(round(h * f1 / df))] for h in range(1, 41)])
    return Spectrum(float(amp[0]), 100 * amp[4] / amp[0], 100 * amp[6] / amp[0],
                    100 * float(np.sqrt(np.sum(amp[1:] ** 2))) / amp[0])


def calibrate_harmonic_sources(params: PlantParams, h5_pct: float = 8.28, h7_pct: float = 1.68
                               ) -> tuple[float, float, Spectrum]:
    """Fit psi5, psi7 (phi5 = 0, phi7 = pi) to the uncontrolled 5th/7th current harmonics.

    Returns:
        (psi5_wb, psi7_wb, spectrum at the fit).
    """
    from scipy.optimize import least_squares

    def with_flux(x: np.ndarray) -> PlantParams:
        return params.with_overrides({"harmonics.psi5_wb": x[0] * 1e-3,
                                      "harmonics.psi7_wb": x[1] * 1e-3,
                                      "harmonics.phi5_rad": 0.0, "harmonics.phi7_rad": math.pi})

    def residual(x: np.ndarray) -> list[float]:
        s = steady_spectrum(with_flux(x))
        return [s.harmonic_5_pct - h5_pct, s.harmonic_7_pct - h7_pct]

    x0 = [max(params.harmonics.psi5_wb * 1e3, 1.0), max(params.harmonics.psi7_wb * 1e3, 0.1)]
    fit = least_squares(residual, x0, bounds=([0.0, 0.0], [30.0, 30.0]), diff_step=0.02,
                        xtol=1e-10, ftol=1e-10)
    return fit.x[0] * 1e-3, fit.x[1] * 1e-3, steady_spectrum(with_flux(fit.x))

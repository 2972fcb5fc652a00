"""Plant benchmarks: real-time factor, and speed-up over scipy's solve_ivp at equal accuracy.

Both integrate the same right-hand side (:func:`ieds_plant.core.rhs`) with the same inverter
sampling. The baseline is one ``solve_ivp`` call per loop period (1 ms), as a user of scipy would
integrate the plant between two controller updates: the inverter's zero-order-hold voltages
change at each of its samples inside the period, computed once per sample from the state the
solver reaches there (kept for the solver's retries). Restarting the solver at every 25 µs
sample would measure its call overhead, not its integration. scipy's tolerance is tightened
until its error against a fine-step reference is no larger than ours, and only then is the
speed-up reported; when no tolerance reaches equal accuracy the speed-up is NaN and
``scipy_equal_accuracy`` is 0 (no ratio of unequal work is printed).
"""
from __future__ import annotations

import math
import sys
import time
import warnings

import numpy as np

from ieds_plant import core
from ieds_plant.params import PlantParams, load_params
from ieds_plant.plant import Plant

OMEGA_3000RPM = 3000 * math.pi / 30


def _params() -> PlantParams:
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        return load_params("paper")


def _ours(params: PlantParams, n_periods: int) -> tuple[np.ndarray, float]:
    plant = Plant(params)
    plant.reset(OMEGA_3000RPM, 40.0, road_load=False)
    plant.step(40.0, None, 40.0)      # compile / warm up
    plant.reset(OMEGA_3000RPM, 40.0, road_load=False)
    t0 = time.perf_counter()
    for _ in range(n_periods):
        plant.step(40.0, None, 40.0)
    wall = time.perf_counter() - t0
    return plant.state, wall


def _scipy(params: PlantParams, n_periods: int, rtol: float) -> tuple[np.ndarray, float]:
    from scipy.integrate import solve_ivp

    plant = Plant(params)
    plant.reset(OMEGA_3000RPM, 40.0, road_load=False)
    k = plant.kernel()
    p, t1, t2 = k.p, k.t1, k.t2
    y = plant.state
    z = k.z.copy()
    u = np.zeros(core.NU)
    u[core.U_TREF] = 40.0
    u[core.U_LOAD] = 40.0
    aux = np.zeros(9)
    ts = p[core.P_TS]
    per_period = int(round(params.solver.loop_period_s / ts))
    period_s = per_period * ts

    t0 = time.perf_counter()
    t = 0.0
    for _ in range(n_periods):
        i_d, i_q, _ = core.current_reference(p, 40.0, p[core.P_PN] * y[core.W_M])
        z[core.Z_ID_REF], z[core.Z_IQ_REF] = i_d, i_q
        # inverter sample j of this period: (time its state was taken, u_d, u_q, controller
        # state after it). A sample is taken from the earliest state the solver reaches at or
        # past its instant, and taken again (with the later ones dropped) when a retried step
        # comes closer to the instant, so as the steps shrink the hold converges to the state
        # at the sample instant, as the plant's own integrator has it.
        samples: list[tuple[float, float, float, np.ndarray]] = []

        def f(tt: float, yy: np.ndarray, t_start: float = t, z0: np.ndarray = z,
              samples: list[tuple[float, float, float, np.ndarray]] = samples) -> np.ndarray:
            j = min(int((tt - t_start) / ts), per_period - 1)
            if len(samples) > j and tt < samples[j][0]:
                del samples[j:]              # a retried step came closer to sample j
            while len(samples) <= j:
                zz = (samples[-1][3] if samples else z0).copy()
                core.inverter_sample(p, yy, zz, u)
                samples.append((tt, zz[core.Z_U_D], zz[core.Z_U_Q], zz))
            _, ud, uq, _ = samples[j]
            dy = np.empty(core.NY)
            core.rhs(p, t1, t2, yy, ud, uq, 40.0, dy, aux)
            return dy

        sol = solve_ivp(f, (t, t + period_s), y, method="RK45", rtol=rtol, atol=rtol * 1e-3)
        y = sol.y[:, -1].copy()
        z = samples[-1][3] if samples else z
        t += period_s
    return y, time.perf_counter() - t0


def _error(y: np.ndarray, ref: np.ndarray) -> float:
    """Largest error in the speeds relative to the motor speed, and in i_d, i_q per 100 A."""
    e_w = np.max(np.abs(y[core.W_M:core.W_V + 1] - ref[core.W_M:core.W_V + 1])) / OMEGA_3000RPM
    e_i = np.max(np.abs(y[core.I_D:core.I_Q + 1] - ref[core.I_D:core.I_Q + 1])) / 100.0
    return float(max(e_w, e_i))


def run(quick: bool = False) -> dict[str, float]:
    """Return plant_realtime_factor (best of 5 runs of 3 s at 3000 rpm / 40 N·m, one thread),
    the same with eq. 10's mesh error (``te_model: literal``) and their ratio,
    plant_vs_scipy_speedup and their accuracy figures."""
    params = _params()
    # best of several runs: the machine's other load only ever slows a run down
    n_rtf = 1000 if quick else 3000
    # the transmission-error spectrum (default) and eq. 10 as printed, alternating rounds so the
    # machine's load falls on both alike
    literal = params.with_overrides({"stage1.te_model": "literal",
                                     "stage2.te_model": "literal"})
    walls: dict[str, list[float]] = {"spectrum": [], "literal": []}
    for _ in range(2 if quick else 5):
        walls["spectrum"].append(_ours(params, n_rtf)[1])
        walls["literal"].append(_ours(literal, n_rtf)[1])
    rtf = n_rtf * params.solver.loop_period_s / min(walls["spectrum"])
    rtf_literal = n_rtf * params.solver.loop_period_s / min(walls["literal"])

    n_cmp = 5 if quick else 20                       # periods compared with scipy
    ref_params = params.with_overrides({"solver.dt_s": params.solver.dt_s / 8})
    ref, _ = _ours(ref_params, n_cmp)
    ours, wall_ours = _ours(params, n_cmp)
    err_ours = _error(ours, ref)
    wall_sp, err_sp, rtol_used, equal = math.nan, math.nan, math.nan, False
    for rtol in (1e-4, 1e-5, 1e-6, 1e-7, 1e-8, 1e-9):
        y_sp, wall_sp = _scipy(params, n_cmp, rtol)
        err_sp = _error(y_sp, ref)
        rtol_used = rtol
        if err_sp <= err_ours:
            equal = True
            break
    if not equal:
        print(f"[bench] plant: no solve_ivp rtol down to {rtol_used:g} reached the plant's "
              f"accuracy ({err_sp:.3g} vs {err_ours:.3g}): no speed-up reported",
              file=sys.stderr)
    return {
        "plant_realtime_factor": rtf,
        "plant_realtime_factor_literal_te": rtf_literal,
        "plant_te_spectrum_cost_ratio": rtf / rtf_literal,   # target >= 0.90
        "plant_vs_scipy_speedup": wall_sp / wall_ours if equal else math.nan,
        "scipy_equal_accuracy": float(equal),
        "plant_error_vs_fine_step": err_ours,
        "scipy_error_vs_fine_step": err_sp,
        "scipy_rtol": rtol_used,
        "plant_dt_us": params.solver.dt_s * 1e6,
    }

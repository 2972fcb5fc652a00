"""The paper's Section 4.1 results and our metric definitions, shared by `ieds simulate` and the
demo report (which computes them from bags), so both state the same numbers the same way.

Definitions (docs/architecture.md, *Controller*; windows from the scenario files):

* **Half-shaft torque fluctuation** T_rip = (Tmax - Tmin)/Tavg over 2.0-2.5 s, on the full-rate
  (40 kHz) elastic half-shaft torque 2 ka (th4 - thw), total of both shafts.
* **Motor speed fluctuation** n_rip = (nmax - nmin)/navg over 2.0-2.5 s, on the loop-rate motor
  speed (period means, as an encoder differenced at 1 kHz). Also reported: the half-shaft
  (wheel) speed referred to the motor (x the kinematic ratio) — the paper's Figure 17c,d are
  captioned "half-shaft speed".
* **Motor torque ripple** (Te, full rate): ``te_ripple_pct`` = (max - min)/mean over 2.0-2.5 s and
  ``te_6th_nm``, the amplitude of its 6th electrical order over 2.0-2.05 s.
* **THD of i_a** sqrt(sum_{n=2..40} P_n²)/P_1 over 2.0-2.05 s (10 electrical periods, whole
  periods by construction), fundamental from the mean electrical speed.
* **Settling after the load step** (t = 3 s): half-shaft torque — last time the loop-rate torque
  is outside ±2 % of the step around its final mean (5.4-6.0 s); motor speed — last time its
  torsional oscillation (motor speed band-passed 3-40 Hz, zero phase: modes 1 and 2) exceeds
  ±0.1 % of the reference speed (3 rpm at 3000 rpm). The slow dip and recovery of the speed
  loop is not a "fluctuation" and is reported separately (speed minimum).
"""
from __future__ import annotations

import math
from typing import Any

import numpy as np

from ieds_controller.metrics import fluctuation, harmonic_amplitudes, thd
from ieds_plant.calibration import PAPER_UNCONTROLLED_SPECTRUM as _SPECTRUM

#: Section 4.1 (3000 rpm, 40 N·m). Keys match our metric names.
PAPER_SECTION_4_1: dict[str, dict[str, float]] = {
    "none": {
        "torque_fluctuation_pct": 3.11, "torque_pp_nm": 11.8002, "torque_mean_nm": 379.5594,
        "speed_fluctuation_pct": 0.10, "speed_pp_rpm": 3.0361, "speed_mean_rpm": 2999.9999,
        "thd_pct": _SPECTRUM["thd_pct"], "harmonic_5_pct": _SPECTRUM["harmonic_5_pct"],
        "harmonic_7_pct": _SPECTRUM["harmonic_7_pct"],
        "settling_time_speed_s": 1.5, "settling_time_torque_s": 1.5,
        "half_shaft_torque_min_nm": -1200.0, "half_shaft_torque_max_nm": 250.0,
        "accel_min_m_s2": -2.8,
    },
    "pd-hci": {
        "torque_fluctuation_pct": 1.96, "torque_pp_nm": 7.5239, "torque_mean_nm": 383.0341,
        "speed_fluctuation_pct": 0.03, "speed_pp_rpm": 0.7523, "speed_mean_rpm": 2999.9842,
        "thd_pct": 1.772,
        "settling_time_speed_s": 0.25, "settling_time_torque_s": 0.25,
        "half_shaft_torque_min_nm": -750.0, "half_shaft_torque_max_nm": 200.0,
        "accel_min_m_s2": -2.3,
    },
}

RPM_PER_RAD_S = 30.0 / math.pi

#: Keys of :func:`steady_metrics` (with the motor's own ripple, as :func:`run_metrics` asks).
STEADY_METRIC_KEYS: tuple[str, ...] = (
    "torque_fluctuation_pct", "torque_pp_nm", "torque_mean_nm", "speed_fluctuation_pct",
    "speed_pp_rpm", "speed_mean_rpm", "half_shaft_speed_fluctuation_pct",
    "half_shaft_speed_pp_rpm", "thd_pct", "harmonic_5_pct", "harmonic_7_pct", "fundamental_a",
    "f1_hz", "te_ripple_pct", "te_pp_nm", "te_6th_nm")
#: Keys of :func:`reversal_metrics`.
REVERSAL_METRIC_KEYS: tuple[str, ...] = (
    "settling_time_torque_s", "settling_band_torque_nm", "settling_time_speed_s",
    "settling_band_speed_rpm", "peak_half_shaft_torque_nm", "half_shaft_torque_min_nm",
    "half_shaft_torque_max_nm", "speed_oscillation_peak_rpm", "speed_min_rpm", "speed_max_rpm",
    "accel_min_m_s2", "accel_max_m_s2")


def metric_keys(scenario: Any) -> tuple[str, ...]:
    """The keys :func:`run_metrics` returns for ``scenario``: the steady-state ones with a
    ``fluctuation`` window, the load-reversal ones with a ``load_step`` event."""
    windows = getattr(scenario, "windows", {}) or {}
    events = getattr(scenario, "events", {}) or {}
    return ((STEADY_METRIC_KEYS if "fluctuation" in windows else ())
            + (REVERSAL_METRIC_KEYS if "load_step" in events else ()))


def _win(t: np.ndarray, x: np.ndarray, w: tuple[float, float]) -> np.ndarray:
    m = (t >= w[0] - 1e-9) & (t <= w[1] + 1e-9)
    return x[m]


def steady_metrics(*, t_s: np.ndarray, motor_speed_rad_s: np.ndarray,
                   wheel_speed_motor_side_rad_s: np.ndarray, t_full_s: np.ndarray,
                   half_shaft_full_nm: np.ndarray, i_a_full_a: np.ndarray, full_dt_s: float,
                   omega_e_rad_s: np.ndarray, window: tuple[float, float] = (2.0, 2.5),
                   thd_window: tuple[float, float] = (2.0, 2.05),
                   te_full_nm: np.ndarray | None = None) -> dict[str, Any]:
    """Section 4.1 steady-state metrics (module docstring gives the definitions).

    With ``te_full_nm`` (the full-rate electromagnetic torque) also the motor's own ripple:
    ``te_ripple_pct`` = (max - min)/mean of Te over ``window`` and ``te_6th_nm``, the amplitude
    of the 6th electrical order of Te over ``thd_window`` (the HCI's target in ``ripple`` mode).
    """
    tq = fluctuation(_win(t_full_s, half_shaft_full_nm, window))
    sp = fluctuation(_win(t_s, motor_speed_rad_s, window) * RPM_PER_RAD_S)
    hs = fluctuation(_win(t_s, wheel_speed_motor_side_rad_s, window) * RPM_PER_RAD_S)
    f1 = float(np.mean(np.abs(_win(t_s, omega_e_rad_s, thd_window)))) / (2 * math.pi)
    i_a = _win(t_full_s, i_a_full_a, thd_window)
    if i_a.size and np.all(np.isnan(i_a)):      # no phase-current waveform (a classic bench)
        nan = math.nan
        th_values = {"thd_pct": nan, "harmonic_5_pct": nan, "harmonic_7_pct": nan,
                     "fundamental_a": nan}
    else:
        th = thd(i_a, full_dt_s, f1)
        th_values = {"thd_pct": th.thd_pct, "harmonic_5_pct": th.harmonic_pct(5),
                     "harmonic_7_pct": th.harmonic_pct(7), "fundamental_a": th.fundamental_amp}
    return {
        "torque_fluctuation_pct": tq.rate_pct, "torque_pp_nm": tq.peak_to_peak,
        "torque_mean_nm": tq.mean,
        "speed_fluctuation_pct": sp.rate_pct, "speed_pp_rpm": sp.peak_to_peak,
        "speed_mean_rpm": sp.mean,
        "half_shaft_speed_fluctuation_pct": hs.rate_pct,
        "half_shaft_speed_pp_rpm": hs.peak_to_peak,
        **th_values, "f1_hz": f1,
    } | ({} if te_full_nm is None else _te_ripple(t_full_s, te_full_nm, full_dt_s, f1, window,
                                                  thd_window))


def _te_ripple(t_full_s: np.ndarray, te_nm: np.ndarray, dt_s: float, f1_hz: float,
               window: tuple[float, float], thd_window: tuple[float, float]) -> dict[str, float]:
    te = fluctuation(_win(t_full_s, te_nm, window))
    amps, _, _ = harmonic_amplitudes(_win(t_full_s, te_nm, thd_window), dt_s, f1_hz, n_max=6)
    return {"te_ripple_pct": te.rate_pct, "te_pp_nm": te.peak_to_peak,
            "te_6th_nm": float(amps[6])}


def vehicle_acceleration(t_s: np.ndarray, vehicle_speed_kmh: np.ndarray,
                         window_s: float = 0.021) -> np.ndarray:
    """Vehicle acceleration [m/s²]: Savitzky-Golay derivative (2nd order, ~20 ms window)."""
    from scipy.signal import savgol_filter

    dt = float(np.median(np.diff(t_s)))
    n = max(5, int(round(window_s / dt)) | 1)
    return savgol_filter(vehicle_speed_kmh / 3.6, n, 2, deriv=1, delta=dt)


def reversal_metrics(*, t_s: np.ndarray, motor_speed_rad_s: np.ndarray,
                     half_shaft_nm: np.ndarray, vehicle_speed_kmh: np.ndarray,
                     speed_ref_rad_s: np.ndarray, t_event_s: float = 3.0,
                     final_window: tuple[float, float] = (5.4, 6.0),
                     torque_band_rel: float = 0.02, speed_band_rel: float = 1e-3,
                     ) -> dict[str, Any]:
    """Load-reversal metrics (module docstring gives the definitions)."""
    from scipy.signal import butter, sosfiltfilt

    dt = float(np.median(np.diff(t_s)))
    post = t_s > t_event_s
    # torque: classical settling into ±2 % of the step around the final value
    fin = float(np.mean(_win(t_s, half_shaft_nm, final_window)))
    pre = float(np.mean(_win(t_s, half_shaft_nm, (t_event_s - 0.5, t_event_s))))
    band_t = torque_band_rel * abs(fin - pre)
    out_t = np.nonzero(post & (np.abs(half_shaft_nm - fin) > band_t))[0]
    ts_t = float(t_s[out_t[-1]] - t_event_s + dt) if len(out_t) else 0.0
    # speed: the torsional oscillation (3-40 Hz) against an absolute band
    sos = butter(2, [3.0, 40.0], btype="bandpass", fs=1.0 / dt, output="sos")
    osc = sosfiltfilt(sos, motor_speed_rad_s)
    band_s = speed_band_rel * float(np.mean(np.abs(_win(t_s, speed_ref_rad_s,
                                                        (t_event_s, t_s[-1])))))
    out_s = np.nonzero(post & (np.abs(osc) > band_s))[0]
    ts_s = float(t_s[out_s[-1]] - t_event_s + dt) if len(out_s) else 0.0
    acc = vehicle_acceleration(t_s, vehicle_speed_kmh)
    return {
        "settling_time_torque_s": ts_t, "settling_band_torque_nm": band_t,
        "settling_time_speed_s": ts_s, "settling_band_speed_rpm": band_s * RPM_PER_RAD_S,
        "peak_half_shaft_torque_nm": float(np.max(np.abs(half_shaft_nm[post]))),
        "half_shaft_torque_min_nm": float(np.min(half_shaft_nm[post])),
        "half_shaft_torque_max_nm": float(np.max(half_shaft_nm[post])),
        "speed_oscillation_peak_rpm": float(np.max(np.abs(osc[post]))) * RPM_PER_RAD_S,
        "speed_min_rpm": float(np.min(motor_speed_rad_s[post])) * RPM_PER_RAD_S,
        "speed_max_rpm": float(np.max(motor_speed_rad_s[post])) * RPM_PER_RAD_S,
        "accel_min_m_s2": float(np.min(acc[post])), "accel_max_m_s2": float(np.max(acc[post])),
    }


def run_metrics(run: Any, scenario: Any, params: Any) -> dict[str, Any]:
    """Metrics of a :class:`~ieds_controller.simulate.SimRun` for its scenario's windows.

    Args:
        run: the run.
        scenario: its :class:`~ieds_controller.scenarios.Scenario` (windows, events).
        params: the plant parameters (kinematic ratio, pole pairs).
    """
    kinematic_ratio = params.kinematic_ratio
    out: dict[str, Any] = {}
    windows = getattr(scenario, "windows", {}) or {}
    if "fluctuation" in windows:
        w = scenario.window("fluctuation")
        thd_w = scenario.window("thd") if "thd" in windows else (w[0], w[0] + 0.05)
        out.update(steady_metrics(
            t_s=run.t_s, motor_speed_rad_s=run.velocity[:, 0],
            wheel_speed_motor_side_rad_s=run.velocity[:, 5] * kinematic_ratio,
            t_full_s=run.t_full_s, half_shaft_full_nm=run.torque_full[:, 2],
            i_a_full_a=run.i_abc_full[:, 0], full_dt_s=run.batch_dt_s,
            omega_e_rad_s=run.velocity[:, 0] * params.motor.pole_pairs,
            window=w, thd_window=thd_w, te_full_nm=run.torque_full[:, 0]))
    events = getattr(scenario, "events", {}) or {}
    if "load_step" in events:
        fw = scenario.window("final") if "final" in windows else (run.t_s[-1] - 0.6, run.t_s[-1])
        out.update(reversal_metrics(
            t_s=run.t_s, motor_speed_rad_s=run.velocity[:, 0], half_shaft_nm=run.effort[:, 5],
            vehicle_speed_kmh=run.vehicle_speed_kmh, speed_ref_rad_s=run.speed_ref_rad_s,
            t_event_s=float(events["load_step"]), final_window=fw))
    return out

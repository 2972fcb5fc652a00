"""Plots of closed-loop runs like the paper's Figures 17 and 18, and the phase-current spectrum.

Inputs are :class:`~ieds_controller.simulate.SimRun`-like objects (arrays), so the demo report
can plot runs rebuilt from bags with the same code.
"""
from __future__ import annotations

from collections.abc import Mapping
from pathlib import Path
from typing import Any

import numpy as np

COLOURS = {"none": "tab:red", "pd": "tab:orange", "hci": "tab:green", "pd-hci": "tab:blue"}
RPM = 30.0 / np.pi


def _plt():
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def _mask(t: np.ndarray, w: tuple[float, float]) -> np.ndarray:
    return (t >= w[0]) & (t <= w[1])


def plot_steady(runs: Mapping[str, Any], path: Path, window: tuple[float, float] = (2.0, 2.5),
                thd_window: tuple[float, float] = (2.0, 2.05)) -> Path:
    """Figure 17: half-shaft torque, motor speed (2.0-2.5 s) and phase currents (2.0-2.05 s)."""
    plt = _plt()
    modes = list(runs)
    fig, ax = plt.subplots(3, len(modes), figsize=(4.2 * len(modes), 8.5), squeeze=False)
    for j, m in enumerate(modes):
        r = runs[m]
        tf = r.t_full_s
        mf = _mask(tf, window)
        ax[0, j].plot(tf[mf], r.torque_full[mf, 2], color=COLOURS.get(m, "k"), lw=0.6)
        ax[0, j].set_title(f"{m}: half-shaft torque")
        ax[0, j].set_ylabel("N·m")
        ml = _mask(r.t_s, window)
        ax[1, j].plot(r.t_s[ml], r.velocity[ml, 0] * RPM, color=COLOURS.get(m, "k"), lw=0.8)
        ax[1, j].set_title(f"{m}: motor speed (1 kHz)")
        ax[1, j].set_ylabel("rpm")
        mc = _mask(tf, thd_window)
        for k, name in enumerate(("i_a", "i_b", "i_c")):
            ax[2, j].plot(tf[mc], r.i_abc_full[mc, k], lw=0.7, label=name)
        ax[2, j].set_title(f"{m}: phase currents")
        ax[2, j].set_ylabel("A")
        ax[2, j].set_xlabel("t [s]")
        ax[2, j].legend(loc="upper right", fontsize=7)
    for a in ax.flat:
        a.grid(alpha=0.3)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def plot_transient(runs: Mapping[str, Any], path: Path) -> Path:
    """Figure 18: vehicle speed, motor speed, vehicle acceleration, half-shaft torque."""
    from ieds_controller.paper_results import vehicle_acceleration

    plt = _plt()
    fig, ax = plt.subplots(4, 1, figsize=(9, 11), sharex=True)
    for m, r in runs.items():
        c = COLOURS.get(m, "k")
        ax[0].plot(r.t_s, r.vehicle_speed_kmh, color=c, lw=1.0, label=m)
        ax[1].plot(r.t_s, r.velocity[:, 0] * RPM, color=c, lw=0.8, label=m)
        ax[2].plot(r.t_s, vehicle_acceleration(r.t_s, r.vehicle_speed_kmh), color=c, lw=0.8,
                   label=m)
        ax[3].plot(r.t_s, r.effort[:, 5], color=c, lw=0.8, label=m)
    for a, (title, unit) in zip(ax, (("(a) vehicle speed", "km/h"), ("(b) motor speed", "rpm"),
                                     ("(c) vehicle acceleration", "m/s²"),
                                     ("(d) half-shaft torque", "N·m"))):
        a.set_title(title)
        a.set_ylabel(unit)
        a.grid(alpha=0.3)
        a.legend(loc="best", fontsize=8)
    ax[-1].set_xlabel("t [s]")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def plot_spectrum(runs: Mapping[str, Any], path: Path, window: tuple[float, float] = (2.0, 2.05),
                  f1_hz: float = 200.0) -> Path:
    """i_a amplitude spectrum in % of the fundamental over whole periods, orders 1-20."""
    plt = _plt()
    fig, ax = plt.subplots(figsize=(9, 4.5))
    width = 0.8 / max(1, len(runs))
    for j, (m, r) in enumerate(runs.items()):
        tf = r.t_full_s
        x = r.i_abc_full[_mask(tf, window), 0]
        n = int(round(int(len(x) * r.batch_dt_s * f1_hz) / (f1_hz * r.batch_dt_s)))
        x = x[:n]
        spec = np.abs(np.fft.rfft(x)) / len(x) * 2
        df = 1.0 / (len(x) * r.batch_dt_s)
        orders = np.arange(1, 21)
        amp = np.array([spec[int(round(h * f1_hz / df))] for h in orders])
        ax.bar(orders[1:] + (j - (len(runs) - 1) / 2) * width, 100 * amp[1:] / amp[0], width,
               color=COLOURS.get(m, "k"), label=m)
    ax.set_xlabel("harmonic order of the fundamental")
    ax.set_ylabel("% of fundamental")
    ax.set_title("i_a spectrum (orders 2-20)")
    ax.set_xticks(np.arange(2, 21))
    ax.grid(alpha=0.3, axis="y")
    ax.legend()
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def write_run_plots(runs: Mapping[str, Any], scenario: Any, out: Path) -> dict[str, Path]:
    """Write the plots that fit the scenario into ``out``; returns name -> path."""
    out.mkdir(parents=True, exist_ok=True)
    windows = getattr(scenario, "windows", {}) or {}
    res: dict[str, Path] = {}
    name = scenario.name
    if "fluctuation" in windows:
        w = scenario.window("fluctuation")
        tw = scenario.window("thd") if "thd" in windows else (w[0], w[0] + 0.05)
        res["figure17"] = plot_steady(runs, out / f"{name}_figure17.png", w, tw)
        res["spectrum"] = plot_spectrum(runs, out / f"{name}_spectrum.png", tw)
    res["figure18"] = plot_transient(runs, out / f"{name}_figure18.png")
    return res

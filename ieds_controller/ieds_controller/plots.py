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


_LINE_COLOURS = {"rotation": "tab:orange", "mesh": "tab:green", "electrical": "tab:purple",
                 "mode": "tab:gray"}


def plot_ripple_breakdown(breakdown: Any, path: Path) -> Path:
    """Ripple by source (bars: alone / removed) and labelled half-shaft torque and speed spectra.

    Args:
        breakdown: a :class:`ieds_controller.ripple_sources.RippleBreakdown`.
        path: PNG to write.
    """
    plt = _plt()
    b = breakdown
    names = list(b.alone)
    fig = plt.figure(figsize=(13, 10))
    gs = fig.add_gridspec(3, 2, height_ratios=[1.0, 1.0, 1.0])
    for col, (key, label) in enumerate((("torque_fluctuation_pct", "half-shaft torque fluct. [%]"),
                                        ("speed_fluctuation_pct", "motor speed fluct. [%]"))):
        ax = fig.add_subplot(gs[0, col])
        y = np.arange(len(names))
        ax.barh(y - 0.2, [b.alone[n][key] for n in names], 0.4, label="source alone",
                color="tab:blue")
        ax.barh(y + 0.2, [b.removed[n][key] for n in names], 0.4, label="source removed",
                color="tab:gray")
        ax.axvline(b.all_sources[key], color="k", ls="--", lw=1, label="all sources")
        ax.axvline(b.none[key], color="tab:red", ls=":", lw=1, label="no source")
        ax.set_yticks(y, names, fontsize=8)
        ax.invert_yaxis()
        ax.set_xlabel(label)
        ax.legend(fontsize=7, loc="lower right")
    for row, key in enumerate(("half_shaft_torque", "motor_speed"), start=1):
        unit = "N·m" if key == "half_shaft_torque" else "rpm"
        ax = fig.add_subplot(gs[row, :])
        f, a = b.spectra[key]
        fmax = float(f[-1])                         # Nyquist of the record
        m = f > 0.5
        ax.loglog(f[m], a[m], lw=0.8, color="k")
        top = float(np.max(a[m])) if np.any(m) else 1.0
        for ln in b.lines:
            # a loop-rate record shows lines above its Nyquist folded back (aliases)
            fs = 2.0 * fmax
            fa = abs(ln.f_hz - round(ln.f_hz / fs) * fs)
            if fa < 0.5:
                continue
            label = ln.label if fa == ln.f_hz else f"{ln.label} (alias)"
            ax.axvline(fa, color=_LINE_COLOURS[ln.kind], lw=0.8, alpha=0.7)
            ax.text(fa, top * 1.3, label, rotation=90, fontsize=7, va="bottom",
                    ha="center", color=_LINE_COLOURS[ln.kind])
        ax.set_ylim(top * 1e-4, top * 30)
        ax.set_xlim(0.8, min(fmax, 2000.0))
        ax.set_xlabel("frequency [Hz]")
        ax.set_ylabel(f"amplitude [{unit}]")
        ax.set_title(f"{key.replace('_', ' ')} spectrum (controller {b.mode}; "
                     "orange: rotation orders, green: mesh, purple: 6th electrical, grey: modes)",
                     fontsize=9)
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def plot_ripple_tradeoff(points: Any, path: Path) -> Path:
    """HCI ``ripple`` mode: 6th-order Te cut and THD against the DC bus, with the voltage budget.

    Args:
        points: list of :class:`ieds_controller.ripple_sources.RippleTradeoffPoint`.
        path: PNG to write.
    """
    plt = _plt()
    v = [p.v_dc_v for p in points]
    fig, ax = plt.subplots(1, 2, figsize=(11, 4))
    ax[0].plot(v, [p.te_6th_reduction_pct for p in points], "o-", label="6th-order Te cut")
    ax[0].axhline(80.0, color="tab:gray", ls="--", lw=1, label="80 %")
    ax[0].set_xlabel("DC bus [V]")
    ax[0].set_ylabel("Te 6th order reduction [%]")
    tw = ax[0].twinx()
    tw.plot(v, [p.thd_ripple_pct for p in points], "s-", color="tab:red", label="THD (ripple)")
    tw.set_ylabel("i_a THD, ripple mode [%]", color="tab:red")
    ax[0].legend(loc="lower right", fontsize=8)
    ax[1].plot(v, [p.headroom_v for p in points], "o-", label="headroom above the fundamental")
    ax[1].plot(v, [p.required_v for p in points], "s-", label="needed by the references")
    ax[1].set_xlabel("DC bus [V]")
    ax[1].set_ylabel("harmonic voltage |u5| + |u7| [V]")
    ax[1].legend(fontsize=8)
    fig.suptitle("HCI ripple mode at 3000 rpm / 40 N·m: what limits the cancellation", fontsize=10)
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path

"""Per-case plots of a campaign: the signals a case's criteria look at, with the limits drawn.

One PNG per case (``<case>.png``), one panel per signal and window:

- a **metric** limit is drawn on the signal the metric is computed from, over the metric's
  window: a fluctuation limit ``(max - min)/mean <= L`` as the envelope ``mid +- L mean / 2``
  the signal must stay inside, a peak-to-peak limit as ``mid +- L / 2``, a minimum or maximum
  after the load step as a horizontal line, a settling time as a vertical line at
  ``t_step + L``; a THD or harmonic limit on the phase current (``i_a``) over the THD window,
  stated in the panel's title;
- a **signal window** as its box (``from_s..to_s`` x ``min..max``);
- a **reference** comparison as the Figure-20-like overlay of ``ieds compare``
  (``<case>_reference.png``).
"""
from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from ieds_tools.campaign.spec import SIGNALS, Case

RPM_PER_RAD_S = 30.0 / np.pi
#: Metric key -> (panel signal, window kind): ``steady`` (the fluctuation / THD window) or
#: ``transient`` (the whole run, with the load step marked).
_PANELS: tuple[tuple[tuple[str, ...], str, str], ...] = (
    (("thd_pct", "harmonic_", "fundamental_a", "f1_hz"), "phase current i_a [A]", "thd"),
    (("torque_", "half_shaft_torque_", "settling_time_torque_s", "settling_band_torque_nm",
      "peak_half_shaft_torque_nm"), "half-shaft torque [N·m]", ""),
    (("half_shaft_speed_",), "half-shaft speed, motor side [rpm]", "steady"),
    (("speed_", "settling_time_speed_s", "settling_band_speed_rpm"),
     "motor speed [rpm]", ""),
    (("te_",), "motor torque Te [N·m]", "steady"),
    (("accel_",), "vehicle acceleration [m/s²]", "transient"),
)
_TRANSIENT_KEYS = ("settling_", "half_shaft_torque_min", "half_shaft_torque_max", "peak_",
                   "speed_min", "speed_max", "speed_oscillation", "accel_")


def _panel_of(key: str) -> tuple[str, str]:
    for prefixes, label, kind in _PANELS:
        if any(key.startswith(p) for p in prefixes):
            if not kind:
                kind = "transient" if key.startswith(_TRANSIENT_KEYS) else "steady"
            return label, kind
    return key, "steady"


def _series(run: Any, label: str, kind: str, scenario: Any, params: Any
            ) -> tuple[np.ndarray, np.ndarray, tuple[float, float] | None]:
    """(t, values, window) of a panel's signal from the rebuilt run."""
    windows = getattr(scenario, "windows", {}) or {}
    steady = scenario.window("fluctuation") if "fluctuation" in windows else None
    thd = scenario.window("thd") if "thd" in windows else (
        (steady[0], steady[0] + 0.05) if steady else None)
    t, tf = run.t_s, run.t_full_s
    if label.startswith("phase current"):
        return tf, run.i_abc_full[:, 0], thd
    if label.startswith("half-shaft torque"):
        return (tf, run.torque_full[:, 2], steady) if kind == "steady" else (
            t, run.effort[:, 5], None)
    if label.startswith("half-shaft speed"):
        return t, run.velocity[:, 5] * params.kinematic_ratio * RPM_PER_RAD_S, steady
    if label.startswith("motor speed"):
        return t, run.velocity[:, 0] * RPM_PER_RAD_S, steady if kind == "steady" else None
    if label.startswith("motor torque"):
        return tf, run.torque_full[:, 0], steady
    if label.startswith("vehicle acceleration"):
        from ieds_controller.paper_results import vehicle_acceleration

        return t, vehicle_acceleration(t, run.vehicle_speed_kmh), None
    raise KeyError(label)


def _draw_metric(ax: Any, c: Any, t: np.ndarray, v: np.ndarray, scenario: Any) -> None:
    """One metric limit on its panel (module docstring)."""
    key, lim = c.name, c.limit
    colour = "tab:green" if c.passed else "tab:red"
    style = {"color": colour, "ls": "--", "lw": 1.2}
    if v.size == 0:
        return
    mid, mean = 0.5 * (float(v.max()) + float(v.min())), float(np.mean(v))
    events = getattr(scenario, "events", {}) or {}
    t_step = float(events.get("load_step", t[0]))
    if key.endswith("_fluctuation_pct") or key == "te_ripple_pct":
        half = 0.5 * lim / 100.0 * abs(mean)
        ax.axhline(mid + half, **style, label=f"{c.bound} {c.limit_source}")
        ax.axhline(mid - half, **style)
    elif key.endswith(("_pp_nm", "_pp_rpm")):
        ax.axhline(mid + 0.5 * lim, **style, label=f"{c.bound} {c.limit_source}")
        ax.axhline(mid - 0.5 * lim, **style)
    elif key.startswith("settling_time"):
        ax.axvline(t_step + lim, **style, label=f"{c.bound} settling {c.limit_source}")
        ax.axvline(t_step, color="0.5", lw=0.8, ls=":")
    elif key.startswith(("half_shaft_torque_", "speed_min", "speed_max", "accel_",
                         "torque_mean", "speed_mean")):
        ax.axhline(lim, **style, label=f"{c.bound} {c.limit_source}")
    elif key.startswith("peak_"):
        ax.axhline(lim, **style, label=f"|peak| {c.bound} {c.limit_source}")
        ax.axhline(-lim, **style)


def write_case_plots(case: Case, checks: Sequence[Any], out_dir: Path, run: Any = None,
                     signals: Any = None, compare: Any = None) -> list[Path]:
    """Write the plots of ``case`` (module docstring) into ``out_dir``; returns the paths."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from ieds_controller.scenarios import load_scenario
    from ieds_plant.params import load_params

    out_dir.mkdir(parents=True, exist_ok=True)
    scenario = load_scenario(case.scenario)
    params = load_params(case.parameter_set, warn=False)
    panels: dict[tuple[str, str, str], list[Any]] = {}
    for c in checks:
        if c.kind == "metric" and run is not None:
            label, wkind = _panel_of(c.name)
            panels.setdefault(("metric", label, wkind), []).append(c)
        elif c.kind == "signal" and signals is not None:
            panels.setdefault(("signal", c.name.split(" ")[0], ""), []).append(c)
    paths: list[Path] = []
    if panels:
        fig, axes = plt.subplots(len(panels), 1, figsize=(9, 2.8 * len(panels) + 0.6),
                                 squeeze=False)
        for ax, ((kind, label, wkind), cs) in zip(axes[:, 0], panels.items()):
            if kind == "metric":
                t, v, win = _series(run, label, wkind, scenario, params)
                m = np.ones(t.shape, bool) if win is None else (t >= win[0]) & (t <= win[1])
                ax.plot(t[m], v[m], lw=0.7, color="tab:blue")
                for c in cs:
                    _draw_metric(ax, c, t[m], v[m], scenario)
                ax.set_ylabel(label, fontsize=8)
            else:
                attr, unit = SIGNALS[label]
                s = getattr(signals, attr)
                ax.plot(s.t, s.v, lw=0.7, color="tab:blue")
                w = next(x for x in case.signals if x.signal == label)
                for c in cs:
                    colour = "tab:green" if c.passed else "tab:red"
                    ax.hlines(c.limit, w.from_s, w.to_s, colors=colour, linestyles="--",
                              label=f"{c.bound} {c.limit:g}")
                ax.axvspan(w.from_s, w.to_s, color="0.9", zorder=0)
                sel = s.window(w.from_s - 0.2 * (w.to_s - w.from_s),
                               w.to_s + 0.2 * (w.to_s - w.from_s))
                if len(sel):
                    ax.set_xlim(float(sel.t[0]), float(sel.t[-1]))
                    lo = min([float(sel.v.min())] + [c.limit for c in cs])
                    hi = max([float(sel.v.max())] + [c.limit for c in cs])
                    pad = 0.1 * (hi - lo or 1.0)
                    ax.set_ylim(lo - pad, hi + pad)
                ax.set_ylabel(f"{label} [{unit}]", fontsize=8)
            ax.set_title("\n".join(("✓ " if c.passed else "✗ ") + c.message() for c in cs),
                         fontsize=7.5, loc="left")
            ax.grid(alpha=0.3)
            if ax.get_legend_handles_labels()[0]:
                ax.legend(loc="best", fontsize=7)
        axes[-1, 0].set_xlabel("time [s]")
        fig.suptitle(f"{case.id}: {case.profile} {case.mode}, {case.controller}, "
                     f"{scenario.name}", fontsize=10)
        fig.tight_layout()
        path = out_dir / f"{case.id}.png"
        fig.savefig(path, dpi=100)
        plt.close(fig)
        paths.append(path)
    if compare is not None:
        from ieds_tools.bags.compare import plot_overlay

        res, sa, sb = compare
        path = out_dir / f"{case.id}_reference.png"
        plot_overlay(sa, sb, res, path, labels=("reference", case.id))
        paths.append(path)
    return paths

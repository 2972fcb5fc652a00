"""PNG plots of the drivetrain analysis (matplotlib, Agg canvas; no pyplot, no display).

* ``campbell.png``: modes as horizontal lines, excitation-order lines f = r n / 60, critical-speed
  markers up to :data:`~ieds_plant.analysis.campbell.MAX_SPEED_RPM`; full range and a
  low-speed zoom.
* ``mode_shapes.png``: the 6 non-zero modes, angles reflected to the motor shaft.
* ``pole_zero.png``: poles and zeros of G(s) from Table 5 and from our reduction.
"""
from __future__ import annotations

from collections.abc import Mapping
from pathlib import Path

import numpy as np
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure

from ieds_plant.analysis.campbell import MAX_SPEED_RPM, ExcitationOrder
from ieds_plant.analysis.modal import DOF_LABELS, TABLE4_HZ, ModalResult
from ieds_plant.analysis.report import AnalysisResult
from ieds_plant.errors import ParameterError
from ieds_plant.reduction import Reduction2Dof

#: File names written by :func:`write_plots`.
PLOT_FILES = {"campbell": "campbell.png", "mode_shapes": "mode_shapes.png",
              "pole_zero": "pole_zero.png"}
_DPI = 130
_COLOURS = ("tab:blue", "tab:red", "tab:green", "tab:purple", "tab:orange", "tab:brown")


def _order_colours(orders: tuple[ExcitationOrder, ...]) -> list[str]:
    """The paper's colours for its orders (11 blue, 34 red), the rest in turn."""
    fixed = {"11": "tab:blue", "34": "tab:red"}
    rest = iter(c for c in _COLOURS if c not in fixed.values())
    return [fixed.get(o.key) or next(rest) for o in orders]


def _new_figure(width_in: float, height_in: float) -> Figure:
    fig = Figure(figsize=(width_in, height_in), layout="constrained")
    FigureCanvasAgg(fig)
    return fig


def plot_campbell(frequencies_hz: np.ndarray, orders: tuple[ExcitationOrder, ...], path: Path,
                  *, max_rpm: float = MAX_SPEED_RPM, title: str = "",
                  zoom_rpm: float = 300.0, zoom_hz: float = 50.0) -> Path:
    """Campbell diagram: full speed range and a low-speed zoom.

    Args:
        frequencies_hz: the natural frequencies, shape (6,) [Hz].
        orders: excitation orders (per motor revolution).
        path: output PNG.
        max_rpm: upper end of the speed axis [rpm]; critical speeds above it are not marked.
        title: figure title.
        zoom_rpm: speed range of the zoom panel [rpm].
        zoom_hz: frequency range of the zoom panel [Hz].

    Returns:
        ``path``.
    """
    if not max_rpm > 0:
        raise ParameterError(f"max_rpm must be positive [rpm], got {max_rpm!r}")
    fn = np.asarray(frequencies_hz, dtype=float)
    fig = _new_figure(13.0, 5.6)
    ax_full, ax_zoom = fig.subplots(1, 2, gridspec_kw={"width_ratios": [1.6, 1.0]})
    panels = ((ax_full, max_rpm, max(1.12 * fn.max(), 1.05 * max(TABLE4_HZ))),
              (ax_zoom, zoom_rpm, zoom_hz))
    for ax, x_max, y_max in panels:
        n = np.linspace(0.0, x_max, 200)
        for j, (f, f_paper) in enumerate(zip(fn, TABLE4_HZ)):
            if f_paper <= y_max:
                ax.axhline(f_paper, color="0.6", lw=0.8, ls=":",
                           label="Table 4 (paper)" if j == 0 else None)
            if f <= y_max:
                ax.axhline(f, color="k", lw=1.0, ls="--",
                           label="natural frequencies (ours)" if j == 0 else None)
            if 0.03 * y_max <= f <= y_max:   # lower ones are labelled in the zoom panel
                ax.annotate(f"f{j + 1} = {f:.1f} Hz", (x_max, f), xytext=(-3, 2),
                            textcoords="offset points", ha="right", va="bottom", fontsize=8)
        for o, colour in zip(orders, _order_colours(orders)):
            ax.plot(n, o.order * n / 60.0, color=colour, lw=1.4,
                    label=f"order {o.key}: {o.label}")
            n_crit = 60.0 * fn / o.order
            sel = (n_crit <= x_max) & (fn <= y_max)
            ax.plot(n_crit[sel], fn[sel], "o", ms=6, mfc="none", mec=colour, mew=1.5)
        ax.set_xlim(0.0, x_max)
        ax.set_ylim(0.0, y_max)
        ax.set_xlabel("motor speed n [rpm]")
        ax.set_ylabel("frequency [Hz]")
        ax.grid(True, alpha=0.3)
    ax_full.set_title("Campbell diagram (o = critical speed n* = 60 fn / r)")
    ax_zoom.set_title(f"low-speed zoom (0-{zoom_rpm:.0f} rpm, 0-{zoom_hz:.0f} Hz)")
    ax_full.legend(loc="upper left", fontsize=8, framealpha=0.9)
    if title:
        fig.suptitle(title)
    fig.savefig(path, dpi=_DPI)
    return path


def plot_mode_shapes(modal: ModalResult, path: Path, *, title: str = "") -> Path:
    """Six subplots, one per non-zero mode: angles reflected to the motor shaft, max |.| = 1.

    Args:
        modal: the modal analysis.
        path: output PNG.
        title: figure title.

    Returns:
        ``path``.
    """
    shapes = modal.shapes_motor_side()
    fig = _new_figure(13.0, 7.5)
    axes = fig.subplots(2, 3, sharey=True).ravel()
    x = np.arange(len(DOF_LABELS))
    for j, ax in enumerate(axes):
        ax.axhline(0.0, color="0.5", lw=0.8)
        ax.plot(x, shapes[:, j], "o-", color=_COLOURS[j], lw=1.6)
        ax.set_title(f"mode {j + 1}: {modal.frequencies_hz[j]:.1f} Hz "
                     f"(Table 4: {TABLE4_HZ[j]:.1f} Hz)", fontsize=10)
        ax.set_xticks(x, DOF_LABELS, rotation=45, ha="right", fontsize=8)
        ax.set_ylim(-1.15, 1.15)
        ax.grid(True, alpha=0.3)
        if j % 3 == 0:
            ax.set_ylabel("angle × ratio to motor [-]")
    fig.suptitle(title or "Mode shapes (angles reflected to the motor shaft, max |.| = 1)")
    fig.savefig(path, dpi=_DPI)
    return path


def plot_pole_zero(reductions: Mapping[str, Reduction2Dof], path: Path, *,
                   title: str = "") -> Path:
    """Pole-zero map of G(s) = wheel acceleration / motor torque for each reduction.

    Args:
        reductions: ``{label: Reduction2Dof}``.
        path: output PNG.
        title: figure title.

    Returns:
        ``path``.
    """
    fig = _new_figure(12.0, 5.8)
    ax_full, ax_zoom = fig.subplots(1, 2)
    zeros = {k: -r.b0 / r.b1 for k, r in reductions.items()}
    poles = {k: r.poles() for k, r in reductions.items()}
    for ax, zoom in ((ax_full, False), (ax_zoom, True)):
        for (label, red), colour in zip(reductions.items(), _COLOURS):
            pr = np.array([p.real for p in poles[label]])
            pi = np.array([p.imag for p in poles[label]])
            ax.plot(pr, pi, "x", ms=10, mew=2, color=colour,
                    label=None if zoom else f"{label}: poles {pr[0]:.2f} ± {abs(pi[0]):.1f}j, "
                                            f"ξ = {red.xi:.4f}, ωn = {red.wn:.1f} rad/s")
            if not zoom:
                ax.plot([zeros[label]], [0.0], "o", ms=9, mfc="none", mew=2, color=colour,
                        label=f"{label}: zero {zeros[label]:.0f}")
        ax.axhline(0.0, color="0.5", lw=0.8)
        ax.axvline(0.0, color="0.5", lw=0.8)
        ax.set_xlabel("Re s [1/s]")
        ax.set_ylabel("Im s [rad/s]")
        ax.grid(True, alpha=0.3)
    w_max = max(abs(p.imag) for ps in poles.values() for p in ps)
    re_min = min(p.real for ps in poles.values() for p in ps)
    ax_full.set_xlim(1.15 * min(zeros.values()), 0.1 * abs(min(zeros.values())))
    ax_full.set_ylim(-1.3 * w_max, 1.3 * w_max)
    ax_full.set_title("pole-zero map (x pole, o zero)")
    ax_zoom.set_xlim(3.0 * re_min, -0.6 * re_min)
    ax_zoom.set_ylim(-1.2 * w_max, 1.2 * w_max)
    ax_zoom.set_title("zoom on the poles (lightly damped torsional mode)")
    fig.legend(loc="outside lower center", ncols=2, fontsize=9)
    fig.suptitle(title or "G(s) = wheel angular acceleration / motor torque")
    fig.savefig(path, dpi=_DPI)
    return path


def write_plots(result: AnalysisResult, out_dir: str | Path) -> dict[str, Path]:
    """Write the three PNGs of an analysis into ``out_dir`` (created).

    Returns:
        ``{"campbell": path, "mode_shapes": path, "pole_zero": path}``.
    """
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    name = result.params.name
    s1, s2 = result.params.stage1.stiffness_scale, result.params.stage2.stiffness_scale
    scales = f"mesh stiffness_scale {s1:.4g} / {s2:.4g}" + (" (ISO)" if s1 == s2 == 1 else "")
    paths = {
        "campbell": plot_campbell(result.modal.frequencies_hz, result.orders,
                                  out / PLOT_FILES["campbell"],
                                  title=f"Campbell diagram, set '{name}' ({scales})"),
        "mode_shapes": plot_mode_shapes(
            result.modal, out / PLOT_FILES["mode_shapes"],
            title=f"Mode shapes, set '{name}' ({scales}); angles reflected to the motor shaft, "
                  "max |.| = 1"),
        "pole_zero": plot_pole_zero(
            {"Table 5": result.reduction_table5,
             f"ours (Table 2, eq. 22-23, Ime = {result.reduction.Ime:.4f})": result.reduction},
            out / PLOT_FILES["pole_zero"],
            title="Pole-zero map of G(s) = wheel angular acceleration / motor torque"),
    }
    return paths

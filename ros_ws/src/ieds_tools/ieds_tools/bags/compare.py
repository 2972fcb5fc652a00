"""Compare two bags with the paper's Section 4.2 procedure (and the Section 4.1 metrics of each).

Procedure (``A`` is the reference, e.g. the simulation; ``B`` the other run, e.g. the bench):

1. **Signals** of each bag on its own time base (:mod:`ieds_tools.bags.signals`): vehicle
   speed [km/h], motor speed [rpm], vehicle acceleration [m/s^2], half-shaft torque [N*m].
2. **Alignment** (``align="speed-command"``, default): in each bag, the start of the speed
   command is the first time the speed reference (``/ieds/command/speed_reference`` x) leaves its
   initial value by more than a threshold (default 1 % of the range of A's reference;
   the crossing is interpolated linearly between the two samples around it; B uses A's
   threshold, so both bags are cut at the same level). B is shifted in time
   so its command start falls on A's: ``delay_s = t_cmd(B) - t_cmd(A)``. ``align="load-step"``
   does the same with the scenario load torque (speed_reference y), for runs at constant speed;
   ``align="none"`` keeps the stamps.
3. **Offset removal** of the torque sensor (``remove_offset=("half_shaft_torque",)``): the mean of
   B - A over a steady window is subtracted from B. Default window: the standstill before the
   command, ``[start of overlap, t_cmd - 10 ms]``, if it holds at least 100 samples; otherwise the
   last 20 % of the overlap (steady state at the end). ``offset_window`` sets it explicitly (A's
   time axis). Any of the four signals may be listed.
4. **Resampling**: B is linearly interpolated onto A's sample times within the overlap of the two
   (and within ``window`` if given).
5. **Errors** (:func:`ieds_controller.metrics.error_metrics`): MAE, RMSE, maximum absolute
   error and R² (about A's mean) per signal.

Section 4.1 metrics of each bag over ``metrics_window`` (default the paper's 2.0-2.5 s if both
bags cover it, else the last 0.5 s of the overlap; on A's time axis, B shifted): half-shaft torque
and motor speed fluctuation rates ``(max - min)/mean`` (from the full-rate torque batch when the
bag has one, else from joint_states: ``source`` says which), and the THD of i_a from the
phase-current batch over ``thd_window`` (default the first 50 ms of the metrics window; fundamental
from omega_e of harmonic_current, else from the spectrum).

Memory: the signals of both bags (float64 at the loop rate: ~40 MB per 10-min 1 kHz bag) and the
batch samples of the windows only.
"""
from __future__ import annotations

import math
import os
from dataclasses import dataclass, field

import numpy as np

from ieds_tools.bags import topics as T
from ieds_tools.bags.reader import BagReader
from ieds_tools.bags.signals import (
    R_TYRE_M,
    BagSignals,
    Series,
    extract_signals,
    extract_waveforms,
)
from ieds_tools.errors import BagError

__all__ = [
    "PAPER_SECTION_4_2",
    "SIGNALS",
    "CompareOptions",
    "CompareResult",
    "command_start",
    "compare_bags",
    "compare_signals",
    "section41_metrics",
]

SIGNALS = ("vehicle_speed", "motor_speed", "acceleration", "half_shaft_torque")
UNITS = {
    "vehicle_speed": "km/h",
    "motor_speed": "rpm",
    "acceleration": "m/s^2",
    "half_shaft_torque": "N*m",
}

# Mo et al., Processes 2026, 14(12), 1929, Section 4.2: simulation vs experiment after aligning on
# the start of the speed command and removing the torque sensor's offset (MAE, RMSE, maximum
# error in the signal's unit; R^2).
PAPER_SECTION_4_2: dict[str, dict[str, float]] = {
    "vehicle_speed": {"mae": 0.0574, "rmse": 0.0791, "max_error": 0.2804, "r2": 0.9990},
    "motor_speed": {"mae": 0.6197, "rmse": 0.9410, "max_error": 2.8391, "r2": 0.9982},
    "acceleration": {"mae": 0.0120, "rmse": 0.0147, "max_error": 0.0484, "r2": 0.9997},
    "half_shaft_torque": {"mae": 4.9560, "rmse": 6.2570, "max_error": 15.8336, "r2": 0.9997},
}

OFFSET_ALIASES = {
    "torque": "half_shaft_torque",
    "half_shaft_torque": "half_shaft_torque",
    "speed": "motor_speed",
    "motor_speed": "motor_speed",
    "vehicle_speed": "vehicle_speed",
    "acceleration": "acceleration",
}
PAPER_METRICS_WINDOW = (2.0, 2.5)
THD_WINDOW_S = 0.05


@dataclass
class CompareOptions:
    """Options of :func:`compare_bags` (module docstring for the procedure)."""

    align: str = "speed-command"  # "speed-command" | "load-step" | "none"
    align_threshold: float | None = None  # in the reference's unit; default 1 % of its range
    remove_offset: tuple[str, ...] = ()  # e.g. ("half_shaft_torque",) or ("torque",)
    offset_window: tuple[float, float] | None = None  # A's time axis [s]
    window: tuple[float, float] | None = None  # comparison window, A's time axis [s]
    metrics_window: tuple[float, float] | None = None  # Section 4.1 window, A's axis [s]
    thd_window: tuple[float, float] | None = None
    r_tyre: float = R_TYRE_M
    accel_window_s: float = 0.02
    recover: bool = False
    pole_pairs: int | None = None  # f1 = Pn * omega_m / 2pi when omega_e is not recorded
    thd_n_max: int = 40

    def offset_signals(self) -> tuple[str, ...]:
        out = []
        for name in self.remove_offset:
            if name in ("none", ""):
                continue
            if name == "all":
                return SIGNALS
            if name not in OFFSET_ALIASES:
                raise BagError(
                    f"--remove-offset {name!r}: choose from {', '.join(sorted(OFFSET_ALIASES))}, "
                    "all, none"
                )
            out.append(OFFSET_ALIASES[name])
        return tuple(dict.fromkeys(out))


@dataclass
class CompareResult:
    """Outcome of a comparison; :meth:`as_dict` is the ``--json`` object."""

    a: str
    b: str
    signals: dict[str, dict[str, float]]
    align: dict[str, object]
    offsets: dict[str, dict[str, object]]
    window: tuple[float, float]
    n_points: int
    metrics: dict[str, dict[str, object]] = field(default_factory=dict)
    health: dict[str, object] = field(default_factory=dict)
    options: dict[str, object] = field(default_factory=dict)

    def as_dict(self) -> dict[str, object]:
        return {
            "a": self.a,
            "b": self.b,
            "signals": self.signals,
            "paper_section_4_2": PAPER_SECTION_4_2,
            "align": self.align,
            "offsets": self.offsets,
            "window": list(self.window),
            "n_points": self.n_points,
            "metrics": self.metrics,
            "health": self.health,
            "options": self.options,
        }


def command_start(ref: Series, threshold: float | None = None) -> tuple[float, float]:
    """``(t, threshold)``: first time ``ref`` leaves its initial value by more than the
    threshold (default 1 % of its range), interpolated between the samples around the crossing."""
    v = ref.v
    if v.size < 2:
        raise BagError(f"{ref.name}: {v.size} sample(s), cannot find where the command starts")
    v0 = float(v[0])
    rng = float(v.max() - v.min())
    thr = 0.01 * rng if threshold is None else float(threshold)
    if not thr > 0:
        raise BagError(
            f"{ref.name} never changes (stays at {v0:.6g} {ref.unit}): no command start to align "
            "on; use align='none' (--align none) or 'load-step'"
        )
    out = np.abs(v - v0) > thr
    if not out.any():
        raise BagError(
            f"{ref.name} never leaves {v0:.6g} {ref.unit} by more than {thr:.6g}: "
            "no command start to align on"
        )
    i = int(np.argmax(out))
    d0, d1 = abs(v[i - 1] - v0), abs(v[i] - v0)
    frac = (thr - d0) / (d1 - d0) if d1 != d0 else 1.0
    t = float(ref.t[i - 1] + np.clip(frac, 0.0, 1.0) * (ref.t[i] - ref.t[i - 1]))
    return t, thr


def _align_reference(sig: BagSignals, mode: str) -> Series:
    s = sig.speed_reference if mode == "speed-command" else sig.load_reference
    if s is None or len(s) == 0:
        raise BagError(
            f"bag {sig.path} lacks {T.SPEED_REFERENCE}: cannot align on the "
            f"{'speed command' if mode == 'speed-command' else 'load step'}; use --align none"
        )
    return s


def _default_metrics_window(lo: float, hi: float) -> tuple[float, float]:
    p0, p1 = PAPER_METRICS_WINDOW
    if lo <= p0 and hi >= p1:
        return p0, p1
    return max(lo, hi - 0.5), hi


def compare_signals(
    sa: BagSignals, sb: BagSignals, options: CompareOptions | None = None
) -> CompareResult:
    """Steps 2-5 of the procedure on already extracted signals (no Section 4.1 metrics)."""
    o = options or CompareOptions()
    align: dict[str, object] = {"mode": o.align}
    shift = 0.0
    t_cmd_a = None
    if o.align in ("speed-command", "load-step"):
        ra, rb = _align_reference(sa, o.align), _align_reference(sb, o.align)
        # one threshold for both bags (from A's range unless given): the same crossing is found
        t_cmd_a, thr = command_start(ra, o.align_threshold)
        t_cmd_b, _ = command_start(rb, thr)
        shift = t_cmd_a - t_cmd_b
        align.update(
            t_start_a=t_cmd_a, t_start_b=t_cmd_b, delay_s=t_cmd_b - t_cmd_a,
            threshold=thr, unit=ra.unit,
        )
    elif o.align != "none":
        raise BagError(f"align must be speed-command, load-step or none, got {o.align!r}")
    else:
        align.update(delay_s=0.0)
    align["shift_b_s"] = shift

    ta = sa.motor_speed.t
    tb = sb.motor_speed.t + shift
    lo, hi = max(ta[0], tb[0]), min(ta[-1], tb[-1])
    if o.window is not None:
        lo, hi = max(lo, o.window[0]), min(hi, o.window[1])
    if not hi > lo:
        raise BagError(
            f"A ({ta[0]:.6g}..{ta[-1]:.6g} s) and B shifted by {shift:+.6g} s "
            f"({tb[0]:.6g}..{tb[-1]:.6g} s) do not overlap"
            + (f" within the window {o.window[0]}..{o.window[1]} s" if o.window else "")
        )
    eps = 1e-9  # 1 ns, the stamp resolution: B shifted by a float is not "outside" by 1e-16 s
    mask = (ta >= lo - eps) & (ta <= hi + eps)
    t = ta[mask]
    if t.size < 2:
        raise BagError(f"only {t.size} common sample(s) in {lo:.6g}..{hi:.6g} s")
    lo, hi = float(t[0]), float(t[-1])  # the common span, on A's samples

    offsets: dict[str, dict[str, object]] = {}
    off_sigs = o.offset_signals()
    if off_sigs:
        if o.offset_window is not None:
            w0, w1 = o.offset_window
            why = "given"
        elif t_cmd_a is not None and np.count_nonzero((t >= lo) & (t <= t_cmd_a - 0.01)) >= 100:
            w0, w1 = lo, t_cmd_a - 0.01
            why = "standstill before the command"
        else:
            w0, w1 = hi - 0.2 * (hi - lo), hi
            why = "last 20 % of the overlap"
        wmask = (t >= w0) & (t <= w1)
        if not wmask.any():
            raise BagError(f"offset window {w0:.6g}..{w1:.6g} s holds no common sample")
    from ieds_controller.metrics import error_metrics

    results: dict[str, dict[str, float]] = {}
    for name in SIGNALS:
        a = sa.get(name)
        b = sb.get(name)
        ya = a.v[mask]
        yb = np.interp(t, b.t + shift, b.v)
        if name in off_sigs:
            d = float(np.mean(yb[wmask] - ya[wmask]))
            yb = yb - d
            offsets[name] = {"offset": d, "window": [float(w0), float(w1)], "why": why,
                             "unit": UNITS[name]}
        m = error_metrics(ya, yb)
        results[name] = {**m.as_dict(), "unit": UNITS[name]}
    return CompareResult(
        a=sa.path, b=sb.path, signals=results, align=align, offsets=offsets,
        window=(float(lo), float(hi)), n_points=int(t.size),
    )


def section41_metrics(
    reader: BagReader,
    sig: BagSignals,
    window: tuple[float, float],
    thd_window: tuple[float, float],
    shift_s: float = 0.0,
    *,
    pole_pairs: int | None = None,
    n_max: int = 40,
) -> dict[str, object]:
    """Section 4.1 metrics of one bag over ``window`` (A's axis; this bag shifted by
    ``shift_s``): fluctuation rates of half-shaft torque and motor speed, THD of i_a."""
    from ieds_controller.errors import MetricsError
    from ieds_controller.metrics import estimate_fundamental, fluctuation, thd

    w0, w1 = window[0] - shift_s, window[1] - shift_s  # this bag's own axis
    out: dict[str, object] = {"window": [float(window[0]), float(window[1])]}
    torque = speed = None
    source = "joint_states"
    if T.TORQUE_BATCH in reader.topics and reader.topics[T.TORQUE_BATCH].count:
        try:
            wf = extract_waveforms(reader, T.TORQUE_BATCH, w0, w1, t0_ns=sig.t0_ns)
            torque = wf["half_shaft"].v
            source = T.TORQUE_BATCH
        except BagError:
            torque = speed = None
    if torque is None:
        torque = sig.half_shaft_torque.window(w0, w1).v
    # motor speed at the loop rate (period means), as ieds_controller.paper_results defines it
    speed = sig.motor_speed.window(w0, w1).v
    for key, x, unit, src in (("half_shaft_torque", torque, "N*m", source),
                              ("motor_speed", speed, "rpm", T.JOINT_STATES)):
        try:
            f = fluctuation(x)
            out[key] = {
                "fluctuation_pct": f.rate_pct, "peak_to_peak": f.peak_to_peak, "mean": f.mean,
                "unit": unit, "source": src, "n": f.n,
            }
        except MetricsError as exc:
            out[key] = {"error": str(exc), "source": src}
    if T.CURRENT_ABC_BATCH in reader.topics and reader.topics[T.CURRENT_ABC_BATCH].count:
        h0, h1 = thd_window[0] - shift_s, thd_window[1] - shift_s
        try:
            wf = extract_waveforms(reader, T.CURRENT_ABC_BATCH, h0, h1, t0_ns=sig.t0_ns,
                                   channels=["i_a"])
            ia = wf["i_a"]
            f1, f1_source = None, ""
            if sig.omega_e is not None and len(sig.omega_e.window(h0, h1)):
                f1 = float(np.mean(sig.omega_e.window(h0, h1).v)) / (2 * math.pi)
                f1_source = "omega_e"
            elif pole_pairs:
                f1 = pole_pairs * float(np.mean(sig.motor_speed.window(h0, h1).v)) / 60.0
                f1_source = "pole_pairs x motor speed"
            if not f1 or f1 <= 0:
                f1 = estimate_fundamental(ia.v, ia.dt_s)
                f1_source = "spectrum peak"
            r = thd(ia.v, ia.dt_s, abs(f1), n_max)
            out["thd_ia"] = {
                "thd_pct": r.thd_pct, "h5_pct": r.harmonic_pct(5), "h7_pct": r.harmonic_pct(7),
                "fundamental_amp": r.fundamental_amp, "f1_hz": r.f1_hz, "f1_source": f1_source,
                "periods": r.n_periods, "window": [float(thd_window[0]), float(thd_window[1])],
                "gaps": ia.gaps,
            }
        except (BagError, MetricsError) as exc:
            out["thd_ia"] = {"error": str(exc)}
    else:
        out["thd_ia"] = {"error": f"bag has no {T.CURRENT_ABC_BATCH}"}
    return out


def compare_bags(
    a: str | os.PathLike[str],
    b: str | os.PathLike[str],
    options: CompareOptions | None = None,
    *,
    metrics: bool = True,
) -> tuple[CompareResult, BagSignals, BagSignals]:
    """The whole procedure on two bags. Returns ``(result, signals_a, signals_b)`` (the signals
    for plots). Missing topics raise MissingTopicError; incomplete bags BagTruncatedError unless
    ``options.recover``."""
    o = options or CompareOptions()
    with BagReader(a, recover=o.recover) as ra, BagReader(b, recover=o.recover) as rb:
        sa = extract_signals(ra, r_tyre=o.r_tyre, accel_window_s=o.accel_window_s)
        sb = extract_signals(rb, r_tyre=o.r_tyre, accel_window_s=o.accel_window_s)
        res = compare_signals(sa, sb, o)
        shift = float(res.align["shift_b_s"])
        if metrics:
            ta, tb = sa.span_s, sb.span_s
            lo, hi = max(ta[0], tb[0] + shift), min(ta[1], tb[1] + shift)
            mw = o.metrics_window or _default_metrics_window(lo, hi)
            tw = o.thd_window or (mw[0], min(mw[1], mw[0] + THD_WINDOW_S))
            res.metrics = {
                "a": section41_metrics(ra, sa, mw, tw, 0.0, pole_pairs=o.pole_pairs,
                                       n_max=o.thd_n_max),
                "b": section41_metrics(rb, sb, mw, tw, shift, pole_pairs=o.pole_pairs,
                                       n_max=o.thd_n_max),
            }
        for key, r in (("a", ra), ("b", rb)):
            res.health[key] = {
                "complete": r.complete,
                "recovered_copy": r.recovered,
                "messages": r.message_count,
                "duration_s": r.duration_s,
                **({"lost": r.health.describe()} if r.health and not r.health.complete else {}),
            }
    res.options = {
        "align": o.align, "align_threshold": o.align_threshold,
        "remove_offset": list(o.offset_signals()), "offset_window": o.offset_window,
        "window": o.window, "r_tyre": o.r_tyre, "accel_window_s": o.accel_window_s,
    }
    return res, sa, sb


def plot_overlay(
    sa: BagSignals, sb: BagSignals, res: CompareResult, path: str | os.PathLike[str],
    labels: tuple[str, str] = ("A", "B"), max_points: int = 20000,
) -> None:
    """Four panels like the paper's Figure 20: A vs B (aligned, offsets removed) as PNG."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    shift = float(res.align.get("shift_b_s", 0.0))
    lo, hi = res.window
    fig, axes = plt.subplots(4, 1, figsize=(9, 10), sharex=True)
    titles = {
        "vehicle_speed": "vehicle speed [km/h]",
        "motor_speed": "motor speed [rpm]",
        "acceleration": "vehicle acceleration [m/s$^2$]",
        "half_shaft_torque": "half-shaft torque [N·m]",
    }
    for ax, name in zip(axes, SIGNALS):
        a = sa.get(name).window(lo, hi)
        b = sb.get(name).shifted(shift).window(lo, hi)
        off = float(res.offsets.get(name, {}).get("offset", 0.0))
        for s, lab, style in ((a, labels[0], "-"), (b, labels[1], "--")):
            t, v = _decimate(s.t, s.v - (off if s is b else 0.0), max_points)
            ax.plot(t, v, style, lw=0.8, label=lab)
        m = res.signals[name]
        ax.set_ylabel(titles[name])
        ax.set_title(
            f"MAE {m['mae']:.4g}  RMSE {m['rmse']:.4g}  max {m['max_error']:.4g}  "
            f"R² {m['r2']:.4f}", fontsize=9,
        )
        ax.grid(True, alpha=0.3)
        ax.legend(loc="best", fontsize=8)
    axes[-1].set_xlabel("time [s] (A's axis; B aligned)")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def _decimate(t: np.ndarray, v: np.ndarray, n: int) -> tuple[np.ndarray, np.ndarray]:
    """Min/max envelope decimation to about ``n`` points (keeps ripple peaks visible)."""
    if t.size <= n:
        return t, v
    k = int(math.ceil(t.size / (n / 2)))
    m = (t.size // k) * k
    tv = t[:m].reshape(-1, k)
    vv = v[:m].reshape(-1, k)
    imin, imax = vv.argmin(axis=1), vv.argmax(axis=1)
    rows = np.arange(vv.shape[0])
    first = np.minimum(imin, imax)
    second = np.maximum(imin, imax)
    tt = np.column_stack([tv[rows, first], tv[rows, second]]).reshape(-1)
    vo = np.column_stack([vv[rows, first], vv[rows, second]]).reshape(-1)
    return tt, vo

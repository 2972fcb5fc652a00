"""The calibration's coverage study: ``ieds calibrate --self-test N`` (docs/calibration.md).

N benches from the bench emulator, each with deviations drawn from :class:`DeviationRanges`
(rotor, wheel and vehicle inertia each within +-10 %, half-shaft stiffness +-15 %, torque-sensor
bias +-5 N·m, Gaussian noise on the half-shaft torque 0-2 N·m and on the motor speed
0-0.05 rad/s, feedback latency 0-3 ms continuous, dropped feedback frames 0-1 %; uniform, from
one seed), recorded as ``ieds bench-emulator --reference-bag`` records (the whole CAN path in
lockstep, controller ``none``; :func:`ieds_bench_bridge.emulator.run_closed_loop` with
:class:`~ieds_tools.bags.reference.ReferenceBagWriter`), the deviation keys stripped from the
metadata, then calibrated with ``--fit drivetrain.i_m,drivetrain.k_a`` exactly as a user would
(:func:`ieds_tools.calibrate.calibrate`). Per bench: each fitted value against the truth the
emulator was given, and whether the 95 % interval holds it; over the benches: bias, RMS error,
median and largest |error| and the interval coverage per parameter, the table and a plot of
error against interval (:func:`plot_error_vs_interval`).

The benches run through a ``map``-like callable (builtin ``map``, or the Dask engine of
``--workers``/``--scheduler``): :func:`run_bench` is module level and its argument pickles.
"""
from __future__ import annotations

import dataclasses
import math
import statistics
import tempfile
import time
from collections.abc import Callable, Iterable, Mapping
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from ieds_tools.errors import CalibrationError

__all__ = [
    "SELF_TEST_FIT",
    "BenchDraw",
    "DeviationRanges",
    "SelfTest",
    "draw_benches",
    "plot_error_vs_interval",
    "run_bench",
    "self_test",
]

#: What every bench is calibrated for (the rotor and load-side inertia, the half-shaft
#: stiffness; the delay and the offsets always).
SELF_TEST_FIT = ("drivetrain.i_m", "drivetrain.k_a")
#: The parameters whose errors and coverage make ``calibrate_coverage_95`` and
#: ``calibrate_error_pct_max``.
GRADED = ("drivetrain.i_m", "drivetrain.k_a")
#: The load side's inertia as the dynamometer bench sees it (the dyno rotor, i_w + (i_v - 1)/2).
DYNO_INERTIA = "dyno inertia"
INERTIA_KEYS = ("drivetrain.i_m", "drivetrain.i_w", "drivetrain.i_v")
STIFFNESS_KEY = "drivetrain.k_a"
TORQUE_SIGNAL = "dyn_shaft_torque_nm"
SPEED_SIGNAL = "motor_speed_radps"


def _span(name: str, lo: float, hi: float, low_bound: float = 0.0) -> None:
    if not (math.isfinite(lo) and math.isfinite(hi) and low_bound <= lo <= hi):
        raise CalibrationError(f"self-test range {name} = [{lo}, {hi}]: need "
                               f"{low_bound} <= low <= high, finite")


@dataclass(frozen=True)
class DeviationRanges:
    """The ranges a self-test bench's deviations are drawn from (uniform).

    Attributes:
        inertia_pct: rotor, wheel and vehicle inertia, each independently within +-this [%].
        stiffness_pct: half-shaft stiffness within +-this [%].
        torque_bias_nm: half-shaft torque-sensor offset within +-this [N·m].
        torque_noise_nm: (low, high) Gaussian noise standard deviation on the half-shaft
            torque [N·m].
        speed_noise_radps: (low, high) noise on the motor speed [rad/s].
        latency_ms: (low, high) feedback latency [ms], continuous.
        drop_rate: (low, high) probability that a feedback frame is dropped.
    """

    inertia_pct: float = 10.0
    stiffness_pct: float = 15.0
    torque_bias_nm: float = 5.0
    torque_noise_nm: tuple[float, float] = (0.0, 2.0)
    speed_noise_radps: tuple[float, float] = (0.0, 0.05)
    latency_ms: tuple[float, float] = (0.0, 3.0)
    drop_rate: tuple[float, float] = (0.0, 0.01)

    def __post_init__(self) -> None:
        _span("inertia_pct", 0.0, self.inertia_pct)
        if self.inertia_pct >= 50 or self.stiffness_pct >= 50:
            raise CalibrationError(f"self-test ranges: inertia {self.inertia_pct} % and "
                                   f"stiffness {self.stiffness_pct} % must stay below 50 % "
                                   "(the fit's bounds are 0.5-2)")
        _span("stiffness_pct", 0.0, self.stiffness_pct)
        _span("torque_bias_nm", 0.0, self.torque_bias_nm)
        for key in ("torque_noise_nm", "speed_noise_radps", "latency_ms", "drop_rate"):
            lo, hi = getattr(self, key)
            _span(key, float(lo), float(hi))
        if self.drop_rate[1] >= 1.0 or self.latency_ms[1] > 1000.0:
            raise CalibrationError(f"self-test ranges: drop_rate {self.drop_rate} must stay "
                                   f"below 1, latency_ms {self.latency_ms} within 1 s")


@dataclass(frozen=True)
class BenchDraw:
    """One self-test bench: what its emulator is told (the truth of the fit).

    Attributes:
        index: position in the study (0-based).
        seed: the emulator's random seed (noise, drops).
        scales: {dotted key: factor} on the nominal plant.
        torque_bias_nm, torque_noise_nm, speed_noise_radps, latency_ms, drop_rate: the
            sensor and timing deviations.
    """

    index: int
    seed: int
    scales: Mapping[str, float]
    torque_bias_nm: float
    torque_noise_nm: float
    speed_noise_radps: float
    latency_ms: float
    drop_rate: float

    def describe(self) -> str:
        """One line: the deviations in the units a bench engineer uses."""
        sc = ", ".join(f"{k.split('.')[1]} {100 * (v - 1):+.1f} %" for k, v in
                       self.scales.items())
        return (f"{sc}, bias {self.torque_bias_nm:+.2f} N·m, noise {self.torque_noise_nm:.2f} "
                f"N·m / {self.speed_noise_radps:.3f} rad/s, latency {self.latency_ms:.2f} ms, "
                f"drops {100 * self.drop_rate:.2f} %")


def draw_benches(n: int, seed: int, ranges: DeviationRanges | None = None) -> list[BenchDraw]:
    """``n`` benches from ``ranges`` (default :class:`DeviationRanges`), reproducibly from
    ``seed`` (bench i's draw does not depend on n).

    Raises:
        CalibrationError: n < 1.
    """
    if isinstance(n, bool) or not isinstance(n, int) or n < 1:
        raise CalibrationError(f"--self-test needs a number of benches >= 1, got {n!r}")
    r = ranges or DeviationRanges()
    out = []
    for i in range(n):
        rng = np.random.default_rng([int(seed), i])
        scales = {k: 1.0 + r.inertia_pct / 100 * rng.uniform(-1, 1) for k in INERTIA_KEYS}
        scales[STIFFNESS_KEY] = 1.0 + r.stiffness_pct / 100 * rng.uniform(-1, 1)
        out.append(BenchDraw(
            index=i, seed=int(rng.integers(1, 2 ** 31 - 1)),
            scales={k: float(v) for k, v in scales.items()},
            torque_bias_nm=float(r.torque_bias_nm * rng.uniform(-1, 1)),
            torque_noise_nm=float(rng.uniform(*r.torque_noise_nm)),
            speed_noise_radps=float(rng.uniform(*r.speed_noise_radps)),
            latency_ms=float(rng.uniform(*r.latency_ms)),
            drop_rate=float(rng.uniform(*r.drop_rate))))
    return out


def expected_delay_ms(latency_ms: float, period_ms: float) -> float:
    """The command-to-plant delay the emulator's lockstep timing gives: the lockstep period
    plus the feedback latency rounded up to its 1 ms tick grid (docs/calibration.md, Delay)."""
    return period_ms * (1 + math.ceil(latency_ms / period_ms - 1e-9)) if latency_ms > 0 \
        else period_ms


def _record(draw: BenchDraw, bag: Path, scenario: str, duration_s: float | None) -> None:
    from ieds_bench_bridge.emulator import EmulatorConfig, perturbed_params, run_closed_loop
    from ieds_tools.bags import topics as T
    from ieds_tools.bags.reference import ReferenceBagWriter
    from ieds_tools.calibrate import strip_deviations

    cfg = EmulatorConfig(latency_s=draw.latency_ms / 1e3, drop_rate=draw.drop_rate,
                         noise={TORQUE_SIGNAL: draw.torque_noise_nm,
                                SPEED_SIGNAL: draw.speed_noise_radps},
                         bias={TORQUE_SIGNAL: draw.torque_bias_nm}, seed=draw.seed)
    params = perturbed_params("paper", scales=dict(draw.scales))
    topics = [T.JOINT_STATES, T.MOTOR_TORQUE, T.SPEED_REFERENCE, T.LOAD_TORQUE]  # what it reads
    meta = {"ieds.reference": f"calibrate self-test bench {draw.index}"}

    def recorder(sc: Any, mode: str, emu: Any) -> ReferenceBagWriter:
        return ReferenceBagWriter(bag, sc, mode, emu, meta, topics)

    run_closed_loop(scenario, "none", params=params, config=cfg, duration_s=duration_s,
                    recorder=recorder)
    strip_deviations(bag)


def _entry(truth: float, value: float, ci: tuple[float, float], identifiable: bool,
           verdict: str) -> dict[str, Any]:
    half = 0.5 * (ci[1] - ci[0])
    return {"truth": truth, "value": value, "ci95": [ci[0], ci[1]],
            "error_pct": 100 * (value / truth - 1), "half_pct": 100 * half / abs(truth),
            "covered": bool(ci[0] <= truth <= ci[1]), "identifiable": identifiable,
            "verdict": verdict}


def run_bench(job: tuple[BenchDraw, str, float | None]) -> dict[str, Any]:
    """Record one bench and calibrate it (module level: picklable for a distributed ``map``).

    Returns:
        A row: the draw, per fitted parameter (and the dyno inertia, delay, offset) ``truth``,
        ``value``, ``ci95``, ``error_pct`` (or ``error`` in the quantity's unit), ``half_pct``,
        ``covered``, the verdict; ``record_s``, ``fit_s``, ``replays``; ``failed`` (the error
        message) when the calibration raised.
    """
    from ieds_bench_bridge.emulator import dyno_bench_params, perturbed_params
    from ieds_plant.errors import IedsPlantError
    from ieds_plant.params import load_params
    from ieds_tools.calibrate import LOAD_INERTIA, calibrate

    draw, scenario, duration_s = job
    row: dict[str, Any] = {"index": draw.index, "draw": asdict(draw),
                           "deviations": draw.describe()}
    with tempfile.TemporaryDirectory(prefix="ieds-calib-selftest-") as tmp:
        bag = Path(tmp) / f"bench_{draw.index}"
        t0 = time.perf_counter()
        _record(draw, bag, scenario, duration_s)
        row["record_s"] = time.perf_counter() - t0
        t0 = time.perf_counter()
        try:
            cal = calibrate([bag], fit=SELF_TEST_FIT)
        except (IedsPlantError, CalibrationError) as exc:
            row["failed"] = str(exc)
            return row
        row["fit_s"] = time.perf_counter() - t0
    res = cal.result
    nominal = load_params("paper", warn=False)
    truth = perturbed_params(nominal, scales=dict(draw.scales))
    params: dict[str, Any] = {}
    for key in GRADED:
        e = res.parameters[key]
        sec, _, name = key.partition(".")
        params[key] = _entry(getattr(getattr(truth, sec), name), e.value, e.ci95,
                             e.identifiable, e.reason or e.note)
    if LOAD_INERTIA in res.scales:
        # the dyno rotor inertia a load-side scale s gives, against the bench's own
        s = res.scales[LOAD_INERTIA]

        def dyno(p: Any, factor: float) -> float:
            d = p.drivetrain
            return float(dyno_bench_params(p.with_overrides({
                "drivetrain.i_w": d.i_w * factor, "drivetrain.i_v": d.i_v * factor
            })).drivetrain.i_w)

        lo, hi = dyno(nominal, s.ci95[0]), dyno(nominal, s.ci95[1])
        params[DYNO_INERTIA] = _entry(float(dyno_bench_params(truth).drivetrain.i_w),
                                      dyno(nominal, s.value), (lo, hi), s.identifiable,
                                      s.reason or s.note)
    ms = cal.period_s * 1e3
    d = res.delay_periods
    true_delay = expected_delay_ms(draw.latency_ms, ms)
    row["delay_ms"] = {"truth": true_delay, "value": d.value * ms,
                       "ci95": [d.ci95[0] * ms, d.ci95[1] * ms],
                       "error": d.value * ms - true_delay,
                       "covered": bool(d.ci95[0] * ms <= true_delay <= d.ci95[1] * ms)}
    off = res.offsets["half_shaft_torque"]
    row["offset_nm"] = {"truth": draw.torque_bias_nm, "value": off.value,
                        "ci95": list(off.ci95), "error": off.value - draw.torque_bias_nm,
                        "covered": bool(off.ci95[0] <= draw.torque_bias_nm <= off.ci95[1])}
    row.update(params=params, replays=res.evaluations, identifiable=res.identifiable,
               strong_pairs=cal.correlated_pairs(0.95))
    return row


@dataclass(frozen=True)
class SelfTest:
    """Outcome of :func:`self_test`.

    Attributes:
        n: benches asked for.
        seed: the study's seed.
        scenario: the manoeuvre every bench ran.
        ranges: the deviation ranges.
        rows: one per bench (:func:`run_bench`), in bench order.
        summary: per parameter: ``n``, ``bias_pct``, ``rms_pct``, ``median_abs_pct``,
            ``max_abs_pct``, ``coverage`` (fraction of 95 % intervals holding the truth),
            ``median_half_pct``; the delay and the torque offset in their units.
        elapsed_s: wall time.
    """

    n: int
    seed: int
    scenario: str
    ranges: DeviationRanges
    rows: list[dict[str, Any]]
    summary: dict[str, dict[str, Any]]
    elapsed_s: float = 0.0
    plot: str | None = None
    failed: list[int] = field(default_factory=list)

    @property
    def coverage_95(self) -> float:
        """Fraction of the 95 % intervals of i_m and k_a that hold the truth, over every bench
        (a failed bench counts as two misses)."""
        hits = sum(int(r["params"][k]["covered"]) for r in self.rows if "params" in r
                   for k in GRADED)
        return hits / (len(GRADED) * max(len(self.rows), 1))

    @property
    def error_pct_max(self) -> float:
        """The largest |error| of i_m and k_a over the benches [%] (inf if a bench failed)."""
        if self.failed:
            return math.inf
        return max(abs(float(r["params"][k]["error_pct"])) for r in self.rows for k in GRADED)

    def as_dict(self) -> dict[str, Any]:
        return {"benches": self.n, "seed": self.seed, "scenario": self.scenario,
                "fit": list(SELF_TEST_FIT), "ranges": asdict(self.ranges),
                "summary": self.summary, "calibrate_coverage_95": self.coverage_95,
                "calibrate_error_pct_max": self.error_pct_max, "failed": self.failed,
                "rows": self.rows, "elapsed_s": self.elapsed_s, "plot": self.plot}


def summarise(rows: list[dict[str, Any]]) -> dict[str, dict[str, Any]]:
    """Bias, RMS, median and largest |error| and the coverage per parameter (module
    docstring); the delay [ms] and the torque offset [N·m] with ``*_abs`` in their units."""
    ok = [r for r in rows if "params" in r]
    out: dict[str, dict[str, Any]] = {}
    names = list(ok[0]["params"]) if ok else list(GRADED)
    for key in names:
        errs = [r["params"][key]["error_pct"] for r in ok if key in r["params"]]
        if not errs:
            continue
        out[key] = {
            "n": len(errs), "bias_pct": statistics.fmean(errs),
            "rms_pct": math.sqrt(statistics.fmean(e * e for e in errs)),
            "median_abs_pct": statistics.median(abs(e) for e in errs),
            "max_abs_pct": max(abs(e) for e in errs),
            "coverage": sum(r["params"][key]["covered"] for r in ok if key in r["params"])
            / len(rows),
            "median_half_pct": statistics.median(r["params"][key]["half_pct"] for r in ok
                                                 if key in r["params"])}
    for key, unit in (("delay_ms", "ms"), ("offset_nm", "N·m")):
        errs = [r[key]["error"] for r in ok]
        if errs:
            out[key] = {"n": len(errs), "unit": unit,
                        "bias": statistics.fmean(errs),
                        "rms": math.sqrt(statistics.fmean(e * e for e in errs)),
                        "median_abs": statistics.median(abs(e) for e in errs),
                        "max_abs": max(abs(e) for e in errs),
                        "coverage": sum(r[key]["covered"] for r in ok) / len(rows)}
    return out


def self_test(n: int, seed: int = 1, *, scenario: str = "load_reversal",
              duration_s: float | None = None, ranges: DeviationRanges | None = None,
              mapper: Callable[..., Iterable[Any]] = map, plot: str | Path | None = None,
              progress: Callable[[str], None] | None = None) -> SelfTest:
    """Run the coverage study (module docstring).

    Args:
        n: benches.
        seed: the study's seed (bench i draws from ``(seed, i)``).
        scenario: the manoeuvre (scenario name or YAML path); ``duration_s`` shortens it.
        ranges: deviation ranges (default :class:`DeviationRanges`).
        mapper: ``map``-like callable over the benches; results are taken in order as they
            come (a lazy iterator shows progress bench by bench).
        plot: write the error-against-interval plot there (PNG; None: no plot).
        progress: status lines (a line per bench with the elapsed time and the ETA).

    Raises:
        CalibrationError: a bad count or range.
    """
    say = progress or (lambda s: None)
    r = ranges or DeviationRanges()
    draws = draw_benches(n, seed, r)
    say(f"self-test: {n} benches of {scenario} (seed {seed}), fitting "
        f"{', '.join(SELF_TEST_FIT)}")
    t0 = time.perf_counter()
    rows: list[dict[str, Any]] = []
    for row in mapper(run_bench, [(d, scenario, duration_s) for d in draws]):
        rows.append(row)
        done = len(rows)
        el = time.perf_counter() - t0
        eta = el / done * (n - done)
        if "failed" in row:
            what = f"FAILED: {row['failed']}"
        else:
            what = ", ".join(f"{k.split('.')[-1]} {e['error_pct']:+.3f} % (+-{e['half_pct']:.3f})"
                             for k, e in row["params"].items())
        say(f"bench {done}/{n}: {what}; {el:.0f} s elapsed, ETA {eta:.0f} s")
    rows.sort(key=lambda q: q["index"])
    failed = [q["index"] for q in rows if "failed" in q]
    st = SelfTest(n=n, seed=seed, scenario=str(scenario), ranges=r, rows=rows,
                  summary=summarise(rows), elapsed_s=time.perf_counter() - t0, failed=failed)
    if plot is not None and any("params" in q for q in rows):
        plot_error_vs_interval(st, plot)
        st = dataclasses.replace(st, plot=str(plot))
    return st


def table(st: SelfTest) -> str:
    """The study as text: one row per parameter (the module docstring's columns)."""
    lines = [f"calibrate self-test: {st.n} benches of {st.scenario}, seed {st.seed} "
             f"({st.elapsed_s:.0f} s)",
             f"{'parameter':<22} {'bias':>9} {'RMS err':>9} {'median|e|':>9} {'max|e|':>9} "
             f"{'coverage':>9} {'median ±95':>10}"]
    for key, s in st.summary.items():
        if "bias_pct" in s:
            lines.append(f"{key:<22} {s['bias_pct']:+8.3f}% {s['rms_pct']:8.3f}% "
                         f"{s['median_abs_pct']:8.3f}% {s['max_abs_pct']:8.3f}% "
                         f"{s['coverage']:9.2f} {s['median_half_pct']:9.3f}%")
        else:
            u = s["unit"]
            lines.append(f"{key + ' [' + str(u) + ']':<22} {s['bias']:+9.4f} {s['rms']:9.4f} "
                         f"{s['median_abs']:9.4f} {s['max_abs']:9.4f} {s['coverage']:9.2f}")
    lines.append(f"calibrate_coverage_95 {st.coverage_95:.3f} (i_m and k_a), "
                 f"calibrate_error_pct_max {st.error_pct_max:.3f} %"
                 + (f"; FAILED benches: {st.failed}" if st.failed else ""))
    return "\n".join(lines)


def plot_error_vs_interval(st: SelfTest, path: str | Path) -> Path:
    """One panel per fitted parameter: each bench's error against its 95 % half-interval
    (both % of the truth); the lines ``error = +-interval`` bound the covered benches."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    ok = [r for r in st.rows if "params" in r]
    keys = list(ok[0]["params"])
    fig, axes = plt.subplots(1, len(keys), figsize=(4.2 * len(keys), 4.0), squeeze=False)
    for ax, key in zip(axes[0], keys):
        half = np.array([r["params"][key]["half_pct"] for r in ok])
        err = np.array([r["params"][key]["error_pct"] for r in ok])
        cov = np.array([r["params"][key]["covered"] for r in ok], dtype=bool)
        top = 1.15 * max(float(np.max(half)), float(np.max(np.abs(err))), 1e-6)
        ax.fill_between([0, top], [0, -top], [0, top], color="0.92", label="truth inside")
        ax.plot([0, top], [0, top], "k-", lw=0.6)
        ax.plot([0, top], [0, -top], "k-", lw=0.6)
        ax.scatter(half[cov], err[cov], s=18, c="tab:green", label="covered")
        ax.scatter(half[~cov], err[~cov], s=22, c="tab:red", marker="x", label="missed")
        ax.axhline(0.0, color="0.5", lw=0.5)
        ax.set_xlim(0, top)
        ax.set_ylim(-top, top)
        s = st.summary[key]
        ax.set_title(f"{key}\ncoverage {s['coverage']:.2f}, max |error| "
                     f"{s['max_abs_pct']:.3f} %", fontsize=9)
        ax.set_xlabel("95 % half-interval [% of truth]")
        ax.set_ylabel("error [% of truth]")
        ax.legend(fontsize=7, loc="upper left")
    fig.suptitle(f"ieds calibrate --self-test {st.n} --seed {st.seed} ({st.scenario})",
                 fontsize=10)
    fig.tight_layout()
    out = Path(path)
    out.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(out, dpi=110)
    plt.close(fig)
    return out

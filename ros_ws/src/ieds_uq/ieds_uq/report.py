"""``DIR/report.md``, ``DIR/summary.json`` and the plots of a completed sweep.

* percentiles (5, 50, 95) and the spread of every output;
* the probability of leaving each of the spec's limits (with a 95 % Wilson interval);
* Sobol first and total indices with 95 % confidence intervals (Saltelli sweeps, SALib);
* histograms, scatter of outputs against inputs, the band of resonance speeds on the Campbell
  diagram, and where PD-HCI stops beating the uncontrolled drive (per scenario and metric).
"""
from __future__ import annotations

import json
import math
from pathlib import Path
from typing import Any

import numpy as np

from ieds_uq.spec import SweepSpec
from ieds_uq.store import read_results

#: Metrics where lower is better, compared PD-HCI against uncontrolled (``none``).
BEAT_METRICS = ("torque_fluctuation_pct", "speed_fluctuation_pct", "thd_pct",
                "settling_time_torque_s", "settling_time_speed_s")
#: Outputs shown in the scatter plots when present (the rest stay in the tables).
KEY_OUTPUTS = ("f1_hz", "cl_zeta", "phase_margin_deg", "delay_margin_ms")


def wilson(k: int, n: int, z: float = 1.96) -> tuple[float, float]:
    """95 % Wilson interval of a binomial proportion k/n."""
    if n == 0:
        return (math.nan, math.nan)
    p = k / n
    den = 1 + z * z / n
    c = (p + z * z / (2 * n)) / den
    h = z * math.sqrt(p * (1 - p) / n + z * z / (4 * n * n)) / den
    return (max(0.0, c - h), min(1.0, c + h))


def columns(table) -> tuple[list[str], list[str], dict[str, np.ndarray], np.ndarray]:
    """(input columns, output columns, arrays by column, ok mask) of a results table."""
    names = table.column_names
    ins = [n for n in names if n.startswith("p.")]
    outs = [n for n in names if n not in ("sample_id", "seed", "error", "code_version")
            and not n.startswith("p.")]
    data = {n: np.asarray(table.column(n).to_numpy(zero_copy_only=False), dtype=float)
            for n in ins + outs}
    ok = ~np.asarray(table.column("error").is_valid().to_numpy(zero_copy_only=False))
    return ins, outs, data, ok


def spearman(x: np.ndarray, y: np.ndarray) -> float:
    """Spearman rank correlation (0 for fewer than 3 points or a constant input)."""
    if x.size < 3 or np.ptp(x) == 0 or np.ptp(y) == 0:
        return 0.0
    rx, ry = np.argsort(np.argsort(x)), np.argsort(np.argsort(y))
    c = float(np.corrcoef(rx, ry)[0, 1])
    return c if math.isfinite(c) else 0.0


def headline(o: str) -> bool:
    """Outputs shown in the report's Sobol table (all of them are in summary.json)."""
    return o in KEY_OUTPUTS or o in ("f2_hz", "f3_hz", "gain_margin_db", "ncrit_o11_m1_rpm") \
        or o.rsplit("/", 1)[-1] in BEAT_METRICS + ("peak_half_shaft_torque_nm",)


def sobol_indices(spec: SweepSpec, y: np.ndarray) -> dict[str, dict[str, float]] | None:
    """S1, S1_conf, ST, ST_conf per input of a Saltelli sweep's output (None if y has NaN)."""
    if spec.sampler != "saltelli" or not np.all(np.isfinite(y)):
        return None
    import warnings

    from SALib.analyze import sobol

    from ieds_uq.samplers import salib_problem

    d = len(spec.parameters)
    if np.ptp(y) == 0:
        return {k: {"S1": 0.0, "S1_conf": 0.0, "ST": 0.0, "ST_conf": 0.0} for k in spec.keys}
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        res = sobol.analyze(salib_problem(d), y, calc_second_order=spec.second_order,
                            conf_level=0.95, seed=spec.seed, print_to_console=False)
    return {k: {"S1": float(res["S1"][j]), "S1_conf": float(res["S1_conf"][j]),
                "ST": float(res["ST"][j]), "ST_conf": float(res["ST_conf"][j])}
            for j, k in enumerate(spec.keys)}


def summarize(table, spec: SweepSpec) -> dict[str, Any]:
    """All the report's numbers as plain data (``summary.json``)."""
    ins, outs, data, ok = columns(table)
    n = table.num_rows
    summ: dict[str, Any] = {"name": spec.name, "rows": n, "failed": int((~ok).sum()),
                            "sampler": spec.sampler, "inputs": [k[2:] for k in ins],
                            "outputs": {}, "limits": {}, "sobol": {}, "pd_hci_vs_none": {}}
    errs = table.column("error").to_pylist()
    summ["errors"] = sorted({e for e in errs if e})[:20]
    for o in outs:
        v = data[o][ok & np.isfinite(data[o])]
        if v.size == 0:
            continue
        p5, p50, p95 = np.percentile(v, [5, 50, 95])
        summ["outputs"][o] = {"n": int(v.size), "mean": float(v.mean()), "sd": float(v.std()),
                              "min": float(v.min()), "p5": float(p5), "p50": float(p50),
                              "p95": float(p95), "max": float(v.max()),
                              "spread_pct": float(100 * (p95 - p5) / abs(p50)) if p50 else
                              math.nan}
        s = sobol_indices(spec, data[o]) if ok.all() else None
        if s is not None:
            summ["sobol"][o] = s
    for o, (lo, hi) in spec.limits.items():
        if o not in data:
            summ["limits"][o] = {"min": lo, "max": hi, "note": "no such output"}
            continue
        v = data[o][ok]
        bad = np.zeros(v.shape, bool)
        if lo is not None:
            bad |= v < lo
        if hi is not None:
            bad |= v > hi
        bad |= ~np.isfinite(v) & ~np.isinf(v)
        k = int(bad.sum())
        summ["limits"][o] = {"min": lo, "max": hi, "exceed": k, "n": int(v.size),
                             "p": k / v.size if v.size else math.nan,
                             "ci95": wilson(k, int(v.size))}
    for o in outs:
        parts = o.split("/")
        if len(parts) == 3 and parts[1] == "pd-hci" and parts[2] in BEAT_METRICS:
            base = f"{parts[0]}/none/{parts[2]}"
            if base not in data:
                continue
            m = ok & np.isfinite(data[o]) & np.isfinite(data[base])
            worse = m & (data[o] >= data[base])
            region = {k[2:]: [float(data[k][worse].min()), float(data[k][worse].max())]
                      for k in ins} if worse.any() else {}
            ratio = data[o][m] / data[base][m] if m.any() else np.array([])
            rho = {k[2:]: spearman(data[k][m], ratio) for k in ins}
            summ["pd_hci_vs_none"][f"{parts[0]}/{parts[2]}"] = {
                "n": int(m.sum()), "not_better": int(worse.sum()),
                "ratio_p50": float(np.median(ratio)) if ratio.size else None,
                "ratio_max": float(np.max(ratio)) if ratio.size else None,
                "region": region, "spearman": rho}
    return summ


def _fmt(v: Any) -> str:
    if v is None:
        return "-"
    if isinstance(v, float):
        if not math.isfinite(v):
            return str(v)
        return f"{v:.4g}"
    return str(v)


def format_report(summ: dict[str, Any], spec: SweepSpec, plots: dict[str, str]) -> str:
    """The markdown report."""
    lines = [f"# Sweep `{spec.name}`", "",
             f"{summ['rows']} samples ({spec.sampler}, seed {spec.seed}, N = {spec.samples}), "
             f"{summ['failed']} failed; model `{spec.model}`, base set `{spec.params}`.", ""]
    if spec.description:
        lines += [spec.description.strip(), ""]
    lines += ["## Inputs", "", "| key | distribution |", "|---|---|"]
    for u in spec.parameters:
        d = u.dist
        args = ", ".join(f"{k} {v:g}" for k, v in d.args.items())
        lines.append(f"| `{u.key}` | {d.kind} ({args}){' x nominal' if d.relative else ''} |")
    lines += ["", "## Outputs (percentiles over the successful samples)", "",
              "| output | p5 | p50 | p95 | min | max | (p95-p5)/p50 % |",
              "|---|---|---|---|---|---|---|"]
    for o, s in summ["outputs"].items():
        lines.append(f"| `{o}` | {_fmt(s['p5'])} | {_fmt(s['p50'])} | {_fmt(s['p95'])} | "
                     f"{_fmt(s['min'])} | {_fmt(s['max'])} | {_fmt(s['spread_pct'])} |")
    if summ["limits"]:
        lines += ["", "## Limits of interest", "", "| output | min | max | P(outside) | 95 % CI |",
                  "|---|---|---|---|---|"]
        for o, s in summ["limits"].items():
            if "p" not in s:
                lines.append(f"| `{o}` | {_fmt(s['min'])} | {_fmt(s['max'])} | {s['note']} | |")
                continue
            lo, hi = s["ci95"]
            lines.append(f"| `{o}` | {_fmt(s['min'])} | {_fmt(s['max'])} | "
                         f"{s['exceed']}/{s['n']} = {s['p']:.3f} | [{lo:.3f}, {hi:.3f}] |")
    if summ["sobol"]:
        lines += ["", "## Sobol indices (first S1 and total ST, ± 95 % CI)", "",
                  "Headline outputs; every output's indices are in `summary.json`. An output "
                  "with a few outlying samples (a run that never settles) has meaningless "
                  "indices at small N: read the intervals.", ""]
        keys = spec.keys
        lines.append("| output | " + " | ".join(f"`{k}` S1 / ST" for k in keys) + " |")
        lines.append("|---|" + "---|" * len(keys))
        for o, s in summ["sobol"].items():
            if not headline(o):
                continue
            cells = [f"{s[k]['S1']:.3f}±{s[k]['S1_conf']:.3f} / {s[k]['ST']:.3f}±"
                     f"{s[k]['ST_conf']:.3f}" for k in keys]
            lines.append(f"| `{o}` | " + " | ".join(cells) + " |")
    elif spec.sampler != "saltelli":
        lines += ["", "Sobol indices: run the spec with `sampler: saltelli`."]
    if summ["pd_hci_vs_none"]:
        lines += ["", "## Where PD-HCI stops beating uncontrolled", "",
                  "Ratio = PD-HCI / uncontrolled of the same sample (< 1: PD-HCI better). The "
                  "input most related to the ratio is given with its Spearman correlation; the "
                  "region is the input box of the samples where PD-HCI is not better.", "",
                  "| scenario / metric | samples | PD-HCI not better | ratio p50 | ratio max | "
                  "most related input (rho) | region of those samples |",
                  "|---|---|---|---|---|---|---|"]
        for k, s in summ["pd_hci_vs_none"].items():
            reg = "; ".join(f"{kk} {a:.4g}..{b:.4g}" for kk, (a, b) in s["region"].items()) \
                or "none"
            top = max(s["spearman"].items(), key=lambda kv: abs(kv[1]), default=("-", 0.0))
            lines.append(f"| {k} | {s['n']} | {s['not_better']} | {_fmt(s['ratio_p50'])} | "
                         f"{_fmt(s['ratio_max'])} | `{top[0]}` ({top[1]:+.2f}) | {reg} |")
    if summ["errors"]:
        lines += ["", "## Errors of failed samples", ""] + [f"- `{e}`" for e in summ["errors"]]
    if plots:
        lines += ["", "## Plots", ""] + [f"![{k}]({Path(v).name})" for k, v in plots.items()]
    return "\n".join(lines) + "\n"


def write_plots(table, spec: SweepSpec, out: Path, summ: dict[str, Any]) -> dict[str, str]:
    """Histograms, scatter, Campbell band, PD-HCI region; returns {name: path}."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    ins, outs, data, ok = columns(table)
    plots: dict[str, str] = {}
    shown = [o for o in outs if o in summ["outputs"]][:24]
    if shown:
        cols = min(4, len(shown))
        rows = math.ceil(len(shown) / cols)
        fig, axs = plt.subplots(rows, cols, figsize=(3.2 * cols, 2.4 * rows), squeeze=False)
        for ax, o in zip(axs.flat, shown):
            v = data[o][ok & np.isfinite(data[o])]
            ax.hist(v, bins=max(5, min(40, int(np.sqrt(v.size)) + 1)), color="tab:blue")
            ax.set_title(o, fontsize=7)
            ax.tick_params(labelsize=6)
        for ax in list(axs.flat)[len(shown):]:
            ax.axis("off")
        fig.tight_layout()
        p = out / "histograms.png"
        fig.savefig(p, dpi=90)
        plt.close(fig)
        plots["histograms"] = str(p)
    key = [o for o in outs if o in KEY_OUTPUTS or o.endswith("/pd-hci/torque_fluctuation_pct")
           or o.endswith("/pd-hci/settling_time_torque_s")][:6] or shown[:4]
    if ins and key:
        fig, axs = plt.subplots(len(key), len(ins), figsize=(2.6 * len(ins), 2.1 * len(key)),
                                squeeze=False)
        for r, o in enumerate(key):
            for c, i in enumerate(ins):
                ax = axs[r, c]
                ax.scatter(data[i][ok], data[o][ok], s=4, alpha=0.6)
                ax.tick_params(labelsize=6)
                if r == len(key) - 1:
                    ax.set_xlabel(i[2:], fontsize=7)
                if c == 0:
                    ax.set_ylabel(o, fontsize=6)
        fig.tight_layout()
        p = out / "scatter.png"
        fig.savefig(p, dpi=90)
        plt.close(fig)
        plots["scatter"] = str(p)
    fk = [f"f{i}_hz" for i in (1, 2, 3) if f"f{i}_hz" in summ["outputs"]]
    if fk:
        fig, ax = plt.subplots(figsize=(6.4, 4.2))
        from ieds_uq.evaluate import PAPER_ORDERS

        fmax = max(summ["outputs"][k]["max"] for k in fk)
        fmin = min(summ["outputs"][k]["min"] for k in fk)
        smax = min(10000.0, 1.3 * 60.0 * fmax / min(PAPER_ORDERS))
        speed = np.linspace(smax / 1000.0, smax, 400)
        for order in PAPER_ORDERS:
            ax.plot(speed, order * speed / 60.0, lw=1, label=f"order {order}")
        for k in fk:
            s = summ["outputs"][k]
            ax.axhspan(s["min"], s["max"], alpha=0.35, color="tab:red")
            ax.axhspan(s["p5"], s["p95"], alpha=0.5, color="tab:red")
            for order in PAPER_ORDERS:
                n_lo, n_hi = 60 * s["min"] / order, 60 * s["max"] / order
                if n_lo < smax:
                    ax.axvspan(n_lo, min(n_hi, smax), alpha=0.3, color="tab:gray")
        ax.set_yscale("log")
        ax.set_xlim(0, smax)
        ax.set_ylim(0.7 * fmin, 1.5 * fmax)
        ax.set_xlabel("motor speed [rpm]")
        ax.set_ylabel("frequency [Hz]")
        ax.set_title("Campbell: modes 1-3 over the sweep (red: min-max, dark: p5-p95) and "
                     "their critical speeds (grey)", fontsize=8)
        ax.legend(fontsize=7)
        fig.tight_layout()
        p = out / "campbell_band.png"
        fig.savefig(p, dpi=90)
        plt.close(fig)
        plots["campbell_band"] = str(p)
    beat = [k for k in summ["pd_hci_vs_none"]]
    if beat and len(ins) >= 1:
        top = _top_inputs(summ, ins, data, ok, beat[0])
        fig, axs = plt.subplots(1, len(beat), figsize=(3.4 * len(beat), 3.0), squeeze=False)
        for ax, k in zip(axs.flat, beat):
            sc, metric = k.split("/")
            a, b = data[f"{sc}/pd-hci/{metric}"], data[f"{sc}/none/{metric}"]
            m = ok & np.isfinite(a) & np.isfinite(b)
            x = data[top[0]][m]
            y = data[top[1]][m] if len(top) > 1 else a[m] / b[m]
            worse = a[m] >= b[m]
            ax.scatter(x[~worse], y[~worse], s=5, c="tab:green", label="PD-HCI better")
            ax.scatter(x[worse], y[worse], s=9, c="tab:red", label="not better")
            ax.set_title(k, fontsize=7)
            ax.set_xlabel(top[0][2:], fontsize=7)
            ax.set_ylabel(top[1][2:] if len(top) > 1 else "PD-HCI / none", fontsize=7)
            ax.tick_params(labelsize=6)
        axs.flat[0].legend(fontsize=6)
        fig.tight_layout()
        p = out / "pd_hci_region.png"
        fig.savefig(p, dpi=90)
        plt.close(fig)
        plots["pd_hci_region"] = str(p)
    return plots


def _top_inputs(summ, ins, data, ok, key) -> list[str]:
    """The two inputs most correlated (rank) with PD-HCI / none of ``key``."""
    sc, metric = key.split("/")
    a, b = data[f"{sc}/pd-hci/{metric}"], data[f"{sc}/none/{metric}"]
    m = ok & np.isfinite(a) & np.isfinite(b)
    if m.sum() < 3:
        return ins[:2]
    r = a[m] / b[m]
    rank = np.argsort(np.argsort(r))

    def corr(i: str) -> float:
        x = np.argsort(np.argsort(data[i][m]))
        c = np.corrcoef(x, rank)[0, 1] if np.ptp(x) and np.ptp(rank) else 0.0
        return abs(c) if np.isfinite(c) else 0.0

    return sorted(ins, key=corr, reverse=True)[:2]


def write_report(out_dir: str | Path, *, spec: SweepSpec, plots: bool = True) -> Path:
    """Write ``report.md`` (+ ``summary.json``, plots) for the results in ``out_dir``."""
    out = Path(out_dir)
    table = read_results(out)
    summ = summarize(table, spec)
    pl = write_plots(table, spec, out, summ) if plots else {}
    (out / "summary.json").write_text(json.dumps(summ, indent=2, default=_json_default))
    path = out / "report.md"
    path.write_text(format_report(summ, spec, pl))
    return path


def _json_default(o: Any) -> Any:
    try:
        return float(o)
    except (TypeError, ValueError):
        return str(o)

"""The sweep pipeline on a real local Dask cluster: spec, samples, workers, Parquet, report.

Oracles are independent of the engine: ``ieds simulate`` itself, the analytic square-root law
of the 2-DOF reduction, the closed-form Sobol indices of the Ishigami function.
"""
from __future__ import annotations

import json
import math
import subprocess
import sys

import numpy as np
import pytest

from ieds_uq.engine import run_sweep
from ieds_uq.report import write_report
from ieds_uq.spec import load_spec
from ieds_uq.store import read_results


def rows_of(path):
    t = read_results(path)
    return t, t.to_pydict()


def test_zero_variance_sweep_equals_ieds_simulate(tmp_path, write_spec, client2,
                                                   short_scenarios):
    # `ieds simulate` as a user runs it: its own process, the plant kernels from the numba
    # cache like the workers (a process that compiled them itself differs by ~1e-11: fastmath)
    spec_path = write_spec(tmp_path / "zero.yaml", {
        "name": "zero", "scenarios": [str(short_scenarios[1])],   # steady + reversal metrics
        "controllers": ["none", "pd-hci"], "outputs": ["metrics"],
        "sampler": {"method": "mc", "samples": 2, "seed": 5},
        "parameters": {"drivetrain.k_a": {"dist": "normal", "mean": 1.0, "sd": 0.0,
                                          "relative": True},
                       "scenario.load_scale": {"dist": "constant", "value": 1.0}}})
    res = run_sweep(load_spec(spec_path), tmp_path / "out", client=client2, progress=False,
                    report=False)
    assert res.rows == 2
    _, cols = rows_of(res.results)
    compared = 0
    for sc in short_scenarios[1:]:
        proc = subprocess.run([sys.executable, "-m", "ieds_tools.cli", "simulate",
                               str(sc), "--controller", "none", "pd-hci", "--json"],
                              capture_output=True, text=True, timeout=120, check=True)
        sim = json.loads(proc.stdout)
        for mode in ("none", "pd-hci"):
            for key, val in sim["runs"][mode]["metrics"].items():
                if key in ("realtime_factor", "vehicle_speed_max_diff_kmh"):
                    continue
                col = f"{sim['scenario']}/{mode}/{key}"
                for v in cols[col]:
                    assert (v == val) or (val is None and v is None) or (
                        isinstance(val, float) and math.isnan(val) and math.isnan(v)), col
                compared += 1
    assert compared >= 20
    assert any(k.endswith('/pd-hci/thd_pct') for k in cols)
    assert any(k.endswith('/none/settling_time_torque_s') for k in cols)


def test_mode1_frequency_follows_the_square_root_law(tmp_path, write_spec, client2):
    from ieds_plant.analysis import natural_frequencies_hz
    from ieds_plant.params import load_params

    spec_path = write_spec(tmp_path / "ka.yaml", {
        "name": "ka", "outputs": ["modes"], "sampler": {"method": "lhs", "samples": 24,
                                                        "seed": 11},
        "parameters": {"drivetrain.k_a": {"dist": "uniform", "low": 0.7, "high": 1.3,
                                          "relative": True}}})
    res = run_sweep(load_spec(spec_path), tmp_path / "out", client=client2, progress=False,
                    report=False)
    _, cols = rows_of(res.results)
    p = load_params("paper", warn=False)
    d = p.drivetrain
    i2 = p.stage2.radius_ratio
    ig = p.stage1.radius_ratio * i2

    def ke(k_a):       # series stiffness of the 2-DOF reduction, wheel side (eq. 22)
        return 1.0 / (1 / (d.k_mot * ig**2) + 1 / (d.k_mid * i2**2) + 1 / (2 * k_a)
                      + 1 / (2 * d.k_w))

    f_nom = natural_frequencies_hz(p)[0]
    k = np.array(cols["p.drivetrain.k_a"])
    law = f_nom * np.sqrt(ke(k) / ke(d.k_a))
    err = np.array(cols["f1_hz"]) / law - 1.0
    assert k.min() < 0.75 * d.k_a and k.max() > 1.25 * d.k_a
    assert np.max(np.abs(err)) < 0.01, np.max(np.abs(err))


def ishigami_indices(a=7.0, b=0.1):
    """Closed-form first and total Sobol indices of the Ishigami function on [-pi, pi]^3."""
    v1 = 0.5 * (1 + b * math.pi**4 / 5) ** 2
    v2 = a * a / 8
    v13 = 8 * b * b * math.pi**8 / 225
    v = v1 + v2 + v13
    return {"x1": (v1 / v, (v1 + v13) / v), "x2": (v2 / v, v2 / v), "x3": (0.0, v13 / v)}


def test_ishigami_sobol_indices_within_their_confidence_intervals(tmp_path, write_spec, client2):
    box = {"dist": "uniform", "low": -math.pi, "high": math.pi}
    spec_path = write_spec(tmp_path / "ishigami.yaml", {
        "name": "ishigami", "model": "ishigami", "batch_size": 512,
        "sampler": {"method": "saltelli", "samples": 1024, "seed": 3},
        "parameters": {"x1": box, "x2": box, "x3": box}})
    spec = load_spec(spec_path)
    res = run_sweep(spec, tmp_path / "out", client=client2, progress=False, report=False)
    assert res.rows == 1024 * 5 and res.failed == 0
    write_report(tmp_path / "out", spec=spec, plots=False)
    sob = json.loads((tmp_path / "out" / "summary.json").read_text())["sobol"]["y"]
    for name, (s1, st) in ishigami_indices().items():
        got = sob[name]
        assert abs(got["S1"] - s1) <= got["S1_conf"], (name, got, s1)
        assert abs(got["ST"] - st) <= got["ST_conf"], (name, got, st)
        assert got["S1_conf"] < 0.1 and got["ST_conf"] < 0.1
    assert "Sobol indices" in (tmp_path / "out" / "report.md").read_text()


def test_failed_samples_are_recorded_and_the_sweep_goes_on(tmp_path, write_spec, client2):
    spec_path = write_spec(tmp_path / "bad.yaml", {
        "name": "bad", "outputs": ["modes", "control"],
        "sampler": {"method": "mc", "samples": 16, "seed": 4},
        "parameters": {"drivetrain.k_a": {"dist": "normal", "mean": 1.0, "sd": 2.0,
                                          "relative": True}}})
    res = run_sweep(load_spec(spec_path), tmp_path / "out", client=client2, progress=False,
                    report=False)
    _, cols = rows_of(res.results)
    neg = [k <= 0 for k in cols["p.drivetrain.k_a"]]
    assert res.rows == 16 and 0 < res.failed == sum(neg) < 16
    for bad, err, f1 in zip(neg, cols["error"], cols["f1_hz"]):
        assert (err is not None) == bad
        if bad:
            assert "k_a" in err and f1 is None
        else:
            assert f1 > 0
    assert cols["code_version"][0].startswith("ieds_uq")


@pytest.mark.parametrize("workers", [1, 4])
def test_same_seed_same_table_for_1_2_4_workers(tmp_path, write_spec, client2, workers, request):
    spec_path = write_spec(tmp_path / "det.yaml", {
        "name": "det", "outputs": ["modes", "critical_speeds", "control"],
        "sampler": {"method": "lhs", "samples": 24, "seed": 9},
        "parameters": {"drivetrain.k_a": {"dist": "uniform", "low": 0.9, "high": 1.1,
                                          "relative": True},
                       "drivetrain.c_a": {"dist": "lognormal", "median": 12.0, "sigma": 0.3},
                       "drivetrain.k_w": {"dist": "normal", "mean": 1.0, "sd": 0.05,
                                          "relative": True}}})
    spec = load_spec(spec_path)
    two = run_sweep(spec, tmp_path / "w2", client=client2, progress=False, report=False)
    other = run_sweep(spec, tmp_path / f"w{workers}", workers=workers, progress=False,
                      report=False)
    assert other.workers == workers and two.workers == 2
    a, b = read_results(two.results), read_results(other.results)
    assert a.column_names == b.column_names and a.num_rows == 24
    assert a.equals(b)


def test_report_with_metrics_limits_and_pd_hci_region(tmp_path, write_spec, client2,
                                                      short_scenarios):
    spec_path = write_spec(tmp_path / "rep.yaml", {
        "name": "rep", "scenarios": [str(short_scenarios[0])],
        "controllers": ["none", "pd-hci"],
        "outputs": ["modes", "critical_speeds", "control", "metrics"],
        "sampler": {"method": "lhs", "samples": 4, "seed": 2},
        "parameters": {"drivetrain.c_a": {"dist": "uniform", "low": 0.7, "high": 1.3,
                                          "relative": True},
                       "scenario.load_scale": {"dist": "uniform", "low": 0.75, "high": 1.25}},
        "limits": {"f1_hz": {"min": 0.0}, "cl_zeta": {"min": 2.0}}})
    res = run_sweep(load_spec(spec_path), tmp_path / "out", client=client2, progress=False)
    text = res.report.read_text()
    summ = json.loads((tmp_path / "out" / "summary.json").read_text())
    assert summ["limits"]["f1_hz"]["exceed"] == 0 and summ["limits"]["cl_zeta"]["exceed"] == 4
    assert "steady_short/torque_fluctuation_pct" in summ["pd_hci_vs_none"]
    for section in ("## Outputs", "## Limits of interest", "Where PD-HCI stops beating"):
        assert section in text
    for png in ("histograms", "scatter", "campbell_band", "pd_hci_region"):
        assert (tmp_path / "out" / f"{png}.png").is_file()
    # the load factor reached the scenario: the mean half-shaft torque follows it
    _, cols = rows_of(res.results)
    ratio = np.array(cols["steady_short/none/torque_mean_nm"]) / np.array(
        cols["p.scenario.load_scale"])
    assert np.ptp(ratio) / np.mean(ratio) < 0.01


def _numba_cache_stats() -> tuple[int, int]:
    """(signatures loaded from the cache, signatures compiled here) of the plant kernels."""
    from ieds_plant import core

    kernels = [getattr(core, n) for n in dir(core) if hasattr(getattr(core, n), "stats")]
    return (sum(len(f.stats.cache_hits) for f in kernels),
            sum(len(f.stats.cache_misses) for f in kernels))


def test_workers_load_the_plant_kernels_from_the_shared_numba_cache(client2, short_scenarios):
    from ieds_uq.engine import make_context
    from ieds_uq.evaluate import warm_up
    from ieds_uq.spec import spec_from_dict

    spec = spec_from_dict({"scenarios": [str(short_scenarios[0])], "outputs": ["metrics"],
                           "controllers": ["pd-hci"]}, source="cache.yaml")
    ctx = make_context(spec)
    warm_up(ctx)                          # the client, as run_sweep does before submitting
    for hits, misses in client2.run(warm_up_and_stats, ctx).values():
        assert hits > 0 and misses == 0


def warm_up_and_stats(ctx) -> tuple[int, int]:
    from ieds_uq.evaluate import warm_up

    warm_up(ctx)
    return _numba_cache_stats()

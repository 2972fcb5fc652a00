"""Benchmark of the sweep engine for ``ieds bench`` (its targets).

The same samples (the paper set with the half-shaft stiffness and damping varied; modal,
2-DOF/margins and the 3 s steady scenario with PD-HCI per sample) run three ways: a bare loop
in this process, a local cluster of 1 worker and one of 2 workers. Cluster start-up is timed
apart; the rates count from the first submission to the last stored batch (Parquet included).
"""
from __future__ import annotations

import tempfile
import time
from pathlib import Path

from ieds_uq.engine import make_context, run_sweep
from ieds_uq.evaluate import evaluate_sample, warm_up
from ieds_uq.samplers import sample_table
from ieds_uq.spec import spec_from_dict

SPEC = {
    "name": "bench", "params": "paper", "scenarios": ["steady_3000rpm_40Nm"],
    "controllers": ["pd-hci"], "outputs": ["modes", "critical_speeds", "control", "metrics"],
    "sampler": {"method": "lhs", "samples": 16, "seed": 1},
    "parameters": {"drivetrain.k_a": {"dist": "uniform", "low": 0.9, "high": 1.1,
                                      "relative": True},
                   "drivetrain.c_a": {"dist": "uniform", "low": 0.7, "high": 1.3,
                                      "relative": True}},
}


def run(quick: bool = False) -> dict[str, float]:
    """Return the ``sweep_*`` keys (rates in samples/s, overhead in %, start-up in s).

    The machine is shared, so the bare loop, the 1-worker and the 2-worker sweep take turns
    within each round (3 rounds, 1 with ``quick``; both clusters started first) and the best of
    each is kept. ``sweep_overhead_per_sample_pct`` compares the 1-worker sweep with the bare
    loop; ``sweep_overhead_in_tasks_pct`` compares it with the samples' own time measured
    inside the tasks (the engine's cost alone: scheduling, transfer, Parquet), which the load of
    other processes on the machine biases much less.
    """
    from ieds_uq.engine import start_local_cluster

    spec = spec_from_dict(SPEC, source="ieds_uq.bench").with_samples(8 if quick else 16)
    ctx = make_context(spec)
    table = sample_table(spec)
    warm_up(ctx)
    rounds = 1 if quick else 3
    bare, in_tasks, startup = [], [], {}
    compute: dict[int, list[float]] = {1: [], 2: []}
    clusters = {}
    try:
        for n in (1, 2):
            t0 = time.perf_counter()
            clusters[n] = start_local_cluster(n)
            clusters[n][1].run(warm_up, ctx)
            startup[n] = time.perf_counter() - t0
        with tempfile.TemporaryDirectory(prefix="ieds_uq_bench_") as tmp:
            for r in range(rounds):
                t0 = time.perf_counter()
                for i in range(len(table)):
                    evaluate_sample(ctx, table.row(i))
                bare.append(time.perf_counter() - t0)
                for n in (1, 2):
                    res = run_sweep(spec, Path(tmp) / f"w{n}_{r}", client=clusters[n][1],
                                    progress=False, report=False)
                    compute[n].append(res.compute_s)
                    if n == 1:
                        in_tasks.append(res.overhead_pct)
    finally:
        for cluster, client in clusters.values():
            client.close()
            cluster.close()
    rate = {n: len(table) / min(compute[n]) for n in (1, 2)}
    return {
        "sweep_bare_loop_samples_per_s": len(table) / min(bare),
        "sweep_samples_per_s_1_worker": rate[1],
        "sweep_samples_per_s_2_workers": rate[2],
        "sweep_scaling_2_workers": rate[2] / rate[1],
        "sweep_overhead_per_sample_pct": 100.0 * (min(compute[1]) / min(bare) - 1.0),
        "sweep_overhead_in_tasks_pct": min(in_tasks),
        "sweep_cluster_startup_s": startup[2],
    }

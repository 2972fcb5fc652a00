"""The sweep engine on Dask distributed: the same code on a laptop and on a cluster.

Embedded default: a :class:`distributed.LocalCluster` of worker processes bound to 127.0.0.1
(one thread each, no dashboard). ``scheduler="tcp://HOST:PORT"`` runs the same sweep on an
existing cluster (``dask scheduler`` / ``dask worker``, or dask-jobqueue on SLURM).

Samples are batched into tasks (``batch_size``, or automatic from an estimate of a sample's
cost so the per-task scheduling cost stays a few per cent) and every completed batch is appended
to the store at once, so a killed client loses at most the batches in flight and ``resume``
computes only the missing samples. A worker that dies takes its running tasks with it; the
scheduler runs them again on the other workers, so no sample is lost. A task lost for good
(the scheduler gave up after repeated worker deaths) leaves its samples unstored: ``resume``
runs them.

The numba cache: the plant's kernels are ``cache=True``; every worker process loads them from
the same cache (``NUMBA_CACHE_DIR`` when set, the package's ``__pycache__`` otherwise) and the
client compiles them once before the workers start.
"""
from __future__ import annotations

import logging
import math
import os
import sys
import time
import warnings
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from ieds_uq.errors import StoreError, SweepError
from ieds_uq.evaluate import evaluate_batch, warm_up
from ieds_uq.samplers import SampleTable, sample_table
from ieds_uq.spec import SweepSpec
from ieds_uq.store import ResultStore, code_version

#: Target wall time of one task [s]: against ~5-10 ms of scheduling and storing per task.
TARGET_TASK_S = 0.5
#: Longest task aimed at [s] (progress and resume granularity).
MAX_TASK_S = 20.0
#: Rough cost of one simulated second of closed loop on one core [s] (bench: ~25x real time).
SIM_S_COST = 0.045


@dataclass
class SweepResult:
    """What a sweep did.

    Attributes:
        rows: rows in the results (all samples when complete).
        failed: rows stored with an error.
        computed: samples computed by this run (rows minus those resumed).
        resumed: samples found in the directory at start.
        lost: samples whose task was lost for good (not stored; ``--resume`` runs them).
        results: path of ``results.parquet`` (None when incomplete).
        report: path of ``report.md`` (None when not written).
        out_dir: the results directory.
        workers: worker threads the sweep ran on.
        batch_size: samples per task.
        startup_s: cluster start and warm-up [s].
        compute_s: first submission to last stored batch [s].
        wall_s: the whole call [s].
        eval_s: the samples' own time inside the tasks, summed over workers [s].
    """

    rows: int
    failed: int
    computed: int
    resumed: int
    lost: int
    results: Path | None
    report: Path | None
    out_dir: Path
    workers: int
    batch_size: int
    startup_s: float
    compute_s: float
    wall_s: float
    eval_s: float = 0.0

    @property
    def overhead_pct(self) -> float:
        """Engine cost (scheduling, transfer, Parquet) over the samples' own time [%]."""
        if self.eval_s <= 0:
            return math.nan
        return 100.0 * (self.compute_s * self.workers / self.eval_s - 1.0)

    @property
    def samples_per_s(self) -> float:
        """Samples computed per second of compute time."""
        return self.computed / self.compute_s if self.compute_s > 0 else math.nan

    def to_dict(self) -> dict[str, Any]:
        return {"rows": self.rows, "failed": self.failed, "computed": self.computed,
                "resumed": self.resumed, "lost": self.lost,
                "results": str(self.results) if self.results else None,
                "report": str(self.report) if self.report else None,
                "out": str(self.out_dir), "workers": self.workers,
                "batch_size": self.batch_size, "startup_s": self.startup_s,
                "compute_s": self.compute_s, "wall_s": self.wall_s,
                "samples_per_s": self.samples_per_s}

    @property
    def timing(self) -> dict[str, float]:
        """Engine overhead figures (not part of :meth:`to_dict`)."""
        return {"eval_s": self.eval_s, "overhead_pct": self.overhead_pct}


class Progress:
    """One stderr line: bar, count, per cent, rate, ETA, failures (redrawn at most 5 per s)."""

    def __init__(self, total: int, done: int = 0, *, label: str = "sweep",
                 stream=None, enabled: bool = True) -> None:
        self.total, self.done, self.failed, self.label = total, done, 0, label
        self.start_done = done
        self.stream = stream or sys.stderr
        self.enabled = enabled
        self.t0 = time.perf_counter()
        self._last = -1.0

    def update(self, n: int, failed: int = 0, *, final: bool = False) -> None:
        self.done += n
        self.failed += failed
        now = time.perf_counter()
        if not self.enabled or (not final and now - self._last < 0.2):
            return
        self._last = now
        el = now - self.t0
        rate = (self.done - self.start_done) / el if el > 0 else 0.0
        left = self.total - self.done
        eta = left / rate if rate > 0 else math.inf
        frac = self.done / self.total if self.total else 1.0
        bar = "#" * int(24 * frac) + "-" * (24 - int(24 * frac))
        eta_s = "--:--" if not math.isfinite(eta) else f"{int(eta) // 60:02d}:{int(eta) % 60:02d}"
        print(f"\r{self.label} [{bar}] {self.done}/{self.total} {100 * frac:3.0f} % "
              f"{rate:6.2f} samples/s ETA {eta_s} failed {self.failed}",
              end="\n" if final else "", file=self.stream, flush=True)


def make_context(spec: SweepSpec) -> dict[str, Any]:
    """What a worker needs to evaluate samples, as plain data (no files on the workers)."""
    ctx: dict[str, Any] = {"spec": spec.to_dict(), "digest": spec.digest(),
                           "params": None, "scenarios": []}
    if spec.model == "ieds":
        from ieds_controller.scenarios import load_scenario
        from ieds_plant.params import load_params

        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            ctx["params"] = load_params(spec.params, warn=False).to_dict()
        if "metrics" in spec.outputs:
            ctx["scenarios"] = [load_scenario(s).to_dict() for s in spec.scenarios]
    return ctx


def sample_cost_s(spec: SweepSpec, ctx: Mapping[str, Any]) -> float:
    """A rough estimate of one sample's cost on one core [s] (for the batch size)."""
    cost = float(spec.model_options.get("delay_s", 0.0))
    if spec.model == "ieds":
        cost += 0.008 * (("modes" in spec.outputs or "critical_speeds" in spec.outputs)
                         + 2 * ("control" in spec.outputs))
        if "metrics" in spec.outputs:
            sim = sum(s["duration_s"] for s in ctx["scenarios"]) * len(spec.controllers)
            cost += SIM_S_COST * sim
    return max(cost, 2e-5)


def auto_batch_size(todo: int, workers: int, cost_s: float) -> int:
    """Samples per task: at least ``TARGET_TASK_S`` of work, at most ``MAX_TASK_S``, and
    otherwise enough tasks for 16 per worker (load balance when a worker dies or is slow,
    progress, and little to recompute after a kill)."""
    lo = max(1, math.ceil(TARGET_TASK_S / cost_s))
    hi = max(lo, math.floor(MAX_TASK_S / cost_s))
    balance = math.ceil(todo / max(1, 16 * workers))
    return int(min(max(lo, balance), hi))


#: Dask settings of the sweep's workers. The statistical profiler samples every thread's stack
#: every 10 ms; the samples need no profile. The nanny exports MALLOC_TRIM_THRESHOLD_=65536 to
#: its workers, which also freezes glibc's dynamic mmap threshold: every numpy temporary above
#: 128 KiB is then mmapped and faulted in anew, and a closed-loop sample runs ~30 % slower than
#: in a plain process (measured here: 1.11 s -> 1.48 s for the same 8 samples). None unsets it.
WORKER_CONFIG = {"distributed.worker.profile.enabled": False,
                 "distributed.nanny.pre-spawn-environ.MALLOC_TRIM_THRESHOLD_": None}


def start_local_cluster(workers: int):
    """A LocalCluster of ``workers`` single-thread processes, every socket on 127.0.0.1 (the
    scheduler's HTTP routes on an ephemeral port), the profiler off (:data:`WORKER_CONFIG`)."""
    import dask
    from distributed import Client, LocalCluster

    dask.config.set(WORKER_CONFIG)
    cluster = LocalCluster(n_workers=workers, threads_per_worker=1, processes=True,
                           host="127.0.0.1", scheduler_port=0, dashboard_address="127.0.0.1:0",
                           silence_logs=logging.ERROR)
    return cluster, Client(cluster)


def run_sweep(spec: SweepSpec, out_dir: str | Path, *, workers: int | None = None,
              scheduler: str | None = None, client: Any = None, resume: bool = False,
              batch_size: int | None = None, progress: bool = True, report: bool = True,
              on_batch: Callable[[int], None] | None = None) -> SweepResult:
    """Run (or finish, with ``resume``) a sweep into ``out_dir``.

    Args:
        spec: the validated spec.
        out_dir: results directory (see :mod:`ieds_uq.store`).
        workers: local worker processes (default: the core count); ignored with a scheduler.
        scheduler: address of an existing cluster's scheduler (``tcp://HOST:PORT``).
        client: an existing :class:`distributed.Client` (Python API; tests share one).
        resume: finish the sweep already in ``out_dir`` without recomputing a stored sample.
        batch_size: samples per task (default: the spec's, else automatic).
        progress: draw the progress line on stderr.
        report: write ``report.md`` and the plots when the sweep completes.
        on_batch: called with the number of stored rows after every stored batch.

    Raises:
        StoreError: ``out_dir`` holds another sweep, or cannot be written.
        SweepError: no cluster could be reached.
    """
    t_start = time.perf_counter()
    out = Path(out_dir)
    table = sample_table(spec)
    ctx = make_context(spec)
    meta = {"digest": ctx["digest"], "spec": ctx["spec"], "rows": len(table),
            "code_version": code_version(), "keys": list(table.keys)}
    store = ResultStore(out, meta)
    done = store.open(resume)
    todo = [i for i in range(len(table)) if i not in done]
    own_client, cluster = client is None, None
    if spec.model == "ieds" and "metrics" in spec.outputs and todo:
        warm_up(ctx)              # compiles the numba kernels into the shared cache once
    if client is None:
        if scheduler:
            from distributed import Client

            try:
                client = Client(scheduler, timeout="15s")
            except (OSError, TimeoutError) as exc:
                raise SweepError(f"cannot reach the scheduler {scheduler}: {exc}") from None
        else:
            n = workers or os.cpu_count() or 1
            cluster, client = start_local_cluster(n)
    try:
        nthreads = sum(client.nthreads().values())
        if nthreads == 0:
            print("sweep: the cluster has no workers yet; the tasks wait for them",
                  file=sys.stderr)
            nthreads = 1
        if todo:
            client.run(warm_up, ctx)
        t_compute = time.perf_counter()
        bs = batch_size or spec.batch_size or auto_batch_size(
            len(todo), nthreads, sample_cost_s(spec, ctx))
        prog = Progress(len(table), len(done), label=f"sweep {spec.name}", enabled=progress)
        prog.update(0)
        lost, eval_s = _run_batches(client, ctx, table, todo, bs, store, prog, on_batch)
        compute_s = time.perf_counter() - t_compute
        prog.update(0, final=True)
    finally:
        if own_client:
            client.close()
            if cluster is not None:
                cluster.close()
    try:
        rows_table = store.read()
    except StoreError:                       # nothing stored at all (every task lost)
        rows_table = None
    rows = rows_table.num_rows if rows_table is not None else 0
    failed = int(rows_table.column("error").is_valid().to_numpy(zero_copy_only=False).sum()) \
        if rows_table is not None else 0
    results = rep = None
    if rows == len(table):
        results = store.consolidate()
        if report:
            from ieds_uq.report import write_report

            rep = write_report(out, spec=spec)
    return SweepResult(rows=rows, failed=failed, computed=len(todo) - lost, resumed=len(done),
                       lost=lost, results=results, report=rep, out_dir=out, workers=nthreads,
                       batch_size=bs, startup_s=t_compute - t_start, compute_s=compute_s,
                       wall_s=time.perf_counter() - t_start, eval_s=eval_s)


def _run_batches(client, ctx, table: SampleTable, todo: list[int], bs: int,
                 store: ResultStore, prog: Progress,
                 on_batch: Callable[[int], None] | None) -> tuple[int, float]:
    """Submit the batches, store each as it completes; return the samples lost for good and
    the samples' own time summed over the tasks."""
    from distributed import as_completed

    futures = []
    for j in range(0, len(todo), bs):
        ids = todo[j:j + bs]
        rows = [(i, int(table.seeds[i]), table.row(i)) for i in ids]
        futures.append(client.submit(evaluate_batch, ctx, rows, pure=False,
                                     key=f"sweep-{ctx['digest'][:10]}-{ids[0]}-{len(ids)}"))
    lost, eval_s = 0, 0.0
    stored = prog.done
    for fut in as_completed(futures):
        try:
            recs = fut.result()
        except Exception as exc:  # noqa: BLE001 - a lost task: its samples stay unstored
            n = int(fut.key.rsplit("-", 1)[1])
            lost += n
            print(f"\nsweep: a task of {n} samples was lost ({type(exc).__name__}: {exc}); "
                  f"--resume runs them", file=sys.stderr)
            continue
        store.append(recs)
        eval_s += sum(r.get("eval_s", 0.0) for r in recs)
        stored += len(recs)
        prog.update(len(recs), sum(r["error"] is not None for r in recs))
        fut.release()
        if on_batch is not None:
            on_batch(stored)
    return lost, eval_s

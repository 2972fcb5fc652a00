"""A real cluster: ``dask scheduler`` and two ``dask worker`` processes on 127.0.0.1, and
``ieds sweep --scheduler`` through them as its own process; a worker killed mid-sweep, then the
client killed mid-sweep and ``--resume``."""
from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pyarrow.parquet as pq
import pytest

pytestmark = pytest.mark.slow

IEDS = [sys.executable, "-m", "ieds_tools.cli"]


def _start(args: list[str], log: Path) -> subprocess.Popen:
    return subprocess.Popen(args, stdout=log.open("w"), stderr=subprocess.STDOUT,
                            start_new_session=True)


def _stop(proc: subprocess.Popen) -> None:
    if proc.poll() is None:
        os.killpg(proc.pid, signal.SIGTERM)
        try:
            proc.wait(10)
        except subprocess.TimeoutExpired:
            os.killpg(proc.pid, signal.SIGKILL)
            proc.wait(10)


def _wait(cond, timeout: float, what: str) -> None:
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        if cond():
            return
        time.sleep(0.05)
    raise AssertionError(f"timed out waiting for {what}")


def _worker(address: str, name: str, log_dir: Path) -> subprocess.Popen:
    return _start([sys.executable, "-m", "distributed.cli.dask_worker", address,
                   "--host", "127.0.0.1", "--nthreads", "1", "--no-nanny",
                   "--dashboard-address", "127.0.0.1:0",
                   "--name", name], log_dir / f"{name}.log")


def _n_workers(address: str) -> int:
    from distributed import Client

    with Client(address, timeout="10s") as c:
        return len(c.scheduler_info(n_workers=-1)["workers"])


@pytest.fixture
def cluster(tmp_path):
    """Scheduler + two workers as separate processes; yields (address, workers, log dir).

    Every socket on 127.0.0.1: ``--no-dashboard`` would still open the HTTP routes on
    0.0.0.0:8787 (scheduler) or 0.0.0.0:random (worker), ``--dashboard-address 127.0.0.1:0``
    does not."""
    sched_file = tmp_path / "scheduler.json"
    procs = [_start([sys.executable, "-m", "distributed.cli.dask_scheduler", "--host",
                     "127.0.0.1", "--port", "0", "--dashboard-address", "127.0.0.1:0",
                     "--scheduler-file",
                     str(sched_file)], tmp_path / "scheduler.log")]
    try:
        _wait(lambda: sched_file.is_file() and sched_file.stat().st_size > 0, 60, "scheduler")
        address = json.loads(sched_file.read_text())["address"]
        assert address.startswith("tcp://127.0.0.1:")
        workers = [_worker(address, f"w{i}", tmp_path) for i in range(2)]
        procs += workers
        _wait(lambda: _n_workers(address) == 2, 60, "two workers")
        yield address, workers, tmp_path
    finally:
        for p in reversed(procs):
            _stop(p)


def _spec(tmp_path: Path, n: int) -> Path:
    p = tmp_path / "cluster.yaml"
    p.write_text(f"""
name: cluster
outputs: [modes, critical_speeds, control]
model_options: {{delay_s: 0.02}}
batch_size: 5
sampler: {{method: lhs, samples: {n}, seed: 21}}
parameters:
  drivetrain.k_a: {{dist: uniform, low: 0.8, high: 1.2, relative: true}}
  drivetrain.c_a: {{dist: uniform, low: 0.7, high: 1.3, relative: true}}
""")
    return p


def _ids(out: Path) -> list[int]:
    ids: list[int] = []
    for f in sorted((out / "parts").glob("part-*.parquet")):
        ids += pq.read_table(f, columns=["sample_id"]).column("sample_id").to_pylist()
    return ids


def test_sweep_through_a_real_cluster(cluster):
    address, workers, tmp = cluster
    n = 120
    spec = _spec(tmp, n)

    # --samples 8 --json: one object with rows, failed, results, report
    out8 = tmp / "s8"
    proc = subprocess.run(IEDS + ["sweep", str(spec), "--samples", "8", "--scheduler", address,
                                  "--out", str(out8), "--json"],
                          capture_output=True, text=True, timeout=180)
    assert proc.returncode == 0, proc.stderr
    obj = json.loads(proc.stdout)
    assert obj["rows"] == 8 and obj["failed"] == 0 and obj["workers"] == 2
    assert Path(obj["results"]).is_file() and Path(obj["report"]).is_file()
    assert pq.read_table(obj["results"]).num_rows == 8
    assert "samples/s" in proc.stderr and "ETA" in proc.stderr      # the progress line

    # one worker killed mid-sweep: every sample still there, once
    out_a = tmp / "kill_worker"
    sweep = _start(IEDS + ["sweep", str(spec), "--scheduler", address, "--out", str(out_a),
                           "--json", "--no-report"], tmp / "sweep_a.log")
    _wait(lambda: len(_ids(out_a)) >= 15, 120, "the first batches")
    assert sweep.poll() is None and len(_ids(out_a)) < n, "the sweep ended before the kill"
    os.killpg(workers[0].pid, signal.SIGKILL)
    workers[0].wait(10)
    assert sweep.wait(180) == 0, (tmp / "sweep_a.log").read_text()
    obj = json.loads((tmp / "sweep_a.log").read_text().strip().splitlines()[-1])
    ids = _ids(out_a)
    assert obj["rows"] == n and obj["failed"] == 0 and obj["lost"] == 0
    assert sorted(ids) == list(range(n))

    # the client killed mid-sweep, then --resume: no sample computed or stored twice
    workers.append(_worker(address, "w2", tmp))
    _wait(lambda: _n_workers(address) == 2, 60, "the replacement worker")
    out_b = tmp / "kill_client"
    sweep = _start(IEDS + ["sweep", str(spec), "--scheduler", address, "--out", str(out_b),
                           "--no-report"], tmp / "sweep_b.log")
    _wait(lambda: len(_ids(out_b)) >= 15, 120, "the first batches")
    assert sweep.poll() is None, "the sweep ended before the kill"
    os.killpg(sweep.pid, signal.SIGKILL)
    sweep.wait(10)
    before = _ids(out_b)
    assert 15 <= len(before) < n, "the client finished before it was killed"
    proc = subprocess.run(IEDS + ["sweep", str(spec), "--scheduler", address, "--out",
                                  str(out_b), "--resume", "--json", "--no-report"],
                          capture_output=True, text=True, timeout=180)
    assert proc.returncode == 0, proc.stderr
    obj = json.loads(proc.stdout)
    after = _ids(out_b)
    assert obj["rows"] == n and obj["resumed"] == len(before)
    assert obj["computed"] == n - len(before)
    assert len(after) == n and sorted(after) == list(range(n))
    assert pq.read_table(obj["results"]).column("sample_id").to_pylist() == list(range(n))

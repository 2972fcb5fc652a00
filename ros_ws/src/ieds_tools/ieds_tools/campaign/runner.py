"""Running a campaign: one ``ieds launch`` per run, lockstep runs in parallel on Dask.

- **Runs**: cases with the same run inputs (profile, scenario, controller, mode, duration,
  rate, parameter set, overrides, run limits) share one run and its bag; each run is an
  ``ieds launch`` (``--record``, ``--log-dir``) forked from a fork server
  (:mod:`ieds_tools.launch.forkserver`: one per process that runs them, the campaign's or a
  Dask worker's; the node modules imported once), or a new process with
  ``IEDS_CAMPAIGN_SPAWN=exec``.
- **Parallel where it can be**: lockstep runs (sim, sim-can) are deterministic and run on the
  sweep's Dask engine (:func:`ieds_uq.engine.start_local_cluster`, or an existing cluster with
  ``scheduler``), at most one per worker thread, longest first, each on a ROS domain of its
  own from a :class:`DomainPool` (0-101). Real-time and hil runs run afterwards, one at a
  time, in this process. Two lockstep runs side by side do not pin their nodes to CPUs
  (``--pin-cpus off``): both would put their plants on the same CPU.
- **Directory**: ``OUT/<case>/result.json`` per case; a run lives in the directory of its
  first case: ``bag/`` (rosbag2), ``launch/`` (node logs), ``launch.log``, ``run.json``.
- **Resume**: a case whose ``result.json`` has the same key (hash of the case, its run's
  inputs, the files they read and the code version) and is not an error is not run again; a
  run whose ``run.json`` has the same run key and a bag is evaluated again without running.
- **Progress**: one line on stderr (runs done, verdicts so far, running, elapsed, ETA from the
  runs' estimated costs scaled by what the finished ones took).
"""
from __future__ import annotations

import json
import math
import os
import shutil
import subprocess
import sys
import threading
import time
from collections.abc import Callable, Sequence
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any, TextIO

from ieds_tools.campaign.evaluate import (
    ERROR,
    FAILED,
    INCONCLUSIVE,
    PASSED,
    CaseResult,
    RunInfo,
    evaluate_case,
)
from ieds_tools.campaign.spec import TIMEOUT_MARGIN_S, Campaign, Case, digest, input_files_digest
from ieds_tools.errors import CampaignError, LaunchError

if TYPE_CHECKING:
    from ieds_tools.launch.forkserver import ForkServer

#: ROS domain ids the campaign gives its runs (Fast DDS on Linux; the suite's range).
DOMAIN_RANGE = (0, 101)
#: Rough cost of one run: process start and bring-up [s] (forked from the fork server;
#: about 3 s more as new processes), lockstep speed by profile [steps/s] (the 2-core VM:
#: 3 000 steady sim, 1 200 sim-can, recorded), for the ETA and the order of the runs.
STARTUP_S = 1.0
LOCKSTEP_STEPS_PER_S = {"sim": 3000.0, "sim-can": 1200.0}
#: ``exec``: every run a new ``ieds launch`` process (the default ``fork``:
#: :func:`start_fork_server`).
SPAWN_ENV = "IEDS_CAMPAIGN_SPAWN"


class DomainPool:
    """ROS domain ids for the runs in flight: each one claimed on this machine while its run
    lasts (:func:`ieds_common.environment.claim_domain_id`: a lock file per id, so neither two
    runs of this campaign nor another suite or launch on the machine share one)."""

    def __init__(self, lo: int = 1, hi: int = DOMAIN_RANGE[1]) -> None:
        if not 0 <= lo <= hi:
            raise CampaignError(f"domain range {lo}..{hi} is empty")
        self.lo, self.hi = lo, hi

    def acquire(self) -> int:
        from ieds_common.environment import claim_domain_id
        from ieds_common.errors import DomainIdError

        try:
            return claim_domain_id(self.lo, self.hi)
        except DomainIdError as exc:
            raise CampaignError(str(exc)) from None

    def release(self, domain: int) -> None:
        from ieds_common.environment import release_domain_id

        release_domain_id(domain)


@dataclass
class RunPlan:
    """One run and the cases evaluated on it."""

    run_id: str                 # the directory of its first case
    key: str
    cases: list[Case]
    lockstep: bool
    estimate_s: float
    reuse: bool = False         # --resume: the bag is there, evaluate only

    @property
    def lead(self) -> Case:
        return self.cases[0]


@dataclass
class CampaignResult:
    """What a campaign did."""

    campaign: Campaign
    out_dir: Path
    results: list[CaseResult]
    wall_s: float
    workers: int
    code_version: str
    started: str
    runs: int = 0
    resumed: int = 0
    files: dict[str, str] = field(default_factory=dict)
    startup_s: float = 0.0          # the Dask cluster's start (part of wall_s)

    @property
    def ok(self) -> bool:
        """Every case passed (or failed where it was written to)."""
        return all(r.as_predicted for r in self.results)

    def counts(self) -> dict[str, int]:
        out = {v: 0 for v in (PASSED, FAILED, ERROR, INCONCLUSIVE)}
        out["expected_failures"] = 0
        for r in self.results:
            if r.expect_fail and r.verdict == FAILED:
                out["expected_failures"] += 1
            else:
                out[r.verdict] += 1
        return out

    def summary_line(self) -> str:
        c = self.counts()
        parts = [f"{c[PASSED]} passed"]
        if c["expected_failures"]:
            parts.append(f"{c['expected_failures']} failed as expected")
        parts += [f"{c[FAILED]} failed", f"{c[ERROR]} error", f"{c[INCONCLUSIVE]} inconclusive"]
        return (f"campaign {self.campaign.name}: {len(self.results)} cases: "
                f"{', '.join(parts)} ({self.wall_s:.0f} s, {self.runs} runs, "
                f"{self.resumed} resumed, {self.workers} worker(s))")

    def to_dict(self) -> dict[str, Any]:
        return {"campaign": self.campaign.name, "source": self.campaign.source,
                "out": str(self.out_dir), "ok": self.ok, "counts": self.counts(),
                "wall_s": self.wall_s, "workers": self.workers, "runs": self.runs,
                "resumed": self.resumed, "startup_s": self.startup_s,
                "code_version": self.code_version,
                "started": self.started, "files": self.files,
                "cases": [r.to_dict() for r in self.results]}


def code_version() -> str:
    """The code version in the resume keys (the checkout's commit, ``-dirty`` if changed)."""
    from ieds_uq.store import code_version as version

    return version()


def plan(campaign: Campaign, version: str) -> list[RunPlan]:
    """The runs of a campaign, in case order; cases with equal run inputs share one."""
    runs: dict[str, RunPlan] = {}
    for case in campaign.cases:
        key = digest([case.run_spec(), input_files_digest(case), version])
        if key in runs:
            runs[key].cases.append(case)
            continue
        steps = case.plant_time_s * (case.rate_hz or 1000.0)
        rate = LOCKSTEP_STEPS_PER_S.get(case.profile, min(LOCKSTEP_STEPS_PER_S.values()))
        est = STARTUP_S + (steps / rate if case.lockstep else case.plant_time_s)
        runs[key] = RunPlan(case.id, key, [case], case.lockstep, est)
    return list(runs.values())


def case_key(case: Case, run_key: str) -> str:
    return digest([case.criteria_spec(), run_key])


# --- one run --------------------------------------------------------------------------------


def launch_command(case: Case, run_dir: Path, pin_cpus: str = "auto") -> list[str]:
    """The ``ieds launch`` command line of a case's run."""
    cmd = [sys.executable, "-m", "ieds_tools.cli", "launch", case.profile,
           "--scenario", case.scenario, "--controller", case.controller, "--mode", case.mode,
           "--record", "bag", "--bag-dir", str(run_dir), "--overwrite", "--no-progress",
           "--log-dir", str(run_dir / "launch"), "--parameter-set", case.parameter_set,
           "--pin-cpus", pin_cpus]
    if case.duration_s is not None:
        cmd += ["--duration", repr(case.duration_s)]
    if case.rate_hz is not None:
        cmd += ["--rate", repr(case.rate_hz)]
    for node, params in case.set.items():
        for k, v in params.items():
            cmd += ["--set", f"{node}:{k}={json.dumps(v)}"]
    for k, lim in case.limits.items():
        cmd += ["--limit", f"{k}={lim!r}"]
    return cmd


def execute_run(case: Case, run_dir: Path, domain: int, pin_cpus: str = "auto",
                server: ForkServer | None = None) -> RunInfo:
    """Run ``ieds launch`` for ``case`` on ROS domain ``domain``; output to
    ``run_dir/launch.log``. Never raises for a failed run (its exit code says it).

    Args:
        case: the run's lead case.
        run_dir: the run's directory.
        domain: its ROS domain id.
        pin_cpus: ``--pin-cpus``.
        server: fork the run from this fork server (the node modules imported once; the
            launcher then forks its nodes in lockstep), or start it as a new process (None,
            or a server that has stopped: said in the log). A server that fails is closed and
            the run started as a new process.
    """
    from ieds_common.environment import DOMAIN_ENV, local_ros_env

    run_dir.mkdir(parents=True, exist_ok=True)
    for stale in (run_dir / "bag", run_dir / "launch"):
        if stale.exists():
            shutil.rmtree(stale)
    env = local_ros_env()
    env[DOMAIN_ENV] = str(domain)
    log = run_dir / "launch.log"
    timeout = case.timeout_s or (TIMEOUT_MARGIN_S + 20.0 * case.plant_time_s)
    cmd = launch_command(case, run_dir, pin_cpus)
    forked = server is not None and server.alive()
    log.write_text("$ " + " ".join(cmd) + f"\n# ROS_DOMAIN_ID={domain}"
                   + (" (forked from the fork server)" if forked else "") + "\n")
    t0 = time.perf_counter()
    code = None
    if forked:
        assert server is not None
        try:
            code = server.run(cmd[3:], env, log, timeout)
        except LaunchError as exc:
            with open(log, "a") as fh:
                fh.write(f"# {exc}; the run starts again as a new process\n")
    if code is None:
        with open(log, "a") as fh:
            try:
                code = subprocess.run(cmd, env=env, stdout=fh, stderr=subprocess.STDOUT,
                                      text=True, timeout=timeout).returncode
            except subprocess.TimeoutExpired:
                code = 124
    wall = time.perf_counter() - t0
    text = log.read_text(errors="replace").splitlines()
    status = [ln for ln in text if ln.startswith("[launch] ok") or "FAILED" in ln[:40]
              or ln.startswith("ieds launch: error")]
    msg = status[-1] if status else (f"timed out after {timeout:.0f} s" if code == 124
                                     else (text[-1] if text else ""))
    return _run_info(code, msg, run_dir, wall, log)


#: ``run_and_evaluate``'s ``server`` in a Dask task: the worker thread's own fork server.
WORKER_SERVER = "worker"
_SERVERS = threading.local()     # a worker thread's fork server (None: none could start)


def start_fork_server() -> ForkServer | None:
    """A new :class:`~ieds_tools.launch.forkserver.ForkServer` (about 1.3 s: the imports each
    run would otherwise repeat in four processes); None with ``IEDS_CAMPAIGN_SPAWN=exec`` or
    where it cannot start (said on stderr: the runs are then new processes)."""
    if os.environ.get(SPAWN_ENV, "fork") == "exec":
        return None
    from ieds_tools.launch.forkserver import ForkServer

    try:
        return ForkServer()
    except (OSError, ValueError, LaunchError) as exc:
        print(f"[campaign] no fork server ({exc}): each run starts its processes",
              file=sys.stderr)
        return None


def worker_fork_server() -> ForkServer | None:
    """This thread's fork server for the runs of the Dask tasks it runs: started at the first,
    again after one stopped, kept for the thread's life (a local cluster's workers live as
    long as their campaign; a worker with several threads has one per thread, so its runs
    stay side by side)."""
    server: ForkServer | None = getattr(_SERVERS, "server", None)
    if server is not None and server.alive():
        return server
    if getattr(_SERVERS, "tried", False) and server is None:
        return None                  # could not start before: not again for every run
    server = start_fork_server()
    _SERVERS.server, _SERVERS.tried = server, True
    if server is not None:
        import atexit

        atexit.register(server.close)
    return server


def _run_info(code: int, msg: str, run_dir: Path, wall: float, log: Path,
              reused: bool = False) -> RunInfo:
    bag = run_dir / "bag"
    info = RunInfo(code, msg.removeprefix("[launch] "), str(bag) if bag.is_dir() else "",
                   None, "", wall, str(log), str(run_dir / "launch"), reused)
    if bag.is_dir() and (bag / "metadata.yaml").is_file():
        from ieds_common.paramfile import load_yaml

        meta = load_yaml((bag / "metadata.yaml").read_text()) or {}
        custom = (meta.get("rosbag2_bagfile_information") or {}).get("custom_data") or {}
        if "ieds.run.valid" in custom:
            info.valid = custom["ieds.run.valid"] == "true"
            info.reasons = str(custom.get("ieds.run.reasons") or "")
    if code == 5 and info.valid is None:       # invalid run, verdict not in the bag
        info.valid, info.reasons = False, info.message
    return info


def run_and_evaluate(run: RunPlan, out_dir: str, domain: int, pin_cpus: str,
                     version: str, server: ForkServer | None | str = WORKER_SERVER,
                     ) -> list[dict[str, Any]]:
    """One run and its cases' verdicts: the Dask task (``server`` :data:`WORKER_SERVER`: the
    runs go through :func:`worker_fork_server`), also run in-process with the campaign's
    ``server``."""
    out = Path(out_dir)
    run_dir = out / run.run_id
    if run.reuse:
        meta = json.loads((run_dir / "run.json").read_text())
        info = _run_info(int(meta["returncode"]), str(meta.get("message", "")), run_dir,
                         float(meta.get("wall_s", 0.0)), run_dir / "launch.log", reused=True)
    else:
        fork = worker_fork_server() if isinstance(server, str) else server
        info = execute_run(run.lead, run_dir, domain, pin_cpus, fork)
        (run_dir / "run.json").write_text(json.dumps(
            {"key": run.key, "code_version": version, "domain": domain, **asdict(info)},
            indent=2))
    results = []
    for case in run.cases:
        case_dir = out / case.id
        case_dir.mkdir(parents=True, exist_ok=True)
        res = evaluate_case(case, info, case_dir)
        res.key, res.run_id = case_key(case, run.key), run.run_id
        res.case = {"profile": case.profile, "scenario": case.scenario,
                    "controller": case.controller, "mode": case.mode,
                    "description": case.description, "lockstep": case.lockstep}
        (case_dir / "result.json").write_text(json.dumps(res.to_dict(), indent=2,
                                                         default=_json_default))
        results.append(res.to_dict())
    return results


def _json_default(o: Any) -> Any:
    try:
        f = float(o)
    except (TypeError, ValueError):
        return str(o)
    return f if math.isfinite(f) else None


# --- the campaign ---------------------------------------------------------------------------


class Progress:
    """``[campaign] 3/9 runs, 4 passed 1 failed; running a, b; 0:41, ETA 1:10`` on stderr."""

    def __init__(self, runs: Sequence[RunPlan], workers: int, stream: TextIO,
                 enabled: bool = True) -> None:
        self.total = len(runs)
        self.estimate = {r.run_id: r.estimate_s for r in runs}
        self.left_s = sum(self.estimate.values())
        self.workers = max(1, workers)
        self.stream, self.enabled = stream, enabled
        self.t0 = time.perf_counter()
        self.done = 0
        self.done_est_s = 0.0
        self.running: list[str] = []
        self.verdicts: dict[str, int] = {}
        self._tty = bool(getattr(stream, "isatty", lambda: False)())
        self._last = 0.0

    def start(self, run_id: str) -> None:
        self.running.append(run_id)
        self.draw()

    def finish(self, run_id: str, results: Sequence[CaseResult]) -> None:
        if run_id in self.running:
            self.running.remove(run_id)
        self.done += 1
        self.done_est_s += self.estimate.get(run_id, 0.0)
        self.left_s -= self.estimate.get(run_id, 0.0)
        for r in results:
            self.verdicts[r.outcome] = self.verdicts.get(r.outcome, 0) + 1
        self.draw(force=True)

    def eta_s(self) -> float:
        el = time.perf_counter() - self.t0
        scale = el / self.done_est_s if self.done_est_s > 0 else 1.0 / self.workers
        return max(0.0, self.left_s * scale)

    def draw(self, force: bool = False, final: bool = False) -> None:
        now = time.perf_counter()
        if not self.enabled or (not force and not final and now - self._last < 5.0):
            return
        self._last = now
        el = now - self.t0
        verdicts = ", ".join(f"{n} {v}" for v, n in sorted(self.verdicts.items())) or "-"
        running = f"; running {', '.join(self.running)}" if self.running else ""
        eta = "" if final else f", ETA {_mmss(self.eta_s())}"
        line = (f"[campaign] {self.done}/{self.total} runs ({verdicts}){running}; "
                f"{_mmss(el)}{eta}")
        end = "\n" if final or not self._tty else ""
        self.stream.write(("\r\033[K" if self._tty else "") + line + end)
        self.stream.flush()


def _mmss(s: float) -> str:
    s = int(round(s))
    return f"{s // 60}:{s % 60:02d}"


def run_campaign(campaign: Campaign, out_dir: str | os.PathLike[str], *, workers: int = 1,
                 scheduler: str | None = None, resume: bool = False,
                 stop_on_fail: bool = False, progress: bool = True,
                 stream: TextIO | None = None, domains: DomainPool | None = None,
                 on_result: Callable[[CaseResult], None] | None = None) -> CampaignResult:
    """Run (or, with ``resume``, finish) a campaign into ``out_dir`` (module docstring).

    Args:
        campaign: the validated campaign.
        out_dir: results directory.
        workers: parallel lockstep runs on a local Dask cluster (1: one at a time, in this
            process, no cluster).
        scheduler: run the lockstep runs on an existing Dask cluster (``tcp://HOST:PORT``);
            the workers must see ``out_dir`` at the same path.
        resume: keep the cases already done with the same inputs.
        stop_on_fail: submit no further run after a case that is not as predicted (the rest
            are inconclusive: not run).
        progress: the progress line on ``stream`` (default stderr).
        domains: the ROS domain ids to use (default :class:`DomainPool` over 0-101).
        on_result: called with each case's result as it comes.
    """
    import datetime

    if workers < 1:
        raise CampaignError(f"--workers must be >= 1, got {workers}")
    stream = sys.stderr if stream is None else stream
    t_start = time.perf_counter()
    started = datetime.datetime.now().astimezone().isoformat(timespec="seconds")
    out = Path(out_dir).resolve()
    out.mkdir(parents=True, exist_ok=True)
    version = code_version()
    runs = plan(campaign, version)
    done: dict[str, CaseResult] = {}
    todo: list[RunPlan] = []
    for run in runs:
        keys = {c.id: case_key(c, run.key) for c in run.cases}
        if resume:
            for c in run.cases:
                prev = _previous(out / c.id / "result.json")
                if prev is not None and prev.key == keys[c.id] and prev.verdict != ERROR:
                    prev.resumed = True
                    done[c.id] = prev
            if all(c.id in done for c in run.cases):
                continue
            meta = _previous_run(out / run.run_id / "run.json")
            run.reuse = bool(meta and meta.get("key") == run.key
                             and (out / run.run_id / "bag").is_dir())
        todo.append(run)
    pool = domains or DomainPool()
    parallel = [r for r in todo if r.lockstep and not r.reuse]
    serial = [r for r in todo if r not in parallel]
    n_workers = 1
    prog = Progress(todo, n_workers, stream, progress)
    results: dict[str, CaseResult] = dict(done)
    stopped: list[str] = []
    startup = [0.0]

    def collect(run: RunPlan, dicts: Sequence[dict[str, Any]]) -> None:
        rs = [CaseResult.from_dict(d) for d in dicts]
        for r in rs:
            results[r.id] = r
            if on_result is not None:
                on_result(r)
            if stop_on_fail and not r.as_predicted and not stopped:
                stopped.append(r.id)
        prog.finish(run.run_id, rs)

    if scheduler or (workers > 1 and len(parallel) > 1):
        n_workers = _run_on_dask(parallel, out, pool, version, workers, scheduler, prog,
                                 collect, stopped, startup)
    else:
        serial = [r for r in todo if r in parallel] + serial
    server, started_server = None, False        # the runs of this process: one fork server
    try:
        for run in serial:                      # one at a time: real time, hil, reused bags
            if stopped:
                break
            if not started_server and not run.reuse:
                server, started_server = start_fork_server(), True
            dom = pool.acquire()
            try:
                prog.start(run.run_id)
                collect(run, run_and_evaluate(run, str(out), dom, "auto", version, server))
            finally:
                pool.release(dom)
    finally:
        if server is not None:
            server.close()
    for run in todo:                            # --stop-on-fail: what was not run
        for c in run.cases:
            if c.id not in results:
                results[c.id] = CaseResult(c.id, INCONCLUSIVE,
                                           f"not run: --stop-on-fail after case {stopped[0]} "
                                           f"was not as predicted",
                                           expect_fail=c.expect_fail)
    prog.draw(final=True)
    ordered = [results[c.id] for c in campaign.cases]
    res = CampaignResult(campaign, out, ordered, time.perf_counter() - t_start, n_workers,
                         version, started, runs=sum(1 for r in todo if not r.reuse),
                         resumed=len(done), startup_s=startup[0])
    (out / "campaign.json").write_text(json.dumps(res.to_dict(), indent=2,
                                                  default=_json_default))
    return res


def _run_on_dask(runs: Sequence[RunPlan], out: Path, pool: DomainPool, version: str,
                 workers: int, scheduler: str | None, prog: Progress,
                 collect: Callable[[RunPlan, Sequence[dict[str, Any]]], None],
                 stopped: list[str], startup: list[float]) -> int:
    """The lockstep runs on a Dask cluster, at most one per worker thread in flight (each on
    its own domain); returns the worker threads used (``startup[0]``: the cluster's start
    [s])."""
    import importlib

    from ieds_uq.engine import start_local_cluster

    t0 = time.perf_counter()
    dist: Any = importlib.import_module("distributed")     # untyped: taken as Any
    cluster = None
    client: Any
    if scheduler:
        try:
            client = dist.Client(scheduler, timeout="15s")
        except (OSError, TimeoutError) as exc:
            raise CampaignError(f"cannot reach the Dask scheduler {scheduler}: {exc}") from None
    else:
        cluster, client = start_local_cluster(workers)
    try:
        slots = max(1, sum(client.nthreads().values()))
        startup[0] = time.perf_counter() - t0
        pin = "off" if slots > 1 else "auto"
        # the longest first (LPT): the last run to finish is then a short one, not a long one
        # alone on one worker while the others idle
        queue = sorted(runs, key=lambda r: -r.estimate_s)
        inflight: dict[Any, tuple[RunPlan, int]] = {}
        ac = dist.as_completed()

        def submit() -> None:
            while queue and len(inflight) < slots and not stopped:
                run = queue.pop(0)
                dom = pool.acquire()
                fut = client.submit(run_and_evaluate, run, str(out), dom, pin, version,
                                    pure=False, key=f"campaign-{run.run_id}-{run.key[:8]}")
                inflight[fut] = (run, dom)
                ac.add(fut)
                prog.start(run.run_id)

        submit()
        for fut in ac:
            run, dom = inflight.pop(fut)
            pool.release(dom)
            try:
                dicts = fut.result()
            except Exception as exc:  # noqa: BLE001 - a lost task: its cases are errors
                dicts = [CaseResult(c.id, ERROR, f"the run's task was lost: "
                                    f"{type(exc).__name__}: {exc}",
                                    expect_fail=c.expect_fail).to_dict() for c in run.cases]
            collect(run, dicts)
            submit()
        return slots
    finally:
        client.close()
        if cluster is not None:
            cluster.close()


def _previous(path: Path) -> CaseResult | None:
    try:
        return CaseResult.from_dict(json.loads(path.read_text()))
    except (OSError, ValueError, TypeError):
        return None


def _previous_run(path: Path) -> dict[str, Any] | None:
    try:
        data = json.loads(path.read_text())
    except (OSError, ValueError):
        return None
    return data if isinstance(data, dict) else None

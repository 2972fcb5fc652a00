"""Verdicts: a case's criteria checked on its run's bag (ROS-free).

- **metrics**: the Section 4.1 metrics of the run, computed from the bag with the code the
  offline runner and the demo use (:func:`ieds_tools.bag_runs.run_from_bag`,
  :func:`ieds_controller.paper_results.run_metrics`), so a key means what
  ``ieds simulate --json`` means by it;
- **signal windows**: every sample of a signal (:mod:`ieds_tools.bags.signals`) in a window
  within its bounds;
- **reference**: the Section 4.2 comparison of the run (B) with a reference bag (A)
  (:func:`ieds_tools.bags.compare.compare_bags`).

The verdict (:func:`verdict`): **error** when the run did not complete or a criterion could
not be computed (why), **inconclusive** when the run broke its timing or integrity limits and
the case requires a valid run (``run_valid``, the default), else **failed** when a check
failed (which one, the value, the limit and by how much) and **passed** when none did. A case
written as expected to fail (``expect_fail``) is *as predicted* when it failed, and a failure
of the prediction when it passed.
"""
from __future__ import annotations

import functools
import math
from collections.abc import Mapping, Sequence
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

from ieds_tools.campaign.spec import SIGNALS, Case, Limit

PASSED, FAILED, ERROR, INCONCLUSIVE = "passed", "failed", "error", "inconclusive"
VERDICTS = (PASSED, FAILED, ERROR, INCONCLUSIVE)


@dataclass(frozen=True)
class Check:
    """One checked bound.

    Attributes:
        kind: ``metric`` | ``signal`` | ``reference``.
        name: what was checked (``torque_fluctuation_pct``, ``motor_speed_rpm 2-2.5 s``,
            ``reference motor_speed r2``).
        bound: ``min`` or ``max``.
        limit: the bound's value.
        limit_source: where the bound came from (``"2.2"``, ``"paper PD-HCI"``).
        value: the measured value (the extreme sample for a signal window).
        passed: within the bound.
        detail: where (``at t = 2.213 s``), or empty.
    """

    kind: str
    name: str
    bound: str
    limit: float
    limit_source: str
    value: float
    passed: bool
    detail: str = ""

    @property
    def margin(self) -> float:
        """How far inside (> 0) or outside (< 0) the bound the value is."""
        return (self.value - self.limit) if self.bound == "min" else (self.limit - self.value)

    def message(self) -> str:
        """``torque_fluctuation_pct = 1.939 > max 0.01 (by 1.929)`` (a failure says by how
        much, a pass its margin)."""
        ok = self.passed
        op = (">=" if ok else "<") if self.bound == "min" else ("<=" if ok else ">")
        lim = Limit(self.limit, self.limit_source).describe()
        tail = f" (margin {self.margin:.4g})" if ok else f" (by {-self.margin:.4g})"
        where = f" {self.detail}" if self.detail else ""
        return f"{self.name} = {self.value:.6g}{where} {op} {self.bound} {lim}{tail}"


@dataclass
class RunInfo:
    """How a run ended (from the launcher's exit and the bag's metadata).

    Attributes:
        returncode: ``ieds launch``'s exit code (0 ok, 5 completed but invalid).
        message: its last status line.
        bag: the recorded bag directory ('' when none).
        valid: the run kept its limits (``ieds.run.valid``); None when unknown.
        reasons: why it did not.
        wall_s: wall time of the run [s].
        log: the launcher's output file.
        log_dir: the nodes' logs.
        reused: the bag of an earlier campaign run with the same inputs (``--resume``).
    """

    returncode: int
    message: str = ""
    bag: str = ""
    valid: bool | None = None
    reasons: str = ""
    wall_s: float = 0.0
    log: str = ""
    log_dir: str = ""
    reused: bool = False


@dataclass
class CaseResult:
    """The outcome of one case (``result.json``; one JUnit testcase)."""

    id: str
    verdict: str
    reason: str
    checks: list[dict[str, Any]] = field(default_factory=list)
    metrics: dict[str, float] = field(default_factory=dict)
    expect_fail: str | None = None
    run: dict[str, Any] = field(default_factory=dict)
    plots: list[str] = field(default_factory=list)
    key: str = ""
    run_id: str = ""
    resumed: bool = False
    case: dict[str, Any] = field(default_factory=dict)

    @property
    def as_predicted(self) -> bool:
        """Passed, or failed as the case said it would."""
        if self.expect_fail:
            return self.verdict == FAILED
        return self.verdict == PASSED

    @property
    def outcome(self) -> str:
        """The verdict as shown: ``passed``, ``failed (expected)``, ``passed (expected to
        fail)``, ``error``, ``inconclusive``."""
        if self.expect_fail and self.verdict == FAILED:
            return "failed (expected)"
        if self.expect_fail and self.verdict == PASSED:
            return "passed (expected to fail)"
        return self.verdict

    def to_dict(self) -> dict[str, Any]:
        d = asdict(self)
        d["as_predicted"] = self.as_predicted
        d["outcome"] = self.outcome
        return d

    @classmethod
    def from_dict(cls, d: Mapping[str, Any]) -> CaseResult:
        names = set(cls.__dataclass_fields__)
        return cls(**{k: v for k, v in d.items() if k in names})


def check_bounds(kind: str, name: str, value: float, lo: Limit | None, hi: Limit | None,
                 detail_lo: str = "", detail_hi: str = "", value_lo: float | None = None,
                 ) -> list[Check]:
    """The checks of ``lo <= value <= hi`` (``value_lo``: the value tested against ``lo`` when
    it differs, e.g. a window's minimum sample)."""
    out = []
    if lo is not None:
        v = value if value_lo is None else value_lo
        out.append(Check(kind, name, "min", lo.value, lo.source, float(v),
                         bool(v >= lo.value), detail_lo))
    if hi is not None:
        out.append(Check(kind, name, "max", hi.value, hi.source, float(value),
                         bool(value <= hi.value), detail_hi))
    return out


def check_metrics(case: Case, metrics: Mapping[str, float]) -> list[Check]:
    """The metric limits of ``case`` against the run's metrics.

    Raises:
        ValueError: a limited metric is missing or not finite (the run cannot give it).
    """
    out: list[Check] = []
    for m in case.metrics:
        v = metrics.get(m.key)
        if not isinstance(v, (int, float)) or not math.isfinite(v):
            raise ValueError(f"metric {m.key} is {v!r} for this run (too short for the "
                             f"scenario's windows?)")
        out += check_bounds("metric", m.key, float(v), m.min, m.max)
    return out


def check_signals(case: Case, signals: Any) -> list[Check]:
    """The signal windows of ``case`` on the bag's :class:`~ieds_tools.bags.signals.BagSignals`.

    Raises:
        ValueError: a signal is not in the bag or has no sample in its window.
    """
    out: list[Check] = []
    for w in case.signals:
        attr, unit = SIGNALS[w.signal]
        s = getattr(signals, attr, None)
        if s is None or len(s) == 0:
            raise ValueError(f"signal {w.signal} is not in the bag")
        win = s.window(w.from_s, w.to_s)
        if len(win) == 0:
            raise ValueError(f"signal {w.signal} has no sample in {w.from_s:g}..{w.to_s:g} s "
                             f"(the bag spans {s.t[0]:.3f}..{s.t[-1]:.3f} s)")
        i_lo, i_hi = int(win.v.argmin()), int(win.v.argmax())
        name = f"{w.signal} {w.from_s:g}-{w.to_s:g} s"
        out += check_bounds(
            "signal", name, float(win.v[i_hi]),
            None if w.min is None else Limit(w.min, f"{w.min:.6g}"),
            None if w.max is None else Limit(w.max, f"{w.max:.6g}"),
            detail_lo=f"(min at t = {win.t[i_lo]:.4f} s)",
            detail_hi=f"(max at t = {win.t[i_hi]:.4f} s)", value_lo=float(win.v[i_lo]))
    return out


def check_reference(case: Case, result: Any) -> list[Check]:
    """The reference limits of ``case`` on a :class:`~ieds_tools.bags.compare.CompareResult`."""
    out = []
    assert case.reference is not None
    for sig, key, bound, is_min in case.reference.limits:
        v = float(result.signals[sig][key])
        lim = Limit(bound, f"{bound:.6g}")
        name = f"reference {sig} {key}"
        out += check_bounds("reference", name, v, lim if is_min else None,
                            None if is_min else lim)
    return out


def verdict(checks: Sequence[Check], run: RunInfo, case: Case,
            error: str | None = None) -> tuple[str, str]:
    """``(verdict, reason)`` of a case (module docstring)."""
    if error:
        return ERROR, error
    failed = [c for c in checks if not c.passed]
    if run.valid is False and case.run_valid:
        tail = f"; the checks would say {'; '.join(c.message() for c in failed)}" if failed \
            else ""
        return INCONCLUSIVE, f"run invalid: {run.reasons or run.message}{tail}"
    if failed:
        return FAILED, "; ".join(c.message() for c in failed)
    return PASSED, f"{len(checks)} check(s) within their limits"


def evaluate_case(case: Case, run: RunInfo, case_dir: Path, *, plots: bool = True
                  ) -> CaseResult:
    """Check ``case`` on the bag of ``run``; write its plots into ``case_dir``.

    Never raises for a bad run or an unreadable bag: that is the ``error`` verdict with the
    reason.
    """
    from ieds_tools.run_grade import EXIT_INVALID_RUN

    base = CaseResult(case.id, ERROR, "", expect_fail=case.expect_fail, run=asdict(run))
    if run.returncode not in (0, EXIT_INVALID_RUN):
        base.reason = (f"the run failed (ieds launch exit {run.returncode}): "
                       f"{run.message or 'no message'} (log {run.log})")
        return base
    if not run.bag or not Path(run.bag).is_dir():
        base.reason = f"the run left no bag ({run.bag or 'none'}; log {run.log})"
        return base
    checks: list[Check] = []
    sim_run = signals = compare = None
    error = None
    try:
        sim_run, base.metrics = _metrics(case, run.bag)
    except Exception as exc:  # noqa: BLE001 - a metric that cannot be computed: the reason
        if case.metrics:
            error = f"metrics: {type(exc).__name__}: {exc}"
    try:
        if case.metrics and error is None:
            checks += check_metrics(case, base.metrics)
        if case.signals and error is None:
            from ieds_tools.bags.signals import extract_signals

            signals = extract_signals(run.bag)
            checks += check_signals(case, signals)
        if case.reference is not None and error is None:
            from ieds_tools.bags.compare import CompareOptions, compare_bags

            ref = case.reference
            compare = compare_bags(ref.bag, run.bag, CompareOptions(**ref.options),
                                   metrics=False)
            checks += check_reference(case, compare[0])
    except Exception as exc:  # noqa: BLE001 - reported as the case's error
        error = f"{type(exc).__name__}: {exc}"
    base.verdict, base.reason = verdict(checks, run, case, error)
    base.checks = [{**asdict(c), "message": c.message()} for c in checks]
    if plots and error is None and checks:
        from ieds_tools.campaign.plots import write_case_plots

        try:
            base.plots = [str(p) for p in write_case_plots(case, checks, case_dir, sim_run,
                                                           signals, compare)]
        except Exception as exc:  # noqa: BLE001 - a plot never changes a verdict
            base.reason += f" (plot failed: {type(exc).__name__}: {exc})"
    return base


def _metrics(case: Case, bag: str) -> tuple[Any, dict[str, float]]:
    """The run rebuilt from the bag and its Section 4.1 metrics (computed once for the cases
    that share a run)."""
    return _bag_metrics(bag, case.scenario, case.parameter_set, case.controller)


@functools.lru_cache(maxsize=2)
def _bag_metrics(bag: str, scenario_ref: str, parameter_set: str, controller: str
                 ) -> tuple[Any, dict[str, float]]:
    import warnings

    from ieds_controller.paper_results import run_metrics
    from ieds_controller.scenarios import load_scenario
    from ieds_plant.params import load_params
    from ieds_tools.bag_runs import run_from_bag

    scenario = load_scenario(scenario_ref)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        params = load_params(parameter_set, warn=False)
    sim_run = run_from_bag(bag, mode=controller, scenario=scenario.name)
    metrics = {k: float(v) for k, v in run_metrics(sim_run, scenario, params).items()}
    return sim_run, metrics

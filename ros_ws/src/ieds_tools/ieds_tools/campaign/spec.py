"""Campaign files: a list of cases, each a run and its pass criteria, checked before anything
starts (ROS-free).

A campaign file (YAML)::

    name: my_campaign
    description: ...
    defaults: {profile: sim, mode: lockstep}          # merged into every case
    cases:
      - id: steady-pd-hci
        profile: sim                 # sim | sim-can | sim-can-2p | hil | a profile YAML
        scenario: steady_3000rpm_40Nm
        controller: pd-hci           # none | pd | hci | pd-hci
        mode: lockstep               # lockstep | realtime (hil: real time only)
        duration_s: 3.0              # default: the scenario's
        rate_hz: 1000                # default: the parameter files'
        parameter_set: paper         # paper | consistent | a parameter YAML
        set: {plant_node: {fallback: hold}}         # node parameter overrides (--set)
        limits: {deadline_miss_pct: 2.0}            # run limits (--limit)
        expect_fail: "why"           # a case expected to fail: reported, not hidden
        expect:
          run_valid: true            # default: an invalid run is inconclusive
          metrics:                   # keys as `ieds simulate --json` emits them
            torque_fluctuation_pct: {max: 2.2}
            thd_pct: {max: {paper: pd-hci}}                  # the paper's PD-HCI value
            speed_fluctuation_pct: {min: {paper: none, factor: 0.8}}
          signals:
            - {signal: motor_speed_rpm, from_s: 2.0, to_s: 2.5, min: 2990, max: 3010}
          reference:                 # a comparison with a reference bag (ieds compare)
            bag: ../bags/reference/x     # relative to the campaign file
            align: load-step             # and align_threshold, remove_offset, offset_window,
            remove_offset: [torque]      # window: the options of `ieds compare`
            r2_min: {motor_speed: 0.99}
            mae_max: {half_shaft_torque: 20.0}     # also rmse_max, max_error_max

Everything is checked when the file is loaded (:func:`load_campaign`): unknown keys, profiles,
scenarios, controller modes, metric keys (per scenario: a settling time needs a load step),
signal names, paper references and reference bags, so a bad file fails before the first run.
"""
from __future__ import annotations

import hashlib
import json
import math
import os
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from ieds_tools.errors import CampaignError

#: Packaged campaigns (``ieds campaign NAME``).
CAMPAIGN_DIR = Path(__file__).resolve().parent.parent / "config" / "campaigns"

#: Signal names of the signal windows -> (:class:`ieds_tools.bags.signals.BagSignals`
#: attribute, unit); the unit is in the name, as everywhere in the suite.
SIGNALS: dict[str, tuple[str, str]] = {
    "motor_speed_rpm": ("motor_speed", "rpm"),
    "vehicle_speed_kmh": ("vehicle_speed", "km/h"),
    "acceleration_m_s2": ("acceleration", "m/s^2"),
    "half_shaft_torque_nm": ("half_shaft_torque", "N*m"),
    "motor_torque_nm": ("motor_torque", "N*m"),
    "speed_reference_rad_s": ("speed_reference", "rad/s"),
    "load_reference_nm": ("load_reference", "N*m"),
    "omega_e_rad_s": ("omega_e", "rad/s"),
}
#: ``ieds simulate --json`` keys that are not metrics of one recorded run.
NOT_RUN_METRICS = {
    "realtime_factor": "the offline runner's speed, not a property of the run",
    "vehicle_speed_max_diff_kmh": "a difference to the uncontrolled run, not of one run",
}
#: Error limits of a reference comparison -> the key of ``ieds compare``'s per-signal result,
#: and whether the limit is a minimum.
REFERENCE_LIMITS: dict[str, tuple[str, bool]] = {
    "r2_min": ("r2", True), "mae_max": ("mae", False), "rmse_max": ("rmse", False),
    "max_error_max": ("max_error", False)}
CASE_KEYS = ("id", "description", "profile", "scenario", "controller", "mode", "duration_s",
             "duration", "rate_hz", "parameter_set", "set", "limits", "expect", "expect_fail",
             "timeout_s")
EXPECT_KEYS = ("run_valid", "metrics", "signals", "reference")
REFERENCE_KEYS = ("bag", "align", "align_threshold", "remove_offset", "offset_window",
                  "window", *REFERENCE_LIMITS)
#: Default wall-time limit of one case's run beyond its plant time [s].
TIMEOUT_MARGIN_S = 300.0


@dataclass(frozen=True)
class Limit:
    """One bound: ``value`` and where it came from (``"2.2"``, ``"paper PD-HCI x 1.2"``)."""

    value: float
    source: str

    def describe(self) -> str:
        typed = f"{self.value:.6g}"
        return typed if self.source == typed else f"{typed} ({self.source})"


@dataclass(frozen=True)
class MetricLimit:
    """Bounds on one Section 4.1 metric of the run (``min`` <= value <= ``max``)."""

    key: str
    min: Limit | None = None
    max: Limit | None = None


@dataclass(frozen=True)
class SignalWindow:
    """Every sample of ``signal`` within ``from_s``..``to_s`` [s, the bag's axis] must lie in
    ``min``..``max`` (in the signal's unit)."""

    signal: str
    from_s: float
    to_s: float
    min: float | None = None
    max: float | None = None

    @property
    def unit(self) -> str:
        return SIGNALS[self.signal][1]


@dataclass(frozen=True)
class ReferenceCheck:
    """A Section 4.2 comparison of the run's bag (B) with a reference bag (A).

    Attributes:
        bag: the reference bag (absolute path).
        options: :class:`ieds_tools.bags.compare.CompareOptions` fields (align, ...).
        limits: ``(signal, result key, bound, is_minimum)`` per limit.
    """

    bag: str
    options: Mapping[str, Any]
    limits: tuple[tuple[str, str, float, bool], ...]


@dataclass(frozen=True)
class Case:
    """One validated case: the run and its criteria (module docstring)."""

    id: str
    profile: str
    scenario: str
    controller: str
    mode: str = "lockstep"
    duration_s: float | None = None
    rate_hz: float | None = None
    parameter_set: str = "paper"
    set: Mapping[str, Mapping[str, Any]] = field(default_factory=dict)
    limits: Mapping[str, float] = field(default_factory=dict)
    description: str = ""
    expect_fail: str | None = None
    run_valid: bool = True
    metrics: tuple[MetricLimit, ...] = ()
    signals: tuple[SignalWindow, ...] = ()
    reference: ReferenceCheck | None = None
    timeout_s: float | None = None
    lockstep: bool = True           # runs in lockstep (parallel); False: real time, one at a time
    plant_time_s: float = 0.0       # the run's plant time [s] (the scenario's if not given)

    def run_spec(self) -> dict[str, Any]:
        """What the run depends on (cases with equal run specs share one run)."""
        return {"profile": self.profile, "scenario": self.scenario,
                "controller": self.controller, "mode": self.mode,
                "duration_s": self.duration_s, "rate_hz": self.rate_hz,
                "parameter_set": self.parameter_set,
                "set": {k: dict(v) for k, v in sorted(self.set.items())},
                "limits": dict(sorted(self.limits.items())), "timeout_s": self.timeout_s}

    def criteria_spec(self) -> dict[str, Any]:
        """The criteria as plain data (for the resume key)."""
        return {"run_valid": self.run_valid, "expect_fail": self.expect_fail,
                "metrics": [[m.key, m.min and m.min.value, m.max and m.max.value]
                            for m in self.metrics],
                "signals": [[s.signal, s.from_s, s.to_s, s.min, s.max] for s in self.signals],
                "reference": None if self.reference is None else [
                    self.reference.bag, dict(self.reference.options),
                    [list(x) for x in self.reference.limits]]}


@dataclass(frozen=True)
class Campaign:
    """A validated campaign."""

    name: str
    cases: tuple[Case, ...]
    description: str = ""
    source: str = ""

    def case(self, case_id: str) -> Case:
        for c in self.cases:
            if c.id == case_id:
                return c
        raise CampaignError(f"campaign {self.name}: no case {case_id!r}")


def packaged_campaigns() -> list[str]:
    from ieds_common.paramfile import packaged_names

    return packaged_names(CAMPAIGN_DIR)


def load_campaign(spec: str | os.PathLike[str]) -> Campaign:
    """Load and check a campaign: a packaged one by name (``paper``) or a YAML path.

    Raises:
        CampaignError: naming the file, the case and what is wrong, before anything runs.
    """
    from ieds_common.paramfile import packaged_or_path, read_yaml_mapping

    path = packaged_or_path(spec, CAMPAIGN_DIR)
    if path is None:
        raise CampaignError(f"no campaign file {str(spec)!r} (packaged campaigns: "
                            f"{', '.join(packaged_campaigns()) or 'none'})")
    data = read_yaml_mapping(path, CampaignError, "campaign file")
    src = str(path)
    _check_keys(data, ("name", "description", "defaults", "cases"), src)
    cases = data.get("cases")
    if not isinstance(cases, list) or not cases:
        raise CampaignError(f"{src}: 'cases' must be a non-empty list")
    defaults = data.get("defaults") or {}
    if not isinstance(defaults, Mapping):
        raise CampaignError(f"{src}: 'defaults' must be a mapping, got {defaults!r}")
    _check_keys(defaults, CASE_KEYS, f"{src}: defaults")
    out: list[Case] = []
    for i, raw in enumerate(cases):
        if not isinstance(raw, Mapping):
            raise CampaignError(f"{src}: cases[{i}] must be a mapping, got {raw!r}")
        out.append(_case({**defaults, **raw}, f"{src}: cases[{i}]", path.parent))
    ids = [c.id for c in out]
    dup = sorted({x for x in ids if ids.count(x) > 1})
    if dup:
        raise CampaignError(f"{src}: case ids must be unique, repeated: {', '.join(dup)}")
    return Campaign(str(data.get("name") or path.stem), tuple(out),
                    str(data.get("description") or "").strip(), src)


def _check_keys(m: Mapping[str, Any], allowed: Sequence[str], where: str) -> None:
    unknown = [str(k) for k in m if k not in allowed]
    if unknown:
        raise CampaignError(f"{where}: unknown key(s) {', '.join(map(repr, unknown))} "
                            f"(known: {', '.join(allowed)})")


def _number(val: Any, where: str, *, positive: bool = False) -> float:
    if isinstance(val, bool) or not isinstance(val, (int, float)) or not math.isfinite(val):
        raise CampaignError(f"{where} must be a finite number, got {val!r}")
    if positive and not val > 0:
        raise CampaignError(f"{where} must be > 0, got {val!r}")
    return float(val)


def _case(raw: Mapping[str, Any], where: str, base_dir: Path) -> Case:
    from ieds_controller.controller_config import CONTROLLER_MODES
    from ieds_controller.errors import ScenarioError
    from ieds_controller.scenarios import load_scenario
    from ieds_tools.errors import LaunchError
    from ieds_tools.launch import RUN_MODES, RunOptions, effective_mode, load_profile

    _check_keys(raw, CASE_KEYS, where)
    cid = raw.get("id")
    if not isinstance(cid, str) or not cid or any(c in cid for c in "/\\ ") or cid[0] == ".":
        raise CampaignError(f"{where}: 'id' must be a name without spaces or slashes, "
                            f"got {cid!r}")
    where = f"{where.rsplit(':', 1)[0]}: case {cid}"
    for key in ("profile", "scenario", "controller"):
        if not raw.get(key):
            raise CampaignError(f"{where}: '{key}' is required")
    try:
        profile = load_profile(_resolve(str(raw["profile"]), base_dir))
    except LaunchError as exc:
        raise CampaignError(f"{where}: {exc}") from None
    try:
        scenario = load_scenario(_resolve(str(raw["scenario"]), base_dir))
    except ScenarioError as exc:
        raise CampaignError(f"{where}: {exc}") from None
    controller = str(raw["controller"])
    if controller not in CONTROLLER_MODES:
        raise CampaignError(f"{where}: controller {controller!r} must be one of "
                            f"{', '.join(CONTROLLER_MODES)}")
    mode = str(raw.get("mode") or "lockstep")
    if mode not in RUN_MODES:
        raise CampaignError(f"{where}: mode {mode!r} must be one of {', '.join(RUN_MODES)}")
    if "duration" in raw and "duration_s" in raw:
        raise CampaignError(f"{where}: give 'duration_s' or 'duration', not both")
    dur = raw.get("duration_s", raw.get("duration"))
    duration = None if dur is None else _number(dur, f"{where}: duration_s", positive=True)
    rate = raw.get("rate_hz")
    rate_hz = None if rate is None else _number(rate, f"{where}: rate_hz", positive=True)
    timeout = raw.get("timeout_s")
    timeout_s = None if timeout is None else _number(timeout, f"{where}: timeout_s",
                                                     positive=True)
    pset = str(raw.get("parameter_set") or "paper")
    if pset not in ("paper", "consistent"):
        pset = _resolve(pset, base_dir)
        if not Path(pset).is_file():
            raise CampaignError(f"{where}: parameter_set {pset!r} is neither paper, "
                                f"consistent nor a file")
    overrides = raw.get("set") or {}
    if not isinstance(overrides, Mapping) or not all(
            isinstance(v, Mapping) for v in overrides.values()):
        raise CampaignError(f"{where}: 'set' must map node names to {{parameter: value}}, "
                            f"got {overrides!r}")
    nodes = {n.name for n in profile.nodes}
    bad_nodes = [str(n) for n in overrides if n not in nodes]
    if bad_nodes:
        raise CampaignError(f"{where}: set: no node {', '.join(bad_nodes)} in profile "
                            f"{profile.name} (nodes: {', '.join(sorted(nodes))})")
    limits = raw.get("limits") or {}
    try:
        from ieds_tools.run_grade import RunLimits

        RunLimits.from_mapping(limits, f"{where}: limits")
    except ValueError as exc:
        raise CampaignError(str(exc)) from None
    expect = raw.get("expect") or {}
    if not isinstance(expect, Mapping):
        raise CampaignError(f"{where}: 'expect' must be a mapping, got {expect!r}")
    _check_keys(expect, EXPECT_KEYS, f"{where}: expect")
    run_valid = expect.get("run_valid", True)
    if not isinstance(run_valid, bool):
        raise CampaignError(f"{where}: expect.run_valid must be true or false, "
                            f"got {run_valid!r}")
    plant_time = duration if duration is not None else float(scenario.duration_s)
    metrics = _metric_limits(expect.get("metrics") or {}, scenario, controller, where)
    signals = tuple(_signal_window(s, i, plant_time, where)
                    for i, s in enumerate(_list(expect.get("signals"), f"{where}: "
                                                "expect.signals")))
    reference = (None if expect.get("reference") is None
                 else _reference(expect["reference"], base_dir, where))
    if not (metrics or signals or reference) and not run_valid:
        raise CampaignError(f"{where}: nothing to check (no metrics, signals or reference, "
                            f"and run_valid false)")
    xfail = raw.get("expect_fail")
    if xfail is not None and (not isinstance(xfail, str) or not xfail.strip()):
        raise CampaignError(f"{where}: expect_fail must say why the case is expected to "
                            f"fail, got {xfail!r}")
    try:
        eff, _ = effective_mode(RunOptions(mode=mode), profile)
    except LaunchError as exc:
        raise CampaignError(f"{where}: {exc}") from None
    return Case(
        id=cid, profile=_resolve(str(raw["profile"]), base_dir),
        scenario=_resolve(str(raw["scenario"]), base_dir), controller=controller, mode=mode,
        duration_s=duration, rate_hz=rate_hz, parameter_set=pset,
        set={str(k): dict(v) for k, v in overrides.items()},
        limits={str(k): float(v) for k, v in limits.items()},
        description=str(raw.get("description") or "").strip(),
        expect_fail=xfail.strip() if xfail else None, run_valid=run_valid, metrics=metrics,
        signals=signals, reference=reference, timeout_s=timeout_s,
        lockstep=eff == "lockstep", plant_time_s=plant_time)


def _resolve(ref: str, base_dir: Path) -> str:
    """A path relative to the campaign file when it names a file there, else ``ref`` (a
    packaged name such as ``sim`` or ``load_reversal``)."""
    p = Path(ref)
    if p.is_absolute():
        return str(p)
    cand = base_dir / p
    return str(cand.resolve()) if cand.exists() else ref


def _list(val: Any, where: str) -> list[Any]:
    if val is None:
        return []
    if not isinstance(val, list):
        raise CampaignError(f"{where} must be a list, got {val!r}")
    return val


def _limit(val: Any, key: str, controller: str, where: str) -> Limit:
    """A number, or ``{paper: MODE, factor: F}``: F x the paper's Section 4.1 value."""
    from ieds_controller.paper_results import PAPER_SECTION_4_1

    if isinstance(val, Mapping):
        _check_keys(val, ("paper", "factor"), where)
        mode = str(val.get("paper"))
        if mode not in PAPER_SECTION_4_1:
            raise CampaignError(f"{where}: paper {mode!r}: the paper's Section 4.1 gives "
                                f"values for {', '.join(PAPER_SECTION_4_1)}")
        if key not in PAPER_SECTION_4_1[mode]:
            raise CampaignError(f"{where}: the paper gives no {key} for {mode} (it gives "
                                f"{', '.join(PAPER_SECTION_4_1[mode])})")
        factor = _number(val.get("factor", 1.0), f"{where}: factor")
        label = f"paper {'PD-HCI' if mode == 'pd-hci' else mode}"
        return Limit(factor * PAPER_SECTION_4_1[mode][key],
                     label if factor == 1.0 else f"{label} x {factor:g}")
    num = _number(val, where)
    return Limit(num, f"{num:.6g}")


def _metric_limits(raw: Any, scenario: Any, controller: str, where: str
                   ) -> tuple[MetricLimit, ...]:
    from ieds_controller.paper_results import metric_keys

    if not isinstance(raw, Mapping):
        raise CampaignError(f"{where}: expect.metrics must map metric keys to {{min, max}}, "
                            f"got {raw!r}")
    known = metric_keys(scenario)
    out = []
    for key, bounds in raw.items():
        w = f"{where}: expect.metrics.{key}"
        if key in NOT_RUN_METRICS:
            raise CampaignError(f"{w}: {key} is {NOT_RUN_METRICS[key]}")
        if key not in known:
            from ieds_controller.paper_results import REVERSAL_METRIC_KEYS, STEADY_METRIC_KEYS

            why = ""
            if key in REVERSAL_METRIC_KEYS:
                why = f" (scenario {scenario.name} has no load_step event)"
            elif key in STEADY_METRIC_KEYS:
                why = f" (scenario {scenario.name} has no 'fluctuation' window)"
            raise CampaignError(f"{w}: unknown metric key {key!r}{why}; the run gives: "
                                f"{', '.join(known) or 'none'}")
        if not isinstance(bounds, Mapping) or not bounds:
            raise CampaignError(f"{w}: expected {{min: X}} and/or {{max: X}}, got {bounds!r}")
        _check_keys(bounds, ("min", "max"), w)
        lo = None if bounds.get("min") is None else _limit(bounds["min"], key, controller,
                                                           f"{w}.min")
        hi = None if bounds.get("max") is None else _limit(bounds["max"], key, controller,
                                                           f"{w}.max")
        if lo is not None and hi is not None and lo.value > hi.value:
            raise CampaignError(f"{w}: min {lo.value:g} > max {hi.value:g}")
        out.append(MetricLimit(str(key), lo, hi))
    return tuple(out)


def _signal_window(raw: Any, i: int, plant_time_s: float, where: str) -> SignalWindow:
    w = f"{where}: expect.signals[{i}]"
    if not isinstance(raw, Mapping):
        raise CampaignError(f"{w} must be a mapping, got {raw!r}")
    _check_keys(raw, ("signal", "from_s", "to_s", "min", "max"), w)
    name = raw.get("signal")
    if name not in SIGNALS:
        raise CampaignError(f"{w}: unknown signal {name!r} (known: {', '.join(SIGNALS)})")
    t0 = _number(raw.get("from_s", 0.0), f"{w}.from_s")
    t1 = _number(raw.get("to_s", plant_time_s), f"{w}.to_s")
    if not 0 <= t0 < t1:
        raise CampaignError(f"{w}: window {t0:g}..{t1:g} s must have 0 <= from_s < to_s")
    if t1 > plant_time_s + 1e-9:
        raise CampaignError(f"{w}: window ends at {t1:g} s, after the run's {plant_time_s:g} s")
    lo = None if raw.get("min") is None else _number(raw["min"], f"{w}.min")
    hi = None if raw.get("max") is None else _number(raw["max"], f"{w}.max")
    if lo is None and hi is None:
        raise CampaignError(f"{w}: give min and/or max")
    if lo is not None and hi is not None and lo > hi:
        raise CampaignError(f"{w}: min {lo:g} > max {hi:g}")
    return SignalWindow(str(name), t0, t1, lo, hi)


def _reference(raw: Any, base_dir: Path, where: str) -> ReferenceCheck:
    from ieds_tools.bags.compare import SIGNALS as COMPARED

    w = f"{where}: expect.reference"
    if not isinstance(raw, Mapping):
        raise CampaignError(f"{w} must be a mapping, got {raw!r}")
    _check_keys(raw, REFERENCE_KEYS, w)
    if not raw.get("bag"):
        raise CampaignError(f"{w}: 'bag' (the reference bag) is required")
    bag = Path(raw["bag"])
    bag = bag if bag.is_absolute() else (base_dir / bag)
    if not (bag.is_file() or (bag / "metadata.yaml").is_file() or any(bag.glob("*.mcap"))):
        raise CampaignError(f"{w}: reference bag {str(bag)!r} not found (a rosbag2 directory "
                            f"or .mcap, relative to {base_dir})")
    align = str(raw.get("align", "speed-command"))
    if align not in ("speed-command", "load-step", "none"):
        raise CampaignError(f"{w}: align {align!r} must be speed-command, load-step or none")
    opts: dict[str, Any] = {"align": align}
    if raw.get("align_threshold") is not None:
        opts["align_threshold"] = _number(raw["align_threshold"], f"{w}.align_threshold")
    off = raw.get("remove_offset") or []
    off = [off] if isinstance(off, str) else off
    if not isinstance(off, list):
        raise CampaignError(f"{w}.remove_offset must be a list of signals, got {off!r}")
    opts["remove_offset"] = tuple(str(x) for x in off)
    try:
        from ieds_tools.bags.compare import CompareOptions
        from ieds_tools.errors import BagError

        CompareOptions(remove_offset=opts["remove_offset"]).offset_signals()
    except BagError as exc:
        raise CampaignError(f"{w}: {exc}") from None
    for key in ("offset_window", "window"):
        if raw.get(key) is not None:
            v = raw[key]
            if not (isinstance(v, list) and len(v) == 2):
                raise CampaignError(f"{w}.{key} must be [t0, t1], got {v!r}")
            opts[key] = (_number(v[0], f"{w}.{key}"), _number(v[1], f"{w}.{key}"))
    limits = []
    for key, (field_, is_min) in REFERENCE_LIMITS.items():
        m = raw.get(key)
        if m is None:
            continue
        if not isinstance(m, Mapping):
            raise CampaignError(f"{w}.{key} must map signals to bounds, got {m!r}")
        for sig, bound in m.items():
            if sig not in COMPARED:
                raise CampaignError(f"{w}.{key}: unknown signal {sig!r} (compared: "
                                    f"{', '.join(COMPARED)})")
            limits.append((str(sig), field_, _number(bound, f"{w}.{key}.{sig}"), is_min))
    if not limits:
        raise CampaignError(f"{w}: no limit (give r2_min, mae_max, rmse_max or "
                            f"max_error_max)")
    return ReferenceCheck(str(bag.resolve()), opts, tuple(limits))


def digest(obj: Any) -> str:
    """SHA-256 of a JSON-able object (sorted keys)."""
    return hashlib.sha256(json.dumps(obj, sort_keys=True, default=str).encode()).hexdigest()


def input_files_digest(case: Case) -> str:
    """Digest of the files a run reads besides the code: the scenario and parameter-set files
    when they are paths, the profile file."""
    parts = []
    for ref in (case.scenario, case.parameter_set, case.profile):
        p = Path(ref)
        parts.append(hashlib.sha256(p.read_bytes()).hexdigest() if p.is_file() else ref)
    return digest(parts)

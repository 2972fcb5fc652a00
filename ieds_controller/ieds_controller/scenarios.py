"""Test scenarios: speed-reference profile, load-torque steps, analysis windows (YAML, validated).

A scenario file (``config/scenarios/*.yaml``)::

    name: steady_3000rpm_40Nm
    description: ...
    duration_s: 3.0
    road_load: false            # false: the dynamometer replaces the road (no road-load torque)
    initial:                    # steady operating point the plant starts from
      speed_rpm: 3000           # or speed_rad_s
      load_torque_nm: 40.0
    speed_reference:            # motor speed, piecewise linear, held after the last point
      - {t_s: 0.0, speed_rpm: 3000}
    load_torque:                # motor-side external load torque, steps (held until the next)
      - {t_s: 0.0, torque_nm: 40.0}
    windows:                    # analysis windows [t0, t1] in s
      fluctuation: [2.0, 2.5]
      thd: [2.0, 2.05]
    events:                     # named instants in s (e.g. the load step for settling times)
      load_step: 3.0
    paper:                      # the paper's numbers for this scenario (flat mapping of numbers)
      torque_fluctuation_pct_uncontrolled: 3.11

Everything is checked on load; errors name the file, the key and the value
(:class:`ieds_controller.errors.ScenarioError`).
"""
from __future__ import annotations

import bisect
import math
import types
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from ieds_common.paramfile import packaged_names, packaged_or_path, read_yaml_mapping
from ieds_controller.errors import ScenarioError

__all__ = [
    "SCENARIO_DIR",
    "LoadStep",
    "Scenario",
    "SpeedPoint",
    "builtin_scenarios",
    "load_scenario",
    "scenario_from_dict",
]

SCENARIO_DIR = Path(__file__).resolve().parent / "config" / "scenarios"
RPM = math.pi / 30.0            # rad/s per rpm
_TOP_KEYS = {"name", "description", "duration_s", "road_load", "initial", "speed_reference",
             "load_torque", "windows", "events", "paper"}


@dataclass(frozen=True)
class SpeedPoint:
    """A vertex of the speed-reference profile: time [s], motor speed [rad/s]."""

    t_s: float
    speed_rad_s: float


@dataclass(frozen=True)
class LoadStep:
    """From ``t_s`` [s] on, the motor-side external load torque is ``torque_nm`` [N·m]."""

    t_s: float
    torque_nm: float


@dataclass(frozen=True)
class Scenario:
    """A validated scenario (module docstring). Build with :func:`load_scenario`.

    Attributes:
        name: identifier.
        description: free text.
        duration_s: simulated time [s].
        road_load: apply the road-load model (False: dynamometer bench).
        initial_speed_rad_s: steady initial motor speed [rad/s].
        initial_load_nm: load torque of the initial steady state [N·m].
        speed_profile: piecewise-linear motor-speed reference (sorted by time).
        load_steps: load torque steps (sorted by time).
        windows: named analysis windows ``(t0, t1)`` [s].
        events: named instants [s].
        paper: the paper's reference numbers.
        source: file it came from.
    """

    name: str
    duration_s: float
    speed_profile: tuple[SpeedPoint, ...]
    load_steps: tuple[LoadStep, ...] = ()
    road_load: bool = True
    initial_speed_rad_s: float = 0.0
    initial_load_nm: float = 0.0
    description: str = ""
    windows: Mapping[str, tuple[float, float]] = field(default_factory=dict)
    events: Mapping[str, float] = field(default_factory=dict)
    paper: Mapping[str, float] = field(default_factory=dict)
    source: str = "<scenario>"

    def __post_init__(self) -> None:
        src = self.source
        if not self.name or not isinstance(self.name, str):
            raise ScenarioError(f"{src}: name must be a non-empty string, got {self.name!r}")
        _num(src, "duration_s", self.duration_s, lo=0.0, lo_open=True)
        if not self.speed_profile:
            raise ScenarioError(f"{src}: speed_reference needs at least one point")
        times = [p.t_s for p in self.speed_profile]
        if any(b <= a for a, b in zip(times, times[1:])):
            raise ScenarioError(f"{src}: speed_reference times must increase strictly, "
                                f"got {times}")
        ltimes = [s.t_s for s in self.load_steps]
        if any(b <= a for a, b in zip(ltimes, ltimes[1:])):
            raise ScenarioError(f"{src}: load_torque times must increase strictly, "
                                f"got {ltimes}")
        for key, (t0, t1) in self.windows.items():
            if not (0.0 <= t0 < t1 <= self.duration_s + 1e-12):
                raise ScenarioError(
                    f"{src}: windows.{key} = [{t0}, {t1}] must satisfy "
                    f"0 <= t0 < t1 <= duration_s = {self.duration_s}")
        for key, t in self.events.items():
            if not (0.0 <= t <= self.duration_s):
                raise ScenarioError(f"{src}: events.{key} = {t} is outside "
                                    f"[0, duration_s = {self.duration_s}]")
        for name in ("windows", "events", "paper"):
            object.__setattr__(self, name, types.MappingProxyType(dict(getattr(self, name))))
        object.__setattr__(self, "_pt", tuple(times))
        object.__setattr__(self, "_pv", tuple(p.speed_rad_s for p in self.speed_profile))
        object.__setattr__(self, "_lt", tuple(ltimes))

    # -- profiles --
    def speed_ref(self, t_s: float) -> float:
        """Motor-speed reference at ``t_s`` [rad/s] (linear between points, held outside)."""
        pt, pv = self._pt, self._pv  # type: ignore[attr-defined]
        if t_s <= pt[0]:
            return pv[0]
        if t_s >= pt[-1]:
            return pv[-1]
        k = bisect.bisect_right(pt, t_s)
        t0, t1 = pt[k - 1], pt[k]
        return pv[k - 1] + (pv[k] - pv[k - 1]) * (t_s - t0) / (t1 - t0)

    def speed_ref_array(self, t_s) -> np.ndarray:
        """Vectorised :meth:`speed_ref` [rad/s]."""
        return np.interp(np.asarray(t_s, float), self._pt, self._pv)  # type: ignore[attr-defined]

    def load_torque(self, t_s: float) -> float:
        """Motor-side load torque at ``t_s`` [N·m] (the initial load before the first step)."""
        k = bisect.bisect_right(self._lt, t_s)  # type: ignore[attr-defined]
        return self.initial_load_nm if k == 0 else self.load_steps[k - 1].torque_nm

    def load_torque_array(self, t_s) -> np.ndarray:
        """Vectorised :meth:`load_torque` [N·m]."""
        return np.array([self.load_torque(float(t)) for t in np.atleast_1d(t_s)])

    @property
    def n_steps(self) -> int:
        """Loop periods in the scenario at 1 kHz (``round(duration_s / 1 ms)``)."""
        return int(round(self.duration_s / 1e-3))

    def window(self, name: str) -> tuple[float, float]:
        """A named analysis window.

        Raises:
            ScenarioError: no such window (lists the known ones).
        """
        try:
            return self.windows[name]
        except KeyError:
            raise ScenarioError(f"{self.source}: scenario {self.name!r} has no window "
                                f"{name!r} (has: {', '.join(self.windows) or 'none'})") from None

    def to_dict(self) -> dict[str, Any]:
        """Plain dict in the YAML layout (speeds in rad/s)."""
        return {
            "name": self.name, "description": self.description, "duration_s": self.duration_s,
            "road_load": self.road_load,
            "initial": {"speed_rad_s": self.initial_speed_rad_s,
                        "load_torque_nm": self.initial_load_nm},
            "speed_reference": [{"t_s": p.t_s, "speed_rad_s": p.speed_rad_s}
                                for p in self.speed_profile],
            "load_torque": [{"t_s": s.t_s, "torque_nm": s.torque_nm} for s in self.load_steps],
            "windows": {k: list(v) for k, v in self.windows.items()},
            "events": dict(self.events), "paper": dict(self.paper),
        }


def _num(src: str, key: str, val: Any, *, lo: float | None = None,
         lo_open: bool = False) -> float:
    if isinstance(val, str):
        try:
            val = float(val)
        except ValueError:
            raise ScenarioError(f"{src}: {key} must be a number, got {val!r}") from None
    if isinstance(val, bool) or not isinstance(val, (int, float)):
        raise ScenarioError(f"{src}: {key} must be a number, got {val!r}")
    val = float(val)
    if not math.isfinite(val):
        raise ScenarioError(f"{src}: {key} must be finite, got {val!r}")
    if lo is not None and (val < lo or (lo_open and val == lo)):
        raise ScenarioError(f"{src}: {key} = {val!r} is out of range: must be "
                            f"{'>' if lo_open else '>='} {lo}")
    return val


def _speed(src: str, key: str, m: Mapping[str, Any]) -> float:
    has_rpm, has_rad = "speed_rpm" in m, "speed_rad_s" in m
    if has_rpm == has_rad:
        raise ScenarioError(f"{src}: {key} needs exactly one of speed_rpm or speed_rad_s, "
                            f"got {dict(m)!r}")
    if has_rpm:
        return _num(src, f"{key}.speed_rpm", m["speed_rpm"]) * RPM
    return _num(src, f"{key}.speed_rad_s", m["speed_rad_s"])


def _mapping(src: str, key: str, val: Any) -> Mapping[str, Any]:
    if not isinstance(val, Mapping):
        raise ScenarioError(f"{src}: {key} must be a mapping, got {val!r}")
    return val


def _only(src: str, key: str, m: Mapping[str, Any], allowed: set[str]) -> None:
    extra = set(m) - allowed
    if extra:
        raise ScenarioError(f"{src}: unknown key {key}.{sorted(extra)[0]} "
                            f"(allowed: {', '.join(sorted(allowed))})")


def _entries(src: str, name: str, items: list[Any], allowed: set[str],
             required: tuple[str, ...]) -> list[tuple[str, Mapping[str, Any]]]:
    """``[(name[k], mapping)]`` of a list of mappings, each checked for its keys."""
    out = []
    for k, item in enumerate(items):
        key = f"{name}[{k}]"
        m = _mapping(src, key, item)
        _only(src, key, m, allowed)
        for req in required:
            if req not in m:
                raise ScenarioError(f"{src}: {key} needs {req}, got {dict(m)!r}")
        out.append((key, m))
    return out


def scenario_from_dict(data: Any, *, source: str = "<dict>") -> Scenario:
    """Validated :class:`Scenario` from the YAML mapping (module docstring).

    Raises:
        ScenarioError: naming ``source``, the key and the value.
    """
    src = source
    data = _mapping(src, "top level", data)
    extra = set(data) - _TOP_KEYS
    if extra:
        raise ScenarioError(f"{src}: unknown key {sorted(extra)[0]!r} "
                            f"(allowed: {', '.join(sorted(_TOP_KEYS))})")
    for req in ("name", "duration_s", "speed_reference"):
        if req not in data:
            raise ScenarioError(f"{src}: missing required key {req!r}")
    name = data["name"]
    if not isinstance(name, str) or not name.strip():
        raise ScenarioError(f"{src}: name must be a non-empty string, got {name!r}")
    duration = _num(src, "duration_s", data["duration_s"], lo=0.0, lo_open=True)
    road_load = data.get("road_load", True)
    if not isinstance(road_load, bool):
        raise ScenarioError(f"{src}: road_load must be true or false, got {road_load!r}")
    init = _mapping(src, "initial", data.get("initial") or {})
    _only(src, "initial", init, {"speed_rpm", "speed_rad_s", "load_torque_nm"})
    w0 = _speed(src, "initial", init) if ("speed_rpm" in init or "speed_rad_s" in init) else 0.0
    l0 = _num(src, "initial.load_torque_nm", init.get("load_torque_nm", 0.0))
    prof_raw = data["speed_reference"]
    if not isinstance(prof_raw, list) or not prof_raw:
        raise ScenarioError(f"{src}: speed_reference must be a non-empty list of "
                            f"{{t_s, speed_rpm|speed_rad_s}}, got {prof_raw!r}")
    prof = [SpeedPoint(_num(src, f"{key}.t_s", m["t_s"], lo=0.0), _speed(src, key, m))
            for key, m in _entries(src, "speed_reference", prof_raw,
                                   {"t_s", "speed_rpm", "speed_rad_s"}, ("t_s",))]
    steps_raw = data.get("load_torque") or []
    if not isinstance(steps_raw, list):
        raise ScenarioError(f"{src}: load_torque must be a list of {{t_s, torque_nm}}, "
                            f"got {steps_raw!r}")
    steps = [LoadStep(_num(src, f"{key}.t_s", m["t_s"], lo=0.0),
                      _num(src, f"{key}.torque_nm", m["torque_nm"]))
             for key, m in _entries(src, "load_torque", steps_raw, {"t_s", "torque_nm"},
                                    ("t_s", "torque_nm"))]
    windows = {}
    for key, val in _mapping(src, "windows", data.get("windows") or {}).items():
        if not isinstance(val, (list, tuple)) or len(val) != 2:
            raise ScenarioError(f"{src}: windows.{key} must be [t0, t1] in s, got {val!r}")
        windows[str(key)] = (_num(src, f"windows.{key}[0]", val[0]),
                             _num(src, f"windows.{key}[1]", val[1]))
    events = {str(k): _num(src, f"events.{k}", v)
              for k, v in _mapping(src, "events", data.get("events") or {}).items()}
    paper = {str(k): _num(src, f"paper.{k}", v)
             for k, v in _mapping(src, "paper", data.get("paper") or {}).items()}
    desc = data.get("description", "")
    if not isinstance(desc, str):
        raise ScenarioError(f"{src}: description must be text, got {desc!r}")
    return Scenario(name=name.strip(), duration_s=duration, speed_profile=tuple(prof),
                    load_steps=tuple(steps), road_load=road_load, initial_speed_rad_s=w0,
                    initial_load_nm=l0, description=desc.strip(), windows=windows,
                    events=events, paper=paper, source=src)


def builtin_scenarios() -> list[str]:
    """Names of the packaged scenarios."""
    return packaged_names(SCENARIO_DIR)


def load_scenario(spec: str | Path) -> Scenario:
    """Load a packaged scenario by name (``steady_3000rpm_40Nm``, ...) or a YAML file path.

    Raises:
        ScenarioError: unknown name / unreadable file / invalid YAML / invalid content.
    """
    path = packaged_or_path(spec, SCENARIO_DIR)
    if path is None:
        raise ScenarioError(f"scenario {str(spec)!r} is neither a packaged scenario "
                            f"({', '.join(builtin_scenarios())}) nor a readable file")
    data = read_yaml_mapping(path, ScenarioError, "scenario")
    return scenario_from_dict(data, source=str(path))

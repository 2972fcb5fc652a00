"""The sweep spec: a YAML file naming what is uncertain, how to sample it and what to compute.

Layout (``config/default_sweep.yaml`` is the packaged example)::

    name: paper_question
    model: ieds                   # ieds (the drive) | ishigami (validation function)
    params: paper                 # base parameter set or YAML file (as ``ieds simulate``)
    scenarios: [steady_3000rpm_40Nm, load_reversal]   # names or scenario YAML files
    controllers: [none, pd-hci]   # controller modes run per scenario
    outputs: [modes, critical_speeds, control, metrics]
    sampler: {method: saltelli, samples: 16, seed: 1, second_order: false}
    parameters:                   # the parameter files' dotted keys (+ scenario.load_scale)
      drivetrain.k_a: {dist: uniform, low: 0.9, high: 1.1, relative: true}
      drivetrain.c_a: {dist: normal, mean: 1.0, sd: 0.1, relative: true}
      stage1.backlash_um: {dist: uniform, low: 10, high: 50}
    limits:                       # outputs of interest: probability of leaving [min, max]
      f1_hz: {min: 10.0}

Distributions: ``uniform (low, high)``, ``normal (mean, sd)``, ``lognormal (median, sigma)``
(``median * exp(sigma z)``), ``truncnormal (mean, sd, low, high)``, ``constant (value)``.
With ``relative: true`` the numbers are factors on the base set's value. A standard deviation
of 0 is allowed: a zero-variance sweep repeats the nominal run.

Every refusal is a :class:`~ieds_uq.errors.SpecError` naming the key and the value.
"""
from __future__ import annotations

import hashlib
import json
import math
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import yaml

from ieds_common.paramfile import load_yaml
from ieds_uq.errors import SpecError

CONFIG_DIR = Path(__file__).resolve().parent / "config"
DEFAULT_SPEC = CONFIG_DIR / "default_sweep.yaml"

MODELS = ("ieds", "ishigami")
SAMPLERS = ("mc", "lhs", "saltelli")
CONTROLLER_MODES = ("none", "pd", "hci", "pd-hci")
#: Output groups of the ``ieds`` model (see :mod:`ieds_uq.evaluate`).
OUTPUT_GROUPS = ("modes", "critical_speeds", "control", "metrics")
#: Uncertain keys that act on the scenario rather than on the parameter set.
SCENARIO_KEYS = ("scenario.load_scale",)
DISTRIBUTIONS = {
    "uniform": ("low", "high"),
    "normal": ("mean", "sd"),
    "lognormal": ("median", "sigma"),
    "truncnormal": ("mean", "sd", "low", "high"),
    "constant": ("value",),
}
_TOP_KEYS = {"name", "description", "model", "model_options", "params", "scenarios",
             "controllers", "outputs", "sampler", "parameters", "limits", "batch_size"}


@dataclass(frozen=True)
class Distribution:
    """One input distribution; :meth:`ppf` maps uniform numbers in (0, 1) onto it.

    Attributes:
        kind: a key of :data:`DISTRIBUTIONS`.
        args: its arguments by name (factors when ``relative``).
        relative: the arguments are factors on the nominal value.
    """

    kind: str
    args: Mapping[str, float]
    relative: bool = False

    def ppf(self, u: np.ndarray, nominal: float = 1.0) -> np.ndarray:
        """Quantiles at ``u`` (array in (0, 1)), scaled by ``nominal`` when relative."""
        from scipy import stats

        u = np.clip(np.asarray(u, dtype=float), 1e-12, 1.0 - 1e-12)
        a = self.args
        if self.kind == "uniform":
            x = a["low"] + (a["high"] - a["low"]) * u
        elif self.kind == "normal":
            x = a["mean"] + a["sd"] * stats.norm.ppf(u) if a["sd"] > 0 else np.full_like(
                u, a["mean"])
        elif self.kind == "lognormal":
            x = a["median"] * np.exp(a["sigma"] * stats.norm.ppf(u))
        elif self.kind == "truncnormal":
            lo, hi = (a["low"] - a["mean"]) / a["sd"], (a["high"] - a["mean"]) / a["sd"]
            x = stats.truncnorm.ppf(u, lo, hi, loc=a["mean"], scale=a["sd"])
        else:
            x = np.full_like(u, a["value"])
        return x * nominal if self.relative else x

    def to_dict(self) -> dict[str, Any]:
        """The spec's own layout."""
        return {"dist": self.kind, **dict(self.args), "relative": self.relative}


@dataclass(frozen=True)
class Uncertain:
    """An uncertain input: a dotted key and its distribution."""

    key: str
    dist: Distribution


@dataclass(frozen=True)
class SweepSpec:
    """A validated sweep spec (module docstring)."""

    name: str
    model: str = "ieds"
    params: str = "paper"
    scenarios: tuple[str, ...] = ()
    controllers: tuple[str, ...] = ("none", "pd-hci")
    outputs: tuple[str, ...] = OUTPUT_GROUPS
    sampler: str = "lhs"
    samples: int = 32
    seed: int = 0
    second_order: bool = False
    parameters: tuple[Uncertain, ...] = ()
    limits: Mapping[str, tuple[float | None, float | None]] = field(default_factory=dict)
    batch_size: int | None = None
    model_options: Mapping[str, Any] = field(default_factory=dict)
    description: str = ""
    source: str = "<spec>"

    @property
    def keys(self) -> list[str]:
        """The uncertain keys in spec order."""
        return [u.key for u in self.parameters]

    def with_samples(self, n: int) -> SweepSpec:
        """A copy with another sample count (``--samples``)."""
        from dataclasses import replace

        _int(self.source, "sampler.samples", n, lo=1)
        return replace(self, samples=int(n))

    def to_dict(self) -> dict[str, Any]:
        """Plain data (JSON/YAML), the layout :func:`spec_from_dict` reads."""
        return {
            "name": self.name, "description": self.description, "model": self.model,
            "model_options": dict(self.model_options), "params": self.params,
            "scenarios": list(self.scenarios), "controllers": list(self.controllers),
            "outputs": list(self.outputs),
            "sampler": {"method": self.sampler, "samples": self.samples, "seed": self.seed,
                        "second_order": self.second_order},
            "parameters": {u.key: u.dist.to_dict() for u in self.parameters},
            "limits": {k: {"min": lo, "max": hi} for k, (lo, hi) in self.limits.items()},
            "batch_size": self.batch_size,
        }

    def digest(self) -> str:
        """SHA-256 of everything that decides the sample table and its outputs."""
        d = self.to_dict()
        for k in ("description", "limits", "batch_size"):
            d.pop(k)
        return hashlib.sha256(json.dumps(d, sort_keys=True).encode()).hexdigest()


# ---- validation helpers ------------------------------------------------------------------------
def _num(src: str, key: str, val: Any) -> float:
    if isinstance(val, bool) or not isinstance(val, (int, float, str)):
        raise SpecError(f"{src}: {key} must be a number, got {val!r}")
    try:
        x = float(val)
    except ValueError:
        raise SpecError(f"{src}: {key} must be a number, got {val!r}") from None
    if not math.isfinite(x):
        raise SpecError(f"{src}: {key} must be finite, got {val!r}")
    return x


def _int(src: str, key: str, val: Any, lo: int | None = None) -> int:
    if isinstance(val, bool) or not isinstance(val, int):
        if not (isinstance(val, float) and val.is_integer()):
            raise SpecError(f"{src}: {key} must be an integer, got {val!r}")
    if lo is not None and val < lo:
        raise SpecError(f"{src}: {key} = {val!r} must be >= {lo}")
    return int(val)


def _names(src: str, key: str, val: Any, allowed: tuple[str, ...] | None = None) -> tuple:
    if isinstance(val, str):
        val = [val]
    if not isinstance(val, (list, tuple)) or not all(isinstance(v, str) for v in val):
        raise SpecError(f"{src}: {key} must be a list of names, got {val!r}")
    if allowed is not None:
        for v in val:
            if v not in allowed:
                raise SpecError(f"{src}: {key} entry {v!r} is not one of {', '.join(allowed)}")
    return tuple(dict.fromkeys(val))


def distribution_from_dict(src: str, key: str, data: Any) -> Distribution:
    """One ``parameters`` entry; errors name ``parameters.KEY.FIELD`` and the value."""
    where = f"parameters.{key}"
    if not isinstance(data, Mapping):
        raise SpecError(f"{src}: {where} must be a mapping with 'dist', got {data!r}")
    kind = data.get("dist")
    if kind not in DISTRIBUTIONS:
        raise SpecError(f"{src}: {where}.dist = {kind!r}: expected one of "
                        f"{', '.join(DISTRIBUTIONS)}")
    need = DISTRIBUTIONS[kind]
    extra = set(data) - set(need) - {"dist", "relative"}
    if extra:
        raise SpecError(f"{src}: {where}: unknown field(s) {', '.join(sorted(extra))} for "
                        f"dist {kind} (expected {', '.join(need)}[, relative])")
    missing = [n for n in need if n not in data]
    if missing:
        raise SpecError(f"{src}: {where}: dist {kind} needs {', '.join(missing)}")
    args = {n: _num(src, f"{where}.{n}", data[n]) for n in need}
    relative = data.get("relative", False)
    if not isinstance(relative, bool):
        raise SpecError(f"{src}: {where}.relative must be true or false, got {relative!r}")
    if "low" in args and args["high"] < args["low"]:
        raise SpecError(f"{src}: {where}: high = {args['high']!r} is below low = "
                        f"{args['low']!r}")
    if kind == "truncnormal" and not args["high"] > args["low"]:
        raise SpecError(f"{src}: {where}: truncnormal needs high > low, got "
                        f"[{args['low']!r}, {args['high']!r}]")
    for n in ("sd", "sigma"):
        if n in args and args[n] < 0:
            raise SpecError(f"{src}: {where}.{n} = {args[n]!r} must be >= 0")
    if kind == "truncnormal" and args["sd"] <= 0:
        raise SpecError(f"{src}: {where}.sd = {args['sd']!r} must be > 0 for truncnormal")
    if kind == "lognormal" and args["median"] <= 0:
        raise SpecError(f"{src}: {where}.median = {args['median']!r} must be > 0")
    return Distribution(kind, args, relative)


def _check_ieds_keys(src: str, spec_params: str, keys: list[str]) -> None:
    """Every uncertain key must be a numeric field of the base set (or a scenario key)."""
    import warnings

    from ieds_plant.errors import IedsPlantError
    from ieds_plant.params import load_params

    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            flat = load_params(spec_params, warn=False).to_flat()
    except IedsPlantError as exc:
        raise SpecError(f"{src}: params = {spec_params!r}: {exc}") from None
    for k in keys:
        if k in SCENARIO_KEYS:
            continue
        if k not in flat:
            sec = k.partition(".")[0]
            near = sorted(f for f in flat if f.startswith(sec + "."))
            hint = f"; {sec} has: {', '.join(near)}" if near else (
                f"; sections: {', '.join(sorted({f.partition('.')[0] for f in flat} - {'name'}))}"
                f", or {', '.join(SCENARIO_KEYS)}")
            raise SpecError(f"{src}: parameters.{k}: unknown parameter key {k!r}{hint}")
        if isinstance(flat[k], bool) or not isinstance(flat[k], (int, float)):
            raise SpecError(f"{src}: parameters.{k}: {flat[k]!r} is not a number")


def spec_from_dict(data: Any, *, source: str = "<dict>", base_dir: Path | None = None
                   ) -> SweepSpec:
    """Validate a spec mapping (module docstring); relative file paths resolve in ``base_dir``."""
    src = source
    if not isinstance(data, Mapping):
        raise SpecError(f"{src}: top level must be a mapping, got {type(data).__name__}")
    unknown = set(data) - _TOP_KEYS
    if unknown:
        raise SpecError(f"{src}: unknown key(s) {', '.join(sorted(unknown))} (expected: "
                        f"{', '.join(sorted(_TOP_KEYS))})")

    def path_or_name(key: str, v: str) -> str:
        p = Path(v)
        if base_dir is not None and (v.endswith((".yaml", ".yml")) or "/" in v):
            p = p if p.is_absolute() else base_dir / p
            if not p.is_file():
                raise SpecError(f"{src}: {key} = {v!r}: no such file {p}")
            return str(p.resolve())
        return v

    model = data.get("model", "ieds")
    if model not in MODELS:
        raise SpecError(f"{src}: model = {model!r}: expected one of {', '.join(MODELS)}")
    name = data.get("name", Path(source).stem)
    if not isinstance(name, str) or not name:
        raise SpecError(f"{src}: name must be a non-empty string, got {name!r}")
    opts = data.get("model_options") or {}
    if not isinstance(opts, Mapping):
        raise SpecError(f"{src}: model_options must be a mapping, got {opts!r}")
    for k, v in opts.items():
        _num(src, f"model_options.{k}", v)
    params = data.get("params", "paper")
    if not isinstance(params, str):
        raise SpecError(f"{src}: params must be a set name or a file, got {params!r}")
    params = path_or_name("params", params)
    scenarios = tuple(path_or_name("scenarios", s)
                      for s in _names(src, "scenarios", data.get("scenarios", [])))
    controllers = _names(src, "controllers", data.get("controllers", ["none", "pd-hci"]),
                         CONTROLLER_MODES)
    outputs = _names(src, "outputs", data.get("outputs", list(OUTPUT_GROUPS)), OUTPUT_GROUPS)
    if model == "ieds" and "metrics" in outputs and not scenarios:
        raise SpecError(f"{src}: outputs include 'metrics' but scenarios is empty")
    if model == "ieds" and "metrics" in outputs and not controllers:
        raise SpecError(f"{src}: outputs include 'metrics' but controllers is empty")

    smp = data.get("sampler", {})
    if isinstance(smp, str):
        smp = {"method": smp}
    if not isinstance(smp, Mapping):
        raise SpecError(f"{src}: sampler must be a mapping, got {smp!r}")
    bad = set(smp) - {"method", "samples", "seed", "second_order"}
    if bad:
        raise SpecError(f"{src}: sampler: unknown key(s) {', '.join(sorted(bad))}")
    method = smp.get("method", "lhs")
    if method not in SAMPLERS:
        raise SpecError(f"{src}: sampler.method = {method!r}: expected one of "
                        f"{', '.join(SAMPLERS)}")
    samples = _int(src, "sampler.samples", smp.get("samples", 32), lo=1)
    seed = _int(src, "sampler.seed", smp.get("seed", 0), lo=0)
    second = smp.get("second_order", False)
    if not isinstance(second, bool):
        raise SpecError(f"{src}: sampler.second_order must be true or false, got {second!r}")

    pdata = data.get("parameters") or {}
    if not isinstance(pdata, Mapping):
        raise SpecError(f"{src}: parameters must be a mapping of dotted keys, got {pdata!r}")
    unc = tuple(Uncertain(str(k), distribution_from_dict(src, str(k), v))
                for k, v in pdata.items())
    if method == "saltelli" and not unc:
        raise SpecError(f"{src}: sampler.method = 'saltelli' needs at least one parameter")
    if model == "ieds":
        _check_ieds_keys(src, params, [u.key for u in unc])
    elif model == "ishigami" and len(unc) != 3:
        raise SpecError(f"{src}: model = 'ishigami' needs exactly 3 parameters, "
                        f"got {len(unc)}")

    ldata = data.get("limits") or {}
    if not isinstance(ldata, Mapping):
        raise SpecError(f"{src}: limits must be a mapping of outputs, got {ldata!r}")
    limits: dict[str, tuple[float | None, float | None]] = {}
    for k, v in ldata.items():
        if not isinstance(v, Mapping) or not v or set(v) - {"min", "max"}:
            raise SpecError(f"{src}: limits.{k} must be a mapping with min and/or max, "
                            f"got {v!r}")
        lo = None if v.get("min") is None else _num(src, f"limits.{k}.min", v["min"])
        hi = None if v.get("max") is None else _num(src, f"limits.{k}.max", v["max"])
        if lo is not None and hi is not None and hi < lo:
            raise SpecError(f"{src}: limits.{k}: max = {hi!r} is below min = {lo!r}")
        limits[str(k)] = (lo, hi)
    bs = data.get("batch_size")
    bs = None if bs is None else _int(src, "batch_size", bs, lo=1)
    desc = data.get("description", "")
    return SweepSpec(name=name, model=model, params=params, scenarios=scenarios,
                     controllers=controllers, outputs=outputs, sampler=method,
                     samples=samples, seed=seed, second_order=second, parameters=unc,
                     limits=limits, batch_size=bs, model_options=dict(opts),
                     description=str(desc or ""), source=source)


def load_spec(path: str | Path | None = None) -> SweepSpec:
    """Load and validate a spec file (``None``: the packaged default spec)."""
    p = Path(path) if path is not None else DEFAULT_SPEC
    if not p.is_file():
        raise SpecError(f"sweep spec {str(p)!r} is not a readable file")
    try:
        data = load_yaml(p.read_text())
    except yaml.YAMLError as exc:
        raise SpecError(f"{p}: invalid YAML: {exc}") from None
    return spec_from_dict(data, source=str(p), base_dir=p.resolve().parent)

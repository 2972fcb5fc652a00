"""Calibrate the plant to a bench from its bags (``ieds calibrate``; docs/calibration.md).

The bag-facing half of :mod:`ieds_plant.identification`:

1. **Read** each bag (:class:`~ieds_tools.bags.reader.BagReader`): the Section 4.2
   signals as ``ieds compare`` extracts them (:func:`~ieds_tools.bags.signals.
   extract_signals`: vehicle speed km/h, motor speed rpm, acceleration m/s², half-shaft torque
   N·m), the recorded torque reference (``/ieds/command/motor_torque`` torque.z), the harmonic
   voltages if recorded, and the load command (``/ieds/bench/load_torque``, else
   ``speed_reference`` y), all held (zero order) onto the joint_states sample grid.
2. **Bench configuration as recorded** (metadata ``custom_data``): ``ieds.bench.dyno_bench``
   (the dynamometer bench's inertia layout, :func:`~ieds_bench_bridge.emulator.
   dyno_bench_params`, and the vehicle speed read at the wheel), ``ieds.scenario`` (initial
   speed, load and road load) and ``ieds.rate_hz`` (must be the plant's loop rate). Never the
   deviations a bench emulator wrote (``ieds.bench.plant``, ``ieds.bench.emulator``): those are
   what the fit has to find. Without metadata: no dyno layout unless the scenario has no road
   load, initial speed from the first speed reference (else the first samples), rate from the
   stamps.
3. **Fit** (:func:`ieds_plant.identification.fit`) the chosen keys plus the delay and the offsets
   of motor speed, vehicle speed and half-shaft torque (not acceleration), all bags at once.
4. **Metrics before/after** with ``ieds compare``'s own code (:func:`~ieds_tools.bags.
   compare.compare_signals`, ``align="none"``: the replay is on the bag's stamps): A = the model
   replay, B = the bag. *Before*: the nominal set, the lockstep delay of one period, no hold, no
   offsets. *After*: the fitted values, delay and hold, with the fitted offsets added to the
   model.
5. **Output**: a parameter file (``base: <set>`` plus only the values that differ from it, with a
   header naming the bags and the time, and its evidence: the bags' SHA-256, the intervals,
   verdicts and misfit, :func:`read_evidence`) written atomically (temp file, checked with
   :func:`~ieds_plant.params.load_params`, then renamed: no partial file on any error); optional
   report directory with overlay plots (before/after) and ``report.md``.
6. **Suggestion** (``suggest``): which shipped manoeuvre, recorded on the same bench, would
   separate the fitted parameters best (:func:`suggest_manoeuvres`).

**Inertia keys** (``inertia="rotor-load"``, default): ``drivetrain.i_m``, ``i_w`` or ``i_v`` in
the fit stand for two scale factors: the rotor ``drivetrain.i_m`` and the load side
``drivetrain.i_w+i_v`` (wheels and vehicle by one factor: on a dynamometer bench they act only as
the dyno rotor ``i_w + (i_v - 1)/2``, so apart they are not identifiable). A bench's rotor and
its dynamometer (or vehicle) are different machines: one common factor on all three
(``inertia="scale"``) is right only when their errors agree, and otherwise biases the rotor
inertia and the half-shaft stiffness along their correlated direction (docs/calibration.md).
``inertia="separate"`` fits each key alone.
"""
from __future__ import annotations

import dataclasses
import datetime as _dt
import json
import math
import os
import tempfile
from collections.abc import Callable, Iterable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import yaml

from ieds_common.paramfile import load_yaml
from ieds_plant import identification as I
from ieds_plant.params import BUILTIN_SETS, PlantParams, load_params
from ieds_tools.bags import topics as T
from ieds_tools.bags.compare import SIGNALS, UNITS, CompareOptions, compare_signals
from ieds_tools.bags.reader import BagReader
from ieds_tools.bags.signals import (
    BagSignals,
    Series,
    extract_signals,
    read_topics,
    vehicle_acceleration,
)
from ieds_tools.errors import CalibrationError

__all__ = [
    "INERTIA_GROUP",
    "BenchRecording",
    "Calibration",
    "calibrate",
    "fit_parameters",
    "read_recording",
    "write_params_atomic",
]

INERTIA_GROUP = ("drivetrain.i_m", "drivetrain.i_w", "drivetrain.i_v")
#: ``--inertia`` modes: what an inertia key in ``--fit`` stands for (module docstring).
INERTIA_MODES = ("rotor-load", "scale", "separate")
ROTOR_INERTIA = "drivetrain.i_m"
#: The load side's inertia: wheels and vehicle by one factor (on a dynamometer bench they act
#: only as the dyno rotor ``i_w + (i_v - 1)/2``).
LOAD_INERTIA = "drivetrain.i_w+i_v"
#: custom_data keys the calibration must not read (the deviations an emulator applied).
DEVIATION_KEYS = ("ieds.bench.plant", "ieds.bench.emulator")
RPM = 60.0 / (2.0 * math.pi)
LOCKSTEP_DELAY = 1.0  # periods: a lockstep loop answers the state it has just received
#: Below this R² after the fit on any signal of a bag, the model does not replay the bag.
REPLAY_R2_MIN = 0.99


@dataclass(frozen=True)
class BenchRecording:
    """One bag as the fit needs it.

    Attributes:
        path: the bag.
        signals: its Section 4.2 signals (``ieds compare``'s extraction).
        inputs: the recorded commands on the sample grid.
        measurements: the measured channels on the same grid.
        t_s: (N,) the grid [s, the bag's axis].
        dyno_bench: the dynamometer bench's inertia layout applies.
        scenario: scenario name ('' if unknown).
        rate_hz: loop rate of the recording.
        source: where the configuration came from (for the report).
        accel_window_s: the acceleration's Savitzky-Golay window [s].
        controller: the controller mode it was recorded with (metadata ``ieds.controller``;
            ``none`` when not recorded).
    """

    path: str
    signals: BagSignals
    inputs: I.ReplayInputs
    measurements: I.Measurements
    t_s: np.ndarray
    dyno_bench: bool
    scenario: str
    rate_hz: float
    source: dict[str, str] = field(default_factory=dict)
    accel_window_s: float = 0.02
    controller: str = "none"


def strip_deviations(bag: str | os.PathLike[str]) -> Path:
    """Remove the deviation keys (:data:`DEVIATION_KEYS`) from a bag directory's
    metadata.yaml in place: a bench bag as a user would have it, whose deviations the fit must
    find (the calibration never reads them anyway)."""
    meta_path = Path(bag) / "metadata.yaml"
    meta = load_yaml(meta_path.read_text())
    info = meta["rosbag2_bagfile_information"]
    cd = info.get("custom_data") or {}
    for key in DEVIATION_KEYS:
        cd.pop(key, None)
    info["custom_data"] = cd
    meta_path.write_text(yaml.safe_dump(meta, sort_keys=False))
    return Path(bag)


def _hold(t_src: np.ndarray, v: np.ndarray, t: np.ndarray) -> np.ndarray:
    """Zero-order hold of (t_src, v) at t (the first value before the first sample)."""
    idx = np.searchsorted(t_src, t + 1e-9, side="right") - 1
    return np.asarray(v[np.clip(idx, 0, v.size - 1)])


def read_recording(path: str | os.PathLike[str], params: PlantParams, *,
                   r_tyre: float = 0.315, accel_window_s: float = 0.02,
                   recover: bool = False) -> BenchRecording:
    """Read one bag into commands and measured channels (module docstring, steps 1-2).

    Raises:
        MissingTopicError: no joint_states or no motor_torque commands.
        BagTruncatedError: a bag cut off mid-write (unless ``recover``).
        CalibrationError: no load command, a rate that is not the plant's, too few samples.
    """
    from ieds_controller.errors import ScenarioError
    from ieds_controller.scenarios import load_scenario

    with BagReader(path, recover=recover) as reader:
        reader.require([T.JOINT_STATES, T.MOTOR_TORQUE])
        if T.LOAD_TORQUE not in reader.topics and T.SPEED_REFERENCE not in reader.topics:
            raise CalibrationError(
                f"bag {path}: no load command ({T.LOAD_TORQUE} or {T.SPEED_REFERENCE}): cannot "
                "replay the load")
        meta = {k: v for k, v in reader.custom_data.items() if k not in DEVIATION_KEYS}
        sig = extract_signals(reader, r_tyre=r_tyre, accel_window_s=accel_window_s)
        cmd = read_topics(reader, {
            T.MOTOR_TORQUE: [("tref", "torque", 2)],
            T.LOAD_TORQUE: [("load", "torque", 2)],
            T.HARMONIC_VOLTAGE: [("d5", "position", 0), ("q5", "position", 1),
                                 ("d7", "position", 2), ("q7", "position", 3)],
        })
    t0 = sig.t0_ns
    t_meas = sig.motor_speed.t
    if t_meas.size < 50:
        raise CalibrationError(f"bag {path}: {t_meas.size} joint_states samples, too few to fit")
    period = params.solver.loop_period_s
    dts = np.diff(t_meas)
    rate = float(meta.get("ieds.rate_hz") or 1.0 / float(np.median(dts)))
    if abs(rate * period - 1.0) > 1e-3:
        raise CalibrationError(
            f"bag {path}: recorded at {rate:g} Hz, the plant's loop runs at {1 / period:g} Hz "
            "(solver.loop_period_s); replay needs one sample per loop period")
    n = int(round((t_meas[-1] - t_meas[0]) / period)) + 1
    t = t_meas[0] + period * np.arange(n)
    idx = np.round((t_meas - t_meas[0]) / period).astype(int)
    source: dict[str, str] = {}
    scen_name = meta.get("ieds.scenario", "")
    scen = None
    if scen_name:
        try:
            scen = load_scenario(scen_name)
            source["scenario"] = f"metadata ieds.scenario = {scen_name}"
        except ScenarioError:
            source["scenario"] = f"metadata names {scen_name!r}, not a known scenario"
    if "ieds.bench.dyno_bench" in meta:
        dyno = str(meta["ieds.bench.dyno_bench"]).lower() == "true"
        source["dyno_bench"] = "metadata ieds.bench.dyno_bench"
    else:
        dyno = scen is not None and not scen.road_load
        source["dyno_bench"] = ("the scenario has no road load" if dyno
                                else "no metadata: the plant's own layout")
    source["rate_hz"] = "metadata ieds.rate_hz" if "ieds.rate_hz" in meta else "stamps"

    def grid(s: Series) -> np.ndarray:
        out = np.full(n, np.nan)
        out[idx] = s.v
        return out

    st, c = cmd[T.MOTOR_TORQUE]
    tq = _hold((st - t0) / 1e9, c["tref"], t)
    if T.LOAD_TORQUE in cmd and cmd[T.LOAD_TORQUE][0].size:
        ls, lc = cmd[T.LOAD_TORQUE]
        load = _hold((ls - t0) / 1e9, lc["load"], t)
        source["load"] = T.LOAD_TORQUE
    elif sig.load_reference is not None and len(sig.load_reference):
        load = _hold(sig.load_reference.t, sig.load_reference.v, t)
        source["load"] = f"{T.SPEED_REFERENCE} y"
    else:
        raise CalibrationError(f"bag {path}: its load command topic holds no message")
    hv = None
    if T.HARMONIC_VOLTAGE in cmd and cmd[T.HARMONIC_VOLTAGE][0].size:
        hs, hc = cmd[T.HARMONIC_VOLTAGE]
        hv = np.stack([_hold((hs - t0) / 1e9, hc[k], t) for k in ("d5", "q5", "d7", "q7")],
                      axis=1)
    if scen is not None:
        w0, l0, road = scen.initial_speed_rad_s, scen.initial_load_nm, scen.road_load
    else:
        # the bench's start point: the operating point it was brought to, the first speed
        # reference (exact); else the first few speed samples (the hold reports that point:
        # their noise is a speed error that the open-loop replay keeps, a mesh-phase drift
        # that several seconds of fit turn into a parameter bias)
        l0, road = float(load[0]), not dyno
        ref = sig.speed_reference
        if ref is not None and len(ref.v) and np.isfinite(ref.v[0]):
            w0 = float(ref.v[0])
            source["initial_speed"] = "the first speed reference"
        else:
            first = grid(sig.motor_speed)[:5]
            w0 = float(np.nanmean(first)) / RPM
            source["initial_speed"] = "the mean of the first 5 motor-speed samples"
    inputs = I.ReplayInputs(tq, load, w0, l0, road_load=road, harmonic_v=hv)
    vj = 5 if dyno else 6   # the dyno reports the vehicle at its rotor (the wheel node)
    win = max(5, int(round(accel_window_s / period)) | 1)
    channels = (
        I.Channel("vehicle_speed", "velocity", vj, gain=r_tyre * 3.6, unit="km/h"),
        I.Channel("motor_speed", "velocity", 0, gain=RPM, unit="rpm"),
        I.Channel("acceleration", "derivative", vj, gain=r_tyre, offset=False,
                  derivative_window=win, unit="m/s^2"),
        I.Channel("half_shaft_torque", "effort", 5, unit="N*m"),
    )
    vals = {name: grid(sig.get(name)) for name in SIGNALS}
    meas = I.Measurements(channels, vals, period)
    return BenchRecording(path=str(path), signals=sig, inputs=inputs, measurements=meas, t_s=t,
                          dyno_bench=dyno, scenario=scen_name, rate_hz=rate, source=source,
                          accel_window_s=accel_window_s,
                          controller=str(meta.get("ieds.controller") or "none"))


def fit_parameters(params: PlantParams, keys: Iterable[str], *, inertia: str = "rotor-load"
                   ) -> list[I.FitParameter]:
    """The fitted quantities of ``--fit`` keys (module docstring: inertia keys).

    Raises:
        IdentificationError: an unknown key or one that cannot be fitted (named).
        CalibrationError: ``inertia`` not one of :data:`INERTIA_MODES`.
    """
    if inertia not in INERTIA_MODES:
        raise CalibrationError(f"inertia must be one of {', '.join(INERTIA_MODES)}, got "
                               f"{inertia!r}")
    out: list[I.FitParameter] = []
    grouped = False
    for key in keys:
        key = key.strip()
        if not key:
            continue
        if inertia != "separate" and key in INERTIA_GROUP:
            if grouped:
                continue
            grouped = True
            if inertia == "scale":
                fp = I.fit_parameter(params, "+".join([key] + [k for k in INERTIA_GROUP
                                                               if k != key]))
                out.append(I.FitParameter(key=key, targets=fp.targets, nominal=fp.nominal,
                                          lower=fp.lower, upper=fp.upper))
            else:
                out.append(I.fit_parameter(params, ROTOR_INERTIA))
                out.append(I.fit_parameter(params, LOAD_INERTIA))
        else:
            out.append(I.fit_parameter(params, key))
    return out


# ---- metrics ------------------------------------------------------------------------------------


def _model_signals(rec: BenchRecording, out: I.ReplayOutput, offsets: dict[str, float],
                   label: str) -> BagSignals:
    """The replay as BagSignals on the bag's grid (same units, acceleration as ieds compare
    differentiates the vehicle speed), sensor offsets added."""
    t = rec.t_s
    ch = {c.name: c for c in rec.measurements.channels}
    v_kmh = I.channel_prediction(ch["vehicle_speed"], out, rec.measurements.period_s)
    v_kmh = v_kmh + offsets.get("vehicle_speed", 0.0)
    acc = vehicle_acceleration(t, v_kmh / 3.6, rec.accel_window_s)
    mot = I.channel_prediction(ch["motor_speed"], out, rec.measurements.period_s)
    hs = I.channel_prediction(ch["half_shaft_torque"], out, rec.measurements.period_s)
    return BagSignals(
        path=label, t0_ns=rec.signals.t0_ns,
        vehicle_speed=Series(t, v_kmh, "km/h", "vehicle_speed"),
        motor_speed=Series(t, mot + offsets.get("motor_speed", 0.0), "rpm", "motor_speed"),
        acceleration=Series(t, acc, "m/s^2", "acceleration"),
        half_shaft_torque=Series(t, hs + offsets.get("half_shaft_torque", 0.0), "N*m",
                                 "half_shaft_torque"),
        motor_torque=Series(t, out.effort[:, 0], "N*m", "motor_torque"),
        r_tyre=rec.signals.r_tyre)


def _metrics(rec: BenchRecording, model: BagSignals) -> tuple[dict[str, dict[str, float]], Any]:
    res = compare_signals(model, rec.signals, CompareOptions(align="none"))
    keep = ("mae", "rmse", "max_error", "r2")
    return {k: {m: float(v[m]) for m in keep} for k, v in res.signals.items()}, res


# ---- output file --------------------------------------------------------------------------------


def _base_of(spec: str) -> str:
    if spec in BUILTIN_SETS:
        return spec
    try:
        data = load_yaml(Path(spec).read_text()) or {}
    except (OSError, yaml.YAMLError):
        return "paper"
    b = data.get("base") if isinstance(data, dict) else None
    return b if b in BUILTIN_SETS else "paper"


def params_document(params: PlantParams, base: str) -> dict[str, Any]:
    """``{"base": base, section: {field: value}}`` with only the values that differ from
    ``base`` (exact float comparison)."""
    ref = load_params(base, warn=False).to_flat()
    doc: dict[str, Any] = {"base": base}
    for key, val in params.to_flat().items():
        if key == "name" or ref.get(key) == val:
            continue
        sec, _, name = key.partition(".")
        doc.setdefault(sec, {})[name] = float(val) if isinstance(val, float) else val
    return doc


def write_params_atomic(path: str | os.PathLike[str], doc: dict[str, Any], header: str) -> Path:
    """Write a parameter file atomically: a temp file beside ``path``, loaded back with
    :func:`load_params` (so a file that would not load is never left), then renamed over
    ``path``. On any error the temp file is removed and ``path`` is untouched.

    Raises:
        CalibrationError: the directory is not writable or the document does not load.
    """
    out = Path(path)
    if out.suffix not in (".yaml", ".yml"):
        raise CalibrationError(f"--out {out}: a parameter file ends in .yaml")
    text = "".join(f"# {line}\n" if line else "#\n" for line in header.splitlines())
    text += yaml.safe_dump(doc, sort_keys=False, default_flow_style=False)
    try:
        out.parent.mkdir(parents=True, exist_ok=True)
        fd, tmp = tempfile.mkstemp(prefix=f".{out.stem}.", suffix=".yaml.tmp",
                                   dir=str(out.parent))
    except OSError as exc:
        raise CalibrationError(f"cannot write {out}: {exc}") from None
    try:
        with os.fdopen(fd, "w") as fh:
            fh.write(text)
            fh.flush()
            os.fsync(fh.fileno())
        try:
            load_params(tmp, warn=False)
        except Exception as exc:  # noqa: BLE001 - any reason not to load: no file
            raise CalibrationError(f"calibrated parameters do not load ({exc}); "
                                   f"{out} not written") from None
        os.replace(tmp, out)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise
    return out


# ---- evidence -----------------------------------------------------------------------------------


def bag_digest(path: str | os.PathLike[str]) -> dict[str, Any]:
    """SHA-256 of a bag's data files (the storage files, sorted by name; not metadata.yaml,
    which a copy without the deviation keys changes) and their size.

    Raises:
        CalibrationError: no data file.
    """
    import hashlib

    p = Path(path)
    files = sorted(f for f in p.iterdir() if f.suffix in (".mcap", ".db3")) if p.is_dir() \
        else [p]
    if not files or not all(f.is_file() for f in files):
        raise CalibrationError(f"bag {p}: no .mcap or .db3 file to hash")
    h = hashlib.sha256()
    size = 0
    for f in files:
        with open(f, "rb") as fh:
            for chunk in iter(lambda: fh.read(1 << 20), b""):
                h.update(chunk)
                size += len(chunk)
    return {"path": str(p), "sha256": h.hexdigest(), "files": [f.name for f in files],
            "bytes": size}


_EVIDENCE_LINE = "evidence:"


def _evidence_block(evidence: dict[str, Any]) -> str:
    """The evidence as YAML under ``evidence:``, every line a comment of the parameter file."""
    text = yaml.safe_dump({"evidence": _plain(evidence)}, sort_keys=False,
                          default_flow_style=None, width=96)
    return "\n".join(text.splitlines())


def read_evidence(path: str | os.PathLike[str]) -> dict[str, Any]:
    """The evidence block of a calibrated parameter file (bags and their SHA-256, fitted values
    with intervals and verdicts, delay, offsets, correlations, misfit).

    Raises:
        CalibrationError: the file holds no evidence block.
    """
    lines = Path(path).read_text().splitlines()
    try:
        first = lines.index(f"# {_EVIDENCE_LINE}")
    except ValueError:
        raise CalibrationError(f"{path}: no '# {_EVIDENCE_LINE}' block (not written by "
                               "ieds calibrate?)") from None
    block = []
    for line in lines[first:]:
        if not line.startswith("#"):
            break
        block.append(line[2:] if line.startswith("# ") else line[1:])
    data = load_yaml("\n".join(block)) or {}
    return dict(data.get("evidence") or {})


def _plain(x: Any) -> Any:
    """Plain YAML/JSON types (floats rounded to 7 significant digits, non-finite as None)."""
    if isinstance(x, bool) or x is None or isinstance(x, (int, str)):
        return x
    if isinstance(x, float):
        return float(f"{x:.7g}") if math.isfinite(x) else None
    if isinstance(x, dict):
        return {str(k): _plain(v) for k, v in x.items()}
    if isinstance(x, (list, tuple)):
        return [_plain(v) for v in x]
    if isinstance(x, np.generic):
        return _plain(x.item())
    return str(x)


# ---- the whole calibration ----------------------------------------------------------------------


@dataclass(frozen=True)
class Calibration:
    """Outcome of :func:`calibrate`; :meth:`as_dict` is the ``--json`` object."""

    bags: list[str]
    params_spec: str
    base: str
    keys: list[str]
    result: I.FitResult
    fit_parameters: list[I.FitParameter]
    before: list[dict[str, dict[str, float]]]
    after: list[dict[str, dict[str, float]]]
    recordings: list[BenchRecording]
    calibrated: PlantParams
    out: str | None = None
    elapsed_s: float = 0.0
    inertia: str = "rotor-load"
    report_dir: str | None = None
    compare_results: list[tuple[Any, Any, BagSignals, BagSignals]] = field(default_factory=list)
    digests: list[dict[str, Any]] = field(default_factory=list)
    suggestion: list[dict[str, Any]] | None = None

    @property
    def period_s(self) -> float:
        return self.calibrated.solver.loop_period_s

    def correlated_pairs(self, limit: float = 0.5) -> list[dict[str, Any]]:
        """Pairs of fitted plant parameters and the delay with |correlation| above ``limit``,
        strongest first."""
        r = self.result
        k = len(self.fit_parameters) + 1
        pairs = [{"a": r.names[i], "b": r.names[j], "r": float(r.correlation[i, j])}
                 for i in range(k) for j in range(i + 1, k)
                 if abs(r.correlation[i, j]) > limit]
        return sorted(pairs, key=lambda q: -abs(q["r"]))

    def as_dict(self) -> dict[str, Any]:
        r = self.result
        fitted: dict[str, Any] = {}
        for fp in self.fit_parameters:
            e = r.parameters[fp.key].as_dict()
            if len(fp.targets) > 1:
                e["scale"] = r.scales[fp.key].as_dict()
                e["scaled_keys"] = {k: r.group_values[k] for k in fp.targets}
            fitted[fp.key] = e
        ms = self.period_s * 1e3
        d = r.delay_periods
        delay = {"value": d.value * ms, "ci95": [d.ci95[0] * ms, d.ci95[1] * ms],
                 "std": d.std * ms, "identifiable": d.identifiable,
                 "lockstep_ms": LOCKSTEP_DELAY * ms,
                 "meaning": "command stamp -> the plant period that applies it"}
        if d.reason:
            delay["reason"] = d.reason
        if d.note:
            delay["note"] = d.note
        offsets = {k: {**e.as_dict(), "unit": UNITS[k]} for k, e in r.offsets.items()}
        for o in offsets.values():
            o.pop("nominal", None)
        out = {
            "bags": self.bags,
            "params": self.params_spec,
            "base": self.base,
            "inertia": self.inertia,
            "fitted": fitted,
            "offsets": offsets,
            "delay_ms": delay,
            "start_hold_ms": [lag * ms for lag in r.start_lags],
            "start_zero_torque_ms": [z * ms for z in r.start_zeros],
            "before": self.before[0] if len(self.before) == 1 else self.before,
            "after": self.after[0] if len(self.after) == 1 else self.after,
            "identifiable": r.identifiable,
            "correlation": {"names": list(r.names),
                            "matrix": np.round(r.correlation, 4).tolist(),
                            "strong_pairs": self.correlated_pairs(I.CORR_LIMIT)},
            "rms": r.rms,
            "misfit": {k: {**v, "unit": UNITS[k]} for k, v in r.misfit.items()},
            "intervals": {"method": "HAC sandwich (Bartlett)",
                          "bandwidth_samples": r.bandwidth,
                          "colour": r.colour},
            "variance_inflation": r.inflation,
            "bench": [{"bag": rec.path, "dyno_bench": rec.dyno_bench,
                       "scenario": rec.scenario, "controller": rec.controller,
                       "rate_hz": rec.rate_hz, "samples": rec.inputs.n, "from": rec.source}
                      for rec in self.recordings],
            "bag_sha256": {dg["path"]: dg["sha256"] for dg in self.digests},
            "replays": r.evaluations,
            "elapsed_s": self.elapsed_s,
            "out": self.out,
            "report": self.report_dir,
        }
        if self.suggestion is not None:
            out["suggestion"] = self.suggestion
        return out

    def evidence(self) -> dict[str, Any]:
        """What the parameter file carries (:func:`read_evidence` reads it back)."""
        d = self.as_dict()
        return {
            "bags": [{k: dg[k] for k in ("path", "sha256", "bytes")} for dg in self.digests],
            "inertia": self.inertia,
            "fitted": d["fitted"],
            "delay_ms": {k: d["delay_ms"][k] for k in ("value", "ci95", "identifiable")
                         if k in d["delay_ms"]},
            "offsets": {k: {kk: v[kk] for kk in ("value", "ci95", "unit")}
                        for k, v in d["offsets"].items()},
            "identifiable": d["identifiable"],
            "strong_correlations": d["correlation"]["strong_pairs"],
            "misfit": d["misfit"],
            "intervals": {k: d["intervals"][k] for k in ("method", "bandwidth_samples")},
            "r2_after": {f"bag {i}": {k: v["r2"] for k, v in a.items()}
                         for i, a in enumerate(self.after)},
        }


def calibrate(bags: Sequence[str | os.PathLike[str]], *, params: str = "paper",
              fit: Iterable[str] = (), inertia: str = "rotor-load", out: str | None = None,
              report_dir: str | None = None, starts: int = 1,
              mapper: Callable[..., Iterable[Any]] = map, recover: bool = False,
              suggest: bool | Sequence[str] | None = None,
              progress: Callable[[str], None] | None = None) -> Calibration:
    """Calibrate the plant to the bench of ``bags`` (module docstring).

    Args:
        bags: one or more bench bags (a shared parameter set, delay and sensor offsets).
        params: the starting parameter set (built-in name or YAML path).
        fit: dotted keys to fit (the delay and the offsets are always fitted).
        inertia: ``rotor-load`` (an inertia key fits the rotor and the load side), ``scale``
            (one common factor) or ``separate``.
        out: the parameter file to write (None: none).
        report_dir: write report.md and overlay plots there (None: none).
        starts: multi-start points.
        mapper: ``map``-like callable for the starts.
        recover: read bags cut off mid-write as far as they go (default: refuse them).
        suggest: rank extra manoeuvres (True: the shipped scenarios not yet in the bags; or
            the scenario names to weigh); None (default): only when a parameter is not
            separately identifiable; False: never.
        progress: status lines.

    Raises:
        IdentificationError, CalibrationError, BagError: named causes; nothing is written then.
    """
    import time

    say = progress or (lambda s: None)
    t_start = time.perf_counter()
    if not bags:
        raise CalibrationError("no bag to calibrate from")
    if out is not None and Path(out).suffix not in (".yaml", ".yml"):
        raise CalibrationError(f"--out {out}: a parameter file ends in .yaml")
    nominal = load_params(params, warn=False)
    base = _base_of(params)
    fps = fit_parameters(nominal, fit, inertia=inertia)
    recs = []
    for b in bags:
        say(f"reading {b}")
        recs.append(read_recording(b, nominal, recover=recover))
    dyno = {r.dyno_bench for r in recs}
    if len(dyno) != 1:
        raise CalibrationError("the bags mix a dynamometer bench and a road-load bench: "
                               "calibrate them separately")
    digests = [bag_digest(r.path) for r in recs]
    from ieds_bench_bridge.emulator import dyno_bench_params

    plant_of = dyno_bench_params if recs[0].dyno_bench else None
    res = I.fit(nominal, [r.inputs for r in recs], [r.measurements for r in recs], fps,
                delay0=LOCKSTEP_DELAY, starts=starts, mapper=mapper, plant_of=plant_of,
                progress=say, record_word="bag")
    calibrated = nominal.with_overrides(res.overrides()) if res.overrides() else nominal
    say("metrics before and after")
    before, after, cmp = [], [], []
    offs = {k: e.value for k, e in res.offsets.items()}
    for rec, lag, zero in zip(recs, res.start_lags, res.start_zeros):
        o0 = I.replay(nominal, rec.inputs, delay_periods=LOCKSTEP_DELAY, plant_of=plant_of)
        o1 = I.replay(calibrated, rec.inputs, delay_periods=res.delay_periods.value,
                      start_lag=lag, start_zero=zero, plant_of=plant_of)
        m0, r0 = _metrics(rec, _model_signals(rec, o0, {}, f"model ({params}, nominal)"))
        s1 = _model_signals(rec, o1, offs, "model (calibrated)")
        m1, r1 = _metrics(rec, s1)
        before.append(m0)
        after.append(m1)
        cmp.append((r0, r1, _model_signals(rec, o0, {}, "before"), s1))
    res = _replay_verdict(res, [str(b) for b in bags], after)
    calibrated = nominal.with_overrides(res.overrides()) if res.overrides() else nominal
    cal = Calibration(bags=[str(b) for b in bags], params_spec=str(params), base=base,
                      keys=[fp.key for fp in fps], result=res, fit_parameters=fps,
                      before=before, after=after, recordings=recs, calibrated=calibrated,
                      inertia=inertia, compare_results=cmp, digests=digests)
    separable = all(e.identifiable or not e.reason.startswith("not separately")
                    for e in res.parameters.values())
    if fps and suggest is not False and (suggest or not separable):
        names = list(suggest) if isinstance(suggest, (list, tuple)) else None
        cal = dataclasses.replace(cal, suggestion=suggest_manoeuvres(
            cal, nominal, plant_of, candidates=names, progress=say))
    if out is not None:
        stamp = _dt.datetime.now(_dt.UTC).strftime("%Y-%m-%d %H:%M:%S UTC")
        header = "\n".join([
            f"calibrated by ieds calibrate at {stamp}",
            f"from: {', '.join(str(b) for b in bags)}",
            f"start: {params}; fitted: {', '.join(fp.key for fp in fps) or '(none)'}"
            f" (inertia: {inertia})",
            f"delay {res.delay_periods.value * cal.period_s * 1e3:.3f} ms and sensor offsets "
            f"{json.dumps({k: round(v, 4) for k, v in offs.items()})} are bench properties, "
            "not plant parameters: see the evidence below and the report",
            "",
            _evidence_block(cal.evidence()),
        ])
        doc = params_document(calibrated, base)
        doc = {"base": doc.pop("base"), "name": Path(out).stem, **doc}
        say(f"writing {out}")
        cal = dataclasses.replace(cal, out=str(write_params_atomic(out, doc, header)))
    cal = dataclasses.replace(cal, elapsed_s=time.perf_counter() - t_start)
    if report_dir is not None:
        cal = dataclasses.replace(cal, report_dir=str(report_dir))
        write_report(cal, report_dir)
    return cal


def _replay_verdict(res: I.FitResult, bags: Sequence[str],
                    after: Sequence[dict[str, dict[str, float]]]) -> I.FitResult:
    """A fit whose calibrated model does not replay a bag (an R² after the fit below
    :data:`REPLAY_R2_MIN` on a signal) has no interval to trust: every fitted parameter is then
    not identifiable, the reason naming the bag and the signal."""
    worst = [(min(a.items(), key=lambda kv: kv[1]["r2"]), b) for a, b in zip(after, bags)]
    bad = [(b, name, m["r2"]) for (name, m), b in worst if not m["r2"] >= REPLAY_R2_MIN]
    if not bad:
        return res
    b, name, r2 = bad[0]
    why = (f"the calibrated model does not replay bag {b} ({name} R² {r2:.4f} after the fit): "
           "the intervals assume it does; see misfit")
    mark = {k: dataclasses.replace(e, identifiable=False, reason=why, note="")
            for k, e in res.parameters.items()}
    scales = {k: dataclasses.replace(e, identifiable=False, reason=why, note="")
              for k, e in res.scales.items()}
    return dataclasses.replace(res, parameters=mark, scales=scales)


# ---- which manoeuvre next -----------------------------------------------------------------------

#: The manoeuvres :func:`suggest_manoeuvres` weighs by default (the shipped scenarios).
CANDIDATE_MANOEUVRES = ("load_reversal", "runup", "steady_3000rpm_40Nm")


def suggest_manoeuvres(cal: Calibration, nominal: PlantParams,
                       plant_of: Callable[[PlantParams], PlantParams] | None, *,
                       candidates: Sequence[str] | None = None,
                       progress: Callable[[str], None] | None = None) -> list[dict[str, Any]]:
    """Rank manoeuvres by what a bag of each, recorded on the same bench with the same
    controller mode, would add to this fit: its commands from the offline closed loop
    (:func:`ieds_controller.simulate.run_scenario`) on the calibrated plant, its information
    at the fitted point (:func:`~ieds_plant.identification.design_information`), the
    predicted largest |correlation| among the fitted parameters and the delay, and each
    interval's predicted ratio (:func:`~ieds_plant.identification.predict_design`).

    Returns:
        ``[{"scenario", "duration_s", "max_abs_correlation": [now, with it], "ci95_ratio":
        {key: ratio}, "correlation": {pair: r}}]``, the lowest predicted correlation first.
    """
    from ieds_controller.scenarios import load_scenario
    from ieds_controller.simulate import run_scenario

    say = progress or (lambda s: None)
    have = {rec.scenario for rec in cal.recordings}
    names = list(candidates) if candidates else [c for c in CANDIDATE_MANOEUVRES
                                                 if c not in have]
    mode = cal.recordings[0].controller
    if mode not in ("none", "pd", "hci", "pd-hci"):
        mode = "none"
    fps = cal.fit_parameters
    k = len(fps) + 1
    channels = cal.recordings[0].measurements.channels
    bench = plant_of(cal.calibrated) if plant_of is not None else cal.calibrated
    rows: list[dict[str, Any]] = []
    for name in names:
        say(f"suggest: weighing a bag of {name} ({mode})")
        sc = load_scenario(name)
        run = run_scenario(bench, sc, mode)
        hv = run.harmonic_v if np.any(run.harmonic_v) else None
        inputs = I.ReplayInputs(run.torque_ref_nm, run.load_torque_nm, sc.initial_speed_rad_s,
                                sc.initial_load_nm, road_load=sc.road_load, harmonic_v=hv)
        info = I.design_information(nominal, inputs, channels, fps, cal.result,
                                    period_s=cal.period_s, plant_of=plant_of)
        pred = I.predict_design(cal.result, [info])
        names_k = pred.names[:k]
        rows.append({
            "scenario": sc.name, "duration_s": sc.duration_s,
            "max_abs_correlation": list(pred.max_abs_correlation),
            "ci95_ratio": {nm: pred.std_ratio[nm] for nm in names_k},
            "correlation": {f"{names_k[i]} ~ {names_k[j]}": float(pred.correlation[i, j])
                            for i in range(k) for j in range(i + 1, k)},
        })
    rows.sort(key=lambda r: r["max_abs_correlation"][1])
    return rows


def write_report(cal: Calibration, directory: str | os.PathLike[str]) -> Path:
    """report.md, calibration.json and overlay_before/after_<i>.png in ``directory``."""
    from ieds_tools.bags.compare import plot_overlay

    d = Path(directory)
    d.mkdir(parents=True, exist_ok=True)
    for i, (r0, r1, s0, s1) in enumerate(cal.compare_results):
        meas = cal.recordings[i].signals
        plot_overlay(s0, meas, r0, d / f"overlay_before_{i}.png", labels=("model, nominal",
                                                                         "bench"))
        plot_overlay(s1, meas, r1, d / f"overlay_after_{i}.png", labels=("model, calibrated",
                                                                        "bench"))
    dd = cal.as_dict()
    (d / "calibration.json").write_text(json.dumps(dd, indent=2, default=str))
    lines = [f"# Calibration of `{cal.params_spec}` to {', '.join(cal.bags)}", ""]
    lines += ["| fitted | nominal | value | 95 % interval | identifiable |",
              "|---|---|---|---|---|"]
    for k, e in dd["fitted"].items():
        ok = "yes" if e["identifiable"] else f"**no**: {e.get('reason', '')}"
        if e.get("note"):
            ok += f" ({e['note']})"
        lines.append(f"| {k} | {e.get('nominal', float('nan')):.6g} | {e['value']:.6g} | "
                     f"{e['ci95'][0]:.6g} .. {e['ci95'][1]:.6g} | {ok} |")
    dl = dd["delay_ms"]
    lines.append(f"| delay [ms] | {dl['lockstep_ms']:.3g} | {dl['value']:.4g} | "
                 f"{dl['ci95'][0]:.4g} .. {dl['ci95'][1]:.4g} | "
                 f"{'yes' if dl['identifiable'] else 'no'} |")
    for k, e in dd["offsets"].items():
        lines.append(f"| offset {k} [{e['unit']}] | 0 | {e['value']:.4g} | "
                     f"{e['ci95'][0]:.4g} .. {e['ci95'][1]:.4g} | "
                     f"{'yes' if e['identifiable'] else 'no'} |")
    lines += ["", "| signal | R² before | R² after | RMSE before | RMSE after |",
              "|---|---|---|---|---|"]
    for i, (b, a) in enumerate(zip(cal.before, cal.after)):
        for name in SIGNALS:
            lines.append(f"| {name} ({UNITS[name]}){f' bag {i}' if len(cal.before) > 1 else ''}"
                         f" | {b[name]['r2']:.5f} | {a[name]['r2']:.5f} | "
                         f"{b[name]['rmse']:.4g} | {a[name]['rmse']:.4g} |")
    lines += ["", f"Residual after the fit ({dd['intervals']['method']}, bandwidth "
              f"{dd['intervals']['bandwidth_samples']} samples):", "",
              "| signal | noise RMS | systematic RMS |", "|---|---|---|"]
    for name, m in dd["misfit"].items():
        lines.append(f"| {name} ({m['unit']}) | {m['noise']:.4g} | {m['systematic']:.4g} |")
    if cal.suggestion:
        lines += ["", "A further bag (predicted, same bench and controller):", "",
                  "| manoeuvre | largest abs(r) now | with it | interval ratios |",
                  "|---|---|---|---|"]
        for row in cal.suggestion:
            ratios = ", ".join(f"{k} x{v:.2g}" for k, v in row["ci95_ratio"].items())
            lines.append(f"| {row['scenario']} | {row['max_abs_correlation'][0]:.3f} | "
                         f"{row['max_abs_correlation'][1]:.3f} | {ratios} |")
    lines += ["", f"Parameter file: `{cal.out}`." if cal.out else "No parameter file written.",
              "Overlays: " + ", ".join(f"`overlay_before_{i}.png`, `overlay_after_{i}.png`"
                                       for i in range(len(cal.compare_results))) + ".", ""]
    (d / "report.md").write_text("\n".join(lines))
    return d

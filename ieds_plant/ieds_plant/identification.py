"""System identification of the plant from a recorded run: replay, residuals, bounded least
squares, 95 % intervals and identifiability (arrays in, frozen dataclasses out; no bag, no ROS).

**Replay.** The recorded commands (torque reference, harmonic voltages, load torque) drive the
offline :class:`~ieds_plant.plant.Plant` on the recording's sample grid (one loop period per
sample). Two timing quantities link the recording to the plant:

- ``delay_periods`` (fitted, continuous): the step that produces sample ``i`` applies the command
  recorded at the fractional index ``i - delay`` (Keys' cubic convolution of the recorded
  commands: exact at whole periods and smooth in the delay; before the first sample, the first
  command). A lockstep loop answering the
  state it has just received gives 1 period; every period a frame waits on the bus (feedback or
  command latency, rounded up to the loop period) adds one.
- ``start_lag`` (integer, found by a scan, :func:`estimate_start_lag`): the plant is held at its
  initial operating point for that many samples before it advances (a bench holds its plant until
  the motor controller and the dynamometer are enabled). It sets the phase of the
  angle-dependent excitation (gear runout, transmission error) relative to the stamps. With it,
  ``start_zero`` (integer, same scan): periods after the hold that apply zero torque (a bridge
  that arms with a zero command, whatever the controller had asked while disarmed).

**Model of a measurement.** ``y_meas = gain * y_model + offset + noise`` per channel, with
``y_model`` a joint velocity, a joint effort or the time derivative of a joint velocity
(Savitzky-Golay quadratic over ``derivative_window`` samples, as the bag tools differentiate the
vehicle speed) and ``offset`` the sensor's offset (fitted for every channel that allows one).

**Fit.** Each fitted plant quantity is a *scale factor* ``s`` on one or several dotted keys
(``value = s * nominal``; a tied group scales all its keys by the same factor). Unknowns: the
scale factors and the delay (nonlinear, bounded) and the offsets (linear: for given nonlinear
unknowns they are the weighted means of the channel residuals, so they are projected out of the
nonlinear search and put back for the uncertainty). Residuals are weighted per channel: first by
1/std of the measured channel, then by 1/RMS of its residual at the first optimum (a second pass
starts from it), so every channel counts as its own noise level. ``scipy.optimize.least_squares``
(trust region reflective, bounds, forward differences) runs from several starting points through
a caller-given ``map`` (builtin ``map``; a Dask client's ``map``/``gather`` can be plugged in).

**Uncertainty.** At the optimum, the Jacobian ``J`` of the weighted residuals with respect to all
unknowns (offset columns exact) gives a heteroscedasticity-and-autocorrelation-consistent (HAC)
sandwich ``cov = A^+ S A^+`` with ``A = J^T J`` and ``S`` the long-run covariance of the scores
``g_t = sum_c J_{c,t}^T r_{c,t}`` (every channel's term at sample ``t`` summed: the channels'
cross-correlation counts) with Bartlett weights up to a bandwidth ``L``
(:func:`long_run_covariance`, :func:`hac_bandwidth`: Andrews' AR(1) plug-in, at least
``HAC_MIN_LAGS``); recordings are independent blocks. Coloured residuals (quantisation, the
derivative filter, stale samples, unmodelled dynamics) carry fewer independent samples than their
count, and a systematic misfit shows up as a strongly coloured score: both widen ``S``. 95 %
intervals are ``value +- 1.96 sigma``; correlations from ``cov``. Beside it: ``colour`` (the HAC
standard deviation over the white-noise one, per unknown) and ``misfit`` per channel (the
residual split into its sample-to-sample noise, from the lag-1 variogram, and the systematic
rest that the model leaves).

**Identifiability.** A fitted unknown is *not identifiable* when (a) its column of ``J`` is zero
or lies in a flat direction: the smallest singular value of the column-scaled ``J`` below
``FLAT_SV_RATIO`` of the largest with this unknown the largest component of that singular
vector, or its relative half-interval above ``FLAT_REL_CI``; or (b) its correlation with another
fitted unknown exceeds ``CORR_LIMIT`` in magnitude *and* its 95 % half-interval exceeds
``CORR_REL_CI`` of its value: "not separately identifiable" from these recordings, another
manoeuvre is needed (:func:`design_information` predicts what a candidate recording adds). A
strong correlation with a tight interval (e.g. a shaft stiffness and the inertia its mode
frequency also depends on) is kept as a note that shows the correlation's cost: the interval
beside the one the unknown would have were its partner known. The verdict carries the reason.
"""
from __future__ import annotations

import dataclasses
import math
from collections.abc import Callable, Iterable, Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from ieds_plant import core
from ieds_plant.errors import IdentificationError
from ieds_plant.params import SECTIONS, PlantParams
from ieds_plant.plant import Plant

__all__ = [
    "CORR_LIMIT",
    "CORR_REL_CI",
    "FLAT_REL_CI",
    "FLAT_SV_RATIO",
    "HAC_MIN_LAGS",
    "Channel",
    "DesignPrediction",
    "Estimate",
    "FitParameter",
    "FitResult",
    "Measurements",
    "ReplayInputs",
    "ReplayOutput",
    "channel_prediction",
    "design_information",
    "estimate_start_lag",
    "fit",
    "fit_parameter",
    "hac_bandwidth",
    "long_run_covariance",
    "predict_design",
    "replay",
    "steady_head",
]

#: |correlation| above which two fitted unknowns are reported not identifiable.
CORR_LIMIT = 0.95
#: Smallest/largest singular value of the column-scaled Jacobian below which a direction is flat.
FLAT_SV_RATIO = 1e-6
#: Relative 95 % half-interval above which a fitted scale factor counts as unconstrained.
FLAT_REL_CI = 0.5
#: Smallest bandwidth of the HAC covariance [samples] (0.1 s at 1 kHz: longer than the
#: derivative filter's window and the colour of a quantised signal).
HAC_MIN_LAGS = 100
#: Largest bandwidth as a fraction of a recording's samples.
HAC_MAX_FRACTION = 0.25
#: A strongly correlated unknown is still identifiable if its 95 % half-interval stays within
#: this fraction of its value (the data fix it in spite of the correlation).
CORR_REL_CI = 0.01
_Z95 = 1.959963984540054
#: Sections whose float fields may be fitted (solver settings are numerics, not physics).
FITTABLE_SECTIONS = tuple(s for s in SECTIONS if s != "solver")


# ---- records ------------------------------------------------------------------------------------


@dataclass(frozen=True)
class ReplayInputs:
    """Recorded commands on the recording's uniform sample grid (one loop period per sample).

    Attributes:
        torque_ref_nm: (N,) torque reference to the motor controller [N·m].
        load_torque_nm: (N,) external (dynamometer) load, motor side [N·m].
        initial_speed_rad_s: motor speed of the initial operating point [rad/s].
        initial_load_nm: load of the initial operating point, motor side [N·m].
        road_load: the plant's road-load model on (False: a dynamometer bench).
        harmonic_v: (N, 4) harmonic-frame voltages d5, q5, d7, q7 [V], or None (zero).
    """

    torque_ref_nm: np.ndarray
    load_torque_nm: np.ndarray
    initial_speed_rad_s: float
    initial_load_nm: float
    road_load: bool = True
    harmonic_v: np.ndarray | None = None

    def __post_init__(self) -> None:
        t = np.asarray(self.torque_ref_nm, dtype=float)
        ld = np.asarray(self.load_torque_nm, dtype=float)
        if t.ndim != 1 or t.shape != ld.shape or t.size < 2:
            raise IdentificationError(
                f"replay inputs: torque_ref_nm {t.shape} and load_torque_nm {ld.shape} must be "
                "equal-length 1-D arrays of at least 2 samples")
        if not (np.all(np.isfinite(t)) and np.all(np.isfinite(ld))):
            raise IdentificationError("replay inputs: commands must be finite (interpolate gaps)")
        object.__setattr__(self, "torque_ref_nm", t)
        object.__setattr__(self, "load_torque_nm", ld)
        if self.harmonic_v is not None:
            hv = np.asarray(self.harmonic_v, dtype=float)
            if hv.shape != (t.size, 4) or not np.all(np.isfinite(hv)):
                raise IdentificationError(
                    f"replay inputs: harmonic_v must be finite ({t.size}, 4), got {hv.shape}")
            object.__setattr__(self, "harmonic_v", hv)

    @property
    def n(self) -> int:
        """Number of samples."""
        return int(self.torque_ref_nm.size)


@dataclass(frozen=True)
class ReplayOutput:
    """Plant outputs at the recording's samples: (N, 7) velocity [rad/s] and effort [N·m] in
    joint order motor, pinion 1, gear 2, pinion 3, gear 4, wheel, vehicle (the velocities are
    period means, as the plant reports them)."""

    velocity: np.ndarray
    effort: np.ndarray


@dataclass(frozen=True)
class Channel:
    """One measured signal: ``measured = gain * model + offset``.

    Attributes:
        name: signal name (e.g. ``half_shaft_torque``).
        kind: ``velocity``, ``effort`` or ``derivative`` (d/dt of a joint velocity).
        joint: joint index 0..6 (motor .. vehicle).
        gain: measured unit per model unit (e.g. 60/2pi for rpm, the tyre radius for m/s²).
        offset: whether the sensor's offset is fitted (a derivative has none).
        derivative_window: Savitzky-Golay window [samples, odd] of a ``derivative`` channel.
        unit: the measured unit (reports).
    """

    name: str
    kind: str
    joint: int
    gain: float = 1.0
    offset: bool = True
    derivative_window: int = 21
    unit: str = ""

    def __post_init__(self) -> None:
        if self.kind not in ("velocity", "effort", "derivative"):
            raise IdentificationError(f"channel {self.name}: kind must be velocity, effort or "
                                      f"derivative, got {self.kind!r}")
        if not 0 <= self.joint <= 6:
            raise IdentificationError(f"channel {self.name}: joint {self.joint} not in 0..6")
        if self.kind == "derivative" and (self.derivative_window < 5
                                          or self.derivative_window % 2 == 0):
            raise IdentificationError(f"channel {self.name}: derivative_window must be odd "
                                      f">= 5, got {self.derivative_window}")


@dataclass(frozen=True)
class Measurements:
    """Measured channels on the sample grid of the :class:`ReplayInputs` (NaN: no sample).

    Attributes:
        channels: the channel descriptions.
        values: ``{channel name: (N,) measured values}`` in the channel's unit.
        period_s: sample period [s] (the plant's loop period).
    """

    channels: tuple[Channel, ...]
    values: Mapping[str, np.ndarray]
    period_s: float

    def __post_init__(self) -> None:
        if not self.channels:
            raise IdentificationError("measurements: no channel")
        vals = {}
        for ch in self.channels:
            if ch.name not in self.values:
                raise IdentificationError(f"measurements: no values for channel {ch.name!r}")
            v = np.asarray(self.values[ch.name], dtype=float)
            if v.ndim != 1:
                raise IdentificationError(f"measurements: {ch.name} must be 1-D, got {v.shape}")
            vals[ch.name] = v
        object.__setattr__(self, "values", vals)


@dataclass(frozen=True)
class FitParameter:
    """A fitted plant quantity: one scale factor on one or several dotted keys.

    Attributes:
        key: the name it is reported under (the first of ``targets`` unless a group is named).
        targets: dotted keys multiplied by the same factor.
        nominal: {target: nominal value} of the starting parameter set.
        lower, upper: bounds of the scale factor (value / nominal).
    """

    key: str
    targets: tuple[str, ...]
    nominal: Mapping[str, float]
    lower: float = 0.5
    upper: float = 2.0


@dataclass(frozen=True)
class Estimate:
    """One estimated unknown.

    Attributes:
        value: estimate (unit of the quantity).
        ci95: (lo, hi) 95 % interval.
        std: standard deviation.
        identifiable: whether the data constrain it (see the module docstring).
        reason: why it is not identifiable ('' when it is).
        note: a remark on an identifiable unknown (e.g. a strong but harmless correlation).
        nominal: the starting value (scale factors: the nominal parameter value).
    """

    value: float
    ci95: tuple[float, float]
    std: float
    identifiable: bool = True
    reason: str = ""
    nominal: float = math.nan
    note: str = ""

    def as_dict(self) -> dict[str, Any]:
        d: dict[str, Any] = {"value": self.value, "ci95": [self.ci95[0], self.ci95[1]],
                             "std": self.std, "identifiable": self.identifiable}
        if self.reason:
            d["reason"] = self.reason
        if self.note:
            d["note"] = self.note
        if math.isfinite(self.nominal):
            d["nominal"] = self.nominal
        return d


@dataclass(frozen=True)
class FitResult:
    """Outcome of :func:`fit`.

    Attributes:
        parameters: {key: Estimate of the *value* (not the scale)}; a tied group also lists
            each of its keys under ``group_values``.
        scales: {key: Estimate of the scale factor value/nominal}.
        group_values: {dotted key: fitted value} of every key a fitted parameter scales.
        offsets: {channel: Estimate} in the channel's unit.
        delay_periods: Estimate of the command delay [loop periods].
        start_lags: each recording's start hold [samples] (scanned, not fitted continuously).
        start_zeros: each recording's zero-torque periods after the hold (scanned).
        correlation: (n, n) correlation matrix of ``names``.
        names: unknowns in the order of ``correlation`` (keys, 'delay', 'offset:<channel>').
        singular_values: of the column-scaled weighted Jacobian.
        rms: {channel: RMS residual at the optimum, channel unit}.
        cost: 0.5 * weighted RSS at the optimum.
        n_samples: residual samples used.
        inflation: the mean over the unknowns of the HAC variance over the white-noise one.
        starts: [(start scale factors + delay, final cost)] of the multi-start.
        evaluations: plant replays run.
        bandwidth: the HAC covariance's Bartlett bandwidth [samples].
        colour: {unknown: HAC standard deviation / white-noise standard deviation}.
        misfit: {channel: {"noise": sample-to-sample noise RMS, "systematic": the RMS of the
            rest}} of the residual (offset removed, channel unit; module docstring).
        information: (n, n) ``J^T J`` of the weighted residuals in the order of ``names``
            (the white-noise information, for :func:`predict_design`).
        weights: {channel: weight} of the final pass (1/RMS of its residual).
    """

    parameters: dict[str, Estimate]
    scales: dict[str, Estimate]
    group_values: dict[str, float]
    offsets: dict[str, Estimate]
    delay_periods: Estimate
    start_lags: tuple[int, ...]
    start_zeros: tuple[int, ...]
    correlation: np.ndarray
    names: tuple[str, ...]
    singular_values: np.ndarray
    rms: dict[str, float]
    cost: float
    n_samples: int
    inflation: float
    starts: list[tuple[tuple[float, ...], float]] = field(default_factory=list)
    evaluations: int = 0
    bandwidth: int = 0
    colour: dict[str, float] = field(default_factory=dict)
    misfit: dict[str, dict[str, float]] = field(default_factory=dict)
    information: np.ndarray | None = None
    weights: dict[str, float] = field(default_factory=dict)

    @property
    def identifiable(self) -> bool:
        """Whether every fitted plant parameter and the delay are identifiable."""
        return self.delay_periods.identifiable and all(
            e.identifiable for e in self.parameters.values())

    def overrides(self) -> dict[str, float]:
        """{dotted key: fitted value} for :meth:`PlantParams.with_overrides`."""
        return dict(self.group_values)


@dataclass(frozen=True)
class DesignPrediction:
    """What extra recordings would do to a fit (:func:`predict_design`: white-noise information
    at the fit's optimum, the same sensors and noise).

    Attributes:
        names: the unknowns (:attr:`FitResult.names` order).
        correlation: (n, n) predicted correlation matrix with the extra recordings.
        std_ratio: {unknown: predicted standard deviation / the fit's own (white-noise)}.
        max_abs_correlation: the largest |correlation| between two fitted plant parameters or
            a parameter and the delay (before, after).
    """

    names: tuple[str, ...]
    correlation: np.ndarray
    std_ratio: dict[str, float]
    max_abs_correlation: tuple[float, float]


# ---- parameters ---------------------------------------------------------------------------------


def _field_of(params: PlantParams, key: str) -> dataclasses.Field:
    sec, _, name = key.partition(".")
    if sec not in SECTIONS or not name:
        raise IdentificationError(
            f"unknown parameter {key!r}: expected section.field with a section of "
            f"{', '.join(SECTIONS)}")
    obj = getattr(params, sec)
    fields = {f.name: f for f in dataclasses.fields(obj)}
    if name not in fields:
        raise IdentificationError(
            f"unknown parameter {key!r}; {sec} has: {', '.join(sorted(fields))}")
    return fields[name]


def fit_parameter(params: PlantParams, spec: str, *, lower: float = 0.5,
                  upper: float = 2.0) -> FitParameter:
    """A :class:`FitParameter` from a key or a tied group ``a.b+c+d`` (the section carries over:
    ``drivetrain.i_m+i_w+i_v`` scales i_m, i_w and i_v by one factor).

    Raises:
        IdentificationError: an unknown key, or one that cannot be fitted (not a float, a solver
            setting, or a nominal value of 0, which a scale factor cannot move).
    """
    parts = [p.strip() for p in spec.split("+") if p.strip()]
    if not parts:
        raise IdentificationError(f"empty parameter key {spec!r}")
    sec = parts[0].partition(".")[0]
    targets = tuple(p if "." in p else f"{sec}.{p}" for p in parts)
    nominal: dict[str, float] = {}
    for key in targets:
        _field_of(params, key)
        s, _, name = key.partition(".")
        val = getattr(getattr(params, s), name)
        if s not in FITTABLE_SECTIONS:
            raise IdentificationError(
                f"parameter {key!r} cannot be fitted: solver settings are numerics, not physics")
        if isinstance(val, bool) or not isinstance(val, float):
            raise IdentificationError(
                f"parameter {key!r} cannot be fitted: it is {type(val).__name__} "
                f"({val!r}), not a continuous value")
        if val == 0.0 or not math.isfinite(val):
            raise IdentificationError(
                f"parameter {key!r} cannot be fitted: its nominal value is {val!r} and the fit "
                "moves a scale factor on it (set a non-zero starting value with --params)")
        nominal[key] = float(val)
    if not 0 < lower < 1 < upper:
        raise IdentificationError(f"scale bounds must satisfy 0 < lower < 1 < upper, got "
                                  f"{lower}, {upper}")
    return FitParameter(key=spec if len(targets) > 1 else targets[0], targets=targets,
                        nominal=nominal, lower=lower, upper=upper)


def _apply(params: PlantParams, fps: Sequence[FitParameter], scales: Sequence[float] | np.ndarray
           ) -> PlantParams:
    over = {k: fp.nominal[k] * float(s) for fp, s in zip(fps, scales) for k in fp.targets}
    return params.with_overrides(over) if over else params


# ---- replay -------------------------------------------------------------------------------------


def _keys_weights(f: np.ndarray) -> np.ndarray:
    """(N, 4) weights of Keys' cubic convolution (a = -1/2) for samples k-1, k, k+1, k+2 at the
    fraction ``f`` in [0, 1) past sample k: an interpolant that is exact at the samples and
    continuously differentiable in the position."""
    a = -0.5
    d = np.stack([1.0 + f, f, 1.0 - f, 2.0 - f], axis=1)
    near = ((a + 2) * d - (a + 3)) * d * d + 1.0
    far = ((a * d - 5 * a) * d + 8 * a) * d - 4 * a
    return np.where(d <= 1.0, near, far)


def _delayed(x: np.ndarray, delay: float) -> np.ndarray:
    """``x`` at fractional index ``i - delay`` (the first value before the start).

    Keys' cubic convolution between the recorded samples: exact at whole periods, and, unlike
    a linear interpolation, continuously differentiable in ``delay`` -- a bench on a tick grid
    has a whole-period delay, where a linear interpolation has a kink that stalls the fit a
    little beside the optimum (docs/calibration.md).
    """
    n = x.shape[0]
    pos = np.arange(n, dtype=float) - delay
    k = np.floor(pos)
    f = pos - k
    idx = np.clip(k.astype(int)[:, None] + np.arange(-1, 3)[None, :], 0, n - 1)
    return np.sum(x[idx] * _keys_weights(f), axis=1)


def replay(params: PlantParams, inputs: ReplayInputs, *, delay_periods: float = 1.0,
           start_lag: int = 0, start_zero: int = 0, n: int | None = None,
           plant_of: Callable[[PlantParams], PlantParams] | None = None) -> ReplayOutput:
    """Drive the offline plant with the recorded commands (module docstring: Replay).

    Args:
        params: model parameters.
        inputs: recorded commands.
        delay_periods: command delay [loop periods], >= 0.
        start_lag: samples the plant is held at its initial point before it advances.
        start_zero: periods after the hold that apply zero torque (a bridge that arms with a
            zero command: the command it held while disarmed is never sent).
        n: replay only the first n samples (default all).
        plant_of: maps the model parameters to the plant that runs (e.g. a dynamometer bench's
            inertia layout); None: the model itself.

    Raises:
        IdentificationError: a negative delay or lag.
        SimulationError: the plant diverged.
    """
    if not delay_periods >= 0 or start_lag < 0 or start_zero < 0:
        raise IdentificationError(f"delay {delay_periods} and start lag {start_lag} must be >= 0")
    n = inputs.n if n is None else min(int(n), inputs.n)
    pl = Plant(plant_of(params) if plant_of is not None else params)
    pl.reset(inputs.initial_speed_rad_s, inputs.initial_load_nm, inputs.road_load)
    tq = _delayed(inputs.torque_ref_nm[:n], delay_periods)
    ld = _delayed(inputs.load_torque_nm[:n], delay_periods)
    hv = None
    if inputs.harmonic_v is not None:
        hv = np.stack([_delayed(inputs.harmonic_v[:n, j], delay_periods) for j in range(4)],
                      axis=1)
    out = np.empty((n, core.NO))
    batch = np.empty((pl.n_sub, core.NB))
    init = pl.output().vector
    zeros = np.zeros(4)
    for i in range(n):
        if i < start_lag:
            out[i] = init
            continue
        torque = 0.0 if i < start_lag + start_zero else float(tq[i])
        pl.step_into(torque, zeros if hv is None else hv[i], float(ld[i]), out[i], batch)
    return ReplayOutput(velocity=out[:, core.O_VEL:core.O_VEL + 7].copy(),
                        effort=out[:, core.O_EFF:core.O_EFF + 7].copy())


def _sg_derivative(y: np.ndarray, window: int, period_s: float) -> np.ndarray:
    from scipy.signal import savgol_filter

    if y.size < window:
        return np.gradient(y, period_s) if y.size > 1 else np.zeros_like(y)
    return savgol_filter(y, window, 2, deriv=1, delta=period_s, mode="interp")


def channel_prediction(ch: Channel, out: ReplayOutput, period_s: float) -> np.ndarray:
    """The channel's model value (gain applied, no offset) from a replay."""
    if ch.kind == "velocity":
        return ch.gain * out.velocity[:, ch.joint]
    if ch.kind == "effort":
        return ch.gain * out.effort[:, ch.joint]
    return ch.gain * _sg_derivative(out.velocity[:, ch.joint], ch.derivative_window, period_s)


# ---- the problem --------------------------------------------------------------------------------


@dataclass
class _Segment:
    inputs: ReplayInputs
    meas: Measurements
    start_lag: int
    mask: np.ndarray                 # (N,) samples used
    start_zero: int = 0


@dataclass
class _Problem:
    params: PlantParams
    segments: list[_Segment]
    channels: tuple[Channel, ...]
    fps: tuple[FitParameter, ...]
    plant_of: Callable[[PlantParams], PlantParams] | None
    max_delay: float
    weights: dict[str, float] = field(default_factory=dict)
    evaluations: int = 0
    _cache_key: tuple | None = None
    _cache_val: list[dict[str, np.ndarray]] | None = None

    def predict(self, theta: np.ndarray) -> list[dict[str, np.ndarray]]:
        """Model channels (no offsets) of every segment at unknowns ``theta`` = scales +
        [delay]."""
        key = tuple(float(x) for x in theta) + tuple((sg.start_lag, sg.start_zero)
                                                     for sg in self.segments)
        if key == self._cache_key and self._cache_val is not None:
            return self._cache_val
        k = len(self.fps)
        p = _apply(self.params, self.fps, theta[:k])
        preds = []
        for sg in self.segments:
            out = replay(p, sg.inputs, delay_periods=float(theta[k]), start_lag=sg.start_lag,
                         start_zero=sg.start_zero, plant_of=self.plant_of)
            self.evaluations += 1
            preds.append({ch.name: channel_prediction(ch, out, sg.meas.period_s)
                          for ch in self.channels})
        self._cache_key, self._cache_val = key, preds
        return preds

    def channel_residuals(self, theta: np.ndarray) -> dict[str, np.ndarray]:
        """Unweighted residuals measured - model per channel over the masks, the segments one
        after the other (offsets not removed)."""
        preds = self.predict(theta)
        out: dict[str, list[np.ndarray]] = {ch.name: [] for ch in self.channels}
        for sg, pred in zip(self.segments, preds):
            for ch in self.channels:
                y = sg.meas.values[ch.name]
                m = sg.mask & np.isfinite(y)
                out[ch.name].append((y - pred[ch.name])[m])
        return {k: np.concatenate(v) for k, v in out.items()}

    def rows(self) -> tuple[dict[str, np.ndarray], list[tuple[int, int]]]:
        """Where each entry of :meth:`channel_residuals` sits in time: ``({channel: (m_c,)
        global sample rows}, [(first row, end row) of each segment])``, the segments one after
        the other (the residual masks do not depend on the unknowns)."""
        rows: dict[str, list[np.ndarray]] = {ch.name: [] for ch in self.channels}
        bounds, start = [], 0
        for sg in self.segments:
            n = sg.inputs.n
            for ch in self.channels:
                m = sg.mask & np.isfinite(sg.meas.values[ch.name])
                rows[ch.name].append(start + np.flatnonzero(m))
            bounds.append((start, start + n))
            start += n
        return {k: np.concatenate(v) for k, v in rows.items()}, bounds

    def offsets(self, res: dict[str, np.ndarray]) -> dict[str, float]:
        return {ch.name: float(np.mean(res[ch.name])) if ch.offset and res[ch.name].size else 0.0
                for ch in self.channels}

    def residual(self, theta: np.ndarray) -> np.ndarray:
        """Weighted residual vector with the offsets projected out (variable projection)."""
        res = self.channel_residuals(theta)
        off = self.offsets(res)
        return np.concatenate([(res[c.name] - off[c.name]) * self.weights[c.name]
                               for c in self.channels])


def _solve(problem: _Problem, x0: np.ndarray, max_nfev: int, tol: float = 1e-9
           ) -> tuple[np.ndarray, float, int]:
    from scipy.optimize import least_squares

    k = len(problem.fps)
    lo = np.array([fp.lower for fp in problem.fps] + [0.0])
    hi = np.array([fp.upper for fp in problem.fps] + [problem.max_delay])
    x0 = np.clip(np.asarray(x0, dtype=float), lo + 1e-9, hi - 1e-9)
    step = np.array([1e-6] * k + [1e-4])
    r = least_squares(problem.residual, x0, bounds=(lo, hi), method="trf", x_scale=hi - lo,
                      diff_step=step, max_nfev=max_nfev, xtol=tol, ftol=tol, gtol=tol)
    return r.x, float(r.cost), int(r.nfev)


def _local_fit(args: tuple[_Problem, np.ndarray, int]) -> tuple[np.ndarray, float, int]:
    """One start of the multi-start (module level: picklable for a distributed ``map``)."""
    problem, x0, max_nfev = args
    before = problem.evaluations
    x, cost, _ = _solve(problem, x0, max_nfev, tol=1e-6)
    return x, cost, problem.evaluations - before


def _starts(fps: Sequence[FitParameter], delay0: float, max_delay: float, n: int
            ) -> list[np.ndarray]:
    """The nominal point, then a deterministic spread (scales 0.8/1.25 alternately per
    parameter, the delay around ``delay0``)."""
    out = [np.array([1.0] * len(fps) + [delay0])]
    for j in range(1, n):
        sc = [(0.8 if (j + i) % 2 else 1.25) ** (1 + (j - 1) // 2) for i in range(len(fps))]
        sc = [min(max(s, fp.lower * 1.01), fp.upper * 0.99) for s, fp in zip(sc, fps)]
        d = min(max(delay0 + ((j % 3) - 1) * 1.0, 0.0), max_delay)
        out.append(np.array(sc + [d]))
    return out


def _head_cost(meas: Measurements, pred: dict[str, np.ndarray], n: int, skip: int) -> float:
    cost = 0.0
    for ch in meas.channels:
        y = meas.values[ch.name][:n]
        r = (y - pred[ch.name][:n])[skip:]
        r = r[np.isfinite(r)]
        if r.size < 2:
            continue
        if ch.offset:
            r = r - r.mean()
        sd = float(np.std(y[np.isfinite(y)])) or 1.0
        cost += float(np.sum((r / sd) ** 2))
    return cost


def steady_head(inputs: ReplayInputs, frac: float = 0.05) -> int:
    """Samples before the first command step: the load or the torque reference leaves its
    first value by more than ``frac`` of its range (the whole run if neither does)."""
    first = inputs.n
    for x in (inputs.load_torque_nm, inputs.torque_ref_nm):
        rng = float(np.ptp(x))
        if rng > 0:
            moved = np.flatnonzero(np.abs(x - x[0]) > frac * rng)
            if moved.size:
                first = min(first, int(moved[0]))
    return first


def estimate_start_lag(params: PlantParams, inputs: ReplayInputs, meas: Measurements, *,
                       max_lag: int = 30, window: int = 600, delay_periods: float = 1.0,
                       candidates: int = 3, max_zero: int = 2,
                       plant_of: Callable[[PlantParams], PlantParams] | None = None
                       ) -> tuple[int, int]:
    """The plant's hold at the start [samples]: the lag 0..max_lag whose replay of the first
    ``window`` samples matches the measured channels best (weighted by 1/std, offsets
    removed, the first ``max_lag`` samples left out), within the steady head before the first
    command step. The angle-dependent excitation (runout, mesh error) fixes it; a run without
    it gives 0 or an arbitrary small value with no effect on the fit.

    One replay without hold, shifted by each lag (exact while the commands are steady: the
    window ends at the first command step), ranks the lags; the best ``candidates`` are then
    replayed exactly, each with 0..``max_zero`` zero-torque periods after the hold (see
    :func:`replay`). A steady head shorter than ``max_lag + 50`` samples: every lag is
    replayed exactly over the head and the first 100 samples after it.

    Returns:
        ``(start_lag, start_zero)``.
    """
    head = steady_head(inputs)
    n = min(inputs.n, window + max_lag, head)
    if n >= max_lag + 50:
        # the window ends before the first command step: a shift of the replay is exact there
        out0 = replay(params, inputs, delay_periods=delay_periods, n=n, plant_of=plant_of)
        base = {ch.name: channel_prediction(ch, out0, meas.period_s) for ch in meas.channels}
        ranked = []
        for lag in range(max_lag + 1):
            shifted = {k: np.r_[np.full(lag, v[0]), v[:n - lag]] for k, v in base.items()}
            ranked.append((_head_cost(meas, shifted, n, max_lag), lag))
        ranked.sort()
        chosen = [lag for _, lag in ranked[:max(1, candidates)]]
    else:
        # too short a steady head to rank by shifting: every lag replayed exactly, the step
        # response included
        n = min(inputs.n, max(head, max_lag + 50) + 100)
        chosen = list(range(max_lag + 1))
    best, best_cost = (0, 0), math.inf
    for lag in chosen:
        for zero in range(max_zero + 1):
            out = replay(params, inputs, delay_periods=delay_periods, start_lag=lag,
                         start_zero=zero, n=n, plant_of=plant_of)
            pred = {ch.name: channel_prediction(ch, out, meas.period_s) for ch in meas.channels}
            cost = _head_cost(meas, pred, n, max_lag)
            if cost < best_cost * (1 - 1e-9):
                best, best_cost = (lag, zero), cost
    return best


def long_run_covariance(g: np.ndarray, lags: int) -> np.ndarray:
    """Bartlett long-run covariance of the sum of the rows of ``g``:
    ``sum_{|l| <= L} (1 - |l|/(L+1)) sum_t g_t g_{t+l}^T`` (Newey-West; no centring: scores
    at an optimum sum to zero).

    Args:
        g: (T, n) scores, one row per sample (zero rows: samples without residual).
        lags: bandwidth L >= 0 [samples].

    Returns:
        (n, n) symmetric positive semi-definite matrix.
    """
    g = np.asarray(g, dtype=float)
    if g.ndim != 2:
        raise IdentificationError(f"scores must be (T, n), got {g.shape}")
    t_n, n = g.shape
    L = int(max(0, min(lags, t_n - 1)))
    if L == 0 or t_n < 2:
        return g.T @ g
    nfft = 1 << int(math.ceil(math.log2(t_n + L + 1)))
    spec = np.fft.rfft(g, nfft, axis=0)                            # (F, n)
    cross = np.fft.irfft(spec[:, None, :] * np.conj(spec[:, :, None]), nfft, axis=0)
    # cross[l, a, b] = sum_t g[t + l, b] g[t, a]
    w = 1.0 - np.arange(1, L + 1) / (L + 1)
    gam = np.tensordot(w, cross[1:L + 1], axes=(0, 0))            # sum_l w_l Gamma_l
    s = cross[0] + gam + gam.T
    return 0.5 * (s + s.T)


def hac_bandwidth(g: np.ndarray, *, minimum: int = HAC_MIN_LAGS,
                  maximum: int | None = None) -> int:
    """Bartlett bandwidth [samples] by Andrews' (1991) AR(1) plug-in over the columns of ``g``
    (zero rows, samples without residual, left out of the AR fit):
    ``L = 1.1447 (alpha(1) T)^(1/3)`` with
    ``alpha(1) = sum 4 rho^2 s^4 / ((1-rho)^6 (1+rho)^2) / sum s^4 / (1-rho)^4``, clipped to
    ``[minimum, maximum]`` (default maximum ``HAC_MAX_FRACTION`` of T)."""
    g = np.asarray(g, dtype=float)
    t_n = g.shape[0]
    hi = int(maximum if maximum is not None else max(minimum, HAC_MAX_FRACTION * t_n))
    num = den = 0.0
    for j in range(g.shape[1]):
        z = g[:, j]
        if not np.any(z):
            continue
        a, b = z[:-1], z[1:]
        d = float(np.dot(a, a))
        if d <= 0:
            continue
        rho = min(max(float(np.dot(a, b)) / d, -0.97), 0.97)
        s2 = float(np.mean((b - rho * a) ** 2))
        num += 4 * rho ** 2 * s2 ** 2 / ((1 - rho) ** 6 * (1 + rho) ** 2)
        den += s2 ** 2 / (1 - rho) ** 4
    lag = 1.1447 * (num / den * t_n) ** (1 / 3) if den > 0 else 0.0
    return int(min(max(math.ceil(lag), minimum), hi))


def fit(params: PlantParams, inputs: ReplayInputs | Sequence[ReplayInputs],
        meas: Measurements | Sequence[Measurements], parameters: Iterable[FitParameter], *,
        delay0: float = 1.0, max_delay: float = 10.0,
        start_lag: int | Sequence[int] | None = None, skip: int = 0, starts: int = 1,
        mapper: Callable[..., Iterable[Any]] = map, max_nfev: int = 60,
        plant_of: Callable[[PlantParams], PlantParams] | None = None,
        progress: Callable[[str], None] | None = None,
        record_word: str = "recording") -> FitResult:
    """Fit scale factors, the command delay and the sensor offsets (module docstring).

    Args:
        params: the nominal model parameters.
        inputs: recorded commands, or one per recording (several bags: the parameters, the
            delay and the sensor offsets are shared; each recording has its own start hold).
        meas: measured channels on the same grid (one per recording; the same channels).
        parameters: to fit (:func:`fit_parameter`); may be empty (delay and offsets only).
        delay0: starting delay [periods].
        max_delay: upper bound of the delay [periods].
        start_lag: the plant's start hold [samples] (one per recording); None:
            :func:`estimate_start_lag` at ``delay0`` and again at the first optimum.
        skip: leave the first ``skip`` samples of each recording out of the residuals.
        starts: number of starting points (multi-start); the best final cost wins.
        mapper: ``map``-like callable running the starts (``map``, ``client.map`` + gather).
        max_nfev: residual evaluations per local solve.
        plant_of: model parameters -> the plant that runs (see :func:`replay`).
        progress: called with a short status line at each stage.
        record_word: what a recording is called in the verdicts (``bag``: "not separately
            identifiable from this bag ... add a bag of another manoeuvre").

    Returns:
        A :class:`FitResult`.

    Raises:
        IdentificationError: lengths or channels disagree, too few samples, a key fitted twice.
    """
    ins = [inputs] if isinstance(inputs, ReplayInputs) else list(inputs)
    mss = [meas] if isinstance(meas, Measurements) else list(meas)
    if not ins or len(ins) != len(mss):
        raise IdentificationError(f"{len(ins)} command set(s) for {len(mss)} measurement set(s)")
    channels = mss[0].channels
    fps = tuple(parameters)
    seen: set[str] = set()
    for fp in fps:
        for k in fp.targets:
            if k in seen:
                raise IdentificationError(f"parameter {k!r} is fitted twice")
            seen.add(k)
    for j, (inp, ms) in enumerate(zip(ins, mss)):
        if tuple(c.name for c in ms.channels) != tuple(c.name for c in channels):
            raise IdentificationError(f"recording {j}: channels differ from recording 0's")
        for ch in ms.channels:
            if ms.values[ch.name].size != inp.n:
                raise IdentificationError(
                    f"recording {j}, channel {ch.name}: {ms.values[ch.name].size} samples, "
                    f"commands {inp.n}")
    say = progress or (lambda s: None)
    rescan = start_lag is None
    if start_lag is None:
        say("scanning the plant's start hold")
        lags = [estimate_start_lag(params, i, m, delay_periods=delay0, plant_of=plant_of)
                for i, m in zip(ins, mss)]
    else:
        lags = [(int(start_lag), 0)] * len(ins) if isinstance(start_lag, (int, np.integer)) \
            else [(int(v), 0) for v in start_lag]
    segs = []
    for inp, ms, (lag, zero) in zip(ins, mss, lags):
        mask = np.zeros(inp.n, dtype=bool)
        mask[max(0, skip):] = True
        segs.append(_Segment(inp, ms, lag, mask, zero))
    n_unk = len(fps) + 1 + sum(ch.offset for ch in channels)
    n_res = sum(int(np.count_nonzero(sg.mask & np.isfinite(sg.meas.values[c.name])))
                for sg in segs for c in channels)
    if n_res <= 2 * n_unk:
        raise IdentificationError(f"{n_res} residual samples for {n_unk} unknowns: too few")
    problem = _Problem(params, segs, channels, fps, plant_of, float(max_delay))
    for ch in channels:
        y = np.concatenate([sg.meas.values[ch.name][sg.mask] for sg in segs])
        sd = float(np.nanstd(y))
        problem.weights[ch.name] = 1.0 / sd if sd > 0 else 1.0
    # stage 1: multi-start with signal-scale weights
    x0s = _starts(fps, delay0, max_delay, max(1, int(starts)))
    say(f"fitting {', '.join(fp.key for fp in fps) or 'delay and offsets'}: "
        f"{len(x0s)} start(s)")
    results = list(mapper(_local_fit, [(problem, x0, max_nfev) for x0 in x0s]))
    evals = sum(r[2] for r in results)
    best = min(range(len(results)), key=lambda j: results[j][1])
    x = results[best][0]
    start_log = [(tuple(float(v) for v in x0s[j]), float(results[j][1]))
                 for j in range(len(results))]
    problem.evaluations = 0
    if rescan:
        # the start hold again at the fitted delay and parameters (it was scanned at delay0)
        p1 = _apply(params, fps, x[:len(fps)])
        for j, sg in enumerate(segs):
            lag, zero = estimate_start_lag(p1, sg.inputs, sg.meas,
                                           delay_periods=float(x[-1]), plant_of=plant_of)
            if (lag, zero) != (sg.start_lag, sg.start_zero):
                say(f"recording {j}: start hold {sg.start_lag} -> {lag} samples, "
                    f"zero-torque start {sg.start_zero} -> {zero} at the fitted delay")
                sg.start_lag, sg.start_zero = lag, zero
    # stage 2: weights from the residual RMS of each channel
    res = problem.channel_residuals(x)
    off = problem.offsets(res)
    for ch in channels:
        rms = float(np.sqrt(np.mean((res[ch.name] - off[ch.name]) ** 2)))
        problem.weights[ch.name] = 1.0 / rms if rms > 0 else problem.weights[ch.name]
    say("refining with noise-level weights")
    x, cost, _ = _solve(problem, x, max(10, max_nfev // 2), tol=1e-7)
    return _uncertainty(problem, x, cost, start_log, evals + problem.evaluations,
                        record_word=record_word)


def _jacobian(problem: _Problem, x: np.ndarray, off: Mapping[str, float]
              ) -> tuple[np.ndarray, np.ndarray, list[str]]:
    """Weighted residual ``r0`` (m,) at ``x`` (offsets ``off`` removed) and its Jacobian (m, n)
    with respect to the scales, the delay (forward differences, into the bounds) and the
    offsets (exact: ``-w_c`` on channel c); the offset channels' names."""
    fps, chans = problem.fps, problem.channels
    k = len(fps)

    def full(theta: np.ndarray) -> np.ndarray:
        rr = problem.channel_residuals(theta)
        return np.concatenate([(rr[c.name] - off[c.name]) * problem.weights[c.name]
                               for c in chans])

    r0 = full(x)
    sizes = [int(problem.channel_residuals(x)[c.name].size) for c in chans]
    cols = []
    for j in range(k + 1):
        h = 1e-6 * max(abs(x[j]), 1.0) if j < k else 1e-3
        xp = x.copy()
        lo_b = 0.0 if j == k else fps[j].lower
        hi_b = problem.max_delay if j == k else fps[j].upper
        if xp[j] + h > hi_b:
            h = -h
        if xp[j] + h < lo_b:
            h = abs(h)
        xp[j] += h
        cols.append((full(xp) - r0) / h)
    off_names = [c.name for c in chans if c.offset]
    for name in off_names:
        col = np.zeros(r0.size)
        start = 0
        for c, size in zip(chans, sizes):
            if c.name == name:
                col[start:start + size] = -problem.weights[c.name]
            start += size
        cols.append(col)
    return r0, np.stack(cols, axis=1), off_names


def _scores(problem: _Problem, r0: np.ndarray, J: np.ndarray
            ) -> tuple[np.ndarray, list[tuple[int, int]]]:
    """(T, n) scores ``g_t = sum_c J_{c,t}^T r_{c,t}`` on the segments' sample rows."""
    rows, bounds = problem.rows()
    idx = np.concatenate([rows[c.name] for c in problem.channels])
    g = np.zeros((bounds[-1][1], J.shape[1]))
    np.add.at(g, idx, J * r0[:, None])
    return g, bounds


def _misfit(problem: _Problem, res: Mapping[str, np.ndarray], off: Mapping[str, float]
            ) -> dict[str, dict[str, float]]:
    """Per channel: the residual's sample-to-sample noise (lag-1 variogram over consecutive
    samples: white noise sigma gives sigma) and the systematic rest, both RMS [channel unit]."""
    rows, _ = problem.rows()
    out = {}
    for c in problem.channels:
        r = res[c.name] - off[c.name]
        rw = rows[c.name]
        nxt = np.flatnonzero(np.diff(rw) == 1)
        total = float(np.mean(r ** 2)) if r.size else 0.0
        noise = float(0.5 * np.mean((r[nxt + 1] - r[nxt]) ** 2)) if nxt.size else total
        noise = min(noise, total)
        out[c.name] = {"noise": math.sqrt(noise), "systematic": math.sqrt(total - noise)}
    return out


def _uncertainty(problem: _Problem, x: np.ndarray, cost: float,
                 start_log: list, evaluations: int, record_word: str = "recording"
                 ) -> FitResult:
    fps = problem.fps
    k = len(fps)
    res = problem.channel_residuals(x)
    off = problem.offsets(res)
    chans = problem.channels
    r0, J, off_names = _jacobian(problem, x, off)
    m, n = J.shape
    # HAC sandwich: cov = A^+ S A^+, A = J^T J, S the Bartlett long-run covariance of the
    # scores g_t (all channels of sample t), each recording a block of its own
    a_mat = J.T @ J
    a_inv = np.linalg.pinv(a_mat, rcond=1e-12)
    g, bounds = _scores(problem, r0, J)
    shortest = min(b - a for a, b in bounds)
    lags = hac_bandwidth(g[:, :k + 1], maximum=max(HAC_MIN_LAGS,
                                                   int(HAC_MAX_FRACTION * shortest)))
    meat = np.zeros((n, n))
    white = np.zeros((n, n))
    for a, b in bounds:
        meat += long_run_covariance(g[a:b], lags)
        white += g[a:b].T @ g[a:b]
    dof = m / max(m - n, 1)
    cov = dof * (a_inv @ meat @ a_inv)
    cov_white = dof * (a_inv @ white @ a_inv)
    # column scaling for the singular values (each unknown's typical size)
    scale = np.array([1.0] * k + [1.0] + [abs(off[nm]) + 1.0 / problem.weights[nm]
                                          for nm in off_names])
    Js = J * scale
    _, sv, vt = np.linalg.svd(Js, full_matrices=False)
    std = np.sqrt(np.clip(np.diag(cov), 0.0, None))
    std_white = np.sqrt(np.clip(np.diag(cov_white), 0.0, None))
    colnorm = np.linalg.norm(J, axis=0)
    with np.errstate(invalid="ignore", divide="ignore"):
        corr = cov / np.outer(std, std)
        ratio = np.where(std_white > 0, std / std_white, 1.0)
    corr[~np.isfinite(corr)] = 0.0
    # an unknown the residuals do not depend on: infinite variance, no correlation
    flat_col = colnorm < 1e-12 * max(float(colnorm.max()), 1e-300)
    std[flat_col] = math.inf
    corr[flat_col, :] = 0.0
    corr[:, flat_col] = 0.0
    corr[flat_col, flat_col] = 1.0
    names = tuple([fp.key for fp in fps] + ["delay"] + [f"offset:{nm}" for nm in off_names])
    flat_dirs = [i for i in range(sv.size) if sv[i] < FLAT_SV_RATIO * sv[0]]
    verdict = _verdicts(names, k, x, std, corr, flat_col, flat_dirs, sv, vt, record_word,
                        len(problem.segments))

    def est(i: int, value: float, factor: float, nominal: float) -> Estimate:
        sd = float(std[i]) * abs(factor)
        ok, why = verdict[i]
        return Estimate(value=value, ci95=(value - _Z95 * sd, value + _Z95 * sd), std=sd,
                        identifiable=ok, reason="" if ok else why, note=why if ok else "",
                        nominal=nominal)

    parameters, scales, group = {}, {}, {}
    for i, fp in enumerate(fps):
        first = fp.targets[0]
        parameters[fp.key] = est(i, fp.nominal[first] * float(x[i]), fp.nominal[first],
                                 fp.nominal[first])
        scales[fp.key] = est(i, float(x[i]), 1.0, 1.0)
        for t in fp.targets:
            group[t] = fp.nominal[t] * float(x[i])
    offsets = {nm: est(k + 1 + j, off[nm], 1.0, 0.0) for j, nm in enumerate(off_names)}
    delay = est(k, float(x[k]), 1.0, math.nan)
    rms = {c.name: float(np.sqrt(np.mean((res[c.name] - off[c.name]) ** 2))) for c in chans}
    finite = np.isfinite(ratio) & ~flat_col
    return FitResult(parameters=parameters, scales=scales, group_values=group, offsets=offsets,
                     delay_periods=delay, start_lags=tuple(sg.start_lag for sg in
                                                           problem.segments),
                     start_zeros=tuple(sg.start_zero for sg in problem.segments),
                     correlation=corr,
                     names=names, singular_values=sv, rms=rms, cost=cost,
                     n_samples=int(m),
                     inflation=float(np.mean(ratio[finite] ** 2)) if finite.any() else 1.0,
                     starts=start_log, evaluations=evaluations + k + 2, bandwidth=int(lags),
                     colour={nm: float(ratio[i]) for i, nm in enumerate(names) if finite[i]},
                     misfit=_misfit(problem, res, off), information=a_mat,
                     weights=dict(problem.weights))


def _verdicts(names: Sequence[str], k: int, x: np.ndarray, std: np.ndarray, corr: np.ndarray,
              flat_col: np.ndarray, flat_dirs: Sequence[int], sv: np.ndarray, vt: np.ndarray,
              record_word: str, n_records: int) -> list[tuple[bool, str]]:
    """(identifiable, reason or note) of every unknown (module docstring: Identifiability);
    ``std`` is set to infinity for an unknown in a flat direction."""
    source = f"this {record_word}" if n_records == 1 else f"these {record_word}s"
    out: list[tuple[bool, str]] = []
    for i in range(len(names)):
        reason = ""
        if flat_col[i]:
            reason = "flat direction: the residuals do not depend on it (not excited)"
        else:
            for d in flat_dirs:
                if int(np.argmax(np.abs(vt[d]))) == i:
                    reason = (f"flat direction: singular value {sv[d]:.3g} vs {sv[0]:.3g} "
                              "(not excited)")
                    std[i] = math.inf
            if not reason and i < k and _Z95 * std[i] > FLAT_REL_CI * max(abs(x[i]), 1e-300):
                reason = (f"flat direction: 95 % interval +-{100 * _Z95 * std[i] / x[i]:.3g} % "
                          "of the value (hardly excited)")
        note = ""
        if not reason and i <= k:
            partners = [j for j in range(k + 1) if j != i and not flat_col[j]
                        and abs(corr[i, j]) > CORR_LIMIT]
            if partners:
                j = max(partners, key=lambda q: abs(corr[i, q]))
                r = float(corr[i, j])
                rel = _Z95 * std[i] / max(abs(x[i]), 1e-300)
                cond = rel * math.sqrt(max(1.0 - r * r, 0.0))
                what = (f"strongly correlated with {names[j]} (r = {r:+.3f}): 95 % interval "
                        f"+-{100 * rel:.2g} % (+-{100 * cond:.2g} % were {names[j]} known)")
                if rel > CORR_REL_CI:
                    reason = (f"not separately identifiable from {source} -- add a "
                              f"{record_word} of another manoeuvre ({what})")
                else:
                    note = what
        out.append((not reason, reason or note))
    return out


# ---- experiment design --------------------------------------------------------------------------


def design_information(params: PlantParams, inputs: ReplayInputs, channels: Sequence[Channel],
                       parameters: Sequence[FitParameter], result: FitResult, *,
                       period_s: float,
                       plant_of: Callable[[PlantParams], PlantParams] | None = None
                       ) -> np.ndarray:
    """The information ``J^T J`` a recording of the commands ``inputs`` would add to ``result``:
    the weighted Jacobian of its channels at the fitted unknowns (the fit's channel weights, its
    offsets shared), in the order of :attr:`FitResult.names`. ``k + 2`` plant replays.

    Raises:
        IdentificationError: ``parameters`` are not the ones ``result`` fitted.
    """
    fps = tuple(parameters)
    if tuple(fp.key for fp in fps) != tuple(result.names[:len(fps)]):
        raise IdentificationError(
            f"design: parameters {[fp.key for fp in fps]} are not the fit's "
            f"{list(result.names[:len(fps)])}")
    meas = Measurements(tuple(channels), {c.name: np.zeros(inputs.n) for c in channels},
                        period_s)
    seg = _Segment(inputs, meas, 0, np.ones(inputs.n, dtype=bool))
    x = np.array([result.scales[fp.key].value for fp in fps] + [result.delay_periods.value])
    problem = _Problem(params, [seg], tuple(channels), fps, plant_of,
                       max(10.0, float(x[-1]) + 1.0), weights=dict(result.weights))
    _, J, _ = _jacobian(problem, x, {c.name: 0.0 for c in channels})
    return J.T @ J


def predict_design(result: FitResult, extra: Sequence[np.ndarray]) -> DesignPrediction:
    """The correlations and interval ratios of ``result`` with the information of extra
    recordings added (:func:`design_information`; linearised, white noise)."""
    if result.information is None:
        raise IdentificationError("design: the fit carries no information matrix")
    a0 = np.asarray(result.information, dtype=float)
    a1 = a0 + sum((np.asarray(e, dtype=float) for e in extra), np.zeros_like(a0))
    c0 = np.linalg.pinv(a0, rcond=1e-12)
    c1 = np.linalg.pinv(a1, rcond=1e-12)
    s0 = np.sqrt(np.clip(np.diag(c0), 1e-300, None))
    s1 = np.sqrt(np.clip(np.diag(c1), 1e-300, None))
    corr1 = c1 / np.outer(s1, s1)
    k1 = sum(1 for nm in result.names if not nm.startswith("offset:"))

    def worst(corr: np.ndarray) -> float:
        sub = np.abs(corr[:k1, :k1] - np.eye(k1))
        return float(sub.max()) if k1 > 1 else 0.0

    return DesignPrediction(names=result.names, correlation=corr1,
                            std_ratio={nm: float(s1[i] / s0[i])
                                       for i, nm in enumerate(result.names)},
                            max_abs_correlation=(worst(c0 / np.outer(s0, s0)), worst(corr1)))

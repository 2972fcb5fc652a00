"""One sample -> its outputs, as a Dask worker runs it (plain numpy/numba, no ROS).

Outputs of the ``ieds`` model, by group (``outputs:`` in the spec):

* ``modes``: ``f1_hz``, ``f2_hz``, ``f3_hz``, natural frequencies of modes 1-3 of the 7-DOF
  drivetrain (``ieds_plant.analysis.natural_frequencies_hz``).
* ``critical_speeds``: ``ncrit_o{11,34}_m{1,2,3}_rpm``, the paper's orders (Campbell diagram).
* ``control``: the 2-DOF reduction of the sample (``fn_2dof_hz``, ``xi_2dof``) and, with the
  PD gains held at the nominal set's values (as on a car, the controller was calibrated once),
  the closed-loop damping ``cl_zeta`` and frequency ``cl_wn_hz`` of the torsional mode, and the
  margins of the PD loop ``L(s) = Gain (Kp + Kd s/(tau s + 1)) G(s) exp(-1.5 T s)``:
  ``gain_margin_db``, ``phase_margin_deg``, ``delay_margin_ms`` (the smallest over all
  crossings) and the highest gain crossover ``crossover_hz``.
* ``metrics``: per scenario and controller mode, the Section 4.1 metrics exactly as
  ``ieds simulate`` computes them (``run_scenario`` + ``run_metrics``), named
  ``SCENARIO/MODE/METRIC``; the controller keeps the gains synthesised from the nominal set
  (``run_scenario(..., controller_params=nominal)``), as a car's controller calibrated once
  would, so the metrics answer "does PD-HCI still help when the plant deviates?".

``ishigami`` is the validation model: ``y = sin x1 + a sin^2 x2 + b x3^4 sin x1`` (a = 7,
b = 0.1), whose Sobol indices are known in closed form; ``model_options.delay_s`` adds a sleep
to every sample of either model (used by the tests to make a sweep last long enough to kill
one of its processes).

A sample that raises (an invalid parameter combination, a diverged run) is returned with its
error text and no outputs; a sample with non-finite outputs keeps them and gets an error.
"""
from __future__ import annotations

import math
import time
import traceback
import warnings
from collections.abc import Mapping
from typing import Any

import numpy as np

PAPER_ORDERS = (11, 34)
#: Metrics of ``run_metrics`` that are not results of the run (timing).
_SKIP_METRICS = ("realtime_factor",)


def ishigami(x1: float, x2: float, x3: float, *, a: float = 7.0, b: float = 0.1) -> float:
    """The Ishigami function (``a`` and ``b`` by keyword: a sample's values are x1..x3)."""
    return math.sin(x1) + a * math.sin(x2) ** 2 + b * x3**4 * math.sin(x1)


class IedsModel:
    """Evaluates samples of the drive for one spec (built once per worker process).

    Args:
        ctx: the engine's context (:func:`ieds_uq.engine.make_context`): the spec as a dict,
            the base parameter set and the scenarios as plain dicts.
    """

    def __init__(self, ctx: Mapping[str, Any]) -> None:
        from ieds_controller.controller_config import load_controller_config
        from ieds_controller.pdhci import PdHciController
        from ieds_controller.scenarios import scenario_from_dict
        from ieds_plant.params import params_from_dict

        spec = ctx["spec"]
        self.outputs = tuple(spec["outputs"])
        self.controllers = tuple(spec["controllers"])
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            self.nominal = params_from_dict(ctx["params"], source="sweep base set", warn=False)
        self.scenario_dicts = list(ctx["scenarios"])
        self.scenarios = [scenario_from_dict(s, source=f"scenario {s['name']}")
                          for s in self.scenario_dicts]
        self.config = load_controller_config()
        if "control" in self.outputs:
            # the nominal controller: its gains are the ones "held at nominal"
            self.nominal_pd = PdHciController(self.nominal, "pd", config=self.config).pd_gains

    def params_for(self, values: Mapping[str, float]):
        """The sample's parameter set (dotted keys) and its scenario load factor."""
        over = {k: v for k, v in values.items() if not k.startswith("scenario.")}
        for k, v in list(over.items()):   # integer fields take integer values
            cur = getattr(getattr(self.nominal, k.partition(".")[0]), k.partition(".")[2])
            if isinstance(cur, int) and not isinstance(cur, bool) and float(v).is_integer():
                over[k] = int(v)
        params = self.nominal.with_overrides(over) if over else self.nominal
        return params, float(values.get("scenario.load_scale", 1.0))

    def __call__(self, values: Mapping[str, float]) -> dict[str, float]:
        params, load_scale = self.params_for(values)
        out: dict[str, float] = {}
        if "modes" in self.outputs or "critical_speeds" in self.outputs:
            from ieds_plant.analysis import natural_frequencies_hz

            f = natural_frequencies_hz(params)[:3]
            if "modes" in self.outputs:
                out.update({f"f{i + 1}_hz": float(v) for i, v in enumerate(f)})
            if "critical_speeds" in self.outputs:
                from ieds_plant.analysis import critical_speed_rpm

                for order in PAPER_ORDERS:
                    for i, v in enumerate(f):
                        out[f"ncrit_o{order}_m{i + 1}_rpm"] = float(critical_speed_rpm(v, order))
        if "control" in self.outputs:
            out.update(self.control_outputs(params))
        if "metrics" in self.outputs:
            out.update(self.metric_outputs(params, load_scale))
        return out

    def control_outputs(self, params) -> dict[str, float]:
        """2-DOF reduction, closed-loop damping and margins with the nominal PD gains."""
        from ieds_controller.pdhci import reduction_for
        from ieds_controller.synthesis import LOOP_DELAY_PERIODS, closed_loop

        red = reduction_for(params, self.config.plant_model)
        g = self.nominal_pd
        poles = closed_loop(red, g).poles
        p = max(poles, key=lambda z: abs(z.imag))         # the torsional pair (or the slowest)
        wn = abs(p)
        out = {"fn_2dof_hz": red.wn / (2 * math.pi), "xi_2dof": red.xi,
               "cl_zeta": float(-p.real / wn) if wn > 0 else math.nan,
               "cl_wn_hz": float(wn / (2 * math.pi))}
        dt = self.config.loop_period_s
        tau = (1.0 / (2 * math.pi * self.config.pd.deriv_cutoff_hz)
               if self.config.pd.deriv_cutoff_hz > 0 else 0.0)
        w = np.logspace(-1.0, math.log10(math.pi / dt), 4000)
        s = 1j * w
        plant = (red.b1 * s + red.b0) / (s * s + red.two_xi_wn * s + red.wn2)
        loop = g.gain * (g.kp + g.kd * s / (tau * s + 1.0)) * plant * np.exp(
            -s * LOOP_DELAY_PERIODS * dt)
        out.update(margins(w, loop))
        return out

    def metric_outputs(self, params, load_scale: float) -> dict[str, float]:
        """The Section 4.1 metrics per scenario and controller mode, as ``ieds simulate``."""
        from ieds_controller.paper_results import run_metrics
        from ieds_controller.scenarios import scenario_from_dict
        from ieds_controller.simulate import run_scenario

        out: dict[str, float] = {}
        for sd, sc in zip(self.scenario_dicts, self.scenarios):
            if load_scale != 1.0:
                sc = scenario_from_dict(scale_load(sd, load_scale),
                                        source=f"scenario {sd['name']}")
            for mode in self.controllers:
                run = run_scenario(params, sc, mode, config=None,
                                   controller_params=self.nominal)
                for k, v in run_metrics(run, sc, params).items():
                    if k not in _SKIP_METRICS and isinstance(v, (int, float)):
                        out[f"{sc.name}/{mode}/{k}"] = float(v)
        return out


def scale_load(scenario: Mapping[str, Any], factor: float) -> dict[str, Any]:
    """A scenario dict with its load torque (initial and every step) times ``factor``."""
    d = dict(scenario)
    d["initial"] = dict(d["initial"], load_torque_nm=d["initial"]["load_torque_nm"] * factor)
    d["load_torque"] = [dict(p, torque_nm=p["torque_nm"] * factor) for p in d["load_torque"]]
    return d


def margins(w: np.ndarray, loop: np.ndarray) -> dict[str, float]:
    """Gain, phase and delay margins of an open loop sampled at ``w`` [rad/s].

    At every gain crossover wc (|L| through 1) the phase margin is the angle between L(j wc)
    and -1 (|PM| <= 180 deg) and the delay margin the extra delay that turns L(j wc) onto -1,
    ``((arg L + 180) mod 360) / wc``; at every crossing of -180 deg (mod 360) the gain margin
    is ``-20 log10 |L|``. The loop of the PD crosses 1 twice (|L| rises through the resonance
    and falls above it), so the smallest of each is returned (inf without a crossing);
    ``crossover_hz`` is the highest gain crossover. Closed-loop stability without delay is
    ``cl_zeta > 0``.
    """
    mag = np.abs(loop)
    ph = np.degrees(np.unwrap(np.angle(loop)))
    lw, lm = np.log(w), np.log(np.maximum(mag, 1e-300))
    out = {"gain_margin_db": math.inf, "phase_margin_deg": math.inf,
           "delay_margin_ms": math.inf, "crossover_hz": math.nan}
    # crossings located between grid points by linear interpolation in log w
    gx = np.nonzero(np.diff(np.sign(mag - 1.0)) != 0)[0]
    for k in gx:
        f = -lm[k] / (lm[k + 1] - lm[k])
        wc = math.exp(lw[k] + f * (lw[k + 1] - lw[k]))
        lag = (ph[k] + f * (ph[k + 1] - ph[k]) + 180.0) % 360.0   # phase left before -1
        out["phase_margin_deg"] = min(out["phase_margin_deg"], float(min(lag, 360.0 - lag)))
        out["delay_margin_ms"] = min(out["delay_margin_ms"], float(math.radians(lag) / wc * 1e3))
        out["crossover_hz"] = float(wc / (2 * math.pi))
    turns = (ph + 180.0) / 360.0
    px = np.nonzero(np.floor(turns[1:]) != np.floor(turns[:-1]))[0]
    for k in px:
        target = max(math.floor(turns[k]), math.floor(turns[k + 1]))
        f = (target - turns[k]) / (turns[k + 1] - turns[k])
        gm = -20.0 * (lm[k] + f * (lm[k + 1] - lm[k])) / math.log(10.0)
        out["gain_margin_db"] = min(out["gain_margin_db"], float(gm))
    return out


_MODELS: dict[str, Any] = {}


def model_for(ctx: Mapping[str, Any]):
    """The model callable of a context, built once per process and spec digest."""
    key = ctx["digest"]
    if key not in _MODELS:
        spec = ctx["spec"]
        if spec["model"] == "ishigami":
            keys = list(spec["parameters"])
            a = float(spec["model_options"].get("a", 7.0))
            b = float(spec["model_options"].get("b", 0.1))

            def model(values: Mapping[str, float]) -> dict[str, float]:
                return {"y": ishigami(*(values[k] for k in keys), a=a, b=b)}
        else:
            model = IedsModel(ctx)
        _MODELS.clear()
        _MODELS[key] = model
    return _MODELS[key]


def evaluate_sample(ctx: Mapping[str, Any], values: Mapping[str, float]) -> dict[str, Any]:
    """Outputs of one sample, or its error: ``{"error": str | None, "outputs": {...}}``."""
    delay = float(ctx["spec"]["model_options"].get("delay_s", 0.0))
    try:
        if delay > 0:
            time.sleep(delay)
        with np.errstate(all="ignore"), warnings.catch_warnings():
            warnings.simplefilter("ignore")
            outputs = model_for(ctx)(values)
    except Exception as exc:  # noqa: BLE001 - a failed sample is data, the sweep goes on
        tb = traceback.extract_tb(exc.__traceback__)
        where = f" ({tb[-1].name})" if tb else ""
        return {"error": f"{type(exc).__name__}: {exc}{where}", "outputs": {}}
    bad = [k for k, v in outputs.items() if not math.isfinite(v) and not math.isinf(v)]
    bad += [k for k, v in outputs.items() if math.isinf(v) and not k.endswith(
        ("margin_db", "margin_deg", "margin_ms"))]
    err = f"non-finite output(s): {', '.join(sorted(bad))}" if bad else None
    return {"error": err, "outputs": outputs}


def evaluate_batch(ctx: Mapping[str, Any], rows: list[tuple[int, int, dict[str, float]]]
                   ) -> list[dict[str, Any]]:
    """A Dask task: evaluate ``(sample_id, seed, values)`` rows into store records."""
    recs = []
    for sid, seed, values in rows:
        t0 = time.perf_counter()
        r = evaluate_sample(ctx, values)
        recs.append({"sample_id": int(sid), "seed": int(seed), "error": r["error"],
                     "params": dict(values), "outputs": r["outputs"],
                     "eval_s": time.perf_counter() - t0})   # timing: not stored
    return recs


def warm_up(ctx: Mapping[str, Any]) -> str:
    """Import and build the model in this process, run its analysis parts once on the nominal
    set and load the plant's numba kernels (from the shared cache) if it runs the closed loop,
    so that the first task's time is the samples' own. Returns ``NUMBA_CACHE_DIR`` or ""."""
    import os

    model = model_for(ctx)
    if isinstance(model, IedsModel):
        with np.errstate(all="ignore"), warnings.catch_warnings():
            warnings.simplefilter("ignore")
            if "modes" in model.outputs or "critical_speeds" in model.outputs:
                from ieds_plant.analysis import critical_speed_rpm, natural_frequencies_hz

                critical_speed_rpm(natural_frequencies_hz(model.nominal)[0], 11)
            if "control" in model.outputs:
                model.control_outputs(model.nominal)
            if "metrics" in model.outputs:
                import ieds_controller.paper_results  # noqa: F401
                import ieds_controller.simulate  # noqa: F401
                from ieds_plant.plant import Plant

                plant = Plant(model.nominal)
                t = plant.reset(300.0, 10.0, road_load=False)
                plant.step(t, None, 10.0)
    return os.environ.get("NUMBA_CACHE_DIR", "")

"""Where the steady ripple comes from: each excitation source alone and each one removed.

For the user who asks "what can the controller act on?". Every source of the plant is switched
off by a parameter override (so a run "without" a source is an ordinary parameter set), the
steady scenario is run with each source alone and with each source removed, and the spectra of
the half-shaft torque and the motor speed are labelled with the lines the model predicts:
rotation orders of the three shafts, mesh orders, the 6th electrical order of the motor, and the
natural frequencies.
"""
from __future__ import annotations

import math
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field

import numpy as np

from ieds_controller.controller_config import ControllerConfig
from ieds_controller.paper_results import RPM_PER_RAD_S, run_metrics
from ieds_controller.scenarios import Scenario
from ieds_controller.simulate import SimRun, run_scenario
from ieds_plant.params import PlantParams

#: Each source and the overrides that remove it.
SOURCES: dict[str, dict[str, object]] = {
    "PM-flux harmonics": {"harmonics.psi5_wb": 0.0, "harmonics.psi7_wb": 0.0},
    "cogging": {"harmonics.cogging_nm": 0.0},
    "dead time": {"inverter.dead_time_s": 0.0},
    "TVMS stage 1": {"stage1.time_varying": False},
    "TVMS stage 2": {"stage2.time_varying": False},
    "TE stage 1": {"stage1.e0_um": 0.0},
    "TE stage 2": {"stage2.e0_um": 0.0},
    "backlash": {"stage1.backlash_um": 0.0, "stage2.backlash_um": 0.0},
}
#: Metrics the decomposition reports.
KEYS = ("torque_fluctuation_pct", "speed_fluctuation_pct", "half_shaft_speed_fluctuation_pct",
        "te_ripple_pct")


@dataclass(frozen=True)
class Line:
    """A predicted spectral line: frequency [Hz] and its label."""

    f_hz: float
    label: str
    kind: str          # rotation | mesh | electrical | mode


@dataclass
class RippleBreakdown:
    """Result of :func:`explain`.

    Attributes:
        mode: controller mode of the runs.
        all_sources: metrics with every source on.
        alone: {source: metrics with only that source on}.
        removed: {source: metrics with that source off}.
        none: metrics with every source off (the floor: speed loop and numerics).
        spectra: {"half_shaft_torque" | "motor_speed": (f_hz (n,), amplitude (n,))} of the
            full run, amplitude in N·m and rpm.
        lines: predicted lines at the operating point.
    """

    mode: str
    all_sources: dict[str, float]
    alone: dict[str, dict[str, float]] = field(default_factory=dict)
    removed: dict[str, dict[str, float]] = field(default_factory=dict)
    none: dict[str, float] = field(default_factory=dict)
    spectra: dict[str, tuple[np.ndarray, np.ndarray]] = field(default_factory=dict)
    lines: list[Line] = field(default_factory=list)


def predicted_lines(params: PlantParams, motor_speed_rad_s: float,
                    f_max_hz: float = 1500.0) -> list[Line]:
    """Lines of the operating point: shaft rotation orders, mesh orders, 6th electrical, modes."""
    from ieds_plant.analysis.modal import natural_frequencies_hz

    r1, r2 = params.stage1.base_radii_m
    r3, r4 = params.stage2.base_radii_m
    f_m = motor_speed_rad_s / (2.0 * math.pi)
    f_int = f_m * r1 / r2
    f_out = f_int * r3 / r4
    lines = [Line(f_m, "1x motor", "rotation"), Line(f_int, "1x intermediate", "rotation"),
             Line(f_out, "1x output", "rotation"),
             Line(params.stage1.z_p * f_m, "mesh 1", "mesh"),
             Line(params.stage2.z_p * f_int, "mesh 2", "mesh"),
             Line(6.0 * params.motor.pole_pairs * f_m, "6th electrical", "electrical")]
    lines += [Line(float(f), f"mode {i}", "mode")
              for i, f in enumerate(natural_frequencies_hz(params), start=1)]
    return [ln for ln in lines if ln.f_hz <= f_max_hz]


def amplitude_spectrum(x: np.ndarray, dt_s: float) -> tuple[np.ndarray, np.ndarray]:
    """One-sided amplitude spectrum (Hann window, amplitude-corrected) of a mean-removed record.

    Returns:
        (f_hz (n,), amplitude (n,)) in the unit of ``x``.
    """
    x = np.asarray(x, dtype=float) - float(np.mean(x))
    w = np.hanning(x.size)
    spec = np.abs(np.fft.rfft(x * w)) * 2.0 / w.sum()
    return np.fft.rfftfreq(x.size, dt_s), spec


def _metrics(params: PlantParams, scenario: Scenario, mode: str,
             config: ControllerConfig | None) -> tuple[dict[str, float], SimRun]:
    run = run_scenario(params, scenario, mode, config=config)
    m = run_metrics(run, scenario, params)
    return {k: float(m[k]) for k in KEYS}, run


def explain(params: PlantParams, scenario: Scenario, mode: str = "none", *,
            config: ControllerConfig | None = None,
            sources: Mapping[str, Mapping[str, object]] = SOURCES,
            spectrum_window_s: tuple[float, float] | None = None,
            progress: Callable[[str], None] | None = None) -> RippleBreakdown:
    """Decompose the steady ripple of ``scenario`` by source (module docstring).

    Args:
        params: the parameter set (all sources as configured).
        scenario: a steady scenario with a ``fluctuation`` window.
        mode: controller mode of every run.
        config: controller configuration.
        sources: {name: overrides that remove the source}.
        spectrum_window_s: window of the spectra (default: from 1 s to the end).
        progress: called with a label before each run.
    """
    say = progress or (lambda _label: None)
    say("all sources")
    base, run = _metrics(params, scenario, mode, config)
    out = RippleBreakdown(mode=mode, all_sources=base)
    every_off: dict[str, object] = {}
    for ov in sources.values():
        every_off.update(ov)
    for name, ov in sources.items():
        say(f"without {name}")
        out.removed[name] = _metrics(params.with_overrides(dict(ov)), scenario, mode, config)[0]
        say(f"{name} alone")
        only = {k: v for k, v in every_off.items() if k not in ov}
        out.alone[name] = _metrics(params.with_overrides(only), scenario, mode, config)[0]
    say("no source")
    out.none = _metrics(params.with_overrides(every_off), scenario, mode, config)[0]
    t0, t1 = spectrum_window_s or (1.0, float(run.t_s[-1]))
    full = (run.t_full_s >= t0) & (run.t_full_s <= t1)
    loop = (run.t_s >= t0) & (run.t_s <= t1)
    out.spectra["half_shaft_torque"] = amplitude_spectrum(run.torque_full[full, 2],
                                                          run.batch_dt_s)
    dt = float(run.t_s[1] - run.t_s[0])
    out.spectra["motor_speed"] = amplitude_spectrum(run.velocity[loop, 0] * RPM_PER_RAD_S, dt)
    out.lines = predicted_lines(params, float(np.mean(run.velocity[loop, 0])))
    return out


def format_breakdown(b: RippleBreakdown) -> str:
    """The decomposition as a text table (one row per source)."""
    hdr = (f"{'source':22s} {'torque %':>9s} {'motor n %':>10s} {'shaft n %':>10s} "
           f"{'Te rip %':>9s} | {'without: torque %':>17s} {'motor n %':>10s}")
    rows = [f"steady ripple by source (controller {b.mode}); 'alone' = only this source on",
            hdr, "-" * len(hdr)]

    def fmt(m: Mapping[str, float]) -> str:
        return (f"{m['torque_fluctuation_pct']:9.3f} {m['speed_fluctuation_pct']:10.4f} "
                f"{m['half_shaft_speed_fluctuation_pct']:10.4f} {m['te_ripple_pct']:9.1f}")

    rows.append(f"{'all sources':22s} {fmt(b.all_sources)} |")
    for name in b.alone:
        rm = b.removed[name]
        rows.append(f"{name:22s} {fmt(b.alone[name])} | {rm['torque_fluctuation_pct']:17.3f} "
                    f"{rm['speed_fluctuation_pct']:10.4f}")
    rows.append(f"{'no source':22s} {fmt(b.none)} |")
    return "\n".join(rows)


@dataclass(frozen=True)
class RippleTradeoffPoint:
    """HCI ``ripple`` mode against uncontrolled at one DC-bus voltage.

    Attributes:
        v_dc_v: DC bus [V].
        te_6th_none_nm, te_6th_ripple_nm: 6th-order Te amplitude uncontrolled / ripple mode.
        te_6th_reduction_pct: 100 (1 - ripple / none).
        thd_none_pct, thd_ripple_pct: i_a THD of both runs.
        headroom_v: voltage left above the fundamental (Vdc/sqrt(3) - |u_fund|) [V].
        required_v: harmonic voltage the minimum-current references need (|u5| + |u7|) [V].
    """

    v_dc_v: float
    te_6th_none_nm: float
    te_6th_ripple_nm: float
    te_6th_reduction_pct: float
    thd_none_pct: float
    thd_ripple_pct: float
    headroom_v: float
    required_v: float


def ripple_voltage_budget(params: PlantParams, torque_nm: float,
                          omega_m_rad_s: float) -> tuple[float, float]:
    """(headroom, required) harmonic voltage [V] of ``ripple`` mode at a steady point.

    Headroom: Vdc/sqrt(3) minus the steady fundamental voltage of the MTPA currents. Required:
    the minimum-current references (:func:`ieds_controller.hci.ripple_references`) times the
    frame impedance 5 w_e L and 7 w_e L, L = (Ld + Lq)/2 (resistance neglected).
    """
    from ieds_controller.hci import ripple_references
    from ieds_plant import core
    from ieds_plant.plant import pack_params

    p, _, _ = pack_params(params)
    m = params.motor
    w_e = m.pole_pairs * omega_m_rad_s
    i_d, i_q, _ = core.current_reference(p, torque_nm, w_e)
    u_d = m.rs_ohm * i_d - w_e * m.lq_h * i_q
    u_q = m.rs_ohm * i_q + w_e * (m.ld_h * i_d + m.psi_f_wb)
    i5, i7 = ripple_references(i_d, i_q, m, params.harmonics)
    ell = 0.5 * (m.ld_h + m.lq_h)
    headroom = params.inverter.v_dc_v / math.sqrt(3.0) - math.hypot(u_d, u_q)
    return headroom, w_e * ell * (5.0 * abs(i5) + 7.0 * abs(i7))


def ripple_tradeoff(params: PlantParams, scenario: Scenario, v_dc_v: tuple[float, ...], *,
                    config: ControllerConfig | None = None) -> list[RippleTradeoffPoint]:
    """HCI ``ripple`` mode's 6th-order Te cancellation and THD against the DC-bus voltage.

    Shows what limits the cancellation: the harmonic voltage the references need against the
    headroom the fundamental leaves.
    """
    import dataclasses

    from ieds_controller.controller_config import DEFAULT_CONFIG_PATH, load_controller_config

    base = config or load_controller_config(DEFAULT_CONFIG_PATH)
    cfg = dataclasses.replace(base, hci=dataclasses.replace(base.hci, mode="ripple"))
    w0 = scenario.speed_ref(0.0)
    out = []
    for v in v_dc_v:
        p = params.with_overrides({"inverter.v_dc_v": float(v)})
        none = run_metrics(run_scenario(p, scenario, "none"), scenario, p)
        rip = run_metrics(run_scenario(p, scenario, "hci", config=cfg), scenario, p)
        head, req = ripple_voltage_budget(p, scenario.load_torque(0.0), w0)
        out.append(RippleTradeoffPoint(
            float(v), none["te_6th_nm"], rip["te_6th_nm"],
            100.0 * (1.0 - rip["te_6th_nm"] / none["te_6th_nm"]), none["thd_pct"],
            rip["thd_pct"], head, req))
    return out

"""The drivetrain analysis report: ours beside the paper's Tables 4 and 5.

:func:`run_analysis` computes everything once (modal analysis of the chosen set, of the same set
with pure ISO 6336 mesh stiffness and of the ``consistent`` set; critical speeds; the 2-DOF
reduction from Table 2 and from Table 5); :func:`to_json_dict` and :func:`format_report` render
it. Parameter warnings (the radius/tooth-ratio mismatch) are captured, never printed here.
"""
from __future__ import annotations

import math
import textwrap
import warnings
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from ieds_plant.analysis.campbell import (
    MAX_SPEED_RPM,
    PAPER_CRITICAL_SPEEDS_RPM,
    ExcitationOrder,
    critical_speeds_rpm,
    excitation_orders,
)
from ieds_plant.analysis.modal import (
    CALIBRATION_METHOD,
    CALIBRATION_MODES,
    DOF_NAMES,
    TABLE4_HZ,
    MeshCalibration,
    ModalResult,
    calibrate_mesh_stiffness,
    iso_params,
    modal_analysis,
    with_mesh_scales,
)
from ieds_plant.errors import ParameterWarning
from ieds_plant.params import PlantParams, load_params
from ieds_plant.reduction import PAPER_TF_TABLE5, TABLE5, Reduction2Dof, reduce_2dof

#: Table 5's transfer function as printed (:data:`ieds_plant.reduction.PAPER_TF_TABLE5`) as
#: numerator and denominator coefficients.
TABLE5_TF_PRINTED: dict[str, tuple[float, ...]] = {
    "num": (PAPER_TF_TABLE5["b1"], PAPER_TF_TABLE5["b0"]),
    "den": (1.0, PAPER_TF_TABLE5["a1"], PAPER_TF_TABLE5["a0"])}
#: Table 5's poles as printed (-1.68 ± 60.2i): (real, imaginary) [1/s].
TABLE5_POLES_PRINTED = (-1.68, 60.2)
#: The paper's printed damping ratio "ξ = 0.0556" (it is 2ξ).
TABLE5_XI_PRINTED = 0.0556


@dataclass(frozen=True)
class AnalysisResult:
    """Everything ``ieds analyze`` reports.

    Attributes:
        params: the analysed set (with the fitted scales if calibrated now).
        spec: how it was named (``paper``, ``consistent`` or a path).
        modal: modal analysis of ``params``.
        modal_iso: modal analysis of ``params`` with pure ISO 6336 mesh stiffness (scales 1).
        consistent: modal analysis of the built-in ``consistent`` set.
        consistent_params: the built-in ``consistent`` set.
        orders: Campbell excitation orders of ``params``.
        reduction: 2-DOF reduction of ``params`` (Table 2 data, tooth ratios as Table 5).
        reduction_table5: the paper's Table 5 values.
        calibration: the mesh calibration if one was run now, else None.
        warnings: parameter warnings raised while loading ``params`` (ratio mismatch).
    """

    params: PlantParams
    spec: str
    modal: ModalResult
    modal_iso: ModalResult
    consistent: ModalResult
    consistent_params: PlantParams
    orders: tuple[ExcitationOrder, ...]
    reduction: Reduction2Dof
    reduction_table5: Reduction2Dof
    calibration: MeshCalibration | None
    warnings: tuple[str, ...]

    @property
    def critical_speeds_rpm(self) -> dict[str, list[float]]:
        """``{order key: [n* of modes 1-6]}`` [rpm] of :attr:`modal`."""
        return critical_speeds_rpm(self.modal.frequencies_hz, self.orders)


def run_analysis(spec: str | Path | PlantParams = "paper", *,
                 calibrate_mesh: bool = False) -> AnalysisResult:
    """Run the whole analysis.

    Args:
        spec: ``"paper"``, ``"consistent"``, a YAML path, or a :class:`PlantParams`.
        calibrate_mesh: fit both ``stiffness_scale`` factors to Table 4 now
            (:func:`~ieds_plant.analysis.modal.calibrate_mesh_stiffness`) and analyse with them.

    Returns:
        The :class:`AnalysisResult`.

    Raises:
        ParameterError: the set cannot be loaded.
    """
    caught: list[str] = []
    if isinstance(spec, PlantParams):
        params, spec_s = spec, spec.name
        caught.extend(spec.ratio_mismatches())
    else:
        spec_s = str(spec)
        with warnings.catch_warnings(record=True) as rec:
            warnings.simplefilter("always", ParameterWarning)
            params = load_params(spec_s)
        for w in rec:
            if issubclass(w.category, ParameterWarning):
                caught.append(str(w.message))
            else:   # not ours: pass it on unchanged
                warnings.warn_explicit(w.message, w.category, w.filename, w.lineno)
    calibration = None
    if calibrate_mesh:
        calibration = calibrate_mesh_stiffness(params)
        params = with_mesh_scales(params, calibration.scale1, calibration.scale2)
    consistent = load_params("consistent", warn=False)
    return AnalysisResult(
        params=params, spec=spec_s, modal=modal_analysis(params),
        modal_iso=modal_analysis(iso_params(params)),
        consistent=modal_analysis(consistent), consistent_params=consistent,
        orders=excitation_orders(params), reduction=reduce_2dof(params),
        reduction_table5=Reduction2Dof.table5(), calibration=calibration,
        warnings=tuple(caught))


# ---- JSON ---------------------------------------------------------------------------------
def _floats(values: Sequence[float] | np.ndarray) -> list[float]:
    return [float(v) for v in values]


def _pct(ours: float, ref: float) -> float:
    return 100.0 * (ours / ref - 1.0)


def _reduction_dict(red: Reduction2Dof) -> dict[str, float]:
    return {"Ime": red.Ime, "Ive": red.Ive, "ke": red.ke, "ce": red.ce, "ig": red.ig}


def _tf_dict(red: Reduction2Dof) -> dict[str, list[float]]:
    num, den = red.transfer_function()
    return {"num": _floats(num), "den": _floats(den)}


def _poles(red: Reduction2Dof) -> list[list[float]]:
    return sorted(([p.real, p.imag] for p in red.poles()), key=lambda p: -p[1])


def _stages(pair: Sequence[float]) -> dict[str, float]:
    return {"stage1": float(pair[0]), "stage2": float(pair[1])}


def extra_sections(result: AnalysisResult) -> dict[str, Any]:
    """Hook for sections other packages add to the JSON report.

    HOOK: the PD synthesis (``ieds analyze``) adds ``pd_gains_table5`` and
    ``closed_loop_poles_table5`` here (computed from ``result.reduction_table5``). Keys
    returned are merged into the top level of :func:`to_json_dict`; they must not reuse an
    existing key.
    """
    del result
    return {}


def to_json_dict(result: AnalysisResult) -> dict[str, Any]:
    """The one JSON object of ``ieds analyze --json`` (plain floats, lists and dicts)."""
    p, m, red, t5 = result.params, result.modal, result.reduction, result.reduction_table5
    data: dict[str, Any] = {
        "params": result.spec,
        "params_name": p.name,
        "natural_frequencies_hz": _floats(m.frequencies_hz),
        "natural_frequencies_iso_hz": _floats(result.modal_iso.frequencies_hz),
        "table4_hz": list(TABLE4_HZ),
        "natural_frequencies_diff_pct": [_pct(f, t) for f, t in zip(m.frequencies_hz, TABLE4_HZ)],
        "rigid_body_frequency_hz": m.rigid_frequency_hz,
        "mesh_stiffness_n_per_m": _stages(m.mesh_stiffness_n_per_m),
        "mesh_stiffness_iso_n_per_m": _stages(result.modal_iso.mesh_stiffness_n_per_m),
        "mesh_stiffness_scale": _stages((p.stage1.stiffness_scale, p.stage2.stiffness_scale)),
        "mode_shapes_motor_side": {
            "dofs": list(DOF_NAMES),
            "modes": [_floats(col) for col in m.shapes_motor_side().T]},
        "campbell_orders": [{"key": o.key, "order": o.order, "label": o.label}
                            for o in result.orders],
        "critical_speeds_rpm": result.critical_speeds_rpm,
        "critical_speeds_paper_rpm": {k: list(v) for k, v in PAPER_CRITICAL_SPEEDS_RPM.items()},
        "reduction_from_table2": _reduction_dict(red),
        "reduction_table5": _reduction_dict(t5),
        "transfer_function_table5": _tf_dict(t5),
        "transfer_function_table5_printed": {k: list(v) for k, v in TABLE5_TF_PRINTED.items()},
        "poles_table5": _poles(t5),
        "damping_ratio_table5": t5.xi,
        "natural_frequency_table5_rad_s": t5.wn,
        "transfer_function_from_table2": _tf_dict(red),
        "poles_from_table2": _poles(red),
        "damping_ratio_from_table2": red.xi,
        "consistent": {
            "natural_frequencies_hz": _floats(result.consistent.frequencies_hz),
            "natural_frequencies_diff_pct": [_pct(f, t) for f, t in
                                             zip(result.consistent.frequencies_hz, TABLE4_HZ)],
            "mesh_stiffness_n_per_m": _stages(result.consistent.mesh_stiffness_n_per_m)},
        "calibration": None,
        "warnings": list(result.warnings),
    }
    if result.calibration is not None:
        c = result.calibration
        data["calibration"] = {
            "method": CALIBRATION_METHOD, "modes": list(CALIBRATION_MODES),
            "scale1": c.scale1, "scale2": c.scale2, "natural_frequencies_hz": _floats(c.freqs),
            "max_rel_err": c.max_err}
    # ---- later sections (see extra_sections) ----
    extra = extra_sections(result)
    clash = set(extra) & set(data)
    if clash:
        raise KeyError(f"extra_sections() reuses report keys: {sorted(clash)}")
    data.update(extra)
    return data


# ---- text ---------------------------------------------------------------------------------
def _tf_text(num: Sequence[float], den: Sequence[float], fmt: str = ".6g") -> str:
    return (f"({num[0]:{fmt}} s + {num[1]:{fmt}}) / "
            f"(s² + {den[1]:{fmt}} s + {den[2]:{fmt}})")


def _pole_text(red: Reduction2Dof) -> str:
    re, im = _poles(red)[0]
    return f"{re:.3f} ± {abs(im):.2f}j"


def reduction_notes(result: AnalysisResult) -> list[str]:
    """Why ours and Table 5 differ, computed from the numbers (one string per note)."""
    red, d = result.reduction, result.params.drivetrain
    ime_2im = reduce_2dof(result.params.with_overrides({"drivetrain.i_m": 2 * d.i_m})).Ime
    red_kin = reduce_2dof(result.params, use_tooth_ratio=False)
    return [
        f"Ime: eq. 22 with Table 2 (i1 = {result.params.i1:.4g}, ig = {red.ig:.4g}) "
        f"gives {red.Ime:.4f} kg·m²; Table 5 prints {TABLE5['Ime']} (ours "
        f"{_pct(red.Ime, TABLE5['Ime']):+.1f} %, Table 5 is {TABLE5['Ime'] / red.Ime:.2f}x ours). "
        f"Table 5's value cannot be reproduced from Table 2 by eq. 22 (with the radius ratios, "
        f"ig = {red_kin.ig:.3f}: {red_kin.Ime:.4f}); it matches only if Im were "
        f"{2 * d.i_m:g} kg·m² instead of {d.i_m:g} (gives {ime_2im:.4f}). Table 5's transfer "
        f"function is built on 0.056.",
        f"Ive = 2 Iw + Iv = {red.Ive:g} kg·m² = Table 5.",
        f"ke: eq. 23 gives {red.ke:.2f} N·m/rad vs {TABLE5['ke']} "
        f"({_pct(red.ke, TABLE5['ke']):+.3f} %).",
        f"ce: eq. 23 (its printed closed form is the same series rule as ke) gives "
        f"{red.ce:.2f} N·m·s/rad vs {TABLE5['ce']} ({_pct(red.ce, TABLE5['ce']):+.1f} %); "
        f"Table 5's value does not follow from Table 2 by eq. 23 (with the radius ratios: "
        f"{red_kin.ce:.2f}). Table 5's transfer function is built on {TABLE5['ce']}.",
    ]


def format_report(result: AnalysisResult) -> str:
    """The stdout report: tables with the paper's values beside ours."""
    p, m, iso, con = result.params, result.modal, result.modal_iso, result.consistent
    s1, s2 = p.stage1.stiffness_scale, p.stage2.stiffness_scale
    out: list[str] = [f"IEDS drivetrain analysis: parameter set '{p.name}' ({result.spec})", ""]
    if result.warnings:
        out.append("Parameter warnings:")
        for w in result.warnings:
            out += textwrap.wrap(w, width=99, initial_indent="  ! ", subsequent_indent="    ")
        out.append("")
    if result.calibration is not None:
        c = result.calibration
        out += ["Mesh calibration (--calibrate-mesh): fitting stage1.stiffness_scale and "
                "stage2.stiffness_scale to Table 4 modes "
                f"{', '.join(map(str, CALIBRATION_MODES))}",
                *textwrap.wrap(f"method: {CALIBRATION_METHOD}", width=99, initial_indent="  ",
                               subsequent_indent="    "),
                f"  stage1.stiffness_scale = {c.scale1:.6g}",
                f"  stage2.stiffness_scale = {c.scale2:.6g}",
                f"  max relative error over the fitted modes: {100 * c.max_err:.2f} %",
                "  (the analysis below uses these scales; put them into the set's YAML to keep "
                "them)", ""]

    km, km_iso = m.mesh_stiffness_n_per_m, iso.mesh_stiffness_n_per_m
    out.append("Mean mesh stiffness km (ISO 6336-1 method B, along the line of action):")
    for i, (name, st, s) in enumerate((("stage1", p.stage1, s1), ("stage2", p.stage2, s2))):
        cb = math.cos(math.radians(st.helix_deg))
        out.append(f"  {name}: ISO {km_iso[i]:.4e} N/m x stiffness_scale {s:.6g} = "
                   f"{km[i]:.4e} N/m (km cos β = {km[i] * cb:.4e} N/m)")
    out.append("")

    out.append("Natural frequencies [Hz] (undamped 7-DOF, mean mesh stiffness; rigid-body mode "
               f"{m.rigid_frequency_hz:.1e} Hz not listed)")
    hdr = (f"{'mode':>4}  {'Table 4':>9}  {'ours':>10} {'diff':>8}  "
           f"{'ours, ISO only':>14} {'diff':>8}  {'consistent':>11} {'diff':>8}")
    out += [hdr, "-" * len(hdr)]
    for j, t in enumerate(TABLE4_HZ):
        f, fi, fc = m.frequencies_hz[j], iso.frequencies_hz[j], con.frequencies_hz[j]
        out.append(f"{j + 1:>4}  {t:>9.2f}  {f:>10.2f} {_pct(f, t):>+7.2f}%  "
                   f"{fi:>14.2f} {_pct(fi, t):>+7.2f}%  {fc:>11.2f} {_pct(fc, t):>+7.2f}%")
    cp = result.consistent_params
    out += textwrap.wrap(
        f"'ours': set '{p.name}' with stiffness_scale {s1:.6g} / {s2:.6g}; 'ours, ISO only': "
        f"the same with both scales 1 (ISO 6336-1 alone); 'consistent': radii from the gear "
        f"geometry, stiffness_scale {cp.stage1.stiffness_scale:g} / "
        f"{cp.stage2.stiffness_scale:g}.", width=99, initial_indent="  ",
        subsequent_indent="  ")
    out.append("")

    out.append(f"Critical speeds n* = 60 fn / r [rpm] ('{p.name}'; paper's text below its "
               f"orders; Campbell diagram to {MAX_SPEED_RPM:.0f} rpm)")
    hdr = f"{'order':>8}  " + "  ".join(f"{'mode ' + str(j + 1):>9}" for j in range(6)) \
        + "  source"
    out += [hdr, "-" * len(hdr)]
    speeds = result.critical_speeds_rpm
    for o in result.orders:
        out.append(f"{o.key:>8}  " + "  ".join(f"{v:>9.2f}" for v in speeds[o.key])
                   + f"  {o.label}")
        if o.key in PAPER_CRITICAL_SPEEDS_RPM:
            vals = PAPER_CRITICAL_SPEEDS_RPM[o.key]
            out.append(f"{'paper':>8}  " + "  ".join(
                f"{v:>9.2f}" if v is not None else f"{'-':>9}" for v in vals))
    n34 = PAPER_CRITICAL_SPEEDS_RPM["34"][5]
    out += [f"  paper's {n34} rpm (order 34, mode 6) is not 60·{TABLE4_HZ[5]}/34 = "
            f"{60 * TABLE4_HZ[5] / 34:.2f}: inconsistent with its own Table 4.", ""]

    red, t5 = result.reduction, result.reduction_table5
    out.append("2-DOF reduction (eq. 22-23) from Table 2 vs Table 5")
    hdr = f"{'':>4}  {'ours':>12}  {'Table 5':>12}  {'diff':>8}  unit"
    out += [hdr, "-" * len(hdr)]
    for name, unit in (("Ime", "kg·m²"), ("Ive", "kg·m²"), ("ke", "N·m/rad"),
                       ("ce", "N·m·s/rad"), ("ig", "-")):
        a, b = getattr(red, name), getattr(t5, name)
        out.append(f"{name:>4}  {a:>12.6g}  {b:>12.6g}  {_pct(a, b):>+7.2f}%  {unit}")
    for note in reduction_notes(result):
        out += textwrap.wrap(note, width=99, initial_indent="  - ", subsequent_indent="    ")
    out.append("")

    num5, den5 = t5.transfer_function()
    pn, pd = TABLE5_TF_PRINTED["num"], TABLE5_TF_PRINTED["den"]
    out.append("Transfer function G(s) = wheel angular acceleration / motor torque "
               "[rad/s² per N·m]")
    out.append(f"  from Table 5 values : {_tf_text(num5, den5)}")
    out.append(f"  paper prints        : {_tf_text(pn, pd, 'g')}   (diff b1 "
               f"{_pct(num5[0], pn[0]):+.2f} %, b0 {_pct(num5[1], pn[1]):+.3f} %, a1 "
               f"{_pct(den5[1], pd[1]):+.2f} %, a0 {_pct(den5[2], pd[2]):+.3f} %)")
    out.append(f"  poles {_pole_text(t5)} (paper {TABLE5_POLES_PRINTED[0]} ± "
               f"{TABLE5_POLES_PRINTED[1]}j), ωn = {t5.wn:.2f} rad/s ({t5.wn / 2 / math.pi:.2f}"
               f" Hz), ξ = {t5.xi:.4f}; the paper's printed ξ = {TABLE5_XI_PRINTED} is 2ξ = "
               f"{2 * t5.xi:.4f}")
    num, den = red.transfer_function()
    out.append(f"  from our reduction  : {_tf_text(num, den)}")
    out.append(f"  poles {_pole_text(red)}, ωn = {red.wn:.2f} rad/s "
               f"({red.wn / 2 / math.pi:.2f} Hz), ξ = {red.xi:.4f}")
    return "\n".join(out)

"""Drivetrain analysis: modal analysis, mesh calibration, Campbell data, report and plots.

``plots`` (matplotlib) is not imported here; import :mod:`ieds_plant.analysis.plots` to draw.
"""
from __future__ import annotations

from ieds_plant.analysis.campbell import (
    ExcitationOrder,
    critical_speed_rpm,
    critical_speeds_rpm,
    excitation_orders,
)
from ieds_plant.analysis.modal import (
    DOF_NAMES,
    TABLE4_HZ,
    Dof,
    MeshCalibration,
    ModalResult,
    calibrate_mesh_stiffness,
    iso_params,
    mass_matrix,
    modal_analysis,
    natural_frequencies_hz,
    stiffness_matrix,
)
from ieds_plant.analysis.report import AnalysisResult, format_report, run_analysis, to_json_dict

__all__ = [
    "DOF_NAMES", "TABLE4_HZ", "AnalysisResult", "Dof", "ExcitationOrder", "MeshCalibration",
    "ModalResult", "calibrate_mesh_stiffness", "critical_speed_rpm", "critical_speeds_rpm",
    "excitation_orders", "format_report", "iso_params", "mass_matrix", "modal_analysis",
    "natural_frequencies_hz", "run_analysis", "stiffness_matrix", "to_json_dict",
]

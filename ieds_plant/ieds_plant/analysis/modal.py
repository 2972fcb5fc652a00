"""Undamped modal analysis of the 7-DOF drivetrain and the explicit mesh-stiffness calibration.

Model (docs/model.md, corrected I1 equation; undamped, mean mesh stiffness, no backlash,
no mesh error). Degrees of freedom in the order of :class:`Dof`:
``motor, stage1_pinion, stage1_gear, stage2_pinion, stage2_gear, wheel, vehicle``.

* inertias ``Im, I1, I2, I3, I4, 2 Iw, Iv`` (the wheel DOF stands for both wheels);
* shaft springs ``kmot`` (θm - θ1), ``kmid`` (θ2 - θ3), ``2 ka`` (θ4 - θw), ``2 kw`` (θw - θv);
* each mesh acts with torque ``r F`` and ``F = km x``, ``x = cos β (rp θp - rg θg)``: a spring of
  stiffness ``km cos β`` on the coordinate ``rp θp - rg θg`` (``rp, rg = stage.base_radii_m``,
  ``km = mesh_stiffness(stage).mean_n_per_m``, ISO 6336-1 times ``stage.stiffness_scale``).

``K = Σ k g gᵀ`` over the springs (``g`` the gradient of the spring's coordinate) and
``M = diag(inertias)``; ``K φ = ω² M φ`` has one rigid-body mode (the free vehicle, 0 Hz) and six
non-zero modes. ISO 6336 alone misses Table 4's modes 4-6 (-10 %, +36 %, -11 %);
:func:`calibrate_mesh_stiffness` fits the two ``stiffness_scale`` factors explicitly.
"""
from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from enum import IntEnum
from typing import NamedTuple

import numpy as np
import scipy.linalg
import scipy.optimize

from ieds_plant.errors import IedsPlantError, ParameterError
from ieds_plant.gears import mesh_stiffness
from ieds_plant.params import GearStageParams, PlantParams


class Dof(IntEnum):
    """Named indices of the 7 drivetrain degrees of freedom (the one definition of the order)."""

    MOTOR = 0
    STAGE1_PINION = 1
    STAGE1_GEAR = 2
    STAGE2_PINION = 3
    STAGE2_GEAR = 4
    WHEEL = 5
    VEHICLE = 6


N_DOF = len(Dof)
#: Machine names of the DOFs, in order.
DOF_NAMES: tuple[str, ...] = tuple(d.name.lower() for d in Dof)
#: Short plot labels of the DOFs, in order.
DOF_LABELS: tuple[str, ...] = ("motor θm", "pinion 1 θ1", "gear 1 θ2", "pinion 2 θ3",
                               "gear 2 θ4", "wheels θw", "vehicle θv")
#: Table 4 of the paper: the six non-zero natural frequencies [Hz].
TABLE4_HZ: tuple[float, ...] = (11.28, 40.07, 458.92, 1114.69, 1771.65, 4319.99)
#: Modes (1-based) the mesh calibration fits: the mesh-dominated ones.
CALIBRATION_MODES: tuple[int, ...] = (3, 4, 5, 6)
#: What :func:`calibrate_mesh_stiffness` minimises (for reports).
CALIBRATION_METHOD = ("minimax: the largest relative error |f/f_Table4 - 1| over modes 3-6, "
                      "both stiffness_scale factors fitted together (SLSQP on the epigraph form, "
                      "started from least squares on log frequency)")


@dataclass(frozen=True)
class ModalResult:
    """Natural frequencies and mode shapes of the undamped 7-DOF drivetrain.

    Attributes:
        frequencies_hz: the 6 non-zero natural frequencies, ascending, shape (6,) [Hz].
        rigid_frequency_hz: frequency of the rigid-body mode, numerically ~0 [Hz].
        shapes: mode shapes of the 6 non-zero modes, one per column, shape (7, 6) [rad],
            M-orthonormal (``shapes.T @ mass @ shapes = I``); the sign is chosen so that the
            largest motor-side-reflected component is positive.
        rigid_shape: rigid-body mode, shape (7,), M-normalised.
        eigenvalues_rad2_s2: all 7 eigenvalues ω², ascending, shape (7,) [rad²/s²].
        mass: inertia matrix, shape (7, 7) [kg·m²].
        stiffness: stiffness matrix, shape (7, 7) [N·m/rad].
        mesh_stiffness_n_per_m: mean mesh stiffness km of (stage1, stage2) used [N/m].
        motor_side_ratio: per DOF, motor-shaft rotation per rotation of that DOF in a rigid
            motion, shape (7,) [-] (multiply an angle by it to reflect it to the motor shaft).
    """

    frequencies_hz: np.ndarray
    rigid_frequency_hz: float
    shapes: np.ndarray
    rigid_shape: np.ndarray
    eigenvalues_rad2_s2: np.ndarray
    mass: np.ndarray
    stiffness: np.ndarray
    mesh_stiffness_n_per_m: tuple[float, float]
    motor_side_ratio: np.ndarray

    def shapes_motor_side(self) -> np.ndarray:
        """Mode shapes reflected to the motor shaft, each scaled to max |value| = 1.

        Returns:
            Array (7, 6) [-]: column j is mode j+1 with every angle multiplied by its
            :attr:`motor_side_ratio`, so a rigid rotation is a constant column.
        """
        refl = self.shapes * self.motor_side_ratio[:, None]
        return refl / np.max(np.abs(refl), axis=0, keepdims=True)


class MeshCalibration(NamedTuple):
    """Result of :func:`calibrate_mesh_stiffness`.

    Attributes:
        scale1: fitted ``stage1.stiffness_scale`` (factor on the ISO 6336 mean) [-].
        scale2: fitted ``stage2.stiffness_scale`` [-].
        freqs: the 6 natural frequencies with the fitted scales, shape (6,) [Hz].
        max_err: largest relative error |f/f_target - 1| over the fitted modes [-].
    """

    scale1: float
    scale2: float
    freqs: np.ndarray
    max_err: float


def _cos_beta(st: GearStageParams) -> float:
    return math.cos(math.radians(st.helix_deg))


def mass_matrix(params: PlantParams) -> np.ndarray:
    """Inertia matrix ``diag(Im, I1, I2, I3, I4, 2 Iw, Iv)``, shape (7, 7) [kg·m²]."""
    d = params.drivetrain
    inertia = np.empty(N_DOF)
    inertia[Dof.MOTOR] = d.i_m
    inertia[Dof.STAGE1_PINION] = d.i_1
    inertia[Dof.STAGE1_GEAR] = d.i_2
    inertia[Dof.STAGE2_PINION] = d.i_3
    inertia[Dof.STAGE2_GEAR] = d.i_4
    inertia[Dof.WHEEL] = 2.0 * d.i_w
    inertia[Dof.VEHICLE] = d.i_v
    return np.diag(inertia)


def mean_mesh_stiffness_n_per_m(params: PlantParams) -> tuple[float, float]:
    """Mean mesh stiffness km of (stage1, stage2) along the line of action [N/m].

    ISO 6336-1 (:func:`ieds_plant.gears.mesh_stiffness`) times each stage's ``stiffness_scale``.
    """
    return (mesh_stiffness(params.stage1).mean_n_per_m,
            mesh_stiffness(params.stage2).mean_n_per_m)


def _stiffness_parts(params: PlantParams) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Split K = K_shafts + km1 G1 + km2 G2.

    Returns:
        (K_shafts [N·m/rad], G1 [m²], G2 [m²]), each shape (7, 7); ``Gi = cos βi gi giᵀ`` with
        ``gi`` the gradient of ``rp θp - rg θg`` of mesh i.
    """
    d = params.drivetrain
    k_shafts = np.zeros((N_DOF, N_DOF))

    def add(a: Dof, b: Dof, k: float) -> None:
        g = np.zeros(N_DOF)
        g[a], g[b] = 1.0, -1.0
        k_shafts[:] += k * np.outer(g, g)

    add(Dof.MOTOR, Dof.STAGE1_PINION, d.k_mot)
    add(Dof.STAGE1_GEAR, Dof.STAGE2_PINION, d.k_mid)
    add(Dof.STAGE2_GEAR, Dof.WHEEL, 2.0 * d.k_a)
    add(Dof.WHEEL, Dof.VEHICLE, 2.0 * d.k_w)

    def mesh(st: GearStageParams, p: Dof, g_: Dof) -> np.ndarray:
        rp, rg = st.base_radii_m
        g = np.zeros(N_DOF)
        g[p], g[g_] = rp, -rg
        return _cos_beta(st) * np.outer(g, g)

    return (k_shafts, mesh(params.stage1, Dof.STAGE1_PINION, Dof.STAGE1_GEAR),
            mesh(params.stage2, Dof.STAGE2_PINION, Dof.STAGE2_GEAR))


def stiffness_matrix(params: PlantParams,
                     mesh_n_per_m: Sequence[float] | None = None) -> np.ndarray:
    """Stiffness matrix of the undamped drivetrain, shape (7, 7) [N·m/rad].

    Args:
        params: plant parameters (Table 2 shafts, Table 3 radii and helix angles).
        mesh_n_per_m: mean mesh stiffness (km1, km2) [N/m]; default
            :func:`mean_mesh_stiffness_n_per_m` (ISO 6336 times ``stiffness_scale``).

    Raises:
        ParameterError: a mesh stiffness is not a positive finite number.
    """
    km = mean_mesh_stiffness_n_per_m(params) if mesh_n_per_m is None else tuple(mesh_n_per_m)
    if len(km) != 2 or not all(math.isfinite(k) and k > 0 for k in km):
        raise ParameterError(f"mesh_n_per_m must be two positive finite stiffnesses [N/m], "
                             f"got {mesh_n_per_m!r}")
    k_shafts, g1, g2 = _stiffness_parts(params)
    return k_shafts + km[0] * g1 + km[1] * g2


def motor_side_ratio(params: PlantParams) -> np.ndarray:
    """Motor rotation per rotation of each DOF in a rigid motion (base-radius ratios), (7,)."""
    r1, r2 = params.stage1.base_radii_m
    r3, r4 = params.stage2.base_radii_m
    ratio = np.ones(N_DOF)
    ratio[[Dof.STAGE1_GEAR, Dof.STAGE2_PINION]] = r2 / r1
    ratio[[Dof.STAGE2_GEAR, Dof.WHEEL, Dof.VEHICLE]] = (r2 / r1) * (r4 / r3)
    return ratio


def _eig(k: np.ndarray, m: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Generalised symmetric eigenproblem K φ = λ M φ: (λ ascending (7,), Φ (7, 7))."""
    lam, phi = scipy.linalg.eigh(k, m)
    return lam, phi


def _freqs_hz(lam: np.ndarray) -> np.ndarray:
    return np.sqrt(np.clip(lam, 0.0, None)) / (2.0 * math.pi)


def modal_analysis(params: PlantParams,
                   mesh_n_per_m: Sequence[float] | None = None) -> ModalResult:
    """Natural frequencies and mode shapes of the undamped 7-DOF drivetrain.

    Args:
        params: plant parameters.
        mesh_n_per_m: optional mean mesh stiffness (km1, km2) [N/m] overriding the set's.

    Returns:
        The :class:`ModalResult`.
    """
    km = mean_mesh_stiffness_n_per_m(params) if mesh_n_per_m is None else tuple(mesh_n_per_m)
    m = mass_matrix(params)
    k = stiffness_matrix(params, km)
    lam, phi = _eig(k, m)
    ratio = motor_side_ratio(params)
    refl = phi * ratio[:, None]
    for j in range(N_DOF):
        if refl[np.argmax(np.abs(refl[:, j])), j] < 0:
            phi[:, j] = -phi[:, j]
    return ModalResult(
        frequencies_hz=_freqs_hz(lam[1:]),
        rigid_frequency_hz=float(math.sqrt(abs(lam[0])) / (2.0 * math.pi)),
        shapes=phi[:, 1:].copy(), rigid_shape=phi[:, 0].copy(), eigenvalues_rad2_s2=lam,
        mass=m, stiffness=k, mesh_stiffness_n_per_m=(float(km[0]), float(km[1])),
        motor_side_ratio=ratio)


def natural_frequencies_hz(params: PlantParams) -> np.ndarray:
    """The 6 non-zero natural frequencies, ascending, shape (6,) [Hz]."""
    return modal_analysis(params).frequencies_hz


def with_mesh_scales(params: PlantParams, scale1: float, scale2: float) -> PlantParams:
    """Copy of ``params`` with ``stage1/stage2.stiffness_scale`` set (validated)."""
    return params.with_overrides({"stage1.stiffness_scale": float(scale1),
                                  "stage2.stiffness_scale": float(scale2)})


def iso_params(params: PlantParams) -> PlantParams:
    """Copy of ``params`` with pure ISO 6336 mesh stiffness (both scales 1)."""
    return with_mesh_scales(params, 1.0, 1.0)


def _check_target(target: Sequence[float], modes: Sequence[int]) -> tuple[np.ndarray, list[int]]:
    tgt = np.asarray(target, dtype=float)
    if tgt.shape != (N_DOF - 1,) or not np.all(np.isfinite(tgt)) or np.any(tgt <= 0):
        raise ParameterError(f"calibration target must be {N_DOF - 1} positive frequencies [Hz], "
                             f"got {target!r}")
    idx = [int(mo) - 1 for mo in modes]
    if len(set(idx)) < 2 or any(not 0 <= i < N_DOF - 1 for i in idx):
        raise ParameterError(f"calibration modes must be at least two distinct mode numbers in "
                             f"1..{N_DOF - 1}, got {modes!r}")
    return tgt, sorted(set(idx))


def calibrate_mesh_stiffness(params: PlantParams, target: Sequence[float] = TABLE4_HZ, *,
                             modes: Sequence[int] = CALIBRATION_MODES) -> MeshCalibration:
    """Fit ``stage1.stiffness_scale`` and ``stage2.stiffness_scale`` to target frequencies.

    Explicit calibration, never applied silently (``ieds analyze --calibrate-mesh``). The scales
    are absolute factors on the ISO 6336-1 mean mesh stiffness: the scales already in
    ``params`` are ignored. Method: :data:`CALIBRATION_METHOD` (minimax of the relative error;
    least squares on log frequency is only the starting point, because it leaves mode 4 of the
    ``paper`` set at -11 %).

    Args:
        params: plant parameters (shafts, inertias and radii stay as given).
        target: the 6 target natural frequencies [Hz], default Table 4.
        modes: 1-based modes to fit, default 3-6 (modes 1-2 hardly depend on the meshes).

    Returns:
        ``MeshCalibration(scale1, scale2, freqs, max_err)``.

    Raises:
        ParameterError: invalid target or modes.
        IedsPlantError: the optimiser did not converge.
    """
    tgt, idx = _check_target(target, modes)
    base = iso_params(params)
    km_iso = np.array(mean_mesh_stiffness_n_per_m(base))
    k_shafts, g1, g2 = _stiffness_parts(base)
    m = mass_matrix(base)
    lo, hi = math.log(0.01), math.log(100.0)   # the stiffness_scale field's valid range

    def freqs(x: np.ndarray) -> np.ndarray:
        k = k_shafts + km_iso[0] * math.exp(x[0]) * g1 + km_iso[1] * math.exp(x[1]) * g2
        return _freqs_hz(scipy.linalg.eigh(k, m, eigvals_only=True)[1:])

    def rel_err(x: np.ndarray) -> np.ndarray:
        return freqs(x)[idx] / tgt[idx] - 1.0

    start = scipy.optimize.least_squares(
        lambda x: np.log(freqs(x)[idx] / tgt[idx]), x0=np.zeros(2), bounds=([lo, lo], [hi, hi]),
        xtol=1e-12, ftol=1e-12)
    z0 = np.r_[start.x, np.max(np.abs(rel_err(start.x)))]
    res = scipy.optimize.minimize(
        lambda z: z[2], z0, jac=lambda z: np.array([0.0, 0.0, 1.0]), method="SLSQP",
        bounds=[(lo, hi), (lo, hi), (0.0, None)],
        constraints=[{"type": "ineq", "fun": lambda z: z[2] - rel_err(z[:2])},
                     {"type": "ineq", "fun": lambda z: z[2] + rel_err(z[:2])}],
        options={"ftol": 1e-12, "maxiter": 500})
    if not res.success:
        raise IedsPlantError(f"calibrate_mesh_stiffness: optimiser did not converge "
                             f"({res.message}; target={tgt.tolist()}, modes={list(modes)})")
    x = res.x[:2]
    return MeshCalibration(scale1=float(math.exp(x[0])), scale2=float(math.exp(x[1])),
                           freqs=freqs(x), max_err=float(np.max(np.abs(rel_err(x)))))

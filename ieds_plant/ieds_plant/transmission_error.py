"""Transmission error (TE) of a helical pair: the mesh excitation e(th_p, th_g) of the dynamics.

Two models, chosen per stage by ``GearStageParams.te_model``:

* ``literal`` -- the paper's eq. 10 as printed: ``e = em + e0 sin(z_p th_p + phi)``, one line at
  the mesh frequency.
* ``spectrum`` (default) -- e0 read as the amplitude of F'i, the *total* tangential composite
  deviation of ISO 1328-1 / GB/T 10095.1, which is defined over a full revolution and is
  dominated by long-wave content. The budget e0 is split into

  - a once-per-revolution component of the pinion, ``A_p sin(th_p + phi_p)`` (its runout and
    accumulated pitch deviation, ISO 1328-1 F_p),
  - a once-per-revolution component of the gear, ``A_g sin(th_g + phi_g)``,
  - mesh-order harmonics ``A_h L_h sin(h z_p th_p + phi_h)`` (the tooth-to-tooth part f'i),
    amplitude-modulated by the runout ``(1 + m sin(th_p + phi_p) + m sin(th_g + phi_g))``
    (the sidebands of a run-out gear), and reduced by ``L_h``, the loaded-TE factor of a
    helical pair: a profile error uniform across the face is averaged over a contact line that
    spans eps_beta base pitches, so harmonic h reaches the mesh as |sinc(h eps_beta)|.

  ISO 1328-1 defines F'i per gear (rolled against a master gear), and both gears of a pair are
  made to the grade, so each gear carries the budget e0: ``A_p = lambda_p e0`` and
  ``A_g = lambda_g e0`` with the long-wave share lambda = F_p / F'i of that gear, and the
  tooth-to-tooth rest ``(1 - lambda_p) e0 + (1 - lambda_g) e0`` at the mesh order (each gear's
  components add to e0 where they align, as eq. 10's sine). The shares come from the ISO
  1328-1 accuracy-grade formulas of each gear's geometry (:func:`iso1328_deviations`) unless
  the parameter file sets ``te_long_wave_share`` (then lambda for both) / ``te_pinion_share``.

Everything is tabulated once per stage (:func:`te_table`), so the compiled right-hand side pays
three table look-ups per mesh and no trigonometry.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from ieds_plant.params import GearStageParams

#: Columns of a stage table (one row per phase sample; see :func:`te_table`).
#: Mesh block, indexed by the mesh phase z_p th_p: stiffness, mesh-order error, its derivative.
TE_K, TE_EM, TE_DEM = 0, 1, 2
#: Pinion-revolution block, indexed by th_p: runout error, derivative, modulation, derivative.
TE_EP, TE_DEP, TE_AP, TE_DAP = 3, 4, 5, 6
#: Gear-revolution block, indexed by th_g: the same for the gear.
TE_EG, TE_DEG, TE_AG, TE_DAG = 7, 8, 9, 10
TE_COLUMNS = 11


@dataclass(frozen=True)
class Iso1328Deviations:
    """ISO 1328-1:1995 (GB/T 10095.1-2008) deviations of one gear at an accuracy grade [µm].

    Attributes:
        f_pt_um: single pitch deviation f_pt.
        f_alpha_um: total profile deviation F_alpha.
        f_p_um: total cumulative pitch deviation F_p (once per revolution: long wave).
        f_i_tooth_um: tooth-to-tooth tangential composite deviation f'i = K (4.3 + f_pt + F_alpha).
        f_i_total_um: total tangential composite deviation F'i = F_p + f'i.
    """

    f_pt_um: float
    f_alpha_um: float
    f_p_um: float
    f_i_tooth_um: float
    f_i_total_um: float


def iso1328_deviations(z: int, module_mm: float, helix_deg: float, eps_gamma: float,
                       grade: int = 5) -> Iso1328Deviations:
    """Tolerance values of ISO 1328-1:1995 annex / GB/T 10095.1 for one gear (unrounded).

    Grade-5 base formulas (d reference diameter, mn normal module, both in mm), scaled by
    2^((grade - 5)/2):
    f_pt = 0.3 (mn + 0.4 sqrt d) + 4, F_alpha = 3.2 sqrt mn + 0.22 sqrt d + 0.7,
    F_p = 0.3 mn + 1.25 sqrt d + 7, f'i = K (4.3 + f_pt + F_alpha) with
    K = 0.2 (eps_gamma + 4)/eps_gamma for eps_gamma < 4 and 0.4 above, F'i = F_p + f'i.

    Args:
        z: number of teeth.
        module_mm: normal module [mm].
        helix_deg: helix angle [deg].
        eps_gamma: total contact ratio of the pair.
        grade: ISO accuracy grade (the split of :func:`te_spectrum` does not depend on it).
    """
    d = z * module_mm / math.cos(math.radians(helix_deg))
    q = 2.0 ** ((grade - 5) / 2.0)
    f_pt = (0.3 * (module_mm + 0.4 * math.sqrt(d)) + 4.0) * q
    f_alpha = (3.2 * math.sqrt(module_mm) + 0.22 * math.sqrt(d) + 0.7) * q
    f_p = (0.3 * module_mm + 1.25 * math.sqrt(d) + 7.0) * q
    k = 0.2 * (eps_gamma + 4.0) / eps_gamma if eps_gamma < 4.0 else 0.4
    f_i = k * (4.3 * q + f_pt + f_alpha)
    return Iso1328Deviations(f_pt, f_alpha, f_p, f_i, f_p + f_i)


@dataclass(frozen=True)
class TeSpectrum:
    """The TE components of one stage (lengths in m along the line of action, angles in rad).

    Attributes:
        literal: eq. 10 as printed (only ``mesh_m[0]``, ``mesh_phase_rad[0]``, ``mean_m``).
        mean_m: mean error em.
        runout_p_m, runout_g_m: once-per-revolution amplitudes of pinion and gear.
        phase_p_rad, phase_g_rad: their phases.
        mesh_m: loaded amplitudes of mesh harmonics 1, 2, 3 (after ``loaded_factor``).
        mesh_unloaded_m: the same before the loaded-TE reduction.
        mesh_phase_rad: phases of the mesh harmonics.
        loaded_factor: (3,) loaded-TE factor L_h applied to each mesh harmonic.
        am_index: modulation depth m of the mesh component by each runout.
        long_wave_share: share of e0 in the once-per-revolution components.
        pinion_share: share of the long-wave part on the pinion.
    """

    literal: bool
    mean_m: float
    runout_p_m: float
    runout_g_m: float
    phase_p_rad: float
    phase_g_rad: float
    mesh_m: tuple[float, float, float]
    mesh_unloaded_m: tuple[float, float, float]
    mesh_phase_rad: tuple[float, float, float]
    loaded_factor: tuple[float, float, float]
    am_index: float
    long_wave_share: float
    pinion_share: float

    @property
    def has_long_wave(self) -> bool:
        """Whether the revolution blocks carry anything (the kernel skips them otherwise)."""
        return self.long_wave_mask != 0

    @property
    def long_wave_mask(self) -> int:
        """Bit mask of the revolution blocks the kernel reads (``kernel_layout.TE_LW_*``)."""
        from ieds_plant import kernel_layout as kl

        mod = bool(self.am_index and any(self.mesh_m))
        return ((kl.TE_LW_PINION if self.runout_p_m else 0)
                | (kl.TE_LW_GEAR if self.runout_g_m else 0)
                | (kl.TE_LW_MODULATION if mod else 0))


def helical_loaded_factor(eps_beta: float, harmonic: int) -> float:
    """|sinc(h eps_beta)|: mesh harmonic h of a face-uniform error averaged over a contact line.

    A helical contact line crosses the face over eps_beta base pitches, so an error that repeats
    every pitch and is the same across the face is averaged over that span (Welbourn; Smith,
    *Gear Noise and Vibration*, ch. 2). Spur gears (eps_beta = 0) keep the full amplitude.
    """
    x = math.pi * harmonic * eps_beta
    return 1.0 if x < 1e-9 else abs(math.sin(x) / x)


def iso_split(st: GearStageParams) -> tuple[float, float]:
    """(long-wave share, pinion share of the long wave) from ISO 1328-1 (see module doc).

    Each gear of the pair carries the budget e0 (F'i is defined per gear, against a master
    gear); its long-wave share is F_p / F'i and the rest, f'i / F'i, is at the mesh order.
    Returns the mean of the two gears' long-wave shares and the pinion's part of the long wave.
    """
    from ieds_plant.gears import mesh_geometry

    eg = mesh_geometry(st).eps_gamma
    dp = iso1328_deviations(st.z_p, st.module_mm, st.helix_deg, eg)
    dg = iso1328_deviations(st.z_g, st.module_mm, st.helix_deg, eg)
    lp, lg = dp.f_p_um / dp.f_i_total_um, dg.f_p_um / dg.f_i_total_um
    return 0.5 * (lp + lg), lp / (lp + lg)


def te_spectrum(st: GearStageParams) -> TeSpectrum:
    """The TE components of a stage from its parameters (the mapping rule of the module doc)."""
    e0 = st.e0_um * 1e-6
    if st.te_model == "literal":
        return TeSpectrum(True, st.em_um * 1e-6, 0.0, 0.0, 0.0, 0.0, (e0, 0.0, 0.0),
                          (e0, 0.0, 0.0), (st.error_phase_rad, 0.0, 0.0), (1.0, 1.0, 1.0),
                          0.0, 0.0, 0.0)
    from ieds_plant.gears import mesh_geometry

    lw_iso, pin_iso = iso_split(st)
    lw = lw_iso if st.te_long_wave_share is None else st.te_long_wave_share
    pin = pin_iso if st.te_pinion_share is None else st.te_pinion_share
    rel = np.array([1.0, st.te_mesh_h2_ratio, st.te_mesh_h3_ratio])
    short = 2.0 * (1.0 - lw) * e0 * rel / rel.sum()
    if st.loaded_te_factor is None:
        eb = mesh_geometry(st).eps_beta
        lf = tuple(helical_loaded_factor(eb, h) for h in (1, 2, 3))
    else:
        lf = (st.loaded_te_factor,) * 3
    mesh = tuple(float(a * f) for a, f in zip(short, lf, strict=True))
    ph = (st.error_phase_rad, st.te_mesh_h2_phase_rad, st.te_mesh_h3_phase_rad)
    return TeSpectrum(False, st.em_um * 1e-6, 2.0 * lw * pin * e0, 2.0 * lw * (1.0 - pin) * e0,
                      st.te_runout_phase_p_rad, st.te_runout_phase_g_rad,
                      mesh, tuple(float(a) for a in short), ph, lf,  # type: ignore[arg-type]
                      st.te_am_index, lw, pin)


def te_table(spec: TeSpectrum, z_p: int, stiffness: np.ndarray, n: int) -> np.ndarray:
    """(n, ``TE_COLUMNS``) table of a stage for the compiled kernel.

    Row j of the mesh block is the mesh phase j/n of one mesh period (z_p th_p / 2pi); row j of
    the revolution blocks is the angle 2 pi j / n of the pinion / gear. Derivatives are with
    respect to the block's own angle (th_p for the mesh and pinion blocks, th_g for the gear).

    Args:
        spec: the stage's TE components.
        z_p: pinion teeth.
        stiffness: mesh stiffness over one mesh period, any number of samples [N/m].
        n: rows.
    """
    ph = np.arange(n) / n
    src = np.arange(stiffness.size + 1) / stiffness.size
    t = np.zeros((n, TE_COLUMNS))
    t[:, TE_K] = np.interp(ph, src, np.append(stiffness, stiffness[0]))
    t[:, TE_EM] = spec.mean_m
    for h, (a, phi) in enumerate(zip(spec.mesh_m, spec.mesh_phase_rad, strict=True), start=1):
        ang = 2.0 * math.pi * h * ph + phi
        t[:, TE_EM] += a * np.sin(ang)
        t[:, TE_DEM] += a * h * z_p * np.cos(ang)
    ang = 2.0 * math.pi * ph
    for (e, de, am, dam), amp, phi in (((TE_EP, TE_DEP, TE_AP, TE_DAP), spec.runout_p_m,
                                        spec.phase_p_rad),
                                       ((TE_EG, TE_DEG, TE_AG, TE_DAG), spec.runout_g_m,
                                        spec.phase_g_rad)):
        t[:, e] = amp * np.sin(ang + phi)
        t[:, de] = amp * np.cos(ang + phi)
        t[:, am] = spec.am_index * np.sin(ang + phi)
        t[:, dam] = spec.am_index * np.cos(ang + phi)
    return np.ascontiguousarray(t)


def te_value(spec: TeSpectrum, z_p: int, th_p: np.ndarray | float,
             th_g: np.ndarray | float) -> np.ndarray:
    """TE [m] at pinion and gear angles, evaluated directly (oracle for tests and plots)."""
    th_p = np.asarray(th_p, dtype=float)
    th_g = np.asarray(th_g, dtype=float)
    em = spec.mean_m + sum(a * np.sin(h * z_p * th_p + phi) for h, (a, phi)
                           in enumerate(zip(spec.mesh_m, spec.mesh_phase_rad, strict=True),
                                        start=1))
    mod = 1.0 + spec.am_index * (np.sin(th_p + spec.phase_p_rad) +
                                 np.sin(th_g + spec.phase_g_rad))
    return np.asarray(em * mod + spec.runout_p_m * np.sin(th_p + spec.phase_p_rad)
                      + spec.runout_g_m * np.sin(th_g + spec.phase_g_rad), dtype=float)

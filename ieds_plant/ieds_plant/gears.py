"""Helical gear mesh: geometry, ISO 6336-1 mesh stiffness and its variation over a mesh period.

Method (documented, not fitted to Table 4):

1. Geometry from Table 3 (z, mn, beta, alpha_n, b; standard teeth x = 0, ha* = 1): transverse
   module mt = mn/cos beta, pitch, base and tip radii, centre distance a = r_p + r_g, transverse
   contact ratio eps_alpha = (sqrt(ra_p² - rb_p²) + sqrt(ra_g² - rb_g²) - a sin alpha_t)/p_bt
   and overlap ratio eps_beta = b sin beta / (pi mn). The geometry always uses radii from the
   tooth data (the printed base radii of the ``paper`` set feed only the dynamics).
2. ISO 6336-1 method B: q' = 0.04723 + 0.15551/zn_p + 0.25791/zn_g (x = 0, zn = z/cos³ beta),
   c' = CM CR CB cos(beta) / q' [N/(mm·µm)], mesh stiffness per face width
   c_gamma_alpha = c' (0.75 eps_alpha + 0.25); mean mesh stiffness km = c_gamma_alpha · b.
3. Time variation: the mesh stiffness is taken proportional to the total length of the contact
   lines in the plane of action (rectangle g_alpha x b, lines inclined at the base helix angle,
   spaced one transverse base pitch), normalised to mean km. For helical gears with large overlap
   this varies by a few per cent; a spur gear (beta = 0) gives the classic single/double-contact
   square wave.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from ieds_plant.params import GearStageParams

#: Samples of the stiffness table over one mesh period.
TABLE_SAMPLES = 256


@dataclass(frozen=True)
class MeshGeometry:
    """Derived geometry of a gear pair (lengths in m, angles in rad)."""

    mt_m: float
    r_p_m: float
    r_g_m: float
    rb_p_m: float
    rb_g_m: float
    ra_p_m: float
    ra_g_m: float
    centre_distance_m: float
    alpha_t_rad: float
    beta_b_rad: float
    p_bt_m: float
    g_alpha_m: float
    eps_alpha: float
    eps_beta: float

    @property
    def eps_gamma(self) -> float:
        """Total contact ratio."""
        return self.eps_alpha + self.eps_beta


@dataclass(frozen=True)
class MeshStiffness:
    """Mesh stiffness of one stage.

    Attributes:
        mean_n_per_m: mean mesh stiffness km along the line of action [N/m].
        c_prime: ISO single-tooth stiffness c' [N/(mm·µm)].
        c_gamma: ISO mesh stiffness per face width [N/(mm·µm)].
        table: stiffness over one mesh period, ``TABLE_SAMPLES`` values [N/m], mean = km.
        geometry: the derived geometry.
    """

    mean_n_per_m: float
    c_prime: float
    c_gamma: float
    table: np.ndarray
    geometry: MeshGeometry

    @property
    def variation_pct(self) -> float:
        """Peak-to-peak variation relative to the mean [%]."""
        return 100.0 * float(np.ptp(self.table)) / self.mean_n_per_m


def mesh_geometry(st: GearStageParams) -> MeshGeometry:
    """Geometry of a standard (x = 0) helical pair from its tooth data."""
    beta = math.radians(st.helix_deg)
    mn = st.module_mm * 1e-3
    mt = mn / math.cos(beta)
    at = st.alpha_t_rad
    r_p, r_g = st.z_p * mt / 2, st.z_g * mt / 2
    rb_p, rb_g = r_p * math.cos(at), r_g * math.cos(at)
    ra_p, ra_g = r_p + st.addendum_coef * mn, r_g + st.addendum_coef * mn
    a = r_p + r_g
    p_bt = math.pi * mt * math.cos(at)
    g_alpha = (math.sqrt(ra_p**2 - rb_p**2) + math.sqrt(ra_g**2 - rb_g**2) - a * math.sin(at))
    beta_b = math.atan(math.tan(beta) * math.cos(at))
    eps_beta = st.face_width_mm * 1e-3 * math.sin(beta) / (math.pi * mn)
    return MeshGeometry(mt, r_p, r_g, rb_p, rb_g, ra_p, ra_g, a, at, beta_b, p_bt, g_alpha,
                        g_alpha / p_bt, eps_beta)


def contact_line_length(geom: MeshGeometry, face_width_m: float,
                        n: int = TABLE_SAMPLES, ny: int = 400) -> np.ndarray:
    """Total contact-line length in the plane of action over one mesh period.

    Args:
        geom: pair geometry.
        face_width_m: face width b [m].
        n: phase samples over one base pitch.
        ny: integration points across the face width.

    Returns:
        Array (n,) of total line length [m] at phases u = k p_bt / n.
    """
    u = np.arange(n) * geom.p_bt_m / n
    y = (np.arange(ny) + 0.5) * face_width_m / ny
    shift = y * math.tan(geom.beta_b_rad)
    k_lo = -int(math.ceil(geom.g_alpha_m / geom.p_bt_m)) - 1
    k_hi = int(math.ceil((geom.g_alpha_m + shift[-1]) / geom.p_bt_m)) + 1
    total = np.zeros(n)
    for k in range(k_lo, k_hi + 1):
        s = u[:, None] + k * geom.p_bt_m - shift[None, :]
        inside = (s >= 0.0) & (s < geom.g_alpha_m)
        total += inside.sum(axis=1)
    # each sample stands for dy / cos(beta_b) of line length
    return total * (face_width_m / ny) / math.cos(geom.beta_b_rad)


def mesh_stiffness(st: GearStageParams) -> MeshStiffness:
    """ISO 6336-1 mean mesh stiffness and its time-varying table for one stage."""
    beta = math.radians(st.helix_deg)
    zn_p, zn_g = st.z_p / math.cos(beta) ** 3, st.z_g / math.cos(beta) ** 3
    q = 0.04723 + 0.15551 / zn_p + 0.25791 / zn_g
    c_prime = st.cm_correction * st.cr_blank * st.cb_rack * math.cos(beta) / q
    geom = mesh_geometry(st)
    c_gamma = c_prime * (0.75 * geom.eps_alpha + 0.25)
    # N/(mm·µm) x mm = N/µm -> N/m
    km = c_gamma * st.face_width_mm * 1e6 * st.stiffness_scale
    if st.time_varying:
        length = contact_line_length(geom, st.face_width_mm * 1e-3)
        table = km * length / length.mean()
    else:
        table = np.full(TABLE_SAMPLES, km)
    return MeshStiffness(km, c_prime, c_gamma, table, geom)


def mesh_damping(st: GearStageParams, km: float, i_p: float, i_g: float) -> float:
    """Mesh damping cg [N·s/m] from the damping ratio and the pair's equivalent mass.

    With torques r F and x = cos(beta) (rp th_p - rg th_g), the relative coordinate
    q = rp th_p - rg th_g sees stiffness km cos(beta) and damping cg cos(beta) on the mass
    me = 1 / (rp²/Ip + rg²/Ig); so cg = 2 zeta sqrt(km me / cos beta).
    """
    rp, rg = st.base_radii_m
    me = 1.0 / (rp**2 / i_p + rg**2 / i_g)
    cb = math.cos(math.radians(st.helix_deg))
    return 2.0 * st.mesh_damping_ratio * math.sqrt(km * me / cb)

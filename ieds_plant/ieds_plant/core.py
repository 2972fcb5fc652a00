"""Compiled (numba) kernels of the plant: the ODE right-hand side and the chunked RK4 integrator.

Everything here works on flat float64 arrays with the named indices below, so a loop period is a
single call into compiled code. The Python-facing API is :mod:`ieds_plant.plant`.

Continuous state ``y`` (RK4): 7 angles, 7 speeds, i_d, i_q.
Discrete state ``z`` (updated at the inverter's sampling instants or once per sub-step): the
current-loop PI integrators, the held dq voltage, the harmonic-frame current filters.

Frame convention (shared with :mod:`ieds_plant.frames` and the controller): a dq vector x_dq
seen in the harmonic frames is x_5 = R(+6 th_e) x_dq and x_7 = R(-6 th_e) x_dq; the dq5 frame
turns at -5 w_e and the dq7 frame at +7 w_e in the stationary frame.
"""
from __future__ import annotations

import math

import numpy as np
from numba import njit

from ieds_plant.kernel_layout import (  # noqa: F401 - the kernels' indices, re-exported
    B_IA,
    B_IB,
    B_IC,
    B_TE,
    B_TSHAFT,
    B_WM,
    I_D,
    I_Q,
    NB,
    NO,
    NP,
    NU,
    NY,
    NZ,
    O_EFF,
    O_HARM,
    O_IABC,
    O_IDQ,
    O_IREF,
    O_POS,
    O_SAT,
    O_THE,
    O_VEL,
    O_WE,
    P_AREA,
    P_B,
    P_BL1,
    P_BL2,
    P_C5,
    P_C7,
    P_CA,
    P_CB1,
    P_CB2,
    P_CCOG,
    P_CD,
    P_CG1,
    P_CG2,
    P_CMID,
    P_CMOT,
    P_COGM,
    P_CW,
    P_DT_GAIN,
    P_DT_IBAND,
    P_ELEC,
    P_FROLL,
    P_G,
    P_GRADE,
    P_HLPF_A,
    P_HLPF_W,
    P_I1,
    P_I2,
    P_I3,
    P_I4,
    P_IM,
    P_IMAX,
    P_IV,
    P_IW,
    P_KA,
    P_KID,
    P_KIQ,
    P_KM1,
    P_KM2,
    P_KMID,
    P_KMOT,
    P_KPD,
    P_KPQ,
    P_KW,
    P_LD,
    P_LQ,
    P_LW1,
    P_LW2,
    P_MASS,
    P_NCOG,
    P_PHI5,
    P_PHI7,
    P_PHICOG,
    P_PN,
    P_PSI5,
    P_PSI7,
    P_PSIF,
    P_R1,
    P_R2,
    P_R3,
    P_R4,
    P_RATIO,
    P_ROAD,
    P_RS,
    P_RTYRE,
    P_S5,
    P_S7,
    P_SCOG,
    P_TCOG,
    P_TMAX,
    P_TS,
    P_VDC,
    P_VEPS,
    P_VMARGIN,
    P_WIND,
    P_Z1,
    P_Z3,
    TE_LW_GEAR,
    TE_LW_MODULATION,
    TE_LW_PINION,
    TH_1,
    TH_2,
    TH_3,
    TH_4,
    TH_M,
    TH_V,
    TH_W,
    U_LOAD,
    U_TREF,
    U_VD5,
    U_VD7,
    U_VQ5,
    U_VQ7,
    W_1,
    W_2,
    W_3,
    W_4,
    W_M,
    W_V,
    W_W,
    Z_H1,
    Z_H_D5,
    Z_H_D7,
    Z_H_Q5,
    Z_H_Q7,
    Z_ID_REF,
    Z_INT_D,
    Z_INT_Q,
    Z_IQ_REF,
    Z_SAT,
    Z_T_SAMPLE,
    Z_TH0,
    Z_TIME,
    Z_U_D,
    Z_U_Q,
)
from ieds_plant.kernel_layout import road_load as _road_load_py

# ---- index names of the flat arrays: ieds_plant.kernel_layout (numba-free) --------

TWO_PI_3 = 2.0 * math.pi / 3.0


def _jit(**kw):
    """njit with the plant's options: cached, no Python division checks, fast math.

    Fast math without the no-NaN/no-inf assumptions, so the finiteness checks stay real.
    """
    return njit(cache=True, fastmath={"nsz", "arcp", "contract", "afn", "reassoc"},
                error_model="numpy", **kw)
SQRT3 = math.sqrt(3.0)


@_jit(inline="always")
def backlash(x: float, b: float) -> float:
    """Dead zone of half-width b: x - b (x > b), 0 (|x| <= b), x + b (x < -b)."""
    if x > b:
        return x - b
    if x < -b:
        return x + b
    return 0.0


@_jit(inline="always")
def _phase(n: int, cycles: float) -> tuple[int, int, float]:
    """Rows and fraction of a periodic table of n rows at ``cycles`` periods (any real)."""
    ph = cycles - math.floor(cycles)
    ph *= n
    k0 = int(ph)
    fr = ph - k0
    if k0 >= n:
        k0 = 0
    k1 = k0 + 1
    if k1 >= n:
        k1 = 0
    return k0, k1, fr


@_jit(inline="always")
def _lerp(table: np.ndarray, j0: int, j1: int, fr: float, col: int) -> float:
    """Column ``col`` of ``table`` between rows j0 and j1 at fraction ``fr``."""
    return table[j0, col] + fr * (table[j1, col] - table[j0, col])


@_jit(inline="always")
def transmission_error(table: np.ndarray, z: float, lw: float, th_p: float, th_g: float,
                       w_p: float, w_g: float) -> tuple[float, float, float]:
    """Mesh stiffness, transmission error and its time derivative of one stage.

    e = e_m(z th_p) (1 + a_p(th_p) + a_g(th_g)) + e_p(th_p) + e_g(th_g), each term read from
    the stage table by periodic linear interpolation (n = 1024: the error of a sine is below
    5e-6 of its amplitude). ``lw`` is a bit mask of the revolution-order content (``TE_LW_*``);
    the blocks it does not name are skipped.

    Returns:
        (k [N/m], e [m], de/dt [m/s]).
    """
    n = table.shape[0]
    rev_p = th_p * (0.5 / math.pi)            # pinion revolutions
    k0, k1, fr = _phase(n, z * rev_p)
    k = _lerp(table, k0, k1, fr, 0)
    em = _lerp(table, k0, k1, fr, 1)
    dem = _lerp(table, k0, k1, fr, 2)
    mask = int(lw)
    if mask == 0:
        return k, em, dem * w_p
    e, edot_p, edot_g = em, dem, 0.0
    # the pinion block (columns 3-6) and the gear block (7-10) the same way, each on its angle
    for col, rev, on in ((3, rev_p, mask & (TE_LW_PINION | TE_LW_MODULATION)),
                         (7, th_g * (0.5 / math.pi), mask & (TE_LW_GEAR | TE_LW_MODULATION))):
        if not on:
            continue
        j0, j1, gr = _phase(n, rev)
        ex = _lerp(table, j0, j1, gr, col)
        dex = _lerp(table, j0, j1, gr, col + 1)
        if mask & TE_LW_MODULATION:
            a = _lerp(table, j0, j1, gr, col + 2)
            ex += em * a
            edot_p += dem * a
            dex += em * _lerp(table, j0, j1, gr, col + 3)
        e += ex
        if col == 3:
            edot_p += dex
        else:
            edot_g += dex
    return k, e, edot_p * w_p + edot_g * w_g


@_jit(inline="always")
def ipow_cs(c: float, s: float, m: int) -> tuple[float, float]:
    """cos(m th), sin(m th) from cos(th), sin(th) by repeated squaring (m >= 1)."""
    rc, rs = 1.0, 0.0
    bc, bs = c, s
    while m > 0:
        if m & 1:
            rc, rs = rc * bc - rs * bs, rc * bs + rs * bc
        bc, bs = bc * bc - bs * bs, 2.0 * bc * bs
        m >>= 1
    return rc, rs


@_jit(inline="always")
def pm_flux_cs(p: np.ndarray, c6: float, s6: float) -> tuple[float, float, float, float]:
    """PM flux in dq and its derivative w.r.t. th_e, given cos/sin(6 th_e).

    Phase-a flux psi_f cos(th) + psi5 cos(5th + phi5) + psi7 cos(7th + phi7); the 5th is a
    negative-sequence, the 7th a positive-sequence set, so in dq both are 6th-order terms:
    psi_d = psi_f + psi5 cos(6th + phi5) + psi7 cos(6th + phi7),
    psi_q = -psi5 sin(6th + phi5) + psi7 sin(6th + phi7).

    Returns:
        (psi_d, psi_q, dpsi_d/dth_e, dpsi_q/dth_e) [Wb, Wb, Wb/rad, Wb/rad].
    """
    # cos/sin(6th + phi) by rotating (c6, s6) by the precomputed phase
    c5 = c6 * p[P_C5] - s6 * p[P_S5]
    s5 = s6 * p[P_C5] + c6 * p[P_S5]
    c7 = c6 * p[P_C7] - s6 * p[P_S7]
    s7 = s6 * p[P_C7] + c6 * p[P_S7]
    psi5, psi7 = p[P_PSI5], p[P_PSI7]
    psd = p[P_PSIF] + psi5 * c5 + psi7 * c7
    psq = -psi5 * s5 + psi7 * s7
    dpsd = -6.0 * psi5 * s5 - 6.0 * psi7 * s7
    dpsq = -6.0 * psi5 * c5 + 6.0 * psi7 * c7
    return psd, psq, dpsd, dpsq


@_jit(inline="always")
def sixth(c: float, s: float) -> tuple[float, float]:
    """cos(6 th), sin(6 th) from cos(th), sin(th) by complex powers (no trig calls)."""
    c2 = c * c - s * s
    s2 = 2.0 * c * s
    c3 = c2 * c - s2 * s
    s3 = c2 * s + s2 * c
    return c3 * c3 - s3 * s3, 2.0 * c3 * s3


@_jit(inline="always")
def torque_cs(p: np.ndarray, i_d: float, i_q: float, c6: float, s6: float,
              th_m: float) -> float:
    """Te [N·m]: reluctance + PM torque incl. flux-harmonic terms (co-energy) + cogging."""
    psd, psq, dpsd, dpsq = pm_flux_cs(p, c6, s6)
    te = 1.5 * p[P_PN] * ((p[P_LD] - p[P_LQ]) * i_d * i_q + psd * i_q - psq * i_d
                          + i_d * dpsd + i_q * dpsq)
    if p[P_TCOG] != 0.0:
        te += p[P_TCOG] * math.sin(p[P_NCOG] * th_m + p[P_PHICOG])
    return te


@_jit(inline="always")
def abc_cs(x_d: float, x_q: float, c: float, s: float) -> tuple[float, float, float]:
    """Inverse Park (amplitude-invariant) given cos/sin(th_e)."""
    h = SQRT3 / 2.0
    xa = x_d * c - x_q * s
    # phase b at th - 2pi/3, phase c at th + 2pi/3
    xb = x_d * (-0.5 * c + h * s) - x_q * (-0.5 * s - h * c)
    xc = x_d * (-0.5 * c - h * s) - x_q * (-0.5 * s + h * c)
    return xa, xb, xc


@_jit()
def dq_to_abc(i_d: float, i_q: float, th_e: float) -> tuple[float, float, float]:
    """Inverse Park (amplitude-invariant)."""
    return abc_cs(i_d, i_q, math.cos(th_e), math.sin(th_e))


@_jit(inline="always")
def dead_time_cs(p: np.ndarray, i_d: float, i_q: float, c: float,
                 s: float) -> tuple[float, float]:
    """Average dead-time voltage error in dq [V].

    Each phase loses Td fsw Vdc volts against the sign of its current, the sign smoothed as
    i / sqrt(i² + band²) so the ODE stays smooth through zero crossings. The square-wave error
    carries the 5th, 7th, 11th, 13th ... harmonics of the fundamental.
    """
    g = p[P_DT_GAIN]
    if g == 0.0:
        return 0.0, 0.0
    ia, ib, ic = abc_cs(i_d, i_q, c, s)
    b2 = p[P_DT_IBAND] * p[P_DT_IBAND]
    va = -g * ia / math.sqrt(ia * ia + b2)
    vb = -g * ib / math.sqrt(ib * ib + b2)
    vc = -g * ic / math.sqrt(ic * ic + b2)
    h = SQRT3 / 2.0
    # Park of the phase errors (the common mode drops out)
    vd = (2.0 / 3.0) * (va * c + vb * (-0.5 * c + h * s) + vc * (-0.5 * c - h * s))
    vq = -(2.0 / 3.0) * (va * s + vb * (-0.5 * s - h * c) + vc * (-0.5 * s + h * c))
    return vd, vq


#: Road-load torque at the wheels (ieds_plant.kernel_layout.road_load), compiled.
road_load = _jit()(_road_load_py)


@_jit(inline="always")
def mesh(k: float, e: float, edot: float, r_p: float, r_g: float, cb: float, bl: float,
         cg: float, th_p: float, th_g: float, w_p: float, w_g: float) -> float:
    """Mesh force F [N] of one pair: k f(x) + cg x'.

    x = cos(beta) (rp th_p - rg th_g) - e, with e and de/dt from :func:`transmission_error`.
    """
    x = cb * (r_p * th_p - r_g * th_g) - e
    fx = backlash(x, bl)
    xd = cb * (r_p * w_p - r_g * w_g) - edot
    return k * fx + cg * xd


@_jit(inline="always")
def cogging(p: np.ndarray, th_m: float, c: float, s: float) -> float:
    """Cogging torque T_cog sin(N th_m + phi) [N·m]; trig-free when N is a multiple of Pn."""
    m = int(p[P_COGM])
    if m > 0:
        cm, sm = ipow_cs(c, s, m)
        return p[P_TCOG] * (sm * p[P_CCOG] + cm * p[P_SCOG])
    return p[P_TCOG] * math.sin(p[P_NCOG] * th_m + p[P_PHICOG])


@_jit(inline="always")
def cos_sin_near(th: float, th0: float, c0: float, s0: float) -> tuple[float, float]:
    """cos/sin(th) from cos/sin(th0) for |th - th0| small (< 0.1 rad: error < 1e-12).

    Within one RK4 step the electrical angle moves by w_e dt (0.03 rad at 3000 rpm), so the
    stages reuse one trig evaluation per step.
    """
    d = th - th0
    d2 = d * d
    cd = 1.0 - d2 * (0.5 - d2 * (1.0 / 24.0 - d2 / 720.0))
    sd = d * (1.0 - d2 * (1.0 / 6.0 - d2 * (1.0 / 120.0 - d2 / 5040.0)))
    return c0 * cd - s0 * sd, s0 * cd + c0 * sd


@_jit()
def rhs(p: np.ndarray, t1: np.ndarray, t2: np.ndarray, y: np.ndarray, u_d: float, u_q: float,
        load_nm: float, dy: np.ndarray, aux: np.ndarray, th0: float = 0.0, c0: float = 1.0,
        s0: float = 0.0) -> None:
    """dy/dt of the continuous state.

    ``aux`` (9,) receives [Te, Ts1, F1, Ts2, F2, Ta, Tl, cos th_e, sin th_e].
    ``th0, c0, s0``: an electrical angle near th_e with its cos/sin (see :func:`cos_sin_near`);
    if th_e is more than 0.1 rad away, cos/sin are computed directly.
    """
    th_m = y[TH_M]
    w_m = y[W_M]
    pn = p[P_PN]
    th_e = pn * th_m
    w_e = pn * w_m
    i_d, i_q = y[I_D], y[I_Q]

    if p[P_ELEC] != 0.0:
        if abs(th_e - th0) < 0.1:
            c, s = cos_sin_near(th_e, th0, c0, s0)
        else:
            c, s = math.cos(th_e), math.sin(th_e)
        c6, s6 = sixth(c, s)
        psd, psq, dpsd, dpsq = pm_flux_cs(p, c6, s6)
        vdt_d, vdt_q = dead_time_cs(p, i_d, i_q, c, s)
        ld, lq = p[P_LD], p[P_LQ]
        # u = R i + L di/dt + w_e dpsi_pm/dth + w_e J (L i + psi_pm)
        dy[I_D] = (u_d + vdt_d - p[P_RS] * i_d - w_e * dpsd + w_e * (lq * i_q + psq)) / ld
        dy[I_Q] = (u_q + vdt_q - p[P_RS] * i_q - w_e * dpsq - w_e * (ld * i_d + psd)) / lq
        te = 1.5 * p[P_PN] * ((ld - lq) * i_d * i_q + psd * i_q - psq * i_d
                              + i_d * dpsd + i_q * dpsq)
        if p[P_TCOG] != 0.0:
            te += cogging(p, th_m, c, s)
        aux[7] = c
        aux[8] = s
    else:
        dy[I_D] = 0.0
        dy[I_Q] = 0.0
        te = 0.0
        aux[7] = math.cos(th_e)
        aux[8] = math.sin(th_e)

    ts1 = p[P_KMOT] * (th_m - y[TH_1]) + p[P_CMOT] * (w_m - y[W_1])
    k1, e1, de1 = transmission_error(t1, p[P_Z1], p[P_LW1], y[TH_1], y[TH_2], y[W_1], y[W_2])
    f1 = mesh(k1, e1, de1, p[P_R1], p[P_R2], p[P_CB1], p[P_BL1], p[P_CG1], y[TH_1], y[TH_2],
              y[W_1], y[W_2])
    ts2 = p[P_KMID] * (y[TH_2] - y[TH_3]) + p[P_CMID] * (y[W_2] - y[W_3])
    k2, e2, de2 = transmission_error(t2, p[P_Z3], p[P_LW2], y[TH_3], y[TH_4], y[W_3], y[W_4])
    f2 = mesh(k2, e2, de2, p[P_R3], p[P_R4], p[P_CB2], p[P_BL2], p[P_CG2], y[TH_3], y[TH_4],
              y[W_3], y[W_4])
    ta = p[P_KA] * (y[TH_4] - y[TH_W]) + p[P_CA] * (y[W_4] - y[W_W])
    tw = p[P_KW] * (y[TH_W] - y[TH_V]) + p[P_CW] * (y[W_W] - y[W_V])
    tl = road_load(p, y[W_V], load_nm)

    for i in range(7):
        dy[i] = y[7 + i]
    dy[W_M] = (te - ts1 - p[P_B] * w_m) / p[P_IM]
    dy[W_1] = (ts1 - p[P_R1] * f1) / p[P_I1]
    dy[W_2] = (p[P_R2] * f1 - ts2) / p[P_I2]
    dy[W_3] = (ts2 - p[P_R3] * f2) / p[P_I3]
    dy[W_4] = (p[P_R4] * f2 - 2.0 * ta) / p[P_I4]
    dy[W_W] = (ta - tw) / p[P_IW]
    dy[W_V] = (2.0 * tw - tl) / p[P_IV]

    aux[0] = te
    aux[1] = ts1
    aux[2] = f1
    aux[3] = ts2
    aux[4] = f2
    aux[5] = ta
    aux[6] = tl


@_jit()
def current_reference(p: np.ndarray, t_ref: float, w_e: float) -> tuple[float, float, float]:
    """MTPA current references for a torque, with flux weakening at the voltage limit.

    Returns:
        (i_d*, i_q*, torque actually requested after the torque/current limits) [A, A, N·m].
    """
    tmax = p[P_TMAX]
    t = min(max(t_ref, -tmax), tmax)
    ld, lq, psf, k = p[P_LD], p[P_LQ], p[P_PSIF], 1.5 * p[P_PN]
    dl = lq - ld
    i_d = 0.0
    i_q = t / (k * psf)
    for _ in range(8):
        i_q = t / (k * (psf - dl * i_d))
        if dl > 0.0:
            i_d = psf / (2.0 * dl) - math.sqrt(psf * psf / (4.0 * dl * dl) + i_q * i_q)
    # flux weakening: keep the steady voltage inside the margin of the hexagon's circle
    vmax = p[P_VMARGIN] * p[P_VDC] / SQRT3
    we = abs(w_e)
    if we > 1.0:
        for _ in range(8):
            ud = p[P_RS] * i_d - w_e * lq * i_q
            uq = p[P_RS] * i_q + w_e * (ld * i_d + psf)
            if ud * ud + uq * uq <= vmax * vmax * 1.0000001:
                break
            lim = (vmax / we) ** 2 - (lq * i_q) ** 2
            if lim < 0.0:
                lim = 0.0
            i_d_fw = (math.sqrt(lim) - psf) / ld
            if i_d_fw < i_d:
                i_d = i_d_fw
            i_q = t / (k * (psf - dl * i_d))
    imax = p[P_IMAX]
    mag = math.sqrt(i_d * i_d + i_q * i_q)
    if mag > imax:
        i_d *= imax / mag
        i_q *= imax / mag
    return i_d, i_q, k * (psf - dl * i_d) * i_q


@_jit()
def inverter_sample(p: np.ndarray, y: np.ndarray, z: np.ndarray, u: np.ndarray) -> None:
    """One current-loop sample: dq PI + decoupling + harmonic voltages, voltage limit, hold."""
    pn = p[P_PN]
    th_e = pn * y[TH_M]
    w_e = pn * y[W_M]
    i_d, i_q = y[I_D], y[I_Q]
    ts = p[P_TS]
    e_d = z[Z_ID_REF] - i_d
    e_q = z[Z_IQ_REF] - i_q
    # decoupling feed-forward of the fundamental
    ff_d = -w_e * p[P_LQ] * i_q
    ff_q = w_e * (p[P_LD] * i_d + p[P_PSIF])
    int_d = z[Z_INT_D] + p[P_KID] * ts * e_d
    int_q = z[Z_INT_Q] + p[P_KIQ] * ts * e_q
    u_d = p[P_KPD] * e_d + int_d + ff_d
    u_q = p[P_KPQ] * e_q + int_q + ff_q
    # harmonic-frame voltages back to dq at the mid-period angle (the voltage is held for Ts)
    th_mid = 6.0 * (th_e + 0.5 * w_e * ts)
    c6, s6 = math.cos(th_mid), math.sin(th_mid)
    # dq = R(-6th) x5 + R(+6th) x7
    u_d += c6 * u[U_VD5] + s6 * u[U_VQ5] + c6 * u[U_VD7] - s6 * u[U_VQ7]
    u_q += -s6 * u[U_VD5] + c6 * u[U_VQ5] + s6 * u[U_VD7] + c6 * u[U_VQ7]
    vlim = p[P_VDC] / SQRT3
    mag = math.sqrt(u_d * u_d + u_q * u_q)
    if mag > vlim:
        sc = vlim / mag
        u_d *= sc
        u_q *= sc
        z[Z_SAT] = 1.0          # saturated: hold the integrators (anti-windup)
    else:
        z[Z_INT_D] = int_d
        z[Z_INT_Q] = int_q
    z[Z_U_D] = u_d
    z[Z_U_Q] = u_q
    # harmonic-frame extraction at the current-loop rate, from the sampled currents:
    # x5 = R(+6th) x_dq, x7 = R(-6th) x_dq, then two cascaded first-order low-pass stages
    # (the fundamental, at 6 w_e in these frames, is attenuated by (f_c / 6 f_e)²)
    c6, s6 = math.cos(6.0 * th_e), math.sin(6.0 * th_e)
    d5 = c6 * i_d - s6 * i_q
    q5 = s6 * i_d + c6 * i_q
    d7 = c6 * i_d + s6 * i_q
    q7 = -s6 * i_d + c6 * i_q
    a = p[P_HLPF_A]
    z[Z_H1] += a * (d5 - z[Z_H1])
    z[Z_H1 + 1] += a * (q5 - z[Z_H1 + 1])
    z[Z_H1 + 2] += a * (d7 - z[Z_H1 + 2])
    z[Z_H1 + 3] += a * (q7 - z[Z_H1 + 3])
    for i in range(4):
        z[Z_H_D5 + i] += a * (z[Z_H1 + i] - z[Z_H_D5 + i])


@_jit()
def advance(p: np.ndarray, t1: np.ndarray, t2: np.ndarray, y: np.ndarray, z: np.ndarray,
            u: np.ndarray, dt: float, n_sub: int, batch: np.ndarray,
            out_aux: np.ndarray, o: np.ndarray) -> bool:
    """Advance one loop period: ``n_sub`` RK4 steps of ``dt`` with the inverter sampling inside.

    Args:
        p: packed parameters (NP,).
        t1, t2: (n, 11) tables of stage 1 and 2 (see :func:`transmission_error`).
        y: continuous state (NY,), updated in place.
        z: discrete state (NZ,), updated in place.
        u: inputs of this period (NU,).
        dt: RK4 step [s].
        n_sub: sub-steps per period.
        batch: (n_sub, NB) output samples at the start of each sub-step.
        out_aux: (7,) torques at the last sample [Te, Ts1, F1, Ts2, F2, Ta, Tl].
        o: (NO,) packed outputs of the period (:func:`pack_output`), written at the end.

    Returns:
        False (and nothing advanced) if an input is not finite; False after the period if the
        state became non-finite; True otherwise.
    """
    for i in range(u.shape[0]):
        if not math.isfinite(u[i]):
            return False
    ny = y.shape[0]
    k1 = np.empty(ny)
    k2 = np.empty(ny)
    k3 = np.empty(ny)
    k4 = np.empty(ny)
    yt = np.empty(ny)
    aux = np.empty(9)
    load = u[U_LOAD]
    i_ref_d, i_ref_q, _ = current_reference(p, u[U_TREF], p[P_PN] * y[W_M])
    z[Z_ID_REF] = i_ref_d
    z[Z_IQ_REF] = i_ref_q
    z[Z_SAT] = 0.0
    for i in range(7):
        z[Z_TH0 + i] = y[i]
    for s in range(n_sub):
        if z[Z_T_SAMPLE] <= 1e-3 * dt:       # an inverter sampling instant
            inverter_sample(p, y, z, u)
            z[Z_T_SAMPLE] += p[P_TS]
        z[Z_T_SAMPLE] -= dt
        ud, uq = z[Z_U_D], z[Z_U_Q]
        th0 = p[P_PN] * y[TH_M]
        c0, s0 = math.cos(th0), math.sin(th0)
        rhs(p, t1, t2, y, ud, uq, load, k1, aux, th0, c0, s0)
        # samples are taken at the start of each sub-step (k1 is the rhs there)
        c, sn = aux[7], aux[8]
        ia, ib, ic = abc_cs(y[I_D], y[I_Q], c, sn)
        batch[s, B_IA] = ia
        batch[s, B_IB] = ib
        batch[s, B_IC] = ic
        batch[s, B_TE] = aux[0]
        batch[s, B_WM] = y[W_M]
        batch[s, B_TSHAFT] = 2.0 * p[P_KA] * (y[TH_4] - y[TH_W])   # elastic, as measured
        if s == n_sub - 1:
            for i in range(7):
                out_aux[i] = aux[i]
        for i in range(ny):
            yt[i] = y[i] + 0.5 * dt * k1[i]
        rhs(p, t1, t2, yt, ud, uq, load, k2, aux, th0, c0, s0)
        for i in range(ny):
            yt[i] = y[i] + 0.5 * dt * k2[i]
        rhs(p, t1, t2, yt, ud, uq, load, k3, aux, th0, c0, s0)
        for i in range(ny):
            yt[i] = y[i] + dt * k3[i]
        rhs(p, t1, t2, yt, ud, uq, load, k4, aux, th0, c0, s0)
        for i in range(ny):
            y[i] += dt * (k1[i] + 2.0 * k2[i] + 2.0 * k3[i] + k4[i]) / 6.0
        z[Z_TIME] += dt
    for i in range(ny):
        if not math.isfinite(y[i]):
            return False
    pack_output(p, y, z, out_aux, n_sub * dt, o)
    return True


# ---- packed output vector o (one copy per period for the Python side) ----------------------


@_jit()
def pack_output(p: np.ndarray, y: np.ndarray, z: np.ndarray, aux: np.ndarray,
                period_s: float, o: np.ndarray) -> None:
    """Fill the output vector as the bench's sensors would report one loop period.

    Speeds are period means (angle difference over the period, as an encoder differenced at the
    loop rate: no aliasing of the kHz mesh vibration into the 1 kHz stream). Shaft torques are
    the elastic (strain-gauge) torques k·twist; mesh torques r·F; Te and Tl as computed.
    """
    for i in range(7):
        o[O_POS + i] = y[i]
        o[O_VEL + i] = (y[i] - z[Z_TH0 + i]) / period_s
    o[O_EFF + 0] = aux[0]
    o[O_EFF + 1] = p[P_KMOT] * (y[TH_M] - y[TH_1])
    o[O_EFF + 2] = p[P_R2] * aux[2]
    o[O_EFF + 3] = p[P_KMID] * (y[TH_2] - y[TH_3])
    o[O_EFF + 4] = p[P_R4] * aux[4]
    o[O_EFF + 5] = 2.0 * p[P_KA] * (y[TH_4] - y[TH_W])
    o[O_EFF + 6] = aux[6]
    o[O_IDQ] = y[I_D]
    o[O_IDQ + 1] = y[I_Q]
    th_e = p[P_PN] * y[TH_M]
    o[O_THE] = th_e
    o[O_WE] = p[P_PN] * o[O_VEL]
    ia, ib, ic = dq_to_abc(y[I_D], y[I_Q], th_e)
    o[O_IABC] = ia
    o[O_IABC + 1] = ib
    o[O_IABC + 2] = ic
    for i in range(4):
        o[O_HARM + i] = z[Z_H_D5 + i]
    o[O_IREF] = z[Z_ID_REF]
    o[O_IREF + 1] = z[Z_IQ_REF]
    o[O_SAT] = z[Z_SAT]

"""The compiled core's flat arrays without the compiler: their index names (state, parameters,
inputs, outputs), :func:`pack_params` (parameters -> the core's array and mesh tables), the
core's :func:`road_load` in plain Python and the steady operating point
(:func:`steady_state_torque`). Numba-free, so the launcher finds the controller's start torque
without loading the compiled core; :mod:`ieds_plant.core` compiles ``road_load`` from this
source and re-exports every index name.
"""
from __future__ import annotations

import math
from collections.abc import Callable

import numpy as np

from ieds_plant.errors import SimulationError
from ieds_plant.gears import mesh_damping, mesh_stiffness
from ieds_plant.params import PlantParams
from ieds_plant.transmission_error import te_spectrum, te_table

#: Rows of the stage tables (one mesh period / one revolution each).
MESH_TABLE_SAMPLES = 1024

# ---- continuous state y -------------------------------------------------------------------
TH_M, TH_1, TH_2, TH_3, TH_4, TH_W, TH_V = range(7)
W_M, W_1, W_2, W_3, W_4, W_W, W_V = range(7, 14)
I_D, I_Q = 14, 15
NY = 16

# ---- discrete state z ----------------------------------------------------------------------
Z_INT_D, Z_INT_Q = 0, 1          # PI integrators [V]
Z_U_D, Z_U_Q = 2, 3              # voltage held over the PWM period [V]
Z_H_D5, Z_H_Q5, Z_H_D7, Z_H_Q7 = 4, 5, 6, 7   # low-pass-filtered harmonic-frame currents [A]
Z_ID_REF, Z_IQ_REF = 8, 9        # current references of this loop period [A]
Z_T_SAMPLE = 10                  # time to the next inverter sample [s]
Z_SAT = 11                       # 1 while the voltage limit was active in this period
Z_TIME = 12                      # plant time [s]
Z_TH0 = 13                       # 7 angles at the start of the period (period-mean speeds)
Z_H1 = 20                        # first stage of the harmonic filters (4 values)
NZ = 24

# ---- packed parameters p -------------------------------------------------------------------
(P_LD, P_LQ, P_PSIF, P_PN, P_RS, P_TMAX, P_IMAX, P_B,
 P_PSI5, P_PHI5, P_PSI7, P_PHI7, P_TCOG, P_NCOG, P_PHICOG,
 P_VDC, P_VMARGIN, P_TS, P_KPD, P_KID, P_KPQ, P_KIQ, P_DT_GAIN, P_DT_IBAND, P_HLPF_W,
 P_IM, P_I1, P_I2, P_I3, P_I4, P_IW, P_IV,
 P_KMOT, P_KMID, P_KA, P_KW, P_CMOT, P_CMID, P_CA, P_CW,
 P_MASS, P_FROLL, P_AREA, P_CD, P_RTYRE, P_GRADE, P_WIND, P_G, P_VEPS,
 P_R1, P_R2, P_CB1, P_Z1, P_LW1, P_BL1, P_CG1,
 P_R3, P_R4, P_CB2, P_Z3, P_LW2, P_BL2, P_CG2,
 P_RATIO, P_ROAD, P_ELEC, P_KM1, P_KM2, P_C5, P_S5, P_C7, P_S7,
 P_COGM, P_CCOG, P_SCOG, P_HLPF_A) = range(76)
NP = 76
# P_LW1/2: bit mask of the stage's revolution-order TE content (0 skips those look-ups):
TE_LW_PINION, TE_LW_GEAR, TE_LW_MODULATION = 1, 2, 4

# ---- stage tables (n, 11): see ieds_plant.transmission_error (TE_* columns) ----------------
# 0-2 over one mesh period (phase z_p th_p): stiffness, mesh-order error e_m, de_m/dth_p;
# 3-6 over one pinion revolution: runout e_p, de_p/dth_p, modulation a_p, da_p/dth_p;
# 7-10 over one gear revolution: e_g, de_g/dth_g, a_g, da_g/dth_g.

# ---- inputs u (per loop period) -----------------------------------------------------------
U_TREF, U_VD5, U_VQ5, U_VD7, U_VQ7, U_LOAD = range(6)
NU = 6

# ---- batch channels (per sub-step) ---------------------------------------------------------
B_IA, B_IB, B_IC, B_TE, B_WM, B_TSHAFT = range(6)
NB = 6


O_POS, O_VEL, O_EFF = 0, 7, 14
O_IDQ, O_THE, O_WE, O_IABC, O_HARM, O_IREF, O_SAT = 21, 23, 24, 25, 28, 32, 34
NO = 35


def road_load(p: np.ndarray, w_v: float, load_nm: float) -> float:
    """Road-load torque at the wheels Tl [N·m] incl. the external load (motor side x ratio)."""
    tl: float = load_nm * p[P_RATIO]
    if p[P_ROAD] != 0.0:
        v = w_v * p[P_RTYRE]                       # m/s
        fr = p[P_MASS] * p[P_G] * p[P_FROLL] * math.cos(p[P_GRADE]) * math.tanh(v / p[P_VEPS])
        fg = p[P_MASS] * p[P_G] * math.sin(p[P_GRADE])
        vrel = v * 3.6 + p[P_WIND]                  # km/h in the paper's aero term
        fa = p[P_CD] * p[P_AREA] * vrel * abs(vrel) / 21.15
        tl += (fr + fg + fa) * p[P_RTYRE]
    return tl


#: :func:`road_load` under a name its callers' ``road_load`` flag does not hide.
_road_load = road_load


def pack_params(params: PlantParams, *, electrical: bool = True,
                road_load: bool = True) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Flatten parameters into the core's array and build the two stage tables.

    Returns:
        (p, table1, table2): p has ``NP`` entries; tables (n, 11) hold the mesh stiffness
        and the transmission error of each stage (:func:`ieds_plant.transmission_error.te_table`).
    """
    m, h, inv, d, v = params.motor, params.harmonics, params.inverter, params.drivetrain, \
        params.vehicle
    s1, s2 = params.stage1, params.stage2
    ms1, ms2 = mesh_stiffness(s1), mesh_stiffness(s2)
    te1, te2 = te_spectrum(s1), te_spectrum(s2)
    r1, r2 = s1.base_radii_m
    r3, r4 = s2.base_radii_m
    p = np.zeros(NP)
    a = 2.0 * math.pi * inv.bandwidth_hz
    vals = {
        P_LD: m.ld_h, P_LQ: m.lq_h, P_PSIF: m.psi_f_wb, P_PN: m.pole_pairs,
        P_RS: m.rs_ohm, P_TMAX: m.torque_max_nm, P_IMAX: m.current_max_a,
        P_B: m.viscous_b_nms,
        P_PSI5: h.psi5_wb, P_PHI5: h.phi5_rad, P_PSI7: h.psi7_wb,
        P_PHI7: h.phi7_rad, P_TCOG: h.cogging_nm, P_NCOG: h.cogging_order,
        P_PHICOG: h.phi_cog_rad,
        P_VDC: inv.v_dc_v, P_VMARGIN: inv.voltage_margin,
        P_TS: 1.0 / inv.f_sample_hz,
        # internal-model PI: the loop L s + R becomes a first-order lag of bandwidth a
        P_KPD: a * m.ld_h, P_KID: a * m.rs_ohm,
        P_KPQ: a * m.lq_h, P_KIQ: a * m.rs_ohm,
        P_DT_GAIN: inv.dead_time_s * inv.f_sample_hz * inv.v_dc_v,
        P_DT_IBAND: inv.dead_time_i_band_a,
        P_HLPF_W: 2.0 * math.pi * inv.harmonic_lpf_hz,
        P_IM: d.i_m, P_I1: d.i_1, P_I2: d.i_2, P_I3: d.i_3, P_I4: d.i_4,
        P_IW: d.i_w, P_IV: d.i_v,
        P_KMOT: d.k_mot, P_KMID: d.k_mid, P_KA: d.k_a, P_KW: d.k_w,
        P_CMOT: d.c_mot, P_CMID: d.c_mid, P_CA: d.c_a, P_CW: d.c_w,
        P_MASS: v.mass_kg, P_FROLL: v.rolling_f, P_AREA: v.frontal_area_m2,
        P_CD: v.drag_cd, P_RTYRE: v.tyre_radius_m, P_GRADE: v.grade_rad,
        P_WIND: v.wind_kmh, P_G: v.g_m_s2, P_VEPS: v.rolling_v_eps_m_s,
        P_R1: r1, P_R2: r2, P_CB1: math.cos(math.radians(s1.helix_deg)),
        P_Z1: s1.z_p, P_LW1: float(te1.long_wave_mask),
        P_BL1: s1.backlash_um * 1e-6,
        P_CG1: mesh_damping(s1, ms1.mean_n_per_m, d.i_1, d.i_2),
        P_R3: r3, P_R4: r4, P_CB2: math.cos(math.radians(s2.helix_deg)),
        P_Z3: s2.z_p, P_LW2: float(te2.long_wave_mask),
        P_BL2: s2.backlash_um * 1e-6,
        P_CG2: mesh_damping(s2, ms2.mean_n_per_m, d.i_3, d.i_4),
        P_RATIO: params.kinematic_ratio, P_ROAD: float(road_load),
        P_ELEC: float(electrical), P_KM1: ms1.mean_n_per_m, P_KM2: ms2.mean_n_per_m,
        P_C5: math.cos(h.phi5_rad), P_S5: math.sin(h.phi5_rad),
        P_C7: math.cos(h.phi7_rad), P_S7: math.sin(h.phi7_rad),
        P_COGM: h.cogging_order // m.pole_pairs if h.cogging_order % m.pole_pairs == 0
        else 0,
        P_CCOG: math.cos(h.phi_cog_rad), P_SCOG: math.sin(h.phi_cog_rad),
        P_HLPF_A: 1.0 - math.exp(-2.0 * math.pi * inv.harmonic_lpf_hz / inv.f_sample_hz),
    }
    for k, val in vals.items():
        p[k] = val
    return (p, te_table(te1, s1.z_p, ms1.table, MESH_TABLE_SAMPLES),
            te_table(te2, s2.z_p, ms2.table, MESH_TABLE_SAMPLES))


def balance(params: PlantParams, p: np.ndarray, omega_m_rad_s: float, load_torque_nm: float,
             road_load_fn: Callable[[np.ndarray, float, float], float]
             ) -> tuple[np.ndarray, tuple[float, float, float, float, float, float]]:
    """The steady operating point's speeds (7,) [rad/s] and torque chain (total wheel torque,
    stage-2 mesh force, intermediate-shaft torque, stage-1 mesh force, motor-shaft torque,
    motor torque) [N·m, N]: the road load at the wheels passed down the gears. ``Plant.reset``
    and :func:`steady_state_torque` both use it with :func:`road_load` in Python (once per
    run), so the launcher's start torque is the plant's bit for bit."""
    s1, s2 = params.stage1, params.stage2
    r1, r2 = s1.base_radii_m
    r3, r4 = s2.base_radii_m
    w = np.empty(7)
    w[0] = w[1] = omega_m_rad_s
    w[2] = w[3] = omega_m_rad_s * r1 / r2
    w[4] = w[5] = w[6] = w[3] * r3 / r4
    t_wheel = road_load_fn(p, float(w[6]), load_torque_nm)  # 2 Tw = 2 Ta = r4 F2 = Tl
    f2 = t_wheel / r4
    ts2 = r3 * f2
    f1 = ts2 / r2
    ts1 = r1 * f1
    t_motor = ts1 + params.motor.viscous_b_nms * omega_m_rad_s
    return w, (t_wheel, f2, ts2, f1, ts1, t_motor)


def steady_state_torque(params: PlantParams, omega_m_rad_s: float, load_torque_nm: float,
                        road_load: bool = True) -> float:
    """The motor torque of the steady operating point that :meth:`Plant.reset` starts from
    [N·m], without compiling the core (the launcher gives it to the controller as its start
    torque: the plant is built only in the plant node).

    Raises:
        SimulationError: a non-finite speed or load.
    """
    for name, val in (("omega_m_rad_s", omega_m_rad_s), ("load_torque_nm", load_torque_nm)):
        if not math.isfinite(val):
            raise SimulationError(f"steady_state_torque: {name} must be finite, got {val!r}")
    p, _, _ = pack_params(params, road_load=road_load)
    return balance(params, p, omega_m_rad_s, load_torque_nm, _road_load)[1][-1]

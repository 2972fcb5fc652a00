"""The IEDS plant: IPMSM + its motor controller (current loop) + 7-DOF drivetrain + road load.

Composed from parts the way a bench is: a motor (dq model with PM-flux harmonics and cogging),
an inverter / current loop (MTPA + flux-weakening references, dq PI with decoupling, voltage
limit, dead time, harmonic-frame extraction and injection), two helical meshes (time-varying
stiffness, mesh error, backlash), shafts, wheels and the vehicle's road load. The numerics live
in :mod:`ieds_plant.core`; this module packs parameters, keeps the state and advances the plant
one loop period per :meth:`Plant.step`, so a ROS node (or the offline runner) can call it each
period.

Example:
    >>> plant = Plant(load_params("paper"))
    >>> plant.reset(omega_m_rad_s=314.16, load_torque_nm=40.0, road_load=False)
    >>> out = plant.step(40.0, np.zeros(4), 40.0)
"""
from __future__ import annotations

import math
from typing import NamedTuple

import numpy as np

from ieds_common.contract import HARMONIC_NAMES, JOINT_NAMES  # noqa: F401 - re-exported
from ieds_plant import core
from ieds_plant.errors import SimulationError
from ieds_plant.kernel_layout import (  # noqa: F401 - pack_params, steady_state_torque re-exported
    MESH_TABLE_SAMPLES,
    balance,
    pack_params,
    steady_state_torque,
)
from ieds_plant.kernel_layout import road_load as road_load_py
from ieds_plant.params import PlantParams
from ieds_plant.transmission_error import TeSpectrum, te_spectrum, te_value


class KernelArrays(NamedTuple):
    """The packed arrays of :mod:`ieds_plant.core` (see :meth:`Plant.kernel`)."""

    p: np.ndarray       # parameter vector (``core.P_*``)
    t1: np.ndarray      # stage-1 mesh table
    t2: np.ndarray      # stage-2 mesh table
    z: np.ndarray       # controller / discrete state (``core.Z_*``)


class PlantOutput:
    """Everything the plant reports at the end of one loop period (SI units), read-only.

    Attributes:
        t_s: plant time at the end of the period [s].
        position: (7,) angles [rad] in ``JOINT_NAMES`` order.
        velocity: (7,) speeds [rad/s], mean over the period (encoder differenced at the loop
            rate, so kHz vibration does not alias into the loop-rate stream).
        effort: (7,) torques [N·m]: Te, motor-shaft kmot·twist, r2 F1, intermediate-shaft
            kmid·twist, r4 F2, half shafts 2 ka·twist (both; elastic = what a strain-gauge
            torque sensor reads), Tl.
        i_dq: (2,) i_d, i_q [A].
        theta_e: electrical angle [rad] (unwrapped).
        omega_e: electrical speed [rad/s].
        i_abc: (3,) phase currents [A].
        harmonic_current: (4,) low-pass-filtered d5, q5, d7, q7 [A].
        current_ref_dq: (2,) current references of the period [A].
        voltage_saturated: the current loop hit the voltage limit in this period.
        batch_dt_s: sample period of the batches [s].
        i_abc_batch: (N, 3) phase currents at every sub-step [A].
        torque_batch: (N, 3) Te [N·m], motor speed [rad/s], half-shaft torque 2 ka·twist [N·m].

    The fields are views of one packed vector (``vector``, ``core.O_*`` layout), built lazily
    so a step costs one copy.
    """

    __slots__ = ("t_s", "vector", "batch", "batch_dt_s")

    def __init__(self, t_s: float, vector: np.ndarray, batch: np.ndarray,
                 batch_dt_s: float) -> None:
        self.t_s = t_s
        self.vector = vector
        self.batch = batch
        self.batch_dt_s = batch_dt_s

    position = property(lambda self: self.vector[core.O_POS:core.O_POS + 7])
    velocity = property(lambda self: self.vector[core.O_VEL:core.O_VEL + 7])
    effort = property(lambda self: self.vector[core.O_EFF:core.O_EFF + 7])
    i_dq = property(lambda self: self.vector[core.O_IDQ:core.O_IDQ + 2])
    theta_e = property(lambda self: float(self.vector[core.O_THE]))
    omega_e = property(lambda self: float(self.vector[core.O_WE]))
    i_abc = property(lambda self: self.vector[core.O_IABC:core.O_IABC + 3])
    harmonic_current = property(lambda self: self.vector[core.O_HARM:core.O_HARM + 4])
    current_ref_dq = property(lambda self: self.vector[core.O_IREF:core.O_IREF + 2])
    voltage_saturated = property(lambda self: bool(self.vector[core.O_SAT]))
    i_abc_batch = property(lambda self: self.batch[:, 0:3])
    torque_batch = property(lambda self: self.batch[:, 3:6])

    def __repr__(self) -> str:
        return (f"PlantOutput(t_s={self.t_s:.6f}, omega_m={self.velocity[0]:.3f} rad/s, "
                f"Te={self.effort[0]:.3f} N·m, half_shaft={self.effort[5]:.3f} N·m)")


def _loaded_pinion_angle(te: TeSpectrum, z_p: int, x_m: float, cos_beta: float, r_p: float,
                         r_g: float, th_g: float) -> float:
    """Pinion angle whose mesh compression is ``x_m`` [m] against the gear at ``th_g`` [rad].

    x = cos b (rp th_p - rg th_g) - e(th_p, th_g): the start state carries the transmission
    error too (a fixed point; e changes by < 1e-4 of itself over one iteration's step).
    """
    th_p = 0.0
    for _ in range(3):
        e = float(te_value(te, z_p, th_p, th_g))
        th_p = ((x_m + e) / cos_beta + r_g * th_g) / r_p
    return th_p


class Plant:
    """The plant, advanced one loop period at a time.

    Args:
        params: validated plant parameters.
        electrical: simulate the motor and inverter (False: mechanics only, Te = 0; used by the
            energy-conservation test).
    """

    def __init__(self, params: PlantParams, *, electrical: bool = True) -> None:
        self.params = params
        self.dt_s = params.solver.dt_s
        self.loop_period_s = params.solver.loop_period_s
        self.n_sub = params.solver.substeps
        self._electrical = electrical
        self._p, self._t1, self._t2 = pack_params(params, electrical=electrical)
        self._te = (te_spectrum(params.stage1), te_spectrum(params.stage2))
        self._y = np.zeros(core.NY)
        self._z = np.zeros(core.NZ)
        self._u = np.zeros(core.NU)
        self._aux = np.zeros(9)
        self._o = np.zeros(core.NO)
        self._batch = np.zeros((self.n_sub, core.NB))
        self._steps = 0
        self.reset()

    # ---- state ------------------------------------------------------------------------------
    @property
    def t_s(self) -> float:
        """Plant time [s]."""
        return self._steps * self.loop_period_s

    @property
    def state(self) -> np.ndarray:
        """Copy of the continuous state (``core.NY``,) in ``core`` index order."""
        return self._y.copy()

    def kernel(self) -> KernelArrays:
        """Copies of the packed arrays the compiled kernel integrates with (parameter vector,
        mesh tables, controller state), for a reference integrator such as the benchmark's."""
        return KernelArrays(self._p.copy(), self._t1.copy(), self._t2.copy(), self._z.copy())

    def set_state(self, y: np.ndarray) -> None:
        """Overwrite the continuous state (tests, replay)."""
        y = np.asarray(y, dtype=float)
        if y.shape != (core.NY,) or not np.all(np.isfinite(y)):
            raise SimulationError(f"state must be {core.NY} finite values, got shape {y.shape}")
        self._y[:] = y

    def reset(self, omega_m_rad_s: float = 0.0, load_torque_nm: float = 0.0,
              road_load: bool = True) -> float:
        """Start from the steady operating point at a motor speed and load.

        Speeds follow the kinematic ratios; shafts and meshes carry the static torque of the
        operating point (deflections, backlash closed on the loaded flank); the current loop
        starts at the MTPA currents of that torque with its integrators pre-loaded.

        Args:
            omega_m_rad_s: motor speed [rad/s].
            load_torque_nm: external (dynamometer) load, motor side [N·m].
            road_load: include the vehicle's road load (False on a dynamometer bench).

        Returns:
            The steady motor torque of the operating point [N·m].
        """
        for name, val in (("omega_m_rad_s", omega_m_rad_s), ("load_torque_nm", load_torque_nm)):
            if not math.isfinite(val):
                raise SimulationError(f"Plant.reset: {name} must be finite, got {val!r}")
        self._p[core.P_ROAD] = float(road_load)
        p = self._p
        s1, s2 = self.params.stage1, self.params.stage2
        r1, r2 = s1.base_radii_m
        r3, r4 = s2.base_radii_m
        w, (t_wheel, f2, ts2, f1, ts1, t_motor) = balance(
            self.params, p, omega_m_rad_s, load_torque_nm, road_load_py)
        y = np.zeros(core.NY)
        y[7:14] = w
        ta, tw = t_wheel / 2, t_wheel / 2
        # shaft twists, then mesh compressions x = F/k +- b; angles from the wheel upwards
        d = self.params.drivetrain
        y[core.TH_V] = 0.0
        y[core.TH_W] = tw / d.k_w
        y[core.TH_4] = y[core.TH_W] + ta / d.k_a
        te1, te2 = self._te
        x2 = f2 / p[core.P_KM2] + math.copysign(p[core.P_BL2], f2) if f2 != 0 else 0.0
        y[core.TH_3] = _loaded_pinion_angle(te2, s2.z_p, x2, p[core.P_CB2], r3, r4, y[core.TH_4])
        y[core.TH_2] = y[core.TH_3] + ts2 / d.k_mid
        x1 = f1 / p[core.P_KM1] + math.copysign(p[core.P_BL1], f1) if f1 != 0 else 0.0
        y[core.TH_1] = _loaded_pinion_angle(te1, s1.z_p, x1, p[core.P_CB1], r1, r2, y[core.TH_2])
        y[core.TH_M] = y[core.TH_1] + ts1 / d.k_mot
        z = np.zeros(core.NZ)
        if self._electrical:
            w_e = self.params.motor.pole_pairs * omega_m_rad_s
            i_d, i_q, _ = core.current_reference(p, t_motor, w_e)
            y[core.I_D], y[core.I_Q] = i_d, i_q
            z[core.Z_ID_REF], z[core.Z_IQ_REF] = i_d, i_q
            m = self.params.motor
            # integrators hold the resistive drop: u = R i + decoupling terms
            z[core.Z_INT_D] = m.rs_ohm * i_d
            z[core.Z_INT_Q] = m.rs_ohm * i_q
            z[core.Z_U_D] = m.rs_ohm * i_d - w_e * m.lq_h * i_q
            z[core.Z_U_Q] = m.rs_ohm * i_q + w_e * (m.ld_h * i_d + m.psi_f_wb)
            # harmonic filters start at the DC value of the fundamental seen in those frames: 0
        self._y[:] = y
        self._z[:] = z
        self._steps = 0
        for i in range(7):
            self._z[core.Z_TH0 + i] = y[i]      # so the period-mean speeds read the reset speed
        self._aux[:] = 0.0
        self._aux[0] = t_motor
        core.pack_output(self._p, self._y, self._z, self._aux, self.loop_period_s, self._o)
        for i in range(7):
            self._o[core.O_VEL + i] = w[i]
        return t_motor

    # ---- stepping ---------------------------------------------------------------------------
    def step(self, torque_ref_nm: float, harmonic_v: np.ndarray | None = None,
             load_torque_nm: float = 0.0) -> PlantOutput:
        """Advance one loop period.

        Args:
            torque_ref_nm: torque reference to the motor controller [N·m].
            harmonic_v: (4,) harmonic-frame voltage commands d5, q5, d7, q7 [V] (DC).
            load_torque_nm: external load torque, motor side [N·m].

        Raises:
            SimulationError: a non-finite input (named, with its value) or a diverged state.
        """
        if not self._advance(torque_ref_nm, harmonic_v, load_torque_nm, self._batch, self._o):
            self._fail(torque_ref_nm, harmonic_v, load_torque_nm)
        return self._output()

    def step_into(self, torque_ref_nm: float, harmonic_v, load_torque_nm: float,
                  vector_out: np.ndarray, batch_out: np.ndarray) -> None:
        """:meth:`step` writing straight into caller arrays (no copies; offline runners).

        Args:
            torque_ref_nm, harmonic_v, load_torque_nm: as :meth:`step`.
            vector_out: (``core.NO``,) packed output (``core.O_*`` layout).
            batch_out: (n_sub, ``core.NB``) C-contiguous full-rate samples of the period.
        """
        if not self._advance(torque_ref_nm, harmonic_v, load_torque_nm, batch_out, vector_out):
            self._fail(torque_ref_nm, harmonic_v, load_torque_nm)

    def _advance(self, torque_ref_nm: float, harmonic_v, load_torque_nm: float,
                 batch: np.ndarray, vector: np.ndarray) -> bool:
        u = self._u
        u[core.U_TREF] = torque_ref_nm
        u[core.U_LOAD] = load_torque_nm
        if harmonic_v is None:
            u[core.U_VD5] = u[core.U_VQ5] = u[core.U_VD7] = u[core.U_VQ7] = 0.0
        else:
            u[core.U_VD5:core.U_VQ7 + 1] = harmonic_v
        ok = core.advance(self._p, self._t1, self._t2, self._y, self._z, u, self.dt_s,
                          self.n_sub, batch, self._aux, vector)
        if ok:
            self._steps += 1
        return ok

    def _fail(self, torque_ref_nm: float, harmonic_v, load_torque_nm: float) -> None:
        """Raise the right error after :meth:`_advance` refused or diverged."""
        if not np.all(np.isfinite(self._u)):
            raise SimulationError(
                f"Plant.step: inputs must be finite: torque_ref_nm = {torque_ref_nm!r}, "
                f"harmonic_v = {harmonic_v!r}, load_torque_nm = {load_torque_nm!r}")
        self._steps += 1
        raise SimulationError(f"plant state diverged at t = {self.t_s:.6f} s "
                              f"(dt_s = {self.dt_s}); reduce solver.dt_s")

    def output(self) -> PlantOutput:
        """The latest output (after :meth:`reset`: the operating point, no batch yet)."""
        return self._output()

    def _output(self) -> PlantOutput:
        return PlantOutput(self.t_s, self._o.copy(), self._batch.copy(), self.dt_s)

    def energy_j(self) -> float:
        """Mechanical energy [J]: kinetic + shafts + meshes (mean stiffness, no backlash/error).

        Conserved by the undamped, unforced mechanics with constant mesh stiffness, no mesh
        error and no backlash (the energy-conservation test).
        """
        y, p, d = self._y, self._p, self.params.drivetrain
        inert = np.array([d.i_m, d.i_1, d.i_2, d.i_3, d.i_4, 2 * d.i_w, d.i_v])
        ke = 0.5 * float(np.sum(inert * y[7:14] ** 2))
        pe = 0.5 * d.k_mot * (y[0] - y[1]) ** 2 + 0.5 * d.k_mid * (y[2] - y[3]) ** 2
        pe += 0.5 * 2 * d.k_a * (y[4] - y[5]) ** 2 + 0.5 * 2 * d.k_w * (y[5] - y[6]) ** 2
        # mesh: torque r F with x = cb (rp th_p - rg th_g) -> potential k cb (rp th_p - rg th_g)²/2
        q1 = p[core.P_R1] * y[1] - p[core.P_R2] * y[2]
        q2 = p[core.P_R3] * y[3] - p[core.P_R4] * y[4]
        pe += 0.5 * p[core.P_KM1] * p[core.P_CB1] * q1**2
        pe += 0.5 * p[core.P_KM2] * p[core.P_CB2] * q2**2
        return ke + pe

"""Frequency-domain analysis of the PD loop on the linearised 7-DOF drivetrain.

ROS-free (numpy/scipy). The plant is linearised at mean mesh stiffness without backlash:

    M θ'' + C θ' + K θ = b_T Te + Σ_i g_i (km_i e_i + cg_i e_i')

with ``M, K`` as :mod:`ieds_plant.analysis.modal` (shafts ``kmot, kmid, 2 ka, 2 kw``, meshes
``km cos β g gᵀ``, ``g = ∂(rp θp - rg θg)/∂θ``), ``C`` assembled the same way from
``c_mot, c_mid, 2 c_a, 2 c_w``, the mesh damping ``cg cos β g gᵀ``
(:func:`ieds_plant.gears.mesh_damping`) and the motor's viscous ``b``. The transmission error
``e_i`` of a stage is a displacement along the line of action (the mesh force is
``F = km (cos β q - e) + cg (cos β q' - e')``, so it enters as the generalised force
``g (km + s cg) e``). Outputs: half-shaft torque ``2 ka (θ4 - θw)`` (both shafts, elastic, as
the plant reports it), motor speed, wheel speed and the PD's measured speed
``wv = vw ωw + (1 - vw) ωv``, ``vw = 2 Iw/(2 Iw + Iv)`` (:mod:`ieds_controller.pdhci`).

The sampled loop is modelled as :func:`ieds_controller.simulate.run_scenario` runs it: the
controller reads the period-mean speeds of the previous period, its torque command is held
(ZOH) over the next period and reaches Te through the current loop, a first-order lag at
``params.inverter.bandwidth_hz``. The plant from the held command to the period-mean ``wv`` is
discretised exactly (ZOH, lag included), so aliasing of the mesh modes is in the loop gain. The
controller's feedback path is ``K(z) = Gain (Kp A(z) + Kd J(z)) N(z)`` (A, J: the acceleration/
jerk estimator, N: the optional order notch on the measured speed, centred at
``motor_rpm``; the order of the linear factors does not matter), ``T_ref = T_target - K wv``.
The derivative filter of the PD acts on T_target only, and the speed loop (1 Hz, rigid-body
feedback) is not modelled: T_target is held constant, so neither is in the wv -> Te path.

The response of a continuous output ``y`` to a TE tone at ``ω`` (its component at ``ω``) is

    y/e = G_ye - G_yT Lag H0 K(z) H0 G_ve / (1 + L(z)),   L = K P_d,   z = e^{jωT},

``H0 = (1 - e^{-jωT})/(jωT)`` (ZOH and period mean alike), ``P_d`` the exact discrete plant.
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import scipy.linalg

from ieds_controller.controller_config import ControllerConfig
from ieds_controller.pdhci import PdHciController
from ieds_controller.synthesis import loop_margins
from ieds_plant.analysis.modal import N_DOF, Dof, mass_matrix, mean_mesh_stiffness_n_per_m
from ieds_plant.gears import mesh_damping
from ieds_plant.params import PlantParams

__all__ = ["INPUTS", "MOTOR_RPM", "OUTPUTS", "LinearDrivetrain", "LoopMargins", "Sensitivity",
           "controller_response", "discrete_plant", "linear_drivetrain", "margins",
           "measured_speed_weight", "open_loop", "plot_loop", "resonances_hz",
           "rotation_lines_hz", "sensitivity"]

#: Inputs of :class:`LinearDrivetrain`, in order: Te [N·m], TE of stage 1 and 2 [m].
INPUTS: tuple[str, ...] = ("torque", "stage1", "stage2")
#: Outputs, in order: half-shaft torque [N·m], motor, wheel and measured speed wv [rad/s].
OUTPUTS: tuple[str, ...] = ("half_shaft_torque", "motor_speed", "wheel_speed", "measured_speed")
#: Default operating point of the notch centre and the 1x rotation lines [rpm].
MOTOR_RPM = 3000.0
_RPM_PER_RAD_S = 60.0 / (2.0 * math.pi)
_PER_UM = 1e-6


@dataclass(frozen=True)
class LinearDrivetrain:
    """The linearised, damped 7-DOF drivetrain (DOFs in :class:`ieds_plant.analysis.modal.Dof`).

    Attributes:
        mass: inertia matrix, shape (7, 7) [kg·m²].
        damping: damping matrix, shape (7, 7) [N·m·s/rad].
        stiffness: stiffness matrix, shape (7, 7) [N·m/rad].
        b_torque: generalised force per motor torque, shape (7,) [-].
        b_te: generalised force per TE of (stage1, stage2), shape (7, 2) [N·m/m].
        b_te_rate: generalised force per TE rate, shape (7, 2) [N·m·s/m].
        c_pos: outputs (:data:`OUTPUTS`) from the angles, shape (4, 7) [N·m/rad or 0].
        c_vel: outputs from the speeds, shape (4, 7) [-].
    """

    mass: np.ndarray
    damping: np.ndarray
    stiffness: np.ndarray
    b_torque: np.ndarray
    b_te: np.ndarray
    b_te_rate: np.ndarray
    c_pos: np.ndarray
    c_vel: np.ndarray

    def state_space(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Continuous state space with the state ``(θ, ω)``.

        Returns:
            ``(a (14, 14), b (14, 5), c (4, 14))``; inputs ``(Te, e1, e2, e1', e2')``
            [N·m, m, m, m/s, m/s], outputs :data:`OUTPUTS`.
        """
        n = N_DOF
        minv = np.linalg.inv(self.mass)
        a = np.zeros((2 * n, 2 * n))
        a[:n, n:] = np.eye(n)
        a[n:, :n] = -minv @ self.stiffness
        a[n:, n:] = -minv @ self.damping
        b = np.zeros((2 * n, 5))
        b[n:, 0] = minv @ self.b_torque
        b[n:, 1:3] = minv @ self.b_te
        b[n:, 3:5] = minv @ self.b_te_rate
        return a, b, np.hstack([self.c_pos, self.c_vel])

    def frequency_response(self, f_hz: np.ndarray | float) -> np.ndarray:
        """Continuous frequency response.

        Args:
            f_hz: frequencies, shape (n,) or scalar [Hz].

        Returns:
            Complex array (n, 4, 3): :data:`OUTPUTS` per :data:`INPUTS` [N·m or rad/s per N·m
            or per m].
        """
        s = 2j * math.pi * np.atleast_1d(np.asarray(f_hz, dtype=float))
        dyn = (s[:, None, None] ** 2 * self.mass + s[:, None, None] * self.damping
               + self.stiffness)
        rhs = np.empty((s.size, N_DOF, 3), dtype=complex)
        rhs[:, :, 0] = self.b_torque
        rhs[:, :, 1:] = self.b_te + s[:, None, None] * self.b_te_rate
        theta = np.linalg.solve(dyn, rhs)
        out: np.ndarray = (self.c_pos + s[:, None, None] * self.c_vel) @ theta
        return out


def _spring(a: Dof, b: Dof, ka: float = 1.0, kb: float = -1.0) -> np.ndarray:
    g = np.zeros(N_DOF)
    g[a], g[b] = ka, kb
    return g


def measured_speed_weight(params: PlantParams) -> float:
    """Wheel share ``vw = 2 Iw/(2 Iw + Iv)`` of the PD's measured speed wv [-]."""
    d = params.drivetrain
    return 2.0 * d.i_w / (2.0 * d.i_w + d.i_v)


def linear_drivetrain(params: PlantParams, *, damped: bool = True) -> LinearDrivetrain:
    """Assemble the linearised drivetrain (module docstring).

    Args:
        params: plant parameters.
        damped: ``False`` drops every damping (shafts, meshes, motor viscous) -- the undamped
            model of :mod:`ieds_plant.analysis.modal`.

    Returns:
        The :class:`LinearDrivetrain`.
    """
    d = params.drivetrain
    s1, s2 = params.stage1, params.stage2
    km = mean_mesh_stiffness_n_per_m(params)
    cg = (mesh_damping(s1, km[0], d.i_1, d.i_2), mesh_damping(s2, km[1], d.i_3, d.i_4))
    shafts = ((Dof.MOTOR, Dof.STAGE1_PINION, d.k_mot, d.c_mot),
              (Dof.STAGE1_GEAR, Dof.STAGE2_PINION, d.k_mid, d.c_mid),
              (Dof.STAGE2_GEAR, Dof.WHEEL, 2.0 * d.k_a, 2.0 * d.c_a),
              (Dof.WHEEL, Dof.VEHICLE, 2.0 * d.k_w, 2.0 * d.c_w))
    k = np.zeros((N_DOF, N_DOF))
    c = np.zeros((N_DOF, N_DOF))
    for a, b, ks, cs in shafts:
        g = _spring(a, b)
        k += ks * np.outer(g, g)
        c += cs * np.outer(g, g)
    b_te = np.zeros((N_DOF, 2))
    b_rate = np.zeros((N_DOF, 2))
    for i, (st, p, gr) in enumerate(((s1, Dof.STAGE1_PINION, Dof.STAGE1_GEAR),
                                     (s2, Dof.STAGE2_PINION, Dof.STAGE2_GEAR))):
        rp, rg = st.base_radii_m
        g = _spring(p, gr, rp, -rg)
        cb = math.cos(math.radians(st.helix_deg))
        k += km[i] * cb * np.outer(g, g)
        c += cg[i] * cb * np.outer(g, g)
        b_te[:, i] = km[i] * g
        b_rate[:, i] = cg[i] * g
    c[Dof.MOTOR, Dof.MOTOR] += params.motor.viscous_b_nms
    if not damped:
        c[:] = 0.0
        b_rate[:] = 0.0
    b_t = np.zeros(N_DOF)
    b_t[Dof.MOTOR] = 1.0
    c_pos = np.zeros((4, N_DOF))
    c_pos[0] = 2.0 * d.k_a * _spring(Dof.STAGE2_GEAR, Dof.WHEEL)
    c_vel = np.zeros((4, N_DOF))
    c_vel[1, Dof.MOTOR] = 1.0
    c_vel[2, Dof.WHEEL] = 1.0
    vw = measured_speed_weight(params)
    c_vel[3, Dof.WHEEL], c_vel[3, Dof.VEHICLE] = vw, 1.0 - vw
    return LinearDrivetrain(mass=mass_matrix(params), damping=c, stiffness=k, b_torque=b_t,
                            b_te=b_te, b_te_rate=b_rate, c_pos=c_pos, c_vel=c_vel)


def resonances_hz(model: LinearDrivetrain) -> np.ndarray:
    """Damped natural frequencies |Im λ|/2π of the non-rigid modes, ascending, (6,) [Hz]."""
    a, _, _ = model.state_space()
    lam = np.linalg.eigvals(a)
    return np.asarray(np.sort(np.abs(lam.imag[lam.imag > 1e-6])) / (2.0 * math.pi))


def rotation_lines_hz(params: PlantParams, motor_rpm: float = MOTOR_RPM) -> dict[str, float]:
    """Once-per-revolution frequencies of the motor/pinion 1, intermediate and output shafts.

    Args:
        params: plant parameters (base radii).
        motor_rpm: motor speed [rpm].

    Returns:
        ``{"pinion1", "intermediate", "output"}`` [Hz] (50, 16.25, 5.3 Hz at 3000 rpm).
    """
    r1, r2 = params.stage1.base_radii_m
    r3, r4 = params.stage2.base_radii_m
    f1 = motor_rpm / 60.0
    return {"pinion1": f1, "intermediate": f1 * r1 / r2, "output": f1 * r1 / r2 * r3 / r4}


# ---- the sampled loop -------------------------------------------------------------------------
def _pd_active(config: ControllerConfig) -> bool:
    return config.mode in ("pd", "pd-hci")


def _hold(f_hz: np.ndarray, dt: float) -> np.ndarray:
    """``(1 - e^{-jωT})/(jωT)``: ZOH and period-mean factor, shape like f_hz [-]."""
    x = 2j * math.pi * np.asarray(f_hz, dtype=float) * dt
    return np.where(x == 0, 1.0 + 0j, -np.expm1(-x) / np.where(x == 0, 1.0, x))


def controller_response(params: PlantParams, config: ControllerConfig, f_hz: np.ndarray, *,
                        motor_rpm: float = MOTOR_RPM) -> np.ndarray:
    """Feedback path ``K(e^{jωT}) = -∂T_ref/∂wv`` of the discrete PD (zero without PD).

    Args:
        params: plant parameters (the gains are synthesised from them).
        config: controller configuration (mode, ``pd.variant``, filters).
        f_hz: frequencies, shape (n,) [Hz].
        motor_rpm: motor speed setting the order notch's centre [rpm].

    Returns:
        Complex array (n,) [N·m per rad/s].
    """
    f = np.atleast_1d(np.asarray(f_hz, dtype=float))
    if not _pd_active(config):
        return np.zeros(f.shape, dtype=complex)
    pd = PdHciController(params, config.mode, config.loop_period_s, config=config).pd
    g = pd.gains
    w_m = motor_rpm / _RPM_PER_RAD_S
    out = np.empty(f.shape, dtype=complex)
    for i, fi in enumerate(f):
        acc, jerk = pd.accel.frequency_response(float(fi))
        k = g.gain * (g.kp * acc + g.kd * jerk)
        if pd.notch is not None:
            k *= pd.notch.frequency_response(float(fi), w_m)
        out[i] = k
    return out


def discrete_plant(params: PlantParams, dt: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Exact ZOH discretisation of the drivetrain plus the current-loop lag.

    Continuous state ``(θ, ω, Te)`` (15), ``Te' = a (T_ref - Te)``, ``a = 2π bandwidth_hz``.

    Args:
        params: plant parameters.
        dt: loop period T [s].

    Returns:
        ``(ad (15, 15), bd (15,), c_theta (4, 15))``: ``x[k+1] = ad x[k] + bd u[k]`` with
        ``u[k]`` the T_ref held over ``[t_k, t_{k+1}]`` [N·m]; the period mean of the speed
        outputs (:data:`OUTPUTS`, rows 1-3) over ``[t_{k-1}, t_k]`` is
        ``c_theta (x[k] - x[k-1])/T`` (row 0 unused).
    """
    a0, b0, c0 = linear_drivetrain(params).state_space()
    n = a0.shape[0]
    wl = 2.0 * math.pi * params.inverter.bandwidth_hz
    big = np.zeros((n + 2, n + 2))          # (θ, ω, Te, held T_ref)
    big[:n, :n] = a0
    big[:n, n] = b0[:, 0]
    big[n, n] = -wl
    big[n, n + 1] = wl
    e = scipy.linalg.expm(big * dt)
    c_theta = np.zeros((4, n + 1))
    c_theta[1:, :N_DOF] = c0[1:, N_DOF:]    # speed rows act on the angles
    return e[:n + 1, :n + 1], e[:n + 1, n + 1], c_theta


def _discrete_wv(params: PlantParams, dt: float, f_hz: np.ndarray) -> np.ndarray:
    """``P_d(e^{jωT})``: held T_ref -> period-mean wv, shape (n,) [rad/s per N·m]."""
    ad, bd, c_th = discrete_plant(params, dt)
    z = np.exp(2j * math.pi * f_hz * dt)
    n = ad.shape[0]
    x = np.linalg.solve(z[:, None, None] * np.eye(n) - ad, np.broadcast_to(bd, (z.size, n))
                        [..., None].astype(complex))[..., 0]
    out: np.ndarray = (1.0 - 1.0 / z) / dt * (x @ c_th[3])
    return out


def open_loop(params: PlantParams, config: ControllerConfig, f_hz: np.ndarray | float, *,
              motor_rpm: float = MOTOR_RPM) -> np.ndarray:
    """Loop gain ``L = K P_d`` broken at the torque command (the same scalar as at Te).

    Negative-feedback convention: the closed loop is ``1/(1 + L)``.

    Args:
        params: plant parameters.
        config: controller configuration.
        f_hz: frequencies, shape (n,) or scalar, below the Nyquist frequency [Hz].
        motor_rpm: notch centre [rpm].

    Returns:
        Complex array (n,) [-] (zero without PD).
    """
    f = np.atleast_1d(np.asarray(f_hz, dtype=float))
    k = controller_response(params, config, f, motor_rpm=motor_rpm)
    out: np.ndarray = k * _discrete_wv(params, config.loop_period_s, f)
    return out


@dataclass(frozen=True)
class LoopMargins:
    """Stability margins of the PD loop.

    Attributes:
        gain_margin_db: smallest gain increase to a -180 deg crossing above a crossover [dB].
        phase_margin_deg: smallest phase margin over the downward gain crossovers [deg].
        delay_margin_ms: smallest extra delay that uses up a crossover's margin, PM/ωc [ms].
        crossover_hz: the crossover with the smallest phase margin [Hz].
        crossovers_hz: every downward gain crossover |L| = 1, ascending [Hz].
        modulus_margin: ``min |1 + L|``, the Nyquist curve's distance to -1 [-].
    """

    gain_margin_db: float
    phase_margin_deg: float
    delay_margin_ms: float
    crossover_hz: float
    crossovers_hz: tuple[float, ...]
    modulus_margin: float


def margins(params: PlantParams, config: ControllerConfig, *, motor_rpm: float = MOTOR_RPM,
            f_lo_hz: float = 0.1, n: int = 3000) -> LoopMargins:
    """Gain, phase and delay margin of :func:`open_loop` (via ``synthesis.loop_margins``).

    ``|L| < 1`` at low frequency (the loop is a band-limited damper) and ``|L|`` may cross 1
    several times (the 2nd mode, ~40 Hz, lifts it again), so
    :func:`ieds_controller.synthesis.loop_margins` is called once per band where ``|L| > 1``,
    from the band's start: its first downward crossing is that band's crossover. The smallest
    margins over the bands are kept. Upward crossings (phase ~ +70 deg here) are not limiting.

    Args:
        params: plant parameters.
        config: controller configuration (PD active).
        motor_rpm: notch centre [rpm].
        f_lo_hz: lowest frequency considered [Hz].
        n: grid points of the band search and of each ``loop_margins`` call (log-spaced up
            to Nyquist).

    Returns:
        The :class:`LoopMargins`.

    Raises:
        ValueError: the PD is not active, or ``|L|`` never crosses 1.
    """
    if not _pd_active(config):
        raise ValueError(f"margins need an active PD (mode pd or pd-hci), got {config.mode!r}")
    f_hi = 0.4999 / config.loop_period_s
    f = np.logspace(math.log10(f_lo_hz), math.log10(f_hi), n)
    lf = open_loop(params, config, f, motor_rpm=motor_rpm)
    mag = np.abs(lf)
    up = np.nonzero((mag[:-1] <= 1.0) & (mag[1:] > 1.0))[0]
    starts = ([float(f[0])] if mag[0] > 1.0 else []) + [float(f[i + 1]) for i in up]
    if not starts or not np.any((mag[:-1] > 1.0) & (mag[1:] <= 1.0)):
        raise ValueError("the loop gain never crosses 1 going down: no crossover")

    def loop(w: np.ndarray) -> np.ndarray:
        return open_loop(params, config, np.asarray(w) / (2 * math.pi), motor_rpm=motor_rpm)

    bands = [loop_margins(loop, 2 * math.pi * f0, 2 * math.pi * f_hi, n=n) for f0 in starts]
    worst = min(bands, key=lambda r: r["phase_margin_deg"])
    return LoopMargins(
        gain_margin_db=float(min(r["gain_margin_db"] for r in bands)),
        phase_margin_deg=float(worst["phase_margin_deg"]),
        delay_margin_ms=1e3 * min(math.radians(r["phase_margin_deg"]) / r["crossover_rad_s"]
                                  for r in bands),
        crossover_hz=float(worst["crossover_rad_s"] / (2 * math.pi)),
        crossovers_hz=tuple(sorted(float(r["crossover_rad_s"] / (2 * math.pi)) for r in bands)),
        modulus_margin=float(np.min(np.abs(1.0 + lf))))


@dataclass(frozen=True)
class Sensitivity:
    """Response of the half-shaft torque and the motor speed to one stage's TE.

    Attributes:
        f_hz: frequencies, shape (n,) [Hz].
        torque_open: half-shaft torque without feedback, shape (n,) [N·m/µm].
        torque_closed: with the configured controller, shape (n,) [N·m/µm].
        speed_open: motor speed without feedback, shape (n,) [rpm/µm].
        speed_closed: with the controller, shape (n,) [rpm/µm].
        loop: open loop L, shape (n,) [-].
    """

    f_hz: np.ndarray
    torque_open: np.ndarray
    torque_closed: np.ndarray
    speed_open: np.ndarray
    speed_closed: np.ndarray
    loop: np.ndarray


def sensitivity(params: PlantParams, config: ControllerConfig, f_hz: np.ndarray | float,
                source: str, *, motor_rpm: float = MOTOR_RPM) -> Sensitivity:
    """Closed-loop response from a TE source to half-shaft torque and motor speed.

    Args:
        params: plant parameters.
        config: controller configuration (``mode`` none/hci: no feedback, closed = open).
        f_hz: frequencies, shape (n,) or scalar, below Nyquist [Hz].
        source: ``"stage1"`` or ``"stage2"`` (TE along that stage's line of action).
        motor_rpm: notch centre [rpm].

    Returns:
        The :class:`Sensitivity` (complex amplitudes per µm of TE).

    Raises:
        ValueError: unknown source.
    """
    if source not in INPUTS[1:]:
        raise ValueError(f"source must be 'stage1' or 'stage2', got {source!r}")
    f = np.atleast_1d(np.asarray(f_hz, dtype=float))
    j = INPUTS.index(source)
    dt = config.loop_period_s
    g = linear_drivetrain(params).frequency_response(f)         # (n, 4, 3)
    lag = 1.0 / (1.0 + 1j * f / params.inverter.bandwidth_hz)
    h0 = _hold(f, dt)
    k = controller_response(params, config, f, motor_rpm=motor_rpm)
    p_d = _discrete_wv(params, dt, f)
    loop = k * p_d
    u = -k * h0 * g[:, 3, j] / (1.0 + loop)                     # T_ref per m of TE
    y_open = g[:, :2, j]
    y_closed = y_open + g[:, :2, 0] * (lag * h0 * u)[:, None]
    scale = np.array([_PER_UM, _PER_UM * _RPM_PER_RAD_S])
    return Sensitivity(f_hz=f, torque_open=y_open[:, 0] * scale[0],
                       torque_closed=y_closed[:, 0] * scale[0],
                       speed_open=y_open[:, 1] * scale[1], speed_closed=y_closed[:, 1] * scale[1],
                       loop=loop)


# ---- plot -------------------------------------------------------------------------------------
def plot_loop(params: PlantParams, configs: dict[str, ControllerConfig], out_dir: str | Path, *,
              source: str = "stage1", motor_rpm: float = MOTOR_RPM,
              f_max_hz: float = 100.0) -> dict[str, Path]:
    """Plot the TE sensitivities and the open loops; write ``loop_sensitivity.png``.

    Panels: TE -> half-shaft torque and TE -> motor speed (0-``f_max_hz``, one curve per
    configuration, mode none = no feedback), with the natural frequencies and the 1x rotation
    lines at ``motor_rpm``; Bode magnitude and phase of the open loop of every configuration
    with an active PD, its margins in the legend.

    Args:
        params: plant parameters.
        configs: label -> controller configuration (e.g. none / paper PD / order_notch PD).
        out_dir: output directory (created).
        source: TE source, ``"stage1"`` or ``"stage2"``.
        motor_rpm: operating speed [rpm].
        f_max_hz: upper end of the sensitivity panels [Hz].

    Returns:
        ``{"loop_sensitivity": path}``.
    """
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from ieds_plant.analysis.modal import natural_frequencies_hz

    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    f = np.linspace(0.5, f_max_hz, 800)
    fl = np.logspace(0, math.log10(0.499 / min(c.loop_period_s for c in configs.values())), 800)
    modes = [m for m in natural_frequencies_hz(params) if m <= f_max_hz]
    lines = rotation_lines_hz(params, motor_rpm)
    fig, ax = plt.subplots(2, 2, figsize=(13, 8.5))
    for label, cfg in configs.items():
        s = sensitivity(params, cfg, f, source, motor_rpm=motor_rpm)
        ax[0, 0].semilogy(f, np.abs(s.torque_closed), label=label)
        ax[1, 0].semilogy(f, np.abs(s.speed_closed), label=label)
        if _pd_active(cfg):
            lo = open_loop(params, cfg, fl, motor_rpm=motor_rpm)
            mg = margins(params, cfg, motor_rpm=motor_rpm)
            lab = (f"{label}: GM {mg.gain_margin_db:.1f} dB, PM {mg.phase_margin_deg:.0f}°, "
                   f"DM {mg.delay_margin_ms:.1f} ms @ {mg.crossover_hz:.1f} Hz, "
                   f"min|1+L| {mg.modulus_margin:.2f}")
            ax[0, 1].loglog(fl, np.abs(lo), label=lab)
            ax[1, 1].semilogx(fl, np.degrees(np.unwrap(np.angle(lo))), label=label)
    for a in (ax[0, 0], ax[1, 0]):
        for i, m in enumerate(modes):
            a.axvline(m, color="k", ls="--", lw=0.8, label="modes" if i == 0 else None)
        for i, (name, fr) in enumerate(lines.items()):
            a.axvline(fr, color="r", ls=":", lw=1.0,
                      label=f"1x rotation @ {motor_rpm:.0f} rpm" if i == 0 else None)
            a.text(fr, 1.0, f" {name} {fr:.2f} Hz", rotation=90, va="top", fontsize=7,
                   color="r", transform=a.get_xaxis_transform())
        a.set_xlim(0, f_max_hz)
        a.grid(True, alpha=0.3)
        a.legend(fontsize=8)
    ax[0, 0].set_ylabel(f"|half-shaft torque / TE {source}| [N·m/µm]")
    ax[1, 0].set_ylabel(f"|motor speed / TE {source}| [rpm/µm]")
    ax[1, 0].set_xlabel("frequency [Hz]")
    ax[0, 1].axhline(1.0, color="k", lw=0.8)
    ax[0, 1].set_ylabel("|L| [-]")
    ax[0, 1].set_title("open loop broken at the torque command")
    ax[1, 1].axhline(-180.0, color="k", lw=0.8)
    ax[1, 1].set_ylabel("arg L [deg]")
    ax[1, 1].set_xlabel("frequency [Hz]")
    for a in (ax[0, 1], ax[1, 1]):
        a.grid(True, alpha=0.3)
        a.legend(fontsize=7)
    fig.suptitle(f"PD loop on the linearised 7-DOF drivetrain, TE {source}, {motor_rpm:.0f} rpm")
    fig.tight_layout()
    path = out / "loop_sensitivity.png"
    fig.savefig(path, dpi=120)
    plt.close(fig)
    return {"loop_sensitivity": path}

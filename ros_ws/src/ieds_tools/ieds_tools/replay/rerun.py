"""Controller re-run on a bag's recorded states, ROS-free (``ieds replay --rerun-controller``).

:func:`rerun_controller`: the recorded states (``joint_states``, ``harmonic_current``,
``speed_reference``; ``current_dq`` for the HCI ``ripple`` mode; in a v2 bag the same signals
of ``/ieds/state`` and ``/ieds/command``) are fed through
:class:`ieds_controller.pdhci.PdHciController` offline, exactly as the controller node does
(bumpless reset at the first state with the measured motor torque, then one step per answered
state), and the commands are compared with the recorded ``/ieds/command/motor_torque`` and
``/ieds/command/harmonic_voltage`` matched on header stamps. Per channel: largest absolute
difference and the stamp where it occurs, RMS difference, the first stamp over the tolerance,
pass/fail. The controller mode and configuration come from the bag (metadata ``custom_data``
written by :func:`controller_custom_data`, else the mode the controller node reports in
``/diagnostics``), else from the caller (``--controller``, ``--params``).
"""
from __future__ import annotations

import json
import math
import os
import time
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from ieds_controller.controller_config import CONTROLLER_MODES
from ieds_tools.bags import topics as T
from ieds_tools.bags.reader import BagReader
from ieds_tools.errors import ReplayError
from ieds_tools.replay.playback import ReplayOptions, window_ns

NS = 1_000_000_000

# --- the recorded controller ------------------------------------------------------------------

#: metadata.yaml custom_data keys a recorder writes (:func:`controller_custom_data`).
CUSTOM_MODE = "ieds.controller.mode"
CUSTOM_CONFIG = "ieds.controller.config"
CUSTOM_PLANT = "ieds.controller.plant_parameter_set"
CONTROLLER_DIAG_NAME = "controller_node"
#: ``ieds launch --record`` stores ``ieds.controller=<mode or 'default'>``.
LAUNCH_MODE_KEY = "ieds.controller"
#: ... and the operating-point torque the controller started from (``initial_torque_nm``).
START_TORQUE_KEY = "ieds.initial_torque_nm"
_MODES = CONTROLLER_MODES


def controller_custom_data(config: Any, plant_parameter_set: str = "paper") -> dict[str, str]:
    """The bag metadata that lets ``ieds replay --rerun-controller`` rebuild the controller.

    Pass it to :class:`~ieds_tools.bags.writer.BagWriter` (``custom_data=``).

    Args:
        config: the controller's :class:`ieds_controller.controller_config.ControllerConfig`.
        plant_parameter_set: the plant parameters its gains were synthesised for (``paper``,
            ``consistent`` or a YAML path; the node's ``plant_parameter_set``).
    """
    return {
        CUSTOM_MODE: str(config.mode),
        CUSTOM_CONFIG: json.dumps(config.to_flat(), sort_keys=True),
        CUSTOM_PLANT: str(plant_parameter_set),
    }


@dataclass
class RecordedController:
    """What a bag says about its controller.

    Attributes:
        mode: controller mode, or ``None``.
        config_flat: flat ROS parameters of its configuration, or ``None``.
        plant_parameter_set: plant parameter set, or ``None``.
        source: where the mode came from (``custom_data``, ``/diagnostics`` or ``none``).
        resets: bumpless resets the node reported during the bag (``/diagnostics``), or None.
        modes_seen: every mode reported in ``/diagnostics`` (a change mid-bag shows here).
    """

    mode: str | None = None
    config_flat: dict[str, Any] | None = None
    plant_parameter_set: str | None = None
    source: str = "none"
    resets: int | None = None
    modes_seen: list[str] = field(default_factory=list)


def recorded_controller(reader: BagReader) -> RecordedController:
    """The controller mode/configuration a bag recorded.

    First the metadata ``custom_data`` (:data:`CUSTOM_MODE`, :data:`CUSTOM_CONFIG`,
    :data:`CUSTOM_PLANT`; or ``ieds.controller`` as ``ieds launch --record`` writes it), then
    the controller node's ``/diagnostics`` status (its ``mode`` and ``resets`` values), which
    every bag recorded with the node has at 1 Hz.
    """
    rec = RecordedController()
    cd = reader.custom_data
    if cd.get(CUSTOM_MODE):
        rec.mode, rec.source = cd[CUSTOM_MODE], "custom_data"
    if cd.get(CUSTOM_CONFIG):
        try:
            flat = json.loads(cd[CUSTOM_CONFIG])
        except ValueError as exc:
            raise ReplayError(f"bag {reader.path}: custom_data {CUSTOM_CONFIG} is not JSON: "
                              f"{exc}") from None
        if not isinstance(flat, dict):
            raise ReplayError(f"bag {reader.path}: custom_data {CUSTOM_CONFIG} is not a mapping")
        rec.config_flat = flat
        if rec.mode is None and isinstance(flat.get("mode"), str):
            rec.mode, rec.source = flat["mode"], "custom_data"
    if cd.get(CUSTOM_PLANT):
        rec.plant_parameter_set = cd[CUSTOM_PLANT]
    if rec.mode is None and cd.get(LAUNCH_MODE_KEY) in _MODES:
        rec.mode, rec.source = cd[LAUNCH_MODE_KEY], "custom_data"   # written by ieds launch
    info = reader.topics.get(T.DIAGNOSTICS)
    if info is None or not info.count:
        return rec
    resets: list[int] = []
    for m in reader.messages([T.DIAGNOSTICS]):
        try:
            msg = m.decode()
        except Exception:  # noqa: BLE001 - diagnostics are informative; skip what won't decode
            continue
        for st in getattr(msg, "status", []):
            if CONTROLLER_DIAG_NAME not in st.name:
                continue
            values = {kv.key: kv.value for kv in st.values}
            mode = values.get("mode")
            if mode and mode not in rec.modes_seen:
                rec.modes_seen.append(mode)
            if values.get("resets", "").lstrip("-").isdigit():
                resets.append(int(values["resets"]))
    if rec.mode is None and rec.modes_seen:
        rec.mode, rec.source = rec.modes_seen[0], "/diagnostics"
    if resets:
        rec.resets = max(resets) - min(resets)
    return rec


@dataclass
class ControllerSetup:
    """The controller a re-run builds, and where each part came from.

    Attributes:
        mode: controller mode used.
        mode_source: ``--controller``, ``custom_data`` or ``/diagnostics``.
        config: the :class:`~ieds_controller.controller_config.ControllerConfig` used.
        config_source: ``--controller-config``, ``custom_data`` or ``defaults``.
        plant_parameter_set: plant parameter set used.
        plant_source: ``--params``, ``custom_data`` or ``default``.
        notes: disagreements between the bag and the options, missing information.
    """

    mode: str
    mode_source: str
    config: Any
    config_source: str
    plant_parameter_set: str
    plant_source: str
    notes: list[str] = field(default_factory=list)

    def as_dict(self) -> dict[str, Any]:
        return {"mode": self.mode, "mode_source": self.mode_source,
                "config_source": self.config_source,
                "plant_parameter_set": self.plant_parameter_set,
                "plant_source": self.plant_source, "config": self.config.to_flat(),
                "notes": list(self.notes)}


def _choose(given: str | None, flag: str, recorded: str | None, recorded_src: str, what: str,
            notes: list[str], where: str = "") -> tuple[str | None, str]:
    """The caller's value (noted when it overrides a different recorded one), else the
    recorded one, else ``(None, "")``: ``(value, source)``."""
    if given is not None:
        if recorded is not None and recorded != given:
            notes.append(f"{flag} {given} overrides the recorded {what} {recorded}{where}")
        return given, flag
    if recorded is not None:
        return recorded, recorded_src
    return None, ""


def resolve_controller(
    rec: RecordedController,
    *,
    mode: str | None = None,
    params: str | None = None,
    controller_config: str | os.PathLike[str] | None = None,
    bag: str = "bag",
) -> ControllerSetup:
    """Combine what the bag recorded with the options (an option given wins, with a note when
    it disagrees with the bag).

    Raises:
        ReplayError: neither the bag nor ``mode`` gives the controller mode.
    """
    from ieds_controller.controller_config import ControllerConfig, load_controller_config

    notes: list[str] = []
    if controller_config is not None:
        cfg, cfg_src = load_controller_config(controller_config), "--controller-config"
        if rec.config_flat is not None:
            notes.append("configuration from --controller-config, not the one in the bag")
    elif rec.config_flat is not None:
        cfg = ControllerConfig.from_flat(rec.config_flat, source=f"bag {bag} custom_data")
        cfg_src = "custom_data"
    else:
        cfg, cfg_src = load_controller_config(), "defaults"
        notes.append("the bag does not record the controller configuration: packaged "
                     "controller.yaml defaults used")
    m, m_src = _choose(mode, "--controller", rec.mode, rec.source, "mode", notes,
                       f" ({rec.source})")
    if m is None:
        raise ReplayError(f"bag {bag} does not record the controller mode (no custom_data "
                          f"{CUSTOM_MODE}, no controller status in /diagnostics): give "
                          f"--controller none|pd|hci|pd-hci")
    if len(rec.modes_seen) > 1:
        notes.append(f"the controller reported several modes during the bag: "
                     f"{', '.join(rec.modes_seen)} (only {m} is re-run)")
    if m != cfg.mode:
        cfg = cfg.with_overrides({"mode": m}, source="replay --controller")
    plant, p_src = _choose(params, "--params", rec.plant_parameter_set, "custom_data",
                           "plant parameter set", notes)
    if plant is None:
        plant, p_src = "paper", "default"
        notes.append("the bag does not record the plant parameter set: 'paper' used "
                     "(--params SET)")
    if rec.resets:
        notes.append(f"the controller node reset itself {rec.resets} time(s) during the bag "
                     f"(states resumed after a gap): the re-run does not, so it may differ "
                     f"after that")
    return ControllerSetup(m, m_src, cfg, cfg_src, plant, p_src, notes)


# --- re-run and comparison ---------------------------------------------------------------------

#: (channel, unit, kind) in the order of the rerun arrays; kind selects the tolerance.
CHANNELS: tuple[tuple[str, str, str], ...] = (
    ("torque_ref", "N*m", "torque"),
    ("torque_target", "N*m", "torque"),
    ("pd_correction", "N*m", "torque"),
    ("harmonic_v_d5", "V", "voltage"),
    ("harmonic_v_q5", "V", "voltage"),
    ("harmonic_v_d7", "V", "voltage"),
    ("harmonic_v_q7", "V", "voltage"),
)


@dataclass(frozen=True)
class RerunOptions:
    """Options of :func:`rerun_controller`.

    Attributes:
        controller: mode to run (``none|pd|hci|pd-hci``); ``None``: the recorded one.
        params: plant parameter set; ``None``: the recorded one, else ``paper``.
        controller_config: controller YAML; ``None``: the recorded configuration, else defaults.
        tol_nm: pass threshold of the torque channels [N*m].
        tol_v: pass threshold of the harmonic-voltage channels [V].
        warmup_s: leave the first ``warmup_s`` of the answered states out of the comparison
            (the controller still runs through them) [s]; for bags that start after the
            controller did.
        recover: read the readable part of a bag cut off mid-write.
        start_s: ignore messages logged before ``start_s`` after the bag's first message [s].
        stop_s: ignore messages logged from ``stop_s`` on [s]; ``None``: the end.
    """

    controller: str | None = None
    params: str | None = None
    controller_config: str | None = None
    tol_nm: float = 1e-6
    tol_v: float = 1e-6
    warmup_s: float = 0.0
    recover: bool = False
    start_s: float = 0.0
    stop_s: float | None = None

    def __post_init__(self) -> None:
        for name in ("tol_nm", "tol_v", "warmup_s", "start_s"):
            v = getattr(self, name)
            if not (math.isfinite(v) and v >= 0):
                raise ReplayError(f"{name} must be >= 0, got {v}")


@dataclass
class ChannelDiff:
    """Re-run minus recorded, one command channel.

    Attributes:
        name: channel (:data:`CHANNELS`).
        unit: N*m or V.
        n: samples compared.
        max_abs: largest |re-run - recorded| [unit] (inf when only one of them is NaN).
        at_stamp_ns: header stamp where it occurs [ns].
        at_t_s: the same on the bag's time axis [s] (sim time, or since the first state).
        recorded: the recorded value there.
        rerun: the re-run value there.
        rms: RMS difference [unit].
        tol: the pass threshold [unit].
        n_over: samples over the threshold.
        first_over_stamp_ns: first stamp over the threshold, or None.
        passed: ``max_abs <= tol``.
    """

    name: str
    unit: str
    n: int
    max_abs: float
    at_stamp_ns: int | None
    at_t_s: float | None
    recorded: float | None
    rerun: float | None
    rms: float
    tol: float
    n_over: int
    first_over_stamp_ns: int | None
    passed: bool

    def as_dict(self) -> dict[str, Any]:
        d = dict(self.__dict__)
        for k in ("max_abs", "rms", "recorded", "rerun"):
            v = d[k]
            if isinstance(v, float) and not math.isfinite(v):
                d[k] = None if math.isnan(v) else "inf"
        return d


@dataclass
class RerunResult:
    """Outcome of :func:`rerun_controller`.

    Attributes:
        bag: bag path.
        setup: the controller used (:class:`ControllerSetup`).
        n_states: states (joint_states + harmonic_current on the same stamp) in the bag.
        n_answered: states with a recorded ``motor_torque`` answer: the ones the re-run steps.
        n_compared: answered states after the warm-up.
        unanswered_states: states without a recorded answer (skipped like the node skipped
            them, or answers the recorder dropped).
        orphan_commands: recorded commands whose state is not in the bag, per topic.
        reference_filled: answered states without a ``speed_reference`` on their stamp (the
            previous reference was used).
        channels: per-channel :class:`ChannelDiff`.
        passed: every channel within its tolerance and at least one state compared.
        worst: the channel with the largest difference relative to its tolerance.
        first_over_stamp_ns: first stamp where any channel is over its tolerance, or None.
        t0_ns: origin of the ``t_s`` values [ns].
        notes: everything the reader should know.
        stamps_ns: answered stamps [ns] (not in :meth:`as_dict`).
        recorded: ``(n, 7)`` recorded commands in :data:`CHANNELS` order (NaN: not recorded).
        rerun: ``(n, 7)`` re-run commands.
        wall_s: time the re-run took [s].
    """

    bag: str
    setup: ControllerSetup
    n_states: int
    n_answered: int
    n_compared: int
    unanswered_states: int
    orphan_commands: dict[str, int]
    reference_filled: int
    channels: dict[str, ChannelDiff]
    passed: bool
    worst: str
    first_over_stamp_ns: int | None
    t0_ns: int
    notes: list[str]
    stamps_ns: np.ndarray
    recorded: np.ndarray
    rerun: np.ndarray
    wall_s: float = 0.0

    def as_dict(self) -> dict[str, Any]:
        return {
            "bag": self.bag, "passed": self.passed, "worst": self.worst,
            "first_over_stamp_ns": self.first_over_stamp_ns,
            "first_over_t_s": (None if self.first_over_stamp_ns is None
                               else (self.first_over_stamp_ns - self.t0_ns) / NS),
            "controller": self.setup.as_dict(), "n_states": self.n_states,
            "n_answered": self.n_answered, "n_compared": self.n_compared,
            "unanswered_states": self.unanswered_states,
            "orphan_commands": dict(self.orphan_commands),
            "reference_filled": self.reference_filled, "t0_ns": self.t0_ns,
            "channels": {k: c.as_dict() for k, c in self.channels.items()},
            "notes": list(self.notes), "wall_s": self.wall_s,
        }


def _unique_sorted(topic: str, st: np.ndarray, bag: str) -> None:
    if st.size > 1:
        dup = np.flatnonzero(np.diff(st) == 0)
        if dup.size:
            s = int(st[dup[0]])
            raise ReplayError(
                f"bag {bag}: {topic} holds {dup.size + 1} messages with one stamp (first: "
                f"{s} ns = {s / NS:.6f} s): the bag holds more than one run (plant restarted?); "
                f"if their log times differ (a wall-clock recorder), re-run one of them with "
                f"--start/--stop")


def _lookup(stamps: np.ndarray, keys: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Index of each key in sorted ``stamps`` and whether it is there exactly."""
    if stamps.size == 0:
        return np.zeros(keys.size, dtype=np.int64), np.zeros(keys.size, dtype=bool)
    idx = np.searchsorted(stamps, keys)
    idx_c = np.minimum(idx, stamps.size - 1)
    return idx_c, stamps[idx_c] == keys


def _diff_channel(name: str, unit: str, tol: float, st: np.ndarray, rec: np.ndarray,
                  new: np.ndarray, t0_ns: int) -> ChannelDiff:
    known = ~np.isnan(rec)
    st, rec, new = st[known], rec[known], new[known]
    n = int(st.size)
    if n == 0:
        return ChannelDiff(name, unit, 0, 0.0, None, None, None, None, 0.0, tol, 0, None, True)
    d = np.abs(new - rec)
    d = np.where(np.isnan(d), np.inf, d)  # rec is finite here, so NaN means the re-run is
    k = int(np.argmax(d))
    over = np.flatnonzero(d > tol)
    finite = d[np.isfinite(d)]
    rms = float(np.sqrt(np.mean(d * d))) if finite.size == d.size else math.inf
    return ChannelDiff(
        name, unit, n, float(d[k]), int(st[k]), (int(st[k]) - t0_ns) / NS, float(rec[k]),
        float(new[k]), rms, tol, int(over.size),
        int(st[over[0]]) if over.size else None, bool(d[k] <= tol),
    )


def rerun_controller(bag: str | os.PathLike[str] | BagReader,
                     options: RerunOptions | None = None) -> RerunResult:
    """Feed a bag's recorded states through the controller core and compare the commands.

    Args:
        bag: bag path or an open :class:`BagReader`.
        options: :class:`RerunOptions`.

    Returns:
        :class:`RerunResult` (per-channel largest difference with its stamp, RMS, pass/fail).

    Raises:
        MissingTopicError: a needed topic is missing (names it and what the bag has).
        BagTruncatedError: the bag was cut off and ``options.recover`` is false.
        ReplayError: no controller mode known, repeated stamps, nothing to compare.
    """
    from ieds_controller.pdhci import Measurement, PdHciController
    from ieds_plant.params import load_params
    from ieds_tools.bags.signals import read_topics, time_origin_ns

    opts = options or RerunOptions()
    own = not isinstance(bag, BagReader)
    reader = BagReader(bag, recover=opts.recover) if own else bag
    name = str(reader.path)
    try:
        reader.require([T.JOINT_STATES, T.HARMONIC_CURRENT, T.SPEED_REFERENCE, T.MOTOR_TORQUE])
        rec = recorded_controller(reader)
        setup = resolve_controller(rec, mode=opts.controller, params=opts.params,
                                   controller_config=opts.controller_config, bag=name)
        ripple = setup.config.hci.mode == "ripple" and setup.mode in ("hci", "pd-hci")
        if ripple:
            reader.require([T.CURRENT_DQ])
        # the node feeds i_dq (the HCI's voltage headroom) whenever the bag has it
        with_dq = ripple or reader.has(reader.source_of(T.CURRENT_DQ))
        start_torque = reader.custom_data.get(START_TORQUE_KEY)
        ro = ReplayOptions(rate=0, start_s=opts.start_s, stop_s=opts.stop_s)
        lo, hi = window_ns(reader, ro)
        specs: dict[str, list] = {
            T.JOINT_STATES: [("w_m", "velocity", "motor"), ("w_w", "velocity", "wheel"),
                             ("w_v", "velocity", "vehicle"), ("te", "effort", "motor")],
            T.HARMONIC_CURRENT: [(n, "position", n) for n in T.HARMONIC_NAMES],
            T.SPEED_REFERENCE: [("ref", "vector", 0), ("load", "vector", 1)],
            T.MOTOR_TORQUE: [("t_tgt", "force", 0), ("corr", "force", 1),
                             ("t_ref", "torque", 2)],
            T.HARMONIC_VOLTAGE: [(n, "position", n) for n in T.HARMONIC_NAMES],
        }
        if with_dq:
            specs[T.CURRENT_DQ] = [("i_d", "vector", 0), ("i_q", "vector", 1)]
        # omega_e = harmonic_current velocity[0] (v1; without velocities the node used 0.0
        # too), the state's omega_e (v2)
        if reader.source_of(T.HARMONIC_CURRENT) != T.HARMONIC_CURRENT:
            has_we = True
        else:
            first_hc = next(reader.messages([T.HARMONIC_CURRENT], start_ns=lo, stop_ns=hi),
                            None)
            has_we = first_hc is not None and len(first_hc.decode().velocity) > 0
        if has_we:
            specs[T.HARMONIC_CURRENT].append(("w_e", "velocity", 0))
        data = read_topics(reader, specs, lo, hi)
    finally:
        if own:
            reader.close()
    notes = list(setup.notes)
    for topic in (T.JOINT_STATES, T.HARMONIC_CURRENT, T.MOTOR_TORQUE, T.HARMONIC_VOLTAGE,
                  T.CURRENT_DQ):
        if topic in data:
            _unique_sorted(topic, data[topic][0], name)
    sj, js = data[T.JOINT_STATES]
    sh, hc = data[T.HARMONIC_CURRENT]
    states = np.intersect1d(sj, sh, assume_unique=True)
    if with_dq:
        states = np.intersect1d(states, data[T.CURRENT_DQ][0], assume_unique=True)
    n_states = int(states.size)
    sm, mt = data[T.MOTOR_TORQUE]
    answered = np.intersect1d(states, sm, assume_unique=True)
    orphan = {T.MOTOR_TORQUE: int(sm.size - answered.size)}
    if answered.size == 0:
        raise ReplayError(f"bag {name}: no recorded {T.MOTOR_TORQUE} answers a state "
                          f"({n_states} states, {sm.size} commands; stamps do not match)")
    # inputs on the answered stamps
    ij, _ = _lookup(sj, answered)
    ih, _ = _lookup(sh, answered)
    ss, sr = data[T.SPEED_REFERENCE]
    if ss.size == 0:
        raise ReplayError(f"bag {name}: no {T.SPEED_REFERENCE} in the window replayed")
    pos = np.searchsorted(ss, answered, side="right") - 1  # last reference at or before
    exact = (pos >= 0) & (ss[np.maximum(pos, 0)] == answered)
    filled = int(np.count_nonzero(~exact))
    if np.any(pos < 0):
        k = int(np.count_nonzero(pos < 0))
        notes.append(f"{k} answered state(s) before the first speed_reference: reference 0 used")
    ref = np.where(pos >= 0, sr["ref"][np.maximum(pos, 0)], 0.0)
    load = np.where(pos >= 0, sr["load"][np.maximum(pos, 0)], 0.0)
    w_m, w_w, w_v, te = js["w_m"][ij], js["w_w"][ij], js["w_v"][ij], js["te"][ij]
    hcur = np.stack([hc[n][ih] for n in T.HARMONIC_NAMES], axis=1)
    w_e_a = hc["w_e"][ih] if has_we else np.zeros(answered.size)
    idq = None
    if with_dq:
        sd, dq = data[T.CURRENT_DQ]
        idd, _ = _lookup(sd, answered)
        idq = np.stack([dq["i_d"][idd], dq["i_q"][idd]], axis=1)
    # recorded commands, NaN where not recorded
    n = int(answered.size)
    recorded = np.full((n, 7), np.nan)
    im, _ = _lookup(sm, answered)
    recorded[:, 0], recorded[:, 1], recorded[:, 2] = mt["t_ref"][im], mt["t_tgt"][im], \
        mt["corr"][im]
    if T.HARMONIC_VOLTAGE in data:
        sv, hv = data[T.HARMONIC_VOLTAGE]
        iv, okv = _lookup(sv, answered)
        for j, hn in enumerate(T.HARMONIC_NAMES):
            recorded[:, 3 + j] = np.where(okv, hv[hn][iv], np.nan)
        orphan[T.HARMONIC_VOLTAGE] = int(sv.size - np.count_nonzero(okv))
        if not okv.all():
            notes.append(f"{int(n - np.count_nonzero(okv))} answered state(s) without a "
                         f"recorded {T.HARMONIC_VOLTAGE}: voltages not compared there")
    else:
        notes.append(f"the bag has no {T.HARMONIC_VOLTAGE}: voltages not compared")
    # the re-run, as the node does it
    t_start = time.perf_counter()
    params = load_params(setup.plant_parameter_set, warn=False)
    ctrl = PdHciController(params, config=setup.config)
    t0_state = int(answered[0])
    rerun = np.empty((n, 7))
    st_list = answered.tolist()
    for k in range(n):
        t_s = (st_list[k] - t0_state) / NS
        i_dq = None if idq is None else (float(idq[k, 0]), float(idq[k, 1]))
        args = (t_s, float(w_m[k]), float(w_w[k]), hcur[k], float(w_e_a[k]), float(ref[k]),
                float(load[k]))
        if k == 0:
            # as the node starts: from the operating-point torque ieds launch gave it, else
            # from the measured one
            t0_nm = float(start_torque) if start_torque is not None else float(te[k])
            ctrl.reset(Measurement(*args, i_dq, omega_vehicle_rad_s=float(w_v[k])),
                       torque_nm=t0_nm)
        out = ctrl.step_values(*args, i_dq, float(w_v[k]))
        rerun[k, 0], rerun[k, 1], rerun[k, 2] = (out.torque_ref_nm, out.torque_target_nm,
                                                 out.pd_correction_nm)
        rerun[k, 3:] = out.harmonic_v
    wall = time.perf_counter() - t_start
    # comparison
    t0_axis = time_origin_ns(int(sj[0]))
    keep = answered >= t0_state + int(round(opts.warmup_s * NS))
    n_cmp = int(np.count_nonzero(keep))
    channels: dict[str, ChannelDiff] = {}
    for j, (ch, unit, kind) in enumerate(CHANNELS):
        tol = opts.tol_nm if kind == "torque" else opts.tol_v
        channels[ch] = _diff_channel(ch, unit, tol, answered[keep], recorded[keep, j],
                                     rerun[keep, j], t0_axis)
    unanswered = n_states - n
    if unanswered:
        notes.append(f"{unanswered} state(s) without a recorded {T.MOTOR_TORQUE}: not stepped "
                     f"(the node did not answer them, or the recorder dropped the answer)")
    if orphan[T.MOTOR_TORQUE]:
        notes.append(f"{orphan[T.MOTOR_TORQUE]} recorded {T.MOTOR_TORQUE} without their "
                     f"state in the bag: not compared")
    if filled:
        notes.append(f"{filled} answered state(s) without a speed_reference on their stamp: "
                     f"the previous reference was used")
    if n_cmp == 0:
        notes.append(f"nothing compared: the warm-up ({opts.warmup_s} s) covers every state")

    def ratio(c: ChannelDiff) -> float:
        return c.max_abs / c.tol if c.tol > 0 else (math.inf if c.max_abs > 0 else 0.0)

    worst = max(channels.values(), key=ratio).name
    overs = [c.first_over_stamp_ns for c in channels.values() if c.first_over_stamp_ns is not None]
    passed = n_cmp > 0 and all(c.passed for c in channels.values())
    return RerunResult(
        bag=name, setup=setup, n_states=n_states, n_answered=n, n_compared=n_cmp,
        unanswered_states=unanswered, orphan_commands=orphan, reference_filled=filled,
        channels=channels, passed=passed, worst=worst,
        first_over_stamp_ns=min(overs) if overs else None, t0_ns=t0_axis, notes=notes,
        stamps_ns=answered, recorded=recorded, rerun=rerun, wall_s=wall,
    )


def format_rerun(res: RerunResult) -> str:
    """The re-run report as a table (``ieds replay --rerun-controller``)."""
    s = res.setup
    lines = [
        f"bag: {res.bag}",
        f"controller: mode {s.mode} ({s.mode_source}), configuration {s.config_source}, "
        f"plant parameters {s.plant_parameter_set} ({s.plant_source})",
        f"states {res.n_states}, answered {res.n_answered}, compared {res.n_compared} "
        f"(re-run took {res.wall_s:.2f} s)",
        "",
        f"{'channel':<16} {'unit':<4} {'max |diff|':>12} {'at stamp [s]':>14} "
        f"{'recorded':>12} {'re-run':>12} {'RMS':>11} {'tol':>8} {'over':>6}  result",
    ]
    lines.append("-" * len(lines[-1]))
    for c in res.channels.values():
        at = "-" if c.at_t_s is None else f"{c.at_t_s:.6f}"
        recv = "-" if c.recorded is None else f"{c.recorded:.6g}"
        newv = "-" if c.rerun is None else f"{c.rerun:.6g}"
        lines.append(
            f"{c.name:<16} {c.unit:<4} {c.max_abs:>12.4g} {at:>14} {recv:>12} {newv:>12} "
            f"{c.rms:>11.3g} {c.tol:>8.2g} {c.n_over:>6}  {'ok' if c.passed else 'FAIL'}"
            + ("" if c.n else "  (not recorded)")
        )
    lines.append("")
    if res.first_over_stamp_ns is not None:
        lines.append(f"first difference over the tolerance at stamp {res.first_over_stamp_ns} ns "
                     f"(t = {(res.first_over_stamp_ns - res.t0_ns) / NS:.6f} s)")
    worst = res.channels[res.worst]
    lines.append(f"largest difference: {worst.name} {worst.max_abs:.4g} {worst.unit} at t = "
                 + ("-" if worst.at_t_s is None else f"{worst.at_t_s:.6f} s")
                 + f" -> {'PASS' if res.passed else 'FAIL'}")
    lines += [f"note: {n}" for n in res.notes]
    return "\n".join(lines)

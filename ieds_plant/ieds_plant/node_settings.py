"""The plant node's own settings: one frozen, validated record, and the plant's parameters
spelled as ROS parameters; ROS-free.

Every field is a ROS parameter of ``plant_node`` (``config/plant_node.yaml``); its metadata
(``doc``, ``unit``, ``lo``/``hi``, ``choices``, ``read_only``) becomes the parameter's
descriptor, so the node declares them in one loop (:func:`ieds_plant.plant_node.PlantNode`)
and this module is the one place a setting, its range and its meaning are written.
"""
from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field
from typing import Any

from ieds_common.contract import BATCH_PERIODS, PERIOD_COMMAND_QOS, PERIOD_DEPTH
from ieds_common.errors import NodeConfigError
from ieds_plant.params import SECTIONS, PlantParams
from ieds_plant.supervisor import FALLBACKS

MODES = ("lockstep", "realtime")
#: Plant parameters that fix the loop structure: settable only at start.
READ_ONLY_PLANT = ("solver.dt_s", "solver.loop_period_s")
RELIABILITIES = ("auto", "reliable", "best_effort")
#: The bench's command watchdog [ms]: the emulated inverter's own CAN timeout
#: (``mc_command_timeout_s`` 0.1 of the bench emulator) and the bridge's ``watchdog_age_ms``
#: of the emulated bench profiles (bench_sim_can.yaml, bench_local.yaml); a test keeps them
#: equal.
BENCH_WATCHDOG_MS = 100.0


def _f(default: Any, doc: str, unit: str = "", *, lo: float | None = None,
       hi: float | None = None, choices: tuple[str, ...] | None = None,
       read_only: bool = False) -> Any:
    return field(default=default, metadata={"doc": doc, "unit": unit, "lo": lo, "hi": hi,
                                            "choices": choices, "read_only": read_only})


@dataclass(frozen=True)
class PlantNodeSettings:
    """How the plant node runs (docs/ros.md): mode, start, watchdog, lockstep and recorder
    flow control, QoS, reporting. Validated on construction.

    Raises:
        NodeConfigError: a setting out of its range or settings that contradict each other,
            naming them and their values.
    """

    mode: str = _f("lockstep", "lockstep: advance when the answer arrived; realtime: "
                   "steady-clock paced", choices=MODES, read_only=True)
    parameter_set: str = _f("paper", "plant parameter set: paper | consistent | a YAML path; "
                            "the section.field parameters override it", read_only=True)
    initial_speed_rad_s: float = _f(0.0, "motor speed of the initial steady state", "rad/s",
                                    lo=-2000.0, hi=2000.0, read_only=True)
    initial_load_nm: float = _f(0.0, "external load of the initial steady state, motor side",
                                "N·m", lo=-1000.0, hi=1000.0, read_only=True)
    road_load: bool = _f(True, "apply the road-load model (false: dynamometer bench)",
                         read_only=True)
    duration_s: float = _f(0.0, "run length of plant time; 0 = until stopped", "s", lo=0.0,
                           hi=1e6)
    command_timeout_ms: float = _f(
        BENCH_WATCHDOG_MS, "real time: the inverter's command watchdog: no new command for "
        "this long -> fault, torque to the fallback (the newest command is applied until "
        "then, as the motor controller behind CAN does); the bench's watchdog age", "ms",
        lo=0.1, hi=60_000.0)
    fallback: str = _f("zero_ramp", "torque while commands are missing", choices=FALLBACKS)
    fallback_ramp_nm_per_s: float = _f(400.0, "zero_ramp fallback: torque slope towards 0",
                                       "N·m/s", lo=1.0, hi=1e6)
    resume_ramp_nm_per_s: float = _f(400.0, "after a fault: slope from the fallback torque to "
                                     "the command (bumpless return)", "N·m/s", lo=1.0, hi=1e6)
    command_grace_periods: float = _f(0.3, "real time: at a tick, wait this many periods at "
                                      "most for the answer to the latest state before "
                                      "applying the newest command held (a late command)",
                                      "periods", lo=0.0, hi=0.9)
    lockstep_timeout_s: float = _f(5.0, "lockstep: wall time to wait for the answer to a state "
                                   "before giving up (exit 3)", "s", lo=0.01, hi=3600.0)
    load_sync_timeout_s: float = _f(0.5, "lockstep: wait this long for a load_torque message "
                                    "that agrees with the command's load_assumed", "s",
                                    lo=0.0, hi=60.0)
    startup_timeout_s: float = _f(30.0, "wait this long for the controller (and recorder) to "
                                  "appear", "s", lo=0.1, hi=3600.0)
    discovery_settle_s: float = _f(0.0, "extra wait after the peers were discovered (both "
                                   "sides match before the first state)", "s", lo=0.0, hi=10.0)
    wait_for_recorder: bool = _f(False, "wait for the recorder before the first state; in "
                                 "lockstep also never run more than recorder_window_periods "
                                 "ahead of it (lossless bags)", read_only=True)
    recorder_window_periods: int = _f(8 * BATCH_PERIODS, "lockstep flow control: periods the "
                                      "plant may run ahead of the recorder; at least 2 x "
                                      "batch_periods (the recorder's progress moves a batch at "
                                      "a time) and below the per-period topics' keep-last "
                                      "depth", "periods", lo=1, hi=100_000)
    publish_batches: bool = _f(True, "publish the full-rate current_abc_batch and "
                               "torque_batch", read_only=True)
    batch_periods: int = _f(BATCH_PERIODS, "loop periods per batch message (and per /clock in "
                            "lockstep)", "periods", lo=1, hi=10_000, read_only=True)
    state_reliability: str = _f(
        "auto", "QoS reliability of /ieds/state: auto = reliable in lockstep (every state must "
        "be answered), best_effort in real time (sensor data: a late state is worth nothing); "
        "lockstep needs reliable", choices=RELIABILITIES, read_only=True)
    state_depth: int = _f(PERIOD_DEPTH, "keep-last depth of /ieds/state", "messages", lo=1,
                          hi=100_000, read_only=True)
    diagnostics_period_s: float = _f(1.0, "period of /diagnostics (steady clock)", "s",
                                     lo=0.05, hi=60.0)
    progress_period_s: float = _f(0.5, "period of the IEDS_PROGRESS line on stdout (0 = off)",
                                  "s", lo=0.0, hi=60.0)

    def __post_init__(self) -> None:
        for f in dataclasses.fields(self):
            md, val = f.metadata, getattr(self, f.name)
            if md.get("choices") and val not in md["choices"]:
                raise NodeConfigError(f"{param_name(f.name)} must be one of "
                                      f"{', '.join(md['choices'])}; got {val!r}")
            lo, hi = md.get("lo"), md.get("hi")
            if lo is not None and not lo <= val <= hi:
                raise NodeConfigError(f"{param_name(f.name)} = {val!r} is out of range "
                                      f"[{lo}, {hi}]")
        if self.mode == "lockstep" and self.reliability == "best_effort":
            raise NodeConfigError("lockstep needs reliable state topics: the state the "
                                  "controller answers must arrive (state_qos.reliability: "
                                  "reliable)")
        if self.wait_for_recorder and self.mode == "lockstep":
            depth = min(self.state_depth, PERIOD_COMMAND_QOS.depth)
            if self.recorder_window_periods >= depth:
                raise NodeConfigError(
                    f"recorder_window_periods = {self.recorder_window_periods} must be below "
                    f"the keep-last depth of the recorded per-period publishers "
                    f"(state_qos.depth = {self.state_depth}, command "
                    f"{PERIOD_COMMAND_QOS.depth}): a sample the recorder misses must still be "
                    f"in the writer's history")
            if self.publish_batches and self.recorder_window_periods < 2 * self.batch_periods:
                raise NodeConfigError(
                    f"recorder_window_periods = {self.recorder_window_periods} must be at "
                    f"least 2 x batch_periods = {2 * self.batch_periods}: the recorder's "
                    f"progress moves one batch at a time")

    @property
    def reliability(self) -> str:
        """The state QoS reliability actually used (``auto`` resolved by the mode)."""
        if self.state_reliability != "auto":
            return self.state_reliability
        return "reliable" if self.mode == "lockstep" else "best_effort"

    @property
    def lockstep(self) -> bool:
        return self.mode == "lockstep"


#: field name -> ROS parameter name, where they differ (the nested QoS keys).
PARAM_NAMES = {"state_reliability": "state_qos.reliability", "state_depth": "state_qos.depth"}


def param_name(field_name: str) -> str:
    """The ROS parameter name of a settings field."""
    return PARAM_NAMES.get(field_name, field_name)


def field_of(param: str) -> str | None:
    """The settings field of a ROS parameter name (None: not a node setting)."""
    for f in dataclasses.fields(PlantNodeSettings):
        if param_name(f.name) == param:
            return f.name
    return None


def plant_param_specs(params: PlantParams) -> dict[str, tuple[Any, str, dict[str, Any]]]:
    """``{"section.field": (ROS default value, description, descriptor options)}`` of every
    plant parameter, from the field metadata (the node turns the options into a
    ``ParameterDescriptor``: ``lo``, ``hi``, ``integer``, ``read_only``, ``additional``).

    ``None`` (ROS parameters cannot be null) is spelled 0.0 for a base radius ("from the gear
    geometry") and -1.0 for the other optional fields ("the documented rule": the ISO split of
    the transmission error, the helical loaded-TE factor). String fields are string parameters.
    """
    out: dict[str, tuple[Any, str, dict[str, Any]]] = {}
    for sec in SECTIONS:
        obj = getattr(params, sec)
        for f in dataclasses.fields(obj):
            key = f"{sec}.{f.name}"
            val = getattr(obj, f.name)
            md = f.metadata
            unit = md.get("unit", "")
            desc = f"{md.get('doc', f.name)} [{unit}]"
            if isinstance(f.default, bool):
                out[key] = (bool(val), desc, {})
                continue
            if isinstance(f.default, str):
                out[key] = (str(val), desc, {"read_only": key in READ_ONLY_PLANT})
                continue
            lo, hi = md.get("lo"), md.get("hi")
            integer = isinstance(f.default, int)
            extra = "lower bound excluded" if md.get("lo_open") else ""
            if val is None or f.default is None:
                sentinel = _none_sentinel(f.name)
                val = sentinel if val is None else val
                desc += (" (0 = compute from the gear geometry)" if sentinel == 0.0
                         else " (-1 = the documented rule, see docs/model.md)")
                lo = sentinel
            val = int(val) if integer else float(val)
            out[key] = (val, desc, {"lo": lo, "hi": hi, "integer": integer,
                                    "read_only": key in READ_ONLY_PLANT, "additional": extra})
    return out


def ros_to_plant_value(key: str, value: Any, params: PlantParams) -> Any:
    """ROS parameter value -> PlantParams field value (0.0 base radius -> None)."""
    sec, _, name = key.partition(".")
    default = next(f.default for f in dataclasses.fields(getattr(params, sec)) if f.name == name)
    if default is None and value == _none_sentinel(name):
        return None
    return value


def _none_sentinel(field_name: str) -> float:
    """The ROS spelling of ``None`` for an optional plant field (see plant_param_specs)."""
    return 0.0 if field_name.startswith("rb_") else -1.0

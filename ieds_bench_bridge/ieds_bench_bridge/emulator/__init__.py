"""The bench emulator: the plant behind the bench DBC (no ROS).

- :mod:`.config`: :class:`EmulatorConfig` (the bench's deviations), its YAML loader, the
  perturbed and dynamometer-bench plant parameters, the fault and state names;
- :mod:`.emulator`: :class:`BenchEmulator`, the emulated motor controller and dynamometer;
- :mod:`.closed_loop`: :func:`run_closed_loop`, the controller core against the emulated bench
  through the whole CAN path, in lockstep.
"""
from ieds_bench_bridge.emulator.closed_loop import (
    REFERENCE_EPOCH_NS,
    PeriodRecorder,
    RecorderFactory,
    run_closed_loop,
)
from ieds_bench_bridge.emulator.config import (
    DYN_STATES,
    DYNO_RESIDUAL_INERTIA,
    FAULTS,
    MC_STATES,
    PHASE_CURRENT_KEY,
    EmulatorConfig,
    dyno_bench_params,
    emulator_config_from_mapping,
    load_emulator_config,
    perturbed_params,
)
from ieds_bench_bridge.emulator.emulator import BenchEmulator

__all__ = [
    "DYNO_RESIDUAL_INERTIA", "DYN_STATES", "FAULTS", "MC_STATES", "PHASE_CURRENT_KEY",
    "REFERENCE_EPOCH_NS", "BenchEmulator", "EmulatorConfig", "PeriodRecorder",
    "RecorderFactory", "dyno_bench_params", "emulator_config_from_mapping",
    "load_emulator_config", "perturbed_params", "run_closed_loop",
]

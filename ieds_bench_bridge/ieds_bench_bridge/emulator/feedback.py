"""What the emulated sensors report: the physical values of every feedback message from the
plant's output, with the configured bias and noise. No ROS, no bus.

The fast messages (everything but the status messages) are one gather from the plant's packed
output (:class:`~ieds_plant.plant.PlantOutput`: the ``core.O_*`` vector and the sub-step
batch) per tick, each signal by the role the bench mapping gives it; the status messages (those
with a state, flag or setting role, and multiplexed ones), every 10 ticks on the shipped
bench, are built from the state machines by the emulator. Bias and noise follow the signal
order of each message, drawn in the order a signal-by-signal loop would draw them (the same
numbers for the same seed).
"""
from __future__ import annotations

from collections.abc import Mapping, Sequence

import numpy as np

from ieds_bench_bridge.can.dbc import MessageSpec
from ieds_bench_bridge.can.mapping import BATCH_ROLES, HARMONIC_CURRENT_ROLES, BenchMap
from ieds_bench_bridge.emulator.config import FD_SAMPLES, PHASE_CURRENT_KEY, EmulatorConfig
from ieds_plant import core

#: Roles the emulator builds from its state machines (and settings), not the plant output: a
#: message carrying any of them (a status message) is built by the emulator every time it is
#: due (:meth:`BenchEmulator._signals <ieds_bench_bridge.emulator.BenchEmulator>`).
STATUS_KINDS = ("enum", "flag")
STATUS_ROLES = ("dc_bus_voltage", "inverter_temperature", "road_load")
#: The batch roles, oldest sample first: (role, sample, phase).
_BATCH_INDEX = {role: (k, p) for k, trio in enumerate(BATCH_ROLES) for p, role in enumerate(trio)}


def plant_sources(dyno_bench: bool) -> dict[str, int]:
    """Role -> index into the plant output vector (the measured quantities)."""
    j = 5 if dyno_bench else 6   # the vehicle the dyno emulates: its rotor, or the model's
    out = {
        "motor_speed": core.O_VEL, "torque_estimate": core.O_EFF, "motor_angle": core.O_POS,
        "i_d": core.O_IDQ, "i_q": core.O_IDQ + 1, "theta_e": core.O_THE,
        "shaft_torque": core.O_EFF + 5, "wheel_speed": core.O_VEL + 5,
        "wheel_angle": core.O_POS + 5, "vehicle_speed": core.O_VEL + j,
        "vehicle_angle": core.O_POS + j, "road_load": core.O_EFF + 6,
    }
    for k, role in enumerate(HARMONIC_CURRENT_ROLES):
        out[role] = core.O_HARM + k
    for k, p in enumerate("abc"):
        out[f"phase_current_{p}"] = core.O_IABC + k
    return out


def is_status_message(spec: MessageSpec, bench_map: BenchMap) -> bool:
    """Built from the state machines: it carries a state, flag or setting role, or it is
    multiplexed (its pages take turns)."""
    from ieds_bench_bridge.can.mapping import ROLES

    if spec.mux_selector is not None:
        return True
    return any(ROLES[b.role].kind in STATUS_KINDS or b.role in STATUS_ROLES
               for b in bench_map.roles_in(spec.name))


def sensor_key(signal: str, role: str | None, config: EmulatorConfig) -> str:
    """The noise/bias key of a signal: its name, else its role, else ``phase_current_a`` for
    every phase-current signal (the configuration names any of them)."""
    if signal in config.bias or signal in config.noise or role is None:
        return signal
    if role in config.bias or role in config.noise:
        return role
    if role.startswith(("phase_current_", "phase_batch_")) and role != "phase_batch_sample_period":
        return PHASE_CURRENT_KEY
    return signal


class FeedbackMap:
    """Per fast feedback message, where each payload value comes from.

    Args:
        specs: the feedback messages (DBC specs) the emulator sends.
        bench_map: the bench mapping (which role each signal serves).
        n_vector: length of the plant output vector.
        fd_rows: sub-step rows of the batch samples (oldest first).
        n_batch_cols: columns of the plant's batch.
        config: the emulator configuration (bias, noise, sample period, dyno bench).
    """

    def __init__(self, specs: Sequence[MessageSpec], bench_map: BenchMap, n_vector: int,
                 fd_rows: np.ndarray, n_batch_cols: int, config: EmulatorConfig) -> None:
        src = plant_sources(config.dyno_bench)
        self.names: list[str] = []
        self.index: dict[str, np.ndarray] = {}
        self.constant: dict[str, np.ndarray] = {}   # value where the index is -1
        self.bias: dict[str, np.ndarray] = {}
        self.noise_at: dict[str, np.ndarray] = {}
        self.noise_std: dict[str, np.ndarray] = {}
        for spec in specs:
            if is_status_message(spec, bench_map):
                continue
            roles = {b.signal: b.role for b in bench_map.roles_in(spec.name)}
            fixed = bench_map.fixed.get(spec.name, {})
            idx, const, bias, std = [], [], [], []
            for sig in spec.signals:
                role = roles.get(sig.name)
                if role is None or role == "phase_batch_sample_period":
                    idx.append(-1)
                    const.append(float(config.sample_period_us) if role is not None
                                 else float(fixed.get(sig.name, 0.0)))
                    bias.append(0.0)
                    std.append(0.0)
                    continue
                if role in _BATCH_INDEX:
                    sample, phase = _BATCH_INDEX[role]
                    idx.append(n_vector + int(fd_rows[sample]) * n_batch_cols + phase)
                elif role in src:
                    idx.append(src[role])
                else:
                    raise KeyError(f"feedback signal {spec.name}.{sig.name} (role {role}): "
                                   f"no plant source")
                const.append(0.0)
                key = sensor_key(sig.name, role, config)
                bias.append(float(config.bias.get(key, 0.0)))
                std.append(float(config.noise.get(key, 0.0)))
            self.names.append(spec.name)
            self.index[spec.name] = np.array(idx, dtype=np.int64)
            self.constant[spec.name] = np.array(const)
            self.bias[spec.name] = np.array(bias)
            s = np.array(std)
            self.noise_at[spec.name] = np.flatnonzero(s)
            self.noise_std[spec.name] = s[s != 0.0]
        # every fast message at once: one gather per tick, then a slice per message
        self.slices: dict[str, slice] = {}
        start = 0
        for name in self.names:
            n = self.index[name].size
            self.slices[name] = slice(start, start + n)
            start += n
        cat = (np.concatenate([self.index[n] for n in self.names]) if self.names
               else np.zeros(0, dtype=np.int64))
        self._take = np.maximum(cat, 0)
        self._is_const = cat < 0
        self._const = (np.concatenate([self.constant[n] for n in self.names]) if self.names
                       else np.zeros(0))
        self._bias = (np.concatenate([self.bias[n] for n in self.names]) if self.names
                      else np.zeros(0))

    def gather(self, source: np.ndarray) -> np.ndarray:
        """Every fast message's values before noise (slice with :attr:`slices`) from
        ``source`` = the plant output vector followed by its batch, flattened."""
        v = source[self._take]
        v[self._is_const] = self._const[self._is_const]
        v += self._bias
        return v

    def add_noise(self, name: str, values: np.ndarray, rng: np.random.Generator) -> None:
        """Add ``name``'s sensor noise to its ``values`` (in place, drawn in signal order)."""
        at = self.noise_at[name]
        if at.size:
            values[at] += self.noise_std[name] * rng.standard_normal(at.size)

    def values(self, name: str, source: np.ndarray, rng: np.random.Generator | None
               ) -> np.ndarray:
        """The payload values of ``name`` (signal order) from ``source``; ``rng`` draws the
        noise (None: no noise)."""
        v = self.gather(source)[self.slices[name]].copy()
        if rng is not None:
            self.add_noise(name, v, rng)
        return v


def source_vector(vector: np.ndarray, batch: np.ndarray) -> np.ndarray:
    """The gather source of :meth:`FeedbackMap.values`: output vector, then the batch."""
    return np.concatenate((vector, batch.ravel()))


def as_mapping(spec: MessageSpec, values: np.ndarray) -> Mapping[str, float]:
    """Payload values by signal name (tests, :meth:`BenchEmulator.signals`)."""
    return {s.name: float(v) for s, v in zip(spec.signals, values, strict=True)}


__all__ = ["FD_SAMPLES", "FeedbackMap", "as_mapping", "is_status_message", "plant_sources",
           "sensor_key", "source_vector"]

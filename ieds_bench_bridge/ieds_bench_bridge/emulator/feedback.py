"""What the emulated sensors report: the physical values of every feedback message from the
plant's output, with the configured bias and noise. No ROS, no bus.

The fast messages (everything but the status messages) are one gather from the plant's packed
output (:class:`~ieds_plant.plant.PlantOutput`: the ``core.O_*`` vector and the sub-step
batch) per tick; the status messages, every 10 ticks, are built from the state machines by the
emulator. Bias and noise follow the signal order of each message, drawn in the order a
signal-by-signal loop would draw them (the same numbers for the same seed).
"""
from __future__ import annotations

from collections.abc import Mapping, Sequence

import numpy as np

from ieds_bench_bridge.can.dbc import MessageSpec
from ieds_bench_bridge.emulator.config import FD_SAMPLES, PHASE_CURRENT_KEY, EmulatorConfig
from ieds_plant import core

#: Messages built from the state machines, not the plant output (see the emulator).
STATUS_MESSAGES = ("MC_Status", "DYN_Status")
#: Non-plant constants of a fast message, by signal name (set per configuration).
CONSTANT_SIGNALS = ("sample_period_us",)


def _sources(dyno_bench: bool) -> dict[str, int]:
    """Signal name -> index into the plant output vector."""
    j = 5 if dyno_bench else 6   # the vehicle the dyno emulates: its rotor, or the model's
    out = {
        "motor_speed_radps": core.O_VEL, "te_nm": core.O_EFF, "motor_angle_rad": core.O_POS,
        "i_d_a": core.O_IDQ, "i_q_a": core.O_IDQ + 1, "theta_e_rad": core.O_THE,
        "dyn_shaft_torque_nm": core.O_EFF + 5, "wheel_speed_radps": core.O_VEL + 5,
        "wheel_angle_rad": core.O_POS + 5, "vehicle_speed_radps": core.O_VEL + j,
        "vehicle_angle_rad": core.O_POS + j,
    }
    for k, h in enumerate(("d5", "q5", "d7", "q7")):
        out[f"i_{h}_a"] = core.O_HARM + k
    for k, p in enumerate("abc"):
        out[f"i_{p}_a"] = core.O_IABC + k
    return out


class FeedbackMap:
    """Per fast feedback message, where each payload value comes from.

    Args:
        specs: the feedback messages (DBC specs) the emulator sends.
        n_vector: length of the plant output vector.
        fd_rows: sub-step rows of the MC_PhaseCurrentFD samples (oldest first).
        n_batch_cols: columns of the plant's batch.
        config: the emulator configuration (bias, noise, sample period, dyno bench).
    """

    def __init__(self, specs: Sequence[MessageSpec], n_vector: int, fd_rows: np.ndarray,
                 n_batch_cols: int, config: EmulatorConfig) -> None:
        src = _sources(config.dyno_bench)
        self.names: list[str] = []
        self.index: dict[str, np.ndarray] = {}
        self.constant: dict[str, np.ndarray] = {}   # value where the index is -1
        self.bias: dict[str, np.ndarray] = {}
        self.noise_at: dict[str, np.ndarray] = {}
        self.noise_std: dict[str, np.ndarray] = {}
        for spec in specs:
            if spec.name in STATUS_MESSAGES:
                continue
            idx, const, bias, std = [], [], [], []
            for sig in spec.signals:
                name = sig.name
                if name == "sample_period_us":
                    idx.append(-1)
                    const.append(float(config.sample_period_us))
                    bias.append(0.0)
                    std.append(0.0)
                    continue
                if name.startswith("i_") and name[3:4] == "_" and name[2] in "abc" and (
                        spec.name == "MC_PhaseCurrentFD"):
                    sample = int(name.split("_")[2])          # i_a_<j>_a
                    row = int(fd_rows[sample])
                    idx.append(n_vector + row * n_batch_cols + "abc".index(name[2]))
                elif name in src:
                    idx.append(src[name])
                else:
                    raise KeyError(f"feedback signal {spec.name}.{name}: no plant source")
                const.append(0.0)
                key = name
                if key not in config.bias and key not in config.noise and name[:2] == "i_" and (
                        name[2:3] in ("a", "b", "c") and name[3:4] == "_"):
                    key = PHASE_CURRENT_KEY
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


__all__ = ["FeedbackMap", "STATUS_MESSAGES", "source_vector", "as_mapping", "FD_SAMPLES"]

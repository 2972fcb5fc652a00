"""The bridge's state topics (ROS contract v2, docs/interfaces.md) from the bench's latest
feedback. No ROS: bytes out, the node publishes them.

Per state set, one ``/ieds/state`` (``sensor_msgs/JointState``: the seven joints as the bench
sensors see them -- gear stages NaN -- then i_d, i_q, θe, i_a, i_b, i_c, the harmonic-frame
currents and ωe); every ``batch_periods`` sets one ``/ieds/motor/current_abc_batch`` with the
phase-current samples of the batch (MC_PhaseCurrentFD on the shipped DBC: 10 per set at 10 kHz)
and one ``/ieds/bench/time_reference`` (the hardware stamp against the host receive time).
Every value comes by role (:mod:`~ieds_bench_bridge.can.mapping`), NaN where the bench has no
such signal.
"""
from __future__ import annotations

import math
from collections.abc import Callable, Collection

import numpy as np

from ieds_bench_bridge.can.bridge_core import BridgeCore
from ieds_bench_bridge.can.mapping import BATCH_ROLES, HARMONIC_CURRENT_ROLES, PHASE_ROLES
from ieds_bench_bridge.emulator.config import FD_SAMPLES
from ieds_bench_bridge.stamps import TimeReferenceBuffer
from ieds_common import cdr
from ieds_common import contract as C

NAN = math.nan
_BATCH_A = tuple(trio[0] for trio in BATCH_ROLES)
_BATCH_B = tuple(trio[1] for trio in BATCH_ROLES)
_BATCH_C = tuple(trio[2] for trio in BATCH_ROLES)
_BATCH = _BATCH_A + _BATCH_B + _BATCH_C
#: the batch's newest sample (i_a, i_b, i_c): the state's i_abc
NEWEST_ROLES = (_BATCH_A[-1], _BATCH_B[-1], _BATCH_C[-1])
_STATE_ROLES = ("i_d", "i_q", "theta_e", *HARMONIC_CURRENT_ROLES)


class StateWriter:
    """The contract-v2 messages of the bridge (module docstring).

    Args:
        core: the safety core (its latest feedback values, by role: the bench mapping's).
        batch_periods: sets per batch and per time reference (N).
        source: ``TimeReference.source`` (``<interface>:<channel>``).
        batches: publish current_abc_batch.
        time_reference: publish /ieds/bench/time_reference.
    """

    def __init__(self, core: BridgeCore, batch_periods: int, source: str, *,
                 batches: bool = True, time_reference: bool = True) -> None:
        self.core = core
        bench_map = core.map
        self.batch_periods = int(batch_periods)
        self.m_state = cdr.state_buffer()
        self.batches = batches and bench_map.has("phase_batch_a_0")
        self.batch_message = bench_map.message_of("phase_batch_a_0")
        self._fixed_period_us = bench_map.batch_sample_period_us
        self._has_batch = bench_map.has("phase_batch_a_0")
        # i_d, i_q, θe, the harmonic currents, the batch's newest sample, the single sample
        self._state_locs = core.locations((*_STATE_ROLES, *NEWEST_ROLES, *PHASE_ROLES))
        self._batch_locs = core.locations(_BATCH)
        self.m_tref = TimeReferenceBuffer(source) if time_reference else None
        self._acc: cdr.BatchAccumulator | None = None
        self._dt_ns = 0
        self._sets = 0
        self._period_idx = -1

    def state(self, stamp_ns: int) -> bytes:
        """``/ieds/state`` stamped ``stamp_ns`` from the core's latest values; i_abc is the
        newest phase-current sample: the last of the batch, else the single-sample message
        (classic bench), else NaN."""
        js, v, omega_e = self.core.snapshot(self._state_locs)
        i_abc = v[10:13] if math.isnan(v[7]) else v[7:10]   # the batch's, unless it has none
        return cdr.fill_state(self.m_state, stamp_ns, js.position, js.velocity, js.effort,
                              (v[0], v[1]), v[2], i_abc, v[3:7], omega_e)

    def read_values(self, index_of: Callable[[str, str], int]) -> list[int]:
        """Take the batch samples from a row of a set's values (:meth:`batch` ``values``,
        ROS direct) instead of the core. ``index_of(message, signal)`` is where a signal
        lies in the engine's values; returns the engine indices the row holds (-1: NaN):
        the batch samples, then the sample period."""
        pick = [index_of(m, s) if m is not None and s is not None else -1
                for m, s in self._batch_locs]
        m, s = self.core.locations(("phase_batch_sample_period",))[0]
        pick.append(index_of(m, s) if m is not None and s is not None else -1)
        self._period_idx = len(pick) - 1
        return pick

    def batch(self, stamp_ns: int, members: Collection[str], periods: int = 1,
              values: np.ndarray | None = None) -> tuple[bytes, ...]:
        """The batch messages this set finishes (its batch samples, the last one at
        ``stamp_ns``; ``periods`` since the previous set, from the alive counters): none,
        or one every ``batch_periods`` sets (a short one first when a set is missing, so
        every batch is contiguous). ``values``: the set's values (:meth:`read_values`), else
        the core's latest."""
        if not self.batches or self.batch_message not in members:
            return ()
        core = self.core
        if values is None and not core.received("phase_batch_a_0"):
            return ()
        if self._fixed_period_us is not None:
            period_us: float = self._fixed_period_us
        elif values is not None:
            period_us = float(values[self._period_idx])
        else:
            period_us = core.value("phase_batch_sample_period")
        dt_ns = int(period_us) * 1000
        out: tuple[bytes, ...] = ()
        if self._acc is None or dt_ns != self._dt_ns:
            if self._acc is not None:
                rest = self._acc.flush()
                out = (rest,) if rest is not None else ()
            self._dt_ns = dt_ns
            self._acc = cdr.BatchAccumulator(C.ABC_BATCH_NAMES, FD_SAMPLES, self.batch_periods,
                                             dt_ns)
        first = stamp_ns - (FD_SAMPLES - 1) * dt_ns     # the last sample is at the stamp
        if values is None:
            v = core.gather(self._batch_locs)
        else:
            v = values[:self._period_idx].tolist()
        n = FD_SAMPLES
        return out + self._acc.add(first, v[:n], v[n:2 * n], v[2 * n:], follows=periods == 1)

    def flush(self) -> tuple[bytes, ...]:
        """The samples gathered but not yet sent (end of a run)."""
        rest = self._acc.flush() if self._acc is not None else None
        return (rest,) if rest is not None else ()

    def time_reference(self, stamp_ns: int, hw_s: float, host_rx_ns: int) -> bytes | None:
        """``/ieds/bench/time_reference`` of every ``batch_periods``-th set (None between)."""
        self._sets += 1
        if self.m_tref is None or (self._sets - 1) % self.batch_periods:
            return None
        return self.m_tref.bytes_for(stamp_ns, int(hw_s * 1e9), host_rx_ns)

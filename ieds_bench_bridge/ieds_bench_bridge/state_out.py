"""The bridge's state topics (ROS contract v2, docs/interfaces.md) from the bench's latest
feedback. No ROS: bytes out, the node publishes them.

Per state set, one ``/ieds/state`` (``sensor_msgs/JointState``: the seven joints as the bench
sensors see them -- gear stages NaN -- then i_d, i_q, θe, i_a, i_b, i_c, the harmonic-frame
currents and ωe); every ``batch_periods`` sets one ``/ieds/motor/current_abc_batch`` with the
phase-current samples of MC_PhaseCurrentFD (10 per set at 10 kHz) and one
``/ieds/bench/time_reference`` (the hardware stamp against the host receive time).
"""
from __future__ import annotations

import math
from collections.abc import Iterable

from ieds_bench_bridge.can.bridge_core import BridgeCore
from ieds_bench_bridge.emulator.config import FD_SAMPLES
from ieds_bench_bridge.stamps import TimeReferenceBuffer
from ieds_common import cdr
from ieds_common import contract as C

NAN = math.nan
_FD_A = tuple(f"i_a_{j}_a" for j in range(FD_SAMPLES))
_FD_B = tuple(f"i_b_{j}_a" for j in range(FD_SAMPLES))
_FD_C = tuple(f"i_c_{j}_a" for j in range(FD_SAMPLES))
_HARMONIC = ("i_d5_a", "i_q5_a", "i_d7_a", "i_q7_a")


class StateWriter:
    """The contract-v2 messages of the bridge (module docstring).

    Args:
        core: the safety core (its latest feedback values).
        batch_periods: sets per batch and per time reference (N).
        source: ``TimeReference.source`` (``<interface>:<channel>``).
        batches: publish current_abc_batch.
        time_reference: publish /ieds/bench/time_reference.
    """

    def __init__(self, core: BridgeCore, batch_periods: int, source: str, *,
                 batches: bool = True, time_reference: bool = True) -> None:
        self.core = core
        self.batch_periods = int(batch_periods)
        self.m_state = cdr.state_buffer()
        self.batches = batches
        self.m_tref = TimeReferenceBuffer(source) if time_reference else None
        self._acc: cdr.BatchAccumulator | None = None
        self._dt_ns = 0
        self._sets = 0

    def state(self, stamp_ns: int) -> bytes:
        """``/ieds/state`` stamped ``stamp_ns`` from the core's latest values."""
        core = self.core
        js = core.joint_states()
        dq = core.latest("MC_CurrentDQ")
        hc = core.latest("MC_HarmonicCurrent")
        i_dq = (dq["i_d_a"], dq["i_q_a"]) if dq is not None else (NAN, NAN)
        theta = dq["theta_e_rad"] if dq is not None else NAN
        harmonic = tuple(hc[k] for k in _HARMONIC) if hc is not None else (NAN,) * 4
        return cdr.fill_state(self.m_state, stamp_ns, js.position, js.velocity, js.effort,
                              i_dq, theta, self._i_abc(), harmonic, core.omega_e_radps())

    def _i_abc(self) -> tuple[float, float, float]:
        """The newest phase-current sample: the last of MC_PhaseCurrentFD, else
        MC_PhaseCurrent (classic bench), else NaN."""
        core = self.core
        fd = core.latest("MC_PhaseCurrentFD")
        if fd is not None:
            return fd[_FD_A[-1]], fd[_FD_B[-1]], fd[_FD_C[-1]]
        pc = core.latest("MC_PhaseCurrent")
        if pc is not None:
            return pc["i_a_a"], pc["i_b_a"], pc["i_c_a"]
        return NAN, NAN, NAN

    def batch(self, stamp_ns: int, members: Iterable[str], periods: int = 1
              ) -> tuple[bytes, ...]:
        """The batch messages this set finishes (its MC_PhaseCurrentFD samples, the last one
        at ``stamp_ns``; ``periods`` since the previous set, from the alive counters): none,
        or one every ``batch_periods`` sets (a short one first when a set is missing, so
        every batch is contiguous)."""
        if not self.batches or "MC_PhaseCurrentFD" not in members:
            return ()
        fd = self.core.latest("MC_PhaseCurrentFD")
        if fd is None:
            return ()
        dt_ns = int(fd["sample_period_us"]) * 1000
        out: tuple[bytes, ...] = ()
        if self._acc is None or dt_ns != self._dt_ns:
            if self._acc is not None:
                rest = self._acc.flush()
                out = (rest,) if rest is not None else ()
            self._dt_ns = dt_ns
            self._acc = cdr.BatchAccumulator(C.ABC_BATCH_NAMES, FD_SAMPLES, self.batch_periods,
                                             dt_ns)
        first = stamp_ns - (FD_SAMPLES - 1) * dt_ns     # the last sample is at the stamp
        return out + self._acc.add(first, [fd[k] for k in _FD_A], [fd[k] for k in _FD_B],
                                   [fd[k] for k in _FD_C], follows=periods == 1)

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

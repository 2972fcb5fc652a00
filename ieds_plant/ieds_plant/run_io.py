"""What the plant node's run loops share with the node, ROS-free: the newest command
(:class:`CommandInbox`), the dynamometer loads by stamp (:class:`LoadSchedule`) and the
node's side of the loops (:class:`PlantPort`, what :mod:`ieds_plant.lockstep_run` and
:mod:`ieds_plant.realtime_run` call).
"""
from __future__ import annotations

import bisect
import math
from collections.abc import Sequence
from typing import TYPE_CHECKING, Any, Protocol

import numpy as np

from ieds_common.contract import COMMAND_HARMONIC, COMMAND_INDEX
from ieds_common.lockstep import LockstepServer, Spinner, Stop
from ieds_plant.node_settings import PlantNodeSettings
from ieds_plant.run_stats import RunStats
from ieds_plant.supervisor import SupervisorEvent, TorqueSupervisor

if TYPE_CHECKING:
    from ieds_plant.plant import Plant, PlantOutput

_T_REF = COMMAND_INDEX["t_ref"]
_LOAD = COMMAND_INDEX["load_assumed"]


class CommandInbox:
    """The newest command (``/ieds/command``) the plant holds.

    Attributes:
        stamp: stamp of the state it answers [ns] (-1: none yet).
        t_ref: torque reference [N·m].
        load_assumed: the load the command assumes [N·m] (lockstep load check).
        hv: (4,) harmonic-frame voltages u_d5, u_q5, u_d7, u_q7 [V].
        rx_ns: steady time it arrived [ns].
        count: commands taken; bad: commands refused (not finite, or older than the newest).
    """

    __slots__ = ("stamp", "t_ref", "load_assumed", "hv", "rx_ns", "count", "bad")

    def __init__(self) -> None:
        self.stamp = -1
        self.t_ref = 0.0
        self.load_assumed = 0.0
        self.hv = np.zeros(4)
        self.rx_ns = 0
        self.count = 0
        self.bad = 0

    def put(self, stamp: int, position: Sequence[float] | np.ndarray, rx_ns: int) -> bool:
        """Take one command's values (``position`` of /ieds/command, an array or a tuple);
        False (counted in :attr:`bad`) for a non-finite value or a stamp older than the
        newest."""
        t_ref = float(position[_T_REF])
        hv = position[COMMAND_HARMONIC]
        # one sum is finite only if every voltage is (a 1e308 overflow is refused too)
        if stamp < self.stamp or not math.isfinite(t_ref + hv[0] + hv[1] + hv[2] + hv[3]):
            self.bad += 1
            return False
        self.t_ref = t_ref
        self.load_assumed = float(position[_LOAD])
        self.hv[:] = hv
        self.stamp = stamp
        self.rx_ns = rx_ns
        self.count += 1
        return True


class LoadSchedule:
    """Dynamometer load commands (``/ieds/bench/load_torque``) by stamp: the load of a period
    is the newest one stamped at or before it (DDS does not order topics: a load may arrive
    before the period it belongs to)."""

    __slots__ = ("load", "stamp", "_pending")

    def __init__(self, initial_nm: float) -> None:
        self.load = float(initial_nm)
        self.stamp = -1
        self._pending: list[tuple[int, float]] = []

    def add(self, stamp: int, torque_nm: float) -> None:
        bisect.insort(self._pending, (int(stamp), float(torque_nm)))

    def update(self, t_ns: int) -> float:
        """Apply the pending loads stamped <= ``t_ns``; returns the load [N·m]."""
        p = self._pending
        while p and p[0][0] <= t_ns:
            self.stamp, self.load = p.pop(0)
        return self.load


class PlantPort(Protocol):
    """The plant node as its run loops see it (attributes and calls; no rclpy here)."""

    settings: PlantNodeSettings
    plant: Plant
    supervisor: TorqueSupervisor
    stats: RunStats
    cmd: CommandInbox
    loads: LoadSchedule
    loop: Spinner
    stop: Stop
    ls: LockstepServer
    period_ns: int
    active: bool
    end_reason: str | None
    recorder_progress: int

    def publish_state(self, out: PlantOutput, stamp: int) -> None:
        """``/ieds/state`` of the period ending at ``stamp``."""

    def publish_rest(self, out: PlantOutput, stamp: int) -> None:
        """The period's samples into the batches (sent every N periods, with ``/clock`` in
        lockstep)."""

    def flush(self, stamp: int) -> None:
        """At the end: the short batches left and the last ``/clock``."""

    def pause(self) -> int:
        """Lifecycle inactive: hold until active again; returns the paused time [ns]."""

    def apply_pending_params(self) -> None:
        """Rebuild the plant with accepted new parameters (between periods)."""

    def diagnose(self, stamp: int, level: int | None = None, message: str | None = None,
                 extra: dict[str, Any] | None = None, full: bool = True) -> None:
        """``/diagnostics`` now."""

    def progress(self, t_s: float, rate: float) -> None:
        """The progress line (``IEDS_PROGRESS``)."""

    def event(self, ev: SupervisorEvent, stamp: int, k: int) -> None:
        """A supervisor state change, reported at once."""

    def finish(self, stamp: int, reason: str) -> None:
        """Final diagnostics and the summary line."""

    def log_info(self, text: str) -> None: ...

"""The plant's torque supervisor: command freshness and the torque actually applied (ROS-free).

It sits beside the model because it is the motor controller's behaviour when commands stop
(docs/ros.md *faults*); the plant node calls it once per loop period on the steady clock.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

NS = 1_000_000_000

FALLBACKS = ("zero_ramp", "hold", "zero")


@dataclass
class SupervisorEvent:
    """A state change of :class:`TorqueSupervisor` (for diagnostics)."""

    kind: str            # "timeout" | "resumed" | "resume_done"
    now_ns: int
    last_rx_ns: int
    message: str


class TorqueSupervisor:
    """Command freshness and the torque actually applied to the motor controller.

    ``update(now_ns, command_nm, last_rx_ns)`` once per loop period (steady-clock times):

    - ``ok``: the command passes through;
    - when ``now - last_rx > timeout_s`` the state becomes ``fault`` (event ``timeout``) and
      the applied torque follows the fallback: ``zero_ramp`` (towards 0 at ``ramp_nm_per_s``),
      ``hold`` (last applied value) or ``zero`` (at once);
    - when a command newer than the fault arrives the state becomes ``resuming`` (event
      ``resumed``): the applied torque moves from where the fallback left it towards the
      command at ``resume_nm_per_s`` at most, and passes through again once it has caught up
      (event ``resume_done``). So the step between two periods never exceeds
      ``max(ramp, resume) x period`` around a fault (the bound the fault test checks).
    """

    def __init__(self, period_s: float, timeout_s: float, fallback: str = "zero_ramp",
                 ramp_nm_per_s: float = 400.0, resume_nm_per_s: float = 400.0) -> None:
        if fallback not in FALLBACKS:
            raise ValueError(f"fallback must be one of {', '.join(FALLBACKS)}, got {fallback!r}")
        self.period_s = period_s
        self.timeout_ns = int(timeout_s * NS)
        self.fallback = fallback
        self.ramp = ramp_nm_per_s * period_s
        self.resume = resume_nm_per_s * period_s
        self.state = "ok"
        self.applied = 0.0
        self.faults = 0
        self.fault_since_ns = 0
        #: largest |change| of the applied torque between two periods since the last timeout,
        #: while in fault or resuming (the bumpless bound) [N·m]
        self.fault_max_step = 0.0

    def start(self, torque_nm: float) -> None:
        """Begin with ``torque_nm`` applied (the first command)."""
        self.applied = float(torque_nm)
        self.state = "ok"

    @property
    def harmonics_enabled(self) -> bool:
        """Harmonic voltages are applied only while the command stream is healthy."""
        return self.state != "fault"

    def update(self, now_ns: int, command_nm: float, last_rx_ns: int
               ) -> tuple[float, SupervisorEvent | None]:
        ev = None
        before = self.state
        if self.state != "fault" and now_ns - last_rx_ns > self.timeout_ns:
            self.state = "fault"
            self.faults += 1
            self.fault_since_ns = now_ns
            self.fault_max_step = 0.0
            ev = SupervisorEvent("timeout", now_ns, last_rx_ns,
                                 f"no command for {(now_ns - last_rx_ns) / 1e6:.2f} ms "
                                 f"(timeout {self.timeout_ns / 1e6:.2f} ms): fallback "
                                 f"{self.fallback}")
        elif self.state == "fault" and last_rx_ns > self.fault_since_ns:
            self.state = "resuming"
            ev = SupervisorEvent("resumed", now_ns, last_rx_ns,
                                 f"commands back after {(now_ns - self.fault_since_ns) / 1e6:.1f}"
                                 f" ms: ramping to the command at {self.resume / self.period_s:g}"
                                 f" N·m/s")
        a = self.applied
        if self.state == "ok":
            a = command_nm
        elif self.state == "fault":
            if self.fallback == "zero":
                a = 0.0
            elif self.fallback == "zero_ramp":
                a = a - math.copysign(min(abs(a), self.ramp), a)
        else:  # resuming
            d = command_nm - a
            if abs(d) <= self.resume:
                a = command_nm
                self.state = "ok"
                ev = ev or SupervisorEvent("resume_done", now_ns, last_rx_ns,
                                           "torque caught up with the command")
            else:
                a += math.copysign(self.resume, d)
        if before != "ok" or self.state != "ok":
            self.fault_max_step = max(self.fault_max_step, abs(a - self.applied))
        self.applied = a
        return a, ev

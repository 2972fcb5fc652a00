"""Per-component health of the bridge for ``/diagnostics`` (ROS-free).

:class:`BridgeHealth` turns what the bridge already knows -- the safety core's
:meth:`~ieds_bench_bridge.can.bridge_core.BridgeCore.diagnostics` and the bus counters of
:func:`~ieds_bench_bridge.can.bus.bus_stats` -- into one state per component, by the
diagnostic_msgs conventions:

============  ===============================================================================
component     level
============  ===============================================================================
can_bus       ERROR bus-off (core in FAULT); WARN frames lost, rejected or not sent, or bus
              errors, since the previous report; OK active; OK "closed" without a bus
mc_link       ERROR a motor-controller fault; WARN an MC_* feedback message stale; OK fresh
dyno_link     ERROR a dynamometer fault; WARN a DYN_* feedback message stale; OK fresh
watchdog      ERROR the watchdog tripped (latched until the next arm or reset); OK otherwise,
              with the command age and the trip count
dds_loop      WARN state sets incomplete, messages malformed or publishing failed since the
              previous report; OK "active" / "inactive (lifecycle)" (:meth:`dds_loop`)
============  ===============================================================================

Counters are compared with the previous call, so a WARN says what happened *since the last
report* and clears by itself; levels only change on a real change, which the
:class:`~ieds_common.diagnostics.DiagnosticsBoard` logs once.
"""
from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Any

from ieds_common.diagnostics import ERROR, OK, WARN

#: The bridge's bus-side components (:meth:`BridgeHealth.evaluate`), in publishing order.
COMPONENTS = ("can_bus", "mc_link", "dyno_link", "watchdog")
_LOOP_COUNTERS = ("incomplete_sets", "bad_messages", "publish_errors")
_LOOP_KEYS = ("sets_published", "ros_commands", "ros_commands_inactive", "command_gap_ms_p99",
              "main_loop_gap_ms_max", "latency_cmd_to_frame_ms_p99", "mode")

_BUS_COUNTERS = ("frames_lost", "frames_rx_rejected", "tx_errors")


@dataclass(frozen=True)
class Health:
    """One component's state: level (0 OK, 1 WARN, 2 ERROR), message, key-values."""

    level: int
    message: str
    values: dict[str, Any] = field(default_factory=dict)
    #: another line already says it (the supervisor's wait for the first frames): not logged
    quiet: bool = False


def _split(text: Any) -> list[str]:
    return [s for s in str(text or "").split(",") if s]


class BridgeHealth:
    """Component states from the core's diagnostics and the bus counters (see module)."""

    def __init__(self) -> None:
        self._prev: dict[str, float] = {}

    def _delta(self, key: str, value: float) -> float:
        d = value - self._prev.get(key, value)
        self._prev[key] = value
        return d

    def evaluate(self, core: Mapping[str, Any], bus: Mapping[str, Any] | None
                 ) -> dict[str, Health]:
        """The states of :data:`COMPONENTS`.

        Args:
            core: :meth:`BridgeCore.diagnostics` output (``state``, ``values`` with ``stale``,
                ``faults``, ``error``, ``command_age_s``, counters, ``bus_errors.*``,
                ``age_s.*``).
            bus: the bridge's bus counters (``frames_tx``, ``frames_rx_accepted``,
                ``frames_rx_rejected``, ``frames_lost``, ``tx_errors``, ``bus_load_pct``), or
                None when the bus is closed.
        """
        v = core["values"]
        state = str(core["state"])
        stale = _split(v.get("stale"))
        faults = _split(v.get("faults"))
        error = str(v.get("error") or "")
        return {
            "can_bus": self._can_bus(state, error, v, bus),
            "mc_link": self._link("MC_", "motor controller", stale, faults, v),
            "dyno_link": self._link("DYN_", "dynamometer", stale, faults, v),
            "watchdog": self._watchdog(error, v),
        }

    def dds_loop(self, stats: Mapping[str, Any], lifecycle: str) -> Health:
        """The ROS side of the bridge from its counters (``sets_published``,
        ``incomplete_sets``, ``bad_messages``, ``publish_errors``, ...) and lifecycle state."""
        vals = {k: stats.get(k, 0) for k in (*_LOOP_KEYS, *_LOOP_COUNTERS)}
        vals["lifecycle"] = lifecycle
        new = {k: self._delta(k, float(stats.get(k, 0) or 0)) for k in _LOOP_COUNTERS}
        parts = [f"{int(n)} {k.replace('_', ' ')}" for k, n in new.items() if n > 0]
        if parts:
            return Health(WARN, "since the last report: " + ", ".join(parts), vals)
        return Health(OK, "active" if lifecycle == "active" else f"{lifecycle} (lifecycle)",
                      vals)

    def _can_bus(self, state: str, error: str, v: Mapping[str, Any],
                 bus: Mapping[str, Any] | None) -> Health:
        bus_errors = sum(int(n) for k, n in v.items() if k.startswith("bus_errors."))
        new_bus_errors = self._delta("bus_errors", bus_errors)
        if bus is None:
            return Health(OK, "closed", {"bus_errors": bus_errors})
        vals = {k: bus.get(k, 0) for k in ("frames_tx", "frames_rx_accepted", *_BUS_COUNTERS,
                                           "bus_load_pct")}
        vals["bus_errors"] = bus_errors
        vals["bus_off"] = v.get("bus_off", 0)
        new = {k: self._delta(k, float(bus.get(k, 0) or 0)) for k in _BUS_COUNTERS}
        if state == "FAULT":
            return Health(ERROR, error or "bus-off", vals)
        parts = [f"{int(n)} {k.replace('_', ' ')}" for k, n in new.items() if n > 0]
        if new_bus_errors > 0:
            parts.append(f"{int(new_bus_errors)} bus errors")
        if parts:
            return Health(WARN, "since the last report: " + ", ".join(parts), vals)
        return Health(OK, "active", vals)

    @staticmethod
    def _link(prefix: str, who: str, stale: list[str], faults: list[str],
              v: Mapping[str, Any]) -> Health:
        mine = [n for n in stale if n.startswith(prefix)]
        own_faults = [f for f in faults if f.startswith(who)]
        vals: dict[str, Any] = {k[len("age_s."):]: a for k, a in v.items()
                                if k.startswith("age_s." + prefix)}
        vals["stale"] = ",".join(mine)
        vals["faults"] = ",".join(own_faults)
        if own_faults:
            return Health(ERROR, ", ".join(own_faults), vals)
        if mine and all(v.get(f"age_s.{n}") == "never" for n in mine):
            return Health(WARN, "waiting for the first frames: " + ", ".join(mine), vals,
                          quiet=True)
        if mine:
            return Health(WARN, "stale feedback: " + ", ".join(mine), vals)
        return Health(OK, "feedback fresh", vals)

    def _watchdog(self, error: str, v: Mapping[str, Any]) -> Health:
        trips = int(v.get("watchdog_trips", 0) or 0)
        vals = {"watchdog_trips": trips, "command_age_s": v.get("command_age_s", "none"),
                "state": v.get("state", "")}
        self._delta("watchdog_trips", trips)
        if "watchdog" in error:
            return Health(ERROR, error, vals)
        return Health(OK, "armed: commands fresh" if v.get("state") == "ARMED"
                      else "not armed", vals)


__all__ = ["COMPONENTS", "BridgeHealth", "Health"]

"""The bridge's per-component health (``can/health.py``): hand-built core diagnostics and bus
counters in, the diagnostic_msgs level of each component out (a real core whose watchdog
trips: ``test_bridge_core.py``)."""
from __future__ import annotations

from typing import Any

from ieds_bench_bridge.can.health import COMPONENTS, BridgeHealth
from ieds_common.diagnostics import ERROR, OK, WARN


def _core(state: str = "ARMED", **values: Any) -> dict[str, Any]:
    v: dict[str, Any] = {"state": state, "error": "", "stale": "", "faults": "",
                         "command_age_s": 0.001, "watchdog_trips": 0, "bus_off": 0,
                         "age_s.MC_Feedback1": 0.001, "age_s.DYN_Feedback": 0.002}
    v.update(values)
    return {"state": state, "values": v}


def _bus(**counts: float) -> dict[str, float]:
    b = {"frames_tx": 1000.0, "frames_rx_accepted": 4000.0, "frames_rx_rejected": 0.0,
         "frames_lost": 0.0, "tx_errors": 0.0, "bus_load_pct": 65.9}
    b.update(counts)
    return b


def levels(h: dict) -> dict[str, int]:
    return {k: x.level for k, x in h.items()}


def test_all_ok_then_losses_warn_once_and_clear() -> None:
    hb = BridgeHealth()
    first = hb.evaluate(_core(), _bus())
    assert tuple(first) == COMPONENTS and set(levels(first).values()) == {OK}
    assert first["can_bus"].values["bus_load_pct"] == 65.9
    lossy = hb.evaluate(_core(), _bus(frames_lost=3.0, frames_rx_rejected=1.0))
    assert lossy["can_bus"].level == WARN
    assert "3 frames lost" in lossy["can_bus"].message
    assert "1 frames rx rejected" in lossy["can_bus"].message
    again = hb.evaluate(_core(), _bus(frames_lost=3.0, frames_rx_rejected=1.0))
    assert again["can_bus"].level == OK          # nothing new since the last report


def test_links_split_staleness_and_faults_by_device() -> None:
    h = BridgeHealth().evaluate(
        _core(stale="MC_Feedback1,MC_Status", faults="dynamometer overspeed"), _bus())
    assert h["mc_link"].level == WARN and "MC_Feedback1, MC_Status" in h["mc_link"].message
    assert h["dyno_link"].level == ERROR and h["dyno_link"].message == "dynamometer overspeed"
    assert h["mc_link"].values["MC_Feedback1"] == 0.001
    assert "DYN_Feedback" not in h["mc_link"].values


def test_bus_off_is_an_error_and_a_closed_bus_is_ok() -> None:
    hb = BridgeHealth()
    h = hb.evaluate(_core("FAULT", error="bus-off: zero torque", bus_off=1), _bus())
    assert h["can_bus"].level == ERROR and "bus-off" in h["can_bus"].message
    assert hb.evaluate(_core("DISARMED"), None)["can_bus"].message == "closed"


def test_dds_loop_warns_on_incomplete_sets_and_reports_the_lifecycle() -> None:
    hb = BridgeHealth()
    st = {"sets_published": 100, "incomplete_sets": 0, "bad_messages": 0, "publish_errors": 0}
    assert hb.dds_loop(st, "active").level == OK
    h = hb.dds_loop({**st, "incomplete_sets": 2}, "active")
    assert h.level == WARN and "2 incomplete sets" in h.message
    h = hb.dds_loop({**st, "incomplete_sets": 2}, "inactive")
    assert h.level == OK and h.message == "inactive (lifecycle)" and h.values["lifecycle"] == \
        "inactive"


def test_a_link_waiting_for_its_first_frames_is_a_quiet_warn() -> None:
    hb = BridgeHealth()
    waiting = hb.evaluate(_core(stale="MC_Feedback1,MC_Status", **{
        "age_s.MC_Feedback1": "never", "age_s.MC_Status": "never"}), _bus())
    assert waiting["mc_link"].level == WARN and waiting["mc_link"].quiet
    assert waiting["mc_link"].message == "waiting for the first frames: MC_Feedback1, MC_Status"
    # one of them came and went stale: a stale link, said as such
    lost = hb.evaluate(_core(stale="MC_Feedback1,MC_Status", **{
        "age_s.MC_Feedback1": 0.05, "age_s.MC_Status": "never"}), _bus())
    assert lost["mc_link"].level == WARN and not lost["mc_link"].quiet
    assert lost["mc_link"].message.startswith("stale feedback: ")

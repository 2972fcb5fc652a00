"""The plant node's real-time loop without ROS and without wall time: the model of the inverter
behind CAN on a late command.

The loop (:func:`ieds_plant.realtime_run.run_realtime`) runs on a virtual steady clock: the fake
node's loop advances it to the next answer of a scripted controller (or by the time asked for),
so every period's timing is exact and the test is deterministic whatever the machine does. The
oracle is the script itself: which command was the newest one held at each tick.
"""
from __future__ import annotations

import heapq
from typing import Any

import numpy as np
import pytest

from ieds_common.contract import COMMAND_INDEX
from ieds_common.lockstep import LockstepServer
from ieds_plant import realtime_run
from ieds_plant.node_settings import BENCH_WATCHDOG_MS, PlantNodeSettings
from ieds_plant.run_io import CommandInbox, LoadSchedule
from ieds_plant.run_stats import RunStats
from ieds_plant.supervisor import TorqueSupervisor

PERIOD_NS = 1_000_000
WALL0_NS = 1_700_000_000 * 10**9


def t_ref(k: int) -> float:
    """The scripted controller's answer to state k [N*m]: which command a period applied can
    be read back from the torque."""
    return 100.0 + 0.01 * k


class VirtualTime:
    """``time`` for the loop module: a steady clock the fake loop moves."""

    def __init__(self) -> None:
        self.now = 10**12

    def monotonic_ns(self) -> int:
        return self.now

    def monotonic(self) -> float:
        return self.now / 1e9

    def time_ns(self) -> int:
        return WALL0_NS + self.now


class FakePlant:
    """Records the torque each period applies; the output carries nothing else of use."""

    def __init__(self) -> None:
        self.applied: list[float] = []

    def reset(self, *_: Any) -> float:
        return 40.0

    def step(self, torque: float, hv: Any, load: float) -> Any:
        self.applied.append(float(torque))
        return type("Out", (), {"voltage_saturated": False})()


class FakeNode:
    """The :class:`~ieds_plant.run_io.PlantPort` of the loop, with a scripted controller:
    ``delay(k)`` is how long the answer to state k takes [ns] (None: no answer); its torque
    is :func:`t_ref` (k)."""

    def __init__(self, clock: VirtualTime, delay: Any, duration_s: float,
                 timeout_ms: float = BENCH_WATCHDOG_MS) -> None:
        self.clock = clock
        self.delay = delay
        self.settings = PlantNodeSettings(mode="realtime", duration_s=duration_s,
                                          command_timeout_ms=timeout_ms,
                                          diagnostics_period_s=60.0, progress_period_s=0.0)
        self.plant = FakePlant()
        self.supervisor = TorqueSupervisor(1e-3, timeout_ms * 1e-3, "zero_ramp", 400.0, 400.0)
        self.stats = RunStats()
        self.cmd = CommandInbox()
        self.loads = LoadSchedule(0.0)
        self.loop = self
        self.stop = False
        self.ls = LockstepServer("plant_node", 5.0, self, False, lambda m: None)
        self.period_ns = PERIOD_NS
        self.active = True
        self.end_reason: str | None = None
        self.recorder_progress = -1
        self.base: int | None = None
        self.answers: list[tuple[int, int]] = []     # heap of (arrival, stamp)
        self.events: list[tuple[str, int]] = []
        self.finished: tuple[int, str] | None = None

    # the controller
    def publish_state(self, out: Any, stamp: int) -> None:
        if self.base is None:
            self.base = stamp
        k = (stamp - self.base) // PERIOD_NS
        d = self.delay(k)
        if d is not None:
            heapq.heappush(self.answers, (self.clock.now + d, stamp))

    # the loop (spinner)
    def spin_once(self, timeout_ns: int, triggers_only: bool = False) -> int:
        end = self.clock.now + max(int(timeout_ns), 1)
        if self.answers and self.answers[0][0] <= end:
            arrival, stamp = heapq.heappop(self.answers)
            self.clock.now = max(self.clock.now, arrival)
            k = (stamp - self.base) // PERIOD_NS
            pos = np.zeros(len(COMMAND_INDEX))
            pos[COMMAND_INDEX["t_ref"]] = t_ref(k)
            self.cmd.put(stamp, pos, self.clock.now)
            return 1
        self.clock.now = end
        return 0

    def housekeeping(self, force: bool = False) -> int:
        return 0

    # the rest of the port
    def publish_rest(self, out: Any, stamp: int) -> None:
        pass

    def flush(self, stamp: int) -> None:
        pass

    def pause(self) -> int:
        return 0

    def apply_pending_params(self) -> None:
        pass

    def diagnose(self, *_: Any, **__: Any) -> None:
        pass

    def progress(self, t_s: float, rate: float) -> None:
        pass

    def event(self, ev: Any, stamp: int, k: int) -> None:
        self.events.append((ev.kind, k))

    def finish(self, stamp: int, reason: str) -> None:
        self.finished = (stamp, reason)

    def log_info(self, text: str) -> None:
        pass


def run(monkeypatch, delay, duration_s: float, **kw: Any) -> FakeNode:
    clock = VirtualTime()
    monkeypatch.setattr(realtime_run, "time", clock)
    node = FakeNode(clock, delay, duration_s, **kw)
    realtime_run.run_realtime(node)
    assert node.finished is not None and node.finished[1] == "duration reached"
    return node


ON_TIME = 200_000        # the answer 0.2 periods after its state


def test_answers_on_time_nothing_late(monkeypatch) -> None:
    node = run(monkeypatch, lambda k: ON_TIME, 0.2)
    st = node.stats
    assert st.steps == 200 and st.late_commands == st.deadline_misses == 0
    # period k (k = 1..) applies the answer to the state published at its start, k - 1
    assert node.plant.applied[1:] == [t_ref(k) for k in range(200)]
    assert node.supervisor.faults == 0


def test_a_late_answer_holds_the_newest_command_and_counts_once(monkeypatch) -> None:
    """The answer to state 50 comes 1.5 periods late: period 51 runs on the answer to state 49
    (the newest the inverter holds: a late command, graded), no fallback; the late answer is
    then the newest for period 52, so the torque goes on from there."""
    node = run(monkeypatch, lambda k: 1_500_000 if k == 50 else ON_TIME, 0.2)
    st = node.stats
    assert st.late_commands == 1 and st.deadline_misses == 1 and st.overruns == 0
    applied = node.plant.applied
    assert applied[51] == t_ref(49)          # the newest held, not zero
    assert applied[50] == t_ref(49) and applied[52] == t_ref(51)
    assert node.supervisor.faults == 0 and node.events == []
    summary = st.summary("realtime", 1e-3, node.supervisor, {})
    assert summary["late_command_pct"] == pytest.approx(100.0 / 200)


def test_silence_below_the_watchdog_age_holds_the_torque(monkeypatch) -> None:
    """60 ms without an answer, watchdog 100 ms: 60 late commands, the last command held
    throughout, no fallback (the old model fell back after 2 periods)."""
    node = run(monkeypatch, lambda k: None if 100 <= k < 160 else ON_TIME, 0.3)
    st = node.stats
    assert st.late_commands == 60
    assert node.plant.applied[101:161] == [t_ref(99)] * 60
    assert node.supervisor.faults == 0 and node.events == []


def test_silence_beyond_the_watchdog_age_falls_back(monkeypatch) -> None:
    """150 ms without an answer: at the watchdog age after the last command the torque goes to
    the fallback (zero ramp, 0.4 N*m per period), and back to the command bumplessly."""
    node = run(monkeypatch, lambda k: None if 100 <= k < 250 else ON_TIME, 0.5)
    kinds = [kind for kind, _ in node.events]
    assert kinds == ["timeout", "resumed", "resume_done"] and node.supervisor.faults == 1
    # the last answer (to state 99, published at tick 98) came 0.2 ms after tick 98; a tick
    # without a fresh answer looks 0.3 periods of grace later: tick k sees an age of
    # (k - 98) + 0.3 - 0.2 ms, beyond 100 ms first at k = 198 (events carry the step count)
    i_fault = next(k for kind, k in node.events if kind == "timeout")
    assert i_fault == 198 + 1
    applied = np.array(node.plant.applied)        # applied[i]: the step of tick i - 1
    assert np.all(applied[101:i_fault] == t_ref(99))            # held until the watchdog age
    assert applied[i_fault] == pytest.approx(t_ref(99) - 0.4)   # then the zero ramp
    i_done = next(k for kind, k in node.events if kind == "resume_done")
    assert np.abs(np.diff(applied[i_fault - 1:i_done + 1])).max() <= 0.4 + 1e-9
    assert node.supervisor.fault_max_step <= 0.4 + 1e-9
    assert node.stats.late_commands == 150


def test_watchdog_age_is_the_benchs() -> None:
    """The simulated inverter's watchdog is the emulated bench's (one number: the bridge's
    watchdog age of the emulated bench profiles and the emulator's own MC command timeout)."""
    import yaml

    from ieds_bench_bridge.emulator.config import EmulatorConfig
    from ieds_tools.launch import resolve_param_file

    for ref in ("ieds_bench_bridge:config/bench_sim_can.yaml",
                "ieds_bench_bridge:config/bench_local.yaml"):
        prof = yaml.safe_load(resolve_param_file(ref).read_text())
        assert prof["watchdog_age_ms"] == BENCH_WATCHDOG_MS, ref
    assert EmulatorConfig().mc_command_timeout_s * 1e3 == BENCH_WATCHDOG_MS
    cfg = yaml.safe_load(resolve_param_file("ieds_plant:config/plant_node.yaml").read_text())
    assert cfg["/plant_node"]["ros__parameters"]["command_timeout_ms"] == BENCH_WATCHDOG_MS
    assert PlantNodeSettings().command_timeout_ms == BENCH_WATCHDOG_MS

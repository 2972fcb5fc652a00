"""Repository-wide pytest setup: keep every ROS process on localhost and on its own domain."""
from __future__ import annotations

import os
from typing import Any

from ieds_common import environment as _ros_environment

os.environ.setdefault("ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST")
# ---- ROS domain ids ---------------------------------------------------------------------------
# One helper for every test: the user's ROS_DOMAIN_ID when set (every test then runs on it);
# otherwise ids claimed on this machine (ieds_common.environment.claim_domain_id, 1..101: a lock
# file per id, as `ieds launch` claims its own), so parallel suites and launches never share one.
# The session's own id (in os.environ, for tests that start ROS without asking for one) is held
# for the whole run; the `ros_domain_id` fixture gives a test a fresh one, given back after it.
USER_DOMAIN_ID: int | None = (int(os.environ["ROS_DOMAIN_ID"])
                              if os.environ.get("ROS_DOMAIN_ID") else None)
if USER_DOMAIN_ID is None:
    os.environ["ROS_DOMAIN_ID"] = str(_ros_environment.process_domain_id())
os.environ.setdefault("MPLBACKEND", "Agg")


# ---- timing checks -------------------------------------------------------------------------
# A test's wall-clock assertions (a frame within the watchdog age plus a cycle, de-jittered
# stamps within 0.1 ms, ...) sit in tests of their own, marked `realtime`, beside the test of the
# same run's timing-free rules, which always runs. A timing test asserts through the `timing`
# fixture: a bound that does not hold fails, unless this machine's timers cannot wake a sleeping
# thread on time -- then it is skipped, the reason giving the test's measured numbers and the
# machine's. The machine is measured when a bound fails: 6 s of 2 ms periodic sleeps of a
# thread, as the bench emulator's loop, once per session (2 s once passed on a quiet moment of
# this VM), and 1 s right then (the VM's host got noisy minutes after a good first probe); a
# p99 wake-up lateness above the limit (an idle Linux host: well below it) cannot hold the
# bounds whatever the code does. The run's summary says how many timing checks were skipped.
REALTIME_JITTER_LIMIT_MS = 0.5
TIMING_SKIP = "timing check not checkable on this machine"
_JITTER: list[float] = []


def _jitter_p99_ms(n: int, period_s: float) -> float:
    """99th percentile of the wake-up lateness of ``n`` periodic sleeps of ``period_s`` [ms]."""
    import threading
    import time

    late: list[float] = []
    ev = threading.Event()
    nxt = time.monotonic()
    while len(late) < n:
        now = time.monotonic()
        if now >= nxt:
            late.append(now - nxt)
            nxt += period_s
            continue
        ev.wait(max(0.0, nxt - time.monotonic()))
    late.sort()
    return 1e3 * late[int(0.99 * (len(late) - 1))]


def timer_jitter_p99_ms(n: int = 3000, period_s: float = 0.002) -> float:
    """99th percentile of the wake-up lateness of a periodic 2 ms sleep loop [ms]: the worse of
    the session's first probe (cached) and one of 1 s now."""
    if not _JITTER:
        _JITTER.append(_jitter_p99_ms(n, period_s))
    return max(_JITTER[0], _jitter_p99_ms(500, period_s))


class TimingChecks:
    """The wall-clock assertions of one timing test (the ``timing`` fixture)."""

    def check(self, ok: bool, what: str, measured: str) -> None:
        """Assert a timing bound: ``what`` (the bound, e.g. "first zero frame within the
        watchdog age + a cycle + 0.2 s") held, measured as ``measured`` (the numbers).

        A bound that does not hold fails the test -- or skips it, with both sets of numbers,
        where this machine's timer jitter exceeds :data:`REALTIME_JITTER_LIMIT_MS`.
        """
        import pytest

        if ok:
            return
        p99 = timer_jitter_p99_ms()
        if p99 > REALTIME_JITTER_LIMIT_MS:
            pytest.skip(f"{TIMING_SKIP}: {what} did not hold ({measured}); timer wake-up jitter "
                        f"p99 {p99:.2f} ms exceeds {REALTIME_JITTER_LIMIT_MS} ms (a bench PC or "
                        f"an idle host holds it; docs/ros.md, Known limits)")
        pytest.fail(f"{what} did not hold: {measured} (this machine's timer wake-up jitter "
                    f"p99 {p99:.2f} ms is within {REALTIME_JITTER_LIMIT_MS} ms: not the machine)")


def pytest_collection_modifyitems(config, items):  # noqa: ANN001, ANN201 - pytest hook
    for item in items:                     # a timing test says so in its report
        if item.get_closest_marker("realtime") is not None:
            item.user_properties.append(("timing", True))


def pytest_terminal_summary(terminalreporter, exitstatus, config):  # noqa: ANN001, ANN201
    reports = [r for key in ("passed", "failed", "skipped", "error")
               for r in terminalreporter.stats.get(key, [])
               if r.when == "call" or (r.when == "setup" and r.outcome != "passed")]
    timing = [r for r in reports if ("timing", True) in getattr(r, "user_properties", [])]
    if not timing:
        return
    skipped = [r for r in timing if r.skipped and TIMING_SKIP in str(r.longrepr)]
    terminalreporter.write_line(
        f"timing checks: {len(timing)} run, {len(skipped)} skipped (not checkable on this "
        f"machine: timer jitter p99 above {REALTIME_JITTER_LIMIT_MS} ms), "
        f"{sum(r.failed for r in timing)} failed; every timing-free check ran")


# ---- shared fixtures ------------------------------------------------------------------------
import pytest  # noqa: E402 - after the environment set-up above


@pytest.fixture(scope="session")
def paper():
    """The `paper` parameter set (its radius-ratio warnings silenced: they are expected)."""
    import warnings

    from ieds_plant.params import load_params

    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        return load_params("paper")


class _DomainIds:
    """``ids(n=1)`` -> ``n`` ROS domain ids, distinct from each other and from every id given
    before: the user's ``ROS_DOMAIN_ID`` first when set, then claimed ones (``release()`` gives
    those back)."""

    def __init__(self) -> None:
        self.given: list[int] = []
        self.claimed: list[int] = []

    def __call__(self, n: int = 1) -> list[int]:
        out: list[int] = []
        while len(out) < n:
            if USER_DOMAIN_ID is not None and not self.given:
                dom = USER_DOMAIN_ID
            else:
                dom = _ros_environment.claim_domain_id()
                self.claimed.append(dom)
                if dom in self.given:      # the user's id, free of claims: hold it, take another
                    continue
            self.given.append(dom)
            out.append(dom)
        return out

    def release(self) -> None:
        for dom in self.claimed:
            _ros_environment.release_domain_id(dom)
        self.claimed.clear()


@pytest.fixture
def ros_domain_ids():
    """``ids(n=1)`` -> ``n`` distinct ROS domain ids for this test (the user's
    ``ROS_DOMAIN_ID`` first when set, then ids claimed for this test alone)."""
    ids = _DomainIds()
    yield ids
    ids.release()


@pytest.fixture
def ros_domain_id(ros_domain_ids) -> int:
    """The ROS domain id of this test: the user's ``ROS_DOMAIN_ID`` when set, else one claimed
    for this test alone (no other test or parallel suite on this machine has it)."""
    return ros_domain_ids()[0]


@pytest.fixture(scope="module")
def module_ros_domain_id():
    """As ``ros_domain_id``, for a module-scoped fixture (one id for the whole module)."""
    ids = _DomainIds()
    yield ids()[0]
    ids.release()


def _ros_env(domain: int, rt_priority: int = 0) -> dict[str, str]:
    """A copy of ``os.environ`` for a ROS process of a test: LOCALHOST, the test's ``domain``,
    unbuffered output and, when ``rt_priority`` is not 0, that SCHED_FIFO priority for the nodes.
    """
    env = dict(os.environ)
    env["ROS_AUTOMATIC_DISCOVERY_RANGE"] = "LOCALHOST"
    env["ROS_DOMAIN_ID"] = str(domain)
    env["PYTHONUNBUFFERED"] = "1"
    if rt_priority:
        env["IEDS_RT_PRIORITY"] = str(rt_priority)
    return env


@pytest.fixture(scope="session")
def ros_env():
    """``ros_env(domain, rt_priority=0)`` -> the environment of a ROS process the test starts
    on ``domain`` (the ``ros_domain_id`` fixture's): one copy of it for every test module."""
    return _ros_env


@pytest.fixture
def timing() -> TimingChecks:
    """The wall-clock assertions of a timing test (mark it `realtime`): see TimingChecks."""
    return TimingChecks()


# ---- shared test data -----------------------------------------------------------------------
# Plain helpers, not fixtures: the test modules that feed the bridge's safety core import them
# (``from conftest import bench_feedback``), as pytest registers this file as ``conftest``.


def bench_feedback() -> dict[str, dict[str, float]]:
    """The feedback signals of a healthy bench on the shipped DBC (physical values, a fresh
    dict per call): the motor at 314 rad/s delivering 40 N·m, the motor controller running
    and armed without a fault at 650 V and 40 °C, the dynamometer at 36.9 rad/s holding the
    half shafts' 340 N·m (40 N·m through the 8.5 gear ratio). What the safety-core tests feed
    before they arm (ieds_bench_bridge/test/test_bridge_core.py, tests/test_bridge_events.py).
    """
    return {
        "MC_Feedback1": {"motor_speed_radps": 314.0, "te_nm": 40.0, "motor_angle_rad": 1.0},
        "MC_Status": {
            "mc_state": 3, "mc_armed": 1, "fault_overcurrent": 0, "fault_overvoltage": 0,
            "fault_undervoltage": 0, "fault_overtemp": 0, "fault_overspeed": 0,
            "fault_position_sensor": 0, "fault_cmd_timeout": 0, "fault_cmd_crc": 0,
            "dc_bus_voltage_v": 650.0, "inverter_temp_c": 40,
        },
        "DYN_Feedback": {"dyn_shaft_torque_nm": 340.0, "wheel_speed_radps": 36.9,
                         "wheel_angle_rad": 2.0},
    }


class DrivenHost:
    """The emulator's host hooks onto a compiled-path ``NativeHost`` driven at simulated
    times (the lockstep bench tests, ``from conftest import DrivenHost``): the host's due
    frames before each tick, the state sets the tick's feedback completed after it
    (``sets``)."""

    def __init__(self, host: Any) -> None:
        self.host = host
        self.sets: list[Any] = []

    def before_tick(self, now_s: float) -> None:
        self.host.tick(now_s)

    def after_tick(self, now_s: float) -> None:
        self.sets.extend(self.host.receive(now_s))

"""Repository-wide pytest setup: keep every ROS process on localhost and on its own domain."""
from __future__ import annotations

import os

os.environ.setdefault("ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST")
# A domain per test session so parallel runs on one machine never see each other.
os.environ.setdefault("ROS_DOMAIN_ID", str(100 + os.getpid() % 100))
os.environ.setdefault("MPLBACKEND", "Agg")


# ---- real-time capability -------------------------------------------------------------------
# Tests marked `realtime` assert wall-clock properties of the in-process bench (de-jittered
# stamps within 0.1 ms, one staleness report, cyclic frames on time). They need a machine whose
# timers wake a sleeping thread on time (an idle Linux host: p99 well below 0.5 ms); a VM whose
# own wake-up jitter exceeds the limit cannot hold them whatever the code does. The jitter is
# measured once per session (6 s of 2 ms periodic sleeps of a thread, as the bench emulator's
# loop: 2 s once passed on a quiet moment of this VM and let the tests run, and fail), and again
# for 1 s right before each such test (the VM's host got noisy minutes after a good first probe,
# and a later real-time test failed in a fresh-clone CI run); the skip reason gives the number.
REALTIME_JITTER_LIMIT_MS = 0.5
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
    """99th percentile of the wake-up lateness of a periodic 2 ms sleep loop [ms] (cached)."""
    if not _JITTER:
        _JITTER.append(_jitter_p99_ms(n, period_s))
    return _JITTER[0]


def pytest_runtest_setup(item):  # noqa: ANN001, ANN201 - pytest hook
    if item.get_closest_marker("realtime") is None:
        return
    import pytest

    p99 = timer_jitter_p99_ms()
    if p99 <= REALTIME_JITTER_LIMIT_MS:
        p99 = max(p99, _jitter_p99_ms(500, 0.002))      # the machine now, not at the start
    if p99 > REALTIME_JITTER_LIMIT_MS:
        pytest.skip(f"this machine's timer wake-up jitter p99 {p99:.2f} ms exceeds "
                    f"{REALTIME_JITTER_LIMIT_MS} ms: its wall-clock assertions cannot hold here "
                    f"(a bench PC or an idle host can; docs/ros.md, Known limits)")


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

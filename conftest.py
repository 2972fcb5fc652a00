"""Repository-wide pytest setup: keep every ROS process on localhost and on its own domain."""
from __future__ import annotations

import os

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

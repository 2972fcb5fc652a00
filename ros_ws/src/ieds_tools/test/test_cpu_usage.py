"""The launcher's CPU meter reads ``/proc``: its process and thread times agree with the
kernel's own accounting of this process (``os.times``, ``time.thread_time``), whatever else the
machine runs (CPU time, not wall time, is compared)."""
from __future__ import annotations

import os
import subprocess
import sys
import threading
import time

import pytest

from ieds_tools import cpu_usage
from ieds_tools.cpu_usage import CLK_TCK, CpuMeter, snapshot

pytestmark = pytest.mark.skipif(not os.path.isdir("/proc/self/task"), reason="no /proc")


def _burn(seconds_cpu: float) -> None:
    t0 = time.thread_time()
    x = 0
    while time.thread_time() - t0 < seconds_cpu:
        x += 1


def test_process_and_busiest_thread_match_the_kernels_accounting() -> None:
    meter = CpuMeter({"me": os.getpid()})
    meter.mark()
    cpu0 = sum(os.times()[:2])
    worker = threading.Thread(target=_burn, args=(0.3,), name="burner")
    worker.start()
    worker.join()
    meter.sample()
    cpu1 = sum(os.times()[:2])
    rep = meter.report()["me"]
    tick = 1.0 / CLK_TCK
    # the process's CPU over the window equals os.times' (to a clock tick per snapshot)
    assert rep.pct * rep.window_s / 100.0 == pytest.approx(cpu1 - cpu0, abs=3 * tick)
    # the burner thread ended before the last sample: its time stays in the process total
    assert rep.pct * rep.window_s / 100.0 >= 0.3 - 2 * tick


def test_a_running_thread_is_named_with_its_share() -> None:
    """A process with one busy thread: that thread, by its name, carries the process's share.

    The spinner is a child process: a spinning thread of this process would hold the GIL, and
    the meter's reads of ``/proc`` (one file per thread) would then take milliseconds each, so
    the thread lines would not be read at the moment of the process line."""
    child = subprocess.Popen([sys.executable, "-c", "while True:\n    pass"])
    try:
        time.sleep(0.1)                       # the interpreter started: it only spins now
        first = snapshot(child.pid)
        time.sleep(0.3)
        last = snapshot(child.pid)
    finally:
        child.kill()
        child.wait()
    assert first is not None and last is not None
    use = cpu_usage.usage(first, last)
    tick_pct = 100.0 / (CLK_TCK * use.window_s)
    assert use.threads[0][0] == "python" and use.pct > 10 * tick_pct
    # to two ticks of each snapshot's rounding, per thread
    assert use.threads[0][1] == pytest.approx(use.pct, abs=(2 * len(use.threads) + 2) * tick_pct)
    assert sum(p for _, p in use.threads[1:]) <= (2 * len(use.threads) + 2) * tick_pct
    assert "%" in use.text()


def test_stat_line_with_spaces_and_parentheses_in_the_name(tmp_path) -> None:
    f = tmp_path / "stat"
    # pid (comm) state ... utime stime: fields 14 and 15 of stat(5)
    fields = ["S"] + [str(i) for i in range(4, 14)] + ["170", "30"] + ["0"] * 30
    f.write_text("123 (a (b) c) " + " ".join(fields) + "\n")
    assert cpu_usage._stat_ticks(str(f)) == ("a (b) c", 200)
    assert cpu_usage._stat_ticks(str(tmp_path / "gone")) is None
    assert snapshot(2**22 + 12345) is None            # no such process
    meter = CpuMeter({"gone": 2**22 + 12345})
    meter.mark()
    assert meter.report() == {}

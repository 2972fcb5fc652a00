"""The launcher's CPU meter reads ``/proc``: its process and thread times agree with the
kernel's own accounting of this process (``os.times``, ``time.thread_time``), whatever else the
machine runs (CPU time, not wall time, is compared)."""
from __future__ import annotations

import os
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
    stop = threading.Event()

    def spin() -> None:
        while not stop.is_set():
            _burn(0.01)

    t = threading.Thread(target=spin, daemon=True)
    t.start()
    try:
        first = snapshot(os.getpid())
        time.sleep(0.3)
        last = snapshot(os.getpid())
    finally:
        stop.set()
        t.join()
    assert first is not None and last is not None
    use = cpu_usage.usage(first, last)
    assert use.threads and use.threads[0][1] == max(p for _, p in use.threads)
    # each thread's user and system times are rounded to a tick on their own, and the threads
    # are read after the process line: up to two ticks per thread, and the reads' own time, over
    tick_pct = 100.0 / (CLK_TCK * use.window_s)
    assert sum(p for _, p in use.threads) <= use.pct + (2 * len(use.threads) + 3) * tick_pct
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

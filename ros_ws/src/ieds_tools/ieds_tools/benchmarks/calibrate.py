"""Benchmark: ``ieds calibrate`` of the 6 s reference bench bag on one core.

``run(quick)`` copies ``bags/reference/bench_load_reversal_none`` without the deviations its
metadata records (as the calibration test does), then times :func:`~ieds_tools.calibrate.
calibrate` with ``--fit drivetrain.i_m,drivetrain.k_a`` (inertia scale, half-shaft stiffness,
delay, offsets; parameter file written, no report) in a fresh subprocess pinned to one CPU
(``os.sched_setaffinity``), so the JIT cache state and the core count are those of a user's run.
quick=True fits the delay and the offsets only.

Then (not with quick) the coverage study of ``ieds calibrate --self-test 20 --seed 2027``
(:func:`ieds_tools.calibrate_selftest.self_test`: 20 emulated benches with deviations drawn from
the documented ranges, on a local Dask cluster of two workers).

Results: ``calibrate_reference_s`` (wall time of ``calibrate``, imports excluded; target < 60 s),
``calibrate_reference_replays`` (plant replays run); ``calibrate_coverage_95`` (fraction of the
95 % intervals of i_m and k_a holding the truth over the 20 benches; target >= 0.85),
``calibrate_error_pct_max`` (largest |error| of i_m and k_a [%]; target < 1.5),
``calibrate_error_pct_median`` (the larger of the two parameters' median |error| [%]),
``calibrate_selftest_s`` (wall time of the study).
"""
from __future__ import annotations

import json
import subprocess
import sys
import tempfile
from pathlib import Path

__all__ = ["REFERENCE_BAG", "SELF_TEST_BENCHES", "SELF_TEST_SEED", "run", "stripped_copy"]

#: The study's size and seed (not a seed the tests use).
SELF_TEST_BENCHES = 20
SELF_TEST_SEED = 2027

REFERENCE_BAG = Path(__file__).resolve().parents[5] / "bags" / "reference" / \
    "bench_load_reversal_none"

_CHILD = r"""
import json, os, sys, time
if hasattr(os, "sched_setaffinity"):
    os.sched_setaffinity(0, {sorted(os.sched_getaffinity(0))[0]})
from ieds_tools.calibrate import calibrate
bag, out, keys = sys.argv[1], sys.argv[2], [k for k in sys.argv[3].split(",") if k]
t0 = time.perf_counter()
cal = calibrate([bag], fit=keys, out=out)
print(json.dumps({"s": time.perf_counter() - t0, "replays": cal.result.evaluations}))
"""


def stripped_copy(src: str | Path, dst: str | Path) -> Path:
    """Copy a bag directory with the deviation keys of its metadata.yaml removed (the
    calibration must find them, not read them)."""
    import shutil

    from ieds_tools.calibrate import strip_deviations

    shutil.copytree(Path(src), Path(dst))
    return strip_deviations(dst)


def coverage_study(benches: int = SELF_TEST_BENCHES, seed: int = SELF_TEST_SEED,
                   workers: int = 2) -> dict[str, float]:
    """The self-test's numbers (module docstring), progress on stderr."""
    import time

    from ieds_tools.calibrate_selftest import GRADED, self_test
    from ieds_tools.commands.calibrate import dask_mapper

    t0 = time.perf_counter()

    def say(msg: str) -> None:
        print(f"[bench calibrate {time.perf_counter() - t0:5.0f} s] {msg}", file=sys.stderr,
              flush=True)

    with dask_mapper(workers) as mapper:
        st = self_test(benches, seed, mapper=mapper, progress=say)
    return {"calibrate_coverage_95": st.coverage_95,
            "calibrate_error_pct_max": st.error_pct_max,
            "calibrate_error_pct_median": max(st.summary[k]["median_abs_pct"] for k in GRADED),
            "calibrate_selftest_s": st.elapsed_s}


def run(quick: bool = False) -> dict[str, float]:
    """Return calibrate_reference_s, calibrate_reference_replays and (not quick) the coverage
    study's numbers (module docstring)."""
    keys = "" if quick else "drivetrain.i_m,drivetrain.k_a"
    with tempfile.TemporaryDirectory(prefix="ieds-bench-calibrate-") as tmp:
        bag = stripped_copy(REFERENCE_BAG, Path(tmp) / "bag")
        out = Path(tmp) / "calibrated.yaml"
        proc = subprocess.run([sys.executable, "-c", _CHILD, str(bag), str(out), keys],
                              capture_output=True, text=True, check=False)
        if proc.returncode != 0:
            raise RuntimeError(f"calibrate benchmark failed: {proc.stderr.strip()[-400:]}")
        res = json.loads(proc.stdout.strip().splitlines()[-1])
    numbers = {"calibrate_reference_s": float(res["s"]),
               "calibrate_reference_replays": float(res["replays"])}
    if not quick:
        numbers.update(coverage_study())
    return numbers

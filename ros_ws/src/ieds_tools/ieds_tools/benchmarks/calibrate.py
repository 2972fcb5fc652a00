"""Benchmark: ``ieds calibrate`` of the 6 s reference bench bag on one core.

``run(quick)`` copies ``bags/reference/bench_load_reversal_none`` without the deviations its
metadata records (as the calibration test does), then times :func:`~ieds_tools.calibrate.
calibrate` with ``--fit drivetrain.i_m,drivetrain.k_a`` (inertia scale, half-shaft stiffness,
delay, offsets; parameter file written, no report) in a fresh subprocess pinned to one CPU
(``os.sched_setaffinity``), so the JIT cache state and the core count are those of a user's run.
quick=True fits the delay and the offsets only.

Results: ``calibrate_reference_s`` (wall time of ``calibrate``, imports excluded; target < 60 s),
``calibrate_reference_replays`` (plant replays run).
"""
from __future__ import annotations

import json
import subprocess
import sys
import tempfile
from pathlib import Path

__all__ = ["REFERENCE_BAG", "run", "stripped_copy"]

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

    import yaml

    from ieds_tools.calibrate import DEVIATION_KEYS

    src, dst = Path(src), Path(dst)
    shutil.copytree(src, dst)
    meta_path = dst / "metadata.yaml"
    meta = yaml.safe_load(meta_path.read_text())
    info = meta["rosbag2_bagfile_information"]
    cd = info.get("custom_data") or {}
    for key in DEVIATION_KEYS:
        cd.pop(key, None)
    info["custom_data"] = cd
    meta_path.write_text(yaml.safe_dump(meta, sort_keys=False))
    return dst


def run(quick: bool = False) -> dict[str, float]:
    """Return calibrate_reference_s and calibrate_reference_replays (module docstring)."""
    keys = "" if quick else "drivetrain.i_m,drivetrain.k_a"
    with tempfile.TemporaryDirectory(prefix="ieds-bench-calibrate-") as tmp:
        bag = stripped_copy(REFERENCE_BAG, Path(tmp) / "bag")
        out = Path(tmp) / "calibrated.yaml"
        proc = subprocess.run([sys.executable, "-c", _CHILD, str(bag), str(out), keys],
                              capture_output=True, text=True, check=False)
        if proc.returncode != 0:
            raise RuntimeError(f"calibrate benchmark failed: {proc.stderr.strip()[-400:]}")
        res = json.loads(proc.stdout.strip().splitlines()[-1])
    return {"calibrate_reference_s": float(res["s"]),
            "calibrate_reference_replays": float(res["replays"])}

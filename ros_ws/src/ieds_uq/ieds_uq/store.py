"""Results on disk: Parquet (pyarrow), appended one batch at a time as batches complete.

``DIR/sweep.json``           the spec, its digest, the code version, the row count
``DIR/parts/part-*.parquet`` one file per completed batch, written to a temporary name and
                             renamed, so a killed client leaves whole batches or nothing
``DIR/results.parquet``      all parts in sample order, written when the sweep completes

Columns: ``sample_id``, ``seed``, ``error`` (null when the sample succeeded), ``code_version``,
``p.KEY`` per uncertain input, then the outputs (sorted by name; null for a failed sample).
"""
from __future__ import annotations

import json
import os
import subprocess
from collections.abc import Iterable, Mapping
from pathlib import Path
from typing import Any

import pyarrow as pa
import pyarrow.parquet as pq

from ieds_uq.errors import StoreError

META_NAME = "sweep.json"
PARTS_DIR = "parts"
RESULTS_NAME = "results.parquet"
_FIXED = ("sample_id", "seed", "error", "code_version")


def code_version() -> str:
    """``ieds_uq 0.1.0 git <commit>[-dirty]`` (the commit only when the source is a checkout)."""
    here = Path(__file__).resolve().parent
    ver = "ieds_uq 0.1.0"
    try:
        sha = subprocess.run(["git", "-C", str(here), "rev-parse", "--short=12", "HEAD"],
                             capture_output=True, text=True, timeout=5, check=True).stdout.strip()
        dirty = subprocess.run(["git", "-C", str(here), "status", "--porcelain",
                                "--untracked-files=no"], capture_output=True, text=True,
                               timeout=5).stdout.strip()
        return f"{ver} git {sha}{'-dirty' if dirty else ''}"
    except (OSError, subprocess.SubprocessError):
        return ver


def records_table(records: Iterable[Mapping[str, Any]], version: str) -> pa.Table:
    """Records of :func:`ieds_uq.evaluate.evaluate_batch` as an Arrow table."""
    recs = list(records)
    pkeys = list(dict.fromkeys(k for r in recs for k in r["params"]))
    okeys = sorted({k for r in recs for k in r["outputs"]})
    cols: dict[str, pa.Array] = {
        "sample_id": pa.array([r["sample_id"] for r in recs], pa.int64()),
        "seed": pa.array([r["seed"] for r in recs], pa.int64()),
        "error": pa.array([r["error"] for r in recs], pa.string()),
        "code_version": pa.array([version] * len(recs), pa.string()),
    }
    for k in pkeys:
        cols[f"p.{k}"] = pa.array([r["params"].get(k) for r in recs], pa.float64())
    for k in okeys:
        cols[k] = pa.array([r["outputs"].get(k) for r in recs], pa.float64())
    return pa.table(cols)


def order_columns(table: pa.Table) -> pa.Table:
    """Fixed columns, then inputs in their order, then outputs sorted by name."""
    names = table.column_names
    ins = [n for n in names if n.startswith("p.")]
    outs = sorted(n for n in names if n not in _FIXED and not n.startswith("p."))
    return table.select([n for n in _FIXED if n in names] + ins + outs)


class ResultStore:
    """The results directory of one sweep.

    Args:
        out_dir: the directory (created).
        meta: what identifies the sweep (``digest``, ``spec``, ``rows``, ``code_version``).
    """

    def __init__(self, out_dir: str | Path, meta: Mapping[str, Any]) -> None:
        self.dir = Path(out_dir)
        self.parts = self.dir / PARTS_DIR
        self.meta = dict(meta)
        self._n = 0

    @property
    def results_path(self) -> Path:
        return self.dir / RESULTS_NAME

    def open(self, resume: bool) -> set[int]:
        """Prepare the directory; return the sample ids already stored (resume only).

        Raises:
            StoreError: results of a sweep are there and ``resume`` is false, or they belong
                to another spec, or the directory cannot be written.
        """
        meta_path = self.dir / META_NAME
        try:
            self.parts.mkdir(parents=True, exist_ok=True)
        except OSError as exc:
            raise StoreError(f"cannot create results directory {self.dir}: {exc}") from None
        existing = sorted(self.parts.glob("part-*.parquet"))
        if meta_path.is_file() or existing:
            if not resume:
                raise StoreError(f"{self.dir} already holds a sweep: pass --resume to finish "
                                 f"it, or choose another --out")
            try:
                old = json.loads(meta_path.read_text())
            except (OSError, ValueError) as exc:
                raise StoreError(f"cannot resume {self.dir}: {meta_path} unreadable "
                                 f"({exc})") from None
            if old.get("digest") != self.meta["digest"]:
                raise StoreError(f"cannot resume {self.dir}: it holds a sweep of another spec "
                                 f"(digest {str(old.get('digest'))[:12]} vs "
                                 f"{self.meta['digest'][:12]})")
        self._write_meta()
        done: set[int] = set()
        for p in existing:
            ids = pq.read_table(p, columns=["sample_id"]).column("sample_id").to_pylist()
            dup = done.intersection(ids)
            if dup:
                raise StoreError(f"{p}: sample(s) {sorted(dup)[:5]} stored twice")
            done.update(ids)
        self._n = max((int(p.stem.split("-")[1]) for p in existing), default=-1) + 1
        for tmp in self.parts.glob("*.tmp"):     # a batch the killed client did not finish
            tmp.unlink(missing_ok=True)
        return done

    def _write_meta(self) -> None:
        tmp = self.dir / (META_NAME + ".tmp")
        tmp.write_text(json.dumps(self.meta, indent=2, sort_keys=True))
        os.replace(tmp, self.dir / META_NAME)

    def append(self, records: list[Mapping[str, Any]]) -> Path:
        """Write one completed batch as a new part file (atomically)."""
        path = self.parts / f"part-{self._n:06d}.parquet"
        tmp = path.with_suffix(".tmp")
        try:
            pq.write_table(records_table(records, self.meta["code_version"]), tmp)
            os.replace(tmp, path)
        except OSError as exc:
            raise StoreError(f"cannot write {path}: {exc}") from None
        self._n += 1
        return path

    def read(self) -> pa.Table:
        """Every stored row, in sample order."""
        return read_parts(self.parts)

    def consolidate(self) -> Path:
        """Write ``results.parquet`` (every row, sample order) and return its path."""
        table = self.read()
        tmp = self.results_path.with_suffix(".tmp")
        pq.write_table(table, tmp)
        os.replace(tmp, self.results_path)
        return self.results_path


def read_parts(parts_dir: str | Path) -> pa.Table:
    """All part files of a results directory as one table in sample order."""
    files = sorted(Path(parts_dir).glob("part-*.parquet"))
    if not files:
        raise StoreError(f"no results in {parts_dir}")
    table = pa.concat_tables([pq.read_table(f) for f in files], promote_options="default")
    table = order_columns(table)
    return table.take(pa.compute.sort_indices(table, [("sample_id", "ascending")]))


def read_results(path: str | Path) -> pa.Table:
    """A sweep's table: ``results.parquet``, a results directory, or its ``parts``."""
    p = Path(path)
    if p.is_dir():
        if (p / RESULTS_NAME).is_file():
            return pq.read_table(p / RESULTS_NAME)
        return read_parts(p / PARTS_DIR if (p / PARTS_DIR).is_dir() else p)
    return pq.read_table(p)

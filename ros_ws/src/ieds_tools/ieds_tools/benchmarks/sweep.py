"""Sweep-engine benchmark: the rates and the overhead come from ``ieds_uq.bench``."""
from __future__ import annotations


def run(quick: bool = False) -> dict[str, float]:
    """Return the ``sweep_*`` keys of :func:`ieds_uq.bench.run`."""
    from ieds_uq.bench import run as sweep_run

    return sweep_run(quick=quick)

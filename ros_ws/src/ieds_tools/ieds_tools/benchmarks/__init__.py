"""Benchmarks run by ``ieds bench``: every module here with ``run(quick: bool) -> dict``.

Each returns flat ``{key: number}`` results; ratios are measured side by side in the same run.
"""

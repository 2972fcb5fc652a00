"""Subcommands of ``ieds``: one module each (see :mod:`ieds_bench_bridge.cli`)."""

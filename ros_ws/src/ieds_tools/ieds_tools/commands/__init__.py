"""Subcommands of ``ieds``: one module each (see :mod:`ieds_tools.cli`)."""

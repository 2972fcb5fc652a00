"""``ieds sweep``: uncertainty quantification on Dask; the engine is the ``ieds_uq`` package."""
from __future__ import annotations

import argparse

from ieds_uq import command as _uq

NAME = "sweep"
HELP = _uq.HELP


def add_arguments(p: argparse.ArgumentParser) -> None:
    _uq.add_arguments(p)


def main(args: argparse.Namespace) -> int:
    return _uq.main(args)

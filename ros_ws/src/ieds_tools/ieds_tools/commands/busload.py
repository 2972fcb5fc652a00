"""``ieds busload``: the bus-load tables of docs/can.md from the shipped bench profiles (or a
check that the document is current)."""
from __future__ import annotations

import argparse

from ieds_tools.commands import add_doc_arguments, print_or_sync_doc

NAME = "busload"
HELP = "compute the bus-load tables of docs/can.md from the shipped bench profiles"


def add_arguments(p: argparse.ArgumentParser) -> None:
    add_doc_arguments(p, "docs/can.md")


def main(args: argparse.Namespace) -> int:
    from ieds_bench_bridge.can.busload_tables import BEGIN, END, build_markdown

    return print_or_sync_doc(args, build_markdown(), BEGIN, END, "ieds busload")

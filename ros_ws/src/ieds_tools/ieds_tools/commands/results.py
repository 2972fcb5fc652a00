"""``ieds results``: regenerate the computed tables of docs/results.md (or check them)."""
from __future__ import annotations

import argparse
import sys
import time
import warnings

from ieds_tools.commands import add_doc_arguments, add_params_argument, print_or_sync_doc

NAME = "results"
HELP = "compute the ablation / literal / ripple-mode tables of docs/results.md"


def add_arguments(p: argparse.ArgumentParser) -> None:
    add_params_argument(p)
    add_doc_arguments(p, "docs/results.md")


def main(args: argparse.Namespace) -> int:
    from ieds_controller.results_tables import BEGIN, END, build_markdown
    from ieds_plant.params import load_params

    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        params = load_params(args.params)
    t0 = time.perf_counter()

    def say(label: str) -> None:
        print(f"  ieds results: {label:50s} {time.perf_counter() - t0:5.1f} s", end="\r",
              file=sys.stderr, flush=True)

    block = build_markdown(params, progress=say)
    print(file=sys.stderr)
    return print_or_sync_doc(args, block, BEGIN, END, "ieds results")

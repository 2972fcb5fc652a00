"""``ieds results``: regenerate the computed tables of docs/results.md (or check them)."""
from __future__ import annotations

import argparse
import sys
import time
import warnings
from pathlib import Path

NAME = "results"
HELP = "compute the ablation / literal / ripple-mode tables of docs/results.md"


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--params", default="paper", help="parameter set or YAML file")
    p.add_argument("--write", metavar="FILE", default=None,
                   help="replace the generated block of FILE (e.g. docs/results.md)")
    p.add_argument("--check", metavar="FILE", default=None,
                   help="exit 1 if FILE's generated block differs from a fresh computation")


def main(args: argparse.Namespace) -> int:
    from ieds_controller.results_tables import BEGIN, END, build_markdown, replace_block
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
    target = args.write or args.check
    if target is None:
        print(block)
        return 0
    path = Path(target)
    text = path.read_text() if path.exists() else ""
    if args.check:
        current = text[text.find(BEGIN):text.find(END) + len(END)] if BEGIN in text else ""
        if current != block:
            print(f"ieds results: {path}'s generated tables are out of date "
                  f"(ieds results --write {path})", file=sys.stderr)
            return 1
        print(f"ieds results: {path} is current")
        return 0
    path.write_text(replace_block(text, block))
    print(f"ieds results: wrote the tables of {path}")
    return 0

"""docs/results.md's computed tables are what the code gives today (`ieds results --write`)."""
from __future__ import annotations

import warnings
from pathlib import Path

from ieds_controller.results_tables import BEGIN, END, build_markdown, replace_block
from ieds_plant.params import load_params

DOC = Path(__file__).resolve().parents[1] / "docs" / "results.md"


def test_results_doc_tables_are_current():
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        block = build_markdown(load_params("paper"))
    text = DOC.read_text()
    assert BEGIN in text and END in text
    current = text[text.index(BEGIN):text.index(END) + len(END)]
    assert current == block, "docs/results.md is out of date: ieds results --write docs/results.md"


def test_replace_block_keeps_the_prose():
    text = f"intro\n{BEGIN}\nold\n{END}\noutro\n"
    assert replace_block(text, f"{BEGIN}\nnew\n{END}") == f"intro\n{BEGIN}\nnew\n{END}\noutro\n"
    assert replace_block("intro\n", "B").endswith("\n\nB\n")

"""docs/can.md's bus-load tables are what the shipped profiles give today
(`ieds busload --write docs/can.md`), and their numbers agree with the frame-length formula."""
from __future__ import annotations

from pathlib import Path

from ieds_bench_bridge.can.busload_tables import (
    BEGIN,
    END,
    LOOP_PROFILE,
    build_markdown,
    shipped_profiles,
)
from ieds_bench_bridge.can.profile import load_profile
from ieds_common.docblock import current_block, replace_block, sync_doc

DOC = Path(__file__).resolve().parents[2] / "docs" / "can.md"


def test_can_doc_bus_load_tables_are_current() -> None:
    block = build_markdown()
    assert current_block(DOC.read_text(), BEGIN, END) == block, (
        "docs/can.md is out of date: ieds busload --write docs/can.md")


def test_tables_agree_with_the_classic_frame_length() -> None:
    # Independent oracle: every message of the loop is 8 bytes on classic CAN, a worst-case
    # stuffed 11-bit frame of 8 bytes is 47 + 64 + floor((34 + 64 - 1) / 4) = 135 bits.
    loop = load_profile(LOOP_PROFILE)
    frames_per_s = sum(1.0 / c for c in loop.cycle_times_s.values())
    load_pct = 100.0 * frames_per_s * 135 / 500_000
    assert f"| classic 500 kbit/s | {load_pct:.1f} % |" in build_markdown()
    names = [name for name, _ in shipped_profiles()]
    assert LOOP_PROFILE in names and "bench_socketcan.yaml" in names
    for name, prof in shipped_profiles():
        assert f"`{name}` ({prof.interface})" in build_markdown()


def test_sync_doc_checks_and_writes_only_the_block(tmp_path) -> None:
    doc = tmp_path / "d.md"
    doc.write_text(f"intro\n{BEGIN}\nold\n{END}\noutro\n")
    ok, msg = sync_doc(doc, f"{BEGIN}\nnew\n{END}", BEGIN, END, check=True, command="ieds x")
    assert not ok and "out of date (ieds x --write" in msg
    assert sync_doc(doc, f"{BEGIN}\nnew\n{END}", BEGIN, END, check=False, command="ieds x")[0]
    assert doc.read_text() == f"intro\n{BEGIN}\nnew\n{END}\noutro\n"
    assert sync_doc(doc, f"{BEGIN}\nnew\n{END}", BEGIN, END, check=True, command="ieds x")[0]
    assert replace_block("intro\n", "B", BEGIN, END) == "intro\n\nB\n"

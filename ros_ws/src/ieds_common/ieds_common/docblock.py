"""Generated blocks of the docs: the part of a Markdown file between a begin and an end marker
that a command computes (``ieds results --write docs/results.md``, ``ieds busload --write
docs/can.md``) and a test keeps current; the prose around it is left alone."""
from __future__ import annotations

from pathlib import Path


def current_block(text: str, begin: str, end: str) -> str:
    """The block of ``text`` from ``begin`` to ``end`` (both markers included; "" if none)."""
    if begin not in text or end not in text:
        return ""
    start = text.index(begin)
    return text[start:text.index(end, start) + len(end)]


def replace_block(text: str, block: str, begin: str, end: str) -> str:
    """``text`` with its block replaced by ``block`` (appended if there is none)."""
    if begin in text and end in text:
        head, _, rest = text.partition(begin)
        _, _, tail = rest.partition(end)
        return head + block + tail
    return text.rstrip("\n") + "\n\n" + block + "\n"


def sync_doc(path: str | Path, block: str, begin: str, end: str, *, check: bool,
             command: str) -> tuple[bool, str]:
    """Write ``block`` into the file ``path`` or (``check``) compare it with what is there.

    Returns:
        ``(ok, message)``: False when checking found the file's block out of date; the message
        names the file and, then, ``command`` that rewrites it.
    """
    p = Path(path)
    text = p.read_text() if p.exists() else ""
    if check:
        if current_block(text, begin, end) != block:
            return False, f"{p}'s generated tables are out of date ({command} --write {p})"
        return True, f"{p} is current"
    p.write_text(replace_block(text, block, begin, end))
    return True, f"wrote the tables of {p}"

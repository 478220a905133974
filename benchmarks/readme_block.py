"""Rewrite one marked block of the README from a result file (numbers are never typed):
``replace_block(start, end, text)`` puts ``text`` between the markers ``start`` and ``end``
(written atomically); ``bullet(paragraph)`` formats a paragraph as a wrapped list item."""

from __future__ import annotations

import re
import textwrap
from pathlib import Path

from vctg_theory.fileio import atomic_write_text

README = Path(__file__).resolve().parent.parent / "README.md"


def bullet(paragraph: str) -> str:
    """``paragraph`` as a ``- `` list item wrapped at 90 columns (newline-framed)."""
    item = textwrap.fill(
        paragraph,
        width=90,
        initial_indent="- ",
        subsequent_indent="  ",
        break_on_hyphens=False,
        break_long_words=False,
    )
    return f"\n{item}\n"


def replace_block(start: str, end: str, text: str, after: str | None = None) -> None:
    """Put ``text`` between ``start`` and ``end`` in README.md; if the markers are absent
    and ``after`` (another marker) is present, insert the block right after it; else exit
    with one line naming the missing marker."""
    old = README.read_text()
    block = f"{start}{text}{end}"
    if start in old and end in old:
        new = re.sub(
            re.escape(start) + r".*?" + re.escape(end), lambda _: block, old, count=1, flags=re.S
        )
    elif after is not None and after in old:
        new = old.replace(after, after + "\n" + block, 1)
    else:
        raise SystemExit(
            f"README.md has no {start} ... {end} markers: add them where the text goes"
        )
    atomic_write_text(README, new)

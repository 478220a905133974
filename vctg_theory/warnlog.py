"""Recorded warnings: caught in a block, kept as deduplicated ``"Category: message"`` lines.

The fit and measurement paths never silence warnings wholesale (a kernel's ``AccuracyWarning``
announces a loss of digits); it records them and carries them in what it returns::

    with WarningLog() as log:
        ...                                  # anything that may warn
    record["warnings"] = log.lines           # ["RuntimeWarning: overflow ... (x3)", ...]

Inside the block every warning is recorded (``simplefilter("always")``, so repeats are
counted, not dropped by the once-per-location rule) and none reaches the outer handlers.
"""

from __future__ import annotations

import re
import warnings
from typing import Literal

__all__ = ["WarningLog"]


_REPEAT = re.compile(r"(.*) \(x(\d+)\)", re.DOTALL)


class WarningLog:
    """Counts of distinct warnings, in the order first seen.

    ``counts``: ``{"Category: message": number of times}``; :attr:`lines` formats them
    (``" (xN)"`` appended for repeats).  Usable as a context manager (records the
    block; re-entrant, one ``catch_warnings`` per entry) and mergeable (:meth:`update`,
    e.g. with logs returned by worker processes).
    """

    def __init__(self) -> None:
        self.counts: dict[str, int] = {}
        self._stack: list = []

    def add(self, text: str, count: int = 1) -> None:
        """Count ``text`` (a formatted ``"Category: message"``) ``count`` more times."""
        self.counts[text] = self.counts.get(text, 0) + int(count)

    def update(self, other) -> None:
        """Add the counts of another log, a ``{text: count}`` dict, or a list of
        :attr:`lines` (as carried in records and result dicts)."""
        if isinstance(other, WarningLog):
            other = other.counts
        if isinstance(other, dict):
            for text, c in other.items():
                self.add(text, c)
            return
        for line in other:
            m = _REPEAT.fullmatch(line)
            if m:
                self.add(m.group(1), int(m.group(2)))
            else:
                self.add(line)

    @property
    def lines(self) -> list[str]:
        """``["Category: message", "Category: message (xN)", ...]``, first-seen order."""
        return [t if c == 1 else f"{t} (x{c})" for t, c in self.counts.items()]

    def __len__(self) -> int:
        return len(self.counts)

    def __enter__(self) -> WarningLog:
        cm = warnings.catch_warnings(record=True)
        caught = cm.__enter__()
        warnings.simplefilter("always")
        self._stack.append((cm, caught))
        return self

    def __exit__(self, *exc) -> Literal[False]:
        cm, caught = self._stack.pop()
        cm.__exit__(*exc)
        for w in caught:
            self.add(f"{w.category.__name__}: {w.message}")
        return False

"""Read the code base's numpy-style field sections as ``name : description``.

The docstrings of this code base write their ``Parameters`` and ``Returns`` sections as::

    Parameters
    ----------
    skin : Verlet skin (default 0.2 small diameters).
    phi, A_G : exactly one: nominal packing fraction ``phi = n A_G / L^d`` or mean grain
        area/volume ``A_G`` (box units).

The text after the colon is the description (the types are the annotations, which autodoc
shows with ``autodoc_typehints = "description"``).  Napoleon would read it as a type and
``nitpicky`` would then cross-reference every word of it.  :func:`informal_fields` rewrites
such a section into the Sphinx field list it means (``:param skin: Verlet skin ...``), before
napoleon sees the docstring; sections it does not know (``Attributes``, ``Notes``) are left
to napoleon.  A section ends at its first blank line followed by an unindented line that
is not a field, so a closing paragraph stays a paragraph.

The docstring of an attribute, property or module constant is prose too: napoleon reads
the text before the first colon of its first line as the type (``The periodic geometry:
...``), so :func:`informal_fields` puts an empty comment before such a first line.
"""

from __future__ import annotations

import re

# section title -> (field role of each entry, or None for the one :returns: field of a list)
SECTIONS = {
    "parameters": "param",
    "other parameters": "param",
    "keyword arguments": "param",
    "returns": None,
    "yields": None,
}
_FIELD = re.compile(
    r"^(?P<names>\*{0,2}[A-Za-z_]\w*(?:\s*,\s*\*{0,2}[A-Za-z_]\w*)*)\s+:\s+(?P<desc>.*)$"
)
_NAME_ONLY = re.compile(r"^(?P<names>\*{0,2}[A-Za-z_]\w*(?:\s*,\s*\*{0,2}[A-Za-z_]\w*)*)\s*$")


# what napoleon splits an attribute docstring's first line on: a single colon outside
# inline code and roles, with text after it
_CODE_OR_ROLE = re.compile(r"``.+?``|:\w+:`.+?`|`.+?`")
_SPLIT_COLON = re.compile(r"(?<!:):(?!:)\s*\S")


def _indent(line: str) -> int:
    return len(line) - len(line.lstrip())


def _entries(body: list[str]) -> list[tuple[list[str], list[str]]]:
    """``[(names, description lines)]`` of one section's lines (already dedented)."""
    entries: list[tuple[list[str], list[str]]] = []
    for line in body:
        if line and _indent(line) == 0:
            m = _FIELD.match(line) or _NAME_ONLY.match(line)
            names = [n.strip().lstrip("*") for n in m.group("names").split(",")]
            entries.append((names, [m.groupdict().get("desc") or ""]))
        elif entries:
            entries[-1][1].append(line)
    for _, desc in entries:  # continuation lines keep their indentation relative to each other
        while desc and not desc[-1].strip():
            desc.pop()
        rest = [d for d in desc[1:] if d.strip()]
        cut = min((_indent(d) for d in rest), default=0)
        desc[1:] = [d[cut:] for d in desc[1:]]
    return entries


def _section_end(lines: list[str], start: int) -> int:
    """Index one past the last line of the section whose entries begin at ``start``."""
    i = start
    while i < len(lines):
        line = lines[i]
        if not line.strip():
            nxt = lines[i + 1] if i + 1 < len(lines) else ""
            if not nxt.strip() or (
                _indent(nxt) == 0 and not _FIELD.match(nxt) and not _NAME_ONLY.match(nxt)
            ):
                return i
        elif _indent(line) == 0 and not (_FIELD.match(line) or _NAME_ONLY.match(line)):
            # an unindented non-field line right after a field: the section ended
            return i
        elif i + 1 < len(lines) and re.fullmatch(r"-{3,}", lines[i + 1].strip()):
            return i  # the next section's title
        i += 1
    return i


def _block(head: str, desc: list[str], pad: str) -> list[str]:
    """``head`` + the first description line, the others indented by ``pad``."""
    first = f"{head} {desc[0]}".rstrip() if desc else head
    return [first, *[(pad + d).rstrip() for d in desc[1:]]]


def _rewrite(title: str, entries) -> list[str]:
    role = SECTIONS[title]
    out: list[str] = []
    if role is not None:
        for names, desc in entries:
            for name in names:
                out.extend(_block(f":{role} {name}:", desc, "    "))
        return out
    if len(entries) == 1 and not entries[0][0]:
        return _block(":returns:", entries[0][1], "    ")
    out.append(":returns:")
    for names, desc in entries:
        head = f"    * **{', '.join(names)}**" + (" --" if any(d.strip() for d in desc) else "")
        out.extend(_block(head, desc, "      "))
    return out


def informal_fields(app, what, name, obj, options, lines: list[str]) -> None:
    """``autodoc-process-docstring`` handler: rewrite the known sections in place."""
    if what in ("attribute", "data", "property"):
        first = next((k for k, line in enumerate(lines) if line.strip()), None)
        if first is not None and _SPLIT_COLON.search(_CODE_OR_ROLE.sub("", lines[first])):
            lines[first:first] = ["..", ""]
        return
    i = 0
    while i + 1 < len(lines):
        title = lines[i].strip().lower()
        if (
            title in SECTIONS
            and _indent(lines[i]) == 0
            and re.fullmatch(r"-{3,}", lines[i + 1].strip())
        ):
            end = _section_end(lines, i + 2)
            new = _rewrite(title, _entries(lines[i + 2 : end]))
            lines[i:end] = [*new, ""] if end < len(lines) and lines[end].strip() else new
            i += len(new)
        else:
            i += 1

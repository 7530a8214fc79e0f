"""Rewrite the part of a file between two marker lines (the README's generated tables)."""

from __future__ import annotations

from pathlib import Path


def replace_between(path: Path, begin: str, end: str, text: str) -> None:
    """`path` with everything between the markers `begin` and `end` replaced by `text`."""
    content = path.read_text()
    head, _, rest = content.partition(begin)
    if begin not in content or end not in rest:
        raise SystemExit(f"{path.name} lacks the markers {begin} ... {end}")
    path.write_text(f"{head}{begin}\n{text}\n{end}{rest.partition(end)[2]}")

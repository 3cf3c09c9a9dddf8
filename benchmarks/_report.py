"""What every benchmark suite shares: writing its results atomically."""

from __future__ import annotations

import json
from pathlib import Path

from carve.files import atomic_text

__all__ = ["write_json", "write_tables"]


def write_json(out: Path, name: str, result: dict) -> Path:
    """Write ``result`` as ``out/name`` (JSON, the folder created) with
    :func:`carve.files.atomic_text`: an interrupted benchmark never leaves a half-written
    file."""
    return atomic_text(Path(out) / name, json.dumps(result, indent=2) + "\n")


def write_tables(out: Path, stem: str, doc: dict, table: str) -> None:
    """A dev tool's result: ``out/stem.json`` (:func:`write_json`), ``out/stem.md``
    (``table``), and the table printed."""
    write_json(out, f"{stem}.json", doc)
    atomic_text(Path(out) / f"{stem}.md", table)
    print(table)

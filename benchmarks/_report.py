"""What every benchmark suite shares: writing its JSON result atomically."""

from __future__ import annotations

import json
from pathlib import Path

__all__ = ["write_json"]


def write_json(out: Path, name: str, result: dict) -> Path:
    """Write ``result`` as ``out/name`` (JSON), atomically (:func:`tracker.output.atomic_text`:
    a temporary sibling, then ``os.replace``), so an interrupted benchmark never leaves a
    half-written file."""
    from tracker.output import atomic_text

    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    return atomic_text(out / name, json.dumps(result, indent=2) + "\n")

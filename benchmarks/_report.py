"""What every benchmark suite shares: writing its JSON result atomically."""

from __future__ import annotations

import json
from pathlib import Path

from carve.files import atomic_text

__all__ = ["write_json"]


def write_json(out: Path, name: str, result: dict) -> Path:
    """Write ``result`` as ``out/name`` (JSON, the folder created) with
    :func:`carve.files.atomic_text`: an interrupted benchmark never leaves a half-written
    file."""
    return atomic_text(Path(out) / name, json.dumps(result, indent=2) + "\n")

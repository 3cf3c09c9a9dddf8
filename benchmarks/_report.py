"""What every benchmark suite shares: writing its JSON result atomically."""

from __future__ import annotations

import json
import os
import tempfile
from pathlib import Path

__all__ = ["write_json"]


def write_json(out: Path, name: str, result: dict) -> Path:
    """Write ``result`` as ``out/name`` (JSON), atomically: a temporary sibling, then
    ``os.replace``, so an interrupted benchmark never leaves a half-written file."""
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    path = out / name
    fd, tmp = tempfile.mkstemp(dir=out, prefix=f".{path.stem}.", suffix=".json.tmp")
    try:
        with os.fdopen(fd, "w") as f:
            json.dump(result, f, indent=2)
            f.write("\n")
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise
    return path

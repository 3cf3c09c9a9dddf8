"""Small helpers shared by the format modules: atomic text output and error messages."""

from __future__ import annotations

import os
from pathlib import Path

from carve.files import atomic_bytes

from .skeleton import MocapFormatError


def format_error(path: str | os.PathLike, where: str, problem: str, fix: str) -> MocapFormatError:
    """``MocapFormatError("FILE, WHERE: PROBLEM; FIX")`` on one line."""
    location = f"{path}, {where}" if where else f"{path}"
    return MocapFormatError(f"{location}: {problem}; {fix}".replace("\n", " "))


def atomic_write_text(path: str | os.PathLike, text: str) -> Path:
    """Write ``text`` to ``path`` as ASCII with ``\\n`` line ends, atomically
    (:func:`carve.files.atomic_bytes`, which creates missing folders). Returns the path."""
    return atomic_bytes(Path(path), text.encode("ascii"))


def read_text(path: str | os.PathLike, what: str) -> str:
    """The file's text (CRLF or LF); FileNotFoundError naming the file when it is missing."""
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"{path}: {what} file not found; check the path")
    try:
        return path.read_text(encoding="latin-1")
    except OSError as exc:
        raise OSError(
            f"{path}: cannot read the {what} file ({exc.strerror}); check permissions"
        ) from exc

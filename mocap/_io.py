"""Small helpers shared by the format modules: atomic text output and error messages."""

from __future__ import annotations

import os
import tempfile
from pathlib import Path

from .skeleton import MocapFormatError


def format_error(path: str | os.PathLike, where: str, problem: str, fix: str) -> MocapFormatError:
    """``MocapFormatError("FILE, WHERE: PROBLEM; FIX")`` on one line."""
    location = f"{path}, {where}" if where else f"{path}"
    return MocapFormatError(f"{location}: {problem}; {fix}".replace("\n", " "))


def atomic_write_text(path: str | os.PathLike, text: str) -> Path:
    """Write ``text`` to ``path`` via a temporary sibling and ``os.replace`` (never partial)."""
    path = Path(path)
    if not path.parent.is_dir():
        raise FileNotFoundError(f"{path}: folder {path.parent} does not exist; create it first")
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent)
    try:
        with os.fdopen(fd, "w", encoding="ascii", newline="\n") as fh:
            fh.write(text)
        os.chmod(tmp, 0o644)  # mkstemp makes 0600; give the usual file mode
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise
    return path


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

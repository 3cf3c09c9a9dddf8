"""Writing output files: atomically, and with one policy for every verb.

Every file volpose writes goes through :func:`atomic_output`: the content is written to a
temporary sibling and moved into place with ``os.replace`` only once it is complete, so a
failed or interrupted run never leaves a half-written file under the final name. Missing
parent folders are created (as ``mkdir -p`` would), and :func:`check_output` says before any
work starts whether a path can be written at all, so that a command refuses a bad ``--out``
at once instead of failing after the work.

This module sits at the bottom of the package graph (it imports nothing of volpose's), so
every stage can use it.
"""

from __future__ import annotations

import os
import tempfile
from collections.abc import Iterable, Iterator
from contextlib import contextmanager
from pathlib import Path

__all__ = ["OutputPathError", "atomic_output", "atomic_text", "atomic_bytes", "check_output"]


class OutputPathError(ValueError):
    """An output path that cannot be written (a one-line message naming the path and the fix)."""


def _nearest_existing(path: Path) -> Path:
    """The closest ancestor of ``path`` (or ``path`` itself) that exists."""
    p = path.absolute()
    while not p.exists() and p != p.parent:
        p = p.parent
    return p


def check_output(path: str | os.PathLike, *, suffixes: Iterable[str] | None = None,
                 what: str = "output", folder: bool = False) -> Path:
    """Check, before any work, that ``path`` can be written; returns it as a ``Path``.

    Parameters
    ----------
    path : path-like
        The file (or, with ``folder=True``, the folder) a command will write.
    suffixes : iterable of str, optional
        Allowed suffixes (lower case, with the dot, e.g. ``(".bvh", ".amc")``).
    what : str
        What the path is, for the message (e.g. ``"--out"``).
    folder : bool
        The path is a folder to create or fill, not a file.

    Raises
    ------
    OutputPathError
        With one line naming ``what``, the path and the fix: a wrong suffix, a folder where a
        file is wanted (or the reverse), a file in the way of a parent folder, or a parent
        that is not writable.
    """
    p = Path(path)
    if str(path) == "":
        raise OutputPathError(f"{what}: empty path; give a file name")
    if suffixes is not None:
        allowed = tuple(suffixes)
        if p.suffix.lower() not in allowed:
            raise OutputPathError(f"{what} {p}: the name must end in {' or '.join(allowed)}")
    if p.exists():
        if folder and not p.is_dir():
            raise OutputPathError(f"{what} {p}: is a file, not a folder; choose another path")
        if not folder and p.is_dir():
            raise OutputPathError(f"{what} {p}: is a folder; give a file name inside it")
    base = _nearest_existing(p if (folder and p.exists()) else p.parent)
    if not base.is_dir():
        raise OutputPathError(f"{what} {p}: {base} is a file, so the folder cannot be created; "
                              "choose another path")
    if not os.access(base, os.W_OK | os.X_OK):
        raise OutputPathError(f"{what} {p}: folder {base} is not writable; choose another path")
    return p


@contextmanager
def atomic_output(path: str | os.PathLike) -> Iterator[Path]:
    """Yield a temporary sibling of ``path``; on success it replaces ``path`` (``os.replace``).

    Missing parent folders are created first. On an error the temporary file is removed and
    ``path`` is left as it was. The temporary name keeps ``path``'s suffix, so writers that
    choose a format by suffix (matplotlib, numpy, trimesh) write the right one.
    """
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=f".tmp{path.suffix}",
                               dir=path.parent)
    os.close(fd)
    try:
        yield Path(tmp)
        os.chmod(tmp, 0o644)  # mkstemp makes 0600; give the usual file mode
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise


def atomic_text(path: str | os.PathLike, text: str) -> Path:
    """Write ``text`` (UTF-8) to ``path`` through :func:`atomic_output`; returns the path."""
    path = Path(path)
    with atomic_output(path) as tmp:
        tmp.write_text(text, encoding="utf-8")
    return path


def atomic_bytes(path: str | os.PathLike, data: bytes, *, fsync: bool = False) -> Path:
    """Write ``data`` to ``path`` through :func:`atomic_output`; returns the path.

    ``fsync``: flush the data to the disk before the rename, so that a crash of the machine
    cannot leave the new name on an empty file (worth it for a file that took long to make).
    """
    path = Path(path)
    with atomic_output(path) as tmp, open(tmp, "wb") as fh:
        fh.write(data)
        if fsync:
            fh.flush()
            os.fsync(fh.fileno())
    return path

"""The ``volpose`` command's argument types and the checks it makes before any work.

Argument types check syntax only (``A:B``, ``NZ,NA,NR``, a box); ranges are the typed settings'
own checks (:func:`settings` builds a settings dataclass from the options and re-words its
``ValueError`` for the flag). Inputs must exist and be of the right kind; outputs go through
:func:`carve.files.check_output`. :mod:`tracker.cli` uses these; they hold no library logic.
"""

from __future__ import annotations

import argparse
import re
import sys
import warnings
from collections.abc import Callable, Iterable, Iterator, Sequence
from contextlib import contextmanager
from pathlib import Path
from typing import Any

# --- argument types: syntax only; ranges are the settings' checks --------------------------


def _frames(text: str) -> tuple[int | None, int | None]:
    """Parse ``A:B`` (either side may be empty) into a half-open frame range."""
    if ":" not in text:
        raise argparse.ArgumentTypeError(f"expected A:B, got {text!r}")
    a, b = text.split(":", 1)
    try:
        first, last = (int(a) if a else None, int(b) if b else None)
    except ValueError as exc:
        raise argparse.ArgumentTypeError(f"expected integers in A:B, got {text!r}") from exc
    if (first is not None and first < 0) or (last is not None and last < 1) or (
            first is not None and last is not None and first >= last):
        raise argparse.ArgumentTypeError(
            f"expected A:B with 0 <= A < B (frames A to B-1), got {text!r}")
    return first, last


def _box(text: str) -> tuple[float, float, float, float, float, float]:
    import math

    try:
        values = tuple(float(v) for v in text.split(","))
    except ValueError as exc:
        raise argparse.ArgumentTypeError(f"expected X0,Y0,Z0,X1,Y1,Z1, got {text!r}") from exc
    if len(values) != 6 or not all(math.isfinite(v) for v in values):
        raise argparse.ArgumentTypeError(f"expected 6 numbers X0,Y0,Z0,X1,Y1,Z1, got {text!r}")
    if not all(values[i] < values[i + 3] for i in range(3)):
        raise argparse.ArgumentTypeError(
            f"expected X0 < X1, Y0 < Y1 and Z0 < Z1 (metres), got {text!r}")
    return values  # type: ignore[return-value]


def _bins(text: str) -> tuple[int, int, int]:
    try:
        values = tuple(int(v) for v in text.split(","))
    except ValueError as exc:
        raise argparse.ArgumentTypeError(f"expected three integers NZ,NA,NR, got {text!r}") from exc
    if len(values) != 3:
        raise argparse.ArgumentTypeError(f"expected three integers NZ,NA,NR, got {text!r}")
    return values  # type: ignore[return-value]


def _natural(text: str) -> int:
    try:
        value = int(text)
    except ValueError:
        value = -1
    if value < 0:
        raise argparse.ArgumentTypeError(f"expected a whole number >= 0, got {text!r}")
    return value


def _offsets(text: str) -> dict[str, int]:
    """Parse ``cam=N,cam=N`` (frames of each camera's video to skip) into a dict."""
    out: dict[str, int] = {}
    for item in filter(None, (s.strip() for s in text.split(","))):
        name, _, number = item.partition("=")
        if not name or not number.strip().isdigit():
            raise argparse.ArgumentTypeError(
                f"expected CAMERA=N,... with N >= 0 frames to skip, got {item!r}")
        if name.strip() in out:
            raise argparse.ArgumentTypeError(f"camera {name.strip()!r} is given twice")
        out[name.strip()] = int(number)
    if not out:
        raise argparse.ArgumentTypeError(f"expected CAMERA=N,..., got {text!r}")
    return out


# --- checks before any work ----------------------------------------------------------------

#: ``<Class>: <field> must ..., got X`` (the settings dataclasses' ValueError).
_SETTING_ERROR = re.compile(r"^\w+: (\w+) (must .*?)(?:, got .*)?$", re.DOTALL)


def _shown(value: Any) -> str:
    return f"{value:g}" if isinstance(value, float) else str(value)


def _settings(cls: type, flags: dict[str, str | tuple[str, str]], **values: Any) -> Any:
    """``cls(**values)`` (a settings dataclass) from the options the user gave (``None``: not
    given, the class's default), its ``ValueError`` re-worded for the flag that set the field:
    ``flags`` maps a field to its flag, or to ``(flag, what)`` for one part of a flag."""
    given = {k: v for k, v in values.items() if v is not None}
    try:
        return cls(**given)
    except ValueError as exc:
        match = _SETTING_ERROR.match(str(exc))
        if match is None or match.group(1) not in flags or match.group(1) not in given:
            raise
        field, must = match.group(1), match.group(2)
        flag, what = (flags[field], "") if isinstance(flags[field], str) else flags[field]
        raise ValueError(f"{flag}: {what + ' ' if what else ''}{must}, got "
                         f"{_shown(given[field])}") from None


def _option(flag: str, check: Callable[[Any], Any], value: Any) -> Any:
    """``check(value)``, its ``ValueError`` prefixed with the flag."""
    try:
        return check(value)
    except ValueError as exc:
        raise ValueError(f"{flag}: {exc}") from None


def _output(path: Path | None, what: str, *, suffixes: Iterable[str] | None = None,
            folder: bool = False) -> Path | None:
    """:func:`carve.files.check_output` (``None``: the output was not asked for)."""
    if path is None:
        return None
    from carve.files import check_output

    return check_output(path, suffixes=suffixes, what=what, folder=folder)


def _input_file(path: Path | None, what: str, *, suffixes: Sequence[str] | None = None,
                fix: str = "check the path") -> Path | None:
    """An input file must exist, be a file, and have one of ``suffixes``."""
    if path is None:
        return None
    if not path.exists():
        raise FileNotFoundError(f"{what} {path}: no such file; {fix}")
    if path.is_dir():
        raise IsADirectoryError(f"{what} {path}: is a folder, not a file; {fix}")
    if suffixes is not None and path.suffix.lower() not in suffixes:
        raise ValueError(f"{what} {path}: expected a {' or '.join(suffixes)} file")
    return path


def _input_folder(path: Path, what: str, fix: str) -> Path:
    if not path.exists():
        raise FileNotFoundError(f"{what} {path}: no such folder; {fix}")
    if not path.is_dir():
        raise NotADirectoryError(f"{what} {path}: is a file, not a folder; {fix}")
    return path


_CAPTURE_FIX = "give a capture folder (calibration.json and silhouettes/, docs/formats.md)"


def _calibration_input(path: Path | None, what: str) -> Path | None:
    """A calibration file to read (any of :data:`carve.calibration_formats.CALIBRATION_FORMATS`,
    by its name): it must exist and read without error (read here once, before any work)."""
    if path is None:
        return None
    from carve.calibration_formats import calibration_format, read_any_calibration

    _option(what, calibration_format, path)
    if not path.exists():
        raise FileNotFoundError(f"{what} {path}: no such calibration file; check the path")
    _option(what, read_any_calibration, path)
    return path


def _open_capture(path: Path, carving=None):
    """Open a capture folder (its layout is checked, no image is read), and check
    ``--max-missing`` and ``--min-views`` against its camera count."""
    from carve.capture import open_capture

    capture = open_capture(_input_folder(path, "CAPTURE", _CAPTURE_FIX))
    n = len(capture.cameras)
    if carving is not None and carving.max_missing >= n:
        raise ValueError(f"--max-missing: must be at most {n - 1} for the {n} cameras of "
                         f"{path}, got {carving.max_missing}")
    if carving is not None and carving.min_views > n:
        raise ValueError(f"--min-views: must be at most {n} for the {n} cameras of {path}, got "
                         f"{carving.min_views}")
    return capture


def _carving(args) -> Any:
    from carve.hull import CarvingParams

    return _settings(CarvingParams, {"voxel": "--voxel", "max_missing": "--max-missing",
                                     "min_views": "--min-views"},
                     voxel=args.voxel, max_missing=args.max_missing, min_views=args.min_views)


def _descriptor(args) -> Any:
    from descriptor.cylindrical import DescriptorParams

    nz, na, nr = (None, None, None) if args.bins is None else args.bins
    return _settings(DescriptorParams, {"nz": ("--bins", "NZ (height bins)"),
                                        "na": ("--bins", "NA (azimuth bins)"),
                                        "nr": ("--bins", "NR (radius bins)")},
                     nz=nz, na=na, nr=nr)


@contextmanager
def _output_folders(*paths: Path | None) -> Iterator[None]:
    """Create the missing parent folders of the output files ``paths`` (as ``mkdir -p``); if the
    run fails, remove those this created again (when still empty)."""
    made: list[Path] = []
    try:
        for path in paths:
            if path is None:
                continue
            missing = []
            folder = path.absolute().parent
            while not folder.exists():
                missing.append(folder)
                folder = folder.parent
            for folder in reversed(missing):
                folder.mkdir()
                made.append(folder)
        yield
    except BaseException:
        for folder in reversed(made):
            try:
                folder.rmdir()
            except OSError:
                pass
        raise


@contextmanager
def _one_line_warnings(verb: str) -> Iterator[None]:
    """Warnings shown while a verb runs are one line on stderr: ``volpose VERB: warning: ...``."""

    def show(message, category, filename, lineno, file=None, line=None):
        text = str(message).strip().splitlines()
        print(f"volpose {verb}: warning: {text[0] if text else category.__name__}",
              file=sys.stderr)

    with warnings.catch_warnings():
        warnings.showwarning = show
        yield

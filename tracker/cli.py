"""The ``volpose`` command line (DESIGN.md section 10).

Each verb is two small functions: ``_add_<verb>(subparsers)`` declares its arguments and
``_run_<verb>(args)`` does parse -> read -> library call -> write, with heavy imports inside the
function so that ``volpose --help`` stays instant. No logic lives here: everything a verb does is
one call into the library, so it is also possible from Python.

A user's mistake (bad path, bad file, bad option) raises ``ValueError`` or ``OSError`` in the
library; :func:`main` turns it into a one-line message on stderr and exit code 2, never a
traceback.
"""

from __future__ import annotations

import argparse
import sys
from collections.abc import Callable, Sequence
from pathlib import Path

EXIT_OK = 0
EXIT_BAD_INPUT = 2


class _Parser(argparse.ArgumentParser):
    """argparse exits with code 2 on bad usage already; keep its one-line message."""


def _frames(text: str) -> tuple[int | None, int | None]:
    """Parse ``A:B`` (either side may be empty) into a half-open frame range."""
    if ":" not in text:
        raise argparse.ArgumentTypeError(f"expected A:B, got {text!r}")
    a, b = text.split(":", 1)
    try:
        return (int(a) if a else None, int(b) if b else None)
    except ValueError as exc:
        raise argparse.ArgumentTypeError(f"expected integers in A:B, got {text!r}") from exc


def _box(text: str) -> tuple[float, float, float, float, float, float]:
    try:
        values = tuple(float(v) for v in text.split(","))
    except ValueError as exc:
        raise argparse.ArgumentTypeError(f"expected X0,Y0,Z0,X1,Y1,Z1, got {text!r}") from exc
    if len(values) != 6:
        raise argparse.ArgumentTypeError(f"expected 6 numbers X0,Y0,Z0,X1,Y1,Z1, got {text!r}")
    return values  # type: ignore[return-value]


# --- synth ---------------------------------------------------------------------------------


def _add_synth(sub) -> None:
    p = sub.add_parser("synth", help="simulate a multi-view capture from mocap (AMC or BVH)")
    p.add_argument("mocap", type=Path, help="motion file, .amc (needs its .asf) or .bvh")
    p.add_argument("--out", type=Path, required=True, help="capture folder to write")
    p.add_argument("--skeleton", type=Path, default=None,
                   help="ASF skeleton of an AMC (default: the CMU-named file beside it)")
    p.add_argument("--subject", default="average", help="body preset (see studio.SUBJECTS)")
    p.add_argument("--clothing", default="tight", help="tight, skirt or kimono")
    p.add_argument("--frames", type=_frames, default=(None, None),
                   help="capture frames A:B at the capture rate (30 fps)")
    p.add_argument("--seed", type=int, default=0, help="seed of all noise")
    p.add_argument("--noise", default="none", help="none, low, medium or high")
    p.add_argument("--preview", type=Path, default=None,
                   help="also draw the 8 silhouettes of the first frame into this PNG")
    p.set_defaults(run=_run_synth)


def _run_synth(args) -> int:
    from studio.synth import synthesize

    summary = synthesize(
        args.mocap,
        args.out,
        skeleton=args.skeleton,
        subject=args.subject,
        clothing=args.clothing,
        frames=args.frames,
        seed=args.seed,
        noise=args.noise,
        preview=args.preview,
        progress=True,
    )
    print(summary)
    return EXIT_OK


# --- registry ------------------------------------------------------------------------------

_VERBS: tuple[Callable, ...] = (_add_synth,)


def build_parser() -> argparse.ArgumentParser:
    parser = _Parser(
        prog="volpose",
        description="Markerless pose estimation from multi-view 3D volumes.",
    )
    sub = parser.add_subparsers(dest="verb", metavar="VERB", required=True)
    for add in _VERBS:
        add(sub)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point of the ``volpose`` command; returns the exit code."""
    parser = build_parser()
    args = parser.parse_args(argv)
    try:
        return int(args.run(args) or EXIT_OK)
    except (ValueError, OSError) as exc:
        # A user's mistake: one line naming the file and the fix, no traceback.
        message = str(exc).strip().splitlines()[0] if str(exc).strip() else type(exc).__name__
        print(f"volpose {args.verb}: error: {message}", file=sys.stderr)
        return EXIT_BAD_INPUT
    except KeyboardInterrupt:
        print(f"volpose {args.verb}: interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())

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
    p.add_argument("--subject", default="average",
                   help="body preset: average, tall, petite or broad (studio.SUBJECTS)")
    p.add_argument("--clothing", default="tight", help="tight, skirt or kimono")
    p.add_argument("--frames", type=_frames, default=(None, None),
                   help="capture frames A:B at the capture rate (30 fps)")
    p.add_argument("--seed", type=int, default=0, help="seed of all noise")
    p.add_argument("--noise", default="none",
                   help="none, low, medium or high: mask erosion/dilation, blobs, holes and "
                        "jitter of the published calibration")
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


# --- eval ----------------------------------------------------------------------------------


def _add_eval(sub) -> None:
    p = sub.add_parser("eval", help="score an estimate (BVH/AMC) against a capture's ground truth")
    p.add_argument("estimate", type=Path, help="estimated motion, .bvh or .amc (with its .asf)")
    p.add_argument("capture", type=Path, help="capture folder with ground truth")
    p.add_argument("--json", type=Path, default=None, metavar="METRICS.json",
                   help="write all metrics to this JSON file")
    p.add_argument("--plot", type=Path, default=None, metavar="DIR",
                   help="write figures (error over time, per joint, heading) into this folder")
    p.add_argument("--skeleton", type=Path, default=None, metavar="SKEL.asf",
                   help="ASF of an AMC estimate, or the ASF to read a BVH's channels on "
                        "(default: beside the AMC / the truth's skeleton)")
    p.set_defaults(run=_run_eval)


def _run_eval(args) -> int:
    from tracker.evaluation import evaluate_files, write_metrics_json

    evaluation = evaluate_files(args.estimate, args.capture, skeleton=args.skeleton)
    print(evaluation.summary())
    print()
    print(evaluation.table())
    if args.json is not None:
        print(f"metrics: {write_metrics_json(evaluation, args.json)}")
    if args.plot is not None:
        from tracker.plots import write_plots

        for path in write_plots(evaluation, args.plot):
            print(f"figure: {path}")
    return EXIT_OK


# --- carve ---------------------------------------------------------------------------------


def _bins(text: str) -> tuple[int, int, int]:
    try:
        values = tuple(int(v) for v in text.split(","))
    except ValueError as exc:
        raise argparse.ArgumentTypeError(f"expected NZ,NA,NR integers, got {text!r}") from exc
    if len(values) != 3 or min(values) < 1:
        raise argparse.ArgumentTypeError(f"expected 3 positive integers NZ,NA,NR, got {text!r}")
    return values  # type: ignore[return-value]


def _add_carve(sub) -> None:
    p = sub.add_parser("carve", help="carve every frame's visual hull into VOLUMES/<frame>.npz")
    p.add_argument("capture", type=Path, help="capture folder")
    p.add_argument("--out", type=Path, required=True, help="volumes folder to write")
    p.add_argument("--voxel", type=float, default=0.02, help="voxel edge in metres")
    p.add_argument("--box", type=_box, default=None,
                   help="capture box X0,Y0,Z0,X1,Y1,Z1 in metres (default: from the cameras); "
                        "write --box=-1,... when X0 is negative")
    p.add_argument("--max-missing", type=int, default=0,
                   help="cameras a voxel may be outside the silhouette of (noisy masks)")
    p.add_argument("--preview", type=Path, default=None,
                   help="also draw the first non-empty hull into this PNG")
    p.set_defaults(run=_run_carve)


def _run_carve(args) -> int:
    from carve.volumes import carve_capture

    summary = carve_capture(args.capture, args.out, voxel=args.voxel, box=args.box,
                            max_missing=args.max_missing, preview=args.preview, progress=True)
    occ = summary["occupied"]
    print(f"carved {summary['n_frames']} frames into {args.out} "
          f"({summary['shape'][0]}x{summary['shape'][1]}x{summary['shape'][2]} voxels, box "
          f"{', '.join(f'{v:.2f}' for v in summary['box'])} m, tables "
          f"{summary['table_mib']:.1f} MiB); occupied voxels {min(occ, default=0)}.."
          f"{max(occ, default=0)}, {summary['n_empty']} empty frame(s)")
    return EXIT_OK


# --- describe ------------------------------------------------------------------------------


def _add_describe(sub) -> None:
    p = sub.add_parser("describe", help="carve and describe every frame into one .npz")
    p.add_argument("capture", type=Path, help="capture folder")
    p.add_argument("--out", type=Path, required=True, help="descriptor file (.npz) to write")
    p.add_argument("--bins", type=_bins, default=(5, 16, 2),
                   help="height, azimuth and radius bins NZ,NA,NR (default 5,16,2)")
    p.add_argument("--voxel", type=float, default=0.02, help="voxel edge in metres")
    p.add_argument("--box", type=_box, default=None,
                   help="capture box X0,Y0,Z0,X1,Y1,Z1 in metres (default: from the cameras)")
    p.add_argument("--max-missing", type=int, default=0,
                   help="cameras a voxel may be outside the silhouette of (noisy masks)")
    p.set_defaults(run=_run_describe)


def _run_describe(args) -> int:
    from descriptor import DescriptorParams
    from descriptor.sequence import describe_capture, write_descriptors

    if args.out.suffix.lower() != ".npz":
        raise ValueError(f"{args.out}: the descriptor file must end in .npz")
    nz, na, nr = args.bins
    arrays = describe_capture(args.capture, params=DescriptorParams(nz=nz, na=na, nr=nr),
                              voxel=args.voxel, box=args.box, max_missing=args.max_missing,
                              progress=True)
    write_descriptors(args.out, arrays)
    n = len(arrays["empty"])
    print(f"described {n} frames ({arrays['descriptors'].shape[1]} features) into {args.out}; "
          f"{int(arrays['empty'].sum())} empty frame(s)")
    return EXIT_OK


# --- registry ------------------------------------------------------------------------------

# --- train / track ---------------------------------------------------------------------------


def _bins(text: str) -> tuple[int, int, int]:
    try:
        values = tuple(int(v) for v in text.split(","))
    except ValueError as exc:
        raise argparse.ArgumentTypeError(f"expected NZ,NA,NR, got {text!r}") from exc
    if len(values) != 3 or min(values) < 1:
        raise argparse.ArgumentTypeError(f"expected three positive integers NZ,NA,NR, "
                                         f"got {text!r}")
    return values  # type: ignore[return-value]


def _add_train(sub) -> None:
    p = sub.add_parser("train", help="learn a model from captures with ground truth")
    p.add_argument("captures", type=Path, nargs="+", help="capture folders with ground truth")
    p.add_argument("--out", type=Path, required=True, help="model file to write (.npz)")
    p.add_argument("--latent-dim", type=int, default=6, help="GPDM latent dimension (6)")
    p.add_argument("--unbalanced", action="store_true", help="plain (not balanced) GPDM")
    p.add_argument("--iterations", type=int, default=300, help="GPDM optimiser budget (300)")
    p.add_argument("--optimiser", default="lbfgs", help="lbfgs, bfgs, cg or gd")
    p.add_argument("--voxel", type=float, default=0.02, help="voxel edge in metres (0.02)")
    p.add_argument("--bins", type=_bins, default=(5, 16, 2), help="descriptor bins NZ,NA,NR")
    p.add_argument("--max-missing", type=int, default=0,
                   help="a voxel may fall outside this many silhouettes (noisy masks)")
    p.add_argument("--augment", type=int, default=None, metavar="K",
                   help="render each capture's ground truth on K random bodies in other clothes "
                        "too, for the back-mapping (default 4; 0: off)")
    p.add_argument("--augment-stride", type=int, default=None, metavar="N",
                   help="the augmentation bodies dance every N-th frame (default 2)")
    p.add_argument("--seed", type=int, default=0)
    p.set_defaults(run=_run_train)


def _run_train(args) -> int:
    if args.out.suffix.lower() != ".npz":
        raise ValueError(f"{args.out}: the model file must end in .npz")
    from tracker.training import DEFAULT_AUGMENT, DEFAULT_AUGMENT_STRIDE, train

    augment = DEFAULT_AUGMENT if args.augment is None else args.augment
    stride = DEFAULT_AUGMENT_STRIDE if args.augment_stride is None else args.augment_stride
    if augment < 0:
        raise ValueError(f"--augment must be >= 0, got {augment}")
    if stride < 1:
        raise ValueError(f"--augment-stride must be >= 1, got {stride}")
    model = train(args.captures, latent_dim=args.latent_dim, balanced=not args.unbalanced,
                  max_iters=args.iterations, optimiser=args.optimiser, seed=args.seed,
                  voxel=args.voxel, bins=args.bins, max_missing=args.max_missing,
                  augment=augment, augment_stride=stride, progress=True)
    model.save(args.out)
    print(model.summary())
    print(f"wrote {args.out}")
    return EXIT_OK


def _add_track(sub) -> None:
    p = sub.add_parser("track", help="estimate joint angles for every frame of a capture")
    p.add_argument("model", type=Path, help="model file from `volpose train`")
    p.add_argument("capture", type=Path, help="capture folder")
    p.add_argument("--out", type=Path, required=True, help="estimate to write (.bvh or .amc)")
    p.add_argument("--skeleton", type=Path, default=None,
                   help="apply the angles to this ASF skeleton (default: the training subject's)")
    p.add_argument("--json", type=Path, default=None, help="per-frame details (JSON)")
    p.add_argument("--particles", type=int, default=None,
                   help="particles of the tracker (default: TrackingParams' default, 120)")
    p.add_argument("--seed", type=int, default=0)
    p.set_defaults(run=_run_track)


def _run_track(args) -> int:
    from gpdm_jax.model import Model
    from tracker.output import MOTION_SUFFIXES, write_estimate, write_frames_json
    from tracker.tracking import TrackingParams, VolumeTracker, track_capture
    from tracker.training import skeleton_of

    if args.out.suffix.lower() not in MOTION_SUFFIXES:
        raise ValueError(f"{args.out}: the estimate must end in {', '.join(MOTION_SUFFIXES)}")
    model = Model.load(args.model)
    if args.skeleton is not None:
        import mocap

        if args.skeleton.suffix.lower() != ".asf":
            raise ValueError(f"{args.skeleton}: --skeleton must be an ASF file (the estimate's "
                             "channels are the ASF joint angles)")
        skeleton = mocap.read_asf(args.skeleton)
    else:
        skeleton = skeleton_of(model)
    params = TrackingParams() if args.particles is None else TrackingParams(
        n_particles=args.particles)
    tracker = VolumeTracker(model, params)
    result = track_capture(tracker, args.capture, seed=args.seed, progress=True)
    fps = float(model.metadata.get("fps", 30.0))
    write_estimate(result.estimates, args.out, skeleton, fps=fps)
    if args.json is not None:
        write_frames_json(result.estimates, args.json, extra={"timings": result.timings})
    t = result.timings
    print(f"wrote {args.out}: {result.estimates.n_frames} frames, "
          f"{result.estimates.n_estimated} with an estimate")
    print(f"median per frame: read {t['read_ms']:.1f} ms, carve {t['carve_ms']:.1f} ms, "
          f"describe {t['describe_ms']:.1f} ms, track {t['track_ms']:.2f} ms; end to end "
          f"{t['wall_fps']:.1f} frames/s wall ({t['end_to_end_fps']:.1f} with the stages one "
          f"after another); compile {t['compile_s']:.1f} s ({t['threads']})")
    return EXIT_OK


# --- demo ----------------------------------------------------------------------------------


def _add_demo(sub) -> None:
    p = sub.add_parser("demo", help="the whole story on the shipped mocap: simulate, train, "
                                    "track, evaluate, report")
    p.add_argument("--out", type=Path, default=Path("volpose-demo"),
                   help="output folder (default volpose-demo)")
    p.add_argument("--quick", action="store_true",
                   help="a small run: one dance, 60 training frames, one 40-frame test subject")
    p.add_argument("--seed", type=int, default=0, help="seed of the fit and the tracker")
    p.set_defaults(run=_run_demo)


def _run_demo(args) -> int:
    from tracker.demo import run_demo

    result = run_demo(args.out, quick=args.quick, seed=args.seed, progress=True)
    print()
    print(result.table())
    print()
    print(f"total {result.total_s:.1f} s on {result.machine['cores']} cores "
          f"(JAX backend {result.machine['jax_backend']})")
    print(f"report: {result.report}")
    return EXIT_OK


# --- bench ---------------------------------------------------------------------------------


def _add_bench(sub) -> None:
    p = sub.add_parser("bench", help="benchmark volpose against the seed method and baselines "
                                     "(accuracy, ablations)")
    p.add_argument("suites", nargs="*", metavar="SUITE",
                   help="suites to run (benchmarks.bench.SUITES): accuracy (every method on "
                        "the train/test protocol), ablations (particles, descriptor "
                        "resolution, latent dimension); default all")
    p.add_argument("--quick", action="store_true",
                   help="a small run: one dance, one test subject, tiny ablations")
    p.add_argument("--out", type=Path, default=Path("volpose-bench"),
                   help="output folder (default volpose-bench); complete captures already in "
                        "it are reused")
    p.add_argument("--seed", type=int, default=0, help="seed of the simulator, fits, trackers")
    p.set_defaults(run=_run_bench)


def _run_bench(args) -> int:
    from benchmarks.bench import run_from_args

    run_from_args(args)
    return EXIT_OK


_VERBS: tuple[Callable, ...] = (_add_synth, _add_eval, _add_carve, _add_describe, _add_train,
                                _add_track, _add_demo, _add_bench)


def build_parser() -> argparse.ArgumentParser:
    parser = _Parser(
        prog="volpose",
        description="Markerless pose estimation from multi-view 3D volumes.",
    )
    sub = parser.add_subparsers(dest="verb", metavar="VERB", required=True)
    for add in _VERBS:
        add(sub)
    return parser


def _single_threaded_kernels() -> None:
    """volpose's CPU settings (:func:`tracker.runtime.configure_cpu`: one thread per kernel,
    synchronous dispatch, the compilation cache ``VOLPOSE_CACHE_DIR`` names if set), before
    any JAX computation; the user's ``XLA_FLAGS`` / ``OPENBLAS_NUM_THREADS`` /
    ``VOLPOSE_ASYNC_DISPATCH`` win."""
    from tracker.runtime import configure_cpu

    configure_cpu()


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point of the ``volpose`` command; returns the exit code."""
    parser = build_parser()
    args = parser.parse_args(argv)  # --help exits here, before JAX is imported
    try:
        _single_threaded_kernels()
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

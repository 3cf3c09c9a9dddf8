"""The ``volpose`` command line (README.md, "Command line"; the files it reads and writes are
described in docs/formats.md).

Each verb is two small functions: ``_add_<verb>(subparsers)`` declares its arguments and
``_run_<verb>(args)`` does parse -> check -> read -> library call -> write, with heavy imports
inside the function so that ``volpose --help`` stays instant. No logic lives here: everything a
verb does is one call into the library, so it is also possible from Python.

Every option is checked before any work starts, and a refused run creates nothing:

- the options become the library's typed settings (:class:`carve.hull.CarvingParams`,
  :class:`descriptor.DescriptorParams`, :class:`tracker.params.TrainingParams`,
  :class:`tracker.params.TrackingParams`) right after parsing, and their ``ValueError`` is
  re-worded for the flag (``--voxel: must be an edge in metres in [0.001, 1], got 0``);
- inputs must exist and be of the right kind; outputs go through
  :func:`carve.files.check_output` (suffix, a file or folder in the way, a folder that is not
  writable). Missing parent folders of an output are created (as ``mkdir -p``), and removed
  again if the run fails.

A user's mistake raises ``ValueError`` or ``OSError`` (in the library or here); :func:`main`
turns it into a one-line message on stderr and exit code 2, never a traceback. Usage errors
are one line too.
"""

from __future__ import annotations

import argparse
import sys
import warnings
from collections.abc import Callable, Sequence
from pathlib import Path

from tracker._cli_checks import (
    _CAPTURE_FIX,
    _bins,
    _box,
    _calibration_input,
    _carving,
    _descriptor,
    _frames,
    _input_file,
    _input_folder,
    _natural,
    _offsets,
    _one_line_warnings,
    _open_capture,
    _option,
    _output,
    _output_folders,
    _settings,
)

EXIT_OK = 0
EXIT_BAD_INPUT = 2


class _Parser(argparse.ArgumentParser):
    """argparse with one-line usage errors (exit code 2): the message and where help is."""

    def error(self, message: str):  # type: ignore[override]
        self.exit(EXIT_BAD_INPUT, f"{self.prog}: error: {message} (see `{self.prog} --help`)\n")


class _Version(argparse.Action):
    """``--version``: ``volpose <version>`` from the installed distribution's metadata."""

    def __init__(self, option_strings, dest=argparse.SUPPRESS, default=argparse.SUPPRESS,
                 help="print the version and exit"):
        super().__init__(option_strings, dest=dest, default=default, nargs=0, help=help)

    def __call__(self, parser, namespace, values, option_string=None):
        from importlib.metadata import PackageNotFoundError, version

        try:
            number = version("volpose")
        except PackageNotFoundError:
            number = "(not installed: running from a source tree)"
        print(f"volpose {number}")
        parser.exit(EXIT_OK)


class _Unavailable(Exception):
    """A verb that cannot run in this installation (its message says why and what to do)."""


# --- synth ---------------------------------------------------------------------------------


def _add_synth(sub) -> None:
    p = sub.add_parser("synth", help="simulate a multi-view capture from mocap (AMC or BVH)")
    p.add_argument("mocap", type=Path,
                   help="motion file, .amc (needs its .asf) or .bvh; or the name of a take "
                        "shipped with volpose (mocap.SHIPPED_TAKES, e.g. 18_15.amc)")
    p.add_argument("--out", type=Path, required=True, help="capture folder to write")
    p.add_argument("--skeleton", type=Path, default=None,
                   help="ASF skeleton of an AMC (default: the CMU-named file beside it)")
    p.add_argument("--subject", default="average",
                   help="body preset: average, tall, petite or broad (studio.SUBJECTS)")
    p.add_argument("--clothing", default="tight", help="tight, skirt or kimono")
    p.add_argument("--frames", type=_frames, default=(None, None),
                   help="capture frames A:B at the capture rate (30 fps, or the calibration's)")
    p.add_argument("--seed", type=_natural, default=0, help="seed of all noise")
    p.add_argument("--noise", default="none",
                   help="none, low, medium or high: mask erosion/dilation, blobs, holes and "
                        "jitter of the published calibration")
    p.add_argument("--preview", type=Path, default=None,
                   help="also draw every camera's silhouette of the first frame into this PNG")
    p.add_argument("--calibration", type=Path, default=None, metavar="CALIB",
                   help="render through this rig instead of the studio's 8-camera ring: its "
                   "cameras, image sizes and frame rate, the performer placed at the centre of "
                   "its common view (calibration.json, *.toml, intri.yml, *.qca)")
    p.set_defaults(run=_run_synth)


def _motion_file(path: Path) -> tuple[Path, str | None]:
    """The motion file to read, and a note when it is the shipped take ``path`` names."""
    import mocap

    if path.exists():
        return _input_file(path, "MOCAP", suffixes=(".amc", ".bvh")), None
    if str(path) == path.name and path.name in mocap.SHIPPED_TAKES:
        shipped = mocap.shipped(path.name)
        return shipped, (f"volpose synth: {path} is not a file here; using the take shipped "
                         f"with volpose ({shipped})")
    raise FileNotFoundError(f"{path}: no such motion file; give the path of a .amc or .bvh "
                            f"file, or a take shipped with volpose: "
                            f"{', '.join(mocap.SHIPPED_TAKES)}")


def _run_synth(args) -> int:
    from studio.body import get_subject
    from studio.clothing import CLOTHING
    from studio.noise import get_noise
    from studio.synth import synthesize

    _option("--subject", get_subject, args.subject)
    if args.clothing not in CLOTHING:
        raise ValueError(f"--clothing: unknown clothing {args.clothing!r}; choose one of "
                         f"{', '.join(CLOTHING)}")
    _option("--noise", get_noise, args.noise)
    _output(args.out, "--out", folder=True)
    _output(args.preview, "--preview", suffixes=(".png",))
    skeleton = _input_file(args.skeleton, "--skeleton", suffixes=(".asf",))
    source, note = _motion_file(args.mocap)
    _calibration_input(args.calibration, "--calibration")
    if note:
        print(note, file=sys.stderr)
    with _output_folders(args.preview):
        summary = synthesize(source, args.out, skeleton=skeleton, subject=args.subject,
                             clothing=args.clothing, frames=args.frames, seed=args.seed,
                             noise=args.noise, preview=args.preview, progress=True,
                             calibration=args.calibration)
    print(summary)
    return EXIT_OK


# --- segment -------------------------------------------------------------------------------


def _add_segment(sub) -> None:
    p = sub.add_parser("segment", help="camera videos to a capture folder of silhouettes")
    p.add_argument("videos", type=Path, metavar="VIDEOS",
                   help="folder with one video per camera, named after it (cam_01 finds "
                   "cam01.mp4)")
    p.add_argument("--calibration", type=Path, required=True, metavar="CALIB",
                   help="the cameras: calibration.json, *.toml (Pose2Sim, anipose), intri.yml "
                   "(OpenCV), *.qca (Qualisys)")
    p.add_argument("--out", type=Path, required=True, help="capture folder to write")
    p.add_argument("--method", default=None,
                   help="person (a learned person segmenter, the segment extra; the default "
                   "when installed) or background (background subtraction)")
    p.add_argument("--background", type=Path, default=None, metavar="PLATE",
                   help="--method background: folder of clean plates (videos or images of the "
                   "empty scene), one per camera; without it the take's own median, where "
                   "still parts become background")
    p.add_argument("--frames", type=_frames, default=(None, None),
                   help="capture frames A:B (frames of the videos, after --offsets)")
    p.add_argument("--offsets", type=_offsets, default=None, metavar="CAM=N,...",
                   help="frames to skip at the start of a camera's video (unsynchronised "
                   "starts)")
    p.add_argument("--preview", type=Path, default=None,
                   help="also draw the first frame's images with their silhouettes into this "
                   "PNG")
    p.set_defaults(run=_run_segment)


def _run_segment(args) -> int:
    from carve.segmentation import plan_segmentation, run_segmentation

    _output(args.out, "--out", folder=True)
    _output(args.preview, "--preview", suffixes=(".png",))
    _input_folder(args.videos, "VIDEOS", "give the folder of the videos, one per camera")
    _calibration_input(args.calibration, "--calibration")
    if args.background is not None:
        _input_folder(args.background, "--background",
                      "give the folder of the clean plates, one per camera")
    plan = plan_segmentation(args.videos, args.calibration, method=args.method,
                             background=args.background, frames=args.frames,
                             offsets=args.offsets)
    for line in (*plan.notes, *plan.mapping_lines()):
        print(f"volpose segment: {line}", file=sys.stderr)
    with _output_folders(args.out, args.preview):
        summary = run_segmentation(plan, args.out, preview=args.preview, progress=True)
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
    p.add_argument("--train", type=Path, nargs="+", default=None, metavar="CAPTURE",
                   help="the training captures of the model: also print the floors (mean "
                        "pose; nearest training pose, whole, by halves and by limb group)")
    p.set_defaults(run=_run_eval)


def _run_eval(args) -> int:
    from tracker.evaluation import evaluate_files, write_metrics_json

    _output(args.json, "--json", suffixes=(".json",))
    _output(args.plot, "--plot", folder=True)
    _input_file(args.estimate, "ESTIMATE", suffixes=(".bvh", ".amc"),
                fix="give the estimate `volpose track` wrote")
    _input_folder(args.capture, "CAPTURE", _CAPTURE_FIX)
    _input_file(args.skeleton, "--skeleton", suffixes=(".asf",))
    train_truths = [_ground_truth(c, "--train") for c in args.train or ()]
    evaluation = evaluate_files(args.estimate, args.capture, skeleton=args.skeleton)
    print(evaluation.summary())
    print()
    print(evaluation.table())
    floors = None
    if train_truths:
        from carve.capture import open_capture
        from tracker.baselines import floors_of

        floors = floors_of(train_truths, open_capture(args.capture).ground_truth())
        print()
        print(floors.summary(evaluation.rms_deg))
    with _output_folders(args.json):
        if args.json is not None:
            print(f"metrics: {write_metrics_json(evaluation, args.json, floors=floors)}")
        if args.plot is not None:
            from tracker.figures import write_plots

            for path in write_plots(evaluation, args.plot):
                print(f"figure: {path}")
    return EXIT_OK


def _ground_truth(path: Path, option: str):
    """The ground truth of the capture folder ``path`` given to ``option`` (checked)."""
    from carve.capture import open_capture

    _input_folder(path, option, _CAPTURE_FIX)
    truth = open_capture(path).ground_truth()
    if truth is None:
        raise ValueError(f"{option} {path}: the capture has no ground truth (poses.amc + "
                         "skeleton.asf, or poses.bvh); give the captures the model was "
                         "trained on")
    return truth


# --- carve ---------------------------------------------------------------------------------


def _add_carving_options(p, *, box: bool = True) -> None:
    p.add_argument("--voxel", type=float, default=None,
                   help="voxel edge in metres, 0.001 to 1 (default 0.02)")
    if box:
        p.add_argument("--box", type=_box, default=None,
                       help="capture box X0,Y0,Z0,X1,Y1,Z1 in metres (default: from the "
                            "cameras); write --box=-1,... when X0 is negative")
    p.add_argument("--max-missing", type=int, default=None,
                   help="cameras a voxel may be outside the silhouette of, 0 to cameras - 1 "
                        "(default 0; more for noisy masks)")
    p.add_argument("--min-views", type=int, default=None,
                   help="a voxel seen by fewer cameras is never occupied, 1 to cameras "
                        "(default 2; the camera count when the box's corners, seen by only "
                        "some cameras, grow ghosts: a rig of few cameras)")


def _add_carve(sub) -> None:
    p = sub.add_parser("carve", help="carve every frame's visual hull into VOLUMES/<frame>.npz")
    p.add_argument("capture", type=Path, help="capture folder")
    p.add_argument("--out", type=Path, required=True, help="volumes folder to write")
    _add_carving_options(p)
    p.add_argument("--preview", type=Path, default=None,
                   help="also draw the first non-empty hull into this PNG")
    p.add_argument("--mesh", type=Path, default=None, metavar="FOLDER",
                   help="also write each hull as a mesh, FOLDER/<frame>.ply (the boundary of its "
                   "voxels, world metres)")
    p.add_argument("--mesh-format", choices=("ply", "glb", "obj", "stl"), default="ply",
                   help="format of the --mesh files (default ply)")
    p.set_defaults(run=_run_carve)


def _run_carve(args) -> int:
    from carve.volumes import carve_capture
    from descriptor.cylindrical import bin_colours

    carving = _carving(args)
    _output(args.out, "--out", folder=True)
    _output(args.preview, "--preview", suffixes=(".png",))
    _output(args.mesh, "--mesh", folder=True)
    capture = _open_capture(args.capture, carving)
    with _output_folders(args.preview):
        summary = carve_capture(capture, args.out, carving=carving, box=args.box,
                                preview=args.preview,
                                preview_colours=bin_colours, mesh=args.mesh,
                                mesh_format=args.mesh_format, progress=True)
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
    p.add_argument("--bins", type=_bins, default=None,
                   help="height, azimuth and radius bins NZ,NA,NR, each >= 1 (default 5,16,2)")
    _add_carving_options(p)
    p.set_defaults(run=_run_describe)


def _run_describe(args) -> int:
    from descriptor.sequence import describe_capture, write_descriptors

    carving, descriptor = _carving(args), _descriptor(args)
    _output(args.out, "--out", suffixes=(".npz",))
    capture = _open_capture(args.capture, carving)
    with _output_folders(args.out):
        arrays = describe_capture(capture, carving=carving, descriptor=descriptor, box=args.box,
                                  progress=True)
        write_descriptors(args.out, arrays)
    n = len(arrays["empty"])
    print(f"described {n} frames ({arrays['descriptors'].shape[1]} features) into {args.out}; "
          f"{int(arrays['empty'].sum())} empty frame(s)")
    return EXIT_OK


# --- calib ---------------------------------------------------------------------------------


def _add_calib(sub) -> None:
    p = sub.add_parser("calib", help="camera calibrations: convert between the studio formats")
    actions = p.add_subparsers(dest="action", metavar="ACTION", required=True)
    c = actions.add_parser(
        "convert", help="read a calibration and write it in another format (chosen by the name)",
        description="Formats, by file name (carve.calibration_formats): calibration.json "
        "(volpose); *.toml (Pose2Sim, anipose); intri.yml + extri.yml (OpenCV FileStorage, "
        "EasyMocap); *.qca, *.qca.txt, *.xml (Qualisys QTM, read only).")
    c.add_argument("source", type=Path, help="the calibration to read (a file, or the folder of "
                   "intri.yml / extri.yml)")
    c.add_argument("out", type=Path, help="the calibration to write: calibration.json, *.toml "
                   "or .../intri.yml")
    c.add_argument("--fps", type=float, default=None,
                   help="frame rate to record (default: the source's, else 30)")
    c.set_defaults(run=_run_calib_convert)


def _run_calib_convert(args) -> int:
    import math

    from carve.calibration_formats import (
        CALIBRATION_FORMATS,
        calibration_format,
        opencv_folder,
        read_any_calibration,
        write_any_calibration,
    )

    if args.fps is not None and not (math.isfinite(args.fps) and args.fps > 0):
        raise ValueError(f"--fps: must be a positive frame rate, got {args.fps:g}")
    source_kind = _option("SOURCE", calibration_format, args.source)
    out_kind = _option("OUT", calibration_format, args.out)
    if out_kind == "qca":
        raise ValueError(f"OUT {args.out}: volpose does not write Qualisys QCA; write "
                         "calibration.json, a .toml or .../intri.yml")
    if out_kind == "opencv":
        _option("OUT", opencv_folder, args.out)
    _output(args.out, "OUT")
    if not args.source.exists():
        raise FileNotFoundError(f"SOURCE {args.source}: no such calibration; check the path")
    calibration = read_any_calibration(args.source, fps=args.fps)
    with _output_folders(args.out):
        written = write_any_calibration(args.out, calibration)
    print(f"{calibration.n_views} cameras ({', '.join(calibration.names)}) from {args.source} "
          f"({CALIBRATION_FORMATS[source_kind]}) -> {written}")
    return EXIT_OK


# --- train ---------------------------------------------------------------------------------


def _add_train(sub) -> None:
    p = sub.add_parser("train", help="learn a model from captures with ground truth")
    p.add_argument("captures", type=Path, nargs="+", metavar="CAPTURE",
                   help="capture folders with ground truth")
    p.add_argument("--out", type=Path, required=True, help="model file to write (.npz)")
    p.add_argument("--latent-dim", type=int, default=None, help="GPDM latent dimension (6)")
    p.add_argument("--unbalanced", action="store_true", help="plain (not balanced) GPDM")
    p.add_argument("--evaluations", type=int, default=None, metavar="N",
                   help="budget of the GPDM fit, in evaluations of its objective and gradient "
                        "(300); a warning says when it ends the fit before it converges")
    p.add_argument("--iterations", type=int, default=None, dest="iterations", metavar="N",
                   help=argparse.SUPPRESS)  # deprecated alias of --evaluations
    p.add_argument("--optimiser", default=None, help="lbfgs (default), bfgs, cg or gd")
    p.add_argument("--bins", type=_bins, default=None,
                   help="descriptor bins NZ,NA,NR, each >= 1 (default 5,16,2)")
    _add_carving_options(p, box=False)
    p.add_argument("--augment", type=int, default=None, metavar="K",
                   help="render each capture's ground truth on K random bodies in other clothes "
                        "too, for the back-mapping (default 4; 0: off)")
    p.add_argument("--augment-stride", type=int, default=None, metavar="N",
                   help="the augmentation bodies dance every N-th frame (default 2)")
    p.add_argument("--seed", type=int, default=None, help="seed of the fit (default 0)")
    p.set_defaults(run=_run_train)


def _run_train(args) -> int:
    from tracker.params import TrainingParams
    from tracker.training import NotConvergedWarning, train

    budget_flag = "--evaluations"
    if args.iterations is not None:
        if args.evaluations is not None:
            raise ValueError("--iterations: a deprecated name of --evaluations; give "
                             "--evaluations only")
        budget_flag, args.evaluations = "--iterations", args.iterations
    params = _settings(
        TrainingParams,
        {"latent_dim": "--latent-dim", "evaluations": budget_flag, "optimiser": "--optimiser",
         "seed": "--seed", "augment": "--augment", "augment_stride": "--augment-stride"},
        latent_dim=args.latent_dim, balanced=not args.unbalanced, evaluations=args.evaluations,
        optimiser=args.optimiser, seed=args.seed, augment=args.augment,
        augment_stride=args.augment_stride)
    carving, descriptor = _carving(args), _descriptor(args)
    _output(args.out, "--out", suffixes=(".npz",))
    for capture in args.captures:
        _open_capture(capture, carving)
    if budget_flag == "--iterations":
        print("volpose train: warning: --iterations is deprecated (it counts evaluations of the "
              "GPDM objective and gradient, not steps); use --evaluations N", file=sys.stderr)
    with _output_folders(args.out):
        with warnings.catch_warnings():
            # Shown as one line (_one_line_warnings), never raised, whatever the filters.
            warnings.simplefilter("always", NotConvergedWarning)
            model = train(args.captures, params, carving=carving, descriptor=descriptor,
                          progress=True)
        model.save(args.out)
    print(model.summary())
    print(f"wrote {args.out}")
    return EXIT_OK


# --- track ---------------------------------------------------------------------------------


def _add_track(sub) -> None:
    p = sub.add_parser("track", help="estimate joint angles for every frame of a capture")
    p.add_argument("model", type=Path, help="model file from `volpose train`")
    p.add_argument("capture", type=Path, help="capture folder")
    p.add_argument("--out", type=Path, required=True,
                   help="estimate to write: joint angles (.bvh, .amc) or joint positions in "
                   "mm, world frame (.trc for OpenSim/Pose2Sim, .c3d)")
    p.add_argument("--skeleton", type=Path, default=None,
                   help="apply the angles to this ASF skeleton (default: the training subject's)")
    p.add_argument("--json", type=Path, default=None,
                   help="per-frame details (JSON): heading, root, confidence, joint angles and "
                   "joint positions")
    p.add_argument("--particles", type=int, default=None,
                   help="particles of the tracker, >= 1 (default: TrackingParams' default, 120)")
    p.add_argument("--seed", type=_natural, default=0, help="seed of the particle filter")
    p.add_argument("--settle-sides", action=argparse.BooleanOptionalAction, default=None,
                   help="track the take twice, the second pass with the performer's front and "
                   "back settled over the whole take (offline only; default: TrackingParams' "
                   "settle_sides)")
    p.add_argument("--smooth", type=int, default=None, metavar="FRAMES",
                   help="average each frame's joint angles with those of the frames around it, "
                   "this many in all, and the headings likewise; odd; 0 or 1: none; the window "
                   "stops at gaps, re-initialisations and turns round (offline only; default: "
                   "TrackingParams' default, 5)")
    p.add_argument("--rerun", type=Path, default=None, metavar="FILE.rrd",
                   help="also write a 3D recording (rerun): cameras, silhouettes, hulls, the "
                   "estimate and the ground truth (needs the viewer extra)")
    p.set_defaults(run=_run_track)


def _run_track(args) -> int:
    import mocap
    from gpdm_jax.model import Model
    from tracker.live import track_capture
    from tracker.output import (
        ESTIMATE_SUFFIXES,
        joint_positions,
        write_estimate,
        write_frames_json,
    )
    from tracker.params import TrackingParams
    from tracker.tracking import VolumeTracker
    from tracker.training import skeleton_of

    params = _settings(TrackingParams, {"n_particles": "--particles",
                                        "smooth_window": "--smooth"},
                       n_particles=args.particles, settle_sides=args.settle_sides,
                       smooth_window=args.smooth)
    _output(args.out, "--out", suffixes=ESTIMATE_SUFFIXES)
    if args.out.suffix.lower() == ".c3d":
        from mocap.trc import require_c3d

        _option("--out", lambda _: require_c3d(), args.out)  # the optional extra, before work
    _output(args.json, "--json", suffixes=(".json",))
    if args.rerun is not None:
        from tracker.viewer import require_rerun

        _option("--rerun", lambda _: require_rerun(), args.rerun)  # the optional extra
        _output(args.rerun, "--rerun", suffixes=(".rrd",))
    _input_file(args.model, "MODEL", fix="train one with `volpose train`")
    _input_file(args.skeleton, "--skeleton", suffixes=(".asf",),
                fix="give an ASF file (the estimate's channels are the ASF joint angles)")
    capture = _open_capture(args.capture)
    model = Model.load(args.model)
    skeleton = mocap.read_asf(args.skeleton) if args.skeleton is not None else skeleton_of(model)
    with _output_folders(args.out, args.json, args.rerun):
        result = track_capture(VolumeTracker(model, params), capture, seed=args.seed,
                               progress=True)
        fps = float(model.metadata.get("fps", 30.0))
        write_estimate(result.estimates, args.out, skeleton, fps=fps)
        if args.json is not None:
            write_frames_json(result.estimates, args.json, extra={"timings": result.timings},
                              joints=joint_positions(result.estimates, skeleton, fps=fps))
        if args.rerun is not None:
            from tracker.output import estimates_to_motion
            from tracker.settings import settings_of
            from tracker.viewer import write_recording

            # The motion write_estimate wrote, on the hulls carved as the tracker carved them.
            recording = write_recording(
                capture, args.rerun, estimate=estimates_to_motion(result.estimates, skeleton,
                                                                  fps=fps),
                carving=settings_of(model).carving, progress=True)
    t = result.timings
    print(f"wrote {args.out}: {result.estimates.n_frames} frames, "
          f"{result.estimates.n_estimated} with an estimate")
    print(f"median per frame: read {t['read_ms']:.1f} ms, carve {t['carve_ms']:.1f} ms, "
          f"describe {t['describe_ms']:.1f} ms, track {t['track_ms']:.2f} ms; end to end "
          f"{t['wall_fps']:.1f} frames/s wall ({t['end_to_end_fps']:.1f} with the stages one "
          f"after another); compile {t['compile_s']:.1f} s ({t['threads']})")
    if t["settle_s"] is not None:
        print(f"front and back settled over the take in a second pass: {t['settle_s']:.1f} s")
    if args.rerun is not None:
        print(recording)
    return EXIT_OK


# --- view ----------------------------------------------------------------------------------


def _add_view(sub) -> None:
    p = sub.add_parser("view", help="look at a capture in 3D (rerun): cameras, silhouettes, "
                       "hulls, estimated and true skeletons, error over time")
    p.add_argument("capture", type=Path, help="capture folder")
    p.add_argument("--estimate", type=Path, default=None, metavar="FILE",
                   help="an estimate (.bvh, or .amc with its .asf) from `volpose track`")
    p.add_argument("--skeleton", type=Path, default=None, metavar="SKEL.asf",
                   help="ASF of an AMC estimate (default: beside it)")
    p.add_argument("--volumes", type=Path, default=None, metavar="DIR",
                   help="hulls from `volpose carve --out DIR` (default: carve each frame)")
    p.add_argument("--frames", type=_frames, default=(None, None),
                   help="capture frames A:B (default: all)")
    _add_carving_options(p, box=False)
    where = p.add_mutually_exclusive_group(required=True)
    where.add_argument("--out", type=Path, default=None, metavar="FILE.rrd",
                       help="write the recording to this file (no display needed; open it "
                       "with `rerun FILE.rrd`)")
    where.add_argument("--spawn", action="store_true",
                       help="open the recording in a rerun viewer on this machine")
    p.set_defaults(run=_run_view)


def _run_view(args) -> int:
    from tracker.viewer import check_display, require_rerun, write_recording

    require_rerun()  # the optional extra, before anything else
    if args.spawn:
        check_display()
    carving = _carving(args)
    _output(args.out, "--out", suffixes=(".rrd",))
    _input_file(args.estimate, "--estimate", suffixes=(".bvh", ".amc"),
                fix="give the estimate `volpose track` wrote")
    _input_file(args.skeleton, "--skeleton", suffixes=(".asf",))
    if args.volumes is not None:
        _input_folder(args.volumes, "--volumes", "give the folder `volpose carve --out` wrote")
    capture = _open_capture(args.capture, carving)
    with _output_folders(args.out):
        summary = write_recording(capture, args.out, estimate=args.estimate,
                                  skeleton=args.skeleton, volumes=args.volumes,
                                  frames=args.frames, carving=carving, spawn=args.spawn,
                                  progress=True)
    print(summary)
    return EXIT_OK


# --- demo ----------------------------------------------------------------------------------


def _add_demo(sub) -> None:
    p = sub.add_parser("demo", help="the whole story on the shipped mocap: simulate, train, "
                                    "track, evaluate, report")
    p.add_argument("--out", type=Path, default=Path("volpose-demo"),
                   help="output folder (default volpose-demo)")
    p.add_argument("--quick", action="store_true",
                   help="a small run: one dance, 60 training frames, one 40-frame test subject")
    p.add_argument("--seed", type=_natural, default=0, help="seed of the fit and the tracker")
    p.set_defaults(run=_run_demo)


def _run_demo(args) -> int:
    from tracker.demo import run_demo

    _output(args.out, "--out", folder=True)
    result = run_demo(args.out, quick=args.quick, seed=args.seed, progress=True)
    print()
    print(result.table())
    print()
    print(f"total {result.total_s:.1f} s on {result.machine['cores']} cores "
          f"(JAX backend {result.machine['jax_backend']})")
    print(f"report: {result.report}")
    return EXIT_OK


# --- bench ---------------------------------------------------------------------------------

NO_BENCH = ("volpose bench runs from a source checkout of volpose (the benchmarks/ folder is "
            "not installed): clone the repository and run `volpose bench` (or `python -m "
            "benchmarks.bench`) there")


def _add_bench(sub) -> None:
    # A thin entry: the options are benchmarks.bench.add_arguments', loaded only when the verb
    # is chosen (see _parse), so that the library never imports benchmarks/ and `volpose
    # --help` stays instant.
    sub.add_parser("bench", add_help=False,
                   help="benchmark volpose against the seed method and baselines (accuracy, "
                        "ablations; a source checkout only)",
                   description="Benchmarks (benchmarks/ of a source checkout); `volpose bench "
                               "--help` lists the suites and options.")


def _bench_module():
    """``benchmarks.bench``: importable, or from the source checkout this ``tracker`` lives in.

    Raises
    ------
    _Unavailable
        Neither: an installed volpose has no benchmarks/ (:data:`NO_BENCH`).
    """
    import importlib

    try:
        return importlib.import_module("benchmarks.bench")
    except ModuleNotFoundError as exc:
        if exc.name not in ("benchmarks", "benchmarks.bench"):
            raise
    import tracker

    root = Path(tracker.__file__).resolve().parents[1]
    if not (root / "benchmarks" / "bench.py").is_file():
        raise _Unavailable(NO_BENCH)
    for name in [n for n in sys.modules if n == "benchmarks" or n.startswith("benchmarks.")]:
        del sys.modules[name]  # another distribution's ``benchmarks`` is not ours
    sys.path.insert(0, str(root))
    importlib.invalidate_caches()
    return importlib.import_module("benchmarks.bench")


def _bench_args(argv: list[str]) -> argparse.Namespace:
    bench = _bench_module()
    p = _Parser(prog="volpose bench", description="Benchmark volpose against the seed method "
                "and baselines (benchmarks/ of a source checkout).")
    bench.add_arguments(p)
    args = p.parse_args(argv)
    args.verb, args.run, args.bench = "bench", _run_bench, bench
    return args


def _run_bench(args) -> int:
    _output(args.out, "--out", folder=True)
    args.bench.run_from_args(args)
    return EXIT_OK


# --- the command ---------------------------------------------------------------------------

_VERBS: tuple[Callable, ...] = (_add_synth, _add_segment, _add_calib, _add_eval, _add_carve,
                                _add_describe, _add_train, _add_track, _add_view, _add_demo,
                                _add_bench)


def build_parser() -> argparse.ArgumentParser:
    parser = _Parser(
        prog="volpose",
        description="Markerless pose estimation from multi-view 3D volumes.",
    )
    parser.add_argument("--version", action=_Version)
    sub = parser.add_subparsers(dest="verb", metavar="VERB", required=True)
    for add in _VERBS:
        add(sub)
    return parser


def _parse(argv: Sequence[str] | None) -> argparse.Namespace:
    """Parse the command line (``--help``, ``--version`` and usage errors exit here). The
    ``bench`` verb's options are parsed by :mod:`benchmarks.bench`'s own declarations."""
    parser = build_parser()
    args, rest = parser.parse_known_args(argv)
    if args.verb == "bench":
        return _bench_args(rest)
    if rest:
        verbs = next(a for a in parser._actions if isinstance(a, argparse._SubParsersAction))
        verbs.choices[args.verb].error(f"unrecognized arguments: {' '.join(rest)}")
    return args


def _single_threaded_kernels() -> None:
    """volpose's CPU settings (:func:`tracker.runtime.configure_cpu`: one thread per kernel,
    synchronous dispatch, the compilation cache ``VOLPOSE_CACHE_DIR`` names if set), before
    any JAX computation; the user's ``XLA_FLAGS`` / ``OPENBLAS_NUM_THREADS`` /
    ``VOLPOSE_ASYNC_DISPATCH`` win."""
    from tracker.runtime import configure_cpu

    configure_cpu()


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point of the ``volpose`` command; returns the exit code."""
    try:
        args = _parse(argv)  # --help exits here, before JAX is imported
    except _Unavailable as exc:
        print(f"volpose bench: error: {exc}", file=sys.stderr)
        return EXIT_BAD_INPUT
    try:
        _single_threaded_kernels()
        with _one_line_warnings(args.verb):
            return int(args.run(args) or EXIT_OK)
    except (ValueError, OSError) as exc:
        # A user's mistake: one line naming the file or option and the fix, no traceback.
        message = str(exc).strip().splitlines()[0] if str(exc).strip() else type(exc).__name__
        print(f"volpose {args.verb}: error: {message}", file=sys.stderr)
        return EXIT_BAD_INPUT
    except KeyboardInterrupt:
        print(f"volpose {args.verb}: interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())

"""What a new user hit, through the real command (``python -m tracker.cli``, a new process):

- every option is checked before any work, a bad one is refused with exit code 2 and one line
  on stderr naming the option and what it must be, and a refused run creates nothing;
- one output-path policy for every verb: missing parent folders are created, a path that
  cannot be written (a file in the way, a wrong suffix) is refused before the work;
- a file that is not a model is refused without inviting unsafe loading;
- ``train`` counts its budget in evaluations and says when the budget ended the fit.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

REPO = Path(__file__).resolve().parents[1]
BOX = "--box=-0.5,-0.5,0,0.5,0.5,1.2"


def volpose(*args: str, cwd: Path) -> subprocess.CompletedProcess:
    """The ``volpose`` command in a new process (run with ``python -m tracker.cli``)."""
    env = dict(os.environ)
    env["PYTHONPATH"] = os.pathsep.join([str(REPO), *filter(None, [env.get("PYTHONPATH")])])
    return subprocess.run([sys.executable, "-m", "tracker.cli", *args], cwd=cwd, env=env,
                          capture_output=True, text=True, timeout=900)


def _tree(root: Path) -> list[str]:
    return sorted(str(p.relative_to(root)) for p in root.rglob("*"))


def _last_lines(stderr: str) -> list[str]:
    """stderr without the progress bars (tqdm redraws lines with carriage returns)."""
    return [line for line in stderr.replace("\r", "\n").splitlines()
            if line.strip() and "it/s]" not in line and "frame/s]" not in line
            and "%|" not in line]


@pytest.fixture(scope="module")
def inputs(tmp_path_factory) -> dict[str, Path]:
    """Tiny captures (4 and 8 cameras, no ground truth), a text file and non-model .npz files."""
    from carve.calibration import Calibration
    from carve.capture import CaptureWriter
    from tests.reference.carve_ref import camera_ring, ellipsoid_silhouettes, sphere

    root = tmp_path_factory.mktemp("inputs")
    paths = {}
    for n in (4, 8):
        cams = camera_ring(n, radius=2.5, heights=(1.8, 1.2), target=(0.0, 0.0, 0.6),
                           focal=160.0, width=160, height=120)
        paths[f"cap{n}"] = root / f"cap{n}"
        with CaptureWriter(paths[f"cap{n}"], Calibration(cameras=cams)) as w:
            for i in (0, 1):
                w.write_frame(i, ellipsoid_silhouettes(cams, [sphere((0.1 * i, 0, 0.6), 0.25)]))
    import mocap

    paths["take"] = mocap.shipped("18_15.amc")
    paths["text"] = root / "notes.txt"
    paths["text"].write_text("not a model\n")
    paths["arrays"] = root / "arrays.npz"
    np.savez(paths["arrays"], x=np.zeros(3), y=np.ones(2))
    paths["objects"] = root / "objects.npz"
    np.savez(paths["objects"], header=np.array("{}"),
             a=np.array([{"run": "code"}], dtype=object))
    return paths


def _in_process(args: list[str], cwd: Path, capsys, monkeypatch) -> tuple[int, str]:
    """``tracker.cli.main(args)`` in this process: (exit code, stderr)."""
    from tracker.cli import main

    monkeypatch.chdir(cwd)
    capsys.readouterr()
    try:
        code = main(args)
    except SystemExit as exc:  # usage errors, as argparse raises them
        code = exc.code
    return code, capsys.readouterr().err


def _refused(inputs, tmp_path, argv, *needles, process=True, capsys=None, monkeypatch=None):
    """Run ``volpose argv`` (``{name}`` in an argument: a path of ``inputs``, ``{tmp}``: this
    test's empty folder, ``{file}``: a regular file in it) in a new process (or, with
    ``process=False``, through :func:`tracker.cli.main` in this one); check the contract of a
    refusal."""
    blocker = tmp_path / "file"
    blocker.write_text("a regular file\n")
    names = {**{k: str(v) for k, v in inputs.items()}, "tmp": str(tmp_path), "file": str(blocker)}
    args = [a.format(**names) for a in argv]
    before = _tree(tmp_path)
    if process:
        proc = volpose(*args, cwd=tmp_path)
        code, stderr = proc.returncode, proc.stderr
    else:
        code, stderr = _in_process(args, tmp_path, capsys, monkeypatch)
    lines = stderr.strip().splitlines()
    assert code == 2, (args, stderr)
    assert len(lines) == 1, stderr
    assert lines[0].startswith(f"volpose {args[0]}: error: "), lines
    for needle in needles:
        assert needle in lines[0], (needle, lines[0])
    assert "Traceback" not in stderr and "pickle" not in stderr
    assert _tree(tmp_path) == before, "a refused run created files"
    return lines[0]


CASES = {
    # carve
    "carve_voxel_zero": (["carve", "{cap4}", "--out", "{tmp}/v", "--voxel", "0"],
                         "--voxel: must be an edge in metres in [0.001, 1], got 0"),
    "carve_voxel_negative": (["carve", "{cap4}", "--out", "{tmp}/v", "--voxel", "-1"],
                             "--voxel: must be", "got -1"),
    "carve_voxel_nan": (["carve", "{cap4}", "--out", "{tmp}/v", "--voxel", "nan"],
                        "--voxel: must be"),
    "carve_max_missing_negative": (["carve", "{cap4}", "--out", "{tmp}/v", "--max-missing", "-3"],
                                   "--max-missing: must be a whole number >= 0, got -3"),
    "carve_max_missing_above_cameras": (
        ["carve", "{cap8}", "--out", "{tmp}/v", "--max-missing", "9"],
        "--max-missing: must be at most 7 for the 8 cameras"),
    "carve_max_missing_all_cameras": (
        ["carve", "{cap4}", "--out", "{tmp}/v", "--max-missing", "4"],
        "--max-missing: must be at most 3"),
    "carve_min_views_zero": (["carve", "{cap4}", "--out", "{tmp}/v", "--min-views", "0"],
                             "--min-views: must be >= 1, got 0"),
    "carve_min_views_above_cameras": (
        ["carve", "{cap4}", "--out", "{tmp}/v", "--min-views", "5"],
        "--min-views: must be at most 4 for the 4 cameras"),
    "carve_box_short": (["carve", "{cap4}", "--out", "{tmp}/v", "--box", "1,2,3"],
                        "--box", "X0,Y0,Z0,X1,Y1,Z1", "--help"),
    "carve_box_empty": (["carve", "{cap4}", "--out", "{tmp}/v", "--box=0,0,0,0,1,1"],
                        "--box", "X0 < X1"),
    "carve_preview_suffix": (["carve", "{cap4}", "--out", "{tmp}/v", "--preview", "{tmp}/p.jpg"],
                             "--preview", ".png"),
    "carve_out_is_a_file": (["carve", "{cap4}", "--out", "{file}"], "--out", "not a folder"),
    "carve_no_capture": (["carve", "{tmp}/nowhere", "--out", "{tmp}/v"],
                         "CAPTURE", "no such folder", "calibration.json"),
    "carve_capture_is_a_file": (["carve", "{text}", "--out", "{tmp}/v"],
                                "CAPTURE", "not a folder"),
    # describe
    "describe_bins_zero": (["describe", "{cap4}", "--out", "{tmp}/d.npz", "--bins", "0,16,2"],
                           "--bins: NZ (height bins) must be >= 1, got 0"),
    "describe_bins_radius_zero": (["describe", "{cap4}", "--out", "{tmp}/d.npz", "--bins",
                                   "5,16,0"], "--bins: NR"),
    "describe_bins_two": (["describe", "{cap4}", "--out", "{tmp}/d.npz", "--bins", "5,16"],
                          "--bins", "NZ,NA,NR"),
    "describe_out_suffix": (["describe", "{cap4}", "--out", "{tmp}/d.txt"], "--out", ".npz"),
    "describe_out_under_a_file": (["describe", "{cap4}", "--out", "{file}/d.npz"],
                                  "--out", "is a file", "choose another path"),
    "describe_voxel_big": (["describe", "{cap4}", "--out", "{tmp}/d.npz", "--voxel", "2"],
                           "--voxel: must be"),
    "describe_max_missing_above_cameras": (
        ["describe", "{cap8}", "--out", "{tmp}/d.npz", "--max-missing", "9"],
        "--max-missing", "8 cameras"),
    # train
    "train_latent_dim_zero": (["train", "{cap4}", "--out", "{tmp}/m.npz", "--latent-dim", "0"],
                              "--latent-dim: must be a whole number >= 1, got 0"),
    "train_augment_negative": (["train", "{cap4}", "--out", "{tmp}/m.npz", "--augment", "-1"],
                               "--augment: must be a whole number >= 0, got -1"),
    "train_augment_stride_zero": (["train", "{cap4}", "--out", "{tmp}/m.npz",
                                   "--augment-stride", "0"], "--augment-stride: must be"),
    "train_evaluations_zero": (["train", "{cap4}", "--out", "{tmp}/m.npz", "--evaluations", "0"],
                               "--evaluations: must be a whole number >= 1, got 0"),
    "train_iterations_zero": (["train", "{cap4}", "--out", "{tmp}/m.npz", "--iterations", "0"],
                              "--iterations: must be"),
    "train_iterations_and_evaluations": (
        ["train", "{cap4}", "--out", "{tmp}/m.npz", "--iterations", "5", "--evaluations", "5"],
        "--iterations", "--evaluations only"),
    "train_optimiser": (["train", "{cap4}", "--out", "{tmp}/m.npz", "--optimiser", "adam"],
                        "--optimiser: must be one of", "lbfgs"),
    "train_seed_negative": (["train", "{cap4}", "--out", "{tmp}/m.npz", "--seed", "-1"],
                            "--seed: must be a whole number >= 0"),
    "train_bins_zero": (["train", "{cap4}", "--out", "{tmp}/m.npz", "--bins", "5,0,2"],
                        "--bins: NA (azimuth bins) must be >= 1"),
    "train_voxel_zero": (["train", "{cap4}", "--out", "{tmp}/m.npz", "--voxel", "0"],
                         "--voxel: must be"),
    "train_max_missing_above_cameras": (["train", "{cap4}", "--out", "{tmp}/m.npz",
                                         "--max-missing", "4"], "--max-missing", "4 cameras"),
    "train_min_views_above_cameras": (["train", "{cap4}", "--out", "{tmp}/m.npz",
                                       "--min-views", "5"], "--min-views", "4 cameras"),
    "train_out_suffix": (["train", "{cap4}", "--out", "{tmp}/m.bvh"], "--out", ".npz"),
    "train_out_under_a_file": (["train", "{cap4}", "--out", "{file}/m.npz"],
                               "--out", "is a file"),
    "train_no_capture": (["train", "{cap4}", "{tmp}/nowhere", "--out", "{tmp}/m.npz"],
                         "CAPTURE", "nowhere", "no such folder"),
    "train_unknown_option": (["train", "{cap4}", "--out", "{tmp}/m.npz", "--bogus"],
                             "unrecognized arguments: --bogus", "volpose train --help"),
    "train_no_out": (["train", "{cap4}"], "--out", "required"),
    # track (every option is refused before the model file is read)
    "track_particles_zero": (["track", "{text}", "{cap4}", "--out", "{tmp}/e.bvh",
                              "--particles", "0"],
                             "--particles: must be a whole number >= 1, got 0"),
    "track_smooth_even": (["track", "{text}", "{cap4}", "--out", "{tmp}/e.bvh",
                           "--smooth", "4"],
                          "--smooth: must be 0 or an odd whole number of frames, got 4"),
    "track_out_suffix": (["track", "{text}", "{cap4}", "--out", "{tmp}/e.txt"],
                         "--out", ".bvh or .amc"),
    "track_out_under_a_file": (["track", "{text}", "{cap4}", "--out", "{file}/e.bvh"],
                               "--out", "is a file"),
    "track_json_suffix": (["track", "{text}", "{cap4}", "--out", "{tmp}/e.bvh", "--json",
                           "{tmp}/f.txt"], "--json", ".json"),
    "track_skeleton_not_asf": (["track", "{text}", "{cap4}", "--out", "{tmp}/e.bvh",
                                "--skeleton", "{text}"], "--skeleton", ".asf"),
    "track_seed_negative": (["track", "{text}", "{cap4}", "--out", "{tmp}/e.bvh", "--seed", "-1"],
                            "--seed", ">= 0"),
    "track_no_model": (["track", "{tmp}/none.npz", "{cap4}", "--out", "{tmp}/e.bvh"],
                       "MODEL", "no such file", "volpose train"),
    "track_model_is_a_folder": (["track", "{cap4}", "{cap4}", "--out", "{tmp}/e.bvh"],
                                "MODEL", "is a folder", "volpose train"),
    "track_text_model": (["track", "{text}", "{cap4}", "--out", "{tmp}/e.bvh"],
                         "notes.txt: not a volpose model file", "train one with `volpose train`"),
    "track_npz_of_other_arrays": (["track", "{arrays}", "{cap4}", "--out", "{tmp}/e.bvh"],
                                  "arrays.npz: not a volpose model file",
                                  "train one with `volpose train`"),
    "track_npz_of_objects": (["track", "{objects}", "{cap4}", "--out", "{tmp}/e.bvh"],
                             "objects.npz: not a volpose model file", "Python objects",
                             "train one with `volpose train`"),
    # synth
    "synth_frames_reversed": (["synth", "18_15.amc", "--out", "{tmp}/c", "--frames", "5:2"],
                              "--frames", "0 <= A < B"),
    "synth_frames_past_the_end": (["synth", "{take}", "--out", "{tmp}/c", "--frames",
                                   "0:100000", "--preview", "{tmp}/new/p.png"],
                                  "--frames 0:100000 is out of range"),
    "synth_subject": (["synth", "18_15.amc", "--out", "{tmp}/c", "--subject", "giant"],
                      "--subject", "choose one of", "average"),
    "synth_clothing": (["synth", "18_15.amc", "--out", "{tmp}/c", "--clothing", "cape"],
                       "--clothing", "choose one of", "kimono"),
    "synth_noise": (["synth", "18_15.amc", "--out", "{tmp}/c", "--noise", "loud"],
                    "--noise", "choose one of", "medium"),
    "synth_seed_negative": (["synth", "18_15.amc", "--out", "{tmp}/c", "--seed", "-2"],
                            "--seed", ">= 0"),
    "synth_preview_suffix": (["synth", "18_15.amc", "--out", "{tmp}/c", "--preview",
                              "{tmp}/p.gif"], "--preview", ".png"),
    "synth_out_is_a_file": (["synth", "18_15.amc", "--out", "{file}"], "--out", "not a folder"),
    "synth_unknown_take": (["synth", "99_99.amc", "--out", "{tmp}/c"],
                           "99_99.amc: no such motion file", "shipped with volpose",
                           "18_15.amc", "05_02.amc"),
    "synth_mocap_wrong_kind": (["synth", "{text}", "--out", "{tmp}/c"], "MOCAP", ".amc or .bvh"),
    "synth_calibration_unknown_format": (["synth", "{take}", "--out", "{tmp}/c",
                                          "--calibration", "{text}"],
                                         "--calibration", "notes.txt",
                                         "unknown calibration format"),
    "synth_calibration_missing": (["synth", "{take}", "--out", "{tmp}/c", "--calibration",
                                   "{tmp}/rig.toml"], "--calibration", "rig.toml",
                                  "no such calibration file"),
    "synth_calibration_out_of_view": (["synth", "{take}", "--out", "{tmp}/c", "--frames", "40:42",
                                       "--calibration", "{cap4}/calibration.json"],
                                      "--calibration", "leaves the view of camera", "--frames"),
    # eval
    "eval_no_estimate": (["eval", "{tmp}/e.bvh", "{cap4}"], "ESTIMATE", "no such file"),
    "eval_estimate_suffix": (["eval", "{text}", "{cap4}"], "ESTIMATE", ".bvh or .amc"),
    "eval_json_suffix": (["eval", "{text}", "{cap4}", "--json", "{tmp}/m.csv"], "--json", ".json"),
    "eval_plot_is_a_file": (["eval", "{text}", "{cap4}", "--plot", "{file}"],
                            "--plot", "not a folder"),
    # demo, bench
    "demo_out_is_a_file": (["demo", "--out", "{file}"], "--out", "not a folder"),
    "demo_seed_negative": (["demo", "--seed", "-1"], "--seed", ">= 0"),
    "bench_out_is_a_file": (["bench", "--quick", "--out", "{file}"], "--out", "not a folder"),
    "bench_unknown_suite": (["bench", "nosuch", "--quick", "--out", "{tmp}/b"],
                            "unknown suite 'nosuch'", "accuracy"),
    "bench_unknown_option": (["bench", "--fast"], "unrecognized arguments: --fast",
                             "volpose bench --help"),
    # calib
    "calib_unknown_format": (["calib", "convert", "{text}", "{tmp}/c.json"],
                             "unknown calibration format"),
    "calib_out_qca": (["calib", "convert", "{cap4}/calibration.json", "{tmp}/c.qca"],
                      "does not write Qualisys QCA"),
    "calib_out_under_a_file": (["calib", "convert", "{cap4}/calibration.json",
                                "{file}/c.toml"], "OUT", "is a file"),
    "calib_fps_zero": (["calib", "convert", "{cap4}/calibration.json", "{tmp}/c.toml",
                        "--fps", "0"], "--fps: must be a positive frame rate"),
    "calib_no_action": (["calib"], "ACTION"),
    # view (the refusals that need rerun-sdk are in tests/tracker/test_viewer.py)
    "view_no_out": (["view", "{cap4}"], "one of the arguments --out --spawn is required"),
    # segment (the refusals that need videos are in tests/test_cli_segment.py)
    "segment_no_calibration": (["segment", "{tmp}", "--out", "{tmp}/cap"],
                               "the following arguments are required: --calibration"),
}


#: The cases a new user hit, run through the command in a new process; the others run
#: through tracker.cli.main in the test's process (the same code, without a process start).
IN_A_PROCESS = {
    "carve_voxel_zero", "carve_voxel_negative", "carve_max_missing_negative",
    "carve_max_missing_above_cameras", "synth_frames_reversed", "describe_bins_zero",
    "track_particles_zero", "train_latent_dim_zero", "train_augment_negative",
    "track_out_under_a_file", "describe_out_under_a_file", "train_out_under_a_file",
    "track_text_model", "track_npz_of_other_arrays", "track_npz_of_objects",
    "synth_unknown_take", "synth_frames_past_the_end", "bench_out_is_a_file",
    "calib_unknown_format",
}


@pytest.mark.parametrize("case", sorted(CASES))
def test_bad_option_is_refused_before_any_work(case, inputs, tmp_path, capsys,
                                               monkeypatch) -> None:
    argv, *needles = CASES[case]
    _refused(inputs, tmp_path, argv, *needles, process=case in IN_A_PROCESS, capsys=capsys,
             monkeypatch=monkeypatch)


def test_every_verb_has_a_refusal_case() -> None:
    from tracker.cli import build_parser

    sub = next(a for a in build_parser()._actions if a.dest == "verb")
    assert {c.split("_")[0] for c in CASES} == set(sub.choices)
    assert IN_A_PROCESS <= set(CASES)


# --- the output-path policy, on runs that work -----------------------------------------------


def test_describe_and_carve_create_missing_folders(inputs, tmp_path) -> None:
    out = tmp_path / "new" / "deeper" / "d.npz"
    proc = volpose("describe", str(inputs["cap4"]), "--out", str(out), "--voxel", "0.05", BOX,
                   cwd=tmp_path)
    assert proc.returncode == 0, proc.stderr
    assert out.is_file() and "described 2 frames" in proc.stdout
    vols, png = tmp_path / "a" / "volumes", tmp_path / "b" / "c" / "hull.png"
    proc = volpose("carve", str(inputs["cap4"]), "--out", str(vols), "--voxel", "0.05", BOX,
                   "--preview", str(png), cwd=tmp_path)
    assert proc.returncode == 0, proc.stderr
    assert sorted(p.name for p in vols.iterdir()) == ["000000.npz", "000001.npz"]
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_describe_overwrites_its_output(inputs, tmp_path) -> None:
    out = tmp_path / "d.npz"
    for _ in range(2):
        proc = volpose("describe", str(inputs["cap4"]), "--out", str(out), "--voxel", "0.05",
                       BOX, cwd=tmp_path)
        assert proc.returncode == 0, proc.stderr
    assert out.is_file()


@pytest.fixture(scope="module")
def truth_capture(tmp_path_factory) -> Path:
    """A small simulated capture with ground truth (12 frames of a shipped take)."""
    import mocap
    from studio.synth import synthesize

    out = tmp_path_factory.mktemp("truth") / "capture"
    synthesize(mocap.shipped("18_15.amc"), out, frames=(40, 52), seed=0, progress=False,
               width=160, height=120)
    return out


@pytest.fixture(scope="module")
def trained(truth_capture, tmp_path_factory) -> tuple[subprocess.CompletedProcess, Path]:
    """``volpose train`` into a folder that does not exist yet, on a tiny budget."""
    root = tmp_path_factory.mktemp("trained")
    model = root / "models" / "new" / "model.npz"
    proc = volpose("train", str(truth_capture), "--out", str(model), "--voxel", "0.05",
                   "--augment", "0", "--evaluations", "12", cwd=root)
    return proc, model


@pytest.mark.slow
def test_train_creates_missing_folders_and_reports_the_budget(trained) -> None:
    proc, model = trained
    assert proc.returncode == 0, proc.stderr
    assert model.is_file() and f"wrote {model}" in proc.stdout
    # The fit is reported in evaluations of its budget, and the budget ending it is said.
    assert "of 12 objective-and-gradient evaluations" in proc.stdout
    assert "the budget ended the fit before it converged" in proc.stdout
    warned = [line for line in _last_lines(proc.stderr) if "warning" in line]
    assert len(warned) == 1 and warned[0].startswith("volpose train: warning: "), proc.stderr
    assert "--evaluations" in warned[0] and "converg" in warned[0]
    from gpdm_jax.model import Model

    stage = Model.load(model).metadata["training"]["stages"]["gpdm"]
    assert stage["converged"] is False and stage["evaluation_budget"] == 12
    assert stage["evaluations"] == 12


@pytest.mark.slow
def test_train_on_two_captures(truth_capture, tmp_path) -> None:
    """``volpose train CAP1 CAP2``: one model, the captures' frames as two sequences (no
    dynamics step across them), in the order given."""
    import mocap
    from gpdm_jax.model import Model
    from studio.synth import synthesize

    other = tmp_path / "other"
    synthesize(mocap.shipped("18_15.amc"), other, frames=(80, 89), seed=0, progress=False,
               width=160, height=120)
    out = tmp_path / "m.npz"
    proc = volpose("train", str(truth_capture), str(other), "--out", str(out), "--voxel",
                   "0.05", "--augment", "0", "--evaluations", "6", cwd=tmp_path)
    assert proc.returncode == 0, proc.stderr
    training = Model.load(out).metadata["training"]
    assert training["sequences"] == [12, 9]
    assert training["captures"] == [str(truth_capture), str(other)]


@pytest.mark.slow
def test_iterations_is_a_deprecated_alias(truth_capture, tmp_path) -> None:
    out = tmp_path / "m.npz"
    proc = volpose("train", str(truth_capture), "--out", str(out), "--voxel", "0.05",
                   "--augment", "0", "--iterations", "8", cwd=tmp_path)
    assert proc.returncode == 0, proc.stderr
    notes = [line for line in _last_lines(proc.stderr) if "deprecated" in line]
    assert len(notes) == 1 and "--iterations" in notes[0] and "--evaluations" in notes[0]
    assert "of 8 objective-and-gradient evaluations" in proc.stdout


@pytest.mark.slow
def test_track_creates_missing_folders(trained, truth_capture, tmp_path) -> None:
    _, model = trained
    out, frames = tmp_path / "est" / "new" / "e.bvh", tmp_path / "json" / "f.json"
    proc = volpose("track", str(model), str(truth_capture), "--out", str(out), "--json",
                   str(frames), "--particles", "20", cwd=tmp_path)
    assert proc.returncode == 0, proc.stderr
    assert out.read_text().startswith("HIERARCHY") and frames.is_file()
    assert "wrote" in proc.stdout and "12 frames" in proc.stdout
    doc = json.loads(frames.read_text())  # --json holds the angles and the joint positions
    assert len(doc["frames"][0]["angles_deg"]) == 40
    assert len(doc["frames"][0]["joint_positions"]) == len(doc["joint_names"])


def test_track_settle_sides_adds_a_second_pass(trained, truth_capture, tmp_path) -> None:
    """``--settle-sides`` adds a second pass that settles front and back, says so, and times
    it in the JSON; ``--no-settle-sides`` keeps the live pass alone."""
    _, model = trained
    runs = {}
    for name, extra in (("settled", ["--settle-sides"]), ("live", ["--no-settle-sides"])):
        frames = tmp_path / f"{name}.json"
        proc = volpose("track", str(model), str(truth_capture), "--out",
                       str(tmp_path / f"{name}.bvh"), "--json", str(frames), "--particles",
                       "20", *extra, cwd=tmp_path)
        assert proc.returncode == 0, proc.stderr
        runs[name] = (proc.stdout, json.loads(frames.read_text()))
    assert "settled over the take in a second pass" in runs["settled"][0]
    assert "second pass" not in runs["live"][0]
    assert runs["settled"][1]["timings"]["settle_s"] > 0
    assert runs["live"][1]["timings"]["settle_s"] is None


def test_track_writes_joint_positions_as_trc(trained, truth_capture, tmp_path) -> None:
    """``--out x.trc``: the estimate's joint positions (mm, world frame), the same as the
    JSON's, standing in the capture's volume."""
    from mocap.trc import read_trc

    _, model = trained
    out, frames = tmp_path / "e.trc", tmp_path / "f.json"
    proc = volpose("track", str(model), str(truth_capture), "--out", str(out), "--json",
                   str(frames), "--particles", "20", cwd=tmp_path)
    assert proc.returncode == 0, proc.stderr
    names, positions, _ = read_trc(out)
    doc = json.loads(frames.read_text())
    assert names == doc["joint_names"] and positions.shape == (12, len(names), 3)
    np.testing.assert_allclose(positions, [f["joint_positions"] for f in doc["frames"]],
                               atol=1e-6)  # TRC: a millionth of a millimetre
    assert 0.5 < np.nanmax(positions[..., 2]) < 2.5  # z up, metres: a standing person


def test_a_failed_run_removes_the_folders_it_made(tmp_path) -> None:
    """The work failed after the checks (the take is shorter than the frames asked for): the
    preview's folder made for the run is gone again."""
    proc = volpose("synth", "18_15.amc", "--out", str(tmp_path / "c"), "--frames", "0:100000",
                   "--preview", str(tmp_path / "new" / "deeper" / "p.png"), cwd=tmp_path)
    assert proc.returncode == 2 and "--frames" in proc.stderr
    assert _tree(tmp_path) == []


# --- shipped takes, --version ----------------------------------------------------------------


def test_synth_finds_a_shipped_take_by_name(tmp_path) -> None:
    proc = volpose("synth", "18_15.amc", "--out", str(tmp_path / "cap"), "--frames", "40:42",
                   cwd=tmp_path)
    assert proc.returncode == 0, proc.stderr
    notes = [line for line in _last_lines(proc.stderr) if "shipped" in line]
    assert len(notes) == 1 and "18_15.amc" in notes[0] and "using the take shipped" in notes[0]
    assert (tmp_path / "cap" / "calibration.json").is_file()


def test_version(tmp_path) -> None:
    from importlib.metadata import version

    proc = volpose("--version", cwd=tmp_path)
    assert proc.returncode == 0 and proc.stdout.strip() == f"volpose {version('volpose')}"
    script = Path(sys.executable).with_name("volpose")
    if script.is_file():  # the console script installed with the package
        proc = subprocess.run([str(script), "--version"], capture_output=True, text=True,
                              cwd=tmp_path)
        assert proc.returncode == 0 and proc.stdout.strip() == f"volpose {version('volpose')}"


def test_track_writes_a_rerun_recording(trained, truth_capture, tmp_path) -> None:
    """``--rerun FILE.rrd``: the estimate written, logged beside the capture's cameras,
    silhouettes, hulls and ground truth (tests/tracker/test_viewer.py checks the contents)."""
    pytest.importorskip("rerun")
    from tracker.viewer import recorded_entities

    _, model = trained
    out, recording = tmp_path / "e.bvh", tmp_path / "new" / "r.rrd"
    proc = volpose("track", str(model), str(truth_capture), "--out", str(out), "--rerun",
                   str(recording), "--particles", "20", cwd=tmp_path)
    assert proc.returncode == 0, proc.stderr
    assert f"recorded frames 0:12 into {recording}" in proc.stdout
    rows = recorded_entities(recording)
    for entity in ("world/hull", "world/truth/bones", "world/estimate/bones",
                   "world/estimate/joints", "world/cameras/cam0/silhouette"):
        assert rows.get(entity) == 12, (entity, rows.get(entity))
    assert rows["error/joint_angle_rms_deg"] == 12 + 1  # a value per frame, the series' style

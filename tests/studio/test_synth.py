"""``synthesize`` / ``volpose synth``: capture folders, determinism, ground truth, failures."""

from __future__ import annotations

import shutil

import cv2
import numpy as np
import pytest

import mocap
import studio.synth
from carve.calibration import read_calibration
from carve.cameras import project
from carve.capture import open_capture
from studio.noise import NoiseLevel
from studio.synth import synthesize
from tracker.cli import main

SMALL = {"width": 256, "height": 192, "progress": False}


@pytest.fixture(scope="module")
def take(tmp_path_factory):
    """The first 48 frames (120 fps) of the shipped 05_02.amc beside its CMU-named 05.asf."""
    folder = tmp_path_factory.mktemp("take")
    motion = mocap.read_motion(mocap.shipped("05_02.amc"))
    shutil.copy(mocap.shipped("05.asf"), folder / "05.asf")
    mocap.write_amc(motion.slice(0, 48), folder / "05_02.amc")
    return folder / "05_02.amc"


def _files(capture):
    return {p.relative_to(capture): p.read_bytes() for p in sorted(capture.rglob("*"))
            if p.is_file()}


def _pngs(capture):
    return {k: v for k, v in _files(capture).items() if k.suffix == ".png"}


def test_writes_a_capture_whose_ground_truth_projects_into_the_silhouettes(take, tmp_path):
    summary = synthesize(take, tmp_path / "cap", frames=(2, 7), subject="tall", **SMALL)
    capture = open_capture(tmp_path / "cap")
    assert capture.n_frames == 5 and len(capture.cameras) == 8 and capture.fps == 30.0
    assert summary.n_frames == 5 and summary.frames == (2, 7)
    text = str(summary)
    for part in ("5 frames", "8 cameras", "tall", "tight", "noise none", "frames/s", "cap"):
        assert part in text
    truth = capture.ground_truth()
    kin = mocap.forward_kinematics(truth)
    assert kin.n_frames == 5
    # The ground truth is the scaled skeleton's motion at capture frames 2..6 (120 fps: 8..24).
    source = mocap.resample(mocap.read_motion(take), 30.0).slice(2, 7)
    np.testing.assert_allclose(truth.values, studio.scale_motion(source, "tall").values,
                               atol=1e-4)
    for i, sil in capture.iter_frames():
        for v, cam in enumerate(capture.cameras):
            px, _ = project(cam, kin.positions[i])
            cols, rows = np.rint(px).astype(int).T
            assert sil[v, rows, cols].all(), f"frame {i} {cam.name}"


def test_same_seed_gives_byte_identical_pngs(take, tmp_path):
    kw = dict(frames=(0, 3), noise="medium", clothing="kimono", **SMALL)
    synthesize(take, tmp_path / "a", seed=7, **kw)
    synthesize(take, tmp_path / "b", seed=7, **kw)
    synthesize(take, tmp_path / "c", seed=8, **kw)
    a, b = _files(tmp_path / "a"), _files(tmp_path / "b")
    assert len(_pngs(tmp_path / "a")) == 3 * 8
    assert a == b  # PNGs, calibration and ground truth
    assert _pngs(tmp_path / "a") != _pngs(tmp_path / "c")


def test_clothing_changes_silhouettes_not_ground_truth(take, tmp_path):
    synthesize(take, tmp_path / "tight", frames=(0, 3), clothing="tight", **SMALL)
    synthesize(take, tmp_path / "skirt", frames=(0, 3), clothing="skirt", **SMALL)
    tight, skirt = open_capture(tmp_path / "tight"), open_capture(tmp_path / "skirt")
    for i in range(3):
        a, b = tight.read_frame(i), skirt.read_frame(i)
        assert b.sum() > a.sum() and np.all(b >= a)  # the skirt adds to the body
    ft, fs = _files(tmp_path / "tight"), _files(tmp_path / "skirt")
    gt = [k for k in ft if k.suffix in (".amc", ".asf", ".bvh")]
    assert gt and all(ft[k] == fs[k] for k in gt)
    np.testing.assert_array_equal(
        mocap.forward_kinematics(tight.ground_truth()).positions,
        mocap.forward_kinematics(skirt.ground_truth()).positions)


def test_calibration_jitter_changes_the_calibration_not_the_render(take, tmp_path):
    jitter = NoiseLevel("jitter", rotation_deg=0.5, translation_m=0.01, focal_rel=0.01)
    synthesize(take, tmp_path / "clean", frames=(0, 2), **SMALL)
    synthesize(take, tmp_path / "jitter", frames=(0, 2), noise=jitter, **SMALL)
    assert _pngs(tmp_path / "clean") == _pngs(tmp_path / "jitter")
    clean = read_calibration(tmp_path / "clean" / "calibration.json")
    moved = read_calibration(tmp_path / "jitter" / "calibration.json")
    for a, b in zip(clean.cameras, moved.cameras, strict=True):
        assert 1e-4 < np.linalg.norm(a.center - b.center) < 0.1
        assert not np.allclose(a.R, b.R)


def test_mask_noise_changes_pngs_deterministically(take, tmp_path):
    synthesize(take, tmp_path / "clean", frames=(0, 2), **SMALL)
    synthesize(take, tmp_path / "noisy", frames=(0, 2), noise="high", seed=3, **SMALL)
    clean, noisy = _pngs(tmp_path / "clean"), _pngs(tmp_path / "noisy")
    assert clean.keys() == noisy.keys()
    assert sum(clean[k] != noisy[k] for k in clean) >= 8


def test_a_failed_synth_leaves_no_capture(take, tmp_path, monkeypatch):
    calls = []

    def failing(masks, level, rng):
        calls.append(1)
        if len(calls) == 2:
            raise RuntimeError("disk on fire")
        return masks

    monkeypatch.setattr(studio.synth, "corrupt_masks", failing)
    with pytest.raises(RuntimeError, match="disk on fire"):
        synthesize(take, tmp_path / "cap", frames=(0, 3), **SMALL)
    assert not (tmp_path / "cap").exists()
    partial = tmp_path / "cap.partial"
    assert not partial.exists() or not (partial / "calibration.json").exists()


def test_preview_shows_the_first_frame(take, tmp_path):
    synthesize(take, tmp_path / "cap", frames=(0, 1), preview=tmp_path / "look.png", **SMALL)
    image = cv2.imread(str(tmp_path / "look.png"))
    assert image is not None and image.shape[1] > image.shape[0] > 200  # a 2 x 4 grid
    assert not list(tmp_path.glob(".look.png*"))  # no temporary left behind


def test_bad_input_names_the_option_and_the_choices(take, tmp_path):
    out = tmp_path / "cap"
    with pytest.raises(ValueError, match="unknown subject 'giant'.*average, tall"):
        synthesize(take, out, subject="giant", **SMALL)
    with pytest.raises(ValueError, match="unknown clothing 'toga'.*tight, skirt, kimono"):
        synthesize(take, out, clothing="toga", **SMALL)
    with pytest.raises(ValueError, match="unknown noise level 'loud'.*none, low"):
        synthesize(take, out, noise="loud", **SMALL)
    with pytest.raises(ValueError, match=r"--frames 5:40 is out of range.*12 capture frames.*"
                                         r"0 <= A < B <= 12"):
        synthesize(take, out, frames=(5, 40), **SMALL)
    with pytest.raises(ValueError, match="out of range"):
        synthesize(take, out, frames=(3, 3), **SMALL)
    with pytest.raises(FileNotFoundError, match="nothere.asf"):
        synthesize(take, out, skeleton=tmp_path / "nothere.asf", **SMALL)
    lonely = tmp_path / "lonely" / "07_01.amc"
    lonely.parent.mkdir()
    shutil.copy(take, lonely)
    with pytest.raises(ValueError, match="no skeleton found"):
        synthesize(lonely, out, **SMALL)
    assert not out.exists()


def test_cli_synth_writes_a_capture_and_reports_bad_input(take, tmp_path, capsys):
    out = tmp_path / "cap"
    assert main(["synth", str(take), "--out", str(out), "--frames", "0:2", "--subject",
                 "broad", "--clothing", "skirt", "--noise", "low", "--seed", "4"]) == 0
    capture = open_capture(out)
    assert capture.n_frames == 2 and capture.image_shape == (768, 1024)
    assert "2 frames" in capsys.readouterr().out
    assert main(["synth", str(take), "--out", str(tmp_path / "x"), "--subject", "giant"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1
    assert err[0].startswith("volpose synth: error: --subject: unknown subject 'giant'")
    assert not (tmp_path / "x").exists()


def test_bvh_input_renders_and_writes_bvh_ground_truth(take, tmp_path):
    bvh = tmp_path / "take.bvh"
    mocap.write_bvh(mocap.read_motion(take), bvh)
    synthesize(bvh, tmp_path / "cap", frames=(0, 2), subject="petite", **SMALL)
    capture = open_capture(tmp_path / "cap")
    assert (tmp_path / "cap" / "poses.bvh").is_file()
    kin = mocap.forward_kinematics(capture.ground_truth())
    for i, sil in capture.iter_frames():
        for v, cam in enumerate(capture.cameras):
            cols, rows = np.rint(project(cam, kin.positions[i])[0]).astype(int).T
            assert sil[v, rows, cols].all()

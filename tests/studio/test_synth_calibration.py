"""``synthesize(..., calibration=CALIB)`` / ``volpose synth --calibration``: a user's own rig.

Two rigs: the real 4-camera portrait rig of ../shared/data/realvideo/pose2sim_balancing (its
Pose2Sim TOML; skipped when ../shared is absent) and a hand-made landscape 5-camera rig with
mixed image sizes and lens distortion, written as a TOML with carve.calibration_formats. For
both, the capture has the rig's cameras exactly, the ground-truth joints project onto the
silhouettes, and the hull carved from them (the default box and carving of `volpose carve`)
holds every joint.
"""

from __future__ import annotations

import warnings

import cv2
import numpy as np
import pytest

import mocap
from carve.calibration import Calibration, read_calibration, write_calibration
from carve.calibration_formats import read_any_calibration, write_toml_calibration
from carve.cameras import look_at, project
from carve.capture import open_capture
from carve.hull import build_tables, carve_batch
from studio.body import get_subject, scale_motion
from studio.noise import NoiseLevel
from studio.synth import (
    OutOfViewWarning,
    check_in_view,
    place_performer,
    rig_centre,
    synthesize,
)
from tracker.cli import main

TAKE = mocap.shipped("18_15.amc")  # the chicken dance: it stays on the spot
FRAMES = (40, 46)
#: A joint projects inside the (rendered) solids around it. Its pixel is the one whose centre
#: is nearest (rounding moves it up to sqrt(2)/2 px), and the renderer fills pixel centres
#: inside each solid's projected convex hull, so a joint near a silhouette's edge may land on
#: a background pixel next to a foreground one: within one pixel of the foreground.
PIXEL_TOLERANCE = 1.0
#: The rig's world stays where the performer is placed to: root positions are written to the
#: AMC with 9 significant digits (mocap/asf.py), about 1e-7 m for a root a few metres out.
PLACEMENT_ATOL = 1e-6


def landscape_rig(centre=(0.8, -0.6)) -> Calibration:
    """Five landscape cameras of two sizes around a point off the origin, at uneven angles and
    heights, two with lens distortion."""
    cams = []
    specs = [  # (azimuth deg, distance m, height m, width, height px, k1)
        (10.0, 3.6, 2.4, 320, 240, 0.0), (80.0, 3.3, 2.0, 400, 224, -0.05),
        (150.0, 3.8, 2.6, 320, 240, 0.0), (215.0, 3.4, 1.6, 400, 224, 0.02),
        (290.0, 3.6, 2.2, 320, 240, 0.0),
    ]
    for k, (azimuth, distance, mount, width, height, k1) in enumerate(specs):
        a = np.deg2rad(azimuth)
        eye = [centre[0] + distance * np.cos(a), centre[1] + distance * np.sin(a), mount]
        cam = look_at(f"rig{k}", eye=eye, target=[centre[0], centre[1], 0.9], focal=240.0,
                      width=width, height=height)
        cams.append(cam.replace(dist=[k1, 0.0, 0.0, 0.0, 0.0]))
    return Calibration(tuple(cams), fps=30.0)


@pytest.fixture(scope="module")
def landscape_toml(tmp_path_factory):
    path = tmp_path_factory.mktemp("rig") / "rig.toml"
    write_toml_calibration(path, landscape_rig())
    return path


@pytest.fixture(scope="module")
def real_rig(shared_data):
    return shared_data / "realvideo" / "pose2sim_balancing" / "Calib_qualisys.toml"


def _foreground_distance(silhouette: np.ndarray) -> np.ndarray:
    """Per pixel, the distance (px) to the nearest foreground pixel centre (0 on foreground)."""
    background = (~silhouette).astype(np.uint8)
    return cv2.distanceTransform(background, cv2.DIST_L2, cv2.DIST_MASK_PRECISE)


def _check_capture(folder, rig_file) -> None:
    """The capture has the rig's cameras, its joints project onto the silhouettes and lie in
    the hull carved from them."""
    rig = read_any_calibration(rig_file)
    capture = open_capture(folder)
    assert capture.fps == rig.fps
    assert [c.name for c in capture.cameras] == list(rig.names)
    for ours, theirs in zip(capture.cameras, rig.cameras, strict=True):
        assert ours.image_size == theirs.image_size
        for field in ("K", "R", "t", "dist"):  # calibration.json keeps floats bit for bit
            np.testing.assert_array_equal(getattr(ours, field), getattr(theirs, field))
    kin = mocap.forward_kinematics(capture.ground_truth())
    assert kin.n_frames == capture.n_frames == FRAMES[1] - FRAMES[0]
    root = kin.positions[:, 0, :2].mean(axis=0)
    np.testing.assert_allclose(root, rig_centre(rig.cameras), atol=PLACEMENT_ATOL)

    frames = np.stack([sil for _, sil in capture.iter_frames()])
    for i in range(capture.n_frames):
        for v, cam in enumerate(capture.cameras):
            pixels, depth = project(cam, kin.positions[i])
            cols, rows = np.floor(pixels + 0.5).astype(int).T
            assert np.all(depth > 0)
            assert np.all((cols >= 0) & (cols < cam.width) & (rows >= 0) & (rows < cam.height))
            far = _foreground_distance(frames[i, v])[rows, cols]
            assert far.max() <= PIXEL_TOLERANCE, (i, cam.name, kin.names[int(far.argmax())])

    # The default carving of `volpose carve` (the box every camera sees, 2 cm voxels).
    tables = build_tables(capture.cameras, voxel=0.02)
    for i, grid in enumerate(carve_batch(frames, tables)):
        # grid_to_world maps a voxel's index to its centre: the joint's voxel is the nearest.
        world_to_grid = np.linalg.inv(grid.grid_to_world)
        homogeneous = np.c_[kin.positions[i], np.ones(kin.n_joints)]
        index = np.floor((homogeneous @ world_to_grid.T)[:, :3] + 0.5).astype(int)
        assert np.all((index >= 0) & (index < grid.shape)), f"frame {i}: a joint off the box"
        held = grid.occupancy[tuple(index.T)]
        assert held.all(), (i, [kin.names[j] for j in np.flatnonzero(~held)])


@pytest.mark.shared
def test_renders_through_the_real_portrait_rig(real_rig, tmp_path):
    summary = synthesize(TAKE, tmp_path / "cap", frames=FRAMES, calibration=real_rig,
                         progress=False)
    assert summary.n_cameras == 4 and (summary.width, summary.height) == (1088, 1920)
    assert "4 cameras of Calib_qualisys.toml 1088x1920" in str(summary)
    _check_capture(tmp_path / "cap", real_rig)


def test_renders_through_a_landscape_rig_of_five_cameras(landscape_toml, tmp_path):
    summary = synthesize(TAKE, tmp_path / "cap", frames=FRAMES, calibration=landscape_toml,
                         clothing="skirt", progress=False)
    assert summary.n_cameras == 5
    assert "5 cameras of rig.toml 320x240, 400x224" in str(summary)
    _check_capture(tmp_path / "cap", landscape_toml)


def test_keeps_the_calibrations_frame_rate(tmp_path):
    """A 24 fps rig: the motion (120 fps) is resampled to 24 fps, the capture says 24 fps, and
    its ground truth is the source's pose at each 24 fps instant."""
    rig = Calibration(landscape_rig().cameras, fps=24.0)
    write_calibration(tmp_path / "calibration.json", rig)
    synthesize(TAKE, tmp_path / "cap", frames=(30, 34), calibration=tmp_path /
               "calibration.json", progress=False)
    capture = open_capture(tmp_path / "cap")
    assert capture.fps == 24.0 and capture.n_frames == 4
    source = mocap.resample(mocap.read_motion(TAKE), 24.0).slice(30, 34)
    expected = place_performer(scale_motion(source, "average"), rig_centre(rig.cameras))
    # AMC holds 9 significant digits (mocap/asf.py): 1e-4 of a degree or of a unit of 100.
    np.testing.assert_allclose(capture.ground_truth().values, expected.values, atol=1e-4)


def test_noise_jitters_the_published_rig_not_the_render(landscape_toml, tmp_path):
    jitter = NoiseLevel("jitter", rotation_deg=0.5, translation_m=0.01, focal_rel=0.01)
    synthesize(TAKE, tmp_path / "clean", frames=(40, 42), calibration=landscape_toml,
               progress=False)
    synthesize(TAKE, tmp_path / "jitter", frames=(40, 42), calibration=landscape_toml,
               noise=jitter, progress=False)
    pngs = [{p.relative_to(root): p.read_bytes() for p in root.rglob("*.png")}
            for root in (tmp_path / "clean", tmp_path / "jitter")]
    assert len(pngs[0]) == 2 * 5 and pngs[0] == pngs[1]
    rig = read_any_calibration(landscape_toml)
    moved = read_calibration(tmp_path / "jitter" / "calibration.json")
    for a, b in zip(rig.cameras, moved.cameras, strict=True):
        assert a.image_size == b.image_size
        assert 1e-4 < np.linalg.norm(a.center - b.center) < 0.1  # 1 cm per axis, 5 sigma
        assert not np.allclose(a.R, b.R)


def test_a_rig_that_does_not_see_the_performer_is_refused(tmp_path):
    """One camera zoomed in on the floor beside the rig's centre: an error naming it, before
    anything is written."""
    cams = list(landscape_rig().cameras)
    cams[3] = look_at("zoomed", eye=cams[3].center, target=[3.0, 3.0, 0.0], focal=2000.0,
                      width=400, height=224)
    write_toml_calibration(tmp_path / "rig.toml", Calibration(tuple(cams)))
    with pytest.raises(ValueError, match="leaves the view of camera 'zoomed' in 6 of 6 frames"):
        synthesize(TAKE, tmp_path / "cap", frames=FRAMES, calibration=tmp_path / "rig.toml",
                   progress=False)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["rig.toml"]


def test_width_and_height_belong_to_the_ring(landscape_toml, tmp_path):
    with pytest.raises(ValueError, match="own image sizes"):
        synthesize(TAKE, tmp_path / "cap", frames=FRAMES, calibration=landscape_toml,
                   width=320, progress=False)


def test_a_body_that_crosses_an_image_border_is_a_warning():
    """The joints in view, the dressed body not: a camera whose focal puts the furthest joint
    two pixels inside the border clips the body's surface (limbs are centimetres thick, a
    pixel is about a centimetre here) but still sees every joint."""
    motion = mocap.resample(mocap.read_motion(TAKE), 30.0).slice(*FRAMES)
    motion = place_performer(motion, (0.0, 0.0))
    kin = mocap.forward_kinematics(motion)
    cam = look_at("tight", eye=[0.0, -3.5, 1.2], target=[0.0, 0.0, 0.9], focal=1.0, width=320,
                  height=240)
    xy = project(cam, kin.positions.reshape(-1, 3))[0] - [cam.K[0, 2], cam.K[1, 2]]
    focal = float(np.min((np.array([160.0, 120.0]) - 2.5) / np.abs(xy).max(axis=0)))
    cam = look_at("tight", eye=[0.0, -3.5, 1.2], target=[0.0, 0.0, 0.9], focal=focal,
                  width=320, height=240)
    subject = get_subject("average")
    with pytest.warns(OutOfViewWarning, match="'tight'"):
        check_in_view([cam], kin.names, kin.positions, subject=subject, clothing="tight")
    wide = look_at("wide", eye=[0.0, -3.5, 1.2], target=[0.0, 0.0, 0.9], focal=0.5 * focal,
                   width=320, height=240)
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        check_in_view([wide], kin.names, kin.positions, subject=subject, clothing="tight")


def test_cli_synth_through_a_rig(landscape_toml, tmp_path, capsys):
    code = main(["synth", str(TAKE), "--out", str(tmp_path / "cap"), "--frames", "40:42",
                 "--calibration", str(landscape_toml)])
    assert code == 0
    out = capsys.readouterr().out
    assert "2 frames" in out and "5 cameras of rig.toml" in out
    capture = open_capture(tmp_path / "cap")
    assert [c.name for c in capture.cameras] == [f"rig{k}" for k in range(5)]
    assert [c.image_size for c in capture.cameras] == [(320, 240), (400, 224)] * 2 + [(320, 240)]

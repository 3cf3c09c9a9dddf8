"""Pose output: PoseEstimates -> Motion -> BVH/AMC files, and the per-frame JSON."""

from __future__ import annotations

import json
from functools import lru_cache

import numpy as np
import pytest

import mocap
from tracker.evaluation import evaluate, read_estimate
from tracker.output import (
    PoseEstimates,
    atomic_output,
    estimates_to_motion,
    frames_record,
    skeleton_path_for,
    write_estimate,
    write_frames_json,
)

N_FRAMES = 6
FPS = 30.0
ATOL_RAD = 1e-12     # pose_vector -> with_pose_vector is a degree conversion and back
ATOL_ROOT = 1e-9     # root channels go through an Euler decomposition
FILE_DEG = 1e-4      # BVH/AMC store 6 (BVH) or 9 (AMC) significant digits
FILE_MM = 1e-2


@lru_cache(maxsize=1)
def _take() -> mocap.Motion:
    """A few frames of a shipped take at the capture rate (read once per session)."""
    motion = mocap.read_motion(mocap.shipped("05_02.amc"))
    return mocap.resample(motion, FPS).slice(40, 40 + N_FRAMES)


def _estimates(motion: mocap.Motion, has: np.ndarray | None = None, **kw) -> PoseEstimates:
    pos, heading, tilt = mocap.root_trajectory(motion)
    n = motion.n_frames
    fields = dict(angles=mocap.pose_vector(motion), heading=heading, root_position=pos,
                  has_estimate=np.ones(n, bool) if has is None else has,
                  confidence=np.linspace(0.5, 1.0, n), latent=np.arange(2 * n).reshape(n, 2),
                  tilt=tilt)
    fields.update(kw)
    return PoseEstimates(**fields)


# --- PoseEstimates ------------------------------------------------------------------------


@pytest.mark.parametrize(("field", "value", "match"), [
    ("angles", np.zeros((N_FRAMES, 39)), "angles"),
    ("heading", np.zeros(N_FRAMES + 1), "heading"),
    ("root_position", np.zeros((N_FRAMES, 2)), "root_position"),
    ("has_estimate", np.ones(N_FRAMES), "has_estimate must be bool"),
    ("confidence", np.ones((N_FRAMES, 1)), "confidence"),
    ("latent", np.zeros(N_FRAMES), "latent"),
    ("tilt", np.zeros((N_FRAMES, 3)), "tilt"),
    ("extras", {"ess": np.ones(N_FRAMES - 1)}, "extras"),
])
def test_estimates_reject_bad_shapes(field, value, match) -> None:
    with pytest.raises(ValueError, match=match):
        _estimates(_take(), **{field: value})


def test_estimates_allow_nan_only_without_estimate() -> None:
    angles = mocap.pose_vector(_take()).copy()
    angles[2] = np.nan
    has = np.ones(N_FRAMES, bool)
    with pytest.raises(ValueError, match="angles of frame 2"):
        _estimates(_take(), angles=angles, has=has)
    has[2] = False
    est = _estimates(_take(), angles=angles, has=has)
    assert est.n_estimated == N_FRAMES - 1
    assert not est.angles.flags.writeable


# --- estimates_to_motion ------------------------------------------------------------------


def test_motion_carries_pose_and_root() -> None:
    truth = _take()
    motion = estimates_to_motion(_estimates(truth), truth.skeleton, fps=FPS)
    assert motion.n_frames == N_FRAMES and motion.fps == FPS
    np.testing.assert_allclose(mocap.pose_vector(motion), mocap.pose_vector(truth),
                               atol=ATOL_RAD)
    for got, want in zip(mocap.root_trajectory(motion), mocap.root_trajectory(truth),
                         strict=True):
        np.testing.assert_allclose(got, want, atol=ATOL_ROOT)
    # Channels that are not estimated (clavicles, hands, fingers, toes) stay at rest.
    sk = truth.skeleton
    estimated = {sk.channel_index(c) for c in mocap.POSE_CHANNELS} | set(
        range(sk.channel_slice(0).start, sk.channel_slice(0).stop))
    rest = [k for k in range(sk.n_channels) if k not in estimated]
    assert rest and np.all(motion.values[:, rest] == 0.0)


def test_default_tilt_is_identity() -> None:
    truth = _take()
    est = _estimates(truth, tilt=None)
    _, heading, tilt = mocap.root_trajectory(estimates_to_motion(est, truth.skeleton, fps=FPS))
    np.testing.assert_allclose(tilt, np.broadcast_to(np.eye(3), tilt.shape), atol=ATOL_ROOT)
    np.testing.assert_allclose(heading, est.heading, atol=ATOL_ROOT)


def test_missing_frames_repeat_the_previous_estimate(global_random_seed: int) -> None:
    rng = np.random.default_rng(global_random_seed)
    truth = _take()
    has = np.array([False, True, False, False, True, False])
    angles = rng.uniform(-1.0, 1.0, (N_FRAMES, 40))
    full = _estimates(truth, angles=angles)
    holed = np.where(has[:, None], angles, np.nan)  # what a tracker leaves in skipped frames
    gappy = _estimates(truth, has=has, angles=holed,
                       heading=np.where(has, full.heading, np.nan),
                       root_position=np.where(has[:, None], full.root_position, np.nan))
    got = estimates_to_motion(gappy, truth.skeleton, fps=FPS).values
    want = estimates_to_motion(full, truth.skeleton, fps=FPS).values
    # frame 0 has nothing before it: the first estimate (frame 1); 2, 3 repeat 1; 5 repeats 4
    np.testing.assert_array_equal(got, want[[1, 1, 1, 1, 4, 4]])


def test_no_estimate_at_all_is_the_rest_pose() -> None:
    truth = _take()
    nan = np.full((N_FRAMES, 40), np.nan)
    est = _estimates(truth, has=np.zeros(N_FRAMES, bool), angles=nan)
    motion = estimates_to_motion(est, truth.skeleton, fps=FPS)
    assert np.all(mocap.pose_vector(motion) == 0.0)
    pos, heading, _ = mocap.root_trajectory(motion)
    np.testing.assert_allclose(pos, 0.0, atol=ATOL_ROOT)
    np.testing.assert_allclose(heading, 0.0, atol=ATOL_ROOT)


# --- files --------------------------------------------------------------------------------


@pytest.mark.parametrize("name", ["estimate.bvh", "estimate.amc", "05_02.amc"])
def test_written_file_reads_back_and_scores_zero(tmp_path, name: str) -> None:
    truth = _take()
    path = write_estimate(_estimates(truth), tmp_path / name, truth.skeleton, fps=FPS)
    assert path == tmp_path / name
    if path.suffix == ".amc":
        asf = skeleton_path_for(path)
        assert asf.is_file()
        assert path.read_text().splitlines()[0] == f"#!OML:ASF {asf.name}"
        # the ASF is where readers look: mocap's CMU rule, or <stem>.asf via read_estimate
        assert asf.name == ("05.asf" if name == "05_02.amc" else "estimate.asf")
    motion = read_estimate(path, fps=FPS)
    assert motion.n_frames == N_FRAMES
    result = evaluate(motion, truth)
    assert result.rms_deg < FILE_DEG
    assert result.geodesic_deg < FILE_DEG
    assert result.heading_deg < FILE_DEG
    assert result.mpjpe_mm < FILE_MM
    assert not list(tmp_path.glob(".*tmp*"))  # no temporary files left behind


def test_unknown_suffix_names_path_and_suffixes(tmp_path) -> None:
    truth = _take()
    target = tmp_path / "estimate.txt"
    with pytest.raises(ValueError, match=r"estimate\.txt.*\.bvh, \.amc"):
        write_estimate(_estimates(truth), target, truth.skeleton, fps=FPS)
    assert not any(tmp_path.iterdir())


def test_missing_folders_are_created(tmp_path) -> None:
    """One policy for every writer (carve.files): missing parent folders are created."""
    truth = _take()
    for name in ("e.bvh", "e.amc"):
        out = write_estimate(_estimates(truth), tmp_path / "no" / name, truth.skeleton, fps=FPS)
        assert out.is_file()


def test_frames_json_content(tmp_path) -> None:
    truth = _take()
    has = np.array([True, True, False, True, True, True])
    latent = np.arange(2.0 * N_FRAMES).reshape(N_FRAMES, 2)
    latent[2] = np.nan
    heading = np.deg2rad([10.0, -20.0, 0.0, 179.0, 30.0, 45.0])
    est = _estimates(truth, has=has, latent=latent, heading=heading,
                     extras={"flag": np.array(["ok", "ok", "empty hull", "ok", "ok", "ok"]),
                             "ess": np.arange(N_FRAMES) * 10})
    path = write_frames_json(est, tmp_path / "frames.json", extra={"fps": FPS, "model": "m.npz"})
    doc = json.loads(path.read_text())
    assert doc["n_frames"] == N_FRAMES and doc["n_estimated"] == 5
    assert doc["frames_without_estimate"] == [2]
    assert doc["fps"] == FPS and doc["model"] == "m.npz"
    frames = doc["frames"]
    assert [f["frame"] for f in frames] == list(range(N_FRAMES))
    assert [f["has_estimate"] for f in frames] == has.tolist()
    assert frames[3]["heading_deg"] == pytest.approx(179.0)
    assert frames[1]["heading_deg"] == pytest.approx(-20.0)
    assert frames[4]["root_position"] == pytest.approx(est.root_position[4].tolist())
    assert frames[0]["confidence"] == pytest.approx(0.5)
    assert frames[5]["latent"] == [10.0, 11.0]
    assert frames[2]["latent"] == [None, None]  # NaN is not JSON: null
    assert frames[2]["flag"] == "empty hull" and frames[3]["ess"] == 30
    assert set(frames[0]) == {"frame", "has_estimate", "heading_deg", "root_position",
                              "confidence", "latent", "angles_deg", "flag", "ess"}


def test_frames_json_rejects_clashing_keys() -> None:
    est = _estimates(_take(), extras={"latent": np.zeros(N_FRAMES)})
    with pytest.raises(ValueError, match="latent"):
        frames_record(est)
    with pytest.raises(ValueError, match="frames"):
        frames_record(_estimates(_take()), extra={"frames": 1})


def test_atomic_output_keeps_old_file_on_error(tmp_path) -> None:
    target = tmp_path / "out.json"
    target.write_text("old")
    with pytest.raises(RuntimeError), atomic_output(target) as tmp:
        tmp.write_text("half")
        raise RuntimeError("boom")
    assert target.read_text() == "old"
    assert [p.name for p in tmp_path.iterdir()] == ["out.json"]


def test_positions_as_trc_and_c3d_are_the_forward_kinematics(tmp_path) -> None:
    """``.trc`` / ``.c3d``: the joints' world positions of the estimate (forward kinematics of
    the motion the ``.bvh`` would hold), in millimetres; the JSON adds angles and positions."""
    from mocap.trc import read_c3d, read_trc
    from tracker.output import frames_record, joint_positions

    truth = _take()
    est = _estimates(truth)
    kin = mocap.forward_kinematics(estimates_to_motion(est, truth.skeleton, fps=FPS))
    names, positions = joint_positions(est, truth.skeleton, fps=FPS)
    assert names == list(kin.names) and positions.shape == (N_FRAMES, len(names), 3)
    np.testing.assert_array_equal(positions, kin.positions)
    write_estimate(est, tmp_path / "e.trc", truth.skeleton, fps=FPS)
    got_names, got, fps = read_trc(tmp_path / "e.trc")
    assert got_names == names and fps == FPS
    np.testing.assert_allclose(got, positions, atol=1e-9)
    pytest.importorskip("c3d")
    write_estimate(est, tmp_path / "e.c3d", truth.skeleton, fps=FPS)
    np.testing.assert_allclose(read_c3d(tmp_path / "e.c3d")[1], positions, atol=1e-6)
    doc = frames_record(est, joints=(names, positions))
    assert doc["joint_names"] == names and len(doc["angle_channels"]) == 40
    frame = doc["frames"][2]
    np.testing.assert_allclose(frame["joint_positions"], positions[2])
    np.testing.assert_allclose(frame["angles_deg"], np.rad2deg(est.angles[2]))

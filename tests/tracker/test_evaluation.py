"""Evaluation against hand-worked values, file round trips and the ``volpose eval`` command."""

from __future__ import annotations

import json
import math
from functools import lru_cache
from pathlib import Path

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

import mocap
from carve.calibration import Calibration
from carve.cameras import look_at
from carve.capture import CaptureWriter, open_capture
from tracker.cli import main
from tracker.evaluation import Evaluation, evaluate, evaluate_files
from tracker.output import PoseEstimates, write_estimate

N_FRAMES = 5
FPS = 30.0
EXACT_DEG = 1e-9   # float64 degree/radian conversions on a handful of numbers
EXACT_MM = 1e-6    # forward kinematics of a 2 m body in float64
FILE_DEG = 1e-4    # values through BVH/AMC text (6 to 9 significant digits)
FILE_MM = 1e-2


@lru_cache(maxsize=1)
def _take() -> mocap.Motion:
    motion = mocap.read_motion(mocap.shipped("05_02.amc"))
    return mocap.resample(motion, FPS).slice(60, 60 + N_FRAMES)


def _offset(motion: mocap.Motion, channel: str, degrees: float) -> mocap.Motion:
    values = motion.values.copy()
    values[:, motion.skeleton.channel_index(channel)] += degrees
    return motion.replace(values=values, source="offset estimate")


def _arrays(result: Evaluation) -> dict[str, np.ndarray]:
    return {name: getattr(result, name) for name in Evaluation.__dataclass_fields__
            if isinstance(getattr(result, name), np.ndarray)}


def test_estimate_equal_to_truth_is_zero_everywhere() -> None:
    truth = _take()
    result = evaluate(truth, truth)
    for name in ("rms_deg", "geodesic_deg", "mpjpe_mm", "mpjpe_pose_mm", "heading_deg"):
        assert getattr(result, name) == pytest.approx(0.0, abs=EXACT_MM), name
    for name, arr in _arrays(result).items():
        if not name.startswith("heading_") or name == "heading_per_frame":
            np.testing.assert_allclose(arr, 0.0, atol=EXACT_MM, err_msg=name)
    assert result.same_skeleton and result.n_frames == N_FRAMES


def test_ten_degrees_on_lfemur_rx() -> None:
    truth = _take()
    result = evaluate(_offset(truth, "lfemur.rx", 10.0), truth)
    # one channel of 40 off by 10 degrees: per frame sqrt(10^2 / 40)
    np.testing.assert_allclose(result.rms_per_frame, math.sqrt(100.0 / 40.0), atol=EXACT_DEG)
    assert result.rms_deg == pytest.approx(math.sqrt(100.0 / 40.0), abs=EXACT_DEG)
    want_channel = np.where(np.array(mocap.POSE_CHANNELS) == "lfemur.rx", 10.0, 0.0)
    np.testing.assert_allclose(result.rms_per_channel, want_channel, atol=EXACT_DEG)
    joints = np.array(mocap.EVALUATED_JOINTS)
    # the hip's local rotation is off by exactly 10 degrees; no other joint rotates
    want_joint = np.where(joints == "lfemur", 10.0, 0.0)
    np.testing.assert_allclose(result.geodesic_per_joint, want_joint, atol=EXACT_DEG)
    np.testing.assert_allclose(result.rms_per_joint, np.where(joints == "lfemur",
                                                              10.0 / math.sqrt(3), 0.0),
                               atol=EXACT_DEG)
    assert result.geodesic_deg == pytest.approx(10.0 / 18.0, abs=EXACT_DEG)
    # positions: only the left leg below the hip moves; the knee (end of lfemur) by at most the
    # chord of a 10-degree turn about the hip, 2 L sin(5 deg)
    leg = np.isin(joints, ["lfemur", "ltibia", "lfoot"])
    np.testing.assert_allclose(result.mpjpe_per_joint[~leg], 0.0, atol=EXACT_MM)
    assert np.all(result.mpjpe_per_joint[leg] > 1.0)
    femur = truth.skeleton.bone("lfemur")
    chord_mm = 2000.0 * np.linalg.norm(femur.vector) * truth.skeleton.metres_per_unit * math.sin(
        math.radians(5.0))
    assert result.mpjpe_per_joint[joints == "lfemur"][0] <= chord_mm + EXACT_MM
    assert result.heading_deg == pytest.approx(0.0, abs=EXACT_DEG)
    # the group of the left leg holds 6 channels (lfemur 3, ltibia 1, lfoot 2): sqrt(100 / 6)
    groups = np.array(list(mocap.LIMB_GROUPS))
    np.testing.assert_allclose(result.rms_per_group, np.where(groups == "left leg",
                                                              math.sqrt(100.0 / 6.0), 0.0),
                               atol=EXACT_DEG)
    # the channel is seen: over the 38 seen channels sqrt(100 / 38) per frame
    assert result.rms_seen_deg == pytest.approx(math.sqrt(100.0 / 38.0), abs=EXACT_DEG)
    assert result.turned_share == 0.0


def test_unseen_wrist_twist_is_left_out_of_the_seen_rms() -> None:
    truth = _take()
    result = evaluate(_offset(truth, "lwrist.ry", 20.0), truth)
    assert result.rms_deg == pytest.approx(20.0 / math.sqrt(40.0), abs=EXACT_DEG)
    assert result.rms_seen_deg == pytest.approx(0.0, abs=EXACT_DEG)
    # left arm: lhumerus 3 + lradius 1 + lwrist 1 channels
    assert result.rms_per_group[list(mocap.LIMB_GROUPS).index("left arm")] == pytest.approx(
        20.0 / math.sqrt(5.0), abs=EXACT_DEG)


@settings(max_examples=15, deadline=None)
@given(channel=st.sampled_from(mocap.POSE_CHANNELS),
       degrees=st.floats(-179.0, 179.0),
       turns=st.integers(-2, 2))
def test_single_channel_offset_property(channel: str, degrees: float, turns: int) -> None:
    truth = _take()
    result = evaluate(_offset(truth, channel, degrees + 360.0 * turns), truth)
    np.testing.assert_allclose(result.rms_per_frame, abs(degrees) / math.sqrt(40.0), atol=1e-7)
    joint = channel.split(".")[0]
    k = mocap.EVALUATED_JOINTS.index(joint)
    assert result.geodesic_per_joint[k] == pytest.approx(abs(degrees), abs=1e-6)
    assert np.delete(result.geodesic_per_joint, k) == pytest.approx(0.0, abs=1e-7)


@pytest.mark.parametrize("channel", ["lfemur.rx", "head.rz", "rfoot.rz"])
def test_full_turn_counts_as_zero(channel: str) -> None:
    truth = _take()
    result = evaluate(_offset(truth, channel, 360.0), truth)
    assert result.rms_deg == pytest.approx(0.0, abs=EXACT_DEG)
    assert result.geodesic_deg == pytest.approx(0.0, abs=1e-6)
    assert result.mpjpe_mm == pytest.approx(0.0, abs=EXACT_MM)


def test_heading_offset_is_scored_apart_from_mpjpe() -> None:
    truth = _take()
    pos, heading, _ = mocap.root_trajectory(truth)
    turned = mocap.with_root(truth, pos + [0.5, -0.25, 0.0], heading + np.deg2rad(30.0))
    result = evaluate(turned, truth)
    np.testing.assert_allclose(result.heading_per_frame, 30.0, atol=EXACT_DEG)
    assert result.heading_deg == pytest.approx(30.0, abs=EXACT_DEG)
    # translation and heading are aligned before the position error
    assert result.mpjpe_mm == pytest.approx(0.0, abs=EXACT_MM)
    assert result.rms_deg == pytest.approx(0.0, abs=EXACT_DEG)
    np.testing.assert_allclose(result.heading_estimate_deg - result.heading_truth_deg,
                               np.where(result.heading_truth_deg >= 150.0, -330.0, 30.0),
                               atol=EXACT_DEG)
    assert result.turned_share == 0.0
    # with the estimate's own root orientation, a 30-degree turn about the vertical through the
    # root moves each joint by its chord 2 r sin(15 deg), r its horizontal distance from the root
    rel = _positions_rel(truth)
    chord_mm = 1000.0 * 2.0 * np.linalg.norm(rel[..., :2], axis=-1) * math.sin(math.radians(15))
    assert result.mpjpe_root_mm == pytest.approx(chord_mm.mean(), rel=1e-9)


def _positions_rel(motion: mocap.Motion) -> np.ndarray:
    """(n_frames, 18, 3) evaluated joints relative to the root, metres."""
    kin = mocap.forward_kinematics(motion)
    idx = mocap.joint_indices(kin.names, mocap.EVALUATED_JOINTS)
    return kin.positions[:, idx] - kin.positions[:, :1]


def test_turned_round_frames_are_counted() -> None:
    truth = _take()
    pos, heading, _ = mocap.root_trajectory(truth)
    turn = np.where(np.arange(truth.n_frames) < 2, np.pi, np.deg2rad(89.0))
    result = evaluate(mocap.with_root(truth, pos, heading + turn), truth)
    assert result.turned_share == pytest.approx(2.0 / truth.n_frames)
    assert result.mpjpe_pose_mm == pytest.approx(0.0, abs=EXACT_MM)
    assert result.mpjpe_root_mm > 100.0  # half a turn puts the hands and feet far off


def test_root_tilt_counts_in_mpjpe_only() -> None:
    truth = _take()
    pos, heading, tilt = mocap.root_trajectory(truth)
    tilted = mocap.with_root(truth, pos, heading, tilt=mocap.euler_to_matrix(
        np.array([10.0, 0.0, 0.0]), "xyz") @ tilt)
    result = evaluate(tilted, truth)
    assert result.mpjpe_mm > 10.0  # a 10-degree lean moves the head by ~10 cm
    assert result.mpjpe_root_mm > 10.0
    assert result.mpjpe_pose_mm == pytest.approx(0.0, abs=EXACT_MM)
    assert result.rms_deg == pytest.approx(0.0, abs=EXACT_DEG)


def test_another_subjects_skeleton_compares_channels() -> None:
    truth = _take()
    other = mocap.read_asf(mocap.shipped("18.asf"))
    assert other.channels == truth.skeleton.channels
    estimate = mocap.Motion(skeleton=other, values=truth.values, fps=FPS, source="on 18.asf")
    result = evaluate(estimate, truth)
    assert not result.same_skeleton
    assert result.rms_deg == pytest.approx(0.0, abs=EXACT_DEG)
    assert result.geodesic_deg == pytest.approx(0.0, abs=EXACT_DEG)
    # positions are those of the truth's skeleton with the estimated angles: the same here
    assert result.mpjpe_mm == pytest.approx(0.0, abs=EXACT_MM)


def test_bvh_estimate_is_converted_onto_asf_channels(tmp_path) -> None:
    truth = _take()
    path = mocap.write_bvh(_offset(truth, "rhumerus.ry", 5.0), tmp_path / "e.bvh")
    estimate = mocap.read_bvh(path)
    result = evaluate(estimate, truth)
    assert result.same_skeleton  # the BVH was written from the truth's own skeleton
    assert result.rms_deg == pytest.approx(math.sqrt(25.0 / 40.0), abs=FILE_DEG)
    k = mocap.EVALUATED_JOINTS.index("rhumerus")
    assert result.geodesic_per_joint[k] == pytest.approx(5.0, abs=FILE_DEG)
    # two BVHs: no ASF to compare channels on unless one is given
    with pytest.raises(ValueError, match="neither is on a CMU ASF skeleton"):
        evaluate(estimate, estimate)
    assert evaluate(estimate, estimate, skeleton=truth.skeleton).rms_deg < FILE_DEG


def test_frame_count_mismatch_names_both() -> None:
    truth = _take()
    estimate = truth.slice(0, N_FRAMES - 1).replace(source="est.bvh")
    with pytest.raises(ValueError, match=r"est\.bvh.*4 frames.*05_02\.amc.*5"):
        evaluate(estimate, truth)


def test_report_forms() -> None:
    truth = _take()
    result = evaluate(_offset(truth, "lfemur.rx", 10.0), truth)
    doc = json.loads(json.dumps(result.to_dict(), allow_nan=False))
    assert doc["rms_deg"] == pytest.approx(math.sqrt(2.5))
    assert doc["per_joint"]["lfemur"]["geodesic_deg"] == pytest.approx(10.0)
    assert doc["per_channel_rms_deg"]["lfemur.rx"] == pytest.approx(10.0)
    assert len(doc["per_frame"]["mpjpe_mm"]) == N_FRAMES
    table = result.table().splitlines()
    assert table[0] == "| joint | RMS (deg) | geodesic (deg) | MPJPE (mm) |"
    assert len(table) == 2 + 18 + 1
    assert table[2 + mocap.EVALUATED_JOINTS.index("lfemur")].startswith("| lfemur | 5.77 | 10.00 |")
    assert "1.581 deg" in result.summary()


# --- files and the command line ------------------------------------------------------------


def _cameras():
    return tuple(look_at(f"cam{k}", eye=(3.0 * math.cos(a), 3.0 * math.sin(a), 2.0),
                         target=(0.0, 0.0, 1.0), focal=10.0, width=8, height=6)
                 for k, a in enumerate(np.linspace(0.0, 2 * math.pi, 3, endpoint=False)))


@pytest.fixture(scope="module")
def studio(tmp_path_factory) -> dict[str, Path]:
    """A 3-camera, 5-frame capture with ground truth, one without, and estimates."""
    root = tmp_path_factory.mktemp("eval")
    truth = _take()
    masks = np.zeros((3, 6, 8), bool)
    masks[:, 2:4, 3:5] = True
    with CaptureWriter(root / "capture", Calibration(_cameras(), fps=FPS)) as writer:
        for i in range(N_FRAMES):
            writer.write_frame(i, masks)
        writer.write_ground_truth(truth)
    with CaptureWriter(root / "bare", Calibration(_cameras(), fps=FPS)) as writer:
        for i in range(N_FRAMES):
            writer.write_frame(i, masks)
    gt = open_capture(root / "capture").ground_truth()
    pos, heading, tilt = mocap.root_trajectory(gt)
    est = PoseEstimates(angles=mocap.pose_vector(gt), heading=heading, root_position=pos,
                        has_estimate=np.ones(N_FRAMES, bool), confidence=np.ones(N_FRAMES),
                        latent=np.zeros((N_FRAMES, 3)), tilt=tilt)
    paths = {"capture": root / "capture", "bare": root / "bare", "root": root}
    for name in ("estimate.amc", "estimate.bvh"):
        paths[name] = write_estimate(est, root / name, gt.skeleton, fps=FPS)
    short = PoseEstimates(angles=est.angles[:3], heading=est.heading[:3],
                          root_position=est.root_position[:3], has_estimate=est.has_estimate[:3],
                          confidence=est.confidence[:3], latent=est.latent[:3])
    paths["short.bvh"] = write_estimate(short, root / "short.bvh", gt.skeleton, fps=FPS)
    return paths


@pytest.mark.parametrize("name", ["estimate.amc", "estimate.bvh"])
def test_evaluate_files(studio, name: str) -> None:
    result = evaluate_files(studio[name], studio["capture"])
    assert result.n_frames == N_FRAMES and result.fps == FPS
    assert result.rms_deg < FILE_DEG and result.mpjpe_mm < FILE_MM
    assert result.estimate_source.endswith(name)


def test_cli_eval_writes_json_and_plots(studio, capsys) -> None:
    out = studio["root"] / "out"
    out.mkdir(exist_ok=True)
    code = main(["eval", str(studio["estimate.amc"]), str(studio["capture"]),
                 "--json", str(out / "metrics.json"), "--plot", str(out / "figures")])
    printed = capsys.readouterr().out
    assert code == 0
    assert "mean RMS joint-angle error" in printed and "| lfemur |" in printed
    doc = json.loads((out / "metrics.json").read_text())
    assert doc["n_frames"] == N_FRAMES and doc["rms_deg"] < FILE_DEG
    figures = sorted(p.name for p in (out / "figures").iterdir())
    assert figures == ["error_over_time.png", "heading.png", "per_joint.png"]
    for name in figures:
        assert (out / "figures" / name).read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_cli_eval_prints_and_writes_the_floors(studio, capsys) -> None:
    out = studio["root"] / "floors"
    code = main(["eval", str(studio["estimate.amc"]), str(studio["capture"]),
                 "--train", str(studio["capture"]), "--json", str(out / "metrics.json")])
    printed = capsys.readouterr().out
    assert code == 0
    assert "nearest per limb group" in printed and "per limb group (deg)" in printed
    doc = json.loads((out / "metrics.json").read_text())
    # trained on the test capture itself: every oracle finds each frame exactly
    for key in ("nearest", "nearest_halves", "nearest_limbs", "nearest_seen"):
        assert doc["floors"][key] == pytest.approx(0.0, abs=EXACT_DEG), key
    assert doc["floors"]["mean_pose"] > 1.0
    assert set(doc["per_group_rms_deg"]) == set(mocap.LIMB_GROUPS)
    assert 0.0 <= doc["turned_share"] <= 1.0 and doc["mpjpe_root_mm"] >= 0.0


def test_cli_eval_train_without_ground_truth_exits_2(studio, capsys) -> None:
    out = studio["root"] / "nofloor.json"
    code = main(["eval", str(studio["estimate.amc"]), str(studio["capture"]),
                 "--train", str(studio["bare"]), "--json", str(out)])
    err = capsys.readouterr().err
    assert code == 2 and "--train" in err and "no ground truth" in err
    assert not out.exists()


@pytest.mark.parametrize(("estimate", "capture", "match"), [
    ("missing.bvh", "capture", "missing.bvh"),
    ("estimate.amc", "bare", "no ground truth"),
    ("short.bvh", "capture", "short.bvh: has 3 frames"),
    ("estimate.txt", "capture", "estimate.txt"),
    ("estimate.bvh", "nowhere", "nowhere"),
])
def test_cli_eval_bad_input_exits_2(studio, capsys, estimate, capture, match) -> None:
    root = studio["root"]
    (root / "estimate.txt").write_text("not a motion")
    code = main(["eval", str(root / estimate), str(root / capture),
                 "--json", str(root / "bad.json")])
    err = capsys.readouterr().err
    assert code == 2
    assert err.startswith("volpose eval: error: ") and len(err.strip().splitlines()) == 1
    assert match in err
    assert not (root / "bad.json").exists()

"""BVH reading and writing: round trips, an independent parser, hand-worked channel orders."""

from __future__ import annotations

import numpy as np
import pytest

import mocap
from tests.reference.mocap_cases import XYZ_BVH, XYZ_EXPECTED_ENDS, XYZ_EXPECTED_STARTS

#: BVH text keeps 6 decimals (cm, degrees): <= 5e-8 m per offset, ~1e-8 rad per angle.
BVH_ROUND_TRIP_ATOL = 1e-6
#: bvhio computes in float32 (PyGLM): ~1e-7 relative of 1-2 m coordinates.
BVHIO_ATOL = 1e-5
#: Positions computed by float64 code from exact inputs (metres).
FK_ATOL = 1e-9
#: Z-Y-X world rotation of y-up to z-up.
A = mocap.Y_UP_TO_Z_UP


@pytest.fixture(scope="module")
def take():
    return mocap.read_motion(mocap.shipped("05_02.amc"))


@pytest.fixture(scope="module")
def written(take, tmp_path_factory):
    path = tmp_path_factory.mktemp("bvh") / "05_02.bvh"
    mocap.write_bvh(take, path)
    return path


def test_amc_to_bvh_same_world_positions_every_frame(take, written):
    back = mocap.read_bvh(written)
    assert back.n_frames == take.n_frames and back.fps == take.fps
    ref, got = mocap.forward_kinematics(take), mocap.forward_kinematics(back)
    assert got.names == ref.names and got.parents == ref.parents
    np.testing.assert_allclose(got.positions, ref.positions, atol=BVH_ROUND_TRIP_ATOL, rtol=0)
    np.testing.assert_allclose(got.starts, ref.starts, atol=BVH_ROUND_TRIP_ATOL, rtol=0)
    np.testing.assert_allclose(got.rotations, ref.rotations, atol=1e-6, rtol=0)


def test_bvh_layout(written, take):
    text = written.read_text()
    assert text.startswith("HIERARCHY\nROOT root\n")
    assert text.count("JOINT ") == take.skeleton.n_bones - 1
    # leaves get End Sites: 2 toes, 2 fingers, 2 thumbs, head
    assert text.count("End Site") == 7
    assert "\r" not in text
    header = text.split("MOTION\n")[1].splitlines()
    assert header[0] == f"Frames: {take.n_frames}" and header[1].startswith("Frame Time: 0.00833")
    # BVH offset of lfemur = lhipjoint's bone vector, in centimetres
    sk = take.skeleton
    cm = sk.bone("lhipjoint").vector * sk.metres_per_unit * 100
    assert f"JOINT lfemur\n{'  ' * 2}{{\n{'  ' * 3}OFFSET " + " ".join(
        f"{v:.6f}" for v in cm) in text


def test_bvh_loads_in_bvhio(take, tmp_path):
    bvhio = pytest.importorskip("bvhio")
    part = take.slice(0, 40)
    path = mocap.write_bvh(part, tmp_path / "part.bvh")
    container = bvhio.readAsBvh(str(path))
    assert container.FrameCount == part.n_frames
    assert container.FrameTime == pytest.approx(1.0 / part.fps)
    hierarchy = bvhio.readAsHierarchy(str(path))
    joints = [j for j, _, _ in hierarchy.layout()]
    assert [j.Name for j in joints] == list(part.skeleton.names)
    kin = mocap.forward_kinematics(part)
    for frame in (0, 17, 39):
        hierarchy.loadPose(frame, recursive=True)
        cm = np.array([list(j.PositionWorld) for j in joints], dtype=np.float64)
        # bvhio's joints are the starts of our bones, in file units (cm, y-up)
        np.testing.assert_allclose((cm * 0.01) @ A.T, kin.starts[frame], atol=BVHIO_ATOL)


def test_bvh_channel_orders_hand_worked(tmp_path):
    path = tmp_path / "xyz.bvh"
    path.write_text(XYZ_BVH)
    motion = mocap.read_bvh(path)
    assert motion.fps == 30.0
    assert motion.skeleton.channels == ("Hips.tx", "Hips.ty", "Hips.tz", "Hips.rx", "Hips.ry",
                                        "Hips.rz", "Chest.rz", "Chest.rx", "Chest.ry")
    kin = mocap.forward_kinematics(motion)
    np.testing.assert_allclose(kin.positions[0], XYZ_EXPECTED_ENDS, atol=FK_ATOL)
    np.testing.assert_allclose(kin.starts[0], XYZ_EXPECTED_STARTS, atol=FK_ATOL)
    # written again (ZYX channels, y-up cm) and read back: the same points
    again = mocap.read_bvh(mocap.write_bvh(motion, tmp_path / "again.bvh"))
    kin2 = mocap.forward_kinematics(again)
    np.testing.assert_allclose(kin2.positions, kin.positions, atol=BVH_ROUND_TRIP_ATOL)
    np.testing.assert_allclose(kin2.starts, kin.starts, atol=BVH_ROUND_TRIP_ATOL)


def test_bvh_units(tmp_path):
    path = tmp_path / "xyz.bvh"
    path.write_text(XYZ_BVH)
    metres = mocap.read_bvh(path, metres_per_unit=1.0)
    np.testing.assert_allclose(mocap.forward_kinematics(metres).positions[0],
                               XYZ_EXPECTED_ENDS * 100, atol=1e-7)
    # written in metres, read as metres: same positions
    out = mocap.write_bvh(metres, tmp_path / "m.bvh", metres_per_unit=1.0)
    np.testing.assert_allclose(
        mocap.forward_kinematics(mocap.read_bvh(out, metres_per_unit=1.0)).positions,
        mocap.forward_kinematics(metres).positions, atol=1e-5)


def test_bvh_back_onto_the_asf_skeleton(take, written):
    back = mocap.to_skeleton(mocap.read_bvh(written), take.skeleton)
    diff = (back.values - take.values + 180.0) % 360.0 - 180.0
    assert np.abs(diff).max() < 1e-4  # degrees / CMU units, 6-decimal text
    wrapped = (mocap.pose_vector(back) - mocap.pose_vector(take) + np.pi) % (2 * np.pi) - np.pi
    assert np.abs(wrapped).max() < 1e-6


def test_cgspeed_names(take, tmp_path):
    # rename the bones to cgspeed's names: the joint set and the pose channels still resolve
    rename = {asf: names[0] for asf, names in mocap.CGSPEED_NAMES.items()}
    sk = take.skeleton
    cg = sk.replace(bones=tuple(b.replace(name=rename[b.name]) for b in sk.bones))
    path = mocap.write_bvh(take.replace(skeleton=cg).slice(0, 30), tmp_path / "cg.bvh")
    bvh = mocap.read_bvh(path)
    assert bvh.skeleton.names[0] == "Hips"
    idx = mocap.joint_indices(bvh.skeleton)
    assert [bvh.skeleton.names[i] for i in idx[:3]] == ["LowerBack", "Spine", "Spine1"]
    kin_bvh = mocap.forward_kinematics(bvh)
    kin_asf = mocap.forward_kinematics(take.slice(0, 30))
    np.testing.assert_allclose(kin_bvh.positions[:, idx],
                               kin_asf.positions[:, mocap.joint_indices(kin_asf.names)],
                               atol=BVH_ROUND_TRIP_ATOL)
    with pytest.raises(mocap.MocapFormatError, match="to_skeleton"):
        mocap.pose_vector(bvh)  # BVH Euler angles are not ASF channels
    diff = mocap.pose_vector(mocap.to_skeleton(bvh, sk)) - mocap.pose_vector(take.slice(0, 30))
    assert np.abs((diff + np.pi) % (2 * np.pi) - np.pi).max() < 1e-6

"""ASF/AMC reading and writing, forward kinematics on hand-worked and shipped data."""

from __future__ import annotations

import numpy as np
import pytest

import mocap
from tests.reference.fk_reference import parse_amc, parse_asf, reference_fk
from tests.reference.mocap_cases import TINY_AMC, TINY_ASF, TINY_EXPECTED

#: Positions computed by two float64 implementations agree to rounding (metres).
FK_ATOL = 1e-9
#: AMC/ASF numbers are written with 9 significant digits (degrees / CMU units).
TEXT_ROUND_TRIP_ATOL = 1e-5


@pytest.fixture(scope="module")
def take():
    return mocap.read_motion(mocap.shipped("05_02.amc"))


@pytest.fixture(scope="module")
def tiny(tmp_path_factory):
    folder = tmp_path_factory.mktemp("tiny")
    (folder / "tiny.asf").write_bytes(TINY_ASF.encode())
    (folder / "tiny_01.amc").write_bytes(TINY_AMC.encode())
    return folder


def test_hand_worked_fk(tiny):
    # CRLF file with an unknown ``:namespace`` keyword; expected values in mocap_cases.py.
    motion = mocap.read_amc(tiny / "tiny_01.amc", tiny / "tiny.asf")
    assert motion.skeleton.names == ("root", "a", "b")
    assert motion.skeleton.channels == ("root.tx", "root.ty", "root.tz", "root.rx", "root.ry",
                                        "root.rz", "a.rx", "a.ry", "a.rz", "b.rx")
    kin = mocap.forward_kinematics(motion)
    assert kin.parents == (-1, 0, 1)
    np.testing.assert_allclose(kin.positions, TINY_EXPECTED, atol=FK_ATOL)
    # Frame 1: G_b = Ry(90) Rz(90) Rx(90) Ry(90) in the file frame takes (1, 0, 0) to (0, 0, 1),
    # i.e. world +x to world -y.
    np.testing.assert_allclose(kin.rotations[0, 2] @ [1.0, 0.0, 0.0], [0.0, -1.0, 0.0],
                               atol=FK_ATOL)
    np.testing.assert_allclose(kin.rotations[1], np.broadcast_to(np.eye(3), (3, 3, 3)),
                               atol=FK_ATOL)


def test_shipped_skeleton_layout(take):
    sk = take.skeleton
    assert sk.n_bones == 31 and sk.n_channels == 62
    assert sk.names[0] == "root" and sk.root.dofs == ("tx", "ty", "tz", "rx", "ry", "rz")
    assert sk.bone("lfoot").dofs == ("rx", "rz") and sk.bone("lhipjoint").dofs == ()
    assert sk.parents[sk.bone_index("head")] == sk.bone_index("upperneck")
    assert sk.metres_per_unit == pytest.approx(2.54 / 100 / 0.45)
    assert take.n_frames == 1123 and take.fps == 120.0
    # first value of the file: "root 4.32281 16.5929 -15.2362 30.1795 9.0338 -3.19998"
    np.testing.assert_array_equal(take.values[0, :6], [4.32281, 16.5929, -15.2362, 30.1795,
                                                        9.0338, -3.19998])


def test_fk_matches_reference_implementation(take):
    frames = slice(0, 1123, 97)
    asf = parse_asf(mocap.shipped("05.asf"))
    amc = parse_amc(mocap.shipped("05_02.amc"))[frames]
    kin = mocap.forward_kinematics(take.slice(frames.start, frames.stop, frames.step))
    for f, frame in enumerate(amc):
        ref = reference_fk(asf, frame)
        got = {n: kin.positions[f, j] for j, n in enumerate(kin.names)}
        for name, pos in ref.items():
            np.testing.assert_allclose(got[name], pos, atol=FK_ATOL, err_msg=name)


@pytest.mark.parametrize("name", mocap.SHIPPED_TAKES)
def test_shipped_takes_stand_on_the_floor(name):
    motion = mocap.read_motion(mocap.shipped(name)).slice(0, None, 10)
    z = mocap.forward_kinematics(motion).positions[..., 2]
    extent = z.max(axis=1) - z.min(axis=1)
    # standing height: the body's vertical extent at the 90th percentile of frames
    assert 1.4 <= np.percentile(extent, 90) <= 1.9
    # feet near the floor: the lowest joint (a toe) is within a few cm of z = 0 in the frames
    # where a foot is down, and never far below the floor (measured: 1-4 cm; 5 cm in salsa)
    lowest = z.min(axis=1)
    assert np.percentile(np.abs(lowest), 10) < 0.04
    assert np.median(np.abs(lowest)) < 0.06
    assert np.all(lowest > -0.05)


def test_cmu_frame_rates():
    assert mocap.cmu_fps("05_02.amc") == 120.0
    assert mocap.cmu_fps("60_04.amc") == 60.0 and mocap.cmu_fps("61_05.amc") == 60.0
    assert mocap.cmu_fps("poses.amc") == 120.0
    assert mocap.read_motion(mocap.shipped("61_05.amc")).fps == 60.0
    assert mocap.read_motion(mocap.shipped("61_05.amc"), fps=120.0).fps == 120.0


def test_amc_write_read_round_trip(take, tmp_path):
    part = take.slice(0, 200)
    mocap.write_asf(part.skeleton, tmp_path / "s.asf")
    mocap.write_amc(part, tmp_path / "s_01.amc")
    back = mocap.read_motion(tmp_path / "s_01.amc", skeleton=tmp_path / "s.asf", fps=part.fps)
    assert back.skeleton.names == part.skeleton.names
    assert back.skeleton.channels == part.skeleton.channels
    np.testing.assert_allclose(back.values, part.values, atol=TEXT_ROUND_TRIP_ATOL, rtol=0)
    np.testing.assert_allclose(mocap.forward_kinematics(back).positions,
                               mocap.forward_kinematics(part).positions, atol=1e-6)
    # the CMU-named ASF beside an AMC is found without skeleton=
    assert mocap.read_motion(tmp_path / "s_01.amc").n_frames == 200


def test_asf_write_read_round_trip(take, tmp_path):
    sk = take.skeleton
    back = mocap.read_asf(mocap.write_asf(sk, tmp_path / "05.asf"))
    assert back.names == sk.names and back.parents == sk.parents
    assert back.metres_per_unit == pytest.approx(sk.metres_per_unit, rel=1e-9)
    for a, b in zip(sk.bones, back.bones, strict=True):
        assert (a.dofs, a.rotation_order, a.axis_order) == (b.dofs, b.rotation_order, b.axis_order)
        np.testing.assert_allclose(b.vector, a.vector, atol=1e-6)
        np.testing.assert_allclose(b.axis, a.axis, atol=1e-6)
        assert np.allclose(b.limits, a.limits) if a.limits else not b.limits


def test_capture_folder_skeleton_name(take, tmp_path):
    # a capture folder holds poses.amc + skeleton.asf
    mocap.write_asf(take.skeleton, tmp_path / "skeleton.asf")
    mocap.write_amc(take.slice(0, 4), tmp_path / "poses.amc")
    assert mocap.read_motion(tmp_path / "poses.amc", fps=30.0).n_frames == 4


def test_motion_slicing(take):
    part = take.frames(10, 20)
    assert part.n_frames == 10 and part.fps == take.fps
    np.testing.assert_array_equal(part.values, take.values[10:20])
    np.testing.assert_array_equal(part.channel("lfemur.rx"),
                                  take.values[10:20, take.skeleton.channel_index("lfemur.rx")])
    assert not part.values.flags.writeable

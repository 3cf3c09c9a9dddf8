"""Bad input: each a one-line ValueError (MocapFormatError) or FileNotFoundError naming the file."""

from __future__ import annotations

import re

import pytest

import mocap
from tests.reference.mocap_cases import TINY_AMC, TINY_ASF, XYZ_BVH


@pytest.fixture()
def folder(tmp_path):
    (tmp_path / "tiny.asf").write_text(TINY_ASF)
    return tmp_path


def _raises(exc, fn, *args, must: tuple[str, ...] = (), **kwargs) -> str:
    with pytest.raises(exc) as info:
        fn(*args, **kwargs)
    message = str(info.value)
    assert "\n" not in message, message
    for word in must:
        assert re.search(word, message), (word, message)
    return message


def test_amc_frame_with_missing_bones(folder):
    path = folder / "tiny_01.amc"
    path.write_text(TINY_AMC.replace("b 0\r\n", ""))  # frame 2 loses bone b
    _raises(mocap.MocapFormatError, mocap.read_amc, path, folder / "tiny.asf",
            must=("tiny_01.amc", "frame 2", "lacks bones b", "truncated"))
    path.write_text(TINY_AMC.replace("b 90\r\n", ""))  # frame 1 of 2 loses bone b
    _raises(mocap.MocapFormatError, mocap.read_amc, path, folder / "tiny.asf",
            must=("tiny_01.amc", "frame 1", "lacks bones b", "every frame must list"))


def test_truncated_amc(tmp_path):
    text = mocap.shipped("05_02.amc").read_bytes()
    start = text.index(b"\r\n3\r\n")
    path = tmp_path / "05_02.amc"
    path.write_bytes(text[: start + 40])  # stops inside frame 3, mid-line
    _raises(mocap.MocapFormatError, mocap.read_amc, path, mocap.shipped("05.asf"),
            must=("05_02.amc", "frame 3", "line 65", "truncated"))
    path.write_bytes(text[: text.index(b"\r\n", start + 40)])  # ends after a whole line
    _raises(mocap.MocapFormatError, mocap.read_amc, path, mocap.shipped("05.asf"),
            must=("05_02.amc", "frame 3", "lacks bones", "truncated"))


def test_amc_unknown_bone_and_bad_counts(folder):
    path = folder / "tiny_01.amc"
    path.write_text(TINY_AMC.replace("b 90", "tail 90"))
    _raises(mocap.MocapFormatError, mocap.read_amc, path, folder / "tiny.asf",
            must=("tiny_01.amc", "line 7", "unknown bone 'tail'", "--skeleton"))
    path.write_text(TINY_AMC.replace("a 90 0 90", "a 90 0"))
    _raises(mocap.MocapFormatError, mocap.read_amc, path, folder / "tiny.asf",
            must=("tiny_01.amc", "frame 1", "2 values", "declares 3"))
    path.write_text(TINY_AMC.replace("\r\n2\r\n", "\r\n5\r\n"))
    _raises(mocap.MocapFormatError, mocap.read_amc, path, folder / "tiny.asf",
            must=("tiny_01.amc", "frame 5 follows frame 1"))
    path.write_text(":FULLY-SPECIFIED\n:DEGREES\n")
    _raises(mocap.MocapFormatError, mocap.read_amc, path, folder / "tiny.asf",
            must=("tiny_01.amc", "no frames"))


def test_missing_skeleton_and_files(tmp_path):
    amc = tmp_path / "07_01.amc"
    amc.write_text(TINY_AMC)
    _raises(mocap.MocapFormatError, mocap.read_motion, amc,
            must=("07_01.amc", "no skeleton", "07.asf", "skeleton.asf", "--skeleton"))
    _raises(FileNotFoundError, mocap.read_motion, tmp_path / "nothing.amc", must=("nothing.amc",))
    _raises(FileNotFoundError, mocap.read_bvh, tmp_path / "nothing.bvh", must=("nothing.bvh",))
    _raises(FileNotFoundError, mocap.read_amc, amc, tmp_path / "none.asf", must=("none.asf",))
    _raises(mocap.MocapFormatError, mocap.read_motion, tmp_path / "x.c3d", must=("x.c3d", ".amc"))
    _raises(FileNotFoundError, mocap.shipped, "99_01.amc", must=("99_01.amc", "05_02.amc"))


def test_bad_asf(tmp_path):
    path = tmp_path / "bad.asf"
    path.write_text(TINY_ASF.split(":hierarchy")[0])
    _raises(mocap.MocapFormatError, mocap.read_asf, path, must=("bad.asf", "hierarchy"))
    path.write_text(TINY_ASF.replace("    a b", "    a c"))
    _raises(mocap.MocapFormatError, mocap.read_asf, path, must=("bad.asf", "unknown bone 'c'"))
    path.write_text(TINY_ASF.replace("dof rx\r\n", "dof rx l\r\n"))
    _raises(mocap.MocapFormatError, mocap.read_asf, path, must=("bad.asf", "line", "'l'"))
    path.write_text(TINY_AMC)  # an AMC passed as the skeleton
    _raises(mocap.MocapFormatError, mocap.read_asf, path, must=("bad.asf", "ASF"))


def test_bvh_unknown_channel(tmp_path):
    path = tmp_path / "odd.bvh"
    path.write_text(XYZ_BVH.replace("Zrotation Xrotation", "Zrotation Wrotation"))
    _raises(mocap.MocapFormatError, mocap.read_bvh, path,
            must=("odd.bvh", "line 9", "Chest", "unknown channel 'Wrotation'", "Xposition"))


def test_truncated_bvh(tmp_path):
    path = tmp_path / "cut.bvh"
    path.write_text(XYZ_BVH.replace("Frames: 1", "Frames: 3"))
    _raises(mocap.MocapFormatError, mocap.read_bvh, path,
            must=("cut.bvh", "1 of the 3 frames", "truncated"))
    path.write_text(XYZ_BVH.replace("100 50 0 90 0 90 90 90 0", "100 50 0 90 0 90 90"))
    _raises(mocap.MocapFormatError, mocap.read_bvh, path,
            must=("cut.bvh", "line 19", "frame 0", "7 values", "9 channels"))
    path.write_text(XYZ_BVH.split("MOTION")[0])
    _raises(mocap.MocapFormatError, mocap.read_bvh, path, must=("cut.bvh", "MOTION"))
    path.write_text("\n".join(XYZ_BVH.splitlines()[:8]) + "\nMOTION\n")
    _raises(mocap.MocapFormatError, mocap.read_bvh, path, must=("cut.bvh", "expected|ends"))


def test_writers_refuse_what_they_cannot_store(tmp_path):
    path = tmp_path / "xyz.bvh"
    path.write_text(XYZ_BVH)
    bvh = mocap.read_bvh(path)  # Chest starts 10 cm from Hips' end: not an Acclaim bone
    _raises(mocap.MocapFormatError, mocap.write_amc, bvh, tmp_path / "x.amc",
            must=("xyz.bvh", "Chest", "to_skeleton"))
    assert not (tmp_path / "x.amc").exists()
    # A missing folder is created (carve.files' policy for every writer).
    assert mocap.write_bvh(bvh, tmp_path / "no" / "x.bvh").is_file()

"""carve/calibration_formats.py: the studio calibration formats against each other, round trips,
bad files, and `volpose calib convert` through the console script."""

from __future__ import annotations

import subprocess
import sys

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from carve.calibration import Calibration, read_calibration
from carve.calibration_formats import (
    calibration_format,
    read_any_calibration,
    read_opencv_calibration,
    read_qca_calibration,
    read_toml_calibration,
    write_any_calibration,
    write_opencv_calibration,
    write_toml_calibration,
)
from carve.cameras import Camera, look_at, project
from tests.strategies import cameras

RIG = "realvideo/pose2sim_balancing"
#: Float64 round trips: TOML and YAML print 16-17 significant digits, and a rotation goes
#: through a Rodrigues vector and back (a few ulps of an O(1) value).
ATOL = 1e-9


def _rig(n: int = 3) -> Calibration:
    cams = []
    for i in range(n):
        a = 2 * np.pi * i / n
        cam = look_at(f"cam_{i:02d}", eye=[3 * np.cos(a), 3 * np.sin(a), 1.6],
                      target=[0, 0, 1], focal=900.0 + 10 * i, width=1088, height=1920)
        cams.append(type(cam)(name=cam.name, K=cam.K, R=cam.R, t=cam.t, width=cam.width,
                              height=cam.height, dist=[-0.05, 0.01, 1e-4, -2e-4, 0.001]))
    return Calibration(tuple(cams), fps=60.0)


def _assert_same(a: Calibration, b: Calibration, *, names: bool = True) -> None:
    assert a.n_views == b.n_views
    for ca, cb in zip(a.cameras, b.cameras, strict=True):
        if names:
            assert ca.name == cb.name
        assert (ca.width, ca.height) == (cb.width, cb.height)
        for field in ("K", "R", "t", "dist"):
            np.testing.assert_allclose(getattr(cb, field), getattr(ca, field), rtol=0,
                                       atol=ATOL * max(1.0, np.abs(getattr(ca, field)).max()),
                                       err_msg=f"{ca.name}: {field}")


@pytest.mark.shared
def test_the_rig_projects_alike_from_toml_and_qca(shared_data):
    """The Pose2Sim TOML and the Qualisys QCA it was made from: the same cameras (named cam_01
    and cam01), projecting world points within a pixel of each other."""
    toml = read_any_calibration(shared_data / RIG / "Calib_qualisys.toml")
    qca = read_any_calibration(shared_data / RIG / "Calib.qca.txt")
    assert toml.names == ("cam_01", "cam_02", "cam_03", "cam_04")
    assert qca.names == ("cam01", "cam02", "cam03", "cam04")
    rng = np.random.default_rng(0)
    points = np.c_[rng.uniform(-1, 1, (4000, 2)), rng.uniform(0, 2, 4000)]  # the capture volume
    for a, b in zip(toml.cameras, qca.cameras, strict=True):
        assert (a.width, a.height) == (b.width, b.height) == (1088, 1920)
        pa, da = project(a, points)
        pb, db = project(b, points)
        seen = (da > 0) & np.all((pa >= 0) & (pa < [a.width, a.height]), axis=1)
        assert seen.sum() > 1000, a.name  # most of the volume is in view
        assert np.abs(pa[seen] - pb[seen]).max() < 1.0, a.name
        # The cameras stand around the person, above the floor (z up, metres).
        centre = -a.R.T @ a.t
        assert 1.0 < centre[2] < 3.0 and 1.5 < np.hypot(*centre[:2]) < 5.0


@pytest.mark.shared
def test_the_rig_round_trips_through_every_written_format(shared_data, tmp_path):
    calib = read_any_calibration(shared_data / RIG / "Calib.qca.txt")
    write_any_calibration(tmp_path / "a.toml", calib)
    write_any_calibration(tmp_path / "cv" / "intri.yml", read_any_calibration(tmp_path / "a.toml"))
    write_any_calibration(tmp_path / "calibration.json", read_any_calibration(tmp_path / "cv"))
    _assert_same(calib, read_calibration(tmp_path / "calibration.json"))


def test_round_trips(tmp_path):
    """json -> TOML -> YAML -> json keeps every camera; the fps survives where stored."""
    calib = _rig()
    write_any_calibration(tmp_path / "calibration.json", calib)
    write_toml_calibration(tmp_path / "rig.toml", read_any_calibration(tmp_path))
    toml = read_toml_calibration(tmp_path / "rig.toml", fps=60.0)
    _assert_same(calib, toml)
    out = write_opencv_calibration(tmp_path / "cv", toml)
    assert out.name == "intri.yml" and (tmp_path / "cv" / "extri.yml").is_file()
    yaml = read_opencv_calibration(tmp_path / "cv" / "extri.yml", fps=60.0)
    _assert_same(calib, yaml)
    assert read_any_calibration(tmp_path / "calibration.json").fps == 60.0
    assert read_any_calibration(tmp_path / "rig.toml").fps == 30.0  # TOML stores none
    assert sorted(p.name for p in (tmp_path / "cv").iterdir()) == ["extri.yml", "intri.yml"]


@settings(max_examples=25, deadline=None)
@given(cam=cameras(), digits=st.sampled_from(["01", "cam_7", "left-2", "cam.1", 'cam "A"']))
def test_toml_and_yaml_round_trip_any_camera(tmp_path_factory, cam, digits):
    tmp = tmp_path_factory.mktemp("rt")
    calib = Calibration((type(cam)(name=digits, K=cam.K, R=cam.R, t=cam.t, width=cam.width,
                                   height=cam.height, dist=cam.dist),))
    write_toml_calibration(tmp / "c.toml", calib)
    _assert_same(calib, read_toml_calibration(tmp / "c.toml"))
    if digits.replace("_", "").replace("-", "").isalnum():
        write_opencv_calibration(tmp / "intri.yml", calib)
        _assert_same(calib, read_opencv_calibration(tmp))
    else:  # OpenCV keys are K_<name>: letters, digits, '_' and '-'
        with pytest.raises(ValueError, match="cannot be OpenCV FileStorage keys"):
            write_opencv_calibration(tmp / "intri.yml", calib)
        assert not (tmp / "intri.yml").exists()


@pytest.mark.parametrize("angle", [0.0, 1e-9, 1.0, np.pi - 1e-7, np.pi])
def test_rotation_vectors_hold_every_angle(tmp_path, angle):
    """TOML stores rotation vectors: a half turn (a camera upside down, or looking straight
    down) must come back to rounding, where the textbook acos of the trace loses half the
    digits (hypothesis found one in CI)."""
    from carve.calibration_formats import _rodrigues, _rodrigues_vector

    for axis in (np.array([1.0, -1.0, 0.0]), np.array([0.3, 0.4, -0.866]), np.eye(3)[2]):
        axis = axis / np.linalg.norm(axis)
        R = _rodrigues(axis * angle)
        np.testing.assert_allclose(R @ R.T, np.eye(3), atol=1e-15)
        np.testing.assert_allclose(_rodrigues(_rodrigues_vector(R)), R, atol=1e-14)
    # A camera looking straight down, turned about its optical axis by `angle`.
    down = np.diag([1.0, -1.0, -1.0])  # x_cam = x, y_cam = -y, z_cam = -z (looks along -z)
    calib = Calibration((Camera(name="down", K=np.diag([500.0, 500.0, 1.0]),
                                R=_rodrigues([0.0, 0.0, angle]) @ down, t=[0.0, 0.0, 3.0],
                                width=640, height=480),))
    write_toml_calibration(tmp_path / "c.toml", calib)
    _assert_same(calib, read_toml_calibration(tmp_path / "c.toml"))


def test_format_by_name(tmp_path):
    assert calibration_format("x/calibration.json") == "json"
    assert calibration_format("Calib.toml") == "toml"
    assert calibration_format("x/intri.yml") == "opencv"
    assert calibration_format("Calib.qca.txt") == calibration_format("c.xml") == "qca"
    with pytest.raises(ValueError, match=r"calib\.txt: unknown calibration format.*\.toml"):
        calibration_format("calib.txt")


_TOML = """[cam_01]
name = "cam_01"
size = [ 640.0, 480.0]
matrix = [ [ 500.0, 0.0, 320.0], [ 0.0, 500.0, 240.0], [ 0.0, 0.0, 1.0]]
distortions = [ 0.0, 0.0, 0.0, 0.0]
rotation = [ 0.1, 0.2, 0.3]
translation = [ 0.0, 0.0, 3.0]
fisheye = false
"""


@pytest.mark.parametrize(("edit", "message"), [
    (("translation = [ 0.0, 0.0, 3.0]", "translation = [ 0.0, nan, 3.0]"),
     r"camera 'cam_01': translation has a non-finite value"),
    (("rotation = [ 0.1, 0.2, 0.3]", "rotation = [ 0.1, 0.2]"),
     r"camera 'cam_01': rotation must hold 3 numbers, got 2"),
    (("size = [ 640.0, 480.0]\n", ""), r"camera 'cam_01': no 'size'"),
    (("fisheye = false", "fisheye = true"), r"camera 'cam_01': fisheye cameras"),
    (("matrix = [ [ 500.0", "matrix = [ [ -500.0"), r"camera 'cam_01'.*focal"),
    (("[cam_01]", "[cam_01"), r"not a readable TOML file"),
])
def test_bad_toml_names_the_file_and_camera(tmp_path, edit, message):
    path = tmp_path / "c.toml"
    path.write_text(_TOML.replace(*edit))
    with pytest.raises(ValueError, match=message) as err:
        read_any_calibration(path)
    assert str(path) in str(err.value) and "\n" not in str(err.value)


def test_bad_qca_and_yaml(tmp_path):
    qca = tmp_path / "c.qca.txt"
    qca.write_text('<calibration><cameras><camera serial="cam9" viewrotation="0">'
                   '<transform r11="1" r12="0" r13="0" r21="0" r22="1" r23="0" r31="0" '
                   'r32="0" r33="1" x="0" y="0" z="inf"/></camera></cameras></calibration>')
    with pytest.raises(ValueError, match=r"camera 'cam9': no <intrinsic>"):
        read_qca_calibration(qca)
    qca.write_text("<calibration><cameras/></calibration>")
    with pytest.raises(ValueError, match="no active <camera>"):
        read_qca_calibration(qca)
    (tmp_path / "cv").mkdir()
    (tmp_path / "cv" / "intri.yml").write_text("%YAML:1.0\nnames: [a]\n")
    with pytest.raises(FileNotFoundError, match="extri.yml side by side"):
        read_any_calibration(tmp_path / "cv")
    with pytest.raises(ValueError, match="two files"):
        write_opencv_calibration(tmp_path / "other.yml", _rig(1))
    with pytest.raises(ValueError, match="cannot write"):
        write_any_calibration(tmp_path / "c.qca", _rig(1))


def test_yaml_without_image_size_warns_and_assumes_it(tmp_path):
    write_opencv_calibration(tmp_path, _rig(1))
    text = (tmp_path / "intri.yml").read_text()
    kept = [line for line in text.splitlines() if not line.startswith(("W_", "H_"))]
    (tmp_path / "intri.yml").write_text("\n".join(kept) + "\n")
    with pytest.warns(UserWarning, match="no W_/H_ image size"):
        calib = read_opencv_calibration(tmp_path)
    cam = calib.cameras[0]
    assert (cam.width, cam.height) == (round(2 * cam.K[0, 2]), round(2 * cam.K[1, 2]))


def _volpose(*argv: str, cwd) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "tracker.cli", *argv], cwd=cwd,
                          capture_output=True, text=True)


def test_cli_calib_convert(tmp_path):
    write_any_calibration(tmp_path / "calibration.json", _rig())
    ok = _volpose("calib", "convert", "calibration.json", "out/rig.toml", "--fps", "50",
                  cwd=tmp_path)
    assert ok.returncode == 0, ok.stderr
    assert "3 cameras (cam_00, cam_01, cam_02)" in ok.stdout
    _assert_same(_rig(), read_any_calibration(tmp_path / "out" / "rig.toml"))
    for argv, message in [
        (("calibration.json", "x.txt"), "OUT: x.txt: unknown calibration format"),
        (("calibration.json", "x.qca"), "does not write Qualisys QCA"),
        (("calibration.json", "x/cams.yml"), "two files"),
        (("missing.toml", "x.json"), "SOURCE missing.toml: no such calibration"),
        (("calibration.json", "y.json", "--fps", "0"), "--fps: must be a positive"),
    ]:
        bad = _volpose("calib", "convert", *argv, cwd=tmp_path)
        assert bad.returncode == 2, (argv, bad.stderr)
        lines = bad.stderr.strip().splitlines()
        assert len(lines) == 1 and message in lines[0], (argv, lines)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["calibration.json", "out"]

"""carve.calibration: calibration.json round trip, P matrices, units, and every error case."""

from __future__ import annotations

import json
import os
from pathlib import Path

import cv2
import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from carve.calibration import Calibration, read_calibration, write_calibration
from carve.cameras import Camera, project
from tests.strategies import cameras

SETTINGS = settings(max_examples=25, deadline=None,
                    suppress_health_check=[HealthCheck.function_scoped_fixture])


def _camera(name="cam0", **kw) -> Camera:
    base = dict(name=name, K=[[1000.0, 0.5, 512.0], [0.0, 990.0, 384.0], [0.0, 0.0, 1.0]],
                R=cv2.Rodrigues(np.array([0.2, -0.4, 0.1]))[0], t=[0.3, -0.2, 3.5],
                width=1024, height=768, dist=[-0.05, 0.01, 0.0, 0.0, 0.0])
    base.update(kw)
    return Camera(**base)


def _entry(cam: Camera) -> dict:
    return {"name": cam.name, "width": cam.width, "height": cam.height, "K": cam.K.tolist(),
            "dist": cam.dist.tolist(), "R": cam.R.tolist(), "t": cam.t.tolist()}


def _write_json(path: Path, data) -> Path:
    path.write_text(json.dumps(data))
    return path


@SETTINGS
@given(st.lists(cameras(), min_size=1, max_size=4), st.floats(1.0, 240.0))
def test_round_trip_is_exact(tmp_path, cams, fps):
    cams = tuple(c.replace(name=f"cam{k}") for k, c in enumerate(cams))
    path = tmp_path / "calibration.json"
    write_calibration(path, Calibration(cams, fps=fps))
    back = read_calibration(path)
    assert back.fps == fps
    assert back.names == tuple(c.name for c in cams)
    for a, b in zip(cams, back.cameras, strict=True):
        for field in ("K", "R", "t", "dist"):
            np.testing.assert_array_equal(getattr(b, field), getattr(a, field))
        assert (b.width, b.height) == (a.width, a.height)
    data = json.loads(path.read_text())
    assert data["units"] == "m" and data["up"] == [0, 0, 1]


def test_reads_the_design_example(tmp_path):
    path = _write_json(tmp_path / "c.json", {
        "units": "m", "up": [0, 0, 1], "fps": 30,
        "cameras": [{"name": "cam0", "width": 1024, "height": 768,
                     "K": [[1000, 0, 512], [0, 1000, 384], [0, 0, 1]],
                     "dist": [0, 0, 0, 0, 0],
                     "R": [[1, 0, 0], [0, 1, 0], [0, 0, 1]], "t": [0, 0, 3]}],
        "comment": "other keys are ignored"})
    calib = read_calibration(path)
    cam = calib.camera("cam0")
    np.testing.assert_allclose(cam.center, [0, 0, -3])
    # (0.1, 0.2, 2) -> x_cam (0.1, 0.2, 5) -> (512 + 1000 * 0.02, 384 + 1000 * 0.04)
    pixels, _ = project(cam, [0.1, 0.2, 2.0])
    np.testing.assert_allclose(pixels, [532.0, 424.0])
    assert calib.fps == 30.0 and calib.n_views == 1
    assert read_calibration(tmp_path / "c.json").names == ("cam0",)


def test_defaults_and_short_dist(tmp_path):
    entry = _entry(_camera())
    entry["dist"] = [0.1, -0.02]
    path = _write_json(tmp_path / "c.json", {"cameras": [entry]})
    calib = read_calibration(path)
    assert calib.fps == 30.0
    np.testing.assert_array_equal(calib.cameras[0].dist, [0.1, -0.02, 0, 0, 0])
    del entry["dist"]
    _write_json(path, {"cameras": [entry]})
    assert not read_calibration(path).cameras[0].has_distortion


def test_reads_a_directory_as_its_calibration_json(tmp_path):
    write_calibration(tmp_path / "calibration.json", Calibration((_camera(),)))
    assert read_calibration(tmp_path).names == ("cam0",)


@pytest.mark.parametrize("scale", [1.0, -2.5, 1e-3])
def test_projection_matrix_is_decomposed(tmp_path, scale):
    cam = _camera(dist=np.zeros(5))
    entry = {"name": "p", "width": 1024, "height": 768, "P": (cam.P * scale).tolist()}
    calib = read_calibration(_write_json(tmp_path / "c.json", {"cameras": [entry]}))
    got = calib.cameras[0]
    np.testing.assert_allclose(got.K, cam.K, rtol=1e-9, atol=1e-9)
    np.testing.assert_allclose(got.R, cam.R, atol=1e-9)
    np.testing.assert_allclose(got.t, cam.t, atol=1e-9)


@pytest.mark.parametrize(("units", "factor"), [("m", 1.0), ("dm", 0.1), ("cm", 0.01),
                                               ("mm", 0.001)])
def test_units_are_converted_to_metres(tmp_path, units, factor):
    cam = _camera()
    entry = _entry(cam)
    entry["t"] = (cam.t / factor).tolist()  # the same camera, translation in `units`
    p_entry = {"name": "p", "width": 1024, "height": 768,
               "P": np.hstack([cam.P[:, :3], cam.P[:, 3:] / factor]).tolist()}
    calib = read_calibration(_write_json(tmp_path / "c.json",
                                         {"units": units, "cameras": [entry, p_entry]}))
    np.testing.assert_allclose(calib.cameras[0].t, cam.t, rtol=1e-12)
    np.testing.assert_allclose(calib.cameras[1].center, cam.center, rtol=1e-9)
    np.testing.assert_allclose(calib.cameras[0].center, cam.center, rtol=1e-12)


def test_rounded_rotation_is_reorthonormalised(tmp_path):
    cam = _camera()
    entry = _entry(cam)
    entry["R"] = np.round(cam.R, 5).tolist()  # as printed by a calibration tool
    got = read_calibration(_write_json(tmp_path / "c.json", {"cameras": [entry]})).cameras[0]
    np.testing.assert_allclose(got.R @ got.R.T, np.eye(3), atol=1e-14)
    np.testing.assert_allclose(got.R, cam.R, atol=1e-5)


def _bad(mutate):
    """A one-camera (cam0) + second camera (cam1) calibration, changed by ``mutate(data)``."""
    def build():
        data = {"units": "m", "fps": 30, "cameras": [_entry(_camera("cam0")),
                                                     _entry(_camera("cam1"))]}
        mutate(data)
        return data
    return build


def _set(camera: int, key, value):
    def mutate(data):
        if value is KeyError:
            del data["cameras"][camera][key]
        else:
            data["cameras"][camera][key] = value
    return mutate


BAD_CASES = {
    "no cameras key": (_bad(lambda d: d.pop("cameras")), None, "missing key 'cameras'"),
    "empty cameras": (_bad(lambda d: d.update(cameras=[])), None, "non-empty"),
    "missing K": (_bad(_set(1, "K", KeyError)), "cam1", r"missing key\(s\) \['K'\]"),
    "missing width": (_bad(_set(1, "width", KeyError)), "cam1", "width"),
    "missing name": (_bad(_set(1, "name", KeyError)), None, r"cameras\[1\] has no 'name'"),
    "bad name": (_bad(_set(0, "name", "a/b")), None, "invalid name"),
    "K shape": (_bad(_set(1, "K", [[1, 0], [0, 1]])), "cam1", r"K has shape \(2, 2\)"),
    "t shape": (_bad(_set(0, "t", [1, 2])), "cam0", r"t has shape \(2,\)"),
    "ragged R": (_bad(_set(0, "R", [[1, 0, 0], [0, 1]])), "cam0", "R is not a numeric"),
    "NaN t": (_bad(_set(1, "t", [0, float("nan"), 3])), "cam1", "non-finite"),
    "inf K": (_bad(_set(1, "K", [[float("inf"), 0, 1], [0, 1, 1], [0, 0, 1]])), "cam1",
              "non-finite"),
    "NaN dist": (_bad(_set(0, "dist", [0, float("nan")])), "cam0", "dist has non-finite"),
    "long dist": (_bad(_set(0, "dist", [0] * 8)), "cam0", "8 coefficients"),
    "NaN P": (_bad(lambda d: d["cameras"].__setitem__(
        1, {"name": "cam1", "width": 10, "height": 10,
            "P": [[1, 0, 0, 0], [0, 1, 0, 0], [0, 0, 1, float("nan")]]})), "cam1", "non-finite"),
    "P shape": (_bad(lambda d: d["cameras"].__setitem__(
        1, {"name": "cam1", "width": 10, "height": 10, "P": np.eye(3).tolist()})), "cam1",
                r"P has shape \(3, 3\)"),
    "singular P": (_bad(lambda d: d["cameras"].__setitem__(
        1, {"name": "cam1", "width": 10, "height": 10, "P": np.ones((3, 4)).tolist()})), "cam1",
                   "singular"),
    "P and K": (_bad(_set(0, "P", np.ones((3, 4)).tolist())), "cam0", "both P and K"),
    "reflection R": (_bad(_set(0, "R", np.diag([1.0, 1.0, -1.0]).tolist())), "cam0",
                     "not a rotation"),
    "scaled R": (_bad(_set(1, "R", (np.eye(3) * 1.1).tolist())), "cam1", "not a rotation"),
    "duplicate names": (_bad(_set(1, "name", "cam0")), "cam0", "duplicate camera name"),
    "zero width": (_bad(_set(1, "width", 0)), "cam1", "positive integer"),
    "fractional height": (_bad(_set(1, "height", 767.5)), "cam1", "positive integer"),
    "infinite width": (_bad(_set(0, "width", float("inf"))), "cam0", "positive integer"),
    "string width": (_bad(_set(0, "width", "1024")), "cam0", "positive integer"),
    "negative focal": (_bad(_set(1, "K", [[-5, 0, 1], [0, 5, 1], [0, 0, 1]])), "cam1",
                       "focal"),
    "units inch": (_bad(lambda d: d.update(units="inch")), None, "unsupported units 'inch'"),
    "y up": (_bad(lambda d: d.update(up=[0, 1, 0])), None, "z up"),
    "negative fps": (_bad(lambda d: d.update(fps=-1)), None, "fps"),
    "string fps": (_bad(lambda d: d.update(fps="30")), None, "fps"),
    "list top level": (lambda: [1, 2], None, "not a JSON object"),
    "camera not object": (_bad(lambda d: d["cameras"].__setitem__(0, [1])), None,
                          r"cameras\[0\] is not an object"),
}


@pytest.mark.parametrize("case", sorted(BAD_CASES))
def test_bad_calibration_names_file_and_camera(tmp_path, case):
    build, camera, match = BAD_CASES[case]
    path = tmp_path / "calibration.json"
    # json.dumps writes NaN/Infinity literals, which json (and our reader) accept.
    path.write_text(json.dumps(build()))
    with pytest.raises(ValueError, match=match) as info:
        read_calibration(path)
    message = str(info.value)
    assert str(path) in message
    assert "\n" not in message
    assert "; " in message  # what is wrong; what to do
    if camera is not None:
        assert f"camera {camera!r}" in message


def test_invalid_json_and_missing_file(tmp_path):
    path = tmp_path / "calibration.json"
    path.write_text('{"cameras": [}')
    with pytest.raises(ValueError, match=r"invalid JSON at line 1") as info:
        read_calibration(path)
    assert str(path) in str(info.value)
    path.write_bytes(b"\xff\xfe\x00garbage")
    with pytest.raises(ValueError, match="UTF-8"):
        read_calibration(path)
    with pytest.raises(FileNotFoundError, match="no such calibration file"):
        read_calibration(tmp_path / "nope.json")


def test_calibration_type_checks():
    cam = _camera()
    with pytest.raises(ValueError, match="duplicate"):
        Calibration((cam, cam))
    with pytest.raises(ValueError, match="at least one"):
        Calibration(())
    with pytest.raises(ValueError, match="fps"):
        Calibration((cam,), fps=0.0)
    with pytest.raises(TypeError):
        Calibration(("cam0",))  # type: ignore[arg-type]
    calib = Calibration([cam, cam.replace(name="b")])  # a list is accepted and stored as a tuple
    assert isinstance(calib.cameras, tuple)
    assert calib.camera("b").name == "b"
    with pytest.raises(KeyError):
        calib.camera("zzz")


def test_write_is_atomic(tmp_path, monkeypatch):
    path = tmp_path / "calibration.json"
    write_calibration(path, Calibration((_camera(),)))
    before = path.read_bytes()

    def failing_replace(src, dst):
        raise OSError("disk full")

    monkeypatch.setattr(os, "replace", failing_replace)
    with pytest.raises(OSError, match="disk full"):
        write_calibration(path, Calibration((_camera("other"),)))
    monkeypatch.undo()
    assert path.read_bytes() == before  # the old file is untouched
    assert sorted(p.name for p in tmp_path.iterdir()) == ["calibration.json"]  # no temp left
    write_calibration(path, Calibration((_camera("other"),)))
    assert read_calibration(path).names == ("other",)
    # Missing parent folders are created (carve.files' policy).
    write_calibration(tmp_path / "missing" / "c.json", Calibration((_camera(),)))
    assert read_calibration(tmp_path / "missing" / "c.json").names == ("cam0",)

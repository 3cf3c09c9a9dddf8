"""carve.capture: capture folder write -> read round trip, atomic writing, and bad input."""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import cv2
import numpy as np
import pytest

from carve.calibration import Calibration, read_calibration
from carve.cameras import look_at
from carve.capture import Capture, CaptureWriter, open_capture

N_FRAMES = 4
WIDTH, HEIGHT = 64, 48


def _cameras(n=3, sizes=None):
    sizes = sizes or [(WIDTH, HEIGHT)] * n
    return tuple(
        look_at(f"cam{k}", eye=[3 * np.cos(2 * np.pi * k / n), 3 * np.sin(2 * np.pi * k / n), 2],
                target=[0, 0, 1], focal=50.0, width=w, height=h)
        for k, (w, h) in enumerate(sizes)
    )


def _masks(rng, n_frames=N_FRAMES, n_views=3, shape=(HEIGHT, WIDTH)):
    return rng.random((n_frames, n_views, *shape)) < 0.3


def _write(out: Path, masks, cams=None, **kw) -> Path:
    cams = cams or _cameras(masks.shape[1])
    with CaptureWriter(out, Calibration(cams, fps=25.0), **kw) as writer:
        for i, m in enumerate(masks):
            writer.write_frame(i, m)
    return out


@pytest.fixture(scope="module")
def written(tmp_path_factory):
    """A small capture (3 cameras 64x48, 4 frames) shared by the read-only tests."""
    rng = np.random.default_rng(7)
    masks = _masks(rng)
    out = _write(tmp_path_factory.mktemp("cap") / "capture", masks)
    return out, masks


def _copy(written, tmp_path) -> tuple[Path, np.ndarray]:
    src, masks = written
    dst = tmp_path / "capture"
    shutil.copytree(src, dst)
    return dst, masks


# --- round trip -------------------------------------------------------------------------------


def test_write_then_read_round_trip(tmp_path, global_random_seed):
    rng = np.random.default_rng(global_random_seed)
    masks = _masks(rng)
    cams = _cameras()
    out = _write(tmp_path / "capture", masks, cams)
    capture = open_capture(out)
    assert isinstance(capture, Capture)
    assert capture.n_frames == N_FRAMES and capture.n_views == 3 and capture.fps == 25.0
    assert capture.root == out
    assert [c.name for c in capture.cameras] == ["cam0", "cam1", "cam2"]
    for a, b in zip(capture.cameras, cams, strict=True):
        np.testing.assert_array_equal(a.K, b.K)
        np.testing.assert_array_equal(a.R, b.R)
    for i in range(N_FRAMES):
        frame = capture.read_frame(i)
        assert frame.dtype == np.bool_ and frame.shape == (3, HEIGHT, WIDTH)
        np.testing.assert_array_equal(frame, masks[i])
    got = list(capture.iter_frames())
    assert [i for i, _ in got] == list(range(N_FRAMES))
    for i, frame in got:
        np.testing.assert_array_equal(frame, masks[i])
    assert not (tmp_path / "capture.partial").exists()
    assert sorted(p.name for p in (out / "silhouettes" / "cam1").iterdir()) == [
        "000000.png", "000001.png", "000002.png", "000003.png"]


@pytest.mark.parametrize(("start", "stop", "prefetch", "expected"), [
    (1, 3, 2, [1, 2]),
    (0, None, 0, [0, 1, 2, 3]),
    (-2, None, 5, [2, 3]),
    (3, 1, 1, []),
])
def test_iter_frames_ranges(written, start, stop, prefetch, expected):
    out, masks = written
    capture = open_capture(out, threads=1)
    got = list(capture.iter_frames(start, stop, prefetch=prefetch))
    assert [i for i, _ in got] == expected
    for i, frame in got:
        np.testing.assert_array_equal(frame, masks[i])


def test_iter_frames_can_stop_early(written):
    capture = open_capture(written[0])
    frames = capture.iter_frames(prefetch=3)
    i, frame = next(frames)
    assert i == 0
    frames.close()  # shuts the pool down without reading the rest
    with pytest.raises(ValueError, match="prefetch"):
        next(capture.iter_frames(prefetch=-1))


def test_png_bytes_are_deterministic(written, tmp_path):
    out, masks = written
    again = _write(tmp_path / "again", masks)
    for png in sorted((out / "silhouettes").rglob("*.png")):
        assert png.read_bytes() == (again / png.relative_to(out)).read_bytes()


def test_cameras_of_different_sizes_are_padded(tmp_path, global_random_seed):
    rng = np.random.default_rng(global_random_seed)
    cams = _cameras(2, sizes=[(64, 48), (40, 56)])
    per_camera = [[rng.random((48, 64)) < 0.5, rng.random((56, 40)) < 0.5] for _ in range(2)]
    out = tmp_path / "capture"
    with CaptureWriter(out, Calibration(cams)) as writer:
        for i, views in enumerate(per_camera):
            writer.write_frame(i, views)
    capture = open_capture(out)
    assert capture.image_shape == (56, 64)
    frame = capture.read_frame(1)
    assert frame.shape == (2, 56, 64)
    np.testing.assert_array_equal(frame[0, :48, :64], per_camera[1][0])
    np.testing.assert_array_equal(frame[1, :56, :40], per_camera[1][1])
    assert not frame[0, 48:].any() and not frame[1, :, 40:].any()
    # A padded (n_views, H, W) array writes back the same images (the padding is dropped).
    again = tmp_path / "again"
    with CaptureWriter(again, Calibration(cams)) as writer:
        writer.write_frame(0, frame)
    np.testing.assert_array_equal(open_capture(again).read_frame(0), frame)


def test_8bit_1bit_and_colour_pngs_threshold_at_127(written, tmp_path):
    out, _ = _copy(written, tmp_path)
    grey = np.tile(np.arange(WIDTH, dtype=np.uint8) * 4, (HEIGHT, 1))  # 0, 4, ..., 252
    grey[:, 0], grey[:, 1] = 127, 128  # the edge: 127 is background, 128 foreground
    folder = out / "silhouettes"
    cv2.imwrite(str(folder / "cam0" / "000000.png"), grey)  # 8-bit grey levels
    cv2.imwrite(str(folder / "cam1" / "000000.png"), cv2.merge([grey, grey, grey]))  # RGB
    bits = (grey > 127).astype(np.uint8) * 255
    cv2.imwrite(str(folder / "cam2" / "000000.png"), bits, [cv2.IMWRITE_PNG_BILEVEL, 1])
    with open(folder / "cam2" / "000000.png", "rb") as f:
        assert f.read(26)[24] == 1  # IHDR bit depth: it really is a 1-bit PNG
    frame = open_capture(out).read_frame(0)
    expected = np.tile(np.arange(WIDTH) * 4 > 127, (HEIGHT, 1))
    expected[:, 0], expected[:, 1] = False, True
    for k in range(3):
        np.testing.assert_array_equal(frame[k], expected)


def test_volume_and_silhouette_paths(written):
    out, _ = written
    capture = open_capture(out)
    assert capture.volume_path(3) == out / "volumes" / "000003.npz"
    assert capture.silhouette_path("cam2", 1) == out / "silhouettes" / "cam2" / "000001.png"
    assert capture.silhouette_path(0, 1) == out / "silhouettes" / "cam0" / "000001.png"
    for bad in (-1, N_FRAMES):
        with pytest.raises(ValueError, match="out of range"):
            capture.volume_path(bad)
        with pytest.raises(ValueError, match="out of range"):
            capture.read_frame(bad)
    with pytest.raises(TypeError):
        capture.read_frame(1.0)  # type: ignore[arg-type]


# --- bad capture folders --------------------------------------------------------------------


def _assert_names(info, path: Path):
    message = str(info.value)
    assert str(path) in message, message
    assert "\n" not in message and "; " in message, message


def test_missing_folder_and_calibration(tmp_path, written):
    with pytest.raises(FileNotFoundError, match="no such capture folder") as info:
        open_capture(tmp_path / "nowhere")
    _assert_names(info, tmp_path / "nowhere")
    out, _ = _copy(written, tmp_path)
    (out / "calibration.json").unlink()
    with pytest.raises(FileNotFoundError, match="not a capture folder") as info:
        open_capture(out)
    _assert_names(info, out / "calibration.json")


def test_missing_camera_folder(tmp_path, written):
    out, _ = _copy(written, tmp_path)
    shutil.rmtree(out / "silhouettes" / "cam1")
    with pytest.raises(FileNotFoundError, match="silhouette folder of camera 'cam1'") as info:
        open_capture(out)
    _assert_names(info, out / "silhouettes" / "cam1")


def test_missing_frame(tmp_path, written):
    out, _ = _copy(written, tmp_path)
    (out / "silhouettes" / "cam2" / "000002.png").unlink()
    with pytest.raises(FileNotFoundError, match="every camera needs every frame") as info:
        open_capture(out)
    _assert_names(info, out / "silhouettes" / "cam2" / "000002.png")


def test_extra_frame_in_one_camera_means_missing_frames_elsewhere(tmp_path, written):
    out, _ = _copy(written, tmp_path)
    shutil.copy(out / "silhouettes" / "cam1" / "000000.png",
                out / "silhouettes" / "cam1" / "000004.png")
    with pytest.raises(FileNotFoundError) as info:
        open_capture(out)
    _assert_names(info, out / "silhouettes" / "cam0" / "000004.png")


def test_gap_in_frame_indices(tmp_path, written):
    out, _ = _copy(written, tmp_path)
    for k in range(3):
        (out / "silhouettes" / f"cam{k}" / "000001.png").unlink()
    with pytest.raises(FileNotFoundError, match="000001.png: missing"):
        open_capture(out)


def test_badly_named_silhouette_and_ignored_files(tmp_path, written):
    out, _ = _copy(written, tmp_path)
    (out / "silhouettes" / "cam0" / "notes.txt").write_text("not an image")
    (out / "silhouettes" / "extra_camera").mkdir()  # folders of cameras not calibrated: ignored
    assert open_capture(out).n_frames == N_FRAMES
    shutil.copy(out / "silhouettes" / "cam0" / "000000.png", out / "silhouettes" / "cam0" / "7.png")
    with pytest.raises(ValueError, match="6 digits") as info:
        open_capture(out)
    _assert_names(info, out / "silhouettes" / "cam0" / "7.png")


def test_no_frames(tmp_path, written):
    out, _ = _copy(written, tmp_path)
    for png in (out / "silhouettes").rglob("*.png"):
        png.unlink()
    with pytest.raises(ValueError, match="no silhouette frames"):
        open_capture(out)


def test_non_finite_calibration(tmp_path, written):
    out, _ = _copy(written, tmp_path)
    data = json.loads((out / "calibration.json").read_text())
    data["cameras"][1]["R"][0][0] = float("nan")
    (out / "calibration.json").write_text(json.dumps(data))
    with pytest.raises(ValueError, match="non-finite") as info:
        open_capture(out)
    _assert_names(info, out / "calibration.json")
    assert "camera 'cam1'" in str(info.value)


@pytest.mark.parametrize("damage", ["garbage", "truncated", "empty"])
def test_corrupt_png(tmp_path, written, damage):
    out, _ = _copy(written, tmp_path)
    png = out / "silhouettes" / "cam1" / "000002.png"
    data = png.read_bytes()
    png.write_bytes({"garbage": b"this is not a PNG file at all",
                     "truncated": data[: len(data) // 2], "empty": b""}[damage])
    capture = open_capture(out)  # layout is fine; the image is checked when read
    capture.read_frame(1)
    with pytest.raises(ValueError, match="unreadable or corrupt PNG") as info:
        capture.read_frame(2)
    _assert_names(info, png)
    with pytest.raises(ValueError, match="corrupt"):
        for _ in capture.iter_frames():
            pass


def test_image_size_disagrees_with_calibration(tmp_path, written):
    out, _ = _copy(written, tmp_path)
    png = out / "silhouettes" / "cam0" / "000003.png"
    cv2.imwrite(str(png), np.zeros((HEIGHT, WIDTH + 1), np.uint8))
    with pytest.raises(ValueError, match=r"image is 65x48 but camera 'cam0' is 64x48") as info:
        open_capture(out).read_frame(3)
    _assert_names(info, png)


def test_image_deleted_after_open(tmp_path, written):
    out, _ = _copy(written, tmp_path)
    capture = open_capture(out)
    png = out / "silhouettes" / "cam0" / "000001.png"
    png.unlink()
    with pytest.raises(FileNotFoundError, match="missing") as info:
        capture.read_frame(1)
    _assert_names(info, png)


# --- the writer -----------------------------------------------------------------------------


def test_failed_write_leaves_no_capture(tmp_path):
    out = tmp_path / "capture"
    masks = _masks(np.random.default_rng(0))
    with pytest.raises(RuntimeError, match="boom"), \
            CaptureWriter(out, Calibration(_cameras())) as writer:
        writer.write_frame(0, masks[0])
        raise RuntimeError("boom")
    assert not out.exists()
    partial = tmp_path / "capture.partial"
    assert partial.is_dir() and not (partial / "calibration.json").exists()
    with pytest.raises(FileNotFoundError, match="a failed write"):
        open_capture(partial)
    _write(out, masks)  # the next run replaces the leftover
    assert not partial.exists() and open_capture(out).n_frames == N_FRAMES


def test_failed_rewrite_keeps_the_old_capture(tmp_path, written):
    out, masks = _copy(written, tmp_path)
    before = {p: p.read_bytes() for p in out.rglob("*") if p.is_file()}
    with pytest.raises(RuntimeError), CaptureWriter(out, Calibration(_cameras())) as writer:
        writer.write_frame(0, ~masks[0])
        raise RuntimeError("crash")
    assert {p: p.read_bytes() for p in out.rglob("*") if p.is_file()} == before


def test_overwrite_replaces_an_existing_capture(tmp_path, written):
    out, masks = _copy(written, tmp_path)
    (out / "volumes").mkdir()
    _write(out, ~masks[:2])
    capture = open_capture(out)
    assert capture.n_frames == 2 and not (out / "volumes").exists()
    np.testing.assert_array_equal(capture.read_frame(1), ~masks[1])
    assert sorted(p.name for p in tmp_path.iterdir()) == ["capture"]  # no leftovers
    with pytest.raises(FileExistsError, match="already exists"):
        _write(out, masks, overwrite=False)


def test_refuses_to_replace_a_folder_that_is_not_a_capture(tmp_path):
    out = tmp_path / "photos"
    out.mkdir()
    (out / "holiday.jpg").write_bytes(b"...")
    with pytest.raises(FileExistsError, match="not a capture folder"):
        _write(out, _masks(np.random.default_rng(0)))
    assert (out / "holiday.jpg").exists()
    file_out = tmp_path / "file"
    file_out.write_text("x")
    with pytest.raises(FileExistsError, match="not a folder"):
        _write(file_out, _masks(np.random.default_rng(0)))
    empty = tmp_path / "empty"
    empty.mkdir()
    assert open_capture(_write(empty, _masks(np.random.default_rng(0)))).n_frames == N_FRAMES


def test_frames_must_be_contiguous_and_written_once(tmp_path):
    masks = _masks(np.random.default_rng(1))
    out = tmp_path / "capture"
    with pytest.raises(ValueError, match="frame 1 was never written"), \
            CaptureWriter(out, Calibration(_cameras())) as writer:
        writer.write_frame(0, masks[0])
        writer.write_frame(2, masks[2])
    assert not out.exists()
    with pytest.raises(ValueError, match="no frames"), CaptureWriter(out, Calibration(_cameras())):
        pass
    with CaptureWriter(out, Calibration(_cameras())) as writer:
        writer.write_frame(1, masks[1])  # any order is fine
        writer.write_frame(0, masks[0])
        with pytest.raises(ValueError, match="written twice"):
            writer.write_frame(0, masks[0])
    assert open_capture(out).n_frames == 2


@pytest.mark.parametrize(("silhouettes", "match"), [
    (np.zeros((2, HEIGHT, WIDTH), bool), r"shape \(2, 48, 64\), expected \(3, 48, 64\)"),
    (np.zeros((3, HEIGHT, WIDTH), np.uint8), "expected bool"),
    ([np.zeros((HEIGHT, WIDTH), bool)] * 2, "2 silhouettes for 3 cameras"),
    ([np.zeros((HEIGHT, WIDTH), bool)] * 2 + [np.zeros((HEIGHT, 3), bool)], r"cam2"),
])
def test_write_frame_rejects_bad_silhouettes(tmp_path, silhouettes, match):
    with pytest.raises(ValueError, match=match), \
            CaptureWriter(tmp_path / "c", Calibration(_cameras())) as writer:
        writer.write_frame(0, silhouettes)
    assert not (tmp_path / "c").exists()


def test_write_frame_checks_index_and_context(tmp_path):
    writer = CaptureWriter(tmp_path / "c", Calibration(_cameras()))
    with pytest.raises(RuntimeError, match="context manager"):
        writer.write_frame(0, np.zeros((3, HEIGHT, WIDTH), bool))
    with pytest.raises(ValueError, match="frame index"), writer:
        writer.write_frame(-1, np.zeros((3, HEIGHT, WIDTH), bool))
    with pytest.raises(TypeError):
        CaptureWriter(tmp_path / "c", _cameras())  # type: ignore[arg-type]


def test_written_calibration_reads_back(written):
    calib = read_calibration(written[0] / "calibration.json")
    assert calib.fps == 25.0 and calib.names == ("cam0", "cam1", "cam2")


# --- ground truth ---------------------------------------------------------------------------


@pytest.fixture(scope="module")
def motion():
    mocap = pytest.importorskip("mocap")
    take = mocap.read_motion(mocap.shipped("05_02.amc"))
    return mocap.resample(take, 25.0).slice(0, N_FRAMES)  # the test capture runs at 25 fps


def _write_with_motion(out: Path, masks, motion) -> Path:
    with CaptureWriter(out, Calibration(_cameras(), fps=25.0)) as writer:
        for i, m in enumerate(masks):
            writer.write_frame(i, m)
        writer.write_ground_truth(motion)
    return out


def test_ground_truth_amc_round_trip(tmp_path, written, motion):
    out = _write_with_motion(tmp_path / "capture", written[1], motion)
    assert (out / "poses.amc").is_file() and (out / "skeleton.asf").is_file()
    assert not (out / "poses.bvh").exists()
    gt = open_capture(out).ground_truth()
    assert gt.n_frames == N_FRAMES and gt.fps == 25.0
    assert gt.skeleton.names == motion.skeleton.names
    np.testing.assert_allclose(gt.values, motion.values, atol=1e-6)  # AMC's printed precision


def test_ground_truth_bvh_round_trip(tmp_path, written, motion):
    import mocap

    mocap.write_bvh(motion, tmp_path / "take.bvh")
    bvh_motion = mocap.read_bvh(tmp_path / "take.bvh")
    out = _write_with_motion(tmp_path / "capture", written[1], bvh_motion)
    assert (out / "poses.bvh").is_file() and not (out / "poses.amc").exists()
    gt = open_capture(out).ground_truth()
    assert gt.n_frames == N_FRAMES and gt.fps == 25.0
    np.testing.assert_allclose(gt.values, bvh_motion.values, atol=1e-6)


def test_ground_truth_absent_and_bad(tmp_path, written, motion):
    out, masks = _copy(written, tmp_path)
    assert open_capture(out).ground_truth() is None
    with pytest.raises(ValueError, match="has 3 frames but 4 frames were written"):
        _write_with_motion(tmp_path / "short", masks, motion.slice(0, 3))
    assert not (tmp_path / "short").exists()
    with pytest.raises(ValueError, match="resample"), \
            CaptureWriter(tmp_path / "x", Calibration(_cameras(), fps=25.0)) as writer:
        writer.write_ground_truth(motion.replace(fps=120.0))
    full = _write_with_motion(tmp_path / "full", masks, motion)
    (full / "skeleton.asf").unlink()
    with pytest.raises(FileNotFoundError, match="needs its skeleton.asf"):
        open_capture(full).ground_truth()
    (full / "poses.bvh").write_text("HIERARCHY\n")
    with pytest.raises(ValueError, match="both poses.amc and poses.bvh"):
        open_capture(full).ground_truth()
    # A ground truth whose frame count differs from the silhouettes' (edited by hand).
    import mocap

    (full / "poses.amc").unlink()
    mocap.write_bvh(motion.slice(0, 2), full / "poses.bvh")
    with pytest.raises(ValueError, match="has 2 frames but the capture has 4") as info:
        open_capture(full).ground_truth()
    _assert_names(info, full / "poses.bvh")


def test_frames_are_aligned_for_the_carving_kernel(written):
    """Decoded frames start on a 64-byte boundary: carving takes them without a copy."""
    from carve._memory import ALIGNMENT

    path, masks = written
    capture = open_capture(path)
    frames = [capture.read_frame(0)] + [f for _, f in capture.iter_frames()]
    for frame in frames:
        assert frame.ctypes.data % ALIGNMENT == 0 and frame.flags.c_contiguous
    np.testing.assert_array_equal(frames[0], frames[1])

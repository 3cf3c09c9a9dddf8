"""carve.video: name matching, probing, frame ranges, offsets and exact frame reading.

Videos are written here with cv2.VideoWriter. This OpenCV build writes FFV1 (lossless) and MJPG
in .avi, and mp4v in .mp4 (not H.264); FFV1 decodes to the exact pixels written, so the reading
tests compare frames for equality.
"""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

from carve.cameras import look_at
from carve.video import (
    CODEC_BLOCK,
    VideoReader,
    match_names,
    normalise_name,
    open_videos,
    probe_video,
    read_frame,
)


def write_video(path: Path, frames, *, fourcc: str = "FFV1", fps: float = 30.0) -> Path:
    """Write ``(n, H, W, 3) uint8`` BGR frames as a video (FFV1 .avi by default: lossless)."""
    frames = list(frames)
    h, w = frames[0].shape[:2]
    writer = cv2.VideoWriter(str(path), cv2.VideoWriter_fourcc(*fourcc), fps, (w, h))
    assert writer.isOpened(), f"cv2 cannot write {fourcc} into {path.suffix}"
    for frame in frames:
        writer.write(np.ascontiguousarray(frame))
    writer.release()
    return path


def coded_frame(i: int, k: int, h: int, w: int) -> np.ndarray:
    """Frame ``i`` of camera ``k``: a pattern that differs for every (i, k)."""
    y, x = np.mgrid[0:h, 0:w]
    image = np.stack([(x + 3 * i) % 256, (y + 5 * k) % 256,
                      np.full((h, w), (40 * k + 7 * i) % 256)], axis=-1)
    return image.astype(np.uint8)


def cameras(names, width=64, height=48):
    return tuple(look_at(name, eye=[3 * np.cos(j), 3 * np.sin(j), 1.5], target=[0, 0, 1],
                         focal=60.0, width=width, height=height)
                 for j, name in enumerate(names))


@pytest.fixture
def rig(tmp_path):
    """Three cameras named cam_00.. and their videos cam00.avi.. (7, 7 and 9 frames)."""
    cams = cameras(["cam_00", "cam_01", "cam_02"])
    folder = tmp_path / "videos"
    folder.mkdir()
    for k, n in enumerate((7, 7, 9)):
        write_video(folder / f"cam{k:02d}.avi", [coded_frame(i, k, 48, 64) for i in range(n)])
    return cams, folder


# --- names -----------------------------------------------------------------------------------


def test_normalise_name_examples():
    assert normalise_name("cam_01") == normalise_name("cam01") == normalise_name("CAM-1") == "cam1"
    assert normalise_name("cam_00") == "cam0"
    assert normalise_name("Left Cam 010b") == "leftcam10b"


_names = st.text(alphabet="abcXYZ019_- ", min_size=1, max_size=12)


@given(_names)
def test_normalise_name_is_idempotent_and_ignores_case_and_separators(name):
    key = normalise_name(name)
    assert normalise_name(key) == key
    assert normalise_name(name.upper()) == key
    assert normalise_name("_".join(name)) == key  # separators between any characters


@given(st.integers(0, 10**6), st.integers(0, 3))
def test_normalise_name_drops_leading_zeros(number, zeros):
    assert normalise_name(f"cam{'0' * zeros}{number}") == f"cam{number}"


def test_match_names_exact_first_then_normalised(tmp_path):
    files = [tmp_path / n for n in ("cam01.mp4", "cam1.mp4", "cam02.avi", "side.mov")]
    # "cam01" and "cam1" both normalise to cam1: the exact stem decides for cam01.
    mapping = match_names(["cam01", "cam_02", "Side"], files)
    assert {k: v.name for k, v in mapping.items()} == {
        "cam01": "cam01.mp4", "cam_02": "cam02.avi", "Side": "side.mov"}
    with pytest.raises(ValueError, match=r"camera cam_01: 2 videos match it \(cam01.mp4, cam1.mp4"):
        match_names(["cam_01"], files)


def test_match_names_missing_camera_lists_the_files(tmp_path):
    files = [tmp_path / "cam01.mp4", tmp_path / "cam02.mp4"]
    with pytest.raises(ValueError, match=r"camera cam_03: no video .*found: cam01.mp4, cam02.mp4"):
        match_names(["cam_01", "cam_03"], files)


def test_match_names_one_file_for_two_cameras_is_refused(tmp_path):
    with pytest.raises(ValueError, match="matches cameras cam_1 and cam01"):
        match_names(["cam_1", "cam01"], [tmp_path / "cam1.mp4"])


# --- probing and reading ---------------------------------------------------------------------


def test_probe_counts_frames_and_size(rig):
    _, folder = rig
    info = probe_video(folder / "cam02.avi", "cam_02")
    assert (info.n_frames, info.width, info.height, info.fps) == (9, 64, 48, 30.0)


def test_not_a_video_is_refused(rig, tmp_path):
    cams, folder = rig
    (folder / "cam01.avi").write_bytes(b"not a video at all")
    with pytest.raises(ValueError, match=r"cam01.avi: not a video cv2 can read .*camera cam_01"):
        open_videos(folder, cams)


def test_reader_gives_the_frames_written_with_offsets(rig):
    cams, folder = rig
    videos = open_videos(folder, cams, offsets={"cam02": 2})  # a normalised name works too
    assert videos.offsets == (0, 0, 2)
    assert videos.usable == (7, 7, 7)
    a, b = videos.frame_range()
    assert (a, b) == (0, 7)
    seen = []
    with VideoReader(videos, (2, 6)) as reader:
        for i, frames in reader:
            seen.append(i)
            for k, frame in enumerate(frames):
                np.testing.assert_array_equal(frame, coded_frame(i + (2 if k == 2 else 0), k,
                                                                 48, 64))
    assert seen == [2, 3, 4, 5]
    np.testing.assert_array_equal(read_frame(videos, 6)[2], coded_frame(8, 2, 48, 64))


def test_different_lengths_need_a_range_inside_every_video(rig):
    cams, folder = rig
    videos = open_videos(folder, cams)
    with pytest.raises(ValueError, match=r"differ in length \(cam_00 7 frames, cam_01 7 frames, "
                                         r"cam_02 9 frames\).*B <= 7"):
        videos.frame_range()
    assert videos.frame_range((1, 7)) == (1, 7)
    with pytest.raises(ValueError, match=r"--frames 0:8 is out of range: camera cam_00 "
                                         r"\(cam00.avi\) has 7 frames; give A:B with B <= 7"):
        videos.frame_range((0, 8))
    shifted = open_videos(folder, cams, offsets={"cam_00": 3})
    with pytest.raises(ValueError, match="camera cam_00 .* has 7 frames and offset 3"):
        shifted.frame_range((0, 5))


def test_bad_offsets_are_refused(rig):
    cams, folder = rig
    with pytest.raises(ValueError, match="no camera 'cam9' in the calibration"):
        open_videos(folder, cams, offsets={"cam9": 1})
    with pytest.raises(ValueError, match="a whole number of frames >= 0"):
        open_videos(folder, cams, offsets={"cam_00": -1})


def test_frame_size_must_be_the_cameras(rig):
    _, folder = rig
    # A codec's cropped size (up to CODEC_BLOCK - 1 pixels smaller) is the same camera.
    cropped = cameras(["cam_00", "cam_01", "cam_02"], width=64 + CODEC_BLOCK - 1, height=48 + 8)
    videos = open_videos(folder, cropped, offsets={"cam_02": 2})
    assert "padded to the calibration's 79x56" in videos.mapping_lines(cropped)[0]
    for width, height in ((48, 64), (64 + CODEC_BLOCK, 48), (63, 48)):
        with pytest.raises(ValueError, match=rf"camera cam_00: cam00.avi is 64x48 pixels but the "
                                             rf"calibration's image is {width}x{height}"):
            open_videos(folder, cameras(["cam_00", "cam_01", "cam_02"], width=width,
                                        height=height))


def test_mp4_and_mjpeg_containers_read(tmp_path):
    cams = cameras(["a", "b"])
    folder = tmp_path / "v"
    folder.mkdir()
    write_video(folder / "a.mp4", [coded_frame(i, 0, 48, 64) for i in range(4)], fourcc="mp4v")
    write_video(folder / "b.avi", [coded_frame(i, 1, 48, 64) for i in range(4)], fourcc="MJPG")
    videos = open_videos(folder, cams)
    assert [v.n_frames for v in videos.videos] == [4, 4]
    frames = read_frame(videos, 3)
    for k, frame in enumerate(frames):  # lossy: nearer to frame 3 than to its neighbours
        error = [np.abs(frame.astype(int) - coded_frame(i, k, 48, 64)).mean() for i in (2, 3)]
        assert error[1] < error[0]

"""``volpose segment`` through the real command (a new process, as tests/test_cli_errors.py):
the camera-to-video mapping on stderr, the capture written, and every bad input refused with
exit code 2, one line naming the file or camera, before any work (nothing created)."""

from __future__ import annotations

import shutil
from pathlib import Path

import numpy as np
import pytest

from carve.capture import open_capture
from carve.segmentation import mediapipe_available
from tests.carve.test_segmentation import composite_take
from tests.carve.test_video import write_video
from tests.test_cli_errors import _last_lines, volpose


@pytest.fixture(scope="module")
def take(tmp_path_factory) -> dict:
    """A 3-frame studio take, 8 cameras 160x120, as FFV1 videos and PNG plates."""
    import mocap
    from studio.synth import synthesize

    root = tmp_path_factory.mktemp("segment")
    synthesize(mocap.shipped("18_15.amc"), root / "truth", frames=(0, 3), width=160,
               height=120, progress=False)
    return composite_take(root / "truth", root, seed=1)


def test_segment_writes_a_capture_and_prints_the_mapping(take, tmp_path):
    out = tmp_path / "new" / "capture"
    result = volpose("segment", str(take["videos"]), "--calibration", str(take["calibration"]),
                     "--out", str(out), "--method", "background", "--background",
                     str(take["plates"]), "--frames", "1:3", "--offsets", "cam0=0",
                     "--preview", str(tmp_path / "p.png"), cwd=tmp_path)
    assert result.returncode == 0, result.stderr
    lines = _last_lines(result.stderr)
    assert "volpose segment: cam0 <- cam0.avi (3 frames, 160x120, 30 fps); plate cam0.png" \
        in lines
    assert sum(" <- " in line for line in lines) == 8
    assert result.stdout.startswith(f"wrote {out}: 2 frames (video frames 1:3) x 8 cameras")
    capture = open_capture(out)
    assert capture.n_frames == 2
    truth = take["capture"]
    for i in range(2):
        t, f = truth.read_frame(1 + i), capture.read_frame(i)
        assert (t & f).sum() / (t | f).sum() > 0.9  # the band bound: tests/carve
    assert (tmp_path / "p.png").is_file()


def _variant(take, tmp_path, change) -> Path:
    folder = tmp_path / "videos"
    shutil.copytree(take["videos"], folder)
    change(folder)
    return folder


def _shorter(folder: Path) -> None:
    write_video(folder / "cam5.avi", [np.zeros((120, 160, 3), np.uint8)] * 2)


def _resized(folder: Path) -> None:
    write_video(folder / "cam2.avi", [np.zeros((120, 120, 3), np.uint8)] * 3)


_PERSON_ONLY = pytest.mark.skipif(mediapipe_available(),
                                  reason="mediapipe is installed here")

CASES = [
    ("no-video", lambda f: (f / "cam3.avi").unlink(), [],
     r"camera cam3: no video for it in .*videos \(found: cam0.avi, cam1.avi, cam2.avi, cam4.avi"),
    ("not-a-video", lambda f: (f / "cam1.avi").write_text("hello"), [],
     r"cam1.avi: not a video cv2 can read"),
    ("lengths", _shorter, [],
     r"videos differ in length \(cam0 3 frames, .*cam5 2 frames.*B <= 2"),
    ("size", _resized, [],
     r"camera cam2: cam2.avi is 120x120 pixels but the calibration's image is 160x120"),
    ("frames", None, ["--frames", "0:9"],
     r"--frames 0:9 is out of range: camera cam0 \(cam0.avi\) has 3 frames; give A:B with B "
     r"<= 3"),
    ("method", None, ["--method", "grabcut"],
     r"--method: unknown method 'grabcut'; choose one of person, background"),
    ("person-plate", None, ["--method", "person", "--background", "PLATES"],
     r"--background: a clean plate is for --method background"),
    ("offsets", None, ["--offsets", "cam9=2"], r"--offsets cam9=2: no camera 'cam9'"),
    pytest.param("no-mediapipe", None, ["--method", "person"],
                 r"--method person: mediapipe is not installed; install the person segmenter "
                 r"with `pip install \"volpose\[segment\]\"`.*or use --method background",
                 marks=_PERSON_ONLY, id="no-mediapipe"),
]


@pytest.mark.parametrize(("case", "change", "extra", "message"), CASES,
                         ids=[c[0] if isinstance(c, tuple) else c.id for c in CASES])
def test_bad_input_is_refused_before_any_work(take, tmp_path, case, change, extra, message):
    import re

    videos = take["videos"] if change is None else _variant(take, tmp_path, change)
    extra = [str(take["plates"]) if a == "PLATES" else a for a in extra]
    if "--method" not in extra:
        extra += ["--method", "background"]
    out = tmp_path / "made" / "capture"
    result = volpose("segment", str(videos), "--calibration", str(take["calibration"]),
                     "--out", str(out), *extra, cwd=tmp_path)
    lines = _last_lines(result.stderr)
    assert result.returncode == 2, result.stderr
    assert len(lines) == 1, lines
    assert lines[0].startswith("volpose segment: error: ")
    assert re.search(message, lines[0]), lines[0]
    assert not (tmp_path / "made").exists()


def test_offsets_syntax_is_a_usage_error(take, tmp_path):
    result = volpose("segment", str(take["videos"]), "--calibration", str(take["calibration"]),
                     "--out", str(tmp_path / "c"), "--offsets", "cam0:2", cwd=tmp_path)
    assert result.returncode == 2
    assert "--offsets: expected CAMERA=N,... with N >= 0 frames to skip, got 'cam0:2'" \
        in result.stderr
    assert list(tmp_path.iterdir()) == []

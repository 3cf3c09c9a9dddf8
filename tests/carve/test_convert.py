"""carve.convert: the INRIA dancer and WD2 converters.

Synthetic look-alikes of both source formats (built here from known cameras) run everywhere; the
real data in ../shared run in the tests marked ``shared``. Reference values for the real data
come from the data sets' READMEs (measured by whoever copied them, not by this code).
"""

from __future__ import annotations

import re
from pathlib import Path

import cv2
import numpy as np
import pytest

from carve.cameras import Camera, look_at, project
from carve.capture import open_capture
from carve.convert import (
    WD2_METRES_PER_UNIT,
    convert_inria_dancer,
    convert_wd2,
    main,
    read_inria_projection,
)

# --- synthetic sources ----------------------------------------------------------------------


def _ring(n: int, radius: float, height: float, target_z: float, size=(96, 72), focal=70.0):
    return [look_at(f"c{k}", eye=[radius * np.cos(2 * np.pi * k / n),
                                  radius * np.sin(2 * np.pi * k / n), height],
                    target=[0.0, 0.0, target_z], focal=focal, width=size[0], height=size[1])
            for k in range(n)]


def _cylinder(radius, bottom, top, centre=(0.0, 0.0), n=90):
    a = np.linspace(0, 2 * np.pi, n, endpoint=False)
    ring = np.column_stack([centre[0] + radius * np.cos(a), centre[1] + radius * np.sin(a)])
    return np.vstack([np.column_stack([ring, np.full(n, bottom)]),
                      np.column_stack([ring, np.full(n, top)])])


# A stick person 1.7 m tall standing on z = 0: two legs and a torso (convex parts).
BODY = (_cylinder(0.06, 0.0, 0.85, (0.0, -0.1)), _cylinder(0.06, 0.0, 0.85, (0.0, 0.1)),
        _cylinder(0.18, 0.8, 1.7))


def _silhouette(cam: Camera, parts=BODY) -> np.ndarray:
    """Union of the convex parts' silhouettes: each the filled convex hull of its projected
    points (exact for a convex solid and a pinhole camera)."""
    mask = np.zeros((cam.height, cam.width), np.uint8)
    for points in parts:
        pixels, depth = project(cam, points)
        assert np.all(depth > 0)
        hull = cv2.convexHull(np.round(pixels * 16).astype(np.int32))
        cv2.fillConvexPoly(mask, hull, 255, lineType=cv2.LINE_8, shift=4)
    return mask


def _fake_inria(root: Path, cams, frame_ids=("00001_0000000001",)) -> Path:
    (root / "calibration").mkdir(parents=True)
    (root / "silhouettes").mkdir()
    for k, cam in enumerate(cams):
        P = cam.P / np.linalg.norm(cam.P[2, :3])  # noqa: N806 - INRIA: unit third row
        text = "  ".join(f"{v:.9f}" for v in P.ravel())
        (root / "calibration" / f"cam{k:02d}.xml").write_text(
            f'<?xml version="1.0" encoding="UTF-8" ?>\n<camera>\n{text}\n</camera>\n')
        for frame in frame_ids:
            mask = _silhouette(cam)
            cv2.imwrite(str(root / "silhouettes" / f"silh_cam{k:02d}_{frame}.pbm"), mask,
                        [cv2.IMWRITE_PXM_BINARY, 1])
    return root


def _fake_wd2(root: Path, cams, metres_per_unit=WD2_METRES_PER_UNIT) -> tuple[Path, np.ndarray]:
    """A WD2-style set: world = camera 0's frame, units of ``metres_per_unit``; returns the
    (4, 4) map of true world points (metres, z up) into the source frame."""
    (root / "wd_segmented").mkdir(parents=True)
    R0, t0 = cams[0].R, cams[0].t  # noqa: N806
    src_from_world = np.eye(4)
    src_from_world[:3, :3] = R0 / metres_per_unit
    src_from_world[:3, 3] = t0 / metres_per_unit
    blocks = []
    for k, cam in enumerate(cams):
        # x_c = R X + t with X = R0 X_w + t0 (scaled): R_src = R R0^T, t_src = (t - R R0^T t0)/s.
        R = cam.R @ R0.T  # noqa: N806
        t = (cam.t - R @ t0) / metres_per_unit
        K = cam.K.copy()  # noqa: N806
        K[0, 1] = -1.25  # a skew, as in the real file
        rows = [f"{k}", *("\t".join(f"{v:.6f}" for v in row) for row in K), "0.0\t0.0",
                *("\t".join(f"{v:.9f}" for v in [*R[i], t[i]]) for i in range(3))]
        blocks.append("\n".join(rows))
        mask = _silhouette(cam.replace(K=K))
        cv2.imwrite(str(root / "wd_segmented" / f"WD2_{k}_00007_segmented.png"),
                    cv2.merge([mask, mask, mask]))
    (root / "calibParamsI.txt").write_text("\n\n".join(blocks) + "\n")
    return root, src_from_world


def test_inria_converter_on_a_synthetic_set(tmp_path):
    cams = _ring(5, 4.0, 2.5, 1.0)
    src = _fake_inria(tmp_path / "src", cams, frame_ids=("b", "a"))
    summary = convert_inria_dancer(src, tmp_path / "out")
    capture = open_capture(tmp_path / "out")
    assert capture.n_frames == 2 and summary.source_frames == ("a", "b")
    assert [c.name for c in capture.cameras] == [f"cam{k:02d}" for k in range(5)]
    for got, cam in zip(capture.cameras, cams, strict=True):
        np.testing.assert_allclose(got.K, cam.K, atol=1e-6)
        np.testing.assert_allclose(got.center, cam.center, atol=1e-6)
        assert got.image_size == cam.image_size and not got.has_distortion
    frame = capture.read_frame(0)
    for k, cam in enumerate(cams):
        np.testing.assert_array_equal(frame[k], _silhouette(cam) > 127)


def test_wd2_converter_recovers_a_z_up_metric_world(tmp_path):
    # Cameras on a tilted-down ring at 1.9 m around a 1.7 m stick person standing on z = 0; the
    # source set is written in camera 0's frame in decimetres, as WD2 is.
    cams = _ring(8, 2.2, 1.9, 0.9)
    src, src_from_world = _fake_wd2(tmp_path / "src", cams)
    summary = convert_wd2(src, tmp_path / "out")
    capture = open_capture(tmp_path / "out")
    assert capture.n_views == 8 and capture.n_frames == 1
    # The recovered world is the true one up to a rotation about z (and a shift in the floor
    # plane that is ~0 here: the ring is centred on the origin).
    world_from_true = summary.world_from_source @ src_from_world
    A = world_from_true[:3, :3]  # noqa: N806
    np.testing.assert_allclose(A @ A.T, np.eye(3), atol=1e-6)  # metres preserved
    np.testing.assert_allclose(A[2], [0, 0, 1], atol=1e-6)  # z up
    np.testing.assert_allclose(world_from_true[:3, 3], 0.0, atol=0.02)  # floor at the soles
    # Camera 0's view direction is the world's +y (horizontally).
    view = capture.cameras[0].R[2]
    np.testing.assert_allclose(view[:2] / np.linalg.norm(view[:2]), [0, 1], atol=1e-6)
    for got, cam in zip(capture.cameras, cams, strict=True):
        np.testing.assert_allclose(got.center[2], cam.center[2], atol=0.03)
        assert got.K[0, 1] == -1.25
    # Pixels do not change: a true world point lands where the source camera put it.
    X = np.array([[0.1, -0.05, 1.2], [0.0, 0.2, 0.3]])  # noqa: N806
    Xw = X @ world_from_true[:3, :3].T + world_from_true[:3, 3]  # noqa: N806
    for got, cam in zip(capture.cameras, cams, strict=True):
        expected, _ = project(cam.replace(K=got.K), X)
        np.testing.assert_allclose(project(got, Xw)[0], expected, atol=1e-4)


def test_converters_report_bad_sources(tmp_path, capsys):
    with pytest.raises(FileNotFoundError, match="calibration"):
        convert_inria_dancer(tmp_path, tmp_path / "out")
    with pytest.raises(FileNotFoundError, match="calibParamsI.txt"):
        convert_wd2(tmp_path, tmp_path / "out")
    src = _fake_inria(tmp_path / "inria", _ring(2, 4.0, 2.5, 1.0))
    (src / "calibration" / "cam01.xml").write_text("<camera> 1 2 3 </camera>")
    with pytest.raises(ValueError, match="holds 3 numbers"):
        convert_inria_dancer(src, tmp_path / "out")
    (src / "calibration" / "cam01.xml").unlink()
    mask_path = next((src / "silhouettes").glob("silh_cam00_*.pbm"))
    mask = cv2.imread(str(mask_path), cv2.IMREAD_GRAYSCALE)
    cv2.imwrite(str(mask_path), 255 - mask, [cv2.IMWRITE_PXM_BINARY, 1])  # inverted polarity
    with pytest.raises(ValueError, match="looks inverted"):
        convert_inria_dancer(src, tmp_path / "out")
    assert not (tmp_path / "out").exists()
    assert main(["inria", str(tmp_path / "nowhere"), str(tmp_path / "out")]) == 2
    err = capsys.readouterr().err
    assert err.startswith("python -m carve.convert: error: ") and err.count("\n") == 1


def test_main_converts(tmp_path, capsys):
    src = _fake_inria(tmp_path / "inria", _ring(3, 4.0, 2.5, 1.0))
    assert main(["inria", str(src), str(tmp_path / "out")]) == 0
    assert "3 cameras, 1 frame(s)" in capsys.readouterr().out
    assert open_capture(tmp_path / "out").n_views == 3


# --- the real data (../shared) ---------------------------------------------------------------

# INRIA README: camera centres (null vectors of P), to 2 decimals.
INRIA_CENTRES = {
    "cam00": (-2.67, -3.80, 1.54), "cam01": (2.22, -4.39, 2.69), "cam02": (3.29, -1.80, 2.96),
    "cam03": (2.97, 3.19, 2.73), "cam04": (0.52, 3.48, 2.61), "cam05": (-1.88, 3.34, 1.61),
    "cam06": (0.05, -0.72, 3.79), "cam07": (-2.42, -1.74, 3.35),
}
README_ROUNDING = 0.005 + 1e-9  # values printed with 2 decimals


@pytest.fixture(scope="module")
def inria(shared_data, tmp_path_factory):
    src = shared_data / "multiview" / "inria_dancer"
    out = tmp_path_factory.mktemp("inria") / "capture"
    convert_inria_dancer(src, out)
    return src, open_capture(out)


@pytest.fixture(scope="module")
def wd2(shared_data, tmp_path_factory):
    src = shared_data / "multiview" / "wd2_20cam"
    out = tmp_path_factory.mktemp("wd2") / "capture"
    summary = convert_wd2(src, out)
    return src, open_capture(out), summary


def _read_pbm_bits(path: Path) -> np.ndarray:
    """Plain decoder of a binary (P4) PBM with comments and blank lines: (h, w) bits, 1 = black."""
    data = path.read_bytes()
    tokens, pos = [], 0
    while len(tokens) < 3:  # magic, width, height
        match = re.compile(rb"\s*(#[^\n]*\n\s*)*(\S+)").match(data, pos)
        tokens.append(match.group(2))
        pos = match.end()
    assert tokens[0] == b"P4"
    width, height = int(tokens[1]), int(tokens[2])
    raster = np.frombuffer(data[pos + 1:], np.uint8)  # one whitespace byte ends the header
    return np.unpackbits(raster.reshape(height, -1), axis=1)[:, :width]


@pytest.mark.shared
def test_inria_dancer_capture(inria):
    src, capture = inria
    assert capture.n_views == 8 and capture.n_frames == 1
    for cam in capture.cameras:
        assert cam.image_size == (780, 582) and not cam.has_distortion
        np.testing.assert_allclose(cam.center, INRIA_CENTRES[cam.name], atol=README_ROUNDING)
        # The decomposed camera reproduces the file's P up to scale.
        P = read_inria_projection(src / "calibration" / f"{cam.name}.xml")  # noqa: N806
        scale = np.linalg.norm(cam.P[2, :3]) / np.linalg.norm(P[2, :3])
        np.testing.assert_allclose(cam.P, P * scale, rtol=1e-9, atol=1e-9 * np.abs(P).max())


@pytest.mark.shared
def test_inria_silhouettes_have_the_dancer_in_the_foreground(inria):
    src, capture = inria
    frame = capture.read_frame(0)
    # README: PBM bit 0 (white) is the dancer; check against a plain decoder, not OpenCV.
    for k, cam in enumerate(capture.cameras):
        bits = _read_pbm_bits(next((src / "silhouettes").glob(f"silh_{cam.name}_*.pbm")))
        np.testing.assert_array_equal(frame[k], bits == 0)
    fractions = frame.mean(axis=(1, 2))
    assert 0.035 < fractions[0] < 0.05  # README: ~4 % (cam00)
    assert np.all((fractions > 0.01) & (fractions < 0.08))


@pytest.mark.shared
def test_inria_readme_hull_points_project_onto_the_dancer(inria):
    _, capture = inria
    cam00 = capture.cameras[0]
    frame = capture.read_frame(0)
    # README: the highest hull point (0.10, -1.24, 1.64) -> pixel (370, 160), the top of the
    # head; the lowest (0.46, -1.20, -0.02) -> (409, 458), at her feet.
    for point, pixel in [((0.10, -1.24, 1.64), (370, 160)), ((0.46, -1.20, -0.02), (409, 458))]:
        uv, depth = project(cam00, np.array(point))
        np.testing.assert_allclose(uv, pixel, atol=1.0)  # README rounds to whole pixels
        assert 2.2 < depth < 6.2  # README: all hull points have w in 2.2-6.2 m
        u, v = np.round(uv).astype(int)
        near = frame[0, v - 3: v + 4, u - 3: u + 4]
        assert near.any(), f"{point} lands more than 3 px from cam00's silhouette"


@pytest.mark.shared
def test_wd2_capture(wd2):
    src, capture, summary = wd2
    assert capture.n_views == 20 and capture.n_frames == 1
    assert [c.name for c in capture.cameras] == [f"cam{k:02d}" for k in range(20)]
    text = (src / "calibParamsI.txt").read_text().split()
    values = np.array(text, float).reshape(20, 24)
    for cam, block in zip(capture.cameras, values, strict=True):
        assert cam.image_size == (1024, 768)
        np.testing.assert_array_equal(cam.K, block[1:10].reshape(3, 3))  # skew kept
        np.testing.assert_array_equal(cam.dist, [block[10], block[11], 0, 0, 0])
    # Pixels are unchanged by the change of world frame: a point in the source frame (camera 0,
    # ~dm) projects, with the file's own numbers and the README's model, where the converted
    # camera projects its image under world_from_source.
    X = np.array([[0.0, 0.9, 23.7], [2.0, -5.0, 20.0], [-3.0, 7.0, 27.0]])  # noqa: N806
    Xw = X @ summary.world_from_source[:3, :3].T + summary.world_from_source[:3, 3]  # noqa: N806
    for cam, block in zip(capture.cameras, values, strict=True):
        rt = block[12:24].reshape(3, 4)
        xc = X @ rt[:, :3].T + rt[:, 3]
        x, y = xc[:, 0] / xc[:, 2], xc[:, 1] / xc[:, 2]
        radial = 1 + block[10] * (x * x + y * y) + block[11] * (x * x + y * y) ** 2
        K = block[1:10].reshape(3, 3)  # noqa: N806
        expected = np.column_stack([K[0, 0] * x * radial + K[0, 1] * y * radial + K[0, 2],
                                    K[1, 1] * y * radial + K[1, 2]])
        # R is re-orthonormalised (the file prints it to 6 decimals): ~1e-6 rad, < 0.05 px.
        np.testing.assert_allclose(project(cam, Xw)[0], expected, atol=0.05)


@pytest.mark.shared
def test_wd2_world_is_metric_z_up_with_the_floor_at_zero(wd2):
    _, capture, summary = wd2
    # README: the person's up is ~(-0.04, -0.91, -0.42) in the source frame.
    up = summary.world_from_source[:3, :3] @ np.array([-0.04, -0.91, -0.42])
    assert np.degrees(np.arccos(up[2] / np.linalg.norm(up))) < 5.0
    centres = np.array([c.center for c in capture.cameras])
    radius = np.linalg.norm(centres[:, :2] - centres[:, :2].mean(axis=0), axis=1)
    assert np.all((radius > 1.8) & (radius < 2.6))  # README: a ring of ~20 units (~2 m)
    assert np.ptp(centres[:, 2]) < 0.2  # one ring: all cameras at about the same height
    # A plain visual hull on a 3 cm grid. README: the carved person is ~16.6 units = 1.66 m
    # tall. The floor is at her soles, so the hull's bottom (the unseen cone under a foot) is a
    # few cm below z = 0, and nothing is carved far below the floor or above ~1.7 m.
    frame = capture.read_frame(0)
    step = 0.03
    axes = [np.arange(-0.8, 0.8, step), np.arange(-0.8, 0.8, step), np.arange(-0.3, 2.2, step)]
    grid = np.stack(np.meshgrid(*axes, indexing="ij"), axis=-1).reshape(-1, 3) + step / 2
    for k, cam in enumerate(capture.cameras):  # keep the points inside every silhouette
        uv, depth = project(cam, grid)
        u, v = np.floor(uv[:, 0] + 0.5), np.floor(uv[:, 1] + 0.5)
        ok = (depth > 0) & (u >= 0) & (u < cam.width) & (v >= 0) & (v < cam.height)
        seen = np.zeros(len(grid), bool)
        seen[ok] = frame[k, v[ok].astype(int), u[ok].astype(int)]
        grid = grid[seen]
    z = grid[:, 2]
    assert -0.08 < z.min() <= 0.0
    assert 1.55 < z.max() - z.min() < 1.75
    assert 1.5 < z.max() < 1.75
    fractions = frame.mean(axis=(1, 2))
    assert np.all((fractions > 0.05) & (fractions < 0.11))  # README: ~6-10 %

"""carve.segmentation: clean-up, background subtraction (with and without a plate), the person
segmenter (when mediapipe is installed), the atomic capture write, and the real take.

The synthetic takes are studio silhouettes (``studio.synth.synthesize``) composited over a
smooth random texture (the clean plate) with the person a texture of another grey range, written
as lossless FFV1 videos. Every pixel of the composite is then plate or person exactly, at least
``_GAP`` grey levels from the other, so the background model classifies each pixel right, and
the only differences left are the clean-up's: an opening and a closing of radius ``r`` change
pixels within ``r`` of the mask's boundary only (an opening keeps every disc of radius ``r``
inside the set, a closing adds only points within ``r`` of it). The tests check exactly that
band, and the IoU it implies.
"""

from __future__ import annotations

import shutil
from pathlib import Path

import cv2
import numpy as np
import pytest

from carve.capture import open_capture
from carve.segmentation import (
    BackgroundModel,
    SegmentationParams,
    StillBackgroundWarning,
    background_from_frames,
    clean_mask,
    foreground_mask,
    largest_components,
    mediapipe_available,
    plan_segmentation,
    run_segmentation,
    segment_videos,
)
from tests.carve.test_video import write_video

#: Grey levels between the plate's range and the person's.
_PLATE, _PERSON = (20, 110), (170, 250)
_GAP = _PERSON[0] - _PLATE[1]


def texture(shape, grey_range, rng, blur):
    """A smooth random BGR texture, ``shape`` (H, W), values spanning ``grey_range``."""
    t = cv2.GaussianBlur(rng.uniform(0, 1, (*shape, 3)).astype(np.float32), (0, 0), blur)
    t = (t - t.min()) / (t.max() - t.min())
    return (grey_range[0] + (grey_range[1] - grey_range[0]) * t).round().astype(np.uint8)


def composite_take(truth: Path, root: Path, seed: int, *, plate_frames: int = 1) -> dict:
    """Videos (and plates) of the capture ``truth``'s silhouettes over textured plates."""
    capture = open_capture(truth)
    rng = np.random.default_rng([seed, 7])
    videos, plates = root / "videos", root / "plates"
    videos.mkdir(parents=True)
    plates.mkdir()
    for k, cam in enumerate(capture.cameras):
        shape = (cam.height, cam.width)
        plate = texture(shape, _PLATE, rng, blur=max(shape) / 40)
        person = texture(shape, _PERSON, rng, blur=max(shape) / 100)
        frames = [np.where(capture.read_frame(i)[k, :cam.height, :cam.width, None], person,
                           plate) for i in range(capture.n_frames)]
        write_video(videos / f"{cam.name}.avi", frames)
        if plate_frames == 1:
            cv2.imwrite(str(plates / f"{cam.name}.png"), plate)
        else:
            write_video(plates / f"{cam.name}.avi", [plate] * plate_frames)
    return {"videos": videos, "plates": plates, "calibration": truth / "calibration.json",
            "capture": capture}


@pytest.fixture(scope="module")
def take(tmp_path_factory):
    """A studio take (6 frames, 8 cameras 320x240) as videos with plates."""
    import mocap
    from studio.synth import synthesize

    root = tmp_path_factory.mktemp("take")
    synthesize(mocap.shipped("18_15.amc"), root / "truth", frames=(0, 6), width=320,
               height=240, progress=False)
    return composite_take(root / "truth", root, seed=42)


def _band(mask: np.ndarray, radius: int) -> np.ndarray:
    """Pixels within ``radius`` (city-block, a superset of the disc) of ``mask``'s boundary."""
    m = mask.astype(np.uint8)
    k = np.ones((2 * radius + 1, 2 * radius + 1), np.uint8)
    return cv2.dilate(m, k).astype(bool) & ~cv2.erode(m, k, borderValue=0).astype(bool)


def _radius(params: SegmentationParams, shape) -> int:
    return max(max(1, round(f * max(shape))) for f in (params.open_fraction,
                                                         params.close_fraction))


def _check_recovered(truth, found, params):
    """``found`` equals ``truth`` outside the clean-up's band; returns the IoUs, each at least
    the bound the band implies."""
    ious = []
    for k in range(truth.shape[0]):
        t, f = truth[k], found[k]
        band = _band(t, _radius(params, t.shape))
        wrong = (t != f) & ~band
        assert not wrong.any(), f"view {k}: {wrong.sum()} pixels wrong outside the band"
        iou = (t & f).sum() / (t | f).sum()
        assert iou >= 1 - band.sum() / (t | band).sum()
        ious.append(iou)
    return ious


# --- clean-up --------------------------------------------------------------------------------


def test_largest_components_keeps_the_big_ones():
    mask = np.zeros((40, 60), bool)
    mask[5:25, 5:25] = True  # 400
    mask[5:15, 40:50] = True  # 100: >= 0.2 x 400, kept
    mask[30:35, 40:45] = True  # 25: dropped
    kept = largest_components(mask, keep_fraction=0.2, max_components=3)
    assert kept.sum() == 500 and not kept[30:35, 40:45].any()
    assert largest_components(mask, keep_fraction=0.2, max_components=1).sum() == 400


def test_clean_mask_changes_only_the_boundary_band(global_random_seed):
    rng = np.random.default_rng(global_random_seed)
    params = SegmentationParams(keep_fraction=1e-9, max_components=10**6)
    shape = (240, 320)
    mask = np.zeros(shape, bool)
    yy, xx = np.mgrid[0:shape[0], 0:shape[1]]
    for _ in range(6):  # overlapping ellipses, some touching the border
        cy, cx = rng.uniform(0, shape[0]), rng.uniform(0, shape[1])
        ay, ax = rng.uniform(5, 60, size=2)
        mask |= ((yy - cy) / ay) ** 2 + ((xx - cx) / ax) ** 2 <= 1
    mask &= rng.uniform(size=shape) > 0.002  # specks of background inside
    cleaned = clean_mask(mask, params)
    changed = cleaned != mask
    assert changed.any()  # the specks are filled
    assert not (changed & ~_band(mask, _radius(params, shape))).any()


def test_shadows_are_background():
    rng = np.random.default_rng(0)
    plate = texture((60, 80), (80, 200), rng, blur=4)
    model = background_from_frames([plate])
    frame = plate.copy()
    frame[10:30, 10:30] = (plate[10:30, 10:30] * 0.7).astype(np.uint8)  # a shadow
    frame[30:50, 40:60] = (plate[30:50, 40:60] * [0.7, 0.7, 0.2]).astype(np.uint8)  # not grey
    fg = foreground_mask(frame, model)
    assert not fg[10:30, 10:30].any()
    assert fg[30:50, 40:60].all()
    no_suppression = SegmentationParams(shadow_colour=0.0)
    assert foreground_mask(frame, model, no_suppression)[10:30, 10:30].all()


def test_background_model_spread_is_robust():
    rng = np.random.default_rng(1)
    frames = rng.normal(100, 10, (41, 8, 8, 3)).clip(0, 255).astype(np.uint8)
    frames[:5] = 255  # a few frames with something passing: the median ignores them
    model = background_from_frames(frames)
    assert isinstance(model, BackgroundModel)
    assert np.abs(model.mean - 100).max() < 10
    assert 5 <= model.sigma.mean() < 15  # 1.4826 MAD of N(100, 10) is about 10


# --- background method on studio takes -------------------------------------------------------


@pytest.mark.parametrize("plate_frames", [1, 5])
def test_background_with_a_plate_recovers_the_silhouettes(take, tmp_path, plate_frames):
    if plate_frames > 1:  # a plate video instead of an image
        root = tmp_path / "video-plates"
        take = composite_take(take["calibration"].parent, root, seed=42,
                              plate_frames=plate_frames)
    out = tmp_path / "capture"
    summary = segment_videos(take["videos"], take["calibration"], out, method="background",
                             background=take["plates"], progress=False,
                             preview=tmp_path / "preview.png")
    assert summary.n_frames == 6 and summary.empty == 0
    found = open_capture(out)
    truth = take["capture"]
    assert [c.name for c in found.cameras] == [c.name for c in truth.cameras]
    for a, b in zip(found.cameras, truth.cameras, strict=True):
        np.testing.assert_array_equal(a.K, b.K)
        np.testing.assert_array_equal(a.R, b.R)
    for i in range(truth.n_frames):
        ious = _check_recovered(truth.read_frame(i), found.read_frame(i), SegmentationParams())
        assert min(ious) > 0.95
    preview = cv2.imread(str(tmp_path / "preview.png"))
    assert preview.shape[0] == 480 and preview.shape[1] == 8 * 640


def test_background_without_a_plate_warns_and_learns_the_take(tmp_path):
    """A disc crossing the image: each pixel is covered in at most 2 of the 9 frames, so the
    take's median is the plate and the disc is recovered within the band."""
    from carve.calibration import Calibration
    from carve.cameras import look_at

    h, w, n = 120, 320, 9
    cams = (look_at("cam0", eye=[3, 0, 1.5], target=[0, 0, 1], focal=60.0, width=w, height=h),)
    rng = np.random.default_rng(3)
    plate, person = texture((h, w), _PLATE, rng, 8), texture((h, w), _PERSON, rng, 3)
    yy, xx = np.mgrid[0:h, 0:w]
    truth = np.stack([(yy - 60) ** 2 + (xx - 20 - 35 * i) ** 2 <= 18**2 for i in range(n)])
    (tmp_path / "v").mkdir()
    write_video(tmp_path / "v" / "cam0.avi", [np.where(m[..., None], person, plate)
                                             for m in truth])
    with pytest.warns(StillBackgroundWarning, match="still become background"):
        summary = segment_videos(tmp_path / "v", Calibration(cams), tmp_path / "cap",
                                 method="background", progress=False)
    assert summary.method == "background"
    found = open_capture(tmp_path / "cap")
    for i in range(n):
        _check_recovered(truth[i][None], found.read_frame(i), SegmentationParams())


def test_a_failure_mid_way_leaves_no_capture(take, tmp_path, monkeypatch):
    import carve.segmentation as segmentation

    calls = []

    def failing(self, view, frame):
        calls.append(view)
        if len(calls) > 8 * 3:  # frame 3
            raise RuntimeError("disk on fire")
        return np.zeros(frame.shape[:2], bool)

    monkeypatch.setattr(segmentation.BackgroundSegmenter, "segment", failing)
    out = tmp_path / "capture"
    with pytest.raises(RuntimeError, match="disk on fire"):
        segment_videos(take["videos"], take["calibration"], out, method="background",
                       background=take["plates"], progress=False)
    assert not out.exists()
    partial = out.with_name("capture.partial")
    assert not (partial / "calibration.json").exists()  # never opens as a capture


def test_frames_and_offsets_pick_the_video_frames(take, tmp_path):
    """Camera cam0 started 2 frames early: --offsets cam0=2 lines it up with the others."""
    root = tmp_path / "late"
    shutil.copytree(take["videos"], root)
    capture = take["capture"]
    cam = capture.cameras[0]
    cap = cv2.VideoCapture(str(root / f"{cam.name}.avi"))
    frames = [cap.read()[1] for _ in range(capture.n_frames)]
    cap.release()
    write_video(root / f"{cam.name}.avi", [frames[0], frames[0], *frames])  # 2 early frames
    with pytest.raises(ValueError, match="differ in length"):
        plan_segmentation(root, take["calibration"], method="background")
    plan = plan_segmentation(root, take["calibration"], method="background",
                             background=take["plates"], offsets={cam.name: 2}, frames=(1, 5))
    assert plan.frames == (1, 5)
    run_segmentation(plan, tmp_path / "cap", progress=False)
    found = open_capture(tmp_path / "cap")
    assert found.n_frames == 4
    for i in range(4):  # capture frame i is take frame 1 + i in every camera
        _check_recovered(capture.read_frame(1 + i), found.read_frame(i), SegmentationParams())


def test_method_choices_are_checked_before_any_work(take, tmp_path):
    with pytest.raises(ValueError, match="--method: unknown method 'grabcut'"):
        plan_segmentation(take["videos"], take["calibration"], method="grabcut")
    with pytest.raises(ValueError, match="--background: a clean plate is for --method "
                                         "background"):
        plan_segmentation(take["videos"], take["calibration"], method="person",
                          background=take["plates"])
    plan = plan_segmentation(take["videos"], take["calibration"], background=take["plates"])
    assert plan.method == "background"  # a plate implies the background method
    plan = plan_segmentation(take["videos"], take["calibration"])
    assert plan.method == ("person" if mediapipe_available() else "background")
    assert bool(plan.notes) != mediapipe_available()
    assert list(tmp_path.iterdir()) == []


# --- the real take (../shared) ---------------------------------------------------------------


def _components(occupancy: np.ndarray) -> np.ndarray:
    """Sizes of the 26-connected components of a voxel grid, largest first."""
    from scipy import ndimage

    labels, n = ndimage.label(occupancy, structure=np.ones((3, 3, 3)))
    return np.sort(np.bincount(labels.ravel())[1:])[::-1]


def _coverage(grid, cam, silhouette) -> float:
    """Fraction of ``silhouette`` covered by the hull's voxels, each splatted as the square of
    pixels its cube spans in the view (as tests/carve/test_hull_real.py does)."""
    from carve.hull import voxel_pixels

    pts = grid.points()
    corners = pts[:, None, :] + 0.5 * grid.voxel * np.array(
        [[sx, sy, sz] for sx in (-1, 1) for sy in (-1, 1) for sz in (-1, 1)])
    rows, cols, _ = voxel_pixels(cam, corners.reshape(-1, 3))
    rows, cols = rows.reshape(-1, 8), cols.reshape(-1, 8)
    covered = np.zeros((cam.height, cam.width), bool)
    for r0, r1, c0, c1 in zip(rows.min(1), rows.max(1), cols.min(1), cols.max(1), strict=True):
        covered[r0:r1 + 1, c0:c1 + 1] = True
    sil = silhouette[:cam.height, :cam.width]
    return float((covered & sil).sum() / sil.sum())


def check_one_standing_body(capture_path: Path) -> list[float]:
    """Every frame's hull (default carving; every camera of the 4-camera rig must see a voxel)
    is one body 1.5-1.95 m tall standing near z = 0, re-projecting onto >= 90 % of each
    silhouette. Returns the heights."""
    from carve.hull import CarvingParams, build_tables, carve

    capture = open_capture(capture_path)
    # min_views = every camera: with the default 2, the box's corners that only two of the
    # four cameras see keep the intersection of two silhouette cones, a ghost at the box edge.
    tables = build_tables(capture.cameras, params=CarvingParams(min_views=len(capture.cameras)))
    heights = []
    for i in range(capture.n_frames):
        silhouettes = capture.read_frame(i)
        grid = carve(silhouettes, tables)
        sizes = _components(grid.occupancy)
        assert sizes[0] >= 0.95 * sizes.sum(), f"frame {i}: components {sizes[:5]}"
        pts = grid.points()
        z_low, z_high = pts[:, 2].min() - grid.voxel / 2, pts[:, 2].max() + grid.voxel / 2
        assert -0.05 <= z_low <= 0.15, f"frame {i}: lowest voxel at {z_low:.2f} m"
        assert 1.5 <= z_high - z_low <= 1.95, f"frame {i}: {z_high - z_low:.2f} m tall"
        heights.append(z_high - z_low)
        for view, cam in enumerate(capture.cameras):
            assert _coverage(grid, cam, silhouettes[view]) >= 0.9, (i, cam.name)
    return heights


REAL = "realvideo/pose2sim_balancing"


@pytest.mark.shared
@pytest.mark.slow
def test_real_take_person_hulls_are_one_standing_body(shared_data, tmp_path):
    if not mediapipe_available():
        pytest.skip('mediapipe is not installed (pip install "volpose[segment]")')
    take = shared_data / REAL
    out = tmp_path / "capture"
    plan = plan_segmentation(take / "videos", take / "Calib_qualisys.toml", method="person",
                             frames=(0, 4))
    assert [line.split(" <- ")[0] for line in plan.mapping_lines()] == [
        "cam_01", "cam_02", "cam_03", "cam_04"]
    assert plan.calibration.fps == 60.0
    summary = run_segmentation(plan, out, progress=False)
    assert summary.empty == 0
    check_one_standing_body(out)


@pytest.mark.shared
@pytest.mark.slow
def test_real_rig_background_hulls_are_one_standing_body(shared_data, tmp_path):
    """``synth --calibration`` through the real rig, composited over rendered plates, then
    segmented with the background method: the same checks as the real take's."""
    import mocap
    from studio.synth import synthesize

    calib = shared_data / REAL / "Calib_qualisys.toml"
    synthesize(mocap.shipped("18_15.amc"), tmp_path / "truth", frames=(0, 3), calibration=calib,
               progress=False)
    take = composite_take(tmp_path / "truth", tmp_path, seed=5)
    out = tmp_path / "capture"
    segment_videos(take["videos"], calib, out, method="background", background=take["plates"],
                   progress=False)
    found, truth = open_capture(out), take["capture"]
    for i in range(truth.n_frames):
        _check_recovered(truth.read_frame(i), found.read_frame(i), SegmentationParams())
    check_one_standing_body(out)

"""track_capture's pipeline: carving frame t + 1 on a second thread changes no estimate.

A small rig (4 cameras, 160 x 120) films the analytic body of tests/reference/carve_ref with a
blank frame in the middle; the toy model of tests/tracker/test_volume_model tracks it. The
pipelined loop must give the same estimates as the sequential one, bit for bit, keep the
timing keys, never read more than its depth ahead of the tracker, and hand a carving error to
the caller with the thread stopped.
"""

from __future__ import annotations

import threading
from dataclasses import replace

import numpy as np
import pytest

from descriptor.sequence import PIPELINE_DEPTH
from tests.reference.carve_ref import body_blobs, camera_ring, ellipsoid_silhouettes
from tests.tracker.test_volume_model import PARAMS, toy_model
from tracker.live import track_capture
from tracker.tracking import VolumeTracker

N_FRAMES = 7
BLANK = 3
BOX = (-0.6, -0.6, 0.0, 0.6, 0.6, 1.9)
OLD_KEYS = {"compile_s", "threads", "frames", "end_to_end_fps"} | {
    f"{s}_{u}" for s in ("read", "carve", "describe", "track") for u in ("ms", "fps")}
ESTIMATE_FIELDS = ("angles", "heading", "root_position", "has_estimate", "confidence", "latent")


class MemoryCapture:
    """Frames held in memory (the live source); counts the frames handed out so far."""

    def __init__(self, cameras, frames, fail_at: int | None = None) -> None:
        self.cameras, self.frames, self.fail_at = tuple(cameras), frames, fail_at
        self.n_frames = len(frames)
        self.pulled = 0

    def iter_frames(self):
        for i, frame in enumerate(self.frames):
            if i == self.fail_at:
                raise ValueError(f"frame {i}: corrupt silhouette")
            self.pulled += 1
            yield i, frame


class CountingTracker:
    """A VolumeTracker that records how far ahead the frames were read at each step."""

    def __init__(self, tracker: VolumeTracker, capture: MemoryCapture) -> None:
        self._tracker, self._capture = tracker, capture
        self.model = tracker.model
        self.ahead: list[int] = []

    def __getattr__(self, name):
        return getattr(self._tracker, name)

    def step(self, state, observation, valid, key):
        self.ahead.append(self._capture.pulled - len(self.ahead) - 1)
        return self._tracker.step(state, observation, valid, key)


@pytest.fixture(scope="module")
def scene():
    cams = camera_ring(4, width=160, height=120, focal=150.0)
    phases = np.linspace(0.0, 1.5, N_FRAMES)
    frames = [ellipsoid_silhouettes(cams, body_blobs(p, heading=0.3 * p)) for p in phases]
    frames[BLANK] = np.zeros_like(frames[0])  # nobody in view: a frame without an estimate
    model = toy_model()
    meta = {**model.metadata, "descriptor": {**model.metadata["descriptor"], "voxel": 0.05}}
    return cams, frames, VolumeTracker(replace(model, metadata=meta), PARAMS)


def test_pipelined_equals_sequential(scene):
    cams, frames, tracker = scene
    runs = {p: track_capture(tracker, MemoryCapture(cams, frames), seed=3, box=BOX,
                             progress=False, pipeline=p) for p in (False, True)}
    seq, pipe = runs[False], runs[True]
    for name in ESTIMATE_FIELDS:
        np.testing.assert_array_equal(getattr(pipe.estimates, name),
                                      getattr(seq.estimates, name), err_msg=name)
    np.testing.assert_array_equal(pipe.reinitialised, seq.reinitialised)
    assert not seq.estimates.has_estimate[BLANK] and seq.estimates.has_estimate.sum() > 1
    for r, p in ((seq, False), (pipe, True)):
        t = r.timings
        assert OLD_KEYS <= set(t) and t["frames"] == N_FRAMES and t["pipeline"] is p
        assert t["wall_fps"] > 0 and t["wall_s"] > 0 and t["cpu_ms_per_frame"] >= 0
        assert t["compile_s"] > 0


def test_reads_at_most_the_pipeline_depth_ahead(scene):
    cams, frames, tracker = scene
    cap = MemoryCapture(cams, frames)
    counting = CountingTracker(tracker, cap)
    track_capture(counting, cap, seed=3, box=BOX, progress=False, pipeline=True)
    assert len(counting.ahead) == N_FRAMES
    # The queue holds PIPELINE_DEPTH carved frames and the thread carves one more.
    assert max(counting.ahead) <= PIPELINE_DEPTH + 1
    cap = MemoryCapture(cams, frames)
    counting = CountingTracker(tracker, cap)
    track_capture(counting, cap, seed=3, box=BOX, progress=False, pipeline=False)
    assert counting.ahead == [0] * N_FRAMES  # sequential: exactly the frame being tracked


@pytest.mark.parametrize("pipeline", [False, True])
def test_a_carving_error_reaches_the_caller(scene, pipeline):
    cams, frames, tracker = scene
    before = {t.ident for t in threading.enumerate()}
    with pytest.raises(ValueError, match="frame 4: corrupt"):
        track_capture(tracker, MemoryCapture(cams, frames, fail_at=4), seed=3, box=BOX,
                      progress=False, pipeline=pipeline)
    alive = [t for t in threading.enumerate() if t.ident not in before]
    assert not [t for t in alive if t.name == "volpose-carve"]


class ListCapture:
    """A source whose ``iter_frames`` returns a plain iterator (no ``close``), as the
    docstring of track_capture allows."""

    def __init__(self, cameras, frames) -> None:
        self.cameras, self.frames, self.n_frames = tuple(cameras), frames, len(frames)

    def iter_frames(self):
        return iter(list(enumerate(self.frames)))


@pytest.mark.parametrize("pipeline", [False, True])
def test_a_plain_iterator_source(scene, pipeline):
    cams, frames, tracker = scene
    got = track_capture(tracker, ListCapture(cams, frames), seed=3, box=BOX, progress=False,
                        pipeline=pipeline)
    want = track_capture(tracker, MemoryCapture(cams, frames), seed=3, box=BOX, progress=False,
                         pipeline=pipeline)
    np.testing.assert_array_equal(got.estimates.angles, want.estimates.angles)


def test_settle_is_the_live_pass_tracked_again(scene):
    """``settle=True``: the live pass's headings settled and the take tracked again, the same
    numbers as ``VolumeTracker.settle`` on the frames' observations; ``settle_s`` is timed."""
    import jax

    from descriptor.sequence import usable
    from tracker.settings import settings_of
    from tracker.volume_model import observation_from_descriptor, stack_observations

    cams, frames, tracker = scene
    live = track_capture(tracker, MemoryCapture(cams, frames), seed=3, box=BOX,
                         progress=False, keep_descriptors=True, settle=False)
    got = track_capture(tracker, MemoryCapture(cams, frames), seed=3, box=BOX,
                        progress=False, settle=True)
    assert live.timings["settle_s"] is None and got.timings["settle_s"] > 0
    capacity = settings_of(tracker.model).descriptor.capacity
    obs = stack_observations([observation_from_descriptor(d, capacity)
                              for d in live.descriptors])
    valid = np.array([usable(d) for d in live.descriptors])
    assert not valid[BLANK] and valid.sum() == N_FRAMES - 1
    _, want = tracker.settle(obs, valid, live.estimates.heading.astype(np.float32),
                             jax.random.key(3))
    np.testing.assert_array_equal(got.estimates.heading, np.asarray(want.heading, np.float64))
    np.testing.assert_array_equal(got.estimates.angles, np.asarray(want.angles, np.float64))


def test_track_capture_smooths_the_take(scene):
    """With ``smooth_window`` the take's angles and headings are the live pass's smoothed as
    ``VolumeTracker.smoothed`` smooths them (the blank frame breaks the window), and the root
    positions follow the smoothed headings; ``smooth=False`` keeps the live pass."""
    from tracker.live import root_positions
    from tracker.smoothing import smooth_angles, smooth_headings

    cams, frames, tracker = scene
    smoothing = VolumeTracker(tracker.model, replace(PARAMS, smooth_window=3))
    live = track_capture(tracker, MemoryCapture(cams, frames), seed=3, box=BOX, progress=False)
    raw = track_capture(smoothing, MemoryCapture(cams, frames), seed=3, box=BOX,
                        progress=False, smooth=False)
    got = track_capture(smoothing, MemoryCapture(cams, frames), seed=3, box=BOX,
                        progress=False)
    for f in ESTIMATE_FIELDS:
        np.testing.assert_array_equal(getattr(raw.estimates, f), getattr(live.estimates, f))
    e = live.estimates
    # float32 estimates smoothed in float64, then stored as float32.
    np.testing.assert_allclose(got.estimates.angles,
                               smooth_angles(e.angles, e.has_estimate, live.reinitialised, 3),
                               atol=1e-6)
    heading = smooth_headings(e.heading, e.has_estimate, live.reinitialised, 3)
    np.testing.assert_allclose(np.angle(np.exp(1j * (got.estimates.heading - heading))), 0.0,
                               atol=1e-6)
    assert np.abs(got.estimates.angles - e.angles).max() > 1e-4  # it did smooth
    centroids = live.estimates.root_position - root_positions(
        tracker.model, np.zeros_like(live.estimates.root_position), e.heading)
    np.testing.assert_allclose(got.estimates.root_position,
                               root_positions(tracker.model, centroids,
                                              got.estimates.heading), atol=1e-5)

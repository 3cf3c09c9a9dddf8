"""Seeded mask noise and calibration jitter."""

from __future__ import annotations

import numpy as np
import pytest

from carve.cameras import look_at
from studio.noise import NOISE_LEVELS, NoiseLevel, corrupt_masks, get_noise, jitter_cameras


def _masks() -> np.ndarray:
    masks = np.zeros((4, 120, 160), dtype=bool)
    masks[:, 30:100, 60:100] = True  # a body-sized block in every view
    return masks


def _cameras():
    return tuple(look_at(f"cam{k}", eye=[4 * np.cos(k), 4 * np.sin(k), 2.8],
                         target=[0, 0, 1], focal=800.0, width=160, height=120)
                 for k in range(4))


def test_noise_is_deterministic_per_seed(global_random_seed):
    masks = _masks()
    for name in ("low", "medium", "high"):
        a = corrupt_masks(masks, name, np.random.default_rng(global_random_seed))
        b = corrupt_masks(masks, name, np.random.default_rng(global_random_seed))
        c = corrupt_masks(masks, name, np.random.default_rng(global_random_seed + 1))
        np.testing.assert_array_equal(a, b)
        assert not np.array_equal(a, c)
        assert a.shape == masks.shape and a.dtype == bool
    np.testing.assert_array_equal(masks, _masks())  # the input is left alone


def test_levels_grow_and_none_is_clean(global_random_seed):
    masks = _masks()
    assert corrupt_masks(masks, "none", np.random.default_rng(0)) is masks
    changed = {}
    for name in ("low", "high"):
        rng = np.random.default_rng(global_random_seed)
        changed[name] = np.mean([(corrupt_masks(masks, name, rng) != masks).mean()
                                 for _ in range(6)])
    assert 0 < changed["low"] < changed["high"]


def test_each_kind_of_mask_noise_does_its_job(global_random_seed):
    masks = _masks()
    rng = np.random.default_rng(global_random_seed)
    blobs = corrupt_masks(masks, NoiseLevel("blobs", max_blobs=3, blob_radius=(4.0, 6.0)), rng)
    assert np.all(blobs >= masks)  # blobs only add
    holes = corrupt_masks(masks, NoiseLevel("holes", max_holes=3, hole_radius=(3.0, 5.0)), rng)
    assert np.all(holes <= masks)  # holes only remove, inside the body
    morph = corrupt_masks(masks, NoiseLevel("morph", max_morph=3), rng)
    for v in range(len(masks)):  # each view eroded or dilated (or left alone)
        assert np.all(morph[v] <= masks[v]) or np.all(morph[v] >= masks[v])


def test_calibration_jitter_moves_the_published_cameras(global_random_seed):
    cams = _cameras()
    rng = np.random.default_rng(global_random_seed)
    assert jitter_cameras(cams, "none", rng) == cams
    level = NOISE_LEVELS["high"]
    out = jitter_cameras(cams, level, rng)
    for true, pub in zip(cams, out, strict=True):
        assert (pub.name, pub.width, pub.height) == (true.name, true.width, true.height)
        angle = np.degrees(np.arccos(np.clip((np.trace(pub.R @ true.R.T) - 1) / 2, -1, 1)))
        assert 0 < angle < 6 * level.rotation_deg
        assert 0 < np.linalg.norm(pub.center - true.center) < 6 * np.sqrt(3) * level.translation_m
        assert abs(pub.K[0, 0] / true.K[0, 0] - 1) < 6 * level.focal_rel
        np.testing.assert_array_equal(pub.K[:2, 2], true.K[:2, 2])
    again = jitter_cameras(cams, level, np.random.default_rng(global_random_seed))
    rng2 = np.random.default_rng(global_random_seed)
    jitter_cameras(cams, "none", rng2)  # draws nothing
    np.testing.assert_array_equal(again[0].R, jitter_cameras(cams, level, rng2)[0].R)


def test_unknown_level_names_the_choices():
    with pytest.raises(ValueError, match="none, low, medium, high"):
        get_noise("extreme")

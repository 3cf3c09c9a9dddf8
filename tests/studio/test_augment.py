"""Augmentation bodies (studio/augment.py): seeded draws inside the stated ranges, every
clothing used, and the training motion rendered on another body through the same cameras."""

from __future__ import annotations

import numpy as np
import pytest

import mocap
from studio import CLOTHING
from studio.augment import BODY_RANGES, random_bodies, render_motion
from studio.body import Subject
from studio.rig import camera_ring


def test_random_bodies_are_seeded_and_in_range():
    a, b, c = random_bodies(7, seed=3), random_bodies(7, seed=3), random_bodies(7, seed=4)
    assert a == b and a != c
    assert len(a) == 7 and random_bodies(0) == ()
    assert [cl for _, cl in a] == [CLOTHING[k % len(CLOTHING)] for k in range(7)]
    for subject, _ in a + c:
        for name, (lo, hi) in BODY_RANGES.items():
            assert lo <= getattr(subject, name) <= hi, (name, subject)
    assert len({s.name for s, _ in a}) == 7
    with pytest.raises(ValueError, match=">= 0"):
        random_bodies(-1)


def test_render_motion_draws_the_same_motion_on_another_body():
    motion = mocap.resample(mocap.read_motion(mocap.shipped("18_15.amc")), 30.0).slice(40, 43)
    kin = mocap.forward_kinematics(motion)
    cameras = camera_ring(kin.positions.reshape(-1, 3), width=160, height=120)
    plain, wide = Subject("plain"), Subject("wide", girth=1.4)
    tight = np.stack(list(render_motion(motion, cameras, plain, "tight")))
    kimono = np.stack(list(render_motion(motion, cameras, plain, "kimono")))
    broad = np.stack(list(render_motion(motion, cameras, wide, "tight")))
    assert tight.shape == (3, len(cameras), 120, 160) and tight.dtype == bool
    assert tight.any(axis=(2, 3)).all()  # the body is in every view of every frame
    # Clothes and girth only add area (same skeleton, same cameras): the kimono covers the
    # tight body, the broad body covers the plain one.
    assert np.all(kimono >= tight) and kimono.sum() > 1.2 * tight.sum()
    assert np.all(broad >= tight) and broad.sum() > 1.1 * tight.sum()

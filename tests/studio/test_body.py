"""Bodies and clothing: joints inside silhouettes, subject presets, skirt and kimono geometry."""

from __future__ import annotations

import numpy as np
import pytest

import mocap
from carve.cameras import project
from studio import CLOTHING, SUBJECTS, scale_motion
from studio.body import BODY_JOINTS, get_subject
from studio.clothing import dressed_solids
from studio.render import render_silhouettes
from studio.rig import camera_ring
from tests.studio.synthetic import NAMES, walk

SMALL = {"width": 320, "height": 240}  # enough pixels for the thinnest limb (~3 px radius)


@pytest.fixture(scope="module")
def dance():
    """Kinematics of 8 frames of the shipped take 05_02, resampled to 30 fps (every 10th)."""
    motion = mocap.resample(mocap.read_motion(mocap.shipped("05_02.amc")), 30.0)
    return motion.slice(0, 80).replace(values=motion.values[0:80:10])


def _joints_inside(names, positions, subject, clothing):
    solids = dressed_solids(names, positions, subject=subject, clothing=clothing)
    cams = camera_ring(solids.vertices.reshape(-1, 3), **SMALL)
    masks = render_silhouettes(cams, solids)
    for v, cam in enumerate(cams):
        px, depth = project(cam, positions)
        assert np.all(depth > 0)
        cols, rows = np.rint(px[..., 0]).astype(int), np.rint(px[..., 1]).astype(int)
        assert np.all((cols >= 0) & (cols < cam.width) & (rows >= 0) & (rows < cam.height))
        f = np.arange(len(positions))[:, None]
        inside = masks[f, v, rows, cols]
        assert inside.all(), f"{cam.name}: joints outside: {np.array(names)[~inside.all(0)]}"


@pytest.mark.parametrize("clothing", CLOTHING)
def test_every_joint_of_real_mocap_projects_inside_every_silhouette(dance, clothing):
    for subject in SUBJECTS:
        kin = mocap.forward_kinematics(scale_motion(dance, subject))
        _joints_inside(kin.names, kin.positions, subject, clothing)


def test_every_joint_of_a_synthetic_walk_projects_inside_every_silhouette():
    _joints_inside(NAMES, walk(6), "average", "tight")


def test_subjects_differ_in_height_girth_and_proportions(dance):
    heights, areas, legs = {}, {}, {}
    for name in SUBJECTS:
        kin = mocap.forward_kinematics(scale_motion(dance, name))
        j = {n: kin.positions[:, k] for k, n in enumerate(kin.names)}
        # Stature in the rest pose (all angles zero): top of the head joint to the soles.
        rest = scale_motion(dance.replace(values=np.zeros_like(dance.values[:1])), name)
        z = mocap.forward_kinematics(rest).positions[0, :, 2]
        heights[name] = float(z.max() - z.min())
        legs[name] = float(np.mean(np.linalg.norm(j["lfemur"] - j["lhipjoint"], axis=-1)
                                   + np.linalg.norm(j["ltibia"] - j["lfemur"], axis=-1)))
        # Girth: silhouette area relative to height^2 from one side camera.
        solids = dressed_solids(kin.names, kin.positions[:1], subject=name)
        cam = camera_ring(solids.vertices.reshape(-1, 3), n_cameras=1, **SMALL,
                          center=(0.0, 0.0), radius=6.0)[0]
        areas[name] = render_silhouettes([cam], solids)[0, 0].sum() / cam.K[0, 0] ** 2
    assert heights["tall"] > heights["average"] > heights["petite"]
    assert legs["tall"] / heights["tall"] > legs["broad"] / heights["broad"]  # proportions
    assert 1.35 < heights["petite"] and heights["tall"] < 2.0
    # Girth 1.35 widens the solids; the head (girth^0.3) and the gaps between limbs do not.
    ratio = (areas["broad"] / heights["broad"] ** 2) / (areas["average"] / heights["average"] ** 2)
    assert 1.2 < ratio < 1.45


def test_scale_motion_scales_bones_and_keeps_angles(dance):
    kin0 = mocap.forward_kinematics(dance)
    for name, subject in SUBJECTS.items():
        scaled = scale_motion(dance, name)
        kin = mocap.forward_kinematics(scaled)
        for j, bone in enumerate(kin.names):
            p = kin.parents[j]
            if p < 0:
                continue
            length = np.linalg.norm(kin.positions[:, j] - kin.positions[:, p], axis=-1)
            length0 = np.linalg.norm(kin0.positions[:, j] - kin0.positions[:, p], axis=-1)
            np.testing.assert_allclose(length, subject.bone_factor(bone) * length0, atol=1e-9)
        rot = [k for k, c in enumerate(dance.skeleton.channels) if ".r" in c]
        np.testing.assert_array_equal(scaled.values[:, rot], dance.values[:, rot])
        np.testing.assert_allclose(kin.positions[:, 0], subject.root_factor * kin0.positions[:, 0])
        # Feet stay near the floor: the lowest toe moves with the legs' scale.
        low0 = kin0.positions[:, :, 2].min()
        assert abs(kin.positions[:, :, 2].min() - subject.root_factor * low0) < 0.05


def test_skirt_hem_follows_the_knees_and_keeps_the_legs_inside(dance):
    kin = mocap.forward_kinematics(dance)
    names, pos = kin.names, kin.positions
    solids = dressed_solids(names, pos, clothing="skirt")
    k = solids.names.index("skirt")
    verts = solids.vertices[:, solids.offsets[k]:solids.offsets[k + 1]]
    hem = verts[:, verts.shape[1] // 2:]  # the second circle
    centre = hem.mean(axis=1)
    knees = 0.5 * (pos[:, names.index("lfemur")] + pos[:, names.index("rfemur")])
    np.testing.assert_allclose(centre[:, :2], knees[:, :2], atol=1e-9)
    assert np.ptp(hem[:, :, 2], axis=1).max() < 1e-9  # horizontal hem
    radius = np.linalg.norm(hem[:, :, :2] - centre[:, None, :2], axis=-1).min(axis=1)
    for leg in ("lfemur", "rfemur"):
        assert np.all(np.linalg.norm(pos[:, names.index(leg), :2] - centre[:, :2], axis=1)
                      < radius)


def test_clothing_changes_silhouettes_and_kimono_hides_more():
    pos = walk(3)
    areas = {}
    for clothing in CLOTHING:
        solids = dressed_solids(NAMES, pos, clothing=clothing)
        cams = camera_ring(pos.reshape(-1, 3), **SMALL, radius=4.0)
        areas[clothing] = render_silhouettes(cams, solids).sum()
    assert areas["tight"] < areas["skirt"] < areas["kimono"]


def test_bad_names_are_rejected_with_the_choices():
    with pytest.raises(ValueError, match="average, tall, petite, broad"):
        get_subject("giant")
    with pytest.raises(ValueError, match="tight, skirt, kimono"):
        dressed_solids(NAMES, walk(1), clothing="toga")
    with pytest.raises(ValueError, match="lacks the joints"):
        dressed_solids(NAMES[:-1], walk(1)[:, :-1])
    assert set(BODY_JOINTS) == set(NAMES)

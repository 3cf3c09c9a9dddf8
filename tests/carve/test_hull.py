"""Visual hull carving: jitted coarse-to-fine path against the plain numpy references."""

from __future__ import annotations

import warnings

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from carve.grid import box_from_cameras
from carve.hull import (
    CapacityWarning,
    CarvingParams,
    build_tables,
    carve,
    carve_batch,
    carve_dense,
    voxel_pixels,
)
from descriptor import describe
from tests.reference.carve_ref import (
    body_blobs,
    camera_ring,
    carve_reference,
    carve_reference_loops,
    ellipsoid_occupancy,
    ellipsoid_silhouettes,
    sphere,
)

BOX = (-0.45, -0.45, 0.0, 0.45, 0.45, 1.0)
VOXEL = 0.05
SMALL = dict(focal=170.0, width=160, height=120)


@pytest.fixture(scope="module")
def rig():
    cams = camera_ring(6, radius=2.2, heights=(1.8, 1.1), target=(0.0, 0.0, 0.5), **SMALL)
    # One camera with lens distortion: the tables must follow carve.cameras.project exactly.
    cams = (*cams[:-1], cams[-1].replace(dist=np.array([-0.2, 0.05, 1e-3, -1e-3, 0.0])))
    return cams, build_tables(cams, box=BOX, voxel=VOXEL,
                              params=CarvingParams(top_cells=64, capacity=(10.0,)))


def _scene(rng, cams, box=BOX):
    """Random ellipsoids inside the box plus salt noise (masks that disagree a little)."""
    parts = []
    for _ in range(rng.integers(1, 4)):
        centre = rng.uniform([-0.2, -0.2, 0.25], [0.2, 0.2, 0.75])
        axes = np.diag(rng.uniform(0.05, 0.2, 3))
        parts.append((centre, axes))
    sils = ellipsoid_silhouettes(cams, parts)
    sils ^= rng.random(sils.shape) < 0.01
    return sils


@pytest.mark.parametrize("max_missing", [0, 1])
def test_matches_triple_loop_reference(rig, global_random_seed, max_missing):
    cams, tables = rig
    rng = np.random.default_rng(global_random_seed)
    sils = _scene(rng, cams)
    got = carve(sils, tables, max_missing=max_missing).occupancy
    # The loop reference is slow: check every occupied voxel and as many others at random.
    occupied = np.argwhere(got)
    others = np.argwhere(~got)
    others = others[rng.choice(len(others), size=min(len(others), len(occupied) + 50),
                               replace=False)]
    picked = np.concatenate([occupied, others])
    ref = carve_reference_loops(sils, cams, BOX, VOXEL, max_missing=max_missing,
                                indices=picked)
    np.testing.assert_array_equal(got[tuple(picked.T)], ref)
    assert ref.any() and not ref.all()


@pytest.mark.parametrize("max_missing", [0, 1, 2])
def test_coarse_to_fine_equals_dense(rig, global_random_seed, max_missing):
    cams, tables = rig
    rng = np.random.default_rng(global_random_seed)
    sils = np.stack([_scene(rng, cams) for _ in range(3)])
    batch = carve_batch(sils, tables, max_missing=max_missing)
    for frame, grid in zip(sils, batch, strict=False):
        dense = carve_dense(frame, tables, max_missing=max_missing)
        np.testing.assert_array_equal(grid.occupancy, dense.occupancy)
        np.testing.assert_array_equal(
            grid.occupancy, carve_reference(frame, cams, BOX, VOXEL, max_missing=max_missing))


@pytest.mark.parametrize(("block", "top_cells", "tile"), [(2, 1, 4), (3, 16, 12), (4, 1, 8)])
def test_other_hierarchies_stay_exact(rig, global_random_seed, block, top_cells, tile):
    # Deeper and shallower cell hierarchies, other block and tile sizes: the same hull.
    cams, _ = rig
    tables = build_tables(cams, box=BOX, voxel=VOXEL, params=CarvingParams(
        block=block, top_cells=top_cells, tile=tile, capacity=(10.0,)))
    sils = _scene(np.random.default_rng(global_random_seed), cams)
    grid = carve(sils, tables, max_missing=1)
    np.testing.assert_array_equal(
        grid.occupancy, carve_reference(sils, cams, BOX, VOXEL, max_missing=1))
    np.testing.assert_array_equal(grid.occupied_flat(), np.flatnonzero(grid.occupancy))


def test_overflow_falls_back_to_dense_with_a_warning(rig, global_random_seed):
    cams, _ = rig
    tight = build_tables(cams, box=BOX, voxel=VOXEL,
                         params=CarvingParams(top_cells=64, capacity=(1e-4,), max_growth=0))
    sils = _scene(np.random.default_rng(global_random_seed), cams)
    with pytest.warns(CapacityWarning, match="capacity"):
        grid = carve(sils, tight)
    np.testing.assert_array_equal(grid.occupancy, carve_reference(sils, cams, BOX, VOXEL))


def test_overflow_grows_the_capacity_and_stays_exact(rig, global_random_seed):
    cams, _ = rig
    tables = build_tables(cams, box=BOX, voxel=VOXEL,
                          params=CarvingParams(top_cells=64, capacity=(1e-4,), max_growth=8))
    before = tables.caps
    sils = _scene(np.random.default_rng(global_random_seed), cams)
    grid = carve(sils, tables)  # no CapacityWarning: filterwarnings = error would raise it
    assert tables.growth >= 1 and all(a >= b for a, b in zip(tables.caps, before, strict=True))
    np.testing.assert_array_equal(grid.occupancy, carve_reference(sils, cams, BOX, VOXEL))


def test_sphere_hull_contains_sphere_and_is_tight():
    cams = camera_ring(8, radius=2.5, heights=(2.2, 0.9, 1.6, 0.4), target=(0.0, 0.0, 0.6),
                       focal=300.0, width=240, height=180)
    box = (-0.4, -0.4, 0.2, 0.4, 0.4, 1.0)
    voxel = 0.025
    ball = sphere((0.02, -0.03, 0.6), 0.3)
    tables = build_tables(cams, box=box, voxel=voxel,
                          params=CarvingParams(top_cells=64, capacity=(10.0,)))
    # Conservative rendering (a pixel is foreground when its centre is within a pixel of the
    # sphere's outline), so the discrete hull is a superset of the voxels inside the sphere.
    sils = ellipsoid_silhouettes(cams, [ball], inflate_px=1.0)
    grid = carve(sils, tables)
    inside = ellipsoid_occupancy([ball], box, voxel)
    assert np.all(grid.occupancy[inside])
    assert grid.n_occupied <= 1.3 * inside.sum()


def test_empty_scene_gives_empty_grid_and_flagged_descriptor(rig):
    cams, tables = rig
    sils = np.zeros((len(cams), *tables.image_shape), dtype=bool)
    grid = carve(sils, tables)
    assert grid.is_empty and grid.occupancy.shape == tables.spec.shape
    d = describe(grid)
    assert d.empty and d.n_surface == 0
    assert np.all(np.isfinite(d.features)) and not d.features.any()


def test_bad_input_raises_value_error(rig):
    cams, tables = rig
    ok = np.zeros((len(cams), *tables.image_shape), dtype=bool)
    with pytest.raises(ValueError, match="views"):
        carve(ok[:-1], tables)
    with pytest.raises(ValueError, match="bool"):
        carve(ok.astype(np.uint8), tables)
    with pytest.raises(ValueError, match="max_missing"):
        carve(ok, tables, max_missing=len(cams))
    with pytest.raises(ValueError, match=rf"min_views must be in \[1, {len(cams)}\]"):
        build_tables(cams, box=tables.spec.box, params=CarvingParams(min_views=len(cams) + 1))


def test_default_box_follows_an_off_centre_rig():
    cams = camera_ring(8, radius=3.0, heights=(2.4, 1.8), target=(4.0, -2.0, 1.0),
                       centre=(4.0, -2.0), focal=400.0, width=320, height=240)
    x0, y0, z0, x1, y1, z1 = box_from_cameras(cams, spacing=0.05)
    assert (z0, z1) == (0.0, 2.2)
    assert abs(0.5 * (x0 + x1) - 4.0) < 0.3 and abs(0.5 * (y0 + y1) + 2.0) < 0.3
    assert 0.5 < x1 - x0 < 6.0 and 0.5 < y1 - y0 < 6.0
    # The box is the common view: its centre is seen by every camera, a point half a metre
    # beyond any of its sides is not.
    cx, cy = 0.5 * (x0 + x1), 0.5 * (y0 + y1)
    assert all(voxel_pixels(c, np.array([[cx, cy, 1.0]]))[2][0] for c in cams)
    for outside in ([x1 + 0.5, cy], [x0 - 0.5, cy], [cx, y1 + 0.5], [cx, y0 - 0.5]):
        point = np.array([[*outside, 1.0]])
        assert not all(voxel_pixels(c, point)[2][0] for c in cams)


def test_simulated_body_hull_contains_its_true_occupancy():
    # The analytic body of tests/reference (studio's bodies are checked in the studio tests
    # with their own renderer when it exists).
    cams = camera_ring(8, radius=3.0, heights=(2.4, 1.2), target=(0.0, 0.0, 0.9),
                       focal=300.0, width=256, height=192)
    box = (-0.6, -0.6, 0.0, 0.6, 0.6, 1.8)
    voxel = 0.04
    parts = body_blobs(0.7, position=(0.05, -0.02), heading=0.4)
    tables = build_tables(cams, box=box, voxel=voxel, params=CarvingParams(capacity=(10.0,)))
    grid = carve(ellipsoid_silhouettes(cams, parts, inflate_px=1.0), tables)
    truth = ellipsoid_occupancy(parts, box, voxel)
    assert truth.sum() > 100 and np.all(grid.occupancy[truth])


# --- properties -----------------------------------------------------------------------------

_PROPS = settings(max_examples=15, deadline=None,
                  suppress_health_check=[HealthCheck.function_scoped_fixture])


@_PROPS
@given(seed=st.integers(0, 2**31 - 1), drop=st.sets(st.integers(0, 5), min_size=1, max_size=4),
       max_missing=st.integers(0, 1))
def test_more_views_carve_a_subset(rig, seed, drop, max_missing):
    cams, tables = rig
    sils = _scene(np.random.default_rng(seed), cams)
    fewer = sils.copy()
    fewer[sorted(drop)] = True  # an all-foreground view carves nothing: it is not there
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        all_views = carve(sils, tables, max_missing=max_missing).occupancy
        some_views = carve(fewer, tables, max_missing=max_missing).occupancy
    assert np.all(some_views[all_views])


@_PROPS
@given(seed=st.integers(0, 2**31 - 1), index=st.tuples(st.integers(0, 17), st.integers(0, 17),
                                                       st.integers(0, 19)))
def test_a_voxel_inside_every_silhouette_survives(rig, seed, index):
    cams, tables = rig
    rng = np.random.default_rng(seed)
    sils = rng.random((len(cams), *tables.image_shape)) < 0.05
    centre = tables.spec.indices_to_points(np.array([index]))
    n_seen = 0
    for view, cam in enumerate(cams):
        rows, cols, seen = voxel_pixels(cam, centre)
        if seen[0]:
            sils[view, rows[0], cols[0]] = True
            n_seen += 1
    grid = carve(sils, tables)
    assert grid.occupancy[index] == (n_seen >= tables.params.min_views)


def test_grows_only_the_overflowing_level_and_stays_exact(rig, global_random_seed):
    """A fine level that holds the hull keeps its capacity when only a coarser one overflows
    (the fine level is the kernel's main cost), and the result stays exact."""
    cams, _ = rig
    # block 2: 1000 cells of 2^3 voxels (padded grid) under 125 top cells. Level 1 holds 500
    # (these scenes keep 162-418 alive, seeds 0-99), level 2 only 32 (_MIN_CAP) while the
    # salt noise keeps 105-125 alive: level 2 overflows, level 1 does not.
    tables = build_tables(cams, box=BOX, voxel=VOXEL,
                          params=CarvingParams(block=2, top_cells=200, capacity=(0.5, 1e-4)))
    assert tables.n_levels == 2 and tables.caps == (500, 32)
    fine = tables.caps[0]
    sils = _scene(np.random.default_rng(global_random_seed), cams)
    grid = carve(sils, tables)
    assert tables.growth >= 1 and tables.caps[0] == fine and tables.caps[1] > 32
    np.testing.assert_array_equal(grid.occupancy, carve_reference(sils, cams, BOX, VOXEL))


@pytest.mark.parametrize("offset", [0, 1, 16])
def test_unaligned_and_aligned_silhouettes_carve_the_same(rig, global_random_seed, offset):
    """Aligned masks go to the kernel without a copy, others through one: same hull, and the
    caller's array is left as it was."""
    cams, tables = rig
    sils = _scene(np.random.default_rng(global_random_seed), cams)
    raw = np.zeros(sils.size + 64, dtype=bool)
    start = (-raw.ctypes.data % 64) + offset
    placed = raw[start:start + sils.size].reshape(sils.shape)
    placed[...] = sils
    assert (placed.ctypes.data % 64 == 0) == (offset == 0)
    grid = carve(placed, tables)
    np.testing.assert_array_equal(grid.occupancy, carve_reference(sils, cams, BOX, VOXEL))
    np.testing.assert_array_equal(placed, sils)
    placed[...] = False  # the grid is the caller's to keep: it does not follow the masks
    np.testing.assert_array_equal(grid.occupancy, carve_reference(sils, cams, BOX, VOXEL))


@pytest.mark.parametrize("shape", [(3,), (2, 5, 7), (8, 768, 1024), (1, 1, 1)])
def test_aligned_empty(shape):
    from carve._memory import ALIGNMENT, aligned_empty

    for dtype in (bool, np.int32):
        a = aligned_empty(shape, dtype)
        assert a.shape == shape and a.dtype == dtype and a.flags.c_contiguous
        assert a.ctypes.data % ALIGNMENT == 0 and a.flags.writeable

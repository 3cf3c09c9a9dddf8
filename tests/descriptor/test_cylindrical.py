"""Cylindrical descriptor: reference agreement, invariants and rotation properties."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from carve.grid import GridSpec, VoxelGrid, surface_voxels
from descriptor import DescriptorParams, describe, rotate
from descriptor.cylindrical import rotation_steps
from tests.reference.descriptor_ref import describe_reference

SPEC = GridSpec.from_box((0.0, 0.0, 0.0, 0.64, 0.64, 0.8), voxel=0.02)  # 32 x 32 x 40


def _blobs(rng, shape=SPEC.shape, n=4):
    """A random union of boxes and balls (a body-like, irregular volume)."""
    occ = np.zeros(shape, dtype=bool)
    ii, jj, kk = np.indices(shape)
    for _ in range(n):
        c = rng.uniform(0.25, 0.75, 3) * shape
        c[2] = rng.uniform(0.15, 0.85) * shape[2]
        r = rng.uniform(0.06, 0.22, 3) * np.array(shape[:1] * 3)
        occ |= ((ii - c[0]) / r[0]) ** 2 + ((jj - c[1]) / r[1]) ** 2 + (
            (kk - c[2]) / r[2]) ** 2 <= 1
    return occ


def _grid(occ, spec=SPEC):
    return VoxelGrid(occ, spec.grid_to_world, spec.voxel)


def test_matches_reference_loop(global_random_seed):
    spec = GridSpec.from_box((0.0, 0.0, 0.0, 0.4, 0.4, 0.5), voxel=0.02)
    occ = _blobs(np.random.default_rng(global_random_seed), shape=spec.shape)
    d = describe(_grid(occ, spec))
    ref, ambiguous = describe_reference(occ)
    assert d.counts.sum() == ref.sum() == d.n_surface == len(surface_voxels(_grid(occ, spec)))
    # A voxel on an azimuth edge may fall either side: it moves one count between two bins.
    assert np.abs(d.counts.reshape(ref.shape) - ref).sum() <= 2 * ambiguous
    np.testing.assert_allclose(d.features.sum(), 1.0, rtol=1e-6)


def test_translation_changes_nothing(global_random_seed):
    rng = np.random.default_rng(global_random_seed)
    occ = _blobs(rng, shape=(26, 26, 40))
    big = np.zeros((40, 40, 44), dtype=bool)
    big[3:29, 7:33, 1:41] = occ
    moved = np.zeros_like(big)
    moved[11:37, 2:28, 4:44] = occ
    spec = GridSpec.from_box((-1.3, 2.0, 0.0, -0.5, 2.8, 0.88), voxel=0.02)
    other = GridSpec((40, 40, 44), origin=(5.0, -7.0, 0.3), voxel=0.02)
    a = describe(_grid(big, spec))
    b = describe(_grid(moved, other))
    np.testing.assert_array_equal(a.features, b.features)
    np.testing.assert_array_equal(a.counts, b.counts)


def test_scale_free_normalisation():
    # The same shape at half the voxel edge: 4x the surface voxels, nearly the same features.
    rng = np.random.default_rng(0)
    occ = _blobs(rng, shape=(32, 32, 40))
    fine = occ.repeat(2, 0).repeat(2, 1).repeat(2, 2)
    spec = GridSpec((64, 64, 80), origin=(0.0, 0.0, 0.0), voxel=0.01)
    a, b = describe(_grid(occ)), describe(_grid(fine, spec))
    assert b.n_surface > 3 * a.n_surface
    # L1 distance: different random shapes are 1.0-1.8 apart; the same shape at two voxel
    # edges differs only by its staircase surface.
    other = describe(_grid(_blobs(np.random.default_rng(1), shape=(32, 32, 40))))
    assert np.abs(a.features - b.features).sum() < 0.3
    assert np.abs(a.features - other.features).sum() > 0.8


def test_cyclic_shift_for_bin_multiples(global_random_seed):
    d = describe(_grid(_blobs(np.random.default_rng(global_random_seed))))
    ks = np.array([-17, -1, 0, 1, 3, 8, 15, 16, 33])
    out = rotate(d, 2 * np.pi * ks / d.params.na)
    for k, row in zip(ks, out, strict=False):
        np.testing.assert_array_equal(row.reshape(d.params.bins), np.roll(d.reshaped(), k, 1))


def test_quarter_turn_of_the_voxels_is_a_shift(global_random_seed):
    occ = _blobs(np.random.default_rng(global_random_seed))
    d = describe(_grid(occ))
    turned = describe(_grid(np.ascontiguousarray(np.rot90(occ, 1, axes=(0, 1)))))
    np.testing.assert_array_equal(turned.reshaped(), np.roll(d.reshaped(), d.params.na // 4, 1))


def test_empty_is_flagged_without_nan():
    d = describe(_grid(np.zeros(SPEC.shape, dtype=bool)))
    assert d.empty and d.n_surface == 0 and not d.features.any()
    out = rotate(d, np.linspace(0, 2 * np.pi, 32, endpoint=False))
    assert out.shape == (32, 160) and np.all(out == 0)
    p = describe(np.zeros((0, 3)))
    assert p.empty and np.all(np.isfinite(p.features))


def test_other_bins_and_bad_params():
    params = DescriptorParams(nz=3, na=12, nr=3, radius_edges=(0.1, 0.3))
    d = describe(_grid(_blobs(np.random.default_rng(1))), params)
    assert d.features.shape == (108,) and d.counts.sum() == d.n_surface
    with pytest.raises(ValueError, match="radius_edges"):
        DescriptorParams(nr=3, radius_edges=(0.3,))
    with pytest.raises(ValueError, match="na"):
        DescriptorParams(na=0)


def test_capacity_grows_instead_of_truncating():
    occ = _blobs(np.random.default_rng(2))
    small = DescriptorParams(capacity=64)
    d = describe(_grid(occ), small)
    assert d.n_surface > 64
    np.testing.assert_array_equal(d.counts, describe(_grid(occ)).counts)


# --- properties -----------------------------------------------------------------------------

_GRIDS = {}


def _cached(seed):
    if seed not in _GRIDS:
        _GRIDS[seed] = describe(_grid(_blobs(np.random.default_rng(seed))))
    return _GRIDS[seed]


@settings(max_examples=30, deadline=None)
@given(seed=st.integers(0, 3), psi1=st.floats(-10.0, 10.0, allow_nan=False),
       k2=st.integers(-40, 40))
def test_rotation_composes_with_shifts(seed, psi1, k2):
    d = _cached(seed)
    na = d.params.na
    shift1, frac1 = rotation_steps(np.array([psi1]), na, d.params.n_features)
    shift12, frac12 = rotation_steps(np.array([psi1 + 2 * np.pi * k2 / na]), na,
                                     d.params.n_features)
    a = rotate(d, [psi1])[0].reshape(d.params.bins)
    b = rotate(d, [psi1 + 2 * np.pi * k2 / na])[0].reshape(d.params.bins)
    if frac1[0] == frac12[0]:  # the same fraction of a bin (float64 split): exactly a shift
        np.testing.assert_array_equal(b, np.roll(a, k2, 1))
    else:  # a fraction one float32 ulp apart may move a voxel on the edge
        assert np.abs(b - np.roll(a, k2, 1)).sum() * d.n_surface <= 2.001


@settings(max_examples=30, deadline=None)
@given(
    n=st.integers(1, 40),
    k=st.integers(-20, 20),
    seed=st.integers(0, 2**31 - 1),
)
def test_physical_rotation_by_bin_multiples_is_the_shift(n, k, seed):
    # Points placed by bin: azimuth (b + f) bins with f in [0.1, 0.9], radius away from the
    # radius edge, and each point's mirror image through the axis so the centroid stays on it.
    rng = np.random.default_rng(seed)
    na, width = 16, 2 * np.pi / 16
    az = (rng.integers(0, na, n) + rng.uniform(0.1, 0.9, n)) * width
    height = 1.6
    r = np.where(rng.random(n) < 0.5, rng.uniform(0.02, 0.35, n), rng.uniform(0.45, 0.7, n))
    z = rng.uniform(0.05, 1.55, n)
    z[0], z[-1] = 0.0, height  # fix the height extent
    centre = np.array([0.7, -1.3])
    offsets = np.stack([r * np.cos(az), r * np.sin(az)], -1)
    pts = np.concatenate([np.c_[centre + offsets, z], np.c_[centre - offsets, z]])
    psi = k * width
    c, s = np.cos(psi), np.sin(psi)
    rel = pts[:, :2] - centre
    turned = np.c_[centre + rel @ np.array([[c, s], [-s, c]]), pts[:, 2]]
    a, b = describe(pts), describe(turned)
    np.testing.assert_array_equal(b.reshaped(), np.roll(a.reshaped(), k, 1))
    np.testing.assert_array_equal(rotate(a, [psi])[0], b.features)


def test_host_sorted_keys_equal_the_device_kernel(global_random_seed):
    # describe() sorts and counts on the host; _kernels.describe_frame does all of it on the
    # device: keys, counts and features must agree bit for bit (and with rotate at psi = 0).
    import jax

    from descriptor import _kernels
    from descriptor.cylindrical import _from_grid, _pad

    d = describe(_grid(_blobs(np.random.default_rng(global_random_seed))))
    dx, dy, base, _ = _from_grid(_grid(_blobs(np.random.default_rng(global_random_seed))),
                                 d.params)
    cap = d.params.capacity
    keys, counts, features = jax.device_get(_kernels.describe_frame(
        _pad(dx, cap, np.float32), _pad(dy, cap, np.float32), _pad(base, cap, np.int32),
        np.int32(len(base)), nz=5, na=16, nr=2))
    got_keys, n = d.rotation_data()
    assert int(n) == d.n_surface == len(base)
    np.testing.assert_array_equal(np.asarray(got_keys), keys)
    np.testing.assert_array_equal(d.counts, counts)
    np.testing.assert_array_equal(d.features, features)
    np.testing.assert_array_equal(rotate(d, [0.0])[0], d.features)

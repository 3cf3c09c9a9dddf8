"""Jitted descriptor kernels (arrays and static sizes only; :mod:`descriptor.cylindrical`
prepares the inputs).

Per surface voxel the kernel gets its offset ``(dx, dy)`` from the reference axis (any unit),
``base`` = ``height_bin * na * nr + radius_bin`` (the rotation-invariant part of its bin index)
and a mask for the padding. The azimuth is measured counter-clockwise from +x seen from above,
split into a quadrant and an angle inside the quadrant (so a quarter turn of the offsets,
``(dx, dy) -> (-dy, dx)``, changes the quadrant and nothing else, exactly), then into an integer
bin ``b`` and a fraction of a bin, kept as an integer ``q`` in ``[0, Q)`` (``Q = 2**20`` for up
to 1024 bins). Rotating by ``psi`` adds ``s = psi / (2 pi / na) = k + g`` bins (``k`` integer,
``g = qg / Q``): the new bin is ``b + k + [q + qg >= Q]`` modulo ``na``, in integers, so a
multiple of a bin (``qg = 0``) is exactly a cyclic shift.

Per frame the voxels' keys ``bin * Q + q`` are sorted once; every rotation is then binary
searches in that sorted array (:func:`rotated_counts`), whose cost does not grow with the
number of voxels. :func:`descriptor.describe` computes the keys here
(:func:`unsorted_keys`) and sorts and counts them with numpy (XLA:CPU's comparator sort is
several times slower); :func:`describe_frame` is the all-device equivalent (same keys, counts
and features, checked by the tests). Features are ``counts * inverse_count(n)`` everywhere.
"""

from __future__ import annotations

from functools import partial

import jax
import jax.numpy as jnp

# A rotation within this many bins of a whole number of bins is that whole number: psi values
# such as 2 * pi * k / na, rounded to float, then give exact cyclic shifts.
SNAP_BINS = 1e-4


def _azimuth_bins(dx, dy, na: int):
    """Integer azimuth bin (int32) and fraction of a bin (float32) of each offset."""
    dx = dx.astype(jnp.float32)
    dy = dy.astype(jnp.float32)
    # Quadrant q: rotate the offset by -q quarter turns into x > 0, y >= 0.
    q = jnp.where(dx > 0, jnp.where(dy >= 0, 0, 3), jnp.where(dy > 0, 1, 2)).astype(jnp.int32)
    qx = jnp.select([q == 0, q == 1, q == 2], [dx, dy, -dx], -dy)
    qy = jnp.select([q == 0, q == 1, q == 2], [dy, -dx, -dy], dx)
    theta = jnp.arctan2(qy, qx)  # [0, pi / 2)
    if na % 4 == 0:
        per_quadrant = na // 4
        u = theta * jnp.float32(na / (2 * jnp.pi))
        u = jnp.clip(u, 0.0, jnp.float32(per_quadrant) - jnp.float32(1e-6) * per_quadrant)
        b = jnp.floor(u).astype(jnp.int32)
        f = u - b.astype(jnp.float32)
        b = b + q * per_quadrant
    else:  # no exact quarter-turn symmetry possible: plain binning of the full angle
        u = (q.astype(jnp.float32) * jnp.float32(jnp.pi / 2) + theta) * jnp.float32(
            na / (2 * jnp.pi))
        u = jnp.mod(u, jnp.float32(na))
        b = jnp.minimum(jnp.floor(u).astype(jnp.int32), na - 1)
        f = jnp.clip(u - b.astype(jnp.float32), 0.0, 1.0 - 1e-7)
    return b, f


def inverse_count(n):
    """``1 / max(n, 1)`` in float32: features are ``counts * inverse_count(n)``.

    A product with one reciprocal (what XLA makes of the division anyway), so that the host
    can form the same features from integer counts and this one device-computed number.
    """
    return jnp.float32(1.0) / jnp.maximum(jnp.asarray(n, jnp.float32), jnp.float32(1.0))


def _histogram(index, weight, n_features):
    return jnp.zeros((n_features,), jnp.float32).at[index].add(weight)


azimuth_bins = jax.jit(_azimuth_bins, static_argnames=("na",))
azimuth_bins.__doc__ = "Jitted :func:`_azimuth_bins`: (dx, dy) -> (bin int32, fraction float32)."


def fraction_steps(n_features: int) -> int:
    """``Q``: fractions of a bin are integers in ``[0, Q)`` so that ``n_features * Q < 2**31``."""
    bits = min(20, 30 - max(1, (n_features - 1).bit_length()))
    if bits < 8:
        raise ValueError(f"too many descriptor bins ({n_features}); use fewer than 4M")
    return 1 << bits


@partial(jax.jit, static_argnames=("nz", "na", "nr"))
def sorted_keys(dx, dy, base, mask, *, nz, na, nr):
    """Per-frame preparation: each voxel's key ``bin * Q + fraction`` (int32), sorted.

    dx, dy (n,) float offsets from the axis, base (n,) int32 rotation-invariant part of the bin,
    mask (n,) bool -> (n,) int32 sorted, padding last (``2**31 - 1``).
    """
    q_steps = fraction_steps(nz * na * nr)
    abin, afrac = _azimuth_bins(dx, dy, na)
    q = jnp.clip(jnp.floor(afrac * q_steps).astype(jnp.int32), 0, q_steps - 1)
    key = (base + abin * nr) * q_steps + q
    return jnp.sort(jnp.where(mask, key, jnp.iinfo(jnp.int32).max))


def _rotated_counts(keys, shift, qfrac, nz, na, nr):
    """(n_psi, n_features) int32 counts after turning by ``shift`` bins + ``qfrac / Q`` of one.

    A voxel whose fraction ``q`` satisfies ``q + qfrac >= Q`` moves one azimuth bin further. The
    keys are sorted, so all counts come from binary searches: O(n_psi * n_features * log n),
    whatever the number of voxels.
    """
    n_features = nz * na * nr
    q_steps = fraction_steps(n_features)
    starts = jnp.arange(n_features + 1, dtype=jnp.int32) * q_steps
    cum = jnp.searchsorted(keys, starts, side="left").astype(jnp.int32)
    base_counts = cum[1:] - cum[:-1]  # (n_features,)
    # Voxels of bin c that carry over: keys in [c * Q + Q - qfrac, (c + 1) * Q).
    thresholds = starts[None, :-1] + (q_steps - qfrac[:, None])
    found = jnp.searchsorted(keys, thresholds.reshape(-1), side="left").astype(jnp.int32)
    moved = cum[None, 1:] - found.reshape(thresholds.shape)
    counts = (base_counts[None] - moved).reshape(-1, nz, na, nr)
    counts = counts + jnp.roll(moved.reshape(-1, nz, na, nr), 1, axis=2)
    # Whole-bin shift per rotation: out[a] = counts[a - shift].
    a = jnp.mod(jnp.arange(na, dtype=jnp.int32)[None, :] - shift[:, None], na)  # (n_psi, na)
    counts = jnp.take_along_axis(counts, a[:, None, :, None], axis=2)
    return counts.reshape(-1, n_features)


@partial(jax.jit, static_argnames=("nz", "na", "nr"))
def describe_frame(dx, dy, base, n, *, nz, na, nr):
    """One call per frame: sorted keys, unrotated counts (int32) and features (float32).

    dx, dy (cap,) float32, base (cap,) int32 padded; n () int32 voxels in use.
    """
    mask = jnp.arange(dx.shape[0], dtype=jnp.int32) < n
    keys = sorted_keys(dx, dy, base, mask, nz=nz, na=na, nr=nr)
    zero = jnp.zeros((1,), jnp.int32)
    counts = _rotated_counts(keys, zero, zero, nz, na, nr)[0]
    features = counts.astype(jnp.float32) * inverse_count(n)
    return keys, counts, features


@partial(jax.jit, static_argnames=("nz", "na", "nr"))
def unsorted_keys(packed, n, *, nz, na, nr):
    """:func:`sorted_keys` without the sort, from one packed input (one transfer).

    packed (3, cap) int32: the float32 bits of ``dx`` and ``dy``, then ``base``; n () int32
    voxels in use -> (cap,) int32 keys, padding ``2**31 - 1``, and :func:`inverse_count`.
    XLA:CPU sorts through a comparator call per comparison; the caller sorts the few thousand
    keys with numpy instead.
    """
    dx = jax.lax.bitcast_convert_type(packed[0], jnp.float32)
    dy = jax.lax.bitcast_convert_type(packed[1], jnp.float32)
    q_steps = fraction_steps(nz * na * nr)
    abin, afrac = _azimuth_bins(dx, dy, na)
    q = jnp.clip(jnp.floor(afrac * q_steps).astype(jnp.int32), 0, q_steps - 1)
    key = (packed[2] + abin * nr) * q_steps + q
    mask = jnp.arange(packed.shape[1], dtype=jnp.int32) < n
    return jnp.where(mask, key, jnp.iinfo(jnp.int32).max), inverse_count(n)


@partial(jax.jit, static_argnames=("nz", "na", "nr"))
def rotated_counts(keys, shift, qfrac, *, nz, na, nr):
    """Bin counts (n_psi, nz * na * nr) int32 for a batch of rotations.

    keys (n,) int32 from :func:`sorted_keys`; each rotation is ``shift (n_psi,) int32`` whole
    bins plus ``qfrac (n_psi,) int32`` (in ``[0, Q)``) steps of ``1 / Q`` bin.
    """
    return _rotated_counts(keys, shift, qfrac, nz, na, nr)


@partial(jax.jit, static_argnames=("nz", "na", "nr"))
def rotated_histograms(keys, n, shift, qfrac, *, nz, na, nr):
    """:func:`rotated_counts` divided by the number of voxels ``n`` (zeros when 0), float32."""
    counts = _rotated_counts(keys, shift, qfrac, nz, na, nr).astype(jnp.float32)
    return counts * inverse_count(n)


@partial(jax.jit, static_argnames=("nz", "na", "nr"))
def rotated_histograms_packed(keys, n, steps, *, nz, na, nr):
    """:func:`rotated_histograms` with ``steps (2, n_psi) int32 = (shift, qfrac)`` in one
    array (one transfer instead of two)."""
    return rotated_histograms(keys, n, steps[0], steps[1], nz=nz, na=na, nr=nr)


def _steps(psis, na, q_steps):
    s = jnp.mod(psis.astype(jnp.float32), jnp.float32(2 * jnp.pi)) * jnp.float32(
        na / (2 * jnp.pi))
    nearest = jnp.round(s)
    s = jnp.where(jnp.abs(s - nearest) < SNAP_BINS, nearest, s)
    k = jnp.floor(s)
    q = jnp.clip(jnp.floor((s - k) * q_steps).astype(jnp.int32), 0, q_steps - 1)
    return jnp.mod(k.astype(jnp.int32), na), q


@partial(jax.jit, static_argnames=("nz", "na", "nr"))
def rotated_histograms_psi(keys, n, psis, *, nz, na, nr):
    """:func:`rotated_histograms` for angles given on the device (split in float32)."""
    shift, qfrac = _steps(jnp.asarray(psis), na, fraction_steps(nz * na * nr))
    return rotated_histograms(keys, n, shift, qfrac, nz=nz, na=na, nr=nr)


@partial(jax.jit, static_argnames=("nz", "na", "nr"))
def histograms_from_scratch(dx, dy, base, mask, psis, *, nz, na, nr):
    """The baseline :func:`rotated_histograms` avoids: rotate the offsets by each psi and bin
    them again, azimuths included. Same inputs (offsets instead of bins) and output."""
    weight = mask.astype(jnp.float32)
    total = jnp.maximum(jnp.sum(weight), 1.0)

    def one(psi):
        c, s = jnp.cos(psi).astype(jnp.float32), jnp.sin(psi).astype(jnp.float32)
        x = dx.astype(jnp.float32)
        y = dy.astype(jnp.float32)
        abin, _ = _azimuth_bins(c * x - s * y, s * x + c * y, na)
        return _histogram(base + abin * nr, weight, nz * na * nr) / total

    return jax.vmap(one)(jnp.asarray(psis))

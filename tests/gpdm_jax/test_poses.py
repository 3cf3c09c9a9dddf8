"""Pose PCA: wrapping, the 95% rule, the inverse."""

from __future__ import annotations

import numpy as np
import pytest

from gpdm_jax.poses import PosePCA


def _wrap(a):
    return np.angle(np.exp(1j * a))


def test_wrapping_angles_stay_one_cluster(global_random_seed):
    """Angles straddling +-pi are a small cluster for the PCA, and come back where they were."""
    rng = np.random.default_rng(global_random_seed)
    n = 200
    t = rng.uniform(0, 2 * np.pi, n)
    angles = np.empty((n, 40))
    angles[:, :20] = _wrap(np.pi + 0.1 * np.sin(t)[:, None] * rng.uniform(0.5, 1, 20))
    angles[:, 20:] = 0.3 * np.cos(t)[:, None] * rng.uniform(0.5, 1, 20)
    assert np.ptp(angles[:, :20]) > 6.0  # the raw values really jump across the wrap
    pca = PosePCA().fit(angles)
    # one latent cause (t): two components (sin, cos of t) explain it; raw-angle PCA would not.
    assert pca.n_components_ <= 2
    back = pca.inverse_transform(pca.transform(angles))
    assert np.max(np.abs(_wrap(back - angles))) < 0.02
    assert np.all(back <= np.pi) and np.all(back > -np.pi)


def test_components_reach_variance_minimally(global_random_seed):
    rng = np.random.default_rng(global_random_seed)
    Z = rng.standard_normal((300, 5)) * np.array([1.0, 0.6, 0.3, 0.1, 0.05])
    angles = 0.3 * Z @ rng.standard_normal((5, 40)) / np.sqrt(5)
    pca = PosePCA(0.95).fit(angles)
    c = np.cumsum(pca.explained_variance_ratio_)
    k = pca.n_components_
    assert c[k - 1] >= 0.95 - 1e-12
    assert k == 1 or c[k - 2] < 0.95


def test_full_rank_inverse_is_exact():
    rng = np.random.default_rng(3)
    angles = rng.uniform(-np.pi, np.pi, (50, 40))
    pca = PosePCA(1.0).fit(angles)
    back = pca.inverse_transform(pca.transform(angles))
    np.testing.assert_allclose(_wrap(back - angles), 0.0, atol=1e-9)


def test_bad_input_refused():
    with pytest.raises(ValueError, match="variance"):
        PosePCA(1.5).fit(np.zeros((3, 40)))
    with pytest.raises(ValueError, match="not fitted"):
        PosePCA().transform(np.zeros((3, 40)))
    pca = PosePCA().fit(np.random.default_rng(0).standard_normal((10, 40)))
    with pytest.raises(ValueError, match=r"\(n, 40\)"):
        pca.transform(np.zeros((3, 39)))

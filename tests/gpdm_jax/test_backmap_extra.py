"""fit_model's ``backmap_extra`` (augmentation): extra descriptors of training frames join the
back-mapping GP only, each mapped to the latent point of the frame it copies."""

from __future__ import annotations

import numpy as np
import pytest

from gpdm_jax import predict
from gpdm_jax.gp import make_posterior
from gpdm_jax.model import fit_model
from gpdm_jax.synthetic import simulate

KW = dict(latent_dim=2, max_iters=25, gp_max_iters=15, progress=False, seed=1)


@pytest.fixture(scope="module")
def data():
    return simulate(np.random.default_rng(5), n_sequences=2, n_frames=30, n_features=10)


def test_extra_descriptors_map_to_their_frames(data):
    V, P = data.descriptors, data.poses
    n = sum(len(v) for v in V)
    # "Another body": the same frames' descriptors seen through a fixed distortion.
    rng = np.random.default_rng(0)
    index = np.arange(0, n, 2)
    allV = np.concatenate(V)
    other = 1.5 * allV[index] + 0.3 + 0.02 * rng.standard_normal((len(index), allV.shape[1]))
    aug = fit_model(V, P, backmap_extra=(other, index), backmap_fit_points=40, **KW)

    # The GPDM is fitted on the real frames alone; the back-mapping GP holds both.
    X = np.asarray(aug.gpdm.latent)
    assert X.shape == (n, 2)
    assert aug.backmap.X.shape == (n + len(index), allV.shape[1])
    np.testing.assert_array_equal(np.asarray(aug.backmap.X)[:n], allV)
    stage = aug.metadata["training"]["stages"]["backmap"]
    assert (stage["points"], stage["fit_points"]) == (n + len(index), 40)
    # The same GP conditioned on the real frames only, for comparison.
    plain = make_posterior(aug.backmap.kernel, aug.backmap.params, allV, X, y_mean=X.mean(0))

    def err(post, inputs, target):
        return np.mean(np.sum((np.asarray(predict(post, inputs)[0]) - target) ** 2, axis=1))

    # The distorted descriptors back-map near their frames' latent points with the extra
    # inputs, and far from them without; the real frames back-map about as well as before.
    assert err(aug.backmap, other, X[index]) < 0.25 * err(plain, other, X[index])
    assert err(aug.backmap, allV, X) < 2.0 * err(plain, allV, X) + 1e-3 * np.mean(np.var(X, 0))


def test_extra_is_checked(data):
    V, P = data.descriptors, data.poses
    with pytest.raises(ValueError, match="backmap_extra must be"):
        fit_model(V, P, backmap_extra=(np.zeros((3, 4)), np.zeros(3, int)), **KW)
    with pytest.raises(ValueError, match="indices must lie in"):
        fit_model(V, P, backmap_extra=(np.zeros((2, V[0].shape[1])), np.array([0, 999])), **KW)

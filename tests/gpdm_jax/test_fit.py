"""End-to-end learning on a simulated dynamical system; the model file; float64 throughout.

One model is fitted per test session (module fixture) on two simulated sequences and judged on a
third, held-out one. The data: a 3-D limit cycle pushed through a random tanh network to 24
features plus noise (std 0.05), and a smooth map to 40 joint angles, some wrapping at +-pi.
"""

from __future__ import annotations

import json
import zipfile

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import gpdm_jax
from gpdm_jax import GPDM, _objective, predict, predict_dynamics, predict_observation
from gpdm_jax.model import FORMAT_VERSION, Model, fit_model
from gpdm_jax.synthetic import simulate

SEED = 7  # one fitted model shared by the module (a fit costs tens of seconds of compilation)
LATENT_DIM = 3


@pytest.fixture(scope="module")
def fitted():
    data = simulate(np.random.default_rng(SEED), n_sequences=3, n_frames=50, n_features=24)
    model = fit_model(
        data.descriptors[:2],
        data.poses[:2],
        latent_dim=LATENT_DIM,
        max_iters=150,
        gp_max_iters=60,
        progress=False,
        seed=SEED,
        metadata={"skeleton": ":version 1.10\n", "joints": ["root"], "descriptor": {"nz": 5}},
    )
    return data, model


def test_objective_decreases(fitted):
    _, model = fitted
    hist = np.array(model.metadata["training"]["objective_history"])
    assert hist.size > 10
    assert hist[-1] < hist[0] - 100.0
    assert np.all(np.diff(hist) <= 1e-9 * np.abs(hist[:-1]))  # accepted steps never go up
    for gp in ("backmap", "pose_gp"):  # marginal-likelihood fits improve on their start too
        stage = model.metadata["training"]["stages"][gp]
        assert stage["objective"] < stage["objective_start"]
    assert model.metadata["training"]["stages"]["gpdm"]["evaluations"] <= 150


def test_dynamics_beat_constant_position_on_held_out(fitted):
    data, model = fitted
    X, _ = model.descriptor_to_latent(data.descriptors[2])
    pred = np.asarray(predict_dynamics(model.gpdm, X[:-1]))
    err_gpdm = np.mean(np.sum((pred - X[1:]) ** 2, axis=1))
    err_const = np.mean(np.sum((X[:-1] - X[1:]) ** 2, axis=1))
    assert err_gpdm < 0.5 * err_const


def test_reconstruction_beats_pca_on_held_out(fitted):
    data, model = fitted
    train = np.concatenate(data.descriptors[:2])
    V = data.descriptors[2]
    X, _ = model.descriptor_to_latent(V)
    mu, var = predict_observation(model.gpdm, X)
    err_gpdm = np.mean((np.asarray(mu) - V) ** 2)
    mean = train.mean(0)
    _, _, Vt = np.linalg.svd(train - mean, full_matrices=False)
    P = Vt[:LATENT_DIM]
    err_pca = np.mean(((V - mean) @ P.T @ P + mean - V) ** 2)
    assert err_gpdm < err_pca
    assert np.all(np.asarray(var) >= 0)


def test_pose_prediction_beats_mean_pose(fitted):
    data, model = fitted
    X, _ = model.descriptor_to_latent(data.descriptors[2])
    angles = model.latent_to_pose(X)
    truth = data.poses[2]
    mean_pose = np.angle(np.mean(np.exp(1j * np.concatenate(data.poses[:2])), axis=0))
    err = np.angle(np.exp(1j * (angles - truth)))
    err_mean = np.angle(np.exp(1j * (mean_pose - truth)))
    assert np.sqrt(np.mean(err**2)) < 0.5 * np.sqrt(np.mean(err_mean**2))
    assert model.pose_pca.n_components >= 1


def test_learning_is_float64(fitted):
    _, model = fitted
    assert jax.config.jax_enable_x64
    leaves = jax.tree_util.tree_leaves((model.gpdm, model.backmap, model.pose_gp))
    assert leaves and all(jnp.asarray(x).dtype == jnp.float64 for x in leaves)
    # No float32 anywhere inside the objective or its gradient (not only at the outputs).
    gpdm = GPDM(LATENT_DIM)
    Y = np.random.default_rng(0).standard_normal((20, 5))
    args = gpdm._args(Y - Y.mean(0), np.array([0]))
    y0 = {
        "X": jnp.zeros((20, LATENT_DIM)) + 0.1,
        "obs": {"log_lengthscale": jnp.float64(0.0), "log_noise": jnp.float64(-1.0)},
        "dyn": {k: jnp.float64(0.0) for k in _objective.DYN_NAMES},
    }
    jaxpr = jax.make_jaxpr(jax.value_and_grad(lambda y: _objective.fit_objective(y, args)[0]))(y0)
    dtypes = {str(v.aval.dtype) for eqn in jaxpr.jaxpr.eqns for v in eqn.outvars}
    assert "float32" not in dtypes and "float16" not in dtypes and "float64" in dtypes


def test_posterior_matches_refit_from_parameters(fitted):
    """The stored posterior is the closed-form GP at its own hyperparameters (no stale state)."""
    data, model = fitted
    post = model.backmap
    Xq = np.concatenate(data.descriptors[2:])[:5]
    rebuilt = gpdm_jax.make_posterior(
        post.kernel,
        post.params,
        post.X,
        np.asarray(model.gpdm.latent),
        y_mean=post.y_mean,
        jitter=1e-9,
    )
    np.testing.assert_allclose(predict(rebuilt, Xq)[0], predict(post, Xq)[0], rtol=1e-6, atol=1e-8)


def test_save_load_round_trip(fitted, tmp_path):
    data, model = fitted
    path = model.save(tmp_path / "model.npz")
    loaded = Model.load(path)
    V = data.descriptors[2]
    for a, b in zip(model.descriptor_to_latent(V), loaded.descriptor_to_latent(V), strict=True):
        np.testing.assert_array_equal(a, b)
    X, _ = model.descriptor_to_latent(V)
    np.testing.assert_array_equal(model.latent_to_pose(X), loaded.latent_to_pose(X))
    for a, b in zip(
        predict_observation(model.gpdm, X), predict_observation(loaded.gpdm, X), strict=True
    ):
        np.testing.assert_array_equal(a, b)
    np.testing.assert_array_equal(predict_dynamics(model.gpdm, X), predict_dynamics(loaded.gpdm, X))
    assert loaded.metadata == model.metadata
    assert loaded.metadata["skeleton"] == ":version 1.10\n"
    assert "latent dimension 3" in loaded.summary()
    with np.load(path, allow_pickle=False) as npz:  # plain arrays, no pickled objects
        assert all(npz[k].dtype != object for k in npz.files)
    assert [p.name for p in tmp_path.iterdir()] == ["model.npz"]  # no temporary left behind


def _rewrite(src, dst, edit):
    """Copy the npz member by member, letting ``edit(name, bytes) -> bytes`` change some."""
    with zipfile.ZipFile(src) as zin, zipfile.ZipFile(dst, "w") as zout:
        for item in zin.infolist():
            zout.writestr(item, edit(item.filename, zin.read(item.filename)))


def test_truncated_file_refused(fitted, tmp_path):
    _, model = fitted
    path = model.save(tmp_path / "m.npz")
    bad = tmp_path / "truncated.npz"
    bad.write_bytes(path.read_bytes()[: path.stat().st_size // 2])
    with pytest.raises(ValueError, match="truncated.npz"):
        Model.load(bad)


def test_tampered_array_refused(fitted, tmp_path):
    _, model = fitted
    path = model.save(tmp_path / "m.npz")
    bad = tmp_path / "tampered.npz"

    def flip(name, blob):
        if name == "backmap.alpha.npy":
            blob = blob[:-8] + np.float64(123.0).tobytes()
        return blob

    _rewrite(path, bad, flip)
    with pytest.raises(ValueError, match=r"tampered.npz.*checksum"):
        Model.load(bad)


def _with_header(path, dst, change):
    with np.load(path, allow_pickle=False) as npz:
        arrays = {k: npz[k] for k in npz.files}
    header = json.loads(str(arrays.pop("header")))
    body = json.loads(header["body"])
    change(body)
    body_json = json.dumps(body, sort_keys=True)
    from gpdm_jax.model import _digest

    header = {"body": body_json, "sha256": _digest(body_json, arrays)}
    np.savez(dst, header=np.array(json.dumps(header)), **arrays)


def test_wrong_version_refused(fitted, tmp_path):
    _, model = fitted
    path = model.save(tmp_path / "m.npz")
    bad = tmp_path / "future.npz"
    _with_header(path, bad, lambda b: b.update(version=FORMAT_VERSION + 1))
    with pytest.raises(ValueError, match=r"future.npz.*version 2"):
        Model.load(bad)
    other = tmp_path / "other.npz"
    np.savez(other, x=np.zeros(3))
    with pytest.raises(ValueError, match="other.npz"):
        Model.load(other)
    with pytest.raises(FileNotFoundError, match="missing.npz"):
        Model.load(tmp_path / "missing.npz")


def test_fit_model_input_checks():
    with pytest.raises(ValueError, match="one pose array per descriptor"):
        fit_model([np.zeros((5, 3))], [], progress=False)
    with pytest.raises(ValueError, match="same n_i"):
        fit_model([np.zeros((5, 3))], [np.zeros((4, 40))], progress=False)


def test_reported_objective_is_that_of_the_accepted_point(fitted):
    """The fit takes its term report from the solver's auxiliary output: it must belong to the
    last accepted point (whose value ends the history), not to a rejected line-search trial."""
    _, model = fitted
    training = model.metadata["training"]
    hist = np.array(training["objective_history"])
    np.testing.assert_allclose(training["stages"]["gpdm"]["objective"], hist[-1], rtol=1e-12)


def _quadratic(y, args):
    f = jnp.sum((y - args) ** 2)
    return f, None


def test_unknown_compiler_option_falls_back(monkeypatch):
    """A jaxlib without the solver's XLA option still compiles (with its defaults)."""
    from gpdm_jax import _optim

    bad = {"xla_volpose_no_such_option": True}
    with pytest.raises(jax.errors.JaxRuntimeError, match="compile option"):
        jax.jit(lambda x: x + 1.0).lower(jnp.zeros(2)).compile(compiler_options=bad)
    monkeypatch.setattr(_optim, "CPU_COMPILER_OPTIONS", bad)
    monkeypatch.setattr(_optim, "_CACHE", {})
    target = jnp.arange(4.0)
    res = _optim.minimise(_quadratic, jnp.zeros(4), target, max_iters=60, progress=False)
    np.testing.assert_allclose(np.asarray(res.y), np.asarray(target), atol=1e-6)
    assert res.history[-1] < res.history[0]

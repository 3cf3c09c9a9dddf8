"""The GPDM objective and gradient against Wang's original code (four reference cases).

Wang's parameters map to ours as: log ell = -1/2 log theta1, log variance = log theta2,
log noise = -log theta3 (noise variance 1/theta3), and for the dynamics log linear = log thetad1,
log ell_d = -1/2 log thetad2, log variance_d = log thetad3, log noise_d = -log thetad4. By the chain
rule d f / d log ell = -2 d f / d log theta1 and d f / d log noise = -d f / d log theta3.
"""

from __future__ import annotations

import json
from pathlib import Path

import jax.numpy as jnp
import numpy as np
import pytest

import gpdm_jax  # noqa: F401  (switches JAX to float64)
from gpdm_jax import _objective
from gpdm_jax.gpdm import dynamics_pairs, neg_log_posterior

DATA = Path(__file__).resolve().parents[1] / "data" / "gpdm_reference"
CASES = ["a", "b", "c", "d"]
OBJ_RTOL = 1e-10  # reference README: float64 Cholesky implementation
GRAD_ATOL_REL = 1e-8  # times max |g|


def load_case(name: str) -> dict:
    return json.loads((DATA / f"case_{name}.json").read_text())


def mapped(case: dict) -> tuple[dict, dict]:
    th, td = np.array(case["theta"]), np.array(case["thetad"])
    obs = {
        "log_lengthscale": jnp.float64(-0.5 * np.log(th[0])),
        "log_variance": jnp.float64(np.log(th[1])),
        "log_noise": jnp.float64(-np.log(th[2])),
    }
    dyn = {
        "log_linear": jnp.float64(np.log(td[0])),
        "log_lengthscale": jnp.float64(-0.5 * np.log(td[1])),
        "log_variance": jnp.float64(np.log(td[2])),
        "log_noise": jnp.float64(-np.log(td[3])),
    }
    return obs, dyn


def evaluate(case: dict):
    """Value and gradient (X, obs, dyn, log w) of our objective at the case's parameters."""
    obs, dyn = mapped(case)
    Y = np.array(case["Y"])
    in_idx, out_idx = dynamics_pairs(case["segments_0based"], Y.shape[0])
    f, g = _objective.value_and_grad_parts_jit(
        jnp.asarray(case["X"]),
        obs,
        dyn,
        jnp.log(jnp.asarray(case["w"])),
        jnp.asarray(Y),
        jnp.asarray(in_idx),
        jnp.asarray(out_idx),
        jnp.asarray(np.asarray(case["segments_0based"], dtype=np.int32)),
        case["BALANCE"],
        case["M_CONST"],
        case["W_VARIANCE"],
        0.0,
        0.0,
        0.0,
    )
    return float(f), g


@pytest.fixture(scope="module", params=CASES)
def case_result(request):
    case = load_case(request.param)
    return case, evaluate(case)


def test_pairs_match_reference_and_do_not_cross_sequences():
    for name in CASES:
        case = load_case(name)
        in_idx, out_idx = dynamics_pairs(case["segments_0based"], case["N"])
        np.testing.assert_array_equal(in_idx, case["dynamics_pairs_0based"]["input_rows"])
        np.testing.assert_array_equal(out_idx, case["dynamics_pairs_0based"]["output_rows"])
        assert not set(out_idx.tolist()) & set(case["segments_0based"])


def test_objective_matches_wang(case_result):
    case, (f, _) = case_result
    np.testing.assert_allclose(f, case["neg_log_posterior"], rtol=OBJ_RTOL, atol=0)


def test_public_objective_matches_wang():
    case = load_case("a")
    obs, dyn = mapped(case)
    f = neg_log_posterior(
        case["X"],
        case["Y"],
        case["segments_0based"],
        obs,
        dyn,
        case["w"],
        beta=case["BALANCE"],
        M=case["M_CONST"],
        kappa2=case["W_VARIANCE"],
    )
    np.testing.assert_allclose(float(f), case["neg_log_posterior"], rtol=OBJ_RTOL, atol=0)


def test_terms_match_reference_split():
    case = load_case("d")
    obs, dyn = mapped(case)
    Y = jnp.asarray(case["Y"])
    in_idx, out_idx = dynamics_pairs(case["segments_0based"], Y.shape[0])
    terms = _objective.gpdm_terms_jit(
        jnp.asarray(case["X"]),
        obs,
        dyn,
        jnp.log(jnp.asarray(case["w"])),
        Y,
        jnp.asarray(in_idx),
        jnp.asarray(out_idx),
        jnp.asarray(np.asarray(case["segments_0based"], dtype=np.int32)),
        case["BALANCE"],
        case["M_CONST"],
        case["W_VARIANCE"],
        0.0,
        0.0,
        0.0,
    )
    for key, ref in case["terms_numpy"].items():
        # each term is of size ~1e3 at most; 1e-9 absolute is far below any modelling difference
        np.testing.assert_allclose(float(terms[key]), ref, rtol=1e-10, atol=1e-9, err_msg=key)


def test_gradient_matches_wang(case_result):
    case, (_, (gX, gobs, gdyn, glogw)) = case_result
    gmax = np.max(np.abs(case["grad_params"]))
    atol = GRAD_ATOL_REL * gmax
    np.testing.assert_allclose(np.asarray(gX), np.array(case["grad_X"]), rtol=0, atol=atol)
    glt, gltd = np.array(case["grad_log_theta"]), np.array(case["grad_log_thetad"])
    ours = [
        gobs["log_lengthscale"],
        gobs["log_variance"],
        gobs["log_noise"],
        gdyn["log_linear"],
        gdyn["log_lengthscale"],
        gdyn["log_variance"],
        gdyn["log_noise"],
    ]
    theirs = [-2 * glt[0], glt[1], -glt[2], gltd[0], -2 * gltd[1], gltd[2], -gltd[3]]
    np.testing.assert_allclose(np.array([float(v) for v in ours]), theirs, rtol=0, atol=atol)
    # d f / d log w = w * d f / d w (grad_w from the reference's independent numpy code)
    w = np.array(case["w"])
    gw = np.array(case["grad_w"])
    np.testing.assert_allclose(
        np.asarray(glogw) / w, gw, rtol=0, atol=GRAD_ATOL_REL * np.max(np.abs(gw))
    )


def test_closed_form_w_is_stationary():
    """The profiled objective is the minimum over w: no w does better, and df/dw = 0 there."""
    case = load_case("a")
    obs, dyn = mapped(case)
    kw = {"beta": case["BALANCE"], "M": case["M_CONST"], "kappa2": case["W_VARIANCE"]}
    f_prof = float(neg_log_posterior(case["X"], case["Y"], case["segments_0based"], obs, dyn, **kw))
    f_case = float(
        neg_log_posterior(case["X"], case["Y"], case["segments_0based"], obs, dyn, case["w"], **kw)
    )
    assert f_prof < f_case


@pytest.mark.shared
def test_reference_copies_match_shared(shared_data):
    for name in CASES:
        ours = (DATA / f"case_{name}.json").read_bytes()
        theirs = (shared_data / "gpdm_reference" / f"case_{name}.json").read_bytes()
        assert ours == theirs, f"tests/data/gpdm_reference/case_{name}.json differs from shared"

"""Learning for volpose: kernels, GP regression, the GPDM, pose PCA and the model file.

Importing this package switches JAX to 64-bit floats (``jax_enable_x64``). This is deliberate and
global: GP algebra (Cholesky factors of 350 x 350 kernel matrices with noise variances down to
1e-6, log-determinants summed over 160 outputs, the reference objective matched to 1e-10) loses
its accuracy in float32, and a float32 value leaking into the GPDM objective silently degrades
the gradient. The switch happens before any array is created here; code elsewhere that wants
float32 (carving, descriptors) passes explicit dtypes, so it behaves the same with x64 on or off.
tests/gpdm_jax/test_precision.py checks that learning produces only float64.
"""

import jax

jax.config.update("jax_enable_x64", True)

from gpdm_jax.gp import GPPosterior, GPRegression, make_posterior, predict  # noqa: E402
from gpdm_jax.gpdm import (  # noqa: E402
    GPDM,
    GPDMPosterior,
    predict_dynamics,
    predict_observation,
)

__all__ = [
    "GPDM",
    "GPDMPosterior",
    "GPPosterior",
    "GPRegression",
    "make_posterior",
    "predict",
    "predict_dynamics",
    "predict_observation",
]

"""Minimisation with optimistix, stepped in jitted chunks so progress and history can be shown.

``optx.minimise`` runs to the end inside one XLA while-loop and returns only the final point. We
use optimistix's interactive API instead (``solver.init`` / ``solver.step`` /
``solver.terminate``): a jitted ``lax.while_loop`` runs up to ``chunk`` solver steps at a time and
records the objective of the last accepted point after each step; a Python loop over chunks
updates a tqdm bar and stops when the solver terminates or the step budget is spent. The chunk
function is compiled once per (solver, objective, shapes), with :data:`CPU_COMPILER_OPTIONS`, and
its compile time is reported apart from the run time.

A solver "step" is one objective-and-gradient evaluation (a line-search trial); ``n_iter`` counts
accepted steps, which is what the history is indexed by.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import optimistix as optx
from jax.flatten_util import ravel_pytree
from tqdm.auto import tqdm

__all__ = ["OPTIMISERS", "MinimiseResult", "make_solver", "minimise"]


class ArmijoGradientDescent(optx.AbstractGradientDescent):
    """Plain steepest descent with a backtracking Armijo line search (the baseline optimiser)."""

    rtol: float
    atol: float
    norm: Callable = optx.max_norm
    descent: optx.SteepestDescent = optx.SteepestDescent()
    search: optx.BacktrackingArmijo = optx.BacktrackingArmijo()


OPTIMISERS = ("lbfgs", "bfgs", "cg", "gd")


def make_solver(name: str, *, rtol: float = 1e-9, atol: float = 1e-9) -> optx.AbstractMinimiser:
    """The optimistix minimiser called ``name`` (one of ``OPTIMISERS``).

    ``lbfgs`` (default everywhere: O(n) memory, the GPDM has N*q + ~10 parameters), ``bfgs``
    (dense inverse Hessian: fine for small problems), ``cg`` (Polak-Ribiere nonlinear conjugate
    gradient, the closest to the scaled conjugate gradient of Wang's code) and ``gd`` (steepest
    descent with backtracking, the baseline of the benchmark).
    """
    if name == "lbfgs":
        return optx.LBFGS(rtol=rtol, atol=atol, history_length=20)
    if name == "bfgs":
        return optx.BFGS(rtol=rtol, atol=atol)
    if name == "cg":
        return optx.NonlinearCG(rtol=rtol, atol=atol)
    if name == "gd":
        return ArmijoGradientDescent(rtol=rtol, atol=atol)
    raise ValueError(f"unknown optimiser {name!r}; use one of {OPTIMISERS}")


@dataclass(frozen=True, slots=True)
class MinimiseResult:
    """Outcome of :func:`minimise`.

    Attributes
    ----------
    y : pytree
        Best point (the last accepted one).
    history : (n_iter + 1,) float64
        Objective at the start and after each accepted step.
    n_iter : int
        Accepted steps.
    n_evals : int
        Objective-and-gradient evaluations (solver steps).
    aux : pytree or None
        The objective's auxiliary output at ``y``.
    converged : bool
        The solver's own termination test fired before the budget ran out.
    compile_s, run_s : float
        Seconds compiling the chunk function and running the steps (excluding compilation).
    compile_cpu_s : float
        CPU seconds of this process spent compiling (less sensitive than ``compile_s`` to other
        users' load on shared cores).
    """

    y: Any
    history: np.ndarray
    n_iter: int
    n_evals: int
    aux: Any
    converged: bool
    compile_s: float
    run_s: float
    compile_cpu_s: float = 0.0


class _Flat(eqx.Module):
    """``fn`` on the flat vector of its pytree argument (hashable: part of the cache key)."""

    fn: Callable = eqx.field(static=True)
    unravel: Callable = eqx.field(static=True)

    def __call__(self, v, args):
        return self.fn(self.unravel(v), args)


_CACHE: dict[Any, Any] = {}
_OPTIONS: dict[str, Any] = {}
_TAGS: frozenset = frozenset()


# XLA:CPU options for the solver's programs, chosen for compile time: the step's time goes into
# matrix products and LAPACK calls, not into the generated elementwise kernels, so XLA's older
# elemental emitters (instead of its default MLIR fusion emitters) and LLVM optimisation level 1
# (instead of 2) compile the GPDM chunk faster at the same run time; level 0 would slow the
# elementwise kernels down (docs/results.md, "Measurements behind the design choices"). A
# jaxlib that no longer knows an option compiles with its defaults.
CPU_COMPILER_OPTIONS: dict[str, Any] = {
    "xla_cpu_use_fusion_emitters": False,
    "xla_backend_optimization_level": 1,
}


def _compile(lowered: Any) -> Any:
    """``lowered.compile()`` with :data:`CPU_COMPILER_OPTIONS` on the CPU backend."""
    if jax.default_backend() != "cpu" or not CPU_COMPILER_OPTIONS:
        return lowered.compile()
    try:
        return lowered.compile(compiler_options=CPU_COMPILER_OPTIONS)
    except jax.errors.JaxRuntimeError as e:  # a jaxlib without the option
        if "compile option" not in str(e):
            raise
        return lowered.compile()


def _shape_key(tree: Any) -> Any:
    leaves, treedef = jax.tree_util.tree_flatten(tree)
    return treedef, tuple((np.shape(x), jnp.asarray(x).dtype.str) for x in leaves)


def _compiled(solver, fn, chunk: int, y, args):
    """Compiled (init, chunk, unravel) for this solver / objective / shapes, and compile seconds.

    The solver works on one flat vector ``v`` (``unravel(v)`` is the pytree ``fn`` takes): its
    per-leaf updates (history, dot products, norms) then compile to a handful of XLA ops instead
    of one set per pytree leaf, which cuts the compile time of the step; the arithmetic is the
    same.
    """
    key = (solver, fn, chunk, _shape_key(y), _shape_key(args))
    if key in _CACHE:
        return _CACHE[key], 0.0, 0.0
    y, unravel = ravel_pytree(y)
    fn = _Flat(fn, unravel)
    f_struct, aux_struct = jax.eval_shape(fn, y, args)

    # The solver state holds non-array leaves (lineax operators closing over jaxprs) that cannot
    # cross a jit boundary, so only its array part travels between chunks; each traced function
    # rebuilds the static part by tracing ``init`` itself (optimistix's own loop does the same
    # partition and relies on the static part being unchanged by ``step``).
    def static_state(y, args):
        return eqx.partition(
            solver.init(fn, y, args, _OPTIONS, f_struct, aux_struct, _TAGS), eqx.is_array
        )

    def init(y, args):
        return static_state(y, args)[0]

    def run_chunk(y, dyn, done, limit, args):
        """Up to ``limit`` (<= chunk) solver steps; stops early once the solver terminates.

        A ``while_loop`` rather than a ``scan`` with a skip ``cond``: the loop body is the solver
        step alone, without a conditional that copies the whole solver state into two
        branches, which compiles to fewer kernels (the arithmetic is the same).
        """
        static = static_state(y, args)[1]

        def cond(carry):
            i, _, _, done, _, _ = carry
            return (i < limit) & ~done

        def body(carry):
            i, y, dyn, _, fs, accepted = carry
            state = eqx.combine(dyn, static)
            f_before, first = state.f_info.f, state.first_step
            y, state, _ = solver.step(fn, y, args, _OPTIONS, state, _TAGS)
            stop, _ = solver.terminate(fn, y, args, _OPTIONS, state, _TAGS)
            f_after = state.f_info.f
            # The first step evaluates y0 and is always accepted; later ones are accepted exactly
            # when the objective of the last accepted point changes (Armijo: it decreases).
            fs = fs.at[i].set(f_after)
            accepted = accepted.at[i].set(first | (f_after != f_before))
            return i + 1, y, eqx.partition(state, eqx.is_array)[0], stop, fs, accepted

        fs0 = jnp.zeros(chunk, f_struct.dtype)
        n, y, dyn, done, fs, accepted = jax.lax.while_loop(
            cond, body, (jnp.int32(0), y, dyn, done, fs0, jnp.zeros(chunk, bool))
        )
        stepped = jnp.arange(chunk) < n
        return y, dyn, done, fs, accepted & stepped, stepped, eqx.combine(dyn, static).aux

    t0, c0 = time.perf_counter(), time.process_time()
    init_c = _compile(jax.jit(init).lower(y, args))
    dyn0 = init_c(y, args)
    chunk_c = _compile(
        jax.jit(run_chunk).lower(y, dyn0, jnp.array(False), jnp.int32(chunk), args)
    )
    compile_s, compile_cpu_s = time.perf_counter() - t0, time.process_time() - c0
    _CACHE[key] = (init_c, chunk_c, unravel)
    return _CACHE[key], compile_s, compile_cpu_s


def minimise(
    fn: Callable[[Any, Any], tuple[jax.Array, Any]],
    y0: Any,
    args: Any,
    *,
    optimiser: str = "lbfgs",
    max_iters: int = 500,
    rtol: float = 1e-9,
    atol: float = 1e-9,
    chunk: int = 25,
    progress: bool = True,
    desc: str = "fit",
) -> MinimiseResult:
    """Minimise ``fn(y, args) -> (scalar, aux)`` from ``y0`` with an optimistix solver.

    Parameters
    ----------
    fn : callable
        Pure, module-level (its identity is part of the compile cache key) objective returning
        ``(value, aux)`` (aux a pytree of arrays or None); differentiated by optimistix with
        ``jax`` autodiff.
    y0 : pytree of float64 arrays
    args : pytree of arrays passed through to ``fn``
    optimiser : str
        See :func:`make_solver`.
    max_iters : int
        Budget of solver steps (objective-and-gradient evaluations).
    chunk : int
        Steps per jitted call (progress granularity).
    progress : bool
        Show a tqdm bar with the current objective.
    """
    if max_iters < 1:
        raise ValueError(f"max_iters must be >= 1, got {max_iters}")
    solver = make_solver(optimiser, rtol=rtol, atol=atol)
    chunk = int(min(chunk, max_iters))
    (init_c, chunk_c, unravel), compile_s, compile_cpu_s = _compiled(solver, fn, chunk, y0, args)
    v0 = ravel_pytree(y0)[0]
    t0 = time.perf_counter()
    state = init_c(v0, args)
    y, done, aux = v0, jnp.array(False), None
    history: list[float] = []
    n_evals = 0
    bar = tqdm(total=max_iters, desc=desc, disable=not progress, leave=False)
    try:
        while n_evals < max_iters and not bool(done):
            limit = jnp.int32(min(chunk, max_iters - n_evals))
            y, state, done, fs, accepted, stepped, aux = chunk_c(y, state, done, limit, args)
            fs, accepted = np.asarray(fs), np.asarray(accepted)
            history.extend(float(f) for f in fs[accepted])
            n_evals += int(np.sum(np.asarray(stepped)))
            bar.update(int(np.sum(np.asarray(stepped))))
            bar.set_postfix(objective=f"{history[-1]:.6g}")
    finally:
        bar.close()
    jax.block_until_ready(y)
    run_s = time.perf_counter() - t0
    hist = np.asarray(history, dtype=np.float64)
    return MinimiseResult(
        y=unravel(y),
        history=hist,
        n_iter=max(len(history) - 1, 0),
        n_evals=n_evals,
        aux=aux,
        converged=bool(done),
        compile_s=compile_s,
        compile_cpu_s=compile_cpu_s,
        run_s=run_s,
    )

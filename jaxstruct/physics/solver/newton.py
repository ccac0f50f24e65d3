"""Smoothing then semismooth Newton on the dual gradient, as an optimistix root finder."""

from __future__ import annotations

from typing import Callable

import equinox as eqx
import jax.numpy as jnp
import optimistix as optx

from jaxstruct.physics.solver.line_search import exact_line_search
from jaxstruct.physics.solver.problem import DualProblem, dual_gradient, dual_hessian, dual_objective, solve_hessian


def newton_direction(lam: jnp.ndarray, grad: jnp.ndarray, problem: DualProblem, mu=0.0) -> jnp.ndarray:
    """-H^{-1} grad, (P, 6)."""
    return solve_hessian(dual_hessian(lam, problem, mu), -grad)


class _NewtonState(eqx.Module):
    mu: jnp.ndarray  # smoothing of the current step; 0 once on the exact problem
    grad_norm: jnp.ndarray  # of the exact gradient
    decrement: jnp.ndarray  # of an exact step taken at rounding level (so the solve ends), else inf
    step_length: jnp.ndarray
    finite: jnp.ndarray  # the newest iterate and its gradient hold no NaN or Inf


class SemismoothNewton(optx.AbstractRootFinder):
    """Smoothing then semismooth Newton for grad phi = 0, with an exact line search on phi.

    ``args`` is the ``DualProblem``; ``fn`` is ``dual_gradient`` (used by the implicit adjoint).
    Plain semismooth Newton from lambda = 0 adds one active generator per step (each new one
    brings a curvature 1 / eps that stops the line search at its kink). So the first steps follow
    the central path of the complementarity (relu smoothed by ``mu``, divided by ``mu_factor``
    whenever the smoothed gradient is below ``mu``); below ``mu_min`` the steps are exact
    semismooth Newton steps, which end in a step or two once the active set is right.
    Stops when mu = 0 and |grad phi|_inf < atol, or when the Newton decrement is at the rounding
    level of phi (``stall_decrement * |phi|``), or with ``RESULTS.nonfinite`` on the first iterate
    whose gradient is not finite (NaN or Inf). On infeasible shapes (large multipliers) the
    gradient's rounding floor lies above any fixed ``atol``; the relative decrement test is
    what ends both each smoothing level and the solve there.
    """

    rtol: float
    atol: float
    norm: Callable = optx.max_norm
    bisections: int = 24
    stall_decrement: float = 1e-15
    mu_start: float = 1e-3
    mu_factor: float = 100.0
    mu_min: float = 1e-12

    def init(self, fn, y, args, options, f_struct, aux_struct, tags):
        # options["mu"]: resume a solve at its smoothing level (``solve_dual_batch``'s second pass)
        inf = jnp.array(jnp.inf, y.dtype)
        mu = options.get("mu", self.mu_start) if options else self.mu_start
        return _NewtonState(mu=jnp.asarray(mu, y.dtype), grad_norm=inf, decrement=inf, step_length=inf,
                            finite=jnp.asarray(True))

    def step(self, fn, y, args, options, state, tags):
        problem: DualProblem = args
        mu = state.mu
        grad = dual_gradient(y, problem, mu)
        direction = newton_direction(y, grad, problem, mu)
        decrement = -jnp.sum(grad * direction)
        at_rounding = decrement <= self.stall_decrement * jnp.abs(dual_objective(y, problem))
        t = exact_line_search(y, direction, problem, self.bisections, mu)
        new_y = y + t * direction
        close = (self.norm(dual_gradient(new_y, problem, mu)) < jnp.maximum(mu, self.atol)) | at_rounding
        next_mu = jnp.where(close, mu / self.mu_factor, mu)
        next_mu = jnp.where(next_mu < self.mu_min, 0.0, next_mu)
        grad_norm = self.norm(dual_gradient(new_y, problem))
        new_state = _NewtonState(mu=next_mu, grad_norm=grad_norm,
                                 decrement=jnp.where((mu > 0) | ~at_rounding, jnp.inf, decrement),
                                 step_length=t, finite=jnp.all(jnp.isfinite(new_y)) & jnp.isfinite(grad_norm))
        return new_y, new_state, None

    def terminate(self, fn, y, args, options, state, tags):
        converged = state.grad_norm < self.atol
        # Newton decrement at rounding level: no further progress is possible in this precision.
        stalled = jnp.isfinite(state.decrement)
        # a NaN or Inf in the newest iterate ends the solve at once (optimistix's own check sees
        # an iterate only a step later, from the step it has already taken)
        nonfinite = ~state.finite
        result = optx.RESULTS.where(nonfinite, optx.RESULTS.nonfinite, optx.RESULTS.successful)
        return nonfinite | ((state.mu == 0) & (converged | stalled)), result

    def postprocess(self, fn, y, aux, args, options, state, tags, result):
        return y, aux, {}

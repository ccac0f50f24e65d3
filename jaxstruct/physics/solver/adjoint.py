"""Differentiating the dual solution lambda* by the implicit function theorem.

grad phi(lambda*(p), p) = 0 for every problem p, so d lambda* = -H^{-1} d_p grad phi with H the
Hessian of phi at lambda*. ``root_find`` attaches ``implicit_pullback`` as the VJP of its solves
(the ``"hessian"`` adjoint); ``"optimistix"`` uses ``optx.ImplicitAdjoint`` instead, which
materialises the Jacobian of grad phi with 6P forward passes and gives the same gradients.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp

from jaxstruct.physics.solver.problem import DualProblem, dual_gradient, dual_hessian, solve_hessian


def implicit_pullback(lam: jnp.ndarray, problem: DualProblem, lam_bar: jnp.ndarray) -> DualProblem:
    """The cotangent of ``problem`` from that of lambda*, (P, 6) each:
    -(d_p grad phi)^T H^{-1} lambda_bar, with the block-assembled Hessian at lambda* (one
    Cholesky solve and one VJP)."""
    u = solve_hessian(dual_hessian(lam, problem, strict=True), lam_bar)
    _, pullback = jax.vjp(lambda p: dual_gradient(lam, p), problem)
    (problem_bar,) = pullback(-u)
    return problem_bar

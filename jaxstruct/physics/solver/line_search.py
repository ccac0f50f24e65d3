"""The exact line search of the dual Newton solver (``newton.SemismoothNewton``)."""

from __future__ import annotations

import jax
import jax.numpy as jnp

from jaxstruct.physics.solver.problem import DualProblem, generator_slack, smoothed_relu


def exact_line_search(lam, direction, problem: DualProblem, bisections: int, mu=0.0) -> jnp.ndarray:
    """argmin over t in [0, 2] of phi(lam + t direction): bisection on its derivative, then a secant.

    phi is convex and piecewise quadratic along the line, and the slacks are linear in lambda,
    so each derivative costs O(V) and needs no scatter. An Armijo search stalls here: the active
    set changes within the step and the curvatures differ by 1 / eps.
    """
    m0 = generator_slack(lam, problem)
    dm = generator_slack(direction, problem)
    lin = jnp.sum(direction * lam) / problem.penalty - jnp.sum(direction * problem.gravity)
    quad = jnp.sum(direction**2) / problem.penalty

    mu = jnp.asarray(mu)

    def derivative(t):
        x, _ = smoothed_relu(problem.curvature * (m0 + t * dm), mu)
        return lin + t * quad + jnp.sum(jnp.where(problem.curvature > 0, x, 0.0) * dm)

    def halve(_, bracket):
        lo, hi, d_lo, d_hi = bracket
        mid = (lo + hi) / 2
        d_mid = derivative(mid)
        up = d_mid > 0
        return (jnp.where(up, lo, mid), jnp.where(up, mid, hi),
                jnp.where(up, d_lo, d_mid), jnp.where(up, d_mid, d_hi))

    zero = jnp.zeros((), lam.dtype)
    lo, hi, d_lo, d_hi = jax.lax.fori_loop(0, bisections, halve,
                                           (zero, zero + 2, derivative(zero), derivative(zero + 2)))
    # The derivative is piecewise linear: once the bracket holds no kink, the secant is exact.
    secant = lo - d_lo * (hi - lo) / jnp.where(d_hi > d_lo, d_hi - d_lo, 1.0)
    return jnp.where(d_hi > d_lo, jnp.clip(secant, lo, hi), (lo + hi) / 2)

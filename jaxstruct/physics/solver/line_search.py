"""The exact line search of the dual Newton solver (``newton.SemismoothNewton``)."""

from __future__ import annotations

import jax
import jax.numpy as jnp

from jaxstruct.physics.solver.problem import DualProblem, generator_rates, generator_slack, smoothed_relu


def exact_line_search(lam, direction, problem: DualProblem, bisections: int, mu=0.0) -> jnp.ndarray:
    """argmin over t in [0, 2] of phi(lam + t direction): bisection on its derivative, then a secant
    (on one side of the bracket's first kink).

    phi is convex and piecewise quadratic along the line, and the slacks are linear in lambda,
    so each derivative costs O(V) and needs no scatter. An Armijo search stalls here: the active
    set changes within the step and the curvatures differ by 1 / eps.
    """
    m0 = generator_slack(lam, problem)
    dm = generator_rates(direction, problem)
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
    # Unsmoothed (mu = 0), the derivative is piecewise linear: split the bracket at its first kink
    # and take the secant on the side holding the root. It is exact for a bracket with one kink,
    # and where a generator's kink blocks the step it lands beyond it, so the next Newton step
    # counts that generator (a secant across the kink would stop short of it, step after step).
    used = (problem.curvature > 0) & (dm != 0)
    kinks = jnp.where(used, -m0 / jnp.where(used, dm, 1.0), jnp.inf)
    first = jnp.min(jnp.where((kinks > lo) & (kinks < hi), kinks, jnp.inf))
    split = (mu == 0) & jnp.isfinite(first)
    t_kink = jnp.where(split, first, hi)
    d_kink = derivative(t_kink)
    beyond = split & (d_kink < 0)  # the root lies in [t_kink, hi], else in [lo, t_kink]
    lo, d_lo = jnp.where(beyond, t_kink, lo), jnp.where(beyond, d_kink, d_lo)
    hi, d_hi = jnp.where(split & ~beyond, t_kink, hi), jnp.where(split & ~beyond, d_kink, d_hi)
    secant = lo - d_lo * (hi - lo) / jnp.where(d_hi > d_lo, d_hi - d_lo, 1.0)
    return jnp.where(d_hi > d_lo, jnp.clip(secant, lo, hi), (lo + hi) / 2)

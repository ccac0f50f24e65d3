"""A primal-dual interior-point start for the dual Newton solver (``solve_dual_batch``).

Smoothing Newton from lambda = 0 (``newton.SemismoothNewton``) learns the active set a few
generators a step: on the chairs a trained decoder predicts (14 parts, ~110 interface vertices,
~550 generators) it takes a median 25 and up to 300 Newton steps, and ``vmap`` runs them in
lock step. Mehrotra's predictor-corrector method on the relaxed primal::

    min_x>=0  (1/2) x.Q x + (rho/2) |A x + w|^2,   Q = diag(q): eps for the rays, 2 for tension

moves every generator at once and takes 12 to 30 iterations on those chairs, whatever the
active set. Each iteration eliminates x and the bound multipliers z, leaving normal equations
in the 6P wrench multipliers lambda = rho (A x + w) with the dual Hessian's structure:
``I / rho + A diag(1 / (q + z / x)) A^T`` (``problem.weighted_hessian``), factorised once and
solved twice (predictor, corrector).

The interior point's lambda is not accurate enough for the dual's active set itself (its
residual is measured in force units, and lambda is rho = 1e6 times the residual). So the start
reads the active set S off the complementary pairs instead (x_j > z_j) and solves the dual's
stationarity on it exactly: lambda_S = (I / rho + sum_S a a^T / q)^{-1} w, one more Cholesky
solve. From there semismooth Newton (mu = 0) ends in 1-10 steps (3 at most on the bench's
chairs), and it is Newton's root that the MOI and the implicit gradient use, so the start
changes the path to the root, not the root.
"""

from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp

from jaxstruct.physics.solver.problem import (DualProblem, contact_wrenches, dual_objective, factor_hessian,
                                              generator_rates, solve_factored, solve_hessian, weighted_hessian)


class InteriorPointStart(NamedTuple):
    """multipliers: (P, 6) the start for Newton; iterations: () interior-point iterations."""

    multipliers: jnp.ndarray
    iterations: jnp.ndarray


def _max_step(value: jnp.ndarray, change: jnp.ndarray, used: jnp.ndarray) -> jnp.ndarray:
    """The largest t <= 1 with value + t change >= 0 on the used entries."""
    falling = used & (change < 0)
    ratio = jnp.where(falling, -value / jnp.where(falling, change, -1.0), jnp.inf)
    return jnp.minimum(1.0, jnp.min(ratio))


def interior_point_start(problem: DualProblem, max_steps: int = 60, tol: float = 1e-14) -> InteriorPointStart:
    """Mehrotra's method on the relaxed primal until its residuals (normalised forces) and mean
    complementarity are below ``tol`` or ``max_steps`` iterations, then the exact dual root on
    its active set. One problem; ``vmap`` it for a batch."""
    used = problem.curvature > 0
    q = 1 / jnp.where(used, problem.curvature, 1.0)
    n_used = jnp.maximum(jnp.sum(used), 1)

    def a_transpose(lam):
        return -generator_rates(lam, problem)  # a_j . lambda, (V, 5)

    def residuals(x, z, lam):
        dual = jnp.where(used, q * x + a_transpose(lam) - z, 0.0)
        primal = contact_wrenches(x, problem) + problem.gravity - lam / problem.penalty
        return dual, primal

    def direction(factored, weight, x, z, dual, primal, complementarity):
        # Newton on (Q x + A^T lam - z = 0, A x + w - lam / rho = 0, x z = complementarity),
        # x and z eliminated: (I / rho + A W A^T) d_lam = primal + A W (-dual - c / x)
        safe_x = jnp.where(used, x, 1.0)
        free = jnp.where(used, weight * (-dual - complementarity / safe_x), 0.0)
        d_lam = solve_factored(factored, primal + contact_wrenches(free, problem))
        d_x = jnp.where(used, weight * (-dual - complementarity / safe_x - a_transpose(d_lam)), 0.0)
        d_z = jnp.where(used, (-complementarity - z * d_x) / safe_x, 0.0)
        return d_x, d_z, d_lam

    def iterate(carry):
        k, x, z, lam, dual, primal, _ = carry
        gap = jnp.sum(x * z) / n_used
        weight = jnp.where(used, 1 / (q + z / jnp.where(used, x, 1.0)), 0.0)
        # factorised once for both solves; the same matrix factorised twice in a vmapped while
        # loop left XLA's CPU runtime waiting forever here (jaxlib 0.10.2, its Eigen thread pool)
        factored = factor_hessian(weighted_hessian(problem, weight))
        d_x, d_z, d_lam = direction(factored, weight, x, z, dual, primal, x * z)  # predictor
        t = jnp.minimum(_max_step(x, d_x, used), _max_step(z, d_z, used))
        predicted = jnp.sum((x + t * d_x) * (z + t * d_z)) / n_used
        centering = jnp.where(gap > 0, (predicted / jnp.where(gap > 0, gap, 1.0)) ** 3, 0.0)
        d_x, d_z, d_lam = direction(factored, weight, x, z, dual, primal,
                                    x * z + d_x * d_z - centering * gap)  # corrector
        t = 0.99 * jnp.minimum(_max_step(x, d_x, used), _max_step(z, d_z, used))
        x, z, lam = x + t * d_x, z + t * d_z, lam + t * d_lam
        dual, primal = residuals(x, z, lam)
        # the dual residual q x + A^T lam - z rounds at about eps |lam|: measured relative to |lam|, or a
        # shape with large multipliers (one far from equilibrium) never meets tol and holds the
        # whole vmapped batch at max_steps
        dual_scale = jnp.maximum(1.0, jnp.max(jnp.abs(lam)))
        error = jnp.maximum(jnp.maximum(jnp.max(jnp.abs(primal)), jnp.max(jnp.abs(dual)) / dual_scale),
                            jnp.sum(x * z) / n_used)
        return k + 1, x, z, lam, dual, primal, ~(error >= tol)  # a NaN stops too

    # x = z = 1 / sqrt(n) for n generators: the forces share a weight of 1 (normalised units),
    # and this start between 1 / n and 1 took 1-5 fewer iterations at the batch's slowest shape
    # than x = z = 1 on the saved chairs
    start = used * jax.lax.rsqrt(n_used.astype(problem.gravity.dtype))
    lam = jnp.zeros_like(problem.gravity)
    init = (jnp.asarray(0), start, start, lam, *residuals(start, start, lam), jnp.asarray(False))
    k, x, z, lam, _, _, _ = jax.lax.while_loop(lambda c: (c[0] < max_steps) & ~c[-1], iterate, init)
    active = used & (x > z)
    on_active_set = solve_hessian(weighted_hessian(problem, jnp.where(active, problem.curvature, 0.0)), problem.gravity)
    # the best start by the dual objective: on the active set, the interior point's own, or
    # lambda = 0 where neither is finite
    candidates = [on_active_set, lam, jnp.zeros_like(lam)]
    values = jnp.stack([dual_objective(c, problem) for c in candidates])
    values = jnp.where(jnp.isfinite(values), values, jnp.inf)
    best = jnp.argmin(values)
    return InteriorPointStart(jnp.select([best == i for i in range(3)], candidates), k)

"""The dual problem of the relaxed Measure of Infeasibility: its data, value, gradient and Hessian.

Primal (normalised units: forces / total weight W, lever arms / length scale L). At each
interface vertex the force on part_b (the opposite on part_a) is::

    F = sum_j beta_j (n + alpha (±t1 ± t2)) - s n,     beta_j >= 0, s >= 0

the four rays span exactly Whiting's friction pyramid ``|f_t1|, |f_t2| <= alpha * compression``
with compression ``c = sum_j beta_j`` and tension ``s``. With x = (beta, s) per vertex, A the map to
part wrenches (force; torque about the centroid, r × F), w the gravity wrenches::

    min_x>=0  sum s^2 + (eps/2) |beta|^2 + (rho/2) |A x + w|^2

``eps`` makes the solution unique, ``rho`` penalises the equilibrium residual (so the problem is
always finite, even when equilibrium is impossible). Its dual is unconstrained, strongly concave
and piecewise quadratic in the 6 P multipliers lambda; we minimise its negative::

    phi(lambda) = -lambda.w + |lambda|^2 / (2 rho) + sum_j relu(-a_j.lambda)^2 / (2 q_j)

(q = eps for beta, 2 for s), whose root of grad phi gives x_j = relu(-a_j.lambda) / q_j and the
residual A x + w = lambda / rho.

``DualProblem.slack_offset`` o_j shifts every slack (relu(-a_j.lambda + o_j)): zero for the
relaxed problem; the exact polish (``polish``) uses it for its proximal terms.

``dual_problem`` builds it from a ``ForceSystem``; ``newton`` finds its root, ``adjoint``
differentiates that root, ``root_find`` ties them together.
"""

from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp

from jaxstruct.physics.force_model import FRICTION_COEFFICIENT, ForceSystem

N_GENERATORS = 5  # four friction-pyramid rays, then tension


class Relaxation(NamedTuple):
    """Relaxation and solver settings (normalised units). The defaults are for float64."""

    alpha: float = FRICTION_COEFFICIENT  # friction coefficient
    penalty: float = 1e6  # rho, on the normalised equilibrium residual
    regularization: float = 1e-6  # eps, on the friction-ray coefficients
    grad_tol: float = 1e-9  # stop when |grad phi|_inf (a force / total weight) is below this
    stall_decrement: float = 1e-15  # or when the Newton decrement is below this times |phi|
    max_steps: int = 100
    bisections: int = 24  # exact line search
    # the exact polish after the relaxed solve (``polish.polish_dual``; ``PhysicsConfig.exact``):
    # at most this many proximal rounds, each of at most ``polish_steps`` Newton steps, until a
    # round reaches its root having changed sum s^2 by at most polish_rtol * sum s^2 + polish_atol
    polish_rounds: int = 4
    polish_steps: int = 16
    polish_rtol: float = 1e-10
    polish_atol: float = 1e-24
    polish_stall_decrement: float = 1e-20  # the rounds' stall_decrement
    # exact equilibrium reached: |A x + w|_inf at most polish_residual_drop times the relaxed
    # residual, or at most polish_residual_floor (the rounds' rounding floor is ~1e-10 |lambda|)
    polish_residual_drop: float = 1e-2
    polish_residual_floor: float = 1e-8


class DualProblem(NamedTuple):
    """One shape's dual (P parts, V vertices); everything normalised.

    generators: (V, 5, 3) force directions on part_b; arm_a, arm_b: (V, 3) lever arms / L (zero
    at the ground); part_a, part_b: (V,) int, P = ground; curvature: (V, 5) 1 / q_j, zero for
    inactive vertices; gravity: (P, 6) gravity wrench / W (zero for inactive parts);
    penalty: () rho; slack_offset: (V, 5) o_j added to every slack (zero but in the polish).
    """

    generators: jnp.ndarray
    arm_a: jnp.ndarray
    arm_b: jnp.ndarray
    part_a: jnp.ndarray
    part_b: jnp.ndarray
    curvature: jnp.ndarray
    gravity: jnp.ndarray
    penalty: jnp.ndarray
    slack_offset: jnp.ndarray


def pyramid_generators(normals, tangents, alpha: float) -> jnp.ndarray:
    """Force directions (V, 5, 3): n + alpha (±t1 ± t2) for the 4 rays, then -n for tension."""
    t1, t2 = tangents[:, 0], tangents[:, 1]
    rays = [normals + alpha * (s1 * t1 + s2 * t2) for s1 in (1.0, -1.0) for s2 in (1.0, -1.0)]
    return jnp.stack(rays + [-normals], axis=1)


def _with_ground_row(lam):
    return jnp.concatenate([lam, jnp.zeros((1, 6), lam.dtype)])


def _side_velocity(lam_ext, part, arm):
    """J^T lambda for one side of each vertex: lambda_F + lambda_tau × r, (V, 3)."""
    return lam_ext[part, :3] + jnp.cross(lam_ext[part, 3:], arm)


def generator_rates(lam: jnp.ndarray, problem: DualProblem) -> jnp.ndarray:
    """-a_j . lambda for every generator, (V, 5): the part of the slack linear in lambda."""
    lam_ext = _with_ground_row(lam)
    rel = _side_velocity(lam_ext, problem.part_b, problem.arm_b) - _side_velocity(lam_ext, problem.part_a, problem.arm_a)
    return -jnp.einsum("vjk,vk->vj", problem.generators, rel)


def generator_slack(lam: jnp.ndarray, problem: DualProblem) -> jnp.ndarray:
    """m_j = -a_j . lambda + o_j for every generator, (V, 5); the generator is active where m_j > 0."""
    return generator_rates(lam, problem) + problem.slack_offset


def smoothed_relu(y: jnp.ndarray, mu: jnp.ndarray) -> tuple[jnp.ndarray, jnp.ndarray]:
    """``(r, dr/dy)`` with r = (y + sqrt(y^2 + 4 mu^2)) / 2, the central-path point of
    ``r >= 0, r - y >= 0, r (r - y) = mu^2``; exactly ``relu`` (derivative: step, 1 at 0) for mu = 0."""
    smooth = mu > 0
    root = jnp.sqrt(jnp.where(smooth, y**2 + 4 * mu**2, 1.0))  # no sqrt(0): its gradient is inf
    value = jnp.where(smooth, (y + root) / 2, jax.nn.relu(y))
    slope = jnp.where(smooth, 0.5 * (1 + y / root), (y >= 0).astype(y.dtype))
    return value, slope


def primal_from_dual(lam: jnp.ndarray, problem: DualProblem, mu=0.0) -> jnp.ndarray:
    """Generator coefficients x = (beta_1..4, s), (V, 5); mu > 0 gives the smoothed ones."""
    value, _ = smoothed_relu(problem.curvature * generator_slack(lam, problem), jnp.asarray(mu))
    return jnp.where(problem.curvature > 0, value, 0.0)


def contact_wrenches(x: jnp.ndarray, problem: DualProblem) -> jnp.ndarray:
    """A x: the wrench (force; torque / L) the contact forces x (V, 5) put on each part, (P, 6)."""
    n_parts = problem.gravity.shape[0]
    force = jnp.einsum("vj,vjk->vk", x, problem.generators)  # on part_b
    on_b = jnp.concatenate([force, jnp.cross(problem.arm_b, force)], axis=1)
    on_a = -jnp.concatenate([force, jnp.cross(problem.arm_a, force)], axis=1)
    total = (jax.ops.segment_sum(on_b, problem.part_b, n_parts + 1)
             + jax.ops.segment_sum(on_a, problem.part_a, n_parts + 1))
    return total[:n_parts]


def dual_objective(lam: jnp.ndarray, problem: DualProblem) -> jnp.ndarray:
    """phi(lambda), the negated dual function (convex)."""
    slack = jax.nn.relu(generator_slack(lam, problem))
    return (-jnp.sum(lam * problem.gravity) + jnp.sum(lam**2) / (2 * problem.penalty)
            + 0.5 * jnp.sum(problem.curvature * slack**2))


def dual_gradient(lam: jnp.ndarray, problem: DualProblem, mu=0.0) -> jnp.ndarray:
    """grad phi = lambda / rho - (A x(lambda) + w), (P, 6); smoothed for mu > 0."""
    x = primal_from_dual(lam, problem, mu)
    return lam / problem.penalty - contact_wrenches(x, problem) - problem.gravity


def _cross_matrix(r):
    zero = jnp.zeros_like(r[..., 0])
    return jnp.stack([jnp.stack([zero, -r[..., 2], r[..., 1]], -1),
                      jnp.stack([r[..., 2], zero, -r[..., 0]], -1),
                      jnp.stack([-r[..., 1], r[..., 0], zero], -1)], -2)


def dual_hessian(lam: jnp.ndarray, problem: DualProblem, mu=0.0, strict: bool = False) -> jnp.ndarray:
    """Generalised Hessian of phi, (6P, 6P): I / rho + sum over active generators a a^T / q
    (for mu > 0 every generator, weighted by the smoothed relu's slope). A generator exactly at
    its kink counts as active unless ``strict`` (autodiff's convention, used by the adjoint)."""
    slack = problem.curvature * generator_slack(lam, problem)
    _, slope = smoothed_relu(slack, jnp.asarray(mu))
    if strict:
        slope = slope * (slack > 0)
    return weighted_hessian(problem, problem.curvature * slope)


def _small_matmul(a: jnp.ndarray, b: jnp.ndarray) -> jnp.ndarray:
    """a (..., i, k) @ b (..., k, j) for a small k, as k broadcast products: XLA's CPU backend
    runs batched dots of 3x3 and 6x3 matrices several times slower than the fused products."""
    return sum(a[..., :, k, None] * b[..., None, k, :] for k in range(a.shape[-1]))


def weighted_hessian(problem: DualProblem, weights: jnp.ndarray) -> jnp.ndarray:
    """I / rho + sum_j weights_j a_j a_j^T, (6P, 6P), for generator weights (V, 5): the dual
    Hessian (weights: curvature times the relu's slope) and the interior-point start's normal
    equations (weights: 1 / (q + z / x)) alike.

    Assembled from 6x6 blocks per vertex with scatter-adds (jraph style), never from a dense A:
    half of each side's diagonal block and the (part_a, part_b) block are summed into C, and
    H = C + C^T + I / rho (the (part_b, part_a) block is the transpose of the (part_a, part_b) one).
    """
    n_parts = problem.gravity.shape[0]
    g = problem.generators
    m = _small_matmul(jnp.swapaxes(g * weights[..., None], -1, -2), g)  # (V, 3, 3): sum_j w_j g_j g_j^T
    eye = jnp.broadcast_to(jnp.eye(3, dtype=weights.dtype), m.shape)
    jac_b = jnp.concatenate([eye, _cross_matrix(problem.arm_b)], axis=1)  # (V, 6, 3)
    jac_a = -jnp.concatenate([eye, _cross_matrix(problem.arm_a)], axis=1)
    m_a, m_b = _small_matmul(jac_a, m), _small_matmul(jac_b, m)
    jac_a_t, jac_b_t = jnp.swapaxes(jac_a, -1, -2), jnp.swapaxes(jac_b, -1, -2)
    blocks = jnp.concatenate([_small_matmul(m_a, jac_a_t) / 2, _small_matmul(m_b, jac_b_t) / 2,
                              _small_matmul(m_a, jac_b_t)])
    stride = n_parts + 1
    index = jnp.concatenate([problem.part_a * (stride + 1), problem.part_b * (stride + 1),
                             problem.part_a * stride + problem.part_b])
    half = jax.ops.segment_sum(blocks, index, stride**2).reshape(stride, stride, 6, 6)
    half = half[:n_parts, :n_parts].transpose(0, 2, 1, 3).reshape(6 * n_parts, 6 * n_parts)
    return half + half.T + jnp.eye(6 * n_parts, dtype=weights.dtype) / problem.penalty


def factor_hessian(hess: jnp.ndarray):
    """A Jacobi-scaled Cholesky factorisation of H (6P, 6P), for ``solve_factored``.

    The scaling matters: diagonal entries range from 1 / rho to 1 / eps."""
    scale = jax.lax.rsqrt(jnp.diagonal(hess))
    return jax.scipy.linalg.cho_factor(hess * scale[:, None] * scale[None, :], lower=True), scale


def solve_factored(factored, rhs: jnp.ndarray) -> jnp.ndarray:
    """H^{-1} rhs for rhs (P, 6), given ``factor_hessian(H)``."""
    factor, scale = factored
    return (jax.scipy.linalg.cho_solve(factor, rhs.reshape(-1) * scale) * scale).reshape(rhs.shape)


def solve_hessian(hess: jnp.ndarray, rhs: jnp.ndarray) -> jnp.ndarray:
    """H^{-1} rhs for H (6P, 6P) and rhs (P, 6), by a Jacobi-scaled Cholesky solve."""
    return solve_factored(factor_hessian(hess), rhs)


def scales(weights: jnp.ndarray, centroids: jnp.ndarray, active: jnp.ndarray):
    """Total weight W and length scale L of the active parts (both differentiable): weights (P,),
    centroids (P, 3), active (P,) bool → ``(W, L)``, L = sqrt(centroid spread + mean part size^2)."""
    weight = jnp.sum(jnp.where(active, weights, 0.0))
    n = jnp.maximum(jnp.sum(active), 1)
    mean = jnp.sum(jnp.where(active[:, None], centroids, 0.0), axis=0) / n
    spread = jnp.sum(jnp.where(active, jnp.sum((centroids - mean) ** 2, axis=1), 0.0)) / n
    size = jnp.sum(jnp.where(active, jnp.cbrt(jnp.maximum(weights, 1e-30)), 0.0)) / n
    # no active part (nothing grounded, or a padding shape): unit scales keep the solve finite
    length = jnp.sqrt(jnp.where(jnp.any(active), spread + size**2, 1.0))
    return jnp.maximum(weight, 1e-30), length


def dual_problem(system: ForceSystem, relax: Relaxation) -> tuple[DualProblem, jnp.ndarray, jnp.ndarray]:
    """The normalised dual of a force system, with its weight and length scales."""
    weight, length = scales(system.weights, system.centroids, system.part_active)
    centroids_ext = jnp.concatenate([system.centroids, jnp.zeros((1, 3), system.centroids.dtype)])
    n_parts = system.centroids.shape[0]

    def arm(part):
        r = (system.vertices - centroids_ext[part]) / length
        return jnp.where((part < n_parts)[:, None], r, 0.0)

    q_inv = jnp.array([1 / relax.regularization] * 4 + [0.5], system.vertices.dtype)
    curvature = jnp.where(system.vert_mask[:, None], q_inv[None, :], 0.0)
    gravity_force = jnp.where(system.part_active, -system.weights / weight, 0.0)
    gravity = jnp.zeros((n_parts, 6), system.vertices.dtype).at[:, 1].set(gravity_force)
    problem = DualProblem(generators=pyramid_generators(system.normals, system.tangents, relax.alpha),
                          arm_a=arm(system.part_a), arm_b=arm(system.part_b),
                          part_a=system.part_a, part_b=system.part_b, curvature=curvature,
                          gravity=gravity, penalty=jnp.asarray(relax.penalty, system.vertices.dtype),
                          slack_offset=jnp.zeros_like(curvature))
    return problem, weight, length

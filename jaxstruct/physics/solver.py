"""The relaxed Measure of Infeasibility as a dual root find (semismooth Newton, optimistix).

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
residual A x + w = lambda / rho. Semismooth Newton with an exact line search solves it in a few
tens of steps; ``optimistix.ImplicitAdjoint`` differentiates lambda* by the implicit function
theorem.
"""

from __future__ import annotations

import functools
from typing import Any, Callable, NamedTuple

import equinox as eqx
import jax
import jax.numpy as jnp
import lineax as lx
import optimistix as optx

N_GENERATORS = 5  # four friction-pyramid rays, then tension


class Relaxation(NamedTuple):
    """Solver settings (normalised units). The defaults are for float64."""

    alpha: float = 0.7  # friction coefficient
    penalty: float = 1e6  # rho, on the normalised equilibrium residual
    regularization: float = 1e-6  # eps, on the friction-ray coefficients
    grad_tol: float = 1e-9  # stop when |grad phi|_inf (a force / total weight) is below this
    stall_decrement: float = 1e-15  # or when the Newton decrement is below this times |phi|
    max_steps: int = 100
    bisections: int = 24  # exact line search


class DualProblem(NamedTuple):
    """One shape's dual (P parts, V vertices); everything normalised.

    generators: (V, 5, 3) force directions on part_b; arm_a, arm_b: (V, 3) lever arms / L (zero
    at the ground); part_a, part_b: (V,) int, P = ground; curvature: (V, 5) 1 / q_j, zero for
    inactive vertices; gravity: (P, 6) gravity wrench / W (zero for inactive parts);
    penalty: () rho.
    """

    generators: jnp.ndarray
    arm_a: jnp.ndarray
    arm_b: jnp.ndarray
    part_a: jnp.ndarray
    part_b: jnp.ndarray
    curvature: jnp.ndarray
    gravity: jnp.ndarray
    penalty: jnp.ndarray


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


def generator_slack(lam: jnp.ndarray, problem: DualProblem) -> jnp.ndarray:
    """m_j = -a_j . lambda for every generator, (V, 5); the generator is active where m_j > 0."""
    lam_ext = _with_ground_row(lam)
    rel = _side_velocity(lam_ext, problem.part_b, problem.arm_b) - _side_velocity(lam_ext, problem.part_a, problem.arm_a)
    return -jnp.einsum("vjk,vk->vj", problem.generators, rel)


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
    its kink counts as active unless ``strict`` (autodiff's convention, used by the adjoint).

    Assembled from 6x6 blocks per vertex with scatter-adds (jraph style), never from a dense A.
    """
    n_parts = problem.gravity.shape[0]
    slack = problem.curvature * generator_slack(lam, problem)
    _, slope = smoothed_relu(slack, jnp.asarray(mu))
    if strict:
        slope = slope * (slack > 0)
    active = problem.curvature * slope
    m = jnp.einsum("vj,vjk,vjl->vkl", active, problem.generators, problem.generators)  # (V, 3, 3)
    eye = jnp.broadcast_to(jnp.eye(3, dtype=lam.dtype), m.shape)
    jac_b = jnp.concatenate([eye, _cross_matrix(problem.arm_b)], axis=1)  # (V, 6, 3)
    jac_a = -jnp.concatenate([eye, _cross_matrix(problem.arm_a)], axis=1)
    sides = ((problem.part_a, jac_a), (problem.part_b, jac_b))
    pair_index = jnp.concatenate([r * (n_parts + 1) + c for r, _ in sides for c, _ in sides])
    pair_block = jnp.concatenate([jnp.einsum("vik,vkl,vjl->vij", jr, m, jc) for _, jr in sides for _, jc in sides])
    blocks = jax.ops.segment_sum(pair_block, pair_index, (n_parts + 1) ** 2).reshape(n_parts + 1, n_parts + 1, 6, 6)
    hess = blocks[:n_parts, :n_parts].transpose(0, 2, 1, 3).reshape(6 * n_parts, 6 * n_parts)
    return hess + jnp.eye(6 * n_parts, dtype=lam.dtype) / problem.penalty


def solve_hessian(hess: jnp.ndarray, rhs: jnp.ndarray) -> jnp.ndarray:
    """H^{-1} rhs for H (6P, 6P) and rhs (P, 6), by a Jacobi-scaled Cholesky solve.

    The scaling matters: diagonal entries range from 1 / rho to 1 / eps."""
    scale = jax.lax.rsqrt(jnp.diagonal(hess))
    factor = jax.scipy.linalg.cho_factor(hess * scale[:, None] * scale[None, :], lower=True)
    return (jax.scipy.linalg.cho_solve(factor, rhs.reshape(-1) * scale) * scale).reshape(rhs.shape)


def newton_direction(lam: jnp.ndarray, grad: jnp.ndarray, problem: DualProblem, mu=0.0) -> jnp.ndarray:
    """-H^{-1} grad, (P, 6)."""
    return solve_hessian(dual_hessian(lam, problem, mu), -grad)


class _NewtonState(eqx.Module):
    mu: jnp.ndarray  # smoothing of the current step; 0 once on the exact problem
    grad_norm: jnp.ndarray  # of the exact gradient
    decrement: jnp.ndarray  # of an exact step taken at rounding level (so the solve ends), else inf
    step_length: jnp.ndarray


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


class SemismoothNewton(optx.AbstractRootFinder):
    """Smoothing then semismooth Newton for grad phi = 0, with an exact line search on phi.

    ``args`` is the ``DualProblem``; ``fn`` is ``dual_gradient`` (used by the implicit adjoint).
    Plain semismooth Newton from lambda = 0 adds one active generator per step (each new one
    brings a curvature 1 / eps that stops the line search at its kink). So the first steps follow
    the central path of the complementarity (relu smoothed by ``mu``, divided by ``mu_factor``
    whenever the smoothed gradient is below ``mu``); below ``mu_min`` the steps are exact
    semismooth Newton steps, which end in a step or two once the active set is right.
    Stops when mu = 0 and |grad phi|_inf < atol, or when the Newton decrement is at the rounding
    level of phi (``stall_decrement * |phi|``). On infeasible shapes (large multipliers) the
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
        return _NewtonState(mu=jnp.asarray(mu, y.dtype), grad_norm=inf, decrement=inf, step_length=inf)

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
        new_state = _NewtonState(mu=next_mu, grad_norm=self.norm(dual_gradient(new_y, problem)),
                                 decrement=jnp.where((mu > 0) | ~at_rounding, jnp.inf, decrement),
                                 step_length=t)
        return new_y, new_state, None

    def terminate(self, fn, y, args, options, state, tags):
        converged = state.grad_norm < self.atol
        # Newton decrement at rounding level: no further progress is possible in this precision.
        stalled = jnp.isfinite(state.decrement)
        return (state.mu == 0) & (converged | stalled), optx.RESULTS.successful

    def postprocess(self, fn, y, aux, args, options, state, tags, result):
        return y, aux, {}


class DualSolution(NamedTuple):
    multipliers: jnp.ndarray  # (P, 6)
    num_steps: jnp.ndarray  # ()
    status: jnp.ndarray  # () int: optimistix RESULTS index, 0 = successful


def solve_dual(problem: DualProblem, relax: Relaxation = Relaxation(), adjoint: str = "hessian") -> DualSolution:
    """Root of grad phi; differentiable in ``problem`` by implicit differentiation.

    ``adjoint="optimistix"``: ``optx.ImplicitAdjoint`` with a lineax Cholesky solve (it
    materialises the Jacobian of grad phi with 6P forward passes). ``"hessian"`` (default):
    the same implicit function theorem with the block-assembled Hessian at lambda*, one
    Cholesky and one VJP, several times cheaper. Both give the same gradients (tested).
    """
    if adjoint == "optimistix":
        return _root_find(problem, relax, optx.ImplicitAdjoint(linear_solver=lx.Cholesky()))
    if adjoint != "hessian":
        raise ValueError(f"unknown adjoint {adjoint!r} (expected 'hessian' or 'optimistix')")
    return _solve_dual_hessian_adjoint(problem, relax)


def _root_find_from(problem: DualProblem, relax: Relaxation, adjoint, lam0, mu0, max_steps: int):
    """``(solution, final smoothing level)`` of optimistix's root find from (lam0, mu0)."""
    solver = SemismoothNewton(rtol=0.0, atol=relax.grad_tol, bisections=relax.bisections,
                              stall_decrement=relax.stall_decrement)
    tags = frozenset({lx.symmetric_tag, lx.positive_semidefinite_tag})
    sol = optx.root_find(dual_gradient, solver, lam0, args=problem, max_steps=max_steps, throw=False,
                         tags=tags, adjoint=adjoint, options={"mu": mu0})
    return DualSolution(sol.value, sol.stats["num_steps"], status_index(sol.result)), sol.state.mu


def _root_find(problem: DualProblem, relax: Relaxation, adjoint) -> DualSolution:
    mu0 = jnp.asarray(SemismoothNewton.mu_start, problem.gravity.dtype)
    return _root_find_from(problem, relax, adjoint, jnp.zeros_like(problem.gravity), mu0, relax.max_steps)[0]


@functools.partial(jax.custom_vjp, nondiff_argnums=(1,))
def _solve_dual_hessian_adjoint(problem: DualProblem, relax: Relaxation) -> DualSolution:
    return _root_find(problem, relax, optx.RecursiveCheckpointAdjoint())


def _hessian_adjoint_fwd(problem, relax):
    solution = _solve_dual_hessian_adjoint(problem, relax)
    return solution, (solution.multipliers, problem)


def _hessian_adjoint_bwd(relax, residuals, cotangent):
    # grad phi(lambda*(p), p) = 0  =>  d lambda* = -H^{-1} d_p grad phi, so the pull-back of
    # lambda_bar is -(d_p grad phi)^T H^{-1} lambda_bar.
    lam, problem = residuals
    u = solve_hessian(dual_hessian(lam, problem, strict=True), cotangent.multipliers)
    _, pullback = jax.vjp(lambda p: dual_gradient(lam, p), problem)
    (problem_bar,) = pullback(-u)
    return (problem_bar,)


_solve_dual_hessian_adjoint.defvjp(_hessian_adjoint_fwd, _hessian_adjoint_bwd)


class BatchSchedule(NamedTuple):
    """How ``solve_dual_batch`` spends Newton steps on a batch of R shapes.

    ``vmap`` runs a while loop in lock step, so one slow shape makes the whole batch pay its
    steps. Every shape first gets ``first_steps``; then, while some shape has neither converged
    nor used ``relax.max_steps``, the first ``straggler_rows`` such shapes (in batch order)
    continue for ``more_steps``, each from where it stopped and at its smoothing level. A shape
    ends after at most ``max_steps + more_steps - 1`` steps.
    """

    first_steps: int = 16
    straggler_rows: int = 2
    more_steps: int = 16


@functools.partial(jax.custom_vjp, nondiff_argnums=(1, 2))
def solve_dual_batch(problems: DualProblem, relax: Relaxation = Relaxation(),
                     schedule: BatchSchedule = BatchSchedule()) -> DualSolution:
    """``vmap(solve_dual)`` of R problems (a leading axis on every field) on ``schedule``'s
    budget: the same solutions (every shape still runs to convergence or ``max_steps``) and the
    same implicit gradient (``"hessian"`` adjoint), shape by shape."""
    n_rows = problems.gravity.shape[0]
    adjoint = optx.RecursiveCheckpointAdjoint()

    def run(steps):
        return jax.vmap(lambda p, lam, mu: _root_find_from(p, relax, adjoint, lam, mu, steps))

    dtype = problems.gravity.dtype
    solution, mu = run(min(schedule.first_steps, relax.max_steps))(
        problems, jnp.zeros_like(problems.gravity), jnp.full(n_rows, SemismoothNewton.mu_start, dtype))
    n_more = min(schedule.straggler_rows, n_rows)
    if n_more <= 0 or schedule.more_steps <= 0 or schedule.first_steps >= relax.max_steps:
        return solution
    stopped_early = status_index(optx.RESULTS.nonlinear_max_steps_reached)

    def pending(solution):
        return (solution.status == stopped_early) & (solution.num_steps < relax.max_steps)

    def another_pass(carry):
        solution, mu = carry
        waiting = pending(solution)
        rows = jnp.argsort(~waiting, stable=True)[:n_more]  # waiting rows first, in batch order
        more, more_mu = run(schedule.more_steps)(jax.tree.map(lambda x: x[rows], problems),
                                                 solution.multipliers[rows], mu[rows])
        redo = waiting[rows]

        def merge(old, new):
            mask = redo.reshape((-1,) + (1,) * (new.ndim - 1))
            return old.at[rows].set(jnp.where(mask, new, old[rows]))

        merged = DualSolution(multipliers=merge(solution.multipliers, more.multipliers),
                              num_steps=merge(solution.num_steps, solution.num_steps[rows] + more.num_steps),
                              status=merge(solution.status, more.status))
        return merged, merge(mu, more_mu)

    solution, _ = jax.lax.while_loop(lambda carry: jnp.any(pending(carry[0])), another_pass, (solution, mu))
    return solution


def _batch_fwd(problems, relax, schedule):
    solution = solve_dual_batch(problems, relax, schedule)
    return solution, (solution.multipliers, problems)


def _batch_bwd(relax, schedule, residuals, cotangent):
    lam, problems = residuals
    return (jax.vmap(lambda l, p, c: _hessian_adjoint_bwd(relax, (l, p), DualSolution(c, None, None))[0])(
        lam, problems, cotangent.multipliers),)


solve_dual_batch.defvjp(_batch_fwd, _batch_bwd)


def status_index(result: Any) -> jnp.ndarray:
    return jnp.asarray(result._value)


def status_message(index: int) -> str:
    """The name of a status index: 'successful', 'max_steps_reached', 'nonlinear_divergence', ..."""
    for name, item in optx.RESULTS._name_to_item.items():
        if int(item._value) == int(index):
            return name
    return f"status {int(index)}"

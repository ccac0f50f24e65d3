"""Root finding on the dual: ``solve_dual`` for one problem, ``solve_dual_batch`` for R at once.

Both run ``newton.SemismoothNewton`` through ``optimistix.root_find`` (from lambda = 0, or, in
the batch, from an interior-point start: ``interior_point``) and differentiate the root by the
implicit function theorem (``adjoint``).
"""

from __future__ import annotations

import functools
from typing import NamedTuple

import jax
import jax.numpy as jnp
import lineax as lx
import optimistix as optx

from jaxstruct.physics.solver.adjoint import implicit_pullback
from jaxstruct.physics.solver.interior_point import interior_point_start
from jaxstruct.physics.solver.newton import SemismoothNewton
from jaxstruct.physics.solver.problem import DualProblem, Relaxation, dual_gradient


class DualSolution(NamedTuple):
    multipliers: jnp.ndarray  # (P, 6)
    num_steps: jnp.ndarray  # ()
    status: jnp.ndarray  # () int: ``status_index`` of the optimistix result, 0 = successful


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


def newton_root_find(problem: DualProblem, relax: Relaxation, lam0: jnp.ndarray, mu0, max_steps: int) -> DualSolution:
    """The root find from (lam0 (P, 6), smoothing mu0), at most ``max_steps`` steps, with no
    implicit adjoint (the exact polish's rounds, whose gradient is not taken)."""
    mu0 = jnp.asarray(mu0, problem.gravity.dtype)
    return _root_find_from(problem, relax, optx.RecursiveCheckpointAdjoint(), lam0, mu0, max_steps)[0]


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
    lam, problem = residuals
    return (implicit_pullback(lam, problem, cotangent.multipliers),)


_solve_dual_hessian_adjoint.defvjp(_hessian_adjoint_fwd, _hessian_adjoint_bwd)


START_MODES = ("interior_point", "smoothing")


class BatchSchedule(NamedTuple):
    """How ``solve_dual_batch`` spends Newton steps on a batch of R shapes.

    ``start``: where Newton starts. ``"interior_point"`` (the default): at
    ``interior_point.interior_point_start``'s multipliers, exact Newton (mu = 0) from there;
    ``"smoothing"``: at lambda = 0 on the smoothing path (``newton.SemismoothNewton``), as
    ``solve_dual`` does. ``vmap`` runs a while loop in lock step, so one slow shape makes the
    whole batch pay its steps. Every shape first gets ``first_steps`` Newton steps (None: 6 from
    the interior point, 16 on the smoothing path); then, while some shape has neither converged
    nor used ``relax.max_steps``, the first ``straggler_rows`` such shapes (in batch order)
    continue for ``more_steps``, each from where it stopped and at its smoothing level. A shape
    ends after at most ``max_steps + more_steps - 1`` Newton steps.
    """

    first_steps: int | None = None
    straggler_rows: int = 2
    more_steps: int = 16
    start: str = "interior_point"
    start_steps: int = 60  # interior-point iterations at most
    start_tol: float = 1e-14  # the interior point's residuals and mean complementarity

    def newton_first_steps(self) -> int:
        if self.start not in START_MODES:
            raise ValueError(f"unknown solver start {self.start!r} (expected one of {', '.join(START_MODES)})")
        if self.first_steps is not None:
            return self.first_steps
        return 6 if self.start == "interior_point" else 16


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
    first_steps = schedule.newton_first_steps()
    if schedule.start == "interior_point":
        # the start is a point, not part of the function: the implicit gradient is the root's
        start = jax.vmap(lambda p: interior_point_start(p, schedule.start_steps, schedule.start_tol))(
            jax.lax.stop_gradient(problems))
        lam0, mu0 = start.multipliers, jnp.zeros(n_rows, dtype)
    else:
        lam0, mu0 = jnp.zeros_like(problems.gravity), jnp.full(n_rows, SemismoothNewton.mu_start, dtype)
    solution, mu = run(min(first_steps, relax.max_steps))(problems, lam0, mu0)
    n_more = min(schedule.straggler_rows, n_rows)
    if n_more <= 0 or schedule.more_steps <= 0 or first_steps >= relax.max_steps:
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
    return (jax.vmap(implicit_pullback)(lam, problems, cotangent.multipliers),)


solve_dual_batch.defvjp(_batch_fwd, _batch_bwd)


# The results our root finds end with (optimistix's names), in the order of our status index:
# 0 = successful; the Newton solver stops on a non-finite iterate with ``nonfinite``.
STATUS_NAMES = ("successful", "nonlinear_max_steps_reached", "nonfinite", "nonlinear_divergence")


def status_index(result: optx.RESULTS) -> jnp.ndarray:
    """Our int status of an optimistix result (any batch shape): its position in ``STATUS_NAMES``,
    ``len(STATUS_NAMES)`` for any other result. Read by comparing with the public members."""
    index = jnp.full(jnp.shape(result == optx.RESULTS.successful), len(STATUS_NAMES), jnp.int32)
    for i, name in reversed(list(enumerate(STATUS_NAMES))):
        index = jnp.where(result == getattr(optx.RESULTS, name), i, index)
    return index


def status_message(index: int) -> str:
    """The name of a status index: 'successful', 'nonlinear_max_steps_reached', 'nonfinite',
    'nonlinear_divergence' (``STATUS_NAMES``), or 'failed' for any other result."""
    index = int(index)
    return STATUS_NAMES[index] if 0 <= index < len(STATUS_NAMES) else "failed"

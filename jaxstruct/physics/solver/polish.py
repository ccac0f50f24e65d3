"""The exact polish: from the relaxed root to the exact MOI by the proximal method of multipliers.

The relaxed primal (``problem``) is off the exact one, ``min sum s^2`` over x >= 0 with
``A x + w = 0``, by its penalty rho and regularisation eps: its tension is 1e-5 to 3e-4
(relative) low on the test shapes, up to 3e-2 on jittered chairs, and rho causes most of it.
Round k of Rockafellar's proximal method of multipliers solves the same relaxed primal with the
two terms re-centred on the last iterate (lambda_k, beta_k)::

    min_x>=0  sum s^2 + (eps/2) |beta - beta_k|^2 + lambda_k.(A x + w) + (rho/2) |A x + w|^2

whose dual is the relaxed dual with the gravity wrench shifted by lambda_k / rho and the ray
slacks by eps beta_k (``proximal_subproblem``): the same Hessian, so the same Newton solver,
warm-started at lambda_k, mostly on an unchanged active set, ends in a few steps. The iterates
converge to a solution of the exact problem wherever exact equilibrium exists (measured: the
MOI's error falls by 1e-2 to 1e-8 a round; two rounds on most chairs); where it does not, the
residual A x + w stays at the relaxed one and the caller keeps the relaxed root.
"""

from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp
import optimistix as optx

from jaxstruct.physics.solver.problem import (N_GENERATORS, DualProblem, Relaxation, contact_wrenches,
                                              primal_from_dual)
from jaxstruct.physics.solver.root_find import newton_root_find, status_index


class ExactSolution(NamedTuple):
    """The polished solution of one problem (a leading batch axis under vmap).

    multipliers: (P, 6) lambda of the exact problem; forces: (V, 5) generator coefficients x
    (beta_1..4, s), normalised; residual: () |A x + w|_inf, normalised; exact: () bool, exact
    equilibrium reached (the residual fell by ``polish_residual_drop`` or to
    ``polish_residual_floor``), else the caller keeps the relaxed root; num_steps: () Newton
    steps of all rounds; status: () int (``root_find.status_index``) of the last round's root
    find, running out of steps counted as successful.
    """

    multipliers: jnp.ndarray
    forces: jnp.ndarray
    residual: jnp.ndarray
    exact: jnp.ndarray
    num_steps: jnp.ndarray
    status: jnp.ndarray


def proximal_subproblem(problem: DualProblem, lam: jnp.ndarray, forces: jnp.ndarray) -> DualProblem:
    """The dual of a proximal round centred on (lam (P, 6), forces (V, 5)): gravity + lam / rho,
    and each ray's slack shifted by eps beta_k (= beta_k / curvature), tension's unshifted."""
    is_ray = jnp.arange(N_GENERATORS) < N_GENERATORS - 1
    used = is_ray & (problem.curvature > 0)
    offset = jnp.where(used, forces / jnp.where(used, problem.curvature, 1.0), 0.0)
    return problem._replace(gravity=problem.gravity + lam / problem.penalty, slack_offset=offset)


def equilibrium_residual(forces: jnp.ndarray, problem: DualProblem) -> jnp.ndarray:
    """|A x + w|_inf of the forces x (V, 5) for the unshifted ``problem``: ()."""
    return jnp.max(jnp.abs(contact_wrenches(forces, problem) + problem.gravity))


def tension_objective(forces: jnp.ndarray) -> jnp.ndarray:
    """sum s^2 of the forces (V, 5): the normalised MOI, ()."""
    return jnp.sum(forces[:, N_GENERATORS - 1] ** 2)


def polish_dual(problem: DualProblem, lam: jnp.ndarray, relax: Relaxation) -> ExactSolution:
    """Proximal rounds from the relaxed root ``lam`` (P, 6) of ``problem`` (zero slack offset),
    at most ``relax.polish_rounds``, until a round reaches its root having changed sum s^2 by at
    most ``polish_rtol * sum s^2 + polish_atol``.

    Not differentiable (callers stop the gradient; the MOI's gradient comes from Danskin's
    theorem on the exact Lagrangian, ``moi``)."""
    successful = status_index(optx.RESULTS.successful)
    ran_out = status_index(optx.RESULTS.nonlinear_max_steps_reached)
    round_relax = relax._replace(stall_decrement=relax.polish_stall_decrement)
    forces = primal_from_dual(lam, problem)
    relaxed_residual = equilibrium_residual(forces, problem)
    start = (jnp.asarray(0), lam, forces, jnp.asarray(False), jnp.asarray(0), successful)

    def go_on(carry):
        rounds, _, _, settled, _, status = carry
        return (rounds < relax.polish_rounds) & ~settled & (status == successful)

    def one_round(carry):
        rounds, lam, forces, _, steps, _ = carry
        sub = proximal_subproblem(problem, lam, forces)
        solution = newton_root_find(sub, round_relax, lam, 0.0, relax.polish_steps)
        new_forces = primal_from_dual(solution.multipliers, sub)
        moi, new_moi = tension_objective(forces), tension_objective(new_forces)
        # a round that ran out of steps short of its root has moved towards the exact solution,
        # but its small change in sum s^2 says nothing: only a round that reached its root settles
        settled = ((solution.status == successful)
                   & (jnp.abs(new_moi - moi) <= relax.polish_rtol * new_moi + relax.polish_atol))
        status = jnp.where(solution.status == ran_out, successful, solution.status)
        return rounds + 1, solution.multipliers, new_forces, settled, steps + solution.num_steps, status

    _, lam, forces, _, steps, status = jax.lax.while_loop(go_on, one_round, start)
    residual = equilibrium_residual(forces, problem)
    # Without exact equilibrium the residual stays at the relaxed one (the least-squares
    # residual); with it, it falls by orders of magnitude or sits at the rounding floor.
    exact = (status == successful) & ((residual <= relax.polish_residual_drop * relaxed_residual)
                                      | (residual <= relax.polish_residual_floor))
    return ExactSolution(multipliers=lam, forces=forces, residual=residual, exact=exact, num_steps=steps,
                         status=status)

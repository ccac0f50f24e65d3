"""Measure of Infeasibility and Hover Penalty of one shape, as jittable, differentiable functions.

``shape_physics(boxes, structure)`` is the single-shape function; ``jaxstruct.physics.pipeline``
vmaps and jits it over padded, bucketed batches. Units are the shape's own: weight = box volume (density 1), so the
MOI (sum of squared tension forces) scales as volume squared.

The MOI is the exact optimum min sum s^2 (``solver.polish`` refines the relaxed root) wherever
exact equilibrium exists, with the gradient of that optimal value by Danskin's theorem,
lambda* . d(A x* + w) at the exact solution (x*, lambda*); elsewhere, or with
``PhysicsConfig(exact=False)``, the relaxed optimum's tension, differentiated implicitly.
"""

from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp

from jaxstruct.geometry.interfaces import ContactConfig
from jaxstruct.physics.force_model import ForceSystem
from jaxstruct.physics.solver import (BatchSchedule, DualProblem, DualSolution, Relaxation, contact_wrenches,
                                      dual_objective, dual_problem, polish_dual, primal_from_dual, solve_dual,
                                      solve_dual_batch)
from jaxstruct.physics.system import BridgeSlots, ContactStructure, force_system, separating_gaps, vertex_gaps

# a vertex carrying more compression than this times the total weight holds its gap's parts up
LOADED = 1e-6
# ``tension_share``: the share of the weight below which the term is quadratic (finite at MOI 0)
TENSION_FLOOR = 1e-6


class PhysicsConfig(NamedTuple):
    """``exact``: polish the relaxed root to the exact optimum (``solver.polish``), 1.1-1.35x the
    relaxed solve's time on ``bench moi``'s chairs, 1.3-1.7x on jittered (infeasible) ones;
    False reports the relaxed optimum."""

    contact: ContactConfig = ContactConfig()
    relax: Relaxation = Relaxation()
    exact: bool = True


class PhysicsResult(NamedTuple):
    """Per shape (a leading batch axis under vmap).

    moi: () sum of squared tension forces; hover_penalty: (); residual: () norm of the
    equilibrium residual (force units; torques divided by the length scale); relaxed_value: ()
    the relaxed problem's optimum (tension + regularisation + penalty), whose gradient Danskin's
    theorem gives; status: () int, the relaxed solve's (0 = successful, ``solver.status_message``
    names it); num_steps: () Newton steps, the polish's included; exact: () bool, the MOI and
    forces are the exact optimum's (False where exact equilibrium does not exist, the polish
    failed or ``PhysicsConfig.exact`` is off: then they are the relaxed ones);
    compression, tension: (V,) normal force components at each vertex; friction: (V, 2).
    """

    moi: jnp.ndarray
    hover_penalty: jnp.ndarray
    residual: jnp.ndarray
    relaxed_value: jnp.ndarray
    status: jnp.ndarray
    num_steps: jnp.ndarray
    compression: jnp.ndarray
    tension: jnp.ndarray
    friction: jnp.ndarray
    exact: jnp.ndarray


def hover_penalty(centroids: jnp.ndarray, part_mask: jnp.ndarray, grounded: jnp.ndarray) -> jnp.ndarray:
    """Sum over real, ungrounded parts of the distance from its centroid to the nearest grounded
    part's centroid (Koch et al. 2021). centroids (P, 3), masks (P,) → ()."""
    diff = centroids[:, None, :] - centroids[None, :, :]
    # sqrt of a clamped square: finite gradient also where two centroids coincide
    dist = jnp.sqrt(jnp.maximum(jnp.sum(diff**2, axis=-1), 1e-30))
    to_grounded = jnp.where((grounded & part_mask)[None, :], dist, jnp.inf)
    nearest = jnp.min(to_grounded, axis=1)
    hovering = part_mask & ~grounded
    return jnp.sum(jnp.where(hovering & jnp.isfinite(nearest), nearest, 0.0))


def tension_share(moi: jnp.ndarray, weight: jnp.ndarray) -> jnp.ndarray:
    """sqrt(MOI) / W, the tension force's norm as a share of the weight W (any matching shapes):
    dimensionless, and its gradient, t · dt / |t| / W, keeps its size as the tension t fades (the
    MOI's, 2 t · dt, does not), down to ``TENSION_FLOOR``, below which it turns quadratic so that
    it is finite where MOI = 0."""
    share2 = jnp.maximum(moi, 0.0) / weight**2
    return jnp.sqrt(share2 + TENSION_FLOOR**2) - TENSION_FLOOR


def gap_penalty(boxes: jnp.ndarray, structure: ContactStructure, compression: jnp.ndarray,
                contact: ContactConfig, verdict: ContactConfig, weight: jnp.ndarray, length: jnp.ndarray,
                power: float = 2.0) -> jnp.ndarray:
    """Sum over the loaded vertices of ((gap - tol)_+ / length)^power: boxes (P, 12), compression
    (V,) → (). The structure was found with ``contact``'s wider tolerances (parts within reach
    count as touching: MOI and Hover Penalty alone cannot bring a part that touches nothing down
    onto another); this closes the gaps the shape leans on (compression above ``LOADED`` ×
    ``weight``, decided without gradient) down to half ``verdict``'s tolerances (``contact_tol``,
    ``ground_tol`` to the ground): inside what counts as contact, since small gradient steps
    approach the target from outside and never reach it. Gaps that carry no load are left open.
    ``power`` 2 pulls in proportion to the gap (the repair, which descends onto the target); 1
    pulls as hard just over the tolerance as far from it (a training option: the squared pull
    on gaps of 0.01-0.02 is lost among the reconstruction's gradients)."""
    loaded = jax.lax.stop_gradient(compression > LOADED * weight)
    gaps = vertex_gaps(boxes, structure, contact)
    ground = structure.part_mask.shape[0]
    to_ground = (structure.part_a == ground) | (structure.part_b == ground)
    tolerance = 0.5 * jnp.where(to_ground, verdict.ground_tol, verdict.contact_tol)
    excess = jnp.maximum(gaps - tolerance, 0.0) / length
    return jnp.sum(jnp.where(loaded, excess**power, 0.0))


def hover_gap_penalty(boxes: jnp.ndarray, part_mask: jnp.ndarray, bridges: BridgeSlots, verdict: ContactConfig,
                      length: jnp.ndarray) -> jnp.ndarray:
    """Sum over the hovering clusters of (gap - tol)_+ / length, the SAT gap between each
    cluster's part and the support it is closest to (``geometry.interfaces.hovering_bridges_batch``,
    found with ``verdict``'s tolerances): boxes (P, 12) → (). The gap is closed to half of
    ``verdict``'s ``contact_tol`` (``ground_tol`` to the ground), inside what counts as contact.
    Linear, so it pulls as hard just over the tolerance as far from it: one term a cluster, on
    the one gap that decides whether it stands (where ``gap_penalty`` pulls every loaded vertex)."""
    gaps = separating_gaps(boxes, part_mask, bridges.part, bridges.support, verdict)
    to_ground = bridges.support == part_mask.shape[0]
    tolerance = 0.5 * jnp.where(to_ground, verdict.ground_tol, verdict.contact_tol)
    return jnp.sum(jnp.where(bridges.mask, jnp.maximum(gaps - tolerance, 0.0), 0.0)) / length


def shape_physics(boxes: jnp.ndarray, structure: ContactStructure,
                  config: PhysicsConfig = PhysicsConfig()) -> PhysicsResult:
    """MOI, Hover Penalty and the force solution of one shape: boxes (P, 12) → PhysicsResult."""
    problem, weight = _problem(boxes, structure, config)
    return _result(boxes, structure, problem, weight, solve_dual(problem, config.relax), config)


def batch_physics(boxes: jnp.ndarray, structure: ContactStructure, config: PhysicsConfig = PhysicsConfig(),
                  schedule: BatchSchedule = BatchSchedule()) -> PhysicsResult:
    """``vmap(shape_physics)`` over R shapes (boxes (R, P, 12), a leading R axis on the
    structure) with the batched solve, which spares the batch its slowest shape's steps
    (``solver.BatchSchedule``); the same values and gradients where every shape converges."""
    problem, weight = jax.vmap(lambda b, s: _problem(b, s, config))(boxes, structure)
    solution = solve_dual_batch(problem, config.relax, schedule)
    return jax.vmap(lambda b, s, p, w, sol: _result(b, s, p, w, sol, config))(boxes, structure, problem, weight, solution)


def _problem(boxes, structure, config):
    problem, weight, _ = dual_problem(force_system(boxes, structure, config.contact), config.relax)
    return problem, weight


def _polished(problem: DualProblem, lam: jnp.ndarray, relax: Relaxation, polish: bool):
    """``(exact, forces (V, 5), danskin, polish steps)``, normalised: the polished forces where
    exact equilibrium exists (``exact``), else the relaxed root's; ``danskin`` is zero-valued and
    carries the exact MOI's gradient less that of its forces' tension (held fixed):
    lambda* . d(A x* + w) (Danskin's theorem on the Lagrangian sum s^2 + lambda . (A x + w))."""
    relaxed_forces = primal_from_dual(lam, problem)
    if not polish:
        return jnp.asarray(False), relaxed_forces, jnp.zeros((), lam.dtype), jnp.asarray(0)
    polished = polish_dual(jax.lax.stop_gradient(problem), jax.lax.stop_gradient(lam), relax)
    exact = polished.exact
    # zeros where unused: a non-finite polish must not reach the gradient through jnp.where
    lam_star = jnp.where(exact, polished.multipliers, 0.0)
    forces_star = jnp.where(exact, polished.forces, 0.0)
    coupling = jnp.sum(lam_star * (contact_wrenches(forces_star, problem) + problem.gravity))
    forces = jnp.where(exact, forces_star, relaxed_forces)
    return exact, forces, coupling - jax.lax.stop_gradient(coupling), polished.num_steps


def _result(boxes, structure, problem, weight, solution: DualSolution, config) -> PhysicsResult:
    lam = solution.multipliers
    exact, x, danskin, polish_steps = _polished(problem, lam, config.relax, config.exact)
    x = x * weight  # back to force units
    tension = x[:, 4]
    compression = jnp.sum(x[:, :4], axis=1)
    alpha = config.relax.alpha
    friction = alpha * jnp.stack([x[:, 0] + x[:, 1] - x[:, 2] - x[:, 3],
                                  x[:, 0] - x[:, 1] + x[:, 2] - x[:, 3]], axis=1)
    # A x + w, normalised: lambda / rho at the relaxed root
    wrench_residual = jnp.where(exact, contact_wrenches(x / weight, problem) + problem.gravity, lam / problem.penalty)
    residual = weight * jnp.sqrt(jnp.sum(wrench_residual**2))
    relaxed = -dual_objective(lam, problem) * weight**2
    centroids = boxes[:, 0:3]
    return PhysicsResult(moi=jnp.sum(tension**2) + weight**2 * danskin,
                         hover_penalty=hover_penalty(centroids, structure.part_mask, structure.grounded),
                         residual=residual, relaxed_value=relaxed, status=solution.status,
                         num_steps=solution.num_steps + polish_steps, compression=compression, tension=tension,
                         friction=friction, exact=exact)


class SystemMOI(NamedTuple):
    """``system_moi``'s answer: moi (), exact () bool, status () int, as in ``PhysicsResult``."""

    moi: jnp.ndarray
    exact: jnp.ndarray
    status: jnp.ndarray


def system_moi(system: ForceSystem, relax: Relaxation = Relaxation(), exact: bool = True) -> SystemMOI:
    """The MOI of a force system given directly (numpy or JAX arrays, e.g. a compact one from
    ``reference.make_force_system``; ground = index P), by the same solve and polish (``exact``)
    as ``shape_physics``, and as differentiable."""
    problem, weight, _ = dual_problem(jax.tree.map(jnp.asarray, system), relax)
    solution = solve_dual(problem, relax)
    reached, x, danskin, _ = _polished(problem, solution.multipliers, relax, exact)
    return SystemMOI(moi=jnp.sum((x[:, 4] * weight) ** 2) + weight**2 * danskin, exact=reached, status=solution.status)


def physics_loss(boxes: jnp.ndarray, structure: ContactStructure,
                 config: PhysicsConfig = PhysicsConfig()) -> tuple[jnp.ndarray, PhysicsResult]:
    """``(MOI + Hover Penalty, result)`` of one shape: the loss ``moi --grad`` differentiates,
    shaped for ``jax.value_and_grad(..., has_aux=True)``."""
    result = shape_physics(boxes, structure, config)
    return result.moi + result.hover_penalty, result

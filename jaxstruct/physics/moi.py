"""Measure of Infeasibility and Hover Penalty of one shape, as jittable, differentiable functions.

``shape_physics(boxes, structure)`` is the single-shape function; ``jaxstruct.physics.pipeline``
vmaps and jits it over padded, bucketed batches. Units are the shape's own: weight = box volume (density 1), so the
MOI (sum of squared tension forces) scales as volume squared.
"""

from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp

from jaxstruct.geometry.interfaces import ContactConfig
from jaxstruct.physics.solver import (BatchSchedule, Relaxation, dual_objective, dual_problem, primal_from_dual,
                                      solve_dual, solve_dual_batch)
from jaxstruct.physics.system import ContactStructure, force_system


class PhysicsConfig(NamedTuple):
    contact: ContactConfig = ContactConfig()
    relax: Relaxation = Relaxation()


class PhysicsResult(NamedTuple):
    """Per shape (a leading batch axis under vmap).

    moi: () sum of squared tension forces; hover_penalty: (); residual: () norm of the
    equilibrium residual (force units; torques divided by the length scale); relaxed_value: ()
    the relaxed problem's optimum (tension + regularisation + penalty), whose gradient Danskin's
    theorem gives; status: () int (0 = successful); num_steps: ();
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


def _result(boxes, structure, problem, weight, solution, config) -> PhysicsResult:
    lam = solution.multipliers
    x = primal_from_dual(lam, problem) * weight  # back to force units
    tension = x[:, 4]
    compression = jnp.sum(x[:, :4], axis=1)
    alpha = config.relax.alpha
    friction = alpha * jnp.stack([x[:, 0] + x[:, 1] - x[:, 2] - x[:, 3],
                                  x[:, 0] - x[:, 1] + x[:, 2] - x[:, 3]], axis=1)
    residual = weight * jnp.sqrt(jnp.sum((lam / problem.penalty) ** 2))
    relaxed = -dual_objective(lam, problem) * weight**2
    centroids = boxes[:, 0:3]
    return PhysicsResult(moi=jnp.sum(tension**2), hover_penalty=hover_penalty(centroids, structure.part_mask, structure.grounded),
                         residual=residual, relaxed_value=relaxed, status=solution.status,
                         num_steps=solution.num_steps, compression=compression, tension=tension,
                         friction=friction)


def physics_loss(boxes: jnp.ndarray, structure: ContactStructure,
                 config: PhysicsConfig = PhysicsConfig()) -> tuple[jnp.ndarray, PhysicsResult]:
    """``(MOI + Hover Penalty, result)`` of one shape: the loss ``moi --grad`` differentiates,
    shaped for ``jax.value_and_grad(..., has_aux=True)``."""
    result = shape_physics(boxes, structure, config)
    return result.moi + result.hover_penalty, result

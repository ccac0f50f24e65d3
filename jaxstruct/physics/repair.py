"""Shape repair: move and resize a shape's leaf boxes, a little, until it stands.

``repair_boxes(boxes)`` runs gradient descent on the leaves' centres and sizes (their axes are
kept) on::

    J = w_moi sqrt(MOI) / W0 + w_hp HP / L0 + w_gap sum_{v loaded} ((gap_v - tol_v)_+ / L0)^2
        + proximity sum_p (|dc_p|^2 + |ds_p|^2) / L0^2

W0, L0: the input's total weight and length scale (``solver.problem.scales``), so J has no units.
MOI and the Hover Penalty see contacts only where parts touch, and a part that should rest on
another (a leg short of the ground, an arm above the seat) touches nothing: no gradient of
either brings it down. So the repair's physics counts parts within ``reach`` as touching (the
contact rule's gap closing, ``ContactConfig(contact_tol=reach, ground_tol=reach)``), which tells
which of those gaps the shape leans on, and the gap term closes the gaps at the vertices that
carry compression (``moi.gap_penalty``: more than ``moi.LOADED`` W0, decided afresh each step, no gradient) down to
half the verdict's tolerance, tol_v (``contact_tol``, ``ground_tol`` to the ground), inside what
already counts as contact: gaps that carry no load are left open, and a light part's gap counts as much as a
heavy one's. Interfaces are recomputed on the host at every accepted point. The descent is in the metric
of the parts' weights (a part's gradient divided by its weight over the mean part weight), so
light parts move before heavy ones (an arm drops onto the seat rather than the seat rising to
it); each step moves one box parameter by at most ``step`` L0 (a backtracking line search on J).
The verdict, and the stop, is the ordinary physics (``PhysicsConfig()``: the exact MOI and the
standard tolerances): feasible when MOI <= ``moi_tol`` and no part hovers.

Three things make this work on generated shapes, not only on a chair broken one way (README,
"Repair": 7 of 86 infeasible samples of a physics model repaired before them):
- The tension enters as its share of the weight, sqrt(MOI) / W0 (``moi.tension_share``), whose
  gradient keeps its size as the tension fades; MOI / W0^2's fades with it, and the descent crawled
  at MOI 1e-7 for hundreds of steps.
- Each line search holds the contact structure of the point it starts from (which planes make
  which vertex): J on one structure is smooth in the boxes. Recomputed at every trial point, J
  jumps where an interface appears within reach (its loaded gaps enter the gap term at their
  largest), and the descent stopped at the first such edge. The structure is recomputed at each
  accepted point, and the point with the best verdict is returned.
- The reach physics polishes to the exact optimum and allows ``solver_steps`` Newton steps: the
  relaxed solve stopped at 100 steps is noisy on near-feasible shapes (J changing by 1e-2 for a
  1e-6 move), and the compressions that say which vertices are loaded with it.
Sizes at their lower bound whose gradient points down are held (a projected gradient).
"""

from __future__ import annotations

import functools
from typing import NamedTuple, Sequence

import jax
import jax.numpy as jnp
import numpy as np

from jaxstruct.geometry.interfaces import compute_interfaces
from jaxstruct.physics.moi import PhysicsConfig, gap_penalty, shape_physics, tension_share
from jaxstruct.physics.pipeline import ShapeScore, bucket_for, score_shapes
from jaxstruct.physics.solver.problem import scales
from jaxstruct.physics.system import ContactStructure, pad_boxes, pad_structure


class RepairConfig(NamedTuple):
    """Weights and limits of ``repair_boxes`` (lengths in units of the shape's L0)."""

    reach: float = 0.08                  # parts closer than this may be made to touch (shape units)
    w_moi: float = 1.0
    w_hp: float = 1.0
    w_gap: float = 1.0
    proximity: float = 1e-3
    step: float = 0.02                   # first line-search step: the largest change, times L0
    min_step: float = 1e-6               # give up when the line search needs a shorter step
    max_iters: int = 300
    min_size: float = 0.2                # sizes stay above this fraction of their input
    moi_tol: float = 1e-9                # feasible: exact MOI at most this and nothing hovering
    solver_steps: int = 300              # the reach physics' relaxed Newton steps (``Relaxation.max_steps``)
    physics: PhysicsConfig = PhysicsConfig()  # the verdict's physics (``jaxstruct moi``'s)


class RepairResult(NamedTuple):
    """``repair_boxes``'s answer for one shape of P leaves."""

    boxes: np.ndarray                    # (P, 12) the repaired leaf boxes (axes unchanged)
    before: ShapeScore                   # the verdict's physics of the input ...
    after: ShapeScore                    # ... and of the repaired boxes
    feasible: bool                       # after.moi <= moi_tol and no part hovers
    iterations: int                      # descent steps taken
    max_displacement: float              # the largest distance a box corner moved (shape units)
    shape: object = None                 # the repaired Node, where a shape was given (``jaxstruct.repair``)


def is_feasible(score: ShapeScore, moi_tol: float) -> bool:
    return bool(score.moi <= moi_tol and score.grounded.all())


def corner_displacement(before: np.ndarray, after: np.ndarray) -> float:
    """The largest distance any corner of any box moved, boxes (P, 12) → float."""
    from jaxstruct.geometry.boxes import box_frames, corners

    return float(np.max(np.linalg.norm(corners(box_frames(after)) - corners(box_frames(before)), axis=-1)))


def _reach_physics(config: RepairConfig) -> PhysicsConfig:
    contact = config.physics.contact._replace(contact_tol=config.reach, ground_tol=config.reach)
    relax = config.physics.relax._replace(max_steps=config.solver_steps)
    return config.physics._replace(contact=contact, relax=relax, exact=True)


@functools.cache
def _objective(config: RepairConfig):
    """jit(value_and_grad) of J in the centres and sizes (P, 6), given the padded structure."""
    physics, verdict = _reach_physics(config), config.physics.contact

    def objective(params, axes, structure, start, weight, length):
        boxes = jnp.concatenate([params, axes], axis=1)
        result = shape_physics(boxes, structure, physics)
        gaps = gap_penalty(boxes, structure, result.compression, physics.contact, verdict, weight, length)
        moved = jnp.where(structure.part_mask[:, None], params - start, 0.0) / length
        return (config.w_moi * tension_share(result.moi, weight) + config.w_hp * result.hover_penalty / length
                + config.w_gap * gaps + config.proximity * jnp.sum(moved**2))

    return jax.jit(jax.value_and_grad(objective))


class _Point(NamedTuple):
    params: np.ndarray                   # (P, 6) centres and sizes
    structure: ContactStructure          # the contact structure found at params, J's
    value: float
    grad: np.ndarray                     # (P, 6)


def repair_boxes(boxes: np.ndarray, config: RepairConfig = RepairConfig(),
                 labels: Sequence[str] = ()) -> RepairResult:
    """Repair one shape's leaf boxes (P, 12); see the module docstring. float64 throughout.
    ``labels`` (P,) are kept in the before / after scores (for rendering)."""
    jax.config.update("jax_enable_x64", True)
    boxes = np.asarray(boxes, np.float64).reshape(-1, 12)
    n_parts = len(boxes)
    bucket_parts = bucket_for(n_parts, 0).n_parts
    padded = pad_boxes(boxes, bucket_parts)
    axes, start = jnp.asarray(padded[:, 6:]), padded[:, :6]
    part_weights = np.prod(boxes[:, 3:6], axis=1)
    weight, length = (float(x) for x in scales(part_weights, boxes[:, :3], np.ones(n_parts, bool)))
    reach_contact = _reach_physics(config).contact
    min_sizes = config.min_size * boxes[:, 3:6]
    inverse_mass = np.zeros((bucket_parts, 1))
    inverse_mass[:n_parts, 0] = np.mean(part_weights) / np.maximum(part_weights, 1e-12 * np.max(part_weights))
    fn = _objective(config)

    def leaves(params: np.ndarray) -> np.ndarray:
        return np.concatenate([params[:n_parts], boxes[:, 6:]], axis=1)

    def structure_at(params: np.ndarray) -> ContactStructure:
        interfaces = compute_interfaces(leaves(params), reach_contact)
        bucket = bucket_for(n_parts, len(interfaces.vert_iface))
        return jax.tree.map(jnp.asarray, pad_structure(interfaces, bucket_parts, bucket.n_verts))

    def evaluate(params: np.ndarray, structure: ContactStructure) -> _Point:
        value, grad = fn(jnp.asarray(params), axes, structure, jnp.asarray(start), weight, length)
        return _Point(params, structure, float(value), np.asarray(grad))

    def verdict(params: np.ndarray) -> ShapeScore:
        return score_shapes([leaves(params)], config.physics, labels_list=[list(labels)] if labels else None)[0]

    def rank(score: ShapeScore) -> tuple[int, float]:
        return int(np.sum(~score.grounded)), float(score.moi)

    before = verdict(start)
    point, score, step, iterations = evaluate(start, structure_at(start)), before, config.step * length, 0
    best = (rank(before), start, before)
    while not is_feasible(score, config.moi_tol) and iterations < config.max_iters:
        g = inverse_mass * point.grad
        g[:n_parts, 3:6] *= ~((point.params[:n_parts, 3:6] <= min_sizes) & (g[:n_parts, 3:6] > 0))
        scale = np.max(np.abs(g))
        if not np.isfinite(scale) or scale == 0:
            break
        direction = -g / scale
        trial = None
        while step >= config.min_step * length:
            params = point.params + step * direction
            params[:n_parts, 3:6] = np.maximum(params[:n_parts, 3:6], min_sizes)
            trial = evaluate(params, point.structure)
            if trial.value < point.value:
                break
            step, trial = step / 2, None
        if trial is None:
            break
        point = evaluate(trial.params, structure_at(trial.params))
        step, iterations = min(2 * step, config.step * length), iterations + 1
        score = verdict(point.params)
        if rank(score) < best[0]:
            best = (rank(score), point.params, score)
    _, params, score = best
    repaired = leaves(params)
    return RepairResult(boxes=repaired, before=before, after=score, feasible=is_feasible(score, config.moi_tol),
                        iterations=iterations, max_displacement=corner_displacement(boxes, repaired))

"""Host reference solvers for the Measure of Infeasibility (MOI): the seed paper's method and an exact QP.

The force system (Whiting et al. 2009, as used by Koch et al. 2021; a compact
``force_model.ForceSystem``, every vertex taking part): every interface vertex ``i`` carries four
scalars ``(c, s, f1, f2)``: compression ``c >= 0`` and tension ``s >= 0`` along the interface
normal ``n`` and two tangential components along ``t1, t2``. The force on ``part_b`` is
``(c - s) n + f1 t1 + f2 t2``; the opposite force acts on ``part_a``. Friction is a pyramid,
``|f1| <= alpha c`` and ``|f2| <= alpha c``. Every non-ground part ``p`` is in static equilibrium
under its weight ``(0, -w_p, 0)`` (y is up): 3 force rows and 3 torque rows about its centroid.
The MOI is ``min sum(s**2)``.

Unknowns are laid out vertex by vertex, ``x[4 i : 4 i + 4] = (c, s, f1, f2)``, the seed code's
order. The equilibrium rows read ``A x = -w`` (``A x + w = 0`` in the paper), with ``w`` holding
``(0, -w_p, 0, 0, 0, 0)`` for part ``p``.

* ``seed_moi``: scipy ``trust-constr`` set up as the seed fork does (Novare/structurenet_physf,
  ``code/compute_moi.py``): three linear constraints (equilibrium, compression, friction), the
  analytic gradient and Hessian of ``sum(s**2)``, scipy's default tolerances, ``maxiter=1000``
  and a random start inside the friction cone with zero tension.
* ``exact_moi``: the same QP solved tightly, for tests. Default formulation: the friction pyramid
  written with its four edge generators ``n ± alpha t1 ± alpha t2`` (weights ``beta >= 0``), so
  only bounds remain; an LP decides whether ``MOI == 0``, otherwise a method of multipliers with
  exact bounded least-squares inner solves, an exact solve on the active set and a KKT check.
  ``method="slsqp"`` solves the original (c, s, f1, f2) formulation with SLSQP as a cross-check.
"""

from __future__ import annotations

import time
import warnings
from typing import NamedTuple

import numpy as np
import scipy.optimize
import scipy.sparse

from jaxstruct.physics.force_model import FRICTION_COEFFICIENT, ForceSystem

DEFAULT_ALPHA = FRICTION_COEFFICIENT
SEED_MAX_ITERATIONS = 1000  # the seed's options["max_iterations"] default
FORCE_COMPONENTS = ("compression", "tension", "tangent1", "tangent2")


class ReferenceResult(NamedTuple):
    """One MOI solve.

    moi          sum of squared tension forces (``inf`` where no equilibrium exists even with tension)
    forces       (V, 4) per-vertex ``(c, s, f1, f2)``
    residual     ``||A x + w||``, the equilibrium residual norm of ``forces``
    success      the solver reported convergence (and, for ``exact_moi``, the answer checks out)
    n_iterations solver iterations (outer iterations for the multiplier method)
    seconds      wall time of the solve
    """

    moi: float
    forces: np.ndarray
    residual: float
    success: bool
    n_iterations: int
    seconds: float


# --------------------------------------------------------------------------- system construction


def tangent_frames(normals: np.ndarray) -> np.ndarray:
    """Two unit tangents per normal, ``(V, 3) -> (V, 2, 3)``; ``(t1, t2, n)`` is right-handed."""
    normals = np.asarray(normals, dtype=np.float64)
    helper = np.where(np.abs(normals[:, [0]]) < 0.9, [[1.0, 0.0, 0.0]], [[0.0, 0.0, 1.0]])
    t1 = np.cross(normals, helper)
    t1 /= np.linalg.norm(t1, axis=1, keepdims=True)
    t2 = np.cross(normals, t1)
    return np.stack([t1, t2], axis=1)


def make_force_system(vertices, normals, part_a, part_b, centroids, weights,
                      tangents=None) -> ForceSystem:
    """A validated, compact ``ForceSystem`` (float64 / int64 arrays, every vertex and part taking
    part); tangents default to ``tangent_frames``.

    Shapes as in ``ForceSystem``. Normals are normalised. Raises ``ValueError`` (one line) on
    inconsistent shapes, part indices outside ``[0, P]`` or a vertex joining a part to itself.
    """
    vertices = np.asarray(vertices, dtype=np.float64).reshape(-1, 3)
    normals = np.asarray(normals, dtype=np.float64).reshape(-1, 3)
    normals = normals / np.linalg.norm(normals, axis=1, keepdims=True)
    part_a = np.asarray(part_a, dtype=np.int64).reshape(-1)
    part_b = np.asarray(part_b, dtype=np.int64).reshape(-1)
    centroids = np.asarray(centroids, dtype=np.float64).reshape(-1, 3)
    weights = np.asarray(weights, dtype=np.float64).reshape(-1)
    tangents = (tangent_frames(normals) if tangents is None
                else np.asarray(tangents, dtype=np.float64).reshape(-1, 2, 3))
    n_vertices, n_parts = vertices.shape[0], centroids.shape[0]
    if not (normals.shape[0] == tangents.shape[0] == part_a.size == part_b.size == n_vertices):
        raise ValueError("force system: vertices, normals, tangents, part_a, part_b differ in length")
    if weights.size != n_parts:
        raise ValueError(f"force system: {weights.size} weights for {n_parts} centroids")
    for name, parts in (("part_a", part_a), ("part_b", part_b)):
        if parts.size and (parts.min() < 0 or parts.max() > n_parts):
            raise ValueError(f"force system: {name} outside [0, {n_parts}] (index {n_parts} is the ground)")
    if np.any(part_a == part_b):
        raise ValueError("force system: a vertex joins a part to itself")
    return ForceSystem(vertices=vertices, normals=normals, tangents=tangents, centroids=centroids,
                       weights=weights, part_a=part_a, part_b=part_b,
                       vert_mask=np.ones(n_vertices, dtype=bool), part_active=np.ones(n_parts, dtype=bool))


def force_directions(system: ForceSystem) -> np.ndarray:
    """Unit direction of each force unknown acting on part_b, ``(V, 4, 3)``: ``n, -n, t1, t2``."""
    n = system.normals
    return np.stack([n, -n, system.tangents[:, 0], system.tangents[:, 1]], axis=1)


def equilibrium_matrix(system: ForceSystem) -> scipy.sparse.csr_matrix:
    """``A``, shape ``(6 P, 4 V)``: rows ``6p..6p+2`` net force on part p, ``6p+3..6p+5`` net torque
    about its centroid; column ``4 i + k`` is unknown ``k`` of vertex ``i``. Ground rows are absent.
    Raises ``ValueError`` for a padded system: the references take compact ones."""
    if not np.all(system.vert_mask):
        raise ValueError("force system: masked (padding) vertices; the reference solvers take a compact system")
    n_parts, n_vertices = system.n_parts, system.n_vertices
    directions = force_directions(system)  # (V, 4, 3)
    rows, cols, vals = [], [], []
    unknown = np.arange(4 * n_vertices).reshape(n_vertices, 4)
    for parts, sign in ((system.part_b, 1.0), (system.part_a, -1.0)):
        on_part = np.nonzero(parts < n_parts)[0]
        if on_part.size == 0:
            continue
        part = parts[on_part]
        lever = system.vertices[on_part] - system.centroids[part]  # (m, 3)
        force = sign * directions[on_part]  # (m, 4, 3)
        torque = np.cross(lever[:, None, :], force)  # (m, 4, 3)
        blocks = np.concatenate([force, torque], axis=2)  # (m, 4, 6)
        row = 6 * part[:, None, None] + np.arange(6)[None, None, :]
        col = np.broadcast_to(unknown[on_part][:, :, None], blocks.shape)
        rows.append(np.broadcast_to(row, blocks.shape).ravel())
        cols.append(col.ravel())
        vals.append(blocks.ravel())
    if not rows:
        return scipy.sparse.csr_matrix((6 * n_parts, 4 * n_vertices))
    return scipy.sparse.coo_matrix(
        (np.concatenate(vals), (np.concatenate(rows), np.concatenate(cols))),
        shape=(6 * n_parts, 4 * n_vertices)).tocsr()


def weight_vector(system: ForceSystem) -> np.ndarray:
    """``w``, shape ``(6 P,)``: ``(0, -w_p, 0, 0, 0, 0)`` per part; equilibrium is ``A x + w = 0``."""
    w = np.zeros((system.n_parts, 6))
    w[:, 1] = -system.weights
    return w.ravel()


def friction_matrix(n_vertices: int, alpha: float = DEFAULT_ALPHA) -> scipy.sparse.csr_matrix:
    """``A_fr``, shape ``(4 V, 4 V)``, ``A_fr x <= 0``: rows ``±f1 - alpha c`` and ``±f2 - alpha c``."""
    per_vertex = np.array([[-alpha, 0.0, 1.0, 0.0],
                           [-alpha, 0.0, -1.0, 0.0],
                           [-alpha, 0.0, 0.0, 1.0],
                           [-alpha, 0.0, 0.0, -1.0]])
    return scipy.sparse.block_diag([per_vertex] * n_vertices, format="csr")


def compression_matrix(n_vertices: int) -> scipy.sparse.csr_matrix:
    """``A_compr``, shape ``(2 V, 4 V)``, ``A_compr x >= 0``: picks ``c`` and ``s`` of every vertex."""
    rows = np.arange(2 * n_vertices)
    cols = (4 * (rows // 2) + rows % 2)
    return scipy.sparse.csr_matrix((np.ones(rows.size), (rows, cols)), shape=(2 * n_vertices, 4 * n_vertices))


def equilibrium_residual(system: ForceSystem, forces: np.ndarray) -> float:
    """``||A x + w||`` for per-vertex forces ``(V, 4)``."""
    x = np.asarray(forces, dtype=np.float64).reshape(-1)
    return float(np.linalg.norm(equilibrium_matrix(system) @ x + weight_vector(system)))


def cone_violation(forces: np.ndarray, alpha: float = DEFAULT_ALPHA) -> float:
    """Largest violation of ``c, s >= 0`` and ``|f1|, |f2| <= alpha c`` over ``(V, 4)`` forces (0 if none)."""
    c, s, f1, f2 = np.asarray(forces, dtype=np.float64).T
    gaps = np.concatenate([-c, -s, np.abs(f1) - alpha * c, np.abs(f2) - alpha * c])
    return float(max(gaps.max(initial=0.0), 0.0))


def tension_objective(x: np.ndarray) -> float:
    """``sum(s**2)`` of the flat unknowns ``(4 V,)``."""
    return float(np.sum(np.square(x[1::4])))


# --------------------------------------------------------------------------- the seed's method


def seed_initial_guess(n_vertices: int, alpha: float = DEFAULT_ALPHA, seed: int = 0) -> np.ndarray:
    """The seed's start, ``(4 V,)``: ``c ~ U(0, 1)``, ``f1, f2 ~ U(0, alpha c)``, ``s = 0``."""
    rng = np.random.default_rng(seed)
    guess = np.zeros((n_vertices, 4))
    guess[:, 0] = rng.random(n_vertices)
    guess[:, 2] = rng.random(n_vertices) * alpha * guess[:, 0]
    guess[:, 3] = rng.random(n_vertices) * alpha * guess[:, 0]
    return guess.ravel()


def _tension_gradient(x: np.ndarray) -> np.ndarray:
    grad = np.zeros_like(x)
    grad[1::4] = 2.0 * x[1::4]
    return grad


def _tension_hessian(x: np.ndarray) -> scipy.sparse.dia_matrix:
    diagonal = np.zeros_like(x)
    diagonal[1::4] = 2.0
    return scipy.sparse.diags(diagonal)


def _initial_vector(initial_guess, n_vertices: int, alpha: float, seed: int) -> np.ndarray:
    if isinstance(initial_guess, str):
        if initial_guess == "seed":
            return seed_initial_guess(n_vertices, alpha, seed)
        if initial_guess == "zero":
            return np.zeros(4 * n_vertices)
        raise ValueError(f"initial_guess must be 'seed', 'zero' or a (V, 4) array, not {initial_guess!r}")
    guess = np.asarray(initial_guess, dtype=np.float64)
    if guess.size != 4 * n_vertices:
        raise ValueError(f"initial_guess has {guess.size} values, expected {4 * n_vertices} (V, 4)")
    return guess.reshape(-1).copy()


def seed_moi(system: ForceSystem, *, alpha: float = DEFAULT_ALPHA, initial_guess="seed", seed: int = 0,
             max_iterations: int = SEED_MAX_ITERATIONS) -> ReferenceResult:
    """The seed paper's solve: ``scipy.optimize.minimize(method="trust-constr")``.

    Constraints as the seed builds them, in its order: equilibrium ``A x = -w`` (equality),
    compression ``A_compr x >= 0``, friction ``A_fr x <= 0``; analytic gradient and Hessian of
    ``sum(s**2)``; ``maxiter=max_iterations``, scipy's default ``gtol = xtol = barrier_tol = 1e-8``.
    ``initial_guess``: ``"seed"`` (random in the friction cone, zero tension; ``seed`` seeds it),
    ``"zero"`` or a ``(V, 4)`` array. The MOI is ``sum(s**2)`` at the returned point, as the seed
    reports it (no projection onto the constraints).
    """
    start = time.perf_counter()
    n_vertices = system.n_vertices
    x0 = _initial_vector(initial_guess, n_vertices, alpha, seed)
    if n_vertices == 0:
        return _empty_result(system, start)
    a_eq, w = equilibrium_matrix(system), weight_vector(system)
    constraints = [
        scipy.optimize.LinearConstraint(a_eq, -w, -w),
        scipy.optimize.LinearConstraint(compression_matrix(n_vertices), 0.0, np.inf),
        scipy.optimize.LinearConstraint(friction_matrix(n_vertices, alpha), -np.inf, 0.0),
    ]
    with warnings.catch_warnings():
        warnings.filterwarnings("ignore", message="Singular Jacobian matrix")
        result = scipy.optimize.minimize(
            tension_objective, x0, jac=_tension_gradient, hess=_tension_hessian,
            method="trust-constr", constraints=constraints,
            options={"maxiter": max_iterations, "verbose": 0})
    x = result.x
    return ReferenceResult(
        moi=tension_objective(x), forces=x.reshape(n_vertices, 4),
        residual=float(np.linalg.norm(a_eq @ x + w)), success=bool(result.success),
        n_iterations=int(result.niter), seconds=time.perf_counter() - start)


def _empty_result(system: ForceSystem, start: float) -> ReferenceResult:
    """No vertices: feasible only if no part has weight."""
    residual = float(np.linalg.norm(weight_vector(system)))
    return ReferenceResult(moi=0.0 if residual == 0.0 else np.inf, forces=np.zeros((0, 4)),
                           residual=residual, success=residual == 0.0, n_iterations=0,
                           seconds=time.perf_counter() - start)


# --------------------------------------------------------------------------- the exact QP


def generator_map(n_vertices: int, alpha: float = DEFAULT_ALPHA) -> scipy.sparse.csr_matrix:
    """``T``, shape ``(4 V, 5 V)``: per vertex ``(c, s, f1, f2) = T_v (beta_1..beta_4, s)``.

    ``beta_j >= 0`` weigh the friction pyramid's edges ``n + alpha (±t1 ±t2)``; any ``beta, s >= 0``
    maps into the cone and every cone point has such a preimage.
    """
    per_vertex = np.array([[1.0, 1.0, 1.0, 1.0, 0.0],
                           [0.0, 0.0, 0.0, 0.0, 1.0],
                           [alpha, alpha, -alpha, -alpha, 0.0],
                           [alpha, -alpha, alpha, -alpha, 0.0]])
    return scipy.sparse.block_diag([per_vertex] * n_vertices, format="csr")


def _lp_equilibrium(matrix: np.ndarray, rhs: np.ndarray) -> np.ndarray | None:
    """A point ``y >= 0`` with ``matrix @ y = rhs`` (HiGHS, tight tolerances), or ``None``."""
    result = scipy.optimize.linprog(
        np.zeros(matrix.shape[1]), A_eq=matrix, b_eq=rhs, bounds=(0, None), method="highs",
        options={"primal_feasibility_tolerance": 1e-10, "dual_feasibility_tolerance": 1e-10})
    return result.x if result.status == 0 else None


def _kkt_on_support(matrix: np.ndarray, rhs: np.ndarray, tension_mask: np.ndarray,
                    support: np.ndarray) -> np.ndarray:
    """Least-squares KKT solve of ``min ||y_s||^2 s.t. matrix[:, support] y_S = rhs``; ``y (n,)``, zero off the support."""
    sub = matrix[:, support]
    n_rows, n_support = matrix.shape[0], support.size
    hessian = np.diag(2.0 * tension_mask[support].astype(np.float64))
    kkt = np.block([[hessian, sub.T], [sub, np.zeros((n_rows, n_rows))]])
    solution = np.linalg.lstsq(kkt, np.concatenate([np.zeros(n_support), rhs]), rcond=None)[0]
    y = np.zeros(matrix.shape[1])
    y[support] = solution[:n_support]
    return y


def _polish_on_support(matrix: np.ndarray, rhs: np.ndarray, tension_mask: np.ndarray,
                       y: np.ndarray) -> np.ndarray:
    """The exact optimum on the face ``{y_i = 0 off the support of y}`` if it stays ``>= 0`` and is no worse; else ``y``."""
    support = np.nonzero(y > 0.0)[0]
    if support.size == 0:
        return y
    polished = _kkt_on_support(matrix, rhs, tension_mask, support)
    if polished.min() < -1e-12 * max(1.0, np.abs(polished).max()):
        return y
    polished = np.maximum(polished, 0.0)
    before = np.linalg.norm(matrix @ y - rhs)
    after = np.linalg.norm(matrix @ polished - rhs)
    worse = np.sum(polished[tension_mask] ** 2) > np.sum(y[tension_mask] ** 2) * (1 + 1e-9) + 1e-30
    return polished if after <= max(before, 1e-14) and not worse else y


def _is_optimal(matrix: np.ndarray, rhs: np.ndarray, tension_mask: np.ndarray, y: np.ndarray,
                multipliers: np.ndarray, tol: float = 1e-7) -> bool:
    """KKT certificate: ``y >= 0`` solves ``matrix y = rhs`` and, with the equality multipliers,
    the reduced gradient ``r = 2 y_s + matrix^T multipliers`` is ``>= 0`` and complementary to ``y``."""
    gradient = 2.0 * np.where(tension_mask, y, 0.0)
    pull = matrix.T @ multipliers
    reduced = gradient + pull
    scale = max(1.0, np.abs(gradient).max(), np.abs(pull).max())
    return bool(np.linalg.norm(matrix @ y - rhs) <= tol and y.min() >= -tol
                and reduced.min() >= -tol * scale
                and np.abs(reduced) @ np.abs(y) <= tol * scale * max(1.0, np.abs(y).sum()))


def _is_bounded_least_squares_optimum(matrix: np.ndarray, target: np.ndarray, y: np.ndarray,
                                      tol: float = 1e-10) -> bool:
    """KKT check of ``y >= 0`` for ``min ||matrix y - target||^2``: gradient ``>= 0`` and ``_|_ y``."""
    gradient = matrix.T @ (matrix @ y - target)
    scale = max(1.0, np.abs(matrix.T @ target).max())
    return bool(gradient.min() >= -tol * scale and np.abs(gradient) @ y <= tol * scale * max(1.0, y.sum()))


def _lawson_hanson(matrix: np.ndarray, target: np.ndarray, start: np.ndarray,
                   max_steps: int = 500) -> np.ndarray:
    """Lawson–Hanson active-set NNLS warm-started from ``start >= 0``; returns ``y >= 0``, shape (n,)."""
    y = start.copy()
    passive = y > 0.0
    blocked = np.zeros_like(passive)  # entered and left at once: skip until another entry sticks
    entering = None
    scale = max(1.0, np.abs(matrix.T @ target).max())
    for _ in range(max_steps):
        while passive.any():
            trial = np.zeros_like(y)
            trial[passive] = np.linalg.lstsq(matrix[:, passive], target, rcond=None)[0]
            leaving = passive & (trial <= 0.0)
            if not leaving.any():
                y = trial
                break
            step = np.min(y[leaving] / (y[leaving] - trial[leaving]))
            y = np.maximum(y + step * (trial - y), 0.0)
            passive &= y > 0.0
            y[~passive] = 0.0
        if entering is not None:
            if passive[entering]:
                blocked[:] = False
            else:
                blocked[entering] = True
        descent = matrix.T @ (target - matrix @ y)
        candidates = ~passive & ~blocked & (descent > 1e-12 * scale)
        if not candidates.any():
            break
        entering = int(np.argmax(np.where(candidates, descent, -np.inf)))
        passive[entering] = True
    return y


def _bounded_least_squares(matrix: np.ndarray, target: np.ndarray) -> np.ndarray:
    """``argmin ||matrix y - target||`` over ``y >= 0``: scipy's ``nnls`` (fast); where it stalls short
    of the optimum (it can on the degenerate generator columns) a warm-started Lawson–Hanson pass,
    then BVLS as the last resort."""
    y = np.maximum(scipy.optimize.nnls(matrix, target, maxiter=50 * matrix.shape[1])[0], 0.0)
    if _is_bounded_least_squares_optimum(matrix, target, y):
        return y
    y = _lawson_hanson(matrix, target, y)
    if _is_bounded_least_squares_optimum(matrix, target, y):
        return y
    return np.maximum(scipy.optimize.lsq_linear(matrix, target, bounds=(0.0, np.inf), method="bvls",
                                                tol=1e-15, max_iter=20 * matrix.shape[1]).x, 0.0)


def _multiplier_method(matrix: np.ndarray, rhs: np.ndarray, tension_mask: np.ndarray,
                       penalty: float = 1e4, max_outer: int = 200, tol: float = 1e-13
                       ) -> tuple[np.ndarray, np.ndarray, int]:
    """``min ||y_s||^2 s.t. matrix y = rhs, y >= 0`` by the method of multipliers; inner steps are
    exact bounded least-squares solves of ``||y_s||^2 + penalty/2 ||matrix y - rhs + lam/penalty||^2``.
    Stops when the equality residual is below ``tol`` and the tensions (unique at the optimum) settle.
    Returns ``(y, multipliers, outer iterations)``; each inner optimum makes the updated multipliers
    exact KKT multipliers of ``y``, so a feasible ``y`` is optimal."""
    scale = np.sqrt(penalty / 2.0)
    selector = np.diag(tension_mask.astype(np.float64))[tension_mask]
    stacked = np.vstack([scale * matrix, selector])
    multipliers = np.zeros(matrix.shape[0])
    y = np.zeros(matrix.shape[1])
    outer = 0
    for outer in range(1, max_outer + 1):
        target = np.concatenate([scale * (rhs - multipliers / penalty), np.zeros(selector.shape[0])])
        y_next = _bounded_least_squares(stacked, target)
        violation = matrix @ y_next - rhs
        multipliers = multipliers + penalty * violation
        tension_step = np.linalg.norm((y_next - y)[tension_mask])
        y = y_next
        if np.linalg.norm(violation) < tol and tension_step < 1e-10 * max(1.0, np.linalg.norm(y[tension_mask])):
            break
    return y, multipliers, outer


def _exact_generators(system: ForceSystem, alpha: float) -> tuple[np.ndarray, bool, int]:
    """Flat ``(4 V,)`` optimum via the generator formulation; ``(x, certified optimal, iterations)``."""
    n_vertices = system.n_vertices
    to_forces = generator_map(n_vertices, alpha)
    a_eq, w = equilibrium_matrix(system), weight_vector(system)
    scale = max(np.linalg.norm(w), 1e-300)
    matrix = (a_eq @ to_forces).toarray()
    rhs = -w / scale
    tension_mask = np.zeros(5 * n_vertices, dtype=bool)
    tension_mask[4::5] = True
    no_tension = _lp_equilibrium(matrix[:, ~tension_mask], rhs)
    if no_tension is not None:
        y = np.zeros(5 * n_vertices)
        y[~tension_mask] = no_tension
        y = _polish_on_support(matrix, rhs, tension_mask, y)
        return scale * (to_forces @ y), True, 1
    if _lp_equilibrium(matrix, rhs) is None:
        return np.full(4 * n_vertices, np.nan), False, 1
    y, multipliers, outer = _multiplier_method(matrix, rhs, tension_mask)
    y = _polish_on_support(matrix, rhs, tension_mask, y)
    return scale * (to_forces @ y), _is_optimal(matrix, rhs, tension_mask, y, multipliers), outer


def _exact_slsqp(system: ForceSystem, alpha: float, n_starts: int = 3) -> tuple[np.ndarray, bool, int]:
    """Flat ``(4 V,)`` optimum of the original formulation with SLSQP: the first of ``n_starts``
    seeded starts that converges to a feasible point, else the best feasible / lowest one."""
    n_vertices = system.n_vertices
    a_eq, w = equilibrium_matrix(system), weight_vector(system)
    scale = max(np.linalg.norm(w), 1e-300)
    a_dense, rhs = a_eq.toarray(), -w / scale
    cone = -friction_matrix(n_vertices, alpha).toarray()  # cone @ x >= 0
    bounds = [(0.0, None), (0.0, None), (None, None), (None, None)] * n_vertices
    constraints = [
        {"type": "eq", "fun": lambda x: a_dense @ x - rhs, "jac": lambda x: a_dense},
        {"type": "ineq", "fun": lambda x: cone @ x, "jac": lambda x: cone},
    ]
    best, best_key, iterations, ok = None, None, 0, False
    for start in range(n_starts):
        x0 = seed_initial_guess(n_vertices, alpha, seed=start) / max(n_vertices, 1)
        result = scipy.optimize.minimize(
            tension_objective, x0, jac=_tension_gradient, method="SLSQP", bounds=bounds,
            constraints=constraints, options={"ftol": 1e-14, "maxiter": 2000})
        iterations += int(result.nit)
        feasible = np.linalg.norm(a_dense @ result.x - rhs) < 1e-9
        key = (not feasible, tension_objective(result.x))
        if best_key is None or key < best_key:
            best, best_key, ok = result.x, key, bool(result.success) and feasible
        if ok:
            break
    return scale * best, ok, iterations


def exact_moi(system: ForceSystem, *, alpha: float = DEFAULT_ALPHA, method: str = "generators") -> ReferenceResult:
    """An accurate solve of ``min sum(s**2)`` s.t. ``A x = -w`` and the friction/compression cone.

    ``method="generators"`` (default): pyramid-generator formulation; an LP (HiGHS) settles
    ``MOI == 0`` and infeasibility (then ``moi = inf``, ``success = False``), otherwise a method of
    multipliers with bounded least-squares inner solves, an exact active-set polish and a KKT
    certificate (``success``). ``method="slsqp"``: the
    original formulation with SLSQP (up to 3 starts; slow beyond ~20 vertices). Forces are returned as ``(V, 4)`` ``(c, s, f1, f2)``.
    """
    start = time.perf_counter()
    if system.n_vertices == 0:
        return _empty_result(system, start)
    if method == "generators":
        x, ok, iterations = _exact_generators(system, alpha)
    elif method == "slsqp":
        x, ok, iterations = _exact_slsqp(system, alpha)
    else:
        raise ValueError(f"exact_moi: method must be 'generators' or 'slsqp', not {method!r}")
    forces = x.reshape(system.n_vertices, 4)
    if not ok and np.isnan(x).all():
        return ReferenceResult(moi=np.inf, forces=forces, residual=np.inf, success=False,
                               n_iterations=iterations, seconds=time.perf_counter() - start)
    residual = equilibrium_residual(system, forces)
    scale = max(np.linalg.norm(weight_vector(system)), 1e-300)
    checks_out = residual <= 1e-8 * scale and cone_violation(forces, alpha) <= 1e-8 * scale
    return ReferenceResult(moi=tension_objective(x), forces=forces, residual=residual,
                           success=ok and checks_out, n_iterations=iterations,
                           seconds=time.perf_counter() - start)

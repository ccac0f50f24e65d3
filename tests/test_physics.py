"""Physics core: analytic cases, invariances, gradients against finite differences."""

import itertools
import os

import jax
import jax.numpy as jnp
import numpy as np
import pytest
import scipy.optimize

from jaxstruct.geometry.boxes import box_frames
from jaxstruct.geometry.interfaces import ContactConfig, compute_interfaces
from jaxstruct.io import load_shape
from jaxstruct.physics.moi import PhysicsConfig, dual_problem, physics_loss, shape_physics
from jaxstruct.physics.pipeline import bucket_for, score_shapes, stack_padded
from jaxstruct.physics.solver import (Relaxation, contact_wrenches, dual_gradient, dual_hessian, dual_objective,
                                      primal_from_dual, solve_dual, status_message)
from jaxstruct.physics.system import force_system, pad_boxes, pad_structure
from jaxstruct.shape import leaf_boxes
from shapes import (block_on_ground, box_solid, floating_block, overhang, plank_against_wall, polygon_area,
                    section_polygon, slab_on_legs)

CHAIR = "tests/data/partnet_chair_example.json"
CONFIG = PhysicsConfig()
COMPILE_BOUND = True  # XLA's optimisations off for this module's programs (tests/conftest.py)


@pytest.fixture(scope="module")
def chair_boxes():
    return leaf_boxes(load_shape(CHAIR))


def short_leg(boxes, lift=0.05):
    """The real chair with its first leg lifted off the ground: it hangs from the seat."""
    out = boxes.copy()
    out[2, 1] += lift
    return out


def padded(boxes):
    interfaces = compute_interfaces(boxes, CONFIG.contact)
    bucket = bucket_for(interfaces.n_parts, len(interfaces.vert_iface))
    assert bucket.n_parts == 8
    structure = jax.tree.map(jnp.asarray, pad_structure(interfaces, bucket.n_parts, bucket.n_verts))
    return jnp.asarray(pad_boxes(boxes, bucket.n_parts)), structure


# --- analytic cases --------------------------------------------------------------------------

def test_box_on_ground_and_slab_on_legs_are_feasible():
    ground, slab = score_shapes([block_on_ground(), slab_on_legs()])
    for score in (ground, slab):
        assert score.status == 0
        assert score.moi < 1e-12
        assert score.hover_penalty == 0.0
        assert score.grounded.all()
    # the ground carries the box's whole weight (volume 1)
    assert np.isclose(ground.compression.sum(), 1.0, rtol=1e-6)
    assert slab.interfaces.n_interfaces == 8  # four legs on the slab, four on the ground


def test_overhang_is_free_before_the_edge_and_grows_after_it():
    offsets = [0.2, 0.4, 0.48, 0.55, 0.6, 0.7, 0.8]
    mois = [s.moi for s in score_shapes([overhang(d) for d in offsets])]
    assert max(mois[:3]) < 1e-12
    assert mois[3] > 1e-4
    assert all(b > 1.5 * a for a, b in zip(mois[3:], mois[4:]))


def test_plank_against_wall_friction_limit():
    steep, flat = score_shapes([plank_against_wall(np.radians(30)), plank_against_wall(np.radians(80))])
    assert steep.interfaces.n_interfaces == 3  # plank-ground, plank-wall, wall-ground
    assert steep.moi < 1e-10
    assert flat.moi > 1e-6
    # with no friction even the steep plank slides
    frictionless = PhysicsConfig(relax=Relaxation(alpha=0.0))
    (slippery,) = score_shapes([plank_against_wall(np.radians(30))], frictionless)
    assert slippery.moi > 1e-6


def test_floating_block_hover_distance_is_exact():
    (score,) = score_shapes([floating_block(height=2.0)])
    assert list(score.grounded) == [True, False]
    assert score.hover_penalty == pytest.approx(2.0, abs=1e-12)
    # a hovering part takes no part in the equilibrium: the grounded one alone is feasible
    assert score.moi < 1e-12


def test_jax_separating_gaps_match_the_host_and_finite_differences():
    from jaxstruct.geometry.boxes import corners, separating_gap
    from jaxstruct.geometry.interfaces import with_ground
    from jaxstruct.physics.system import separating_gaps

    rng = np.random.default_rng(3)
    p = 6
    boxes = np.concatenate([rng.normal(size=(p, 3)), rng.uniform(0.2, 1.0, (p, 3)), rng.normal(size=(p, 6))], axis=1)
    boxes[1, :3] = boxes[0, :3] + 0.1  # overlapping the first
    i, j = np.array([0, 1, 2, 3, 4, 5, 0, 2]), np.array([1, 2, 3, 4, 5, 6, 6, 0])  # 6: the ground
    host = separating_gap(with_ground(box_frames(boxes), ContactConfig()), i, j)
    mask = jnp.ones(p, bool)

    @jax.jit
    def gaps(b):
        return separating_gaps(b, mask, jnp.asarray(i), jnp.asarray(j))

    np.testing.assert_allclose(np.asarray(gaps(jnp.asarray(boxes))), host, rtol=1e-12, atol=1e-12)
    assert (host > 0).sum() >= 4 and host[0] < 0  # separated pairs and an overlapping one
    direction = rng.normal(size=boxes.shape)
    jac = jax.jit(jax.jacfwd(gaps))(jnp.asarray(boxes))
    along = np.einsum("kpc,pc->k", np.asarray(jac), direction)
    h = 1e-6
    central = (np.asarray(gaps(jnp.asarray(boxes + h * direction))) - np.asarray(gaps(jnp.asarray(boxes - h * direction)))) / (2 * h)
    # the ground's height is held: a gap to it moves with the part's bottom alone
    bottoms = [corners(box_frames(b))[..., 1].min(axis=1) for b in (boxes + h * direction, boxes - h * direction)]
    to_ground = j == p
    central[to_ground] = (bottoms[0] - bottoms[1])[i[to_ground]] / (2 * h)
    np.testing.assert_allclose(along, central, rtol=1e-5, atol=1e-8)
    assert np.abs(along).min() > 1e-3


def test_hover_penalty_uses_nearest_grounded_part():
    boxes = np.concatenate([slab_on_legs(), floating_block(height=3.0)[1:]])
    (score,) = score_shapes([boxes])
    centres = boxes[:, :3]
    expected = np.min(np.linalg.norm(centres[:5] - centres[5], axis=1))
    assert score.hover_penalty == pytest.approx(expected, rel=1e-12)


def test_real_partnet_chair_is_feasible(chair_boxes):
    (score,) = score_shapes([chair_boxes])
    assert score.status == 0
    assert score.moi < 1e-6
    assert score.grounded.all()
    assert score.hover_penalty == 0.0
    assert score.interfaces.n_interfaces == 9  # back-seat, 4 legs-seat, 4 legs-ground


def test_short_leg_needs_tension(chair_boxes):
    (score,) = score_shapes([short_leg(chair_boxes)])
    assert score.grounded.all()  # the leg hangs from the seat
    assert score.moi > 1e-5
    assert score.tension.max() > 0


# --- host/JAX consistency, invariance, determinism ------------------------------------------

SIGNS = np.array(list(itertools.product((-1.0, 1.0), repeat=3)))


def box_corners(center, half_sizes, axes) -> np.ndarray:
    """The 8 corners (8, 3) of the box ``center ± half_sizes`` along the columns of ``axes``."""
    return center + (SIGNS * half_sizes) @ axes.T


def boolean_section_of_interface(boxes, interfaces, k, config=ContactConfig()):
    """Interface ``k``'s polygon found apart from the package's clipping: the two boxes (the
    ground as a slab whose top is the lowest corner) moved together along the normal by their gap
    there where the interface's rule closes gaps, grown a side by its rule (``grow_per_size``
    times the smaller diagonal plus ``grow_fixed``), intersected in 3D by manifold3d and
    sliced across the interface normal at the middle of the boxes' overlap along it. Returns the
    corners in the plane's coordinates (k, 2), the plane's basis (3, 3) (normal last) and its height."""
    frames = box_frames(boxes)
    parts = list(zip(frames.centers, frames.half_sizes, frames.axes))
    ground_top = min(box_corners(*part)[:, 1].min() for part in parts)
    parts.append((np.array([0.0, ground_top - 5.0, 0.0]), np.full(3, 5.0), np.eye(3)))  # covers the shape
    owner, axis = int(interfaces.owner[k]), int(interfaces.axis[k])
    basis = parts[owner][2][:, [(axis + 1) % 3, (axis + 2) % 3, axis]]
    pair = (int(interfaces.part_a[k]), int(interfaces.part_b[k]))
    (lo_a, hi_a), (lo_b, hi_b) = ((along.min(), along.max()) for along in
                                  (box_corners(*parts[i]) @ basis[:, 2] for i in pair))
    height = (max(lo_a, lo_b) + min(hi_a, hi_b)) / 2
    gap = max(lo_b - hi_a, lo_a - hi_b, 0.0) if interfaces.closes_gap[k] else 0.0
    a_to_b = interfaces.sign[k] * basis[:, 2]
    grow = interfaces.grow_per_size[k] * min(2 * np.linalg.norm(parts[i][1]) for i in pair) + interfaces.grow_fixed[k]
    solid_a, solid_b = (box_solid(parts[i][0] + step * gap / 2 * a_to_b, *parts[i][1:], 2 * grow)
                        for i, step in zip(pair, (1.0, -1.0)))
    return section_polygon(solid_a ^ solid_b, basis, height), basis, height


def test_jax_vertices_are_the_corners_of_the_boolean_section(chair_boxes):
    """Every vertex JAX recomputes from the box parameters lies on its interface's section plane at
    a corner of the manifold3d polygon, and together they span its whole area."""
    checked = 0
    vertices_of = jax.jit(lambda b, s: force_system(b, s, CONFIG.contact).vertices)
    for boxes in (chair_boxes, plank_against_wall(np.radians(40)), slab_on_legs()):
        interfaces = compute_interfaces(boxes)
        b, s = padded(boxes)
        vertices = np.asarray(vertices_of(b, s))[:len(interfaces.vert_iface)]
        for k in range(interfaces.n_interfaces):
            expected, basis, height = boolean_section_of_interface(boxes, interfaces, k)
            found = vertices[interfaces.vert_iface == k]
            np.testing.assert_allclose(found @ basis[:, 2], height, atol=1e-12)
            in_plane = found @ basis[:, :2]
            gaps = np.linalg.norm(in_plane[:, None, :] - expected[None, :, :], axis=2).min(axis=1)
            assert gaps.max() < 1e-12  # corners only: the slice's collinear points are left out
            assert polygon_area(in_plane) == pytest.approx(polygon_area(expected), rel=1e-10)
            checked += 1
    assert checked == 9 + 3 + 8


def test_order_invariance_and_determinism(chair_boxes):
    """Two separate calls with the shapes in swapped batch rows: each shape's result is bitwise
    the same in both; a permutation of its parts changes only the rounding."""
    boxes = short_leg(chair_boxes)
    perm = np.random.default_rng(0).permutation(len(boxes))
    a, b = score_shapes([boxes, boxes[perm]], with_grad=True)
    b_again, a_again = score_shapes([boxes[perm], boxes], with_grad=True)
    for first, second in ((a, a_again), (b, b_again)):
        assert first.moi == second.moi and first.hover_penalty == second.hover_penalty
        np.testing.assert_array_equal(first.grad, second.grad)
        np.testing.assert_array_equal(first.tension, second.tension)
    assert a.moi > 1e-5
    assert b.moi == pytest.approx(a.moi, rel=1e-9)
    assert b.hover_penalty == pytest.approx(a.hover_penalty, abs=1e-12)
    np.testing.assert_array_equal(b.grounded, a.grounded[perm])
    np.testing.assert_allclose(b.grad, a.grad[perm], rtol=1e-6, atol=1e-9 * np.abs(a.grad).max())


# --- solver internals ------------------------------------------------------------------------

@jax.jit
def _padded_problem(b, s):
    return dual_problem(force_system(b, s, CONFIG.contact), CONFIG.relax)[0]


def _problem(boxes):
    return _padded_problem(*padded(boxes))


def test_gradient_and_hessian_match_autodiff(chair_boxes):
    problem = _problem(short_leg(chair_boxes))
    lam = 1e-7 * jax.random.normal(jax.random.PRNGKey(0), problem.gravity.shape)
    ours, autodiff = jax.jit(lambda lam, problem: (
        (dual_gradient(lam, problem), dual_hessian(lam, problem)),
        (jax.grad(dual_objective)(lam, problem),
         jax.hessian(lambda x: dual_objective(x.reshape(lam.shape), problem))(lam.reshape(-1)))))(lam, problem)
    np.testing.assert_allclose(ours[0], autodiff[0], rtol=1e-8, atol=1e-12)
    np.testing.assert_allclose(ours[1], autodiff[1], rtol=1e-8, atol=1e-6)


def test_relaxed_primal_solved_apart_has_the_dual_forces_and_residual_lambda_over_rho(chair_boxes):
    """The relaxed primal, min over x >= 0 of sum_j q_j x_j^2 / 2 + rho/2 |A x + w|^2 (q = eps for
    the rays, 2 for tension), is a bounded least-squares problem: scipy's NNLS solves it without
    the dual. Its optimum must be the forces x(lambda*) the dual solve gives, with residual
    A x + w = lambda* / rho. A is read off ``contact_wrenches`` column by column."""
    problem = _problem(short_leg(chair_boxes))
    solution = solve_dual(problem, CONFIG.relax)
    assert int(solution.status) == 0
    lam = np.asarray(solution.multipliers).ravel()
    curvature = np.asarray(problem.curvature).ravel()  # 1 / q, 0 for padding
    n = curvature.size
    wrench = jax.jit(jax.jacfwd(lambda x: contact_wrenches(x.reshape(-1, 5), problem).ravel()))
    a = np.asarray(wrench(jnp.zeros(n)))  # (6 P, 5 V)
    rho, w, used = float(problem.penalty), np.asarray(problem.gravity).ravel(), curvature > 0
    stacked = np.vstack([np.sqrt(rho) * a[:, used], np.diag(np.sqrt(1.0 / curvature[used]))])
    x = np.zeros(n)
    x[used] = scipy.optimize.nnls(stacked, np.concatenate([-np.sqrt(rho) * w, np.zeros(used.sum())]),
                                  maxiter=50 * used.sum())[0]
    assert x[4::5].max() > 1e-3  # the short leg needs tension
    # measured: forces agree to 5e-11 (of 0.17), rho (A x + w) to lambda* to 2e-10 (of 0.07)
    np.testing.assert_allclose(x, np.asarray(primal_from_dual(solution.multipliers, problem)).ravel(), atol=1e-9)
    np.testing.assert_allclose(rho * (a @ x + w), lam, atol=1e-8 * np.abs(lam).max())


# --- gradients -------------------------------------------------------------------------------

def _central_difference(fn, boxes, rows, h=1e-6):
    out = np.zeros((len(rows), 12))
    for r_i, r in enumerate(rows):
        for k in range(12):
            plus, minus = boxes.copy(), boxes.copy()
            plus[r, k] += h
            minus[r, k] -= h
            out[r_i, k] = (fn(plus) - fn(minus)) / (2 * h)
    return out


# One compiled single-shape loss (bucket 8 parts) for the finite-difference checks.
@jax.jit
def _loss_fixed_jit(boxes, structure):
    return physics_loss(boxes, structure, CONFIG)[0]


_grad_fixed_jit = jax.jit(jax.grad(lambda boxes, structure: physics_loss(boxes, structure, CONFIG)[0]))


def _loss_fixed(structure):
    return lambda boxes: float(_loss_fixed_jit(jnp.asarray(pad_boxes(boxes, 8)), structure))


@pytest.mark.parametrize("case", ["short_leg", "overhang"])
def test_gradient_matches_finite_differences_with_fixed_interfaces(chair_boxes, case):
    boxes = short_leg(chair_boxes) if case == "short_leg" else overhang(0.7)
    b, structure = padded(boxes)
    grad = np.asarray(_grad_fixed_jit(b, structure))[: len(boxes)]
    rows = list(range(len(boxes)))[:3]
    fd = _central_difference(_loss_fixed(structure), boxes, rows)
    scale = np.abs(grad).max()
    np.testing.assert_allclose(grad[rows], fd, rtol=2e-4, atol=2e-4 * scale)


def test_gradient_matches_finite_differences_through_the_whole_pipeline(chair_boxes):
    boxes = short_leg(chair_boxes)
    (score,) = score_shapes([boxes], with_grad=True)

    def loss(x):
        (s,) = score_shapes([x])
        return s.moi + s.hover_penalty

    fd = _central_difference(loss, boxes, [1, 2])
    np.testing.assert_allclose(score.grad[[1, 2]], fd, rtol=2e-4, atol=2e-4 * np.abs(score.grad).max())


def test_hover_penalty_gradient_moves_the_part_towards_the_ground():
    (score,) = score_shapes([floating_block(2.0)], with_grad=True)
    np.testing.assert_allclose(score.grad[1, :3], [0, 1, 0], atol=1e-9)  # d distance / d centre
    np.testing.assert_allclose(score.grad[0, :3], [0, -1, 0], atol=1e-9)


def test_danskin_value_gradient_agrees_with_implicit_differentiation(chair_boxes):
    boxes = short_leg(chair_boxes)
    b, structure = padded(boxes)

    def relaxed_implicit(x):
        return shape_physics(x, structure, CONFIG).relaxed_value

    def relaxed_danskin(x):
        # lambda* held fixed: d/dx of -phi(lambda*, x) is the value gradient (Danskin)
        system = force_system(x, structure, CONFIG.contact)
        problem, weight, _ = dual_problem(system, CONFIG.relax)
        lam = jax.lax.stop_gradient(solve_dual(problem, CONFIG.relax).multipliers)
        return -dual_objective(lam, problem) * weight**2

    g_implicit, g_danskin = map(np.asarray, jax.jit(lambda x: (jax.grad(relaxed_implicit)(x),
                                                               jax.grad(relaxed_danskin)(x)))(b))
    assert float(np.abs(g_implicit).max()) > 1e-6
    np.testing.assert_allclose(g_implicit, g_danskin, rtol=1e-5, atol=1e-8 * float(np.abs(g_implicit).max()))


def test_moi_is_within_1e6_of_the_exact_qp(chair_boxes):
    """The reported MOI (relaxed solve, then the exact polish) against scipy's exact QP on the
    same force systems; the relaxed optimum alone (exact=False) is below it, by more than
    1e-6 on most of these infeasible shapes (measured: 1e-5 to 7e-5)."""
    from jaxstruct.physics.pipeline import host_force_system
    from jaxstruct.physics.reference import exact_moi

    cases = [overhang(0.55), overhang(0.6), overhang(0.8), plank_against_wall(np.radians(80)),
             short_leg(chair_boxes), short_leg(chair_boxes, 0.08), slab_on_legs(), block_on_ground(),
             chair_boxes, plank_against_wall(np.radians(30))]
    relaxed_config = PhysicsConfig(exact=False)
    relaxed_gaps = []
    for boxes, score, relaxed in zip(cases, score_shapes(cases), score_shapes(cases, relaxed_config)):
        exact = exact_moi(host_force_system(boxes, score.interfaces), alpha=CONFIG.relax.alpha)
        assert exact.success and status_message(score.status) == "successful"
        if exact.moi == 0:
            assert score.moi < 1e-20
        else:
            assert score.moi == pytest.approx(exact.moi, rel=1e-6)
            assert relaxed.moi <= exact.moi * (1 + 1e-9)  # the relaxation can only need less tension
            relaxed_gaps.append(1 - relaxed.moi / exact.moi)
    assert len(relaxed_gaps) == 6 and sum(gap > 1e-6 for gap in relaxed_gaps) >= 4


@pytest.mark.parametrize("name", ["sampled_chair_slow_solve", "sampled_box_slow_solve"])
def test_infeasible_samples_converge_to_the_exact_qp(name):
    """Two shapes sampled from an early VAE (tilted parts, MOI 0.02 / 0.84): their gradient's
    rounding floor is above grad_tol, so only the relative Newton-decrement test ends the
    solve; it used to run to max_steps."""
    from jaxstruct.physics.pipeline import host_force_system
    from jaxstruct.physics.reference import exact_moi

    boxes = leaf_boxes(load_shape(os.path.join(os.path.dirname(__file__), "data", f"{name}.json")))
    (score,) = score_shapes([boxes])
    assert status_message(score.status) == "successful" and score.num_steps < CONFIG.relax.max_steps
    exact = exact_moi(host_force_system(boxes, score.interfaces), alpha=CONFIG.relax.alpha)
    assert exact.success and exact.moi > 1e-3
    assert score.moi == pytest.approx(exact.moi, rel=1e-6)


def test_hessian_adjoint_matches_optimistix_implicit_adjoint(chair_boxes):
    b, structure = padded(short_leg(chair_boxes))

    def moi(x, adjoint):
        system = force_system(x, structure, CONFIG.contact)
        problem, weight, _ = dual_problem(system, CONFIG.relax)
        lam = solve_dual(problem, CONFIG.relax, adjoint=adjoint).multipliers
        return jnp.sum((primal_from_dual(lam, problem)[:, 4] * weight) ** 2)

    g_ours, g_optx = map(np.asarray, jax.jit(lambda x: (jax.grad(moi)(x, "hessian"), jax.grad(moi)(x, "optimistix")))(b))
    assert float(np.abs(g_ours).max()) > 1e-6
    np.testing.assert_allclose(g_ours, g_optx, rtol=1e-6, atol=1e-9 * float(np.abs(g_ours).max()))


def _batch_test_shapes(chair_boxes):
    shapes = [chair_boxes, short_leg(chair_boxes), short_leg(chair_boxes, 0.08), slab_on_legs(), overhang(0.7)]
    return stack_padded(shapes, [compute_interfaces(b, CONFIG.contact) for b in shapes], bucket_for(8, 64))


@pytest.fixture(scope="module")
def shapes_solved_alone(chair_boxes):
    """``(boxes, structure, physics, gradient of the summed MOI)`` of the batch test's shapes,
    each solved alone: the reference of both starts of the batched solve."""
    boxes, structure = _batch_test_shapes(chair_boxes)
    alone = jax.vmap(lambda b, s: shape_physics(b, s, CONFIG))
    solved, gradient = jax.jit(lambda x, s: (alone(x, s), jax.grad(lambda y: jnp.sum(alone(y, s).moi))(x)))(
        boxes, structure)
    return boxes, structure, solved, gradient


@pytest.mark.parametrize("start", ["smoothing", "interior_point"])
def test_batched_solve_gives_every_shape_its_own_solution_and_gradient(shapes_solved_alone, start):
    """solve_dual_batch's passes (here 2 Newton steps for all, then 3 more for one straggler at
    a time), from either start, reach the same MOI and gradient as solving each shape alone."""
    from jaxstruct.physics.moi import batch_physics
    from jaxstruct.physics.solver import BatchSchedule

    boxes, structure, ref, g_ref = shapes_solved_alone
    schedule = BatchSchedule(first_steps=2, straggler_rows=1, more_steps=3, start=start)
    batched = lambda b: batch_physics(b, structure, CONFIG, schedule)  # noqa: E731
    out, g_out = jax.jit(lambda b: (batched(b), jax.grad(lambda y: jnp.sum(batched(y).moi))(b)))(boxes)
    assert np.all(np.asarray(out.status) == 0) and np.all(np.asarray(ref.status) == 0)
    assert int(np.asarray(ref.num_steps).max()) > 5  # the passes were needed
    np.testing.assert_allclose(out.moi, ref.moi, rtol=1e-9, atol=1e-15)
    assert float(np.max(out.moi)) > 1e-5
    # both stop within the solver's tolerance, by different paths: gradients agree to 1e-6 of their scale
    np.testing.assert_allclose(g_out, g_ref, rtol=1e-6, atol=1e-6 * float(jnp.abs(g_ref).max()))


def test_the_interior_point_start_leaves_newton_a_few_steps(chair_boxes):
    """From lambda = 0 the smoothing path takes 6-55 Newton steps on these shapes; from the
    interior point's active set, exact Newton ends in one step, at the same root (the relaxed
    optimum to 1e-12)."""
    from jaxstruct.physics.solver import interior_point_start, newton_root_find

    boxes, structure = _batch_test_shapes(chair_boxes)

    @jax.jit
    def solves(boxes, structure):
        problems = jax.vmap(_padded_problem)(boxes, structure)
        cold = jax.vmap(lambda p: solve_dual(p, CONFIG.relax))(problems)
        start = jax.vmap(interior_point_start)(problems)
        warm = jax.vmap(lambda p, lam: newton_root_find(p, CONFIG.relax, lam, 0.0, CONFIG.relax.max_steps))(
            problems, start.multipliers)
        return problems, cold, start, warm

    problems, cold, start, warm = solves(boxes, structure)
    assert np.all(np.asarray(cold.status) == 0) and np.all(np.asarray(warm.status) == 0)
    assert int(np.asarray(cold.num_steps).max()) >= 30
    assert int(np.asarray(warm.num_steps).max()) <= 1  # measured: one step each
    assert int(np.asarray(start.iterations).max()) < 40  # the interior point converged, not ran out
    value = jax.jit(jax.vmap(dual_objective))
    np.testing.assert_allclose(value(warm.multipliers, problems), value(cold.multipliers, problems), rtol=1e-12)


def test_the_interior_point_stops_on_a_shape_far_from_equilibrium():
    """A teacher-forced decoding of the bench's chairs after 102 training steps (8 leaves, its
    multipliers reach |lambda| ~150): the dual residual rounds at about eps |lambda|, above an
    absolute 1e-14, so a stop that does not scale it by |lambda| runs the interior point to its
    60-iteration cap (measured: 60, and 18 with the scaled test). It stops well before, and
    exact Newton from its start ends at the root in a few steps (smoothing Newton from
    lambda = 0 runs out of its 100 steps here, measured)."""
    from jaxstruct.physics.solver import interior_point_start, newton_root_find

    boxes = leaf_boxes(load_shape(os.path.join(os.path.dirname(__file__), "data", "trained_far_from_equilibrium.json")))
    problem = _padded_problem(*padded(boxes))

    @jax.jit
    def start_then_newton(problem):
        start = interior_point_start(problem)
        return start, newton_root_find(problem, CONFIG.relax, start.multipliers, 0.0, CONFIG.relax.max_steps)

    start, warm = start_then_newton(problem)
    assert float(jnp.max(jnp.abs(start.multipliers))) > 50  # far from equilibrium
    assert int(start.iterations) <= 30
    assert status_message(warm.status) == "successful" and int(warm.num_steps) <= 3


def test_an_unknown_solver_start_is_refused():
    from jaxstruct.physics.solver import BatchSchedule

    with pytest.raises(ValueError, match="unknown solver start 'simplex'"):
        BatchSchedule(start="simplex").newton_first_steps()


# --- status -------------------------------------------------------------------------------------

def test_status_names_round_trip_through_optimistix_results():
    import optimistix as optx

    from jaxstruct.physics.solver import STATUS_NAMES, status_index

    for index, name in enumerate(STATUS_NAMES):
        assert int(status_index(getattr(optx.RESULTS, name))) == index
        assert status_message(index) == name
    assert status_message(status_index(optx.RESULTS.singular)) == "failed"  # a linear-solve result we never make
    batched = jax.vmap(lambda bad: optx.RESULTS.where(bad, optx.RESULTS.nonfinite, optx.RESULTS.successful))(
        jnp.array([True, False]))  # as a vmapped solve returns them
    assert [status_message(i) for i in status_index(batched)] == ["nonfinite", "successful"]


def test_a_non_finite_iterate_stops_the_solve_with_its_own_status(chair_boxes):
    """Friction 1e200: every input is finite, but the Hessian's entries (alpha^2 / eps) overflow,
    so the very first Newton iterate is NaN. The solve stops there, after one step, with
    'nonfinite'; running out of steps on a sound problem is 'nonlinear_max_steps_reached'."""
    b, s = padded(short_leg(chair_boxes))
    system = force_system(b, s, CONFIG.contact)
    overflowing = Relaxation(alpha=1e200)
    problem, _, _ = dual_problem(system, overflowing)
    assert bool(jnp.all(jnp.isfinite(problem.generators)))
    solution = solve_dual(problem, overflowing)
    assert status_message(solution.status) == "nonfinite" and int(solution.num_steps) == 1
    assert not bool(jnp.all(jnp.isfinite(solution.multipliers)))
    short = Relaxation(max_steps=2)
    sound, _, _ = dual_problem(system, short)
    stopped = solve_dual(sound, short)
    assert status_message(stopped.status) == "nonlinear_max_steps_reached" and int(stopped.num_steps) == 2
    assert bool(jnp.all(jnp.isfinite(stopped.multipliers)))


def test_moi_command_prints_the_nonfinite_status(tmp_path, capsys):
    """``jaxstruct moi`` rejects NaN boxes on input, so the degenerate system comes from the
    friction coefficient: a finite --alpha 1e200 overflows the solve (see above)."""
    import json

    from jaxstruct.cli import main

    path = tmp_path / "chair.json"
    path.write_text(open(CHAIR).read())
    assert main(["moi", str(path), "--json", "--alpha", "1e200"]) == 0
    (record,) = json.loads(capsys.readouterr().out)
    assert record["status"] == "nonfinite" and record["n_parts"] == 6
    assert main(["moi", str(path), "--alpha", "1e200"]) == 0
    assert "status=nonfinite" in capsys.readouterr().out
    assert main(["moi", str(path), "--json"]) == 0
    assert json.loads(capsys.readouterr().out)[0]["status"] == "successful"

"""The host MOI references (jaxstruct.physics.reference) on systems with hand-derived answers."""

import numpy as np
import pytest

from jaxstruct.physics.reference import (
    ForceSystem, ReferenceResult, compression_matrix, cone_violation, equilibrium_matrix,
    equilibrium_residual, exact_moi, friction_matrix, make_force_system, seed_initial_guess,
    seed_moi, tangent_frames, weight_vector,
)

ALPHA = 0.7


def rectangle_vertices(center, u, v, n_u=2, n_v=2) -> np.ndarray:
    """A ``n_u x n_v`` grid spanning the rectangle ``center ± u/2 ± v/2``, shape (n_u n_v, 3)."""
    center, u, v = (np.asarray(a, dtype=float) for a in (center, u, v))
    return np.array([center + (i / (n_u - 1) - 0.5) * u + (j / (n_v - 1) - 0.5) * v
                     for i in range(n_u) for j in range(n_v)])


def interface(center, u, v, normal, part_a, part_b, n_u=2, n_v=2):
    """Vertices (k, 3), normals (k, 3), part_a (k,), part_b (k,) of one rectangular interface."""
    vertices = rectangle_vertices(center, u, v, n_u, n_v)
    k = len(vertices)
    return vertices, np.tile(normal, (k, 1)), np.full(k, part_a), np.full(k, part_b)


def assemble(pieces, centroids, weights) -> ForceSystem:
    vertices, normals, part_a, part_b = (np.concatenate([p[i] for p in pieces]) for i in range(4))
    return make_force_system(vertices, normals, part_a, part_b, centroids, weights)


def block_on_ground(centroid_x: float, weight=1.0, length=1.0, half_depth=0.5, height=0.5) -> ForceSystem:
    """One part on the ground (index 1) through 4 vertices at x in {0, length}, z = ±half_depth."""
    pad = interface((length / 2, 0, 0), (length, 0, 0), (0, 0, 2 * half_depth), (0, 1, 0), 1, 0)
    return assemble([pad], [[centroid_x, height, 0.0]], [weight])


def overhang_moi(centroid_x: float, weight=1.0, length=1.0) -> float:
    """Analytic MOI of ``block_on_ground``.

    Vertical forces N0 (pair at x = 0) and NL (pair at x = L): N0 + NL = W and, about the centroid,
    sum (x - cx) N = 0 (friction cannot help: its net x force must vanish) give N0 = W (1 - cx / L).
    Beyond the edge (cx > L) the pair at x = 0 pulls: tension W (cx / L - 1) split equally over two
    vertices, so MOI = 2 (W (cx / L - 1) / 2)^2 = W^2 (cx / L - 1)^2 / 2; 0 for 0 <= cx <= L.
    """
    return weight ** 2 * max(centroid_x / length - 1.0, 0.0) ** 2 / 2.0


def block_on_wall(depth: float, weight=1.0, half_side=0.5, walls=1) -> ForceSystem:
    """A block whose only support is a vertical wall (the ground, index 1) at x = 0: 4 vertices at
    (0, ±a, ±a), normal +x (wall into block), centroid (d/2, 0, 0). ``walls=2`` adds a second wall at
    x = d facing the other way (the block is wedged)."""
    square = ((0, 2 * half_side, 0), (0, 0, 2 * half_side))
    pieces = [interface((0, 0, 0), *square, (1, 0, 0), 1, 0)]
    if walls == 2:
        pieces.append(interface((depth, 0, 0), *square, (-1, 0, 0), 1, 0))
    return assemble(pieces, [[depth / 2, 0.0, 0.0]], [weight])


def wall_moi(depth: float, weight=1.0, half_side=0.5, alpha=ALPHA) -> float:
    """Analytic MOI of ``block_on_wall`` (one wall).

    Net normal forces N = c - s (along +x), tangential T (along +y). Equilibrium of the block:
    sum N = 0, sum T = W, and the torque about z about the centroid, -(d/2) sum T - sum y N = 0, so
    the top pair (y = +a) carries N_top = -m and the bottom pair N_bottom = +m per vertex, with
    m = d W / (8 a). The problem is convex and mirror-symmetric in z, so a z-symmetric optimum exists:
    per vertex top (c_t, s_t), bottom (c_b, s_b) with c_t = s_t - m >= 0 and c_b = s_b + m.
    Friction |T| <= alpha c must supply the weight: 2 alpha (c_t + c_b) >= W, i.e.
    s_t + s_b >= K = W / (2 alpha). Minimise 2 (s_t^2 + s_b^2) with s_t >= m, s_b >= 0:
      m >= K:          s_t = m, s_b = 0            -> MOI = 2 m^2
      m <= K / 2:      s_t = s_b = K / 2           -> MOI = K^2
      K / 2 < m < K:   s_t = m, s_b = K - m        -> MOI = 2 (m^2 + (K - m)^2)
    (Friction needs compression, and on a single vertical wall every compression must be balanced
    by tension, so the block always needs tension, even a flat plate with d = 0.)
    """
    m = depth * weight / (8.0 * half_side)
    k = weight / (2.0 * alpha)
    if m >= k:
        return 2.0 * m * m
    if m <= k / 2.0:
        return k * k
    return 2.0 * (m * m + (k - m) ** 2)


def chair_system(back="on_seat") -> ForceSystem:
    """A 6-part chair, 44 vertices: seat (0), legs (1-4), back (5), ground 6.

    Legs stand on the ground and carry the seat (4 vertices per contact). ``back="on_seat"``: the
    back stands on the seat's rear strip (3 x 4 vertices, feasible). ``back="rear_face"``: the
    back is glued to the seat's rear face (vertical interface, needs tension).
    """
    ground, pieces = 6, []
    centroids, weights = [[0.0, 0.45, 0.0]], [0.6 * 0.1 * 0.6]
    for leg, (x, z) in enumerate([(-0.25, -0.25), (0.25, -0.25), (-0.25, 0.25), (0.25, 0.25)], start=1):
        centroids.append([x, 0.2, z])
        weights.append(0.05 * 0.4 * 0.05)
        pieces.append(interface((x, 0.0, z), (0.05, 0, 0), (0, 0, 0.05), (0, 1, 0), ground, leg))
        pieces.append(interface((x, 0.4, z), (0.05, 0, 0), (0, 0, 0.05), (0, 1, 0), leg, 0))
    weights.append(0.6 * 0.6 * 0.05)
    if back == "on_seat":
        centroids.append([0.0, 0.8, -0.275])
        pieces.append(interface((0, 0.5, -0.275), (0.6, 0, 0), (0, 0, 0.05), (0, 1, 0), 0, 5, 4, 3))
    else:
        centroids.append([0.0, 0.6, -0.325])
        pieces.append(interface((0, 0.45, -0.3), (0.6, 0, 0), (0, 0.1, 0), (0, 0, -1), 0, 5, 4, 3))
    return assemble(pieces, centroids, weights)


def normal_force(result: ReferenceResult) -> np.ndarray:
    return result.forces[:, 0] - result.forces[:, 1]


# --------------------------------------------------------------------------- construction


def test_tangent_frames_are_orthonormal_and_right_handed():
    normals = np.random.default_rng(0).normal(size=(20, 3))
    normals = np.vstack([normals / np.linalg.norm(normals, axis=1, keepdims=True), np.eye(3), -np.eye(3)])
    t = tangent_frames(normals)
    assert t.shape == (26, 2, 3)
    np.testing.assert_allclose(np.linalg.norm(t, axis=2), 1.0, atol=1e-12)
    np.testing.assert_allclose(np.einsum("vi,vi->v", t[:, 0], t[:, 1]), 0.0, atol=1e-12)
    np.testing.assert_allclose(np.cross(t[:, 0], t[:, 1]), normals, atol=1e-12)


def test_make_force_system_rejects_bad_input():
    v, n, a, b = interface((0, 0, 0), (1, 0, 0), (0, 0, 1), (0, 1, 0), 1, 0)
    with pytest.raises(ValueError, match="outside"):
        make_force_system(v, n, a + 1, b, [[0, 1, 0]], [1.0])
    with pytest.raises(ValueError, match="itself"):
        make_force_system(v, n, b, b, [[0, 1, 0]], [1.0])
    with pytest.raises(ValueError, match="weights"):
        make_force_system(v, n, a, b, [[0, 1, 0]], [1.0, 2.0])


def test_matrices_have_the_seed_layout():
    system = chair_system()
    n_vertices, n_parts = system.n_vertices, system.n_parts
    assert (n_vertices, n_parts) == (44, 6)
    assert equilibrium_matrix(system).shape == (6 * n_parts, 4 * n_vertices)
    assert weight_vector(system).shape == (6 * n_parts,)
    assert friction_matrix(n_vertices).shape == (4 * n_vertices, 4 * n_vertices)
    assert compression_matrix(n_vertices).shape == (2 * n_vertices, 4 * n_vertices)
    guess = seed_initial_guess(n_vertices, ALPHA, seed=3).reshape(n_vertices, 4)
    assert np.all(guess[:, 1] == 0.0) and np.all(guess[:, 0] > 0.0)
    assert cone_violation(guess, ALPHA) == 0.0
    assert np.all(friction_matrix(n_vertices) @ guess.ravel() <= 0.0)


def test_equilibrium_matrix_is_newton_and_torque():
    """One vertex pushing part 0 up at (1, 0, 0) with the part's centroid at the origin: force
    (0, c, 0), torque (1, 0, 0) x (0, c, 0) = (0, 0, c); part_a (ground) has no rows."""
    system = make_force_system([[1.0, 0.0, 0.0]], [[0, 1, 0]], [1], [0], [[0, 0, 0]], [1.0])
    forces = np.array([2.0, 0.5, 0.0, 0.0])  # c = 2, s = 0.5 -> net 1.5 up
    np.testing.assert_allclose(equilibrium_matrix(system) @ forces, [0, 1.5, 0, 0, 0, 1.5], atol=1e-12)


# --------------------------------------------------------------------------- physics


def test_box_resting_on_ground_is_feasible_and_carries_its_weight():
    system = block_on_ground(centroid_x=0.5, weight=2.0)
    for result in (exact_moi(system), seed_moi(system)):
        assert result.success
        assert result.moi < 1e-4 * 2.0 ** 2
        assert result.residual < 1e-9
        assert np.sum(normal_force(result)) == pytest.approx(2.0, rel=1e-9)
    assert exact_moi(system).moi == pytest.approx(0.0, abs=1e-20)


@pytest.mark.parametrize("centroid_x", [0.0, 0.3, 0.5, 1.0, 1.1, 1.25, 1.5, 2.0, 3.0])
def test_overhang_matches_the_lever_rule(centroid_x):
    result = exact_moi(block_on_ground(centroid_x))
    assert result.success and result.residual < 1e-9
    assert result.moi == pytest.approx(overhang_moi(centroid_x), rel=1e-7, abs=1e-14)


def test_overhang_moi_is_zero_until_the_edge_then_grows():
    inside = [exact_moi(block_on_ground(x)).moi for x in (0.2, 0.6, 1.0)]
    beyond = [exact_moi(block_on_ground(x)).moi for x in (1.1, 1.3, 1.6, 2.0)]
    assert max(inside) < 1e-14
    assert beyond[0] > 0 and np.all(np.diff(beyond) > 0)


# ``wall_moi``'s three regimes by hand, with W = 1, a = 0.5, alpha = 0.7: K = W / (2 alpha) = 5/7 and
# m = d / 4. d = 0 and d = 1 (m = 1/4 <= K/2 = 5/14): K^2 = 25/49; d = 2.4 (K/2 < m = 3/5 < K):
# 2 (m^2 + (K - m)^2) = 2 (9/25 + 16/1225) = 914/1225; d = 4 (m = 1 >= K): 2 m^2 = 2.
@pytest.mark.parametrize("depth, expected", [
    pytest.param(0.0, 25 / 49, id="flat"), pytest.param(1.0, 25 / 49, id="shallow"),
    pytest.param(2.4, 914 / 1225, id="middle"), pytest.param(4.0, 2.0, id="deep"),
])
def test_block_on_a_wall_needs_the_analytic_tension(depth, expected):
    assert wall_moi(depth) == pytest.approx(expected, rel=1e-12)
    result = exact_moi(block_on_wall(depth))
    assert result.success
    assert result.moi == pytest.approx(expected, rel=1e-7)
    assert cone_violation(result.forces, ALPHA) < 1e-12


def test_block_wedged_between_two_walls_is_held_by_friction():
    result = exact_moi(block_on_wall(1.0, walls=2))
    assert result.success and result.moi == pytest.approx(0.0, abs=1e-20)
    assert normal_force(result).min() > -1e-12


@pytest.mark.parametrize("system_name", ["overhang_1.2", "overhang_1.5", "overhang_2", "wall_1", "wall_2.4", "wall_4"])
def test_seed_method_agrees_with_the_exact_qp_where_moi_is_positive(system_name):
    kind, value = system_name.split("_")
    system = block_on_ground(float(value)) if kind == "overhang" else block_on_wall(float(value))
    exact, seed = exact_moi(system), seed_moi(system)
    assert exact.moi > 0.01
    assert seed.success and seed.residual < 1e-8
    assert seed.moi == pytest.approx(exact.moi, rel=0.01)
    assert seed.moi >= exact.moi * (1 - 1e-9)  # a feasible point cannot beat the optimum


@pytest.mark.parametrize("system_name", ["overhang_1.5", "overhang_0.5", "wall_2.4", "wall_4", "wedged", "two_parts"])
def test_generator_and_slsqp_formulations_agree(system_name):
    if system_name == "wedged":
        system = block_on_wall(1.0, walls=2)
    elif system_name == "two_parts":  # a tilted plank leaning on a block that rests on the ground
        pad = interface((0.5, 0, 0), (1, 0, 0), (0, 0, 1), (0, 1, 0), 2, 0)
        lean = interface((1.2, 0.5, 0), (0, 0.3, 0), (0, 0, 0.6), (1, 0.2, 0), 0, 1)
        system = assemble([pad, lean], [[0.5, 0.25, 0], [1.6, 0.9, 0]], [1.0, 0.4])
    else:
        kind, value = system_name.split("_")
        system = block_on_ground(float(value)) if kind == "overhang" else block_on_wall(float(value))
    generators, slsqp = exact_moi(system), exact_moi(system, method="slsqp")
    assert generators.success and slsqp.success
    assert generators.moi == pytest.approx(slsqp.moi, rel=1e-6, abs=1e-12)


# Back weight 0.6 x 0.6 x 0.05 = 0.018. On the rear face friction alone carries it, along the
# pyramid's t1 = -y: sum c >= W / alpha; the normal forces cancel (sum (c - s) = 0), so
# sum s >= W / alpha, and min sum s^2 spreads that evenly over the 12 vertices: W^2 / (12 alpha^2)
# (the torque is met by shifting compression between the rows).
REAR_FACE_MOI = 0.018**2 / (12 * ALPHA**2)


# The seed's trust-constr stops on its ``gtol`` test while its barrier parameter is still 1e-6 to
# 6e-6, with c and s of a few 1e-3 at every one of the 44 vertices (cancelling): sum s^2 carries
# a bias of order V * mu. Measured (scipy 1.17, seed 0): 5.47e-4 over the exact 0 on the seat, and
# 9.80e-5 over the exact 5.51e-5 (1.78x it) on the rear face. The bounds sit ~10% above those.
@pytest.mark.parametrize("back, exact_moi_value, excess_bound", [
    pytest.param("on_seat", 0.0, 6e-4, id="on_seat"),
    pytest.param("rear_face", REAR_FACE_MOI, 2.0 * REAR_FACE_MOI, id="rear_face"),
])
def test_chair_seed_method_bounds_the_exact_optimum(back, exact_moi_value, excess_bound):
    """44 vertices, 6 parts: the exact QP hits the hand-derived optimum; the seed's method sits
    above it (a feasible point) by no more than its measured barrier bias."""
    system = chair_system(back)
    exact, seed = exact_moi(system), seed_moi(system)
    assert exact.success and exact.residual < 1e-10
    assert exact.moi == pytest.approx(exact_moi_value, rel=1e-9, abs=1e-20)
    assert seed.success and seed.residual < 1e-8
    assert exact.moi * (1 - 1e-9) <= seed.moi <= exact.moi + excess_bound


def test_rear_face_chair_is_the_wall_case_for_the_back():
    """The back hangs on the seat's vertical rear face like ``block_on_wall`` on a 0.6 x 0.1 face
    with 12 vertices; the exact MOI is positive and tension sits on the back's interface only."""
    system = chair_system("rear_face")
    result = exact_moi(system)
    tension = result.forces[:, 1]
    on_back = system.part_b == 5
    assert result.moi > 0 and tension[on_back].max() > 0
    assert tension[~on_back].max(initial=0.0) < 1e-12


def test_hovering_cluster_is_infeasible():
    """Part 1 touches only part 0, which touches nothing else: no equilibrium even with tension."""
    v, n, a, b = interface((0, 1, 0), (1, 0, 0), (0, 0, 1), (0, 1, 0), 0, 1)
    system = make_force_system(v, n, a, b, [[0, 0.5, 0], [0, 1.5, 0]], [1.0, 1.0])
    result = exact_moi(system)
    assert not result.success and result.moi == np.inf


def test_seed_moi_initial_guess_options():
    system = block_on_ground(1.5)
    for guess in ("seed", "zero", np.zeros((4, 4))):
        assert seed_moi(system, initial_guess=guess).moi == pytest.approx(0.125, rel=0.01)
    with pytest.raises(ValueError):
        seed_moi(system, initial_guess="random")
    with pytest.raises(ValueError):
        exact_moi(system, method="simplex")


@pytest.mark.parametrize("per_vertex, expected", [
    # the lever rule (centroid x = 1.5 on a pad spanning x in [0, 1]): 0.75 compression at each
    # x = 1 vertex, 0.25 tension at each x = 0 one; force 2 (0.75 - 0.25) = 1 meets the weight,
    # torque about z sum (x - 1.5) N = 2 (-0.5 * 0.75 + 1.5 * 0.25) = 0
    ([(0.0, 0.25), (0.0, 0.25), (0.75, 0.0), (0.75, 0.0)], 0.0),
    # no force: only the weight is left, |(0, -1, 0, 0, 0, 0)| = 1
    ([(0.0, 0.0)] * 4, 1.0),
    # 0.25 up at each vertex: the force balances, the torque about z is sum (x - 1.5) 0.25 = -1
    ([(0.25, 0.0)] * 4, 1.0),
    # 0.5 up at each vertex: net force 1 up and torque -2, |(0, 1, 0, 0, 0, -2)| = sqrt(5)
    ([(0.5, 0.0)] * 4, np.sqrt(5.0)),
])
def test_equilibrium_residual_of_hand_built_forces(per_vertex, expected):
    """``equilibrium_residual`` of ``block_on_ground(1.5)`` (vertices at x = 0, 0, 1, 1) for
    forces whose net wrench on the block is worked out by hand."""
    forces = np.zeros((4, 4))
    forces[:, :2] = per_vertex
    assert equilibrium_residual(block_on_ground(1.5), forces) == pytest.approx(expected, abs=1e-14)


# --------------------------------------------------------------------------- the JAX solver on these systems


def jax_moi(system: ForceSystem, exact: bool = True):
    """``physics.moi.system_moi``: the relaxed solve, then (``exact``) the exact polish."""
    from jaxstruct.physics.moi import system_moi

    return system_moi(system, exact=exact)


ANALYTIC_SYSTEMS = {
    **{f"overhang_{x}": (lambda x=x: block_on_ground(x), overhang_moi(x)) for x in (0.5, 1.2, 1.5, 2.0, 3.0)},
    **{f"wall_{d}": (lambda d=d: block_on_wall(d), wall_moi(d)) for d in (0.0, 2.4, 4.0)},
    "wedged": (lambda: block_on_wall(1.0, walls=2), 0.0),
    "chair_on_seat": (lambda: chair_system("on_seat"), 0.0),
    "chair_rear_face": (lambda: chair_system("rear_face"), REAR_FACE_MOI),
}


@pytest.mark.parametrize("name", sorted(ANALYTIC_SYSTEMS))
def test_jax_moi_is_the_analytic_optimum_within_1e6(name):
    """The relaxed solve alone is 1e-6 to 1e-5 (relative) below these optima (measured: 2.6e-6 on
    overhang_1.2, 1.05e-5 on overhang_3.0 and wall_4.0); polished, the JAX MOI is the exact one
    (measured: below 1e-15 relative, and below 1e-40 where it is 0)."""
    build, expected = ANALYTIC_SYSTEMS[name]
    result = jax_moi(build())
    assert int(result.status) == 0 and bool(result.exact)
    if expected == 0:
        assert float(result.moi) < 1e-30
    else:
        assert float(result.moi) == pytest.approx(expected, rel=1e-6)


@pytest.mark.parametrize("name", ["overhang_3.0", "wall_4.0"])
def test_without_the_polish_the_jax_moi_is_the_relaxed_one(name):
    """exact=False reports the relaxed optimum, whose residual penalty lets the system carry
    less tension than the exact one: below by more than the 1e-6 the polish guarantees."""
    build, expected = ANALYTIC_SYSTEMS[name]
    relaxed = jax_moi(build(), exact=False)
    assert int(relaxed.status) == 0 and not bool(relaxed.exact)
    assert expected * (1 - 1e-3) < float(relaxed.moi) < expected * (1 - 2e-6)


def test_jax_moi_keeps_the_relaxed_optimum_where_no_exact_equilibrium_exists():
    """``block_on_ground(1.5)`` (part 0) carrying part 1 (weight 0.2) on two vertices along z at
    x = 1.5. Centred over that line, the pair is the lever rule's block of weight 1.2 at x = 1.5:
    MOI 1.2^2 (1.5 - 1)^2 / 2 = 0.18, exactly. Moved off the line by 0.3, nothing can resist part
    1's torque about the line: the exact QP has no solution (MOI inf), the polish cannot drive the
    residual down, and the relaxed optimum is reported, not flagged exact."""
    pad = interface((0.5, 0, 0), (1, 0, 0), (0, 0, 1), (0, 1, 0), 2, 0)
    line = ([[1.5, 1.0, -0.2], [1.5, 1.0, 0.2]], [[0, 1, 0]] * 2, np.array([0, 0]), np.array([1, 1]))

    def stack(offset):
        return assemble([pad, line], [[1.5, 0.5, 0.0], [1.5 + offset, 1.5, 0.0]], [1.0, 0.2])

    centred = jax_moi(stack(0.0))
    assert bool(centred.exact) and float(centred.moi) == pytest.approx(overhang_moi(1.5, weight=1.2), rel=1e-6)
    assert overhang_moi(1.5, weight=1.2) == pytest.approx(0.18, rel=1e-12)
    off_line = stack(0.3)
    assert exact_moi(off_line).moi == np.inf
    result, relaxed = jax_moi(off_line), jax_moi(off_line, exact=False)
    assert int(result.status) == 0 and not bool(result.exact)
    assert float(relaxed.moi) > 0.1 and float(result.moi) == float(relaxed.moi)

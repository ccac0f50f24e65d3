"""Contact regions where the parts really touch: boxes moved together by their gap along the
normal, then grown by rel_tol / 2 of the pair's size (the smaller diagonal) a side.

The expectations are derived by hand: the strip a tilted box gets around its lowest edge, the
minimum tension that holds a box on such a strip, the footprints of legs on the ground."""

import itertools

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from jaxstruct.geometry.interfaces import ContactConfig, compute_interfaces
from jaxstruct.physics.moi import PhysicsConfig
from jaxstruct.physics.pipeline import bucket_for, host_force_system, score_shapes
from jaxstruct.physics.reference import exact_moi
from jaxstruct.physics.system import force_system, pad_boxes, pad_structure
from jaxstruct.shape import make_box
from shapes import rot_z

COMPILE_BOUND = True  # XLA's optimisations off for this module's programs (tests/conftest.py)

CONFIG = PhysicsConfig()
REL_TOL = ContactConfig().rel_tol
# the tipped box: its centre of mass is over its lowest edge at 30 degrees (tan 30 = W / H)
W, H, D = 0.5, 0.5 / np.tan(np.radians(30)), 0.4


def tipped_box(theta_deg: float, scale: float = 1.0, lowest: float = 0.0) -> np.ndarray:
    """The W x H x D box (times ``scale``) tilted by theta about z, resting on its lowest edge
    (along z) at height ``lowest``, its centre at x = 0: a (12,) box."""
    x, y = rot_z(np.radians(theta_deg))
    s, c = np.sin(np.radians(theta_deg)), np.cos(np.radians(theta_deg))
    return make_box((0, lowest + scale * (W / 2 * s + H / 2 * c), 0), (scale * W, scale * H, scale * D), x, y)


def edge_strip(theta_deg: float, scale: float = 1.0) -> tuple[float, float, float]:
    """By hand: the strip ``[x1, x2]`` (and its half depth along z) where the tipped box touches a
    flat support at its lowest edge. Grown by g a side, its lowest corner
    P = centre + (W/2 + g) x_axis - (H/2 + g) y_axis lies g (s + c) below the support plane; its
    bottom face rises from P along -x_axis = (-c, s), its side face along y_axis = (s, c)."""
    s, c = np.sin(np.radians(theta_deg)), np.cos(np.radians(theta_deg))
    g = REL_TOL * scale * np.sqrt(W**2 + H**2 + D**2) / 2
    corner_x = (scale * W / 2 + g) * c - (scale * H / 2 + g) * s
    depth = g * (s + c)
    return corner_x - depth * c / s, corner_x + depth * s / c, scale * D / 2 + g


def least_tension_moi(weight: float, x1: float, x2: float) -> float:
    """By hand: the MOI of a weight at x = 0 held by a strip [x1, x2] (two lines of two vertices
    each). Moments about z fix the normal forces on the lines, N1 + N2 = weight and
    N1 x1 + N2 x2 = 0; friction cannot help (it is level with both lines). The line away from
    the centre pulls with T = weight · dist / (x2 - x1), best split evenly over its two
    vertices: MOI = 2 (T / 2)^2."""
    dist = max(x1, -x2, 0.0)
    return (weight * dist / (x2 - x1)) ** 2 / 2


ANGLES = [3, 6, 9, 12, 15, 18, 21, 24, 27, 28, 29, 30, 31, 32, 33, 36, 39, 42, 45]


@pytest.mark.parametrize("scale", [1.0, 0.2])
def test_tipped_box_needs_tension_unless_its_centre_is_over_the_edge(scale):
    shapes = [np.stack([tipped_box(a, scale)]) for a in ANGLES]
    weight = scale**3 * W * H * D
    standing = []
    for angle, boxes, score in zip(ANGLES, shapes, score_shapes(shapes)):
        x1, x2, half_depth = edge_strip(angle, scale)
        polygon = score.interfaces.polygons()[0]
        expected = [(x, 0.0, z) for x in (x1, x2) for z in (-half_depth, half_depth)]
        np.testing.assert_allclose(polygon[np.lexsort((polygon[:, 2], polygon[:, 0]))], expected,
                                   atol=1e-12 * scale)
        assert score.status == 0 and score.hover_penalty == 0.0
        moi = least_tension_moi(weight, x1, x2)
        if moi == 0.0:
            standing.append(angle)
            assert score.moi < 1e-12 * weight**2
        else:
            # measured: the relaxation stays within 0.5% below the exact minimum
            assert moi * (1 - 1e-2) <= score.moi <= moi * (1 + 1e-9)
            assert score.moi > 1e-3 * weight**2
    assert standing == [29, 30]  # the centre of mass is over the strip only within 1 degree of 30


def test_tipped_box_moi_matches_the_exact_qp():
    angles = [3, 15, 31, 45]
    shapes = [np.stack([tipped_box(a)]) for a in angles]
    for angle, boxes, score in zip(angles, shapes, score_shapes(shapes)):
        exact = exact_moi(host_force_system(boxes, score.interfaces), alpha=CONFIG.relax.alpha)
        assert exact.success
        assert exact.moi == pytest.approx(least_tension_moi(W * H * D, *edge_strip(angle)[:2]), rel=1e-6)
        assert score.moi == pytest.approx(exact.moi, rel=1e-2) and score.moi <= exact.moi * (1 + 1e-9)


@pytest.mark.parametrize("gap", [0.0, 0.004, 0.008])
def test_tipped_box_on_a_block_touches_it_on_the_same_strip_whatever_the_gap(gap):
    """A gap below contact_tol is closed before growing: the strip is where the box meets the
    block (a slab on the ground), at the middle of the gap, as wide as on the ground."""
    block = make_box((0, 0.9, 0), (1.5, 0.2, 1.5))
    boxes = np.stack([block, tipped_box(15, lowest=1.0 + gap)])
    (score,) = score_shapes([boxes])
    interfaces = score.interfaces
    (k,) = [i for i in range(interfaces.n_interfaces) if 2 not in (interfaces.part_a[i], interfaces.part_b[i])]
    assert interfaces.closes_gap[k] and interfaces.grow_per_size[k] == REL_TOL / 2
    x1, x2, half_depth = edge_strip(15)
    polygon = interfaces.polygons()[k]
    expected = [(x, 1.0 + gap / 2, z) for x in (x1, x2) for z in (-half_depth, half_depth)]
    np.testing.assert_allclose(polygon[np.lexsort((polygon[:, 2], polygon[:, 0]))], expected, atol=1e-12)
    moi = least_tension_moi(W * H * D, x1, x2)
    exact = exact_moi(host_force_system(boxes, interfaces), alpha=CONFIG.relax.alpha)
    assert exact.success and exact.moi == pytest.approx(moi, rel=1e-6)
    assert moi * (1 - 1e-2) <= score.moi <= moi * (1 + 1e-9)


def test_parallel_faces_a_small_gap_apart_keep_their_whole_overlap():
    """Two unit cubes 0.006 apart (below contact_tol), the upper shifted 0.3 along x: the square
    they share, grown by rel_tol / 2 of the diagonal, at the middle of the gap."""
    boxes = np.stack([make_box((0, 0.5, 0), (1, 1, 1)), make_box((0.3, 1.506, 0), (1, 1, 1))])
    (score,) = score_shapes([boxes])
    interfaces = score.interfaces
    (k,) = [i for i in range(interfaces.n_interfaces) if interfaces.part_a[i] != 2]
    polygon = interfaces.polygons()[k]
    g = REL_TOL * np.sqrt(3) / 2
    expected = [(x, 1.003, z) for x in (-0.2 - g, 0.5 + g) for z in (-0.5 - g, 0.5 + g)]
    np.testing.assert_allclose(polygon[np.lexsort((polygon[:, 2], polygon[:, 0]))], expected, atol=1e-12)
    assert score.moi < 1e-12 and score.grounded.all()


@pytest.mark.parametrize("spread", [1e-3, 0.015])
def test_legs_of_slightly_different_lengths_all_carry_the_seat(spread):
    """Four legs whose bottoms are 0, 1, 2, 3 x spread/3 above the ground (all within ground_tol)
    and whose tops carry a seat: every leg rests on the ground on its whole (grown) footprint, at
    the middle of its own gap, and the chair stands with the ground carrying all its weight."""
    lifts = np.arange(4) * spread / 3
    legs = [make_box((x, (1.0 + lift) / 2, z), (0.1, 1.0 - lift, 0.1))
            for (x, z), lift in zip(itertools.product((-0.45, 0.45), repeat=2), lifts)]
    boxes = np.stack(legs + [make_box((0, 1.04, 0), (1.0, 0.1, 1.0))])
    (score,) = score_shapes([boxes])
    interfaces = score.interfaces
    assert score.status == 0 and score.moi < 1e-12 and score.hover_penalty == 0.0 and score.grounded.all()
    on_ground = [i for i in range(interfaces.n_interfaces) if interfaces.part_a[i] == 5]
    assert sorted(int(interfaces.part_b[i]) for i in on_ground) == [0, 1, 2, 3]
    for i in on_ground:
        leg = int(interfaces.part_b[i])
        g = REL_TOL * np.sqrt(0.02 + (1.0 - lifts[leg]) ** 2) / 2
        polygon = interfaces.polygons()[i]
        np.testing.assert_allclose(polygon[:, 1], lifts[leg] / 2, atol=1e-12)
        centre = boxes[leg, [0, 2]]
        np.testing.assert_allclose(np.sort(np.abs(polygon[:, [0, 2]] - centre), axis=0), 0.05 + g, atol=1e-12)
    at_ground = np.isin(interfaces.vert_iface, on_ground)
    assert score.compression[at_ground].sum() == pytest.approx(np.prod(boxes[:, 3:6], axis=1).sum(), rel=1e-6)


def axis_frames() -> list[np.ndarray]:
    """The 24 rotations that map the coordinate axes onto signed coordinate axes: (3, 3) each."""
    out = []
    for perm in itertools.permutations(range(3)):
        for signs in itertools.product((-1.0, 1.0), repeat=3):
            rotation = np.zeros((3, 3))
            rotation[perm, range(3)] = signs
            if np.linalg.det(rotation) > 0:
                out.append(rotation)
    return out


def test_a_box_lying_on_any_face_in_any_of_the_24_axis_frames_stands():
    sizes = np.array([0.3, 0.5, 0.8])
    g = REL_TOL * np.linalg.norm(sizes) / 2
    frames = axis_frames()
    assert len(frames) == 24
    shapes, footprints = [], []
    for rotation in frames:
        extent = np.abs(rotation) @ sizes  # along x, y, z
        shapes.append(np.stack([make_box((0.2, extent[1] / 2, -0.1), sizes, rotation[:, 0], rotation[:, 1])]))
        footprints.append((extent[0] + 2 * g) * (extent[2] + 2 * g))
    scores = score_shapes(shapes)
    for score, area in zip(scores, footprints):
        assert score.status == 0 and score.hover_penalty == 0.0 and score.grounded.all()
        (polygon,) = score.interfaces.polygons()
        np.testing.assert_allclose(polygon[:, 1], 0.0, atol=1e-15)
        span = polygon.max(axis=0) - polygon.min(axis=0)
        assert span[0] * span[2] == pytest.approx(area, rel=1e-12)
        assert score.compression.sum() == pytest.approx(np.prod(sizes), rel=1e-9)
    assert max(score.moi for score in scores) < 1e-12


def test_one_tipped_box_stored_in_any_of_the_24_axis_frames_needs_the_same_tension():
    """The same solid, its stored axes permuted and flipped (sizes permuted to match): the contact
    strip and the MOI do not depend on the frame."""
    tilt = np.stack(rot_z(np.radians(15)) + (np.array([0.0, 0.0, 1.0]),), axis=1)  # columns x, y, z
    base = tipped_box(15)
    shapes = []
    for rotation in axis_frames():
        axes = tilt @ rotation  # stored axis k is physical axis perm(k), signed
        sizes = np.abs(rotation.T) @ base[3:6]
        shapes.append(np.stack([make_box(base[:3], sizes, axes[:, 0], axes[:, 1])]))
    scores = score_shapes(shapes)
    x1, x2, _ = edge_strip(15)
    moi = least_tension_moi(W * H * D, x1, x2)
    for score in scores:
        (polygon,) = score.interfaces.polygons()
        np.testing.assert_allclose([polygon[:, 0].min(), polygon[:, 0].max()], [x1, x2], atol=1e-12)
        assert score.moi == pytest.approx(scores[0].moi, rel=1e-9)
    assert moi * (1 - 1e-2) <= scores[0].moi <= moi * (1 + 1e-9)


def test_a_part_too_small_for_a_tight_polygon_falls_back_to_the_generous_rule():
    """A 3e-4 cube standing on one corner, on the ground and on a slab: grown by rel_tol / 2 of
    its diagonal (2.6e-6), its corner cuts the support plane in a triangle of 5.8e-11, below
    min_area. Its contact is clipped again with the boxes grown by contact_tol / 2 a side (a
    ground pair still moved onto the ground): the cube stays connected to the ground, the slab's
    contact with the ground stays tight."""
    rotation = np.linalg.qr(np.array([[1.0, 1.0, 0.0], [-1.0, 1.0, 1.0], [0.0, -1.0, 1.0]]))[0]
    tiny = make_box((0.0, 0.0, 0.0), (3e-4,) * 3, rotation[:, 0], rotation[:, 1])
    half_extent = 1.5e-4 * np.abs(rotation[1]).sum()
    for lift in (0.0, 0.05):  # on the ground, then on a slab 0.05 thick
        tiny[1] = lift + half_extent
        boxes = np.stack([tiny] + ([make_box((0, lift / 2, 0), (0.1, lift, 0.1))] if lift else []))
        interfaces = compute_interfaces(boxes)
        assert interfaces.grounded.all()
        (k,) = [i for i in range(interfaces.n_interfaces) if 0 in (interfaces.part_a[i], interfaces.part_b[i])]
        assert interfaces.grow_fixed[k] == ContactConfig().contact_tol / 2 and interfaces.grow_per_size[k] == 0.0
        assert interfaces.closes_gap[k] == (lift == 0.0)  # only a ground pair is moved in the fallback
        others = [i for i in range(interfaces.n_interfaces) if i != k]
        assert all(interfaces.grow_per_size[i] == REL_TOL / 2 and interfaces.closes_gap[i] for i in others)


def test_jax_recomputes_the_host_vertices_and_their_derivatives_across_closed_gaps():
    """A box resting on a corner 0.004 above a slab, the slab 0.003 above the shape's lowest point
    (a third box on the ground), all turned a little so that no box is axis-aligned (the lowest
    point of an axis-aligned box has a kink in its rotation): both gaps are closed. JAX's
    vertices equal the host's, and their Jacobian in the box parameters equals central
    differences of the host's vertices (the interfaces recomputed at each step)."""
    from jaxstruct.geometry.boxes import box_frames, corners
    from shapes import random_rotation

    rng = np.random.default_rng(5)
    block = make_box((0, 0.5, 0), (1.5, 1.0, 1.5), *random_rotation(rng, 0.05))
    turn = np.stack(rot_z(np.radians(15)) + (np.array([0.0, 0.0, 1.0]),), axis=1)
    x, y = random_rotation(rng, 0.1)
    axes = np.stack([x, y, np.cross(x, y)], axis=1) @ turn
    tipped = make_box((0.1, 1.4, 0.0), (0.25, 0.43, 0.2), axes[:, 0], axes[:, 1])
    normal = box_frames(block[None]).axes[0][:, 1]
    along = corners(box_frames(np.stack([block, tipped]))) @ normal
    tipped[:3] += (along[0].max() - along[1].min() + 0.004) * normal
    small = make_box((1.5, 0.2, 0), (0.4, 0.4, 0.6), *random_rotation(rng, 0.05))
    lowest = corners(box_frames(np.stack([block, small])))[..., 1].min(axis=1)
    small[1] += lowest[0] - 0.003 - lowest[1]
    boxes = np.stack([block, tipped, small])
    interfaces = compute_interfaces(boxes)
    assert interfaces.closes_gap.all() and interfaces.n_interfaces == 3
    bucket = bucket_for(interfaces.n_parts, len(interfaces.vert_iface))
    structure = jax.tree.map(jnp.asarray, pad_structure(interfaces, bucket.n_parts, bucket.n_verts))
    padding = jnp.asarray(pad_boxes(np.zeros((0, 12)), bucket.n_parts - len(boxes)))
    n = len(interfaces.vert_iface)

    def jax_vertices(x):
        return force_system(jnp.concatenate([x, padding]), structure, CONFIG.contact).vertices[:n]

    vertices, jacobian = jax.jit(lambda x: (jax_vertices(x), jax.jacfwd(jax_vertices)(x)))(jnp.asarray(boxes))
    np.testing.assert_allclose(vertices, interfaces.vertices, atol=1e-13)
    jacobian = np.asarray(jacobian)  # (V, 3, P, 12)
    h = 1e-6
    for part, k in itertools.product(range(len(boxes)), range(12)):
        plus, minus = boxes.copy(), boxes.copy()
        plus[part, k] += h
        minus[part, k] -= h
        fd = (compute_interfaces(plus).vertices - compute_interfaces(minus).vertices) / (2 * h)
        np.testing.assert_allclose(jacobian[:, :, part, k], fd, atol=1e-7, err_msg=f"part {part}, parameter {k}")

"""Host interfaces: contact tolerance, deep penetration, order invariance, ground contact."""

import numpy as np
import pytest

from jaxstruct.geometry.boxes import box_frames, candidate_pairs, corners, separating_gap
from jaxstruct.geometry.interfaces import ContactConfig, compute_interfaces, compute_interfaces_batch, vertex_normals
from jaxstruct.shape import make_box
from shapes import box_solid, polygon_area, random_rotation, rot_z, section_polygon


def two_cubes(gap, dx=0.0):
    return np.stack([make_box((0, 0.5, 0), (1, 1, 1)), make_box((dx, 1.5 + gap, 0), (1, 1, 1))])


def test_separating_gap_matches_axis_aligned_distance():
    frames = box_frames(two_cubes(0.3))
    assert separating_gap(frames, np.array([0]), np.array([1]))[0] == pytest.approx(0.3)
    # a rotated box: the gap along the cross/face axes is the true separation of the closest features
    x, y = rot_z(np.pi / 4)
    boxes = np.stack([make_box((0, 0, 0), (1, 1, 1)), make_box((0.5 + np.sqrt(0.5) + 0.1, 0, 0), (1, 1, 1), x, y)])
    assert separating_gap(box_frames(boxes), np.array([0]), np.array([1]))[0] == pytest.approx(0.1)


@pytest.mark.parametrize("gap, touching", [(-0.02, True), (0.0, True), (0.006, True), (0.012, False), (0.5, False)])
def test_contact_tolerance(gap, touching):
    config = ContactConfig(contact_tol=0.01)
    assert (len(candidate_pairs(box_frames(two_cubes(gap)), config.contact_tol)) == 1) == touching
    interfaces = compute_interfaces(two_cubes(gap), config)
    between = [(a, b) for a, b in zip(interfaces.part_a, interfaces.part_b) if 2 not in (a, b)]
    assert (len(between) == 1) == touching
    assert interfaces.grounded[1] == touching


def test_stacked_cubes_interface_is_the_shared_square_at_mid_penetration():
    interfaces = compute_interfaces(two_cubes(-0.02, dx=0.3))
    (k,) = [i for i in range(interfaces.n_interfaces) if interfaces.part_a[i] != 2]
    polygon = interfaces.polygons()[k]
    assert len(polygon) == 4
    np.testing.assert_allclose(polygon[:, 1], 0.99)  # middle of the overlap [0.98, 1.0]
    grow = ContactConfig().rel_tol * np.sqrt(3) / 2  # overlapping: not moved; grown by rel_tol / 2 of the diagonal
    assert polygon[:, 0].min() == pytest.approx(-0.2 - grow) and polygon[:, 0].max() == pytest.approx(0.5 + grow)
    normal = vertex_normals(two_cubes(-0.02, dx=0.3), interfaces)[interfaces.vert_iface == k]
    np.testing.assert_allclose(np.abs(normal), [[0, 1, 0]] * 4, atol=1e-12)


def test_deep_penetration_picks_the_least_push_out_axis():
    # a thin leg pushed 0.05 into a thick seat: the normal is vertical although the leg is
    # thinner (0.04) than its penetration
    leg = make_box((0, 0.5, 0), (0.04, 1.0, 0.04))
    seat = make_box((0, 1.0 - 0.05 + 0.1, 0), (1.0, 0.2, 1.0))
    interfaces = compute_interfaces(np.stack([leg, seat]))
    (k,) = [i for i in range(interfaces.n_interfaces) if interfaces.part_a[i] != 2]
    normal = vertex_normals(np.stack([leg, seat]), interfaces)[interfaces.vert_iface == k][0]
    np.testing.assert_allclose(np.abs(normal), [0, 1, 0], atol=1e-12)
    assert interfaces.grounded.all()


def test_interfaces_do_not_depend_on_part_order():
    boxes = np.stack([make_box((x, 0.5, z), (0.1, 1, 0.1)) for x in (-0.4, 0.4) for z in (-0.4, 0.4)]
                     + [make_box((0, 1.04, 0), (1, 0.1, 1))])
    perm = np.array([4, 2, 0, 3, 1])
    a, b = compute_interfaces(boxes), compute_interfaces(boxes[perm])

    def canonical(interfaces, order):
        out = []
        for i, poly in enumerate(interfaces.polygons()):
            parts = tuple(sorted(int(order[p]) if p < len(order) else -1
                                 for p in (interfaces.part_a[i], interfaces.part_b[i])))
            out.append((parts, tuple(np.round(np.sort(poly, axis=0).ravel(), 9))))
        return sorted(out)

    assert canonical(a, np.arange(5)) == canonical(b, perm)


def test_tilted_box_touches_the_ground_near_its_lowest_edge():
    """A 0.2 x 1 x 0.3 box at (0, 1, 0), tilted 20 degrees about z, on the ground. By hand (s, c =
    sin, cos 20°): its lowest edge (along z) is at y0 = 1 - 0.1 s - 0.5 c, where the ground's top
    is, so the section plane is y0 and the box is not moved. Grown by g = rel_tol / 2 of its
    diagonal = 0.005 sqrt(1.13) a side, its lowest edge P = centre + (0.1 + g) x - (0.5 + g) y lies
    dh = g (s + c) below the plane; the faces through it rise along -x = (-c, s) and
    y = (s, c), so the plane cuts them at x = P_x - dh c / s and P_x + dh s / c, for |z| <= 0.15 + g."""
    s, c = np.sin(np.radians(20)), np.cos(np.radians(20))
    x, y = rot_z(np.radians(20))
    interfaces = compute_interfaces(np.stack([make_box((0, 1.0, 0), (0.2, 1.0, 0.3), x, y)]))
    assert interfaces.n_interfaces == 1 and interfaces.grounded[0]
    assert ContactConfig().rel_tol == 1e-2
    height = 1 - 0.1 * s - 0.5 * c
    g = 0.005 * np.sqrt(0.2**2 + 1 + 0.3**2)
    edge_x, dh = (0.1 + g) * c - (0.5 + g) * s, g * (s + c)
    expected = [(x_cut, height, z) for x_cut in (edge_x - dh * c / s, edge_x + dh * s / c)
                for z in (-0.15 - g, 0.15 + g)]
    polygon = interfaces.polygons()[0]
    assert len(polygon) == 4
    np.testing.assert_allclose(polygon[np.lexsort((polygon[:, 2], polygon[:, 0]))], expected, atol=1e-12)


def test_interface_polygons_equal_the_section_of_the_3d_boolean_intersection():
    """The interface polygon (found as manifold3d's 2D intersection of each box's cross-section)
    is the cross-section of the 3D Boolean intersection of the two boxes moved together along the
    normal by their gap there and grown by rel_tol / 2 of the pair's size (the smaller diagonal),
    for tilted boxes, apart or interpenetrating."""
    rng = np.random.default_rng(7)
    config = ContactConfig()
    checked, apart = 0, 0
    for _ in range(40):
        x1, y1 = random_rotation(rng, 0.3)
        x2, y2 = random_rotation(rng, 0.3)
        upper = make_box(rng.uniform(-0.2, 0.2, 3) + [0, 0.65, 0], rng.uniform(0.2, 0.6, 3), x2, y2)
        resting = rng.uniform() < 0.5  # the upper box a small gap above the lower one's top face (or in it)
        lower = make_box((0, 0.25, 0), (1.6, 0.5, 1.4) if resting else (0.6, 0.5, 0.4), x1, y1)
        if resting:
            along = corners(box_frames(np.stack([lower, upper]))) @ y1
            upper[:3] += (along[0].max() - along[1].min() + rng.uniform(-0.01, 0.008)) * y1
        boxes = np.stack([lower, upper])
        interfaces = compute_interfaces(boxes, config)
        frames = box_frames(boxes)
        for k in range(interfaces.n_interfaces):
            a, b = int(interfaces.part_a[k]), int(interfaces.part_b[k])
            if 2 in (a, b):
                continue
            owner, axis = int(interfaces.owner[k]), int(interfaces.axis[k])
            basis = frames.axes[owner][:, [(axis + 1) % 3, (axis + 2) % 3, axis]]
            polygon = interfaces.polygons()[k]
            height = float(polygon[0] @ basis[:, 2])
            assert interfaces.closes_gap[k] and interfaces.grow_per_size[k] == config.rel_tol / 2
            # a lies below b along the normal n: the gap is b's lowest minus a's highest
            n = interfaces.sign[k] * basis[:, 2]
            along = [corners(box_frames(boxes[i:i + 1]))[0] @ n for i in (a, b)]
            gap = max(along[1].min() - along[0].max(), 0.0)
            apart += gap > 0
            grow = config.rel_tol * min(np.linalg.norm(boxes[a, 3:6]), np.linalg.norm(boxes[b, 3:6]))  # both sides
            solids = [box_solid(frames.centers[i] + step * gap / 2 * n, frames.half_sizes[i], frames.axes[i], grow)
                      for i, step in ((a, 1.0), (b, -1.0))]
            expected = section_polygon(solids[0] ^ solids[1], basis, height)
            local = polygon @ basis[:, :2]
            assert polygon_area(local) == pytest.approx(polygon_area(expected), rel=1e-6)
            # every corner found is a corner of the Boolean's section (collinear slice points dropped)
            gaps = np.linalg.norm(local[:, None, :] - expected[None, :, :], axis=2).min(axis=1)
            assert gaps.max() < 1e-7
            checked += 1
    assert checked >= 20 and apart >= 5


def test_batched_interfaces_equal_one_shape_at_a_time():
    from jaxstruct.data.synth import generate_chair
    from jaxstruct.shape import leaf_boxes

    rng = np.random.default_rng(3)
    x, y = rot_z(0.3)
    shapes = [leaf_boxes(generate_chair(rng)) for _ in range(5)]
    shapes.insert(2, np.stack([make_box((0, 0.5, 0), (1, 1, 1), x, y)]))  # one tilted part
    shapes.insert(4, np.zeros((0, 12)))  # a shape with no part
    batch = compute_interfaces_batch(shapes)
    assert len(batch) == len(shapes)
    for boxes, together in zip(shapes, batch):
        alone = compute_interfaces(boxes)
        assert together.n_parts == len(boxes)
        for name in together._fields:
            np.testing.assert_array_equal(getattr(together, name), getattr(alone, name), err_msg=name)
    assert sum(b.n_interfaces for b in batch) > 20 and batch[2].n_interfaces == 1  # the tilted block on the ground


def test_hovering_gap_is_the_smallest_gap_from_a_hovering_part_to_the_grounded_ones():
    from jaxstruct.geometry.interfaces import hovering_gap

    axes = [1, 0, 0, 0, 1, 0]
    slab = [0, 0.05, 0, 1.0, 0.1, 1.0] + axes  # on the ground, top at 0.1
    block = [0.2, 0.35, 0, 0.2, 0.2, 0.2] + axes  # bottom at 0.25: 0.15 above the slab
    far = [0.3, 1.35, 0, 0.2, 0.2, 0.2] + axes  # 1.0 above the block
    boxes = np.array([slab, block, far])
    grounded = compute_interfaces(boxes).grounded
    np.testing.assert_array_equal(grounded, [True, False, False])
    assert hovering_gap(boxes, grounded) == pytest.approx(0.15, abs=1e-12)
    assert hovering_gap(boxes[:2], grounded[:2]) == pytest.approx(0.15, abs=1e-12)
    assert hovering_gap(boxes[:1], compute_interfaces(boxes[:1]).grounded) is None  # it stands


def test_hovering_bridges_name_each_hovering_cluster_and_its_closest_gap():
    from jaxstruct.geometry.interfaces import hovering_bridges_batch

    axes = [1, 0, 0, 0, 1, 0]
    slab = [0, 0.05, 0, 1.0, 0.1, 1.0] + axes  # on the ground, top at 0.1
    block = [0.2, 0.35, 0, 0.2, 0.2, 0.2] + axes  # 0.15 above the slab
    on_block = [0.2, 0.5, 0, 0.1, 0.1, 0.1] + axes  # sits on the block: the same cluster, 0.35 above the slab
    away = [3.0, 0.6, 0, 0.2, 0.2, 0.2] + axes  # beside the slab, bottom 0.5 above the ground: a cluster alone
    shapes = [np.array([slab, block, on_block, away]), np.array([slab]), np.array([away, slab, block])]
    many, standing, reordered = hovering_bridges_batch(shapes)
    assert (list(many.part), list(many.support)) == ([1, 3], [0, 4])  # the ground is index P = 4
    np.testing.assert_allclose(many.gap, [0.15, 0.5], atol=1e-12)
    assert len(standing.part) == 0
    # the same clusters whatever the order, and batched = alone
    assert sorted(zip(reordered.part, reordered.support)) == [(0, 3), (2, 1)]
    alone = hovering_bridges_batch([shapes[2]])[0]
    for name in alone._fields:
        np.testing.assert_array_equal(getattr(alone, name), getattr(reordered, name), err_msg=name)
    assert hovering_bridges_batch([]) == [] and compute_interfaces_batch([]) == []  # a batch with no scored shape
    # the flag alone (no gap search): a shape hovers where it has a cluster
    from jaxstruct.geometry.interfaces import hovering_batch

    assert list(hovering_batch(shapes)) == [True, False, True] and hovering_batch([]).shape == (0,)

"""Hand-built box sets for analytic physics tests (leaf boxes, shape (P, 12))."""

import numpy as np

from jaxstruct.shape import make_box


def rot_z(theta: float) -> tuple[np.ndarray, np.ndarray]:
    """x and y axes of a box rotated by theta about z (tilting its y axis towards +x)."""
    c, s = np.cos(theta), np.sin(theta)
    return np.array([c, -s, 0.0]), np.array([s, c, 0.0])


def random_rotation(rng: np.random.Generator, scale: float) -> tuple[np.ndarray, np.ndarray]:
    """x and y axes of a random rotation by about ``scale`` radians (a random rotation vector)."""
    v = rng.normal(size=3) * scale
    angle = np.linalg.norm(v)
    k = v / angle
    cross = np.array([[0, -k[2], k[1]], [k[2], 0, -k[0]], [-k[1], k[0], 0]])
    rotation = np.eye(3) + np.sin(angle) * cross + (1 - np.cos(angle)) * cross @ cross
    return rotation[:, 0], rotation[:, 1]


def block_on_ground(size=(1.0, 1.0, 1.0)) -> np.ndarray:
    return np.stack([make_box((0, size[1] / 2, 0), size)])


def slab_on_legs(pen=0.01) -> np.ndarray:
    legs = [make_box((x, 0.5, z), (0.1, 1.0, 0.1)) for x in (-0.45, 0.45) for z in (-0.45, 0.45)]
    slab = make_box((0, 1.0 + 0.05 - pen, 0), (1.0, 0.1, 1.0))
    return np.stack(legs + [slab])


def overhang(offset: float, pen=0.005) -> np.ndarray:
    """A unit cube on a unit cube, shifted by ``offset`` along x; tips past offset = 0.5."""
    bottom = make_box((0, 0.5, 0), (1, 1, 1))
    top = make_box((offset, 1.5 - pen, 0), (1, 1, 1))
    return np.stack([bottom, top])


def plank_against_wall(theta: float, length=2.0, thick=0.1, depth=0.5, pen=0.003) -> np.ndarray:
    """A plank leaning at ``theta`` from vertical, its foot on the ground, its top corner
    pressed ``pen`` into a heavy wall on its right."""
    x_axis, y_axis = rot_z(theta)
    cy = length / 2 * np.cos(theta) + thick / 2 * np.sin(theta)
    plank = make_box((0, cy, 0), (thick, length, depth), x_axis, y_axis)
    wall_face = length / 2 * np.sin(theta) + thick / 2 * np.cos(theta) - pen
    wall = make_box((wall_face + 0.5, 1.5, 0), (1.0, 3.0, 2.0))
    return np.stack([plank, wall])


def floating_block(height=2.0) -> np.ndarray:
    """A unit cube on the ground and a 0.5 cube whose centre is ``height`` above the first's."""
    return np.stack([make_box((0, 0.5, 0), (1, 1, 1)), make_box((0, 0.5 + height, 0), (0.5, 0.5, 0.5))])


def box_solid(center, half_sizes, axes, grow: float = 0.0):
    """The box ``center ± half_sizes`` along the columns of ``axes`` (3, 3), grown by ``grow / 2``
    on each side, as a manifold3d solid."""
    import manifold3d

    cube = manifold3d.Manifold.cube(list(2 * np.asarray(half_sizes, float) + grow), True)
    return cube.transform(np.concatenate([np.asarray(axes, float), np.asarray(center, float)[:, None]], axis=1))


def section_polygon(solid, basis: np.ndarray, height: float) -> np.ndarray:
    """The cross-section of a convex manifold3d solid by the plane ``basis[:, 2] · x = height``,
    in the plane's ``basis[:, :2]`` coordinates, (k, 2); ``basis`` (3, 3) is a rotation. The
    slice keeps points where the plane crosses triangulation edges: collinear extras."""
    to_local = np.concatenate([basis.T, np.zeros((3, 1))], axis=1)
    (polygon,) = [p for p in solid.transform(to_local).slice(height).to_polygons() if len(p) >= 3]
    return polygon


def polygon_area(points_2d: np.ndarray) -> float:
    """Shoelace area of a polygon whose corners (k, 2) are in order around it."""
    x, y = points_2d[:, 0], points_2d[:, 1]
    return 0.5 * abs(float(np.dot(x, np.roll(y, -1)) - np.dot(y, np.roll(x, -1))))

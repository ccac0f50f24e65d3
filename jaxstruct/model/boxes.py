"""Box geometry for the losses: point samples, StructureNet's box/anchor distances, symmetry maps.

A box is 12 floats: center (3), size (3), x axis (3), y axis (3); the axes need not be
normalised (they are orthonormalised here, z = x × y).
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np

from jaxstruct.frames import box_rotations_jax
from jaxstruct.model.config import BOX_POINTS_BACKWARDS

_EPS = 1e-12
GRID = 5  # samples per face edge: StructureNet's cube.pts has 6 faces x 5 x 5 = 150 points


def _face_grid(axis: int, side: float) -> np.ndarray:
    ticks = np.linspace(-0.5, 0.5, GRID)
    u, v = np.meshgrid(ticks, ticks, indexing="xy")
    other = [a for a in range(3) if a != axis]
    pts = np.zeros((GRID * GRID, 3))
    pts[:, other[0]], pts[:, other[1]], pts[:, axis] = u.ravel(), v.ravel(), side
    return pts


# Faces ordered z, x, y (two each) so the area weights are xy, yz, xz blocks, as StructureNet's.
UNIT_CUBE = np.concatenate([_face_grid(a, s) for a in (2, 0, 1) for s in (0.5, -0.5)]).astype(np.float32)
ANCHORS = np.concatenate([np.eye(3), -np.eye(3)]).astype(np.float32)  # the 6 face normals
IDENTITY_MAP = np.concatenate([np.eye(3), np.zeros((3, 1))], axis=1).astype(np.float32)


def rotate(mat: jax.Array, v: jax.Array) -> jax.Array:
    """``mat @ v`` for 3 x 3 matrices (..., 3, 3) and vectors (..., 3), broadcasting.

    Written as a sum of columns: XLA on CPU fuses it, where a batched dot of tiny matrices
    or a reduction over a trailing axis of 3 is many times slower.
    """
    return v[..., 0:1] * mat[..., :, 0] + v[..., 1:2] * mat[..., :, 1] + v[..., 2:3] * mat[..., :, 2]


def rotate_points(mat: jax.Array, points: jax.Array) -> jax.Array:
    """``mat @ p`` for every point: mat (..., 3, 3), points (..., P, 3) -> (..., P, 3)."""
    return rotate(mat[..., None, :, :], points)


def canonical_box(box: jax.Array) -> jax.Array:
    """(..., 12) with orthonormal x, y axes."""
    rot = box_rotations_jax(box)
    return jnp.concatenate([box[..., :6], rot[..., 0], rot[..., 1]], axis=-1)


def box_points(box: jax.Array, backward: str = "autodiff") -> jax.Array:
    """(..., 12) -> (..., 150, 3) surface samples of the box, c + R (u * s) for the unit cube's
    samples u. ``backward`` (``model.box_points_backward``) picks the gradient's arithmetic:
    ``autodiff``'s, or ``matmul``: the same gradient (to float rounding) as two matrix products
    against the 150 samples, where autodiff reduces a trailing axis of 3, which XLA on CPU runs
    slowly (the training step 1.2-1.3x faster on the quick chairs, README)."""
    if backward == "matmul":
        return _box_points_matmul(box)
    if backward != "autodiff":
        raise ValueError(f"unknown box_points backward {backward!r} (expected one of {', '.join(BOX_POINTS_BACKWARDS)})")
    return _box_points(box)


def _box_points(box: jax.Array) -> jax.Array:
    local = jnp.asarray(UNIT_CUBE) * box[..., None, 3:6]
    return rotate_points(box_rotations_jax(box), local) + box[..., None, 0:3]


@jax.custom_vjp
def _box_points_matmul(box: jax.Array) -> jax.Array:
    return _box_points(box)


def _box_points_matmul_fwd(box):
    return _box_points(box), box


def _box_points_matmul_bwd(box, g):
    # g (..., 150, 3) is the points' cotangent: with M_ik = sum_p g_pi u_pk the centre gets
    # sum_p g_p, the size k gets sum_i R_ik M_ik, and the rotation R_ik gets M_ik s_k
    lead, n = g.shape[:-2], g.shape[-2]
    rows = jnp.swapaxes(g, -1, -2).reshape((-1, n))  # (... * 3, 150)
    g_center = (rows @ jnp.ones(n, g.dtype)).reshape(lead + (3,))
    moment = (rows @ jnp.asarray(UNIT_CUBE, g.dtype)).reshape(lead + (3, 3))
    rot, rot_vjp = jax.vjp(box_rotations_jax, box)
    g_size = jnp.sum(rot * moment, axis=-2)
    (g_box,) = rot_vjp(moment * box[..., None, 3:6])
    return (g_box.at[..., 0:3].add(g_center).at[..., 3:6].add(g_size),)


_box_points_matmul.defvjp(_box_points_matmul_fwd, _box_points_matmul_bwd)


def surface_weights(size: jax.Array) -> jax.Array:
    """(..., 3) sizes -> (..., 150) per-sample face-area weights summing to 1 (no gradient)."""
    size = jax.lax.stop_gradient(size)
    sx, sy, sz = size[..., 0], size[..., 1], size[..., 2]
    n = 2 * GRID * GRID
    blocks = [jnp.repeat(area[..., None], n, axis=-1) for area in (sx * sy, sy * sz, sx * sz)]
    w = jnp.concatenate(blocks, axis=-1)
    return w / (jnp.sum(w, axis=-1, keepdims=True) + _EPS)


def squared_distances(p: jax.Array, q: jax.Array) -> jax.Array:
    """(..., P, 3), (..., Q, 3) -> (..., P, Q) all pairwise distances² (brute force)."""
    return jnp.sum(jnp.square(p[..., :, None, :] - q[..., None, :, :]), axis=-1)


def _nearest_sample(points: jax.Array, box: jax.Array, distance_only: bool = False):
    """The nearest of the box's samples to each point, per coordinate (all broadcast to
    the common (..., P)): the sample's coefficients a_k (its box-frame coordinate k is
    a_k * size_k) and the offsets point - sample; or (``distance_only``) just the
    distance² (..., P), without gradient."""
    rot = box_rotations_jax(box)
    size = jnp.maximum(box[..., 3:6], 1e-9)
    coords = [points[..., i] for i in range(3)]
    axis = [[rot[..., None, i, k] for i in range(3)] for k in range(3)]  # axis[k][i]: (..., 1)
    offset = [coords[i] - box[..., None, i] for i in range(3)]
    local = [offset[0] * axis[k][0] + offset[1] * axis[k][1] + offset[2] * axis[k][2] for k in range(3)]
    half_ticks = (GRID - 1) / 2
    along, snapped, across = [], [], []
    for k in range(3):
        ratio = local[k] / size[..., None, k]
        tick = jnp.clip(jnp.floor(ratio * (GRID - 1) + 0.5), -half_ticks, half_ticks) / (GRID - 1)
        snapped.append(tick)
        along.append(jnp.square((ratio - tick) * size[..., None, k]))  # axis k runs along the face
        across.append(jnp.square((jnp.abs(ratio) - 0.5) * size[..., None, k]))  # the face is across k
    in_plane = along[0] + along[1] + along[2]
    face = [in_plane - along[k] + across[k] for k in range(3)]
    if distance_only:
        return jnp.minimum(jnp.minimum(face[0], face[1]), face[2])
    first = (face[0] <= face[1]) & (face[0] <= face[2])
    second = ~first & (face[1] <= face[2])
    across_axis = [first, second, ~first & ~second]
    coef = [jnp.where(across_axis[k], jnp.where(local[k] < 0, -0.5, 0.5), snapped[k]) for k in range(3)]
    delta = [offset[i] - sum(coef[k] * size[..., None, k] * axis[k][i] for k in range(3)) for i in range(3)]
    return coef, delta, rot, size


# On XLA:CPU, a reduction (sum, min, ...) consuming the per-point distance code makes the
# fusion pass materialise a dozen full-size intermediates (8-10x slower); a matrix-vector
# product does not. Hot reductions over the points are therefore written as ``x @ v``.

def sum_last(x: jax.Array) -> jax.Array:
    """``sum(x, -1)`` as ``x @ ones``."""
    return x @ jnp.ones(x.shape[-1:], x.dtype)


def min_along(x: jax.Array, axis: int) -> jax.Array:
    """``jnp.min(x, axis)`` with its gradient on the first minimum only (as ``torch.min(x, dim)``).

    ``jnp.min``'s gradient divides by the number of entries equal to the minimum, and XLA may
    compute the minimum and that comparison from copies of x that round differently: a count of
    0 makes the gradient 0/0 (measured: the training step compiled with XLA's optimisations off
    had NaN at the adjacent siblings' boxes once the losses' chamfers were in one call).
    """
    first = jnp.argmin(x, axis=axis, keepdims=True)
    return jnp.squeeze(jnp.take_along_axis(x, first, axis=axis), axis)


def mean_last(x: jax.Array) -> jax.Array:
    """``mean(x, -1)`` as ``x @ (ones / n)``."""
    return x @ jnp.full(x.shape[-1:], 1.0 / x.shape[-1], x.dtype)


_FACE_BLOCKS = np.repeat(np.eye(3, dtype=np.float32), 2 * GRID * GRID, axis=0)  # (150, 3)


def surface_mean(values: jax.Array, size: jax.Array) -> jax.Array:
    """``sum(values * surface_weights(size), -1)``: (..., 150), (..., 3) -> (...).

    The weights are constant on the three blocks of faces (areas xy, yz, xz), so this is
    per-block sums (one matrix product) times the normalised block weights.
    """
    block_sums = values @ jnp.asarray(_FACE_BLOCKS)  # (..., 3)
    size = jax.lax.stop_gradient(size)
    areas = jnp.stack([size[..., 0] * size[..., 1], size[..., 1] * size[..., 2], size[..., 0] * size[..., 2]], -1)
    weights = areas / (GRID * GRID * 2 * jnp.sum(areas, -1, keepdims=True) + _EPS)
    return sum_last(block_sums * weights)


def _sum_to_shape(x: jax.Array, shape: tuple[int, ...]) -> jax.Array:
    """Undo broadcasting: sum x over the axes that ``shape`` broadcast along (as a contraction)."""
    lead = x.ndim - len(shape)
    axes = list(range(lead)) + [lead + i for i, n in enumerate(shape) if n == 1 and x.shape[lead + i] != 1]
    if not axes:
        return x
    letters = "abcdefghijklmnopqrstuvwxyz"[:x.ndim]
    kept = "".join(l for i, l in enumerate(letters) if i not in axes)
    ones = [jnp.ones((x.shape[i],), x.dtype) for i in axes]
    spec = letters + "," + ",".join(letters[i] for i in axes) + "->" + kept
    return jnp.einsum(spec, x, *ones).reshape(shape)


@jax.custom_vjp
def nearest_sample_squared(points: jax.Array, box: jax.Array) -> jax.Array:
    """(..., P) distance² from each point (..., P, 3) to the nearest of the box's 150 samples.

    Exactly ``min(squared_distances(points, box_points(box)), -1)`` and its gradient, in
    O(P) rather than O(150 P): in the box frame the samples are a 5 x 5 grid on each face,
    so the nearest sample of a face is the point's coordinates snapped to the grid. box
    (..., 12) broadcasts against the points' leading dims. Written per coordinate (XLA on
    CPU is many times slower with a trailing axis of 3), with a hand-written backward pass
    that reduces over the points in one contraction.
    """
    _, delta, _, _ = _nearest_sample(points, box)
    return jnp.square(delta[0]) + jnp.square(delta[1]) + jnp.square(delta[2])


def _nearest_fwd(points, box):
    # Recomputing the per-point work in the backward pass is cheaper than storing it.
    return nearest_sample_squared(points, box), (points, box)


def _nearest_bwd(residuals, g):
    points, box = residuals
    points_shape = points.shape
    coef, delta, rot, size = _nearest_sample(points, box)
    # d = |p - s|², s = c + sum_k coef_k size_k R[:, k] (coef piecewise constant); every
    # product below is reduced per component (no trailing axis of 3 at the points' size)
    pull = [2 * g * delta[i] for i in range(3)]  # dd/dp_i = -dd/ds_i, (..., P)
    g_p = jnp.stack([_sum_to_shape(pull[i], points_shape[:-1]) for i in range(3)], -1)
    box_batch = box.shape[:-1]

    def reduce_points(x):
        return _sum_to_shape(sum_last(x), box_batch)

    moment = jnp.stack([jnp.stack([reduce_points(pull[i] * coef[k]) for k in range(3)], -1)
                        for i in range(3)], -2)  # (..., 3, 3): sum_p pull_i coef_k
    g_center = -jnp.stack([reduce_points(pull[i]) for i in range(3)], -1)
    g_rot = -moment * size[..., None, :]
    g_size = -jnp.sum(rot * moment, axis=-2) * (box[..., 3:6] > 1e-9)
    _, rot_vjp = jax.vjp(box_rotations_jax, box)
    g_box = rot_vjp(g_rot)[0]
    g_box = g_box.at[..., 0:3].add(g_center).at[..., 3:6].add(g_size)
    return g_p, g_box


nearest_sample_squared.defvjp(_nearest_fwd, _nearest_bwd)


def nearest_sample_distance(points: jax.Array, box: jax.Array) -> jax.Array:
    """``nearest_sample_squared`` without gradient (cheaper: the sample itself is not formed)."""
    return _nearest_sample(jax.lax.stop_gradient(points), jax.lax.stop_gradient(box), distance_only=True)


def map_box(affine: jax.Array, box: jax.Array) -> jax.Array:
    """The image (..., 12) of a box under a rigid map or reflection (..., 3, 4).

    The box's sample set maps onto the image's (the grid is symmetric per axis).
    """
    rot = box_rotations_jax(box)
    lin = affine[..., :3]
    center = rotate(lin, box[..., 0:3]) + affine[..., 3]
    x, y = rotate(lin, rot[..., 0]), rotate(lin, rot[..., 1])
    return jnp.concatenate([center, jnp.broadcast_to(box[..., 3:6], center.shape), x, y], axis=-1)


def box_distance(pred: jax.Array, gt: jax.Array) -> jax.Array:
    """StructureNet's box loss: area-weighted two-way chamfer of box samples, halved. (...)."""
    return chamfer_mean(sample_chamfer(gt, pred), sample_chamfer(pred, gt), gt, pred) / 2


def chamfer_mean(a_to_b: jax.Array, b_to_a: jax.Array, box_a: jax.Array, box_b: jax.Array) -> jax.Array:
    """The two-way chamfer (...) from its halves (..., 150): each half's area-weighted mean
    over the samples it starts from (those of box a, those of box b), summed."""
    return surface_mean(a_to_b, box_a[..., 3:6]) + surface_mean(b_to_a, box_b[..., 3:6])


def box_distance_value(pred: jax.Array, gt: jax.Array) -> jax.Array:
    """``box_distance`` without gradient, cheaper (for the matching costs)."""
    pred, gt = jax.lax.stop_gradient(pred), jax.lax.stop_gradient(gt)
    to_pred = nearest_sample_distance(box_points(gt), pred)
    to_gt = nearest_sample_distance(box_points(pred), gt)
    return chamfer_mean(to_pred, to_gt, gt, pred) / 2


def mapped_chamfer(affine: jax.Array, box_a: jax.Array, box_b: jax.Array) -> tuple[jax.Array, jax.Array]:
    """Chamfer halves between box a mapped by ``affine`` and box b: (..., 150) each,
    distance² from each mapped sample of a to b's samples and from each sample of b back."""
    return tuple(sample_chamfer(*pair) for pair in mapped_chamfer_pairs(affine, box_a, box_b))


def mapped_chamfer_pairs(affine: jax.Array, box_a: jax.Array, box_b: jax.Array) -> list[tuple]:
    """``mapped_chamfer``'s two halves as ``sample_chamfers`` pairs."""
    return [(box_a, box_b, affine), (box_b, map_box(affine, box_a))]


def sample_chamfer(src: jax.Array, dst: jax.Array, affine: jax.Array | None = None,
                   backward: str = "autodiff") -> jax.Array:
    """One half of a chamfer between two boxes (..., 12): the distance² (..., 150) from each
    sample of ``src`` (mapped by ``affine`` (..., 3, 4), if given) to the nearest sample of ``dst``
    (``backward``: ``box_points``')."""
    points = box_points(src, backward)
    return nearest_sample_squared(points if affine is None else apply_map(affine, points), dst)


def sample_chamfers(pairs: list[tuple], backward: str = "autodiff") -> list[jax.Array]:
    """``[sample_chamfer(*pair, backward=backward) for pair in pairs]``, evaluated as one
    ``sample_chamfer``.

    Each pair is ``(src, dst)`` or ``(src, dst, affine)``, with any leading shape (B, ...)
    that starts with the batch axis B (kept first, so a batch sharded over devices stays so).
    Why one call: XLA inlines a copy of the nearest-sample code and its backward pass at every
    call site, and compilation time grows with the program; the losses' six halves in one
    call make the training step's program about a fifth smaller (README, "make test").
    """
    if len(pairs) == 1:
        return [sample_chamfer(*pairs[0], backward=backward)]
    batch = pairs[0][0].shape[0]

    def rows(x, tail):
        return x.reshape((batch, -1) + tail)

    def affine_of(pair):
        if len(pair) == 3:
            return pair[2]
        return jnp.broadcast_to(jnp.asarray(IDENTITY_MAP, pair[0].dtype), pair[0].shape[:-1] + (3, 4))

    src = jnp.concatenate([rows(p[0], (12,)) for p in pairs], axis=1)
    dst = jnp.concatenate([rows(jnp.broadcast_to(p[1], p[0].shape), (12,)) for p in pairs], axis=1)
    affine = jnp.concatenate([rows(affine_of(p), (3, 4)) for p in pairs], axis=1)
    distances = sample_chamfer(src, dst, affine, backward)  # (B, sum of the pairs' rows, 150)
    ends = np.cumsum([int(np.prod(p[0].shape[1:-1], dtype=int)) for p in pairs])[:-1]
    return [d.reshape(p[0].shape[:-1] + d.shape[-1:]) for d, p in zip(jnp.split(distances, ends, axis=1), pairs)]


def anchor_distance(pred: jax.Array, gt: jax.Array) -> jax.Array:
    """StructureNet's anchor loss: chamfer of the rotated face normals, halved. (...).

    Invariant to the box symmetries (axis sign flips and permutations).
    """
    anchors = jnp.asarray(ANCHORS)
    a_gt = rotate_points(box_rotations_jax(gt), anchors)
    a_pred = rotate_points(box_rotations_jax(pred), anchors)
    d = squared_distances(a_gt, a_pred)
    return (jnp.mean(min_along(d, -1), -1) + jnp.mean(min_along(d, -2), -1)) / 2


def apply_map(affine: jax.Array, points: jax.Array) -> jax.Array:
    """(..., 3, 4) affine map, (..., P, 3) points -> (..., P, 3)."""
    return rotate_points(affine[..., :3], points) + affine[..., None, :, 3]


def _translation_map(ca: jax.Array, cb: jax.Array) -> jax.Array:
    eye = jnp.broadcast_to(jnp.eye(3, dtype=ca.dtype), ca.shape[:-1] + (3, 3))
    return jnp.concatenate([eye, (cb - ca)[..., None]], axis=-1)


def _reflection_map(ca: jax.Array, cb: jax.Array) -> jax.Array:
    """Reflection in the bisector plane of the two centers."""
    d = cb - ca
    d = d / (jnp.linalg.norm(d, axis=-1, keepdims=True) + 1e-10)
    mid = (ca + cb) / 2
    lin = jnp.eye(3, dtype=d.dtype) - 2 * d[..., :, None] * d[..., None, :]
    shift = 2 * d * jnp.sum(d * mid, axis=-1, keepdims=True)
    return jnp.concatenate([lin, shift[..., None]], axis=-1)


def _rotation_about_axis(rot: jax.Array, ca: jax.Array, cb: jax.Array) -> jax.Array:
    """The pure rotation (no slide along the axis) with linear part ``rot`` taking ca closest to cb.

    rot (..., 3, 3); returns (..., 3, 4). A near-identity ``rot`` gives the identity map.
    """
    cos = jnp.clip((jnp.trace(rot, axis1=-2, axis2=-1) - 1) / 2, -1.0, 1.0)
    vee = jnp.stack([rot[..., 2, 1] - rot[..., 1, 2], rot[..., 0, 2] - rot[..., 2, 0],
                     rot[..., 1, 0] - rot[..., 0, 1]], axis=-1)
    vee_norm = jnp.linalg.norm(vee, axis=-1, keepdims=True)
    # Near a half turn the skew part vanishes; then (R + I) / 2 = n nᵀ.
    outer = (rot + jnp.eye(3, dtype=rot.dtype)) / 2
    col_norm = jnp.linalg.norm(outer, axis=-2)
    best = jnp.take_along_axis(outer, jnp.argmax(col_norm, -1)[..., None, None], axis=-1)[..., 0]
    axis = jnp.where(vee_norm > 2e-3, vee / (vee_norm + _EPS),
                     best / (jnp.linalg.norm(best, axis=-1, keepdims=True) + _EPS))
    identity = cos > 1 - 1e-6
    sin = jnp.clip(vee_norm[..., 0] / 2, 0.0, 1.0)
    # pivot p (on the axis' perpendicular plane through 0) with (I - R) p = r, the part of
    # cb - R ca across the axis: p = r / 2 + cot(θ / 2) / 2 (n × r)
    rhs = cb - rotate(rot, ca)
    rhs = rhs - axis * jnp.sum(axis * rhs, axis=-1, keepdims=True)
    half_cot = jnp.where(identity, 0.0, sin / (2 * jnp.maximum(1 - cos, 1e-12)))
    pivot = rhs / 2 + half_cot[..., None] * jnp.cross(axis, rhs)
    shift = pivot - rotate(rot, pivot)
    affine = jnp.concatenate([rot, shift[..., None]], axis=-1)
    return jnp.where(identity[..., None, None], jnp.asarray(IDENTITY_MAP), affine)


def _rotational_map(box_a: jax.Array, box_b: jax.Array) -> jax.Array:
    """Best pure rotation taking box a onto box b over the 4 proper axis-sign matchings."""
    ra, rb = box_rotations_jax(box_a), box_rotations_jax(box_b)
    signs = jnp.asarray([[1, 1, 1], [-1, -1, 1], [-1, 1, -1], [1, -1, -1]], jnp.float32)
    cand_rot = jnp.einsum("...ij,kj,...lj->...kil", rb, signs, ra)  # Rb diag(s) Raᵀ, (..., 4, 3, 3)
    ca, cb = box_a[..., None, 0:3], box_b[..., None, 0:3]
    cand = _rotation_about_axis(cand_rot, jnp.broadcast_to(ca, cand_rot.shape[:-1]),
                                jnp.broadcast_to(cb, cand_rot.shape[:-1]))
    box_a, box_b = box_a[..., None, :], box_b[..., None, :]
    to_b = nearest_sample_distance(apply_map(cand, box_points(box_a)), box_b)
    to_a = nearest_sample_distance(box_points(box_b), map_box(cand, box_a))
    err = mean_last(to_b) + mean_last(to_a)
    pick = jnp.argmin(err, axis=-1)
    return jnp.take_along_axis(cand, pick[..., None, None, None], axis=-3)[..., 0, :, :]


def symmetry_map(box_a: jax.Array, box_b: jax.Array, edge_type: jax.Array) -> jax.Array:
    """The affine map (..., 3, 4) taking box a to box b for a symmetry edge (no gradient).

    ``edge_type`` indexes EDGE_TYPES: 1 ROT_SYM, 2 TRANS_SYM, 3 REF_SYM; 0 (ADJ) gives the
    identity. Computed from the (predicted) boxes themselves, as StructureNet's compute_sym.
    """
    box_a, box_b = jax.lax.stop_gradient(box_a), jax.lax.stop_gradient(box_b)
    ca, cb = box_a[..., 0:3], box_b[..., 0:3]
    maps = jnp.stack([jnp.broadcast_to(jnp.asarray(IDENTITY_MAP), ca.shape[:-1] + (3, 4)),
                      _rotational_map(box_a, box_b), _translation_map(ca, cb),
                      _reflection_map(ca, cb)], axis=-3)
    return jnp.take_along_axis(maps, edge_type[..., None, None, None], axis=-3)[..., 0, :, :]


def rotation_6d_to_box(center: jax.Array, size: jax.Array, rot6: jax.Array) -> jax.Array:
    """(..., 3), (..., 3), (..., 6) two raw axis vectors -> (..., 12) box with orthonormal axes."""
    raw = jnp.concatenate([center, size, rot6], axis=-1)
    return canonical_box(raw)

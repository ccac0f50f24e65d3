"""Scores for box hierarchies, after StructureNet's ``eval_recon_box.py`` and the usual
generation metrics (minimal matching distance, coverage; Achlioptas et al. 2018).

Geometry is compared as point clouds sampled uniformly by area on the faces of a shape's
leaf boxes (StructureNet samples 2048 points on the union of its leaf-box meshes). The chamfer
distance is StructureNet's: the mean Euclidean distance from each point to its nearest
neighbour in the other cloud, averaged over the two directions (not squared)::

    cd(A, B) = (mean_a min_b |a - b| + mean_b min_a |a - b|) / 2

Structure is compared by StructureNet's recursive matching: children of matched nodes are
paired per semantic label by a Hungarian assignment on box distance; every node left without
a partner (with its whole subtree) counts as a structure error, and a ground-truth edge
``(a, b, type)`` is recovered when the partners of ``a`` and ``b`` carry the same edge.

Everything is NumPy on the host; nearest neighbours come from SciPy k-d trees (exact, float64,
and on CPU an order of magnitude faster than a dense distance matrix for 2048-point clouds).
"""

from __future__ import annotations

import dataclasses
from typing import Sequence

import numpy as np

from jaxstruct.frames import box_rotations
from jaxstruct.shape import Node, count_nodes, iter_leaves, iter_nodes, leaf_boxes

DEFAULT_POINTS = 2048  # StructureNet's utils.sample_pc default


# ----------------------------------------------------------------------------- box geometry

def box_frames(boxes: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """boxes: (B, 12) → centers (B, 3), full sizes (B, 3) (absolute values, as decoded boxes may
    carry signs), rotations (B, 3, 3) from ``frames.box_rotations``."""
    boxes = np.asarray(boxes, dtype=np.float64).reshape(-1, 12)
    return boxes[:, 0:3], np.abs(boxes[:, 3:6]), box_rotations(boxes)


def box_face_areas(sizes: np.ndarray) -> np.ndarray:
    """sizes (B, 3) → areas (B, 6) of the faces -x, +x, -y, +y, -z, +z."""
    sx, sy, sz = sizes[:, 0], sizes[:, 1], sizes[:, 2]
    return np.stack([sy * sz, sy * sz, sz * sx, sz * sx, sx * sy, sx * sy], axis=1)


def _face_points(centers, sizes, rotations, box_ids, faces, in_face) -> np.ndarray:
    """World points on the given faces.

    box_ids, faces: (N,) ints (face f is normal to axis f // 2, on side sign(f % 2 - 0.5));
    in_face: (N, 3) coordinates in [-0.5, 0.5] (the normal-axis column is overwritten).
    """
    local = np.array(in_face, dtype=np.float64)
    local[np.arange(len(faces)), faces // 2] = np.where(faces % 2 == 1, 0.5, -0.5)
    offsets = np.einsum("nij,nj->ni", rotations[box_ids], local * sizes[box_ids])
    return centers[box_ids] + offsets


def sample_box_surface(boxes: np.ndarray, n_points: int, rng: np.random.Generator) -> np.ndarray:
    """Points uniform by area on the faces of a set of boxes (inner faces of overlaps included,
    as with StructureNet's mesh sampling). boxes: (B, 12) → (n_points, 3) float64."""
    centers, sizes, rotations = box_frames(boxes)
    areas = box_face_areas(sizes).reshape(-1)
    total = areas.sum()
    probs = areas / total if total > 0 else np.full(areas.shape, 1.0 / areas.size)
    face_ids = rng.choice(areas.size, size=n_points, p=probs)
    in_face = rng.random((n_points, 3)) - 0.5
    return _face_points(centers, sizes, rotations, face_ids // 6, face_ids % 6, in_face)


def box_grid_points(boxes: np.ndarray, per_side: int = 3) -> np.ndarray:
    """Deterministic surface points: the cell centres of a per_side × per_side grid on each of
    the 6 faces. boxes: (B, 12) → (B, 6 * per_side², 3)."""
    centers, sizes, rotations = box_frames(boxes)
    n_boxes = len(centers)
    ticks = (np.arange(per_side) + 0.5) / per_side - 0.5
    u, v = (g.reshape(-1) for g in np.meshgrid(ticks, ticks, indexing="ij"))
    per_face = u.size
    faces = np.repeat(np.arange(6), per_face)                     # (6 * per_face,)
    in_face = np.zeros((faces.size, 3))
    axis = faces // 2
    in_face[np.arange(faces.size), (axis + 1) % 3] = np.tile(u, 6)
    in_face[np.arange(faces.size), (axis + 2) % 3] = np.tile(v, 6)
    box_ids = np.repeat(np.arange(n_boxes), faces.size)
    points = _face_points(centers, sizes, rotations, box_ids, np.tile(faces, n_boxes),
                          np.tile(in_face, (n_boxes, 1)))
    return points.reshape(n_boxes, faces.size, 3)


def shape_point_cloud(root: Node, n_points: int = DEFAULT_POINTS, seed: Sequence[int] | int = 0
                      ) -> np.ndarray:
    """The leaf-box surface cloud of a hierarchy, (n_points, 3), from ``default_rng(seed)``."""
    return sample_box_surface(leaf_boxes(root), n_points, np.random.default_rng(seed))


# ----------------------------------------------------------------------------- chamfer

def _nearest_distances(points: np.ndarray, tree) -> np.ndarray:
    """Distance from each row of points (N, 3) to its nearest neighbour in a cKDTree, (N,)."""
    distances, _ = tree.query(points, k=1, workers=-1)
    return distances


def _trees(clouds: Sequence[np.ndarray]) -> list:
    from scipy.spatial import cKDTree

    return [cKDTree(np.asarray(c, dtype=np.float64)) for c in clouds]


def chamfer_distance(points_a: np.ndarray, points_b: np.ndarray) -> float:
    """StructureNet's chamfer distance of two clouds, (N, 3) and (M, 3), in float64 (exact
    nearest neighbours from k-d trees: identical clouds give exactly 0)."""
    tree_a, tree_b = _trees([points_a, points_b])
    return float((_nearest_distances(np.asarray(points_a, np.float64), tree_b).mean()
                  + _nearest_distances(np.asarray(points_b, np.float64), tree_a).mean()) / 2.0)


def paired_chamfer(clouds_a: Sequence[np.ndarray], clouds_b: Sequence[np.ndarray]) -> np.ndarray:
    """Chamfer distance of each pair: clouds_a (P, N, 3), clouds_b (P, M, 3) → (P,) float64."""
    if len(clouds_a) != len(clouds_b):
        raise ValueError(f"{len(clouds_a)} clouds paired with {len(clouds_b)}")
    return np.array([chamfer_distance(a, b) for a, b in zip(clouds_a, clouds_b)], dtype=np.float64)


def pairwise_chamfer(clouds_a: Sequence[np.ndarray], clouds_b: Sequence[np.ndarray]) -> np.ndarray:
    """All pairs: clouds_a (S, N, 3), clouds_b (R, M, 3) → distances (S, R) float64.
    Each cloud's k-d tree is built once."""
    clouds_a = [np.asarray(c, np.float64) for c in clouds_a]
    clouds_b = [np.asarray(c, np.float64) for c in clouds_b]
    trees_a, trees_b = _trees(clouds_a), _trees(clouds_b)
    out = np.zeros((len(clouds_a), len(clouds_b)))
    for i, (cloud_a, tree_a) in enumerate(zip(clouds_a, trees_a)):
        for j, (cloud_b, tree_b) in enumerate(zip(clouds_b, trees_b)):
            out[i, j] = (_nearest_distances(cloud_a, tree_b).mean()
                         + _nearest_distances(cloud_b, tree_a).mean()) / 2.0
    return out


# ----------------------------------------------------------------------------- generation

def minimum_matching_distance(distances: np.ndarray) -> float:
    """MMD: mean over reference shapes of the distance to their closest sample.
    distances: (S samples, R references)."""
    return float(np.mean(np.min(distances, axis=0)))


def coverage(distances: np.ndarray) -> float:
    """COV: the fraction of reference shapes that are the nearest reference of some sample.
    distances: (S samples, R references)."""
    return float(len(np.unique(np.argmin(distances, axis=1))) / distances.shape[1])


def generation_scores(samples: Sequence[Node], references: Sequence[Node],
                      n_points: int = DEFAULT_POINTS, seed: int = 0) -> dict:
    """MMD and coverage (chamfer distance on leaf-box clouds) of samples against references."""
    sample_clouds = np.stack([shape_point_cloud(s, n_points, (seed, 0, i)) for i, s in enumerate(samples)])
    ref_clouds = np.stack([shape_point_cloud(r, n_points, (seed, 1, i)) for i, r in enumerate(references)])
    distances = pairwise_chamfer(sample_clouds, ref_clouds)
    nearest_ref = np.min(distances, axis=1)
    return {"mmd": minimum_matching_distance(distances), "coverage": coverage(distances),
            "sample_to_nearest_reference": float(np.mean(nearest_ref)),
            "n_samples": len(samples), "n_references": len(references), "n_points": n_points,
            "mean_sample_leaves": float(np.mean([_n_leaves(s) for s in samples])),
            "mean_reference_leaves": float(np.mean([_n_leaves(r) for r in references]))}


# ----------------------------------------------------------------------------- structure

@dataclasses.dataclass(frozen=True)
class StructureCounts:
    """Tallies of one hierarchy matching (summed over the tree)."""

    unmatched_nodes: int = 0   # nodes on either side without a partner (whole subtrees)
    gt_edges: int = 0          # directed ground-truth edges (a, b, type), all levels
    pred_edges: int = 0        # directed predicted edges, all levels
    matched_edges: int = 0     # ground-truth edges whose partners carry the same edge

    def __add__(self, other: "StructureCounts") -> "StructureCounts":
        return StructureCounts(*(a + b for a, b in zip(dataclasses.astuple(self), dataclasses.astuple(other))))


def subtree_edge_count(node: Node) -> int:
    return sum(len(n.edges) for _, n in iter_nodes(node))


def box_distance_matrix(boxes_a: np.ndarray, boxes_b: np.ndarray) -> np.ndarray:
    """Chamfer distance between single boxes from deterministic face grids.
    boxes_a (A, 12), boxes_b (B, 12) → (A, B)."""
    pa, pb = box_grid_points(boxes_a), box_grid_points(boxes_b)           # (A,K,3), (B,K,3)
    d = np.linalg.norm(pa[:, None, :, None, :] - pb[None, :, None, :, :], axis=-1)  # (A,B,K,K)
    return (d.min(axis=3).mean(axis=2) + d.min(axis=2).mean(axis=2)) / 2.0


def match_children(gt: Node, pred: Node) -> list[tuple[int, int]]:
    """Pairs (gt child index, pred child index): per shared label, a minimum-cost assignment on
    box distance (StructureNet's ``compute_struct_diff``)."""
    from scipy.optimize import linear_sum_assignment

    pairs: list[tuple[int, int]] = []
    shared = sorted({c.label for c in gt.children} & {c.label for c in pred.children})
    for label in shared:
        gi = [i for i, c in enumerate(gt.children) if c.label == label]
        pi = [i for i, c in enumerate(pred.children) if c.label == label]
        if len(gi) == 1 and len(pi) == 1:
            pairs.append((gi[0], pi[0]))
            continue
        cost = box_distance_matrix(np.stack([gt.children[i].box for i in gi]),
                                   np.stack([pred.children[i].box for i in pi]))
        rows, cols = linear_sum_assignment(cost)
        pairs.extend((gi[r], pi[c]) for r, c in zip(rows, cols))
    return sorted(pairs)


def match_structure(gt: Node, pred: Node) -> StructureCounts:
    """Recursive structure matching of two hierarchies whose roots are taken as partners."""
    if gt.is_leaf or pred.is_leaf:
        # a leaf against a subtree: the other side's descendants have no partner
        return StructureCounts(unmatched_nodes=(count_nodes(gt) - 1) + (count_nodes(pred) - 1),
                               gt_edges=subtree_edge_count(gt), pred_edges=subtree_edge_count(pred))
    pairs = match_children(gt, pred)
    gt_to_pred = dict(pairs)
    matched_gt = set(gt_to_pred)
    matched_pred = {p for _, p in pairs}
    total = StructureCounts()
    for i, child in enumerate(gt.children):
        if i not in matched_gt:
            total += StructureCounts(unmatched_nodes=count_nodes(child), gt_edges=subtree_edge_count(child))
    for i, child in enumerate(pred.children):
        if i not in matched_pred:
            total += StructureCounts(unmatched_nodes=count_nodes(child), pred_edges=subtree_edge_count(child))
    for g, p in pairs:
        total += match_structure(gt.children[g], pred.children[p])
    pred_edge_set = {(e.part_a, e.part_b, e.type) for e in pred.edges}
    recovered = sum(1 for e in gt.edges
                    if e.part_a in gt_to_pred and e.part_b in gt_to_pred
                    and (gt_to_pred[e.part_a], gt_to_pred[e.part_b], e.type) in pred_edge_set)
    return total + StructureCounts(gt_edges=len(gt.edges), pred_edges=len(pred.edges), matched_edges=recovered)


def _n_leaves(root: Node) -> int:
    return sum(1 for _ in iter_leaves(root))


def structure_scores(gt: Node, pred: Node) -> dict[str, float]:
    """Per-shape structure scores: StructureNet's structure distance (unmatched nodes / gt
    nodes), leaf-count error, and edge precision / recall (1.0 when there is nothing to count,
    as in StructureNet)."""
    counts = match_structure(gt, pred)
    n_gt_leaves = _n_leaves(gt)
    leaf_error = abs(_n_leaves(pred) - n_gt_leaves)
    return {"structure_distance": counts.unmatched_nodes / count_nodes(gt),
            "leaf_count_error": float(leaf_error),
            "leaf_count_relative_error": leaf_error / n_gt_leaves,
            "edge_precision": counts.matched_edges / counts.pred_edges if counts.pred_edges else 1.0,
            "edge_recall": counts.matched_edges / counts.gt_edges if counts.gt_edges else 1.0}


RECON_SCORE_NAMES = ("chamfer", "structure_distance", "leaf_count_error",
                     "leaf_count_relative_error", "edge_precision", "edge_recall")


def reconstruction_scores(gts: Sequence[Node], preds: Sequence[Node],
                          n_points: int = DEFAULT_POINTS, seed: int = 0) -> list[dict[str, float]]:
    """Per-shape scores (``RECON_SCORE_NAMES``) of reconstructions against their ground truth.

    Each pair's two clouds are drawn with the same seed (common random numbers), so a perfect
    reconstruction scores a chamfer distance of exactly 0.
    """
    if len(gts) != len(preds):
        raise ValueError(f"{len(gts)} ground-truth shapes but {len(preds)} reconstructions")
    if not gts:
        return []
    gt_clouds = np.stack([shape_point_cloud(g, n_points, (seed, i)) for i, g in enumerate(gts)])
    pred_clouds = np.stack([shape_point_cloud(p, n_points, (seed, i)) for i, p in enumerate(preds)])
    chamfers = paired_chamfer(gt_clouds, pred_clouds)
    return [{"chamfer": float(cd), **structure_scores(g, p)} for cd, g, p in zip(chamfers, gts, preds)]


def mean_scores(per_shape: Sequence[dict[str, float]]) -> dict[str, float]:
    """Column means of per-shape score dicts."""
    if not per_shape:
        return {}
    return {k: float(np.mean([row[k] for row in per_shape])) for k in per_shape[0]}

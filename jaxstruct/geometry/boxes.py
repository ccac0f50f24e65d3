"""Oriented boxes on the host (numpy, float64): frames, face planes, the separating-axis test."""

from __future__ import annotations

from typing import NamedTuple

import numpy as np

from jaxstruct.frames import box_rotations


class BoxFrames(NamedTuple):
    """Boxes as frames; N boxes.

    centers: (N, 3); half_sizes: (N, 3); axes: (N, 3, 3), ``axes[i, :, k]`` is box i's unit axis k.
    """

    centers: np.ndarray
    half_sizes: np.ndarray
    axes: np.ndarray

    @property
    def volumes(self) -> np.ndarray:
        return np.prod(2 * self.half_sizes, axis=1)


def box_frames(boxes: np.ndarray) -> BoxFrames:
    """Frames of boxes (N, 12): axes orthonormalised (x, then y made orthogonal, z = x × y)."""
    boxes = np.asarray(boxes, dtype=np.float64).reshape(-1, 12)
    return BoxFrames(boxes[:, 0:3].copy(), boxes[:, 3:6] / 2, box_rotations(boxes))


def corners(frames: BoxFrames) -> np.ndarray:
    """Corners, shape (N, 8, 3)."""
    signs = np.array([[sx, sy, sz] for sx in (-1, 1) for sy in (-1, 1) for sz in (-1, 1)], float)
    local = signs[None] * frames.half_sizes[:, None, :]  # (N, 8, 3)
    return frames.centers[:, None, :] + np.einsum("nij,nkj->nki", frames.axes, local)


def projection_intervals(frames: BoxFrames, direction: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """``(lo, hi)`` of each box projected on unit directions: ``direction`` (3,) or one per box
    (N, 3) gives (N,) each; D per box (N, D, 3) gives (N, D) each."""
    d = np.asarray(direction, dtype=float)
    single = d.ndim < 3
    d = np.broadcast_to(d, (len(frames.centers), 3))[:, None, :] if single else d  # (N, D, 3)
    mid = np.einsum("ni,ndi->nd", frames.centers, d)
    radius = np.einsum("nk,ndk->nd", frames.half_sizes, np.abs(np.einsum("nik,ndi->ndk", frames.axes, d)))
    lo, hi = mid - radius, mid + radius
    return (lo[:, 0], hi[:, 0]) if single else (lo, hi)


def face_planes(frames: BoxFrames, inflate: float = 0.0) -> tuple[np.ndarray, np.ndarray]:
    """Outward face planes ``n·x = d`` of every box grown by ``inflate`` on each side.

    Face ``f = 2k + s`` is on axis k, on the negative side for s = 0 and the positive side for s = 1.
    Returns normals (N, 6, 3) and offsets (N, 6).
    """
    signs = np.array([-1.0, 1.0])
    normals = np.einsum("nik,s->nksi", frames.axes, signs).reshape(-1, 6, 3)
    along = np.einsum("ni,nik->nk", frames.centers, frames.axes)  # (N, 3)
    offsets = (signs[None, None, :] * along[:, :, None] + frames.half_sizes[:, :, None] + inflate)
    return normals, offsets.reshape(-1, 6)


def aabb(frames: BoxFrames) -> tuple[np.ndarray, np.ndarray]:
    """Axis-aligned bounds (N, 3) each."""
    radius = np.einsum("nik,nk->ni", np.abs(frames.axes), frames.half_sizes)
    return frames.centers - radius, frames.centers + radius


def candidate_pairs(frames: BoxFrames, tol: float) -> np.ndarray:
    """Pairs ``(i, j)``, i < j, whose boxes are within ``tol`` of each other: shape (M, 2)."""
    i, j = np.triu_indices(len(frames.centers), k=1)
    near = within_tolerance(frames, i, j, tol)
    return np.stack([i[near], j[near]], axis=1).astype(np.int64)


def within_tolerance(frames: BoxFrames, i: np.ndarray, j: np.ndarray, tol: float) -> np.ndarray:
    """Whether boxes i and j (M,) each are within ``tol`` of each other, (M,) bool: an
    axis-aligned broad phase, then the 15-axis separating-axis test on what is left."""
    lo, hi = aabb(frames)
    near = np.all((lo[i] <= hi[j] + tol) & (lo[j] <= hi[i] + tol), axis=1)
    if near.any():
        near[near] = separating_gap(frames, i[near], j[near]) <= tol
    return near


def separating_gap(frames: BoxFrames, i: np.ndarray, j: np.ndarray) -> np.ndarray:
    """Largest gap between boxes i and j over the 15 SAT axes (negative when they overlap): (M,)."""
    a_axes, b_axes = frames.axes[i], frames.axes[j]  # (M, 3, 3), columns are axes
    a_dirs, b_dirs = a_axes.transpose(0, 2, 1), b_axes.transpose(0, 2, 1)  # rows are axes
    cross = np.cross(a_dirs[:, :, None, :], b_dirs[:, None, :, :]).reshape(-1, 9, 3)
    axes = np.concatenate([a_dirs, b_dirs, cross], axis=1)  # (M, 15, 3)
    norms = np.linalg.norm(axes, axis=2, keepdims=True)
    valid = norms[..., 0] > 1e-9  # parallel edges give no cross axis
    axes = axes / np.where(norms > 1e-9, norms, 1.0)
    delta = frames.centers[j] - frames.centers[i]
    dist = np.abs(np.einsum("mai,mi->ma", axes, delta))
    r_a = np.sum(frames.half_sizes[i][:, None, :] * np.abs(np.einsum("mai,mik->mak", axes, a_axes)), axis=2)
    r_b = np.sum(frames.half_sizes[j][:, None, :] * np.abs(np.einsum("mai,mik->mak", axes, b_axes)), axis=2)
    gap = np.where(valid, dist - r_a - r_b, -np.inf)
    return gap.max(axis=1)

"""Box frames: the rotation whose columns are a stored box's unit x, y, z axes.

A StructureNet box stores two axes (x, y); its frame is their Gram–Schmidt orthonormalisation
with z = x × y. This module is the one home of that construction: ``box_rotations`` for host
code (numpy, float64, safe on degenerate boxes) and ``box_rotations_jax`` for traced code
(finite gradients everywhere, including the all-zero padding boxes). They agree to rounding on
every box with independent axes (tested).
"""
from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np

_TINY = 1e-12


def box_rotations(boxes: np.ndarray) -> np.ndarray:
    """(..., 12) boxes -> (..., 3, 3) float64 rotations; column k is the unit axis k.

    A zero x axis becomes (1, 0, 0); a y axis parallel to x (or zero) becomes some unit vector
    orthogonal to x, so decoded boxes of any quality have a frame.
    """
    boxes = np.asarray(boxes, dtype=np.float64)
    lead = boxes.shape[:-1]
    flat = boxes.reshape(-1, 12)
    x = _unit_rows(flat[:, 6:9], fallback=np.array([1.0, 0.0, 0.0]))
    y = flat[:, 9:12] - np.sum(flat[:, 9:12] * x, axis=1, keepdims=True) * x
    trial = np.where(np.abs(x[:, :1]) < 0.9, [[1.0, 0.0, 0.0]], [[0.0, 1.0, 0.0]])
    y = _unit_rows(y, fallback=trial - np.sum(trial * x, axis=1, keepdims=True) * x)
    return np.stack([x, y, np.cross(x, y)], axis=-1).reshape(*lead, 3, 3)


def _unit_rows(v: np.ndarray, fallback: np.ndarray) -> np.ndarray:
    """Rows of v (N, 3) scaled to unit length; rows shorter than 1e-12 take ``fallback``
    ((3,) or (N, 3), normalised)."""
    norms = np.linalg.norm(v, axis=1, keepdims=True)
    fallback = np.broadcast_to(fallback, v.shape)
    fallback = fallback / np.linalg.norm(fallback, axis=1, keepdims=True)
    return np.where(norms < _TINY, fallback, v / np.maximum(norms, _TINY))


def box_rotations_jax(boxes: jax.Array) -> jax.Array:
    """(..., 12) boxes -> (..., 3, 3) rotations; column k is the unit axis k (Gram–Schmidt)."""
    x = _unit_jax(boxes[..., 6:9])
    y = boxes[..., 9:12]
    y = _unit_jax(y - jnp.sum(y * x, axis=-1, keepdims=True) * x)
    return jnp.stack([x, y, jnp.cross(x, y)], axis=-1)


def _unit_jax(v: jax.Array) -> jax.Array:
    """v / |v| with a finite gradient at 0 (padding boxes are all zeros)."""
    return v / jnp.sqrt(jnp.sum(v * v, axis=-1, keepdims=True) + 1e-24)

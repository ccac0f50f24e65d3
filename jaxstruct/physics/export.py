"""A shape's force system as plain JSON (``jaxstruct moi --export DIR``), so that anyone can check
our MOI with their own solver from the file alone.

    record = force_system_record(boxes, score, config, source="chair.json")
    write_force_system(record, "out/chair.forces.json")

The record holds the same force system the MOI was computed on (``pipeline.host_force_system``),
in ``CONVENTION``'s terms, with the reported MOI and Hover Penalty.
"""

from __future__ import annotations

import json
import math
import os

import numpy as np

from jaxstruct.physics.force_model import ForceSystem
from jaxstruct.physics.moi import PhysicsConfig
from jaxstruct.physics.pipeline import ShapeScore, host_force_system
from jaxstruct.physics.solver import status_message

GROUND = -1  # the ground's part index in an exported system

CONVENTION = (
    "At vertex i the force on part part_b[i] is c*n + f1*t1 + f2*t2 - s*n, with n = normals[i], "
    "(t1, t2) = tangents[i], c >= 0, s >= 0, |f1| <= alpha*c and |f2| <= alpha*c (friction pyramid); "
    "part part_a[i] gets the opposite force. Part index -1 is the ground, which has no equations. "
    "Every part with active[p] true is in static equilibrium under these forces and its weight "
    "(0, -weights[p], 0) applied at centroids[p]: zero net force and zero net torque about "
    "centroids[p] (torque of a force F at vertex v: (v - centroids[p]) x F). Parts with active[p] "
    "false (not connected to the ground) have no equations and no vertices. y is up; lengths in "
    "the shape's units, weight = box volume (density 1). moi = min sum_i s_i^2 over these "
    "constraints, as reported by jaxstruct moi (its relaxed solve)."
)


def exported_part_index(index: np.ndarray, n_parts: int) -> np.ndarray:
    """Part indices with the ground (``n_parts`` in a ``ForceSystem``) as ``GROUND``, (V,) int."""
    index = np.asarray(index)
    return np.where(index == n_parts, GROUND, index).astype(np.int64)


def system_record(system: ForceSystem, part_weights: np.ndarray, alpha: float) -> dict:
    """The JSON-ready arrays of a compact ``ForceSystem`` (every vertex taking part, V vertices,
    P parts, ground = P): vertices, normals (V, 3), tangents (V, 2, 3), part_a, part_b (V,),
    centroids (P, 3), weights (P,) from ``part_weights`` (the gravity magnitudes of all parts,
    also those outside the equilibrium), active (P,) and alpha."""
    n_parts = system.n_parts
    return {
        "vertices": np.asarray(system.vertices, np.float64).tolist(),
        "normals": np.asarray(system.normals, np.float64).tolist(),
        "tangents": np.asarray(system.tangents, np.float64).tolist(),
        "part_a": exported_part_index(system.part_a, n_parts).tolist(),
        "part_b": exported_part_index(system.part_b, n_parts).tolist(),
        "centroids": np.asarray(system.centroids, np.float64).tolist(),
        "weights": np.asarray(part_weights, np.float64).tolist(),
        "active": [bool(a) for a in np.asarray(system.part_active)],
        "alpha": float(alpha),
    }


def _finite_or_none(value: float) -> float | None:
    """A scalar for strict JSON: non-finite values (a failed solve) become null."""
    value = float(value)
    return value if math.isfinite(value) else None


def force_system_record(boxes: np.ndarray, score: ShapeScore, config: PhysicsConfig,
                        source: str | None = None) -> dict:
    """The exported record of one shape: its leaf boxes (P, 12), its score and the config it was
    scored with. Keys: path (given ``source``), ``system_record``'s, then moi, hover_penalty,
    status (the solver's) and convention."""
    boxes = np.asarray(boxes, dtype=np.float64).reshape(-1, 12)
    system = host_force_system(boxes, score.interfaces, config)
    # host_force_system zeroes the weights of parts outside the equilibrium; export them all
    volumes = np.prod(boxes[:, 3:6], axis=1)
    part_weights = np.where(system.part_active, system.weights, volumes)
    record = {"path": source} if source is not None else {}
    record.update(system_record(system, part_weights, config.relax.alpha))
    record.update(moi=_finite_or_none(score.moi), hover_penalty=_finite_or_none(score.hover_penalty),
                  status=status_message(score.status), convention=CONVENTION)
    return record


def export_path(directory: str | os.PathLike, shape_path: str | os.PathLike) -> str:
    """``DIRECTORY/STEM.forces.json`` for the shape file ``shape_path``."""
    stem = os.path.splitext(os.path.basename(os.fspath(shape_path)))[0]
    return os.path.join(os.fspath(directory), f"{stem}.forces.json")


def write_force_system(record: dict, path: str | os.PathLike) -> None:
    """Write a record as strict JSON (``ValueError`` if an array holds a non-finite value)."""
    try:
        text = json.dumps(record, allow_nan=False)
    except ValueError:
        raise ValueError("the force system holds non-finite values") from None
    with open(path, "w", encoding="utf-8") as f:
        f.write(text + "\n")

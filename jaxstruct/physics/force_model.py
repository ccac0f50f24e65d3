"""The force model both MOI solvers take (Whiting et al. 2009): a shape's ``ForceSystem`` and the
friction coefficient.

``jaxstruct.physics.system.force_system`` builds a padded system from the boxes in JAX (for the
dual Newton solver, ``jaxstruct.physics.solver``); ``jaxstruct.physics.reference.make_force_system``
and ``jaxstruct.physics.pipeline.host_force_system`` build compact numpy ones for the scipy
reference solvers. Nothing here imports JAX, so the host references and the command line's
defaults can read it cheaply.
"""

from __future__ import annotations

from typing import Any, NamedTuple

# alpha of the friction pyramid |f_t1|, |f_t2| <= alpha * compression (the seed paper's value)
FRICTION_COEFFICIENT = 0.7


class ForceSystem(NamedTuple):
    """Geometry of the equilibrium problem of one shape: V vertices, P parts, part index P is the ground.

    vertices    (V, 3)    interface vertex positions
    normals     (V, 3)    unit normal of the vertex's interface, pointing from part_a into part_b
    tangents    (V, 2, 3) two unit tangents orthogonal to the normal (and to each other)
    centroids   (P, 3)    part centres of mass
    weights     (P,)      part weights (volume at density 1); gravity is -y
    part_a      (V,) int  part on the normal's tail side, in [0, P]
    part_b      (V,) int  part on the normal's head side, in [0, P]
    vert_mask   (V,) bool the vertex takes part in equilibrium (False for padding)
    part_active (P,) bool the part has equilibrium rows: a real, grounded part

    Arrays are numpy or JAX. A compact system (the reference solvers' input) has every
    ``vert_mask`` True; the JAX one is padded to fixed sizes and masked.
    """

    vertices: Any
    normals: Any
    tangents: Any
    centroids: Any
    weights: Any
    part_a: Any
    part_b: Any
    vert_mask: Any
    part_active: Any

    @property
    def n_vertices(self) -> int:
        return int(self.vertices.shape[0])

    @property
    def n_parts(self) -> int:
        return int(self.centroids.shape[0])

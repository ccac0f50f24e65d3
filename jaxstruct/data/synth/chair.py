"""One procedural chair: a plan, its parts, its edges."""

from __future__ import annotations

from typing import Sequence

import numpy as np

from jaxstruct.data.synth.edges import to_node
from jaxstruct.data.synth.parts import build_chair
from jaxstruct.data.synth.plan import DEFECTS, N_PARTS_RANGE, fitted_plan, natural_plan
from jaxstruct.shape import Node

def check_defects(defects: Sequence[str]) -> frozenset[str]:
    """The defect names as a set; ``ValueError`` (one line) naming the valid ones otherwise."""
    if isinstance(defects, str):
        defects = (defects,)
    unknown = [d for d in defects if d not in DEFECTS]
    if unknown:
        raise ValueError(f"unknown defect {unknown[0]!r} (valid: {', '.join(DEFECTS)})")
    return frozenset(defects)


def generate_chair(rng: np.random.Generator, *, n_parts: int | None = None,
                   defects: tuple[str, ...] = ()) -> Node:
    """One procedural chair (see the module docstring) drawn from ``rng``.

    ``n_parts``: aim for about this many leaves (within ``N_PARTS_TOLERANCE``; targets in
    ``N_PARTS_RANGE``); nodes may then have more than MAX_CHILDREN children. ``defects``: names
    from ``DEFECTS`` that make the chair infeasible in the way each describes.
    """
    defect_set = check_defects(defects)
    if n_parts is None:
        plan = natural_plan(rng, defect_set)
    else:
        if isinstance(n_parts, bool) or not isinstance(n_parts, (int, np.integer)):
            raise ValueError(f"n_parts must be an integer (got {n_parts!r})")
        if not N_PARTS_RANGE[0] <= n_parts <= N_PARTS_RANGE[1]:
            raise ValueError(f"n_parts must be between {N_PARTS_RANGE[0]} and {N_PARTS_RANGE[1]} (got {n_parts})")
        plan = fitted_plan(rng, int(n_parts), defect_set)
    return to_node(build_chair(rng, plan, defect_set))

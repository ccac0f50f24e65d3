"""``jaxstruct render PATH --out FILE.png|.glb|.obj``: boxes by label, interfaces, contact forces."""

from __future__ import annotations

import os
import sys

from jaxstruct.cli import UsageError
from jaxstruct.io import ShapeError, load_shape

SUFFIXES = (".png", ".glb", ".obj")


def register(sub) -> None:
    p = sub.add_parser("render", help="render a shape file with its interfaces and force solution")
    p.add_argument("path", metavar="PATH")
    p.add_argument("--out", required=True, help="output file: .png, .glb or .obj")
    p.set_defaults(handler=run)


def render_shape(shape, out: str, title: str | None = None, score=None):
    """Score ``shape`` (unless a ``ShapeScore`` is given) and write its render to ``out``."""
    from jaxstruct.physics.pipeline import score_shapes
    from jaxstruct.render import export_mesh, render_png
    from jaxstruct.shape import leaf_boxes, leaf_labels

    boxes, labels = leaf_boxes(shape), leaf_labels(shape)
    if score is None:
        (score,) = score_shapes([boxes])
    interfaces = score.interfaces
    if out.lower().endswith(".png"):
        from jaxstruct.geometry.interfaces import vertex_normals

        render_png(out, boxes, labels, interfaces=interfaces.polygons(), vertices=interfaces.vertices,
                   normals=vertex_normals(boxes, interfaces),
                   normal_forces=score.compression - score.tension, grounded=score.grounded,
                   title=title or f"MOI {score.moi:.3g}   hover penalty {score.hover_penalty:.3g}")
    else:
        export_mesh(out, boxes, labels, interfaces=interfaces.polygons())
    return score


def run(args) -> int:
    import jax

    jax.config.update("jax_enable_x64", True)
    if not args.out.lower().endswith(SUFFIXES):
        raise UsageError(f"{args.out}: unknown output type (use {', '.join(SUFFIXES)})")
    try:
        shape = load_shape(args.path)
    except ShapeError as e:
        print(f"jaxstruct render: error: {e}", file=sys.stderr)
        return 2
    os.makedirs(os.path.dirname(os.path.abspath(args.out)), exist_ok=True)
    score = render_shape(shape, args.out)
    print(f"{args.out}: moi={score.moi:.6g} hover_penalty={score.hover_penalty:.6g}")
    return 0

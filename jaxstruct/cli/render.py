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


def run(args) -> int:
    from jaxstruct import api

    if not args.out.lower().endswith(SUFFIXES):
        raise UsageError(f"{args.out}: unknown output type (use {', '.join(SUFFIXES)})")
    try:
        shape = load_shape(args.path)
    except ShapeError as e:
        print(f"jaxstruct render: error: {e}", file=sys.stderr)
        return 2
    os.makedirs(os.path.dirname(os.path.abspath(args.out)), exist_ok=True)
    score = api.render(shape, args.out)
    print(f"{args.out}: moi={score.moi:.6g} hover_penalty={score.hover_penalty:.6g}")
    return 0

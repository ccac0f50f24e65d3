"""``jaxstruct repair IN.json... --out DIR``: move and resize leaf boxes a little until each shape
stands (``jaxstruct.physics.repair``); writes DIR/<name>.json with the same tree, labels and
edges, and prints the MOI and Hover Penalty before and after and the largest displacement."""

from __future__ import annotations

import os
import sys


def register(sub) -> None:
    from jaxstruct.physics.repair import RepairConfig

    d = RepairConfig()
    p = sub.add_parser("repair", help="move and resize leaf boxes until shapes stand",
                       description="Gradient descent on each shape's leaf centres and sizes minimising MOI + "
                                   "Hover Penalty + a gap term + a proximity term; stops when the shape is "
                                   "feasible (README, 'Repair').")
    p.add_argument("paths", nargs="+", metavar="IN", help="StructureNet hierarchy JSON files")
    p.add_argument("--out", required=True, metavar="DIR", help="output directory (DIR/<name>.json)")
    p.add_argument("--max-iters", type=int, default=d.max_iters, help=f"descent steps a shape (default {d.max_iters})")
    p.add_argument("--reach", type=float, default=d.reach,
                   help=f"parts closer than this may be made to touch (shape units, default {d.reach})")
    p.add_argument("--proximity", type=float, default=d.proximity,
                   help=f"weight of the squared change of centres and sizes (default {d.proximity})")
    p.add_argument("--moi-tol", type=float, default=d.moi_tol, help=f"feasible below this MOI (default {d.moi_tol})")
    p.set_defaults(handler=run)


def run(args) -> int:
    from jaxstruct.cli import UsageError
    from jaxstruct.cli.sample import unique_names, write_shapes
    from jaxstruct.io import ShapeError, load_shape
    from jaxstruct.physics.repair import RepairConfig, repair_boxes
    from jaxstruct.shape import leaf_boxes, replace_leaf_boxes

    if args.max_iters < 0 or args.reach <= 0 or args.proximity < 0 or args.moi_tol < 0:
        raise UsageError("--max-iters, --proximity and --moi-tol must be non-negative and --reach positive")
    config = RepairConfig(reach=args.reach, proximity=args.proximity, max_iters=args.max_iters, moi_tol=args.moi_tol)
    failed = False
    for path, name in zip(args.paths, unique_names(args.paths)):
        try:
            shape = load_shape(path)
        except ShapeError as e:
            print(f"jaxstruct repair: error: {e}", file=sys.stderr)
            failed = True
            continue
        result = repair_boxes(leaf_boxes(shape), config)
        write_shapes(args.out, [name], [replace_leaf_boxes(shape, result.boxes)])
        b, a = result.before, result.after
        print(f"{path}: moi {b.moi:.3g} -> {a.moi:.3g}, hover_penalty {b.hover_penalty:.3g} -> "
              f"{a.hover_penalty:.3g}, hovering parts {int((~b.grounded).sum())} -> {int((~a.grounded).sum())}, "
              f"largest displacement {result.max_displacement:.4g}, {result.iterations} steps, "
              f"{'feasible' if result.feasible else 'NOT feasible'} -> {os.path.join(args.out, name)}")
    return 2 if failed else 0

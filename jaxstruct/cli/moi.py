"""``jaxstruct moi PATH... [--json] [--grad] [--export DIR]``: MOI and Hover Penalty of shape files
(float64); ``--export`` also writes each shape's force system (``jaxstruct.physics.export``)."""

from __future__ import annotations

import json
import os
import sys

from jaxstruct.io import ShapeError, load_shape
from jaxstruct.physics.force_model import FRICTION_COEFFICIENT


def register(sub) -> None:
    p = sub.add_parser("moi", help="Measure of Infeasibility and Hover Penalty of shape files")
    p.add_argument("paths", nargs="+", metavar="PATH", help="StructureNet hierarchy JSON files")
    p.add_argument("--json", action="store_true", help="print one JSON array")
    p.add_argument("--grad", action="store_true",
                   help="add d(moi + hover_penalty)/d(leaf box), 12 floats per leaf, depth-first order")
    p.add_argument("--alpha", type=float, default=FRICTION_COEFFICIENT,
                   help=f"friction coefficient (default {FRICTION_COEFFICIENT})")
    p.add_argument("--contact-tol", type=float, default=None, help="contact tolerance (shape units)")
    p.add_argument("--ground-tol", type=float, default=None, help="ground tolerance (shape units)")
    p.add_argument("--export", metavar="DIR", default=None,
                   help="also write each shape's force system to DIR/STEM.forces.json "
                        "(convention in the file and the README)")
    p.set_defaults(handler=run)


def physics_config(args):
    from jaxstruct.geometry.interfaces import ContactConfig
    from jaxstruct.physics.moi import PhysicsConfig
    from jaxstruct.physics.solver import Relaxation

    contact = ContactConfig()
    if args.contact_tol is not None:
        contact = contact._replace(contact_tol=args.contact_tol)
    if args.ground_tol is not None:
        contact = contact._replace(ground_tol=args.ground_tol)
    return PhysicsConfig(contact=contact, relax=Relaxation(alpha=args.alpha))


def run(args) -> int:
    import jax

    jax.config.update("jax_enable_x64", True)
    from jaxstruct.physics.pipeline import score_shapes
    from jaxstruct.physics.solver import status_message
    from jaxstruct.shape import leaf_boxes

    failed = False
    loaded = []
    for path in args.paths:
        try:
            loaded.append((path, load_shape(path)))
        except ShapeError as e:
            print(f"jaxstruct moi: error: {e}", file=sys.stderr)
            failed = True
    config = physics_config(args)
    boxes_list = [leaf_boxes(s) for _, s in loaded]
    scores = score_shapes(boxes_list, config, with_grad=args.grad)
    if args.export is not None:
        exported = export_force_systems(args.export, [path for path, _ in loaded], boxes_list, scores, config)
        failed = failed or not exported
    records = []
    for (path, _), score in zip(loaded, scores):
        record = {"path": path, "moi": score.moi, "hover_penalty": score.hover_penalty,
                  "residual": score.residual, "status": status_message(score.status),
                  "n_parts": score.interfaces.n_parts, "n_interfaces": score.interfaces.n_interfaces,
                  "grounded": [bool(g) for g in score.grounded]}
        if args.grad:
            record["grad"] = [[float(v) for v in row] for row in score.grad]
        records.append(record)
    if args.json:
        print(json.dumps(records))
    else:
        for r in records:
            hovering = r["n_parts"] - sum(r["grounded"])
            print(f"{r['path']}: moi={r['moi']:.6g} hover_penalty={r['hover_penalty']:.6g} "
                  f"residual={r['residual']:.3g} status={r['status']} parts={r['n_parts']} "
                  f"interfaces={r['n_interfaces']} hovering={hovering}")
            if args.grad:
                for row in r["grad"]:
                    print("  grad " + " ".join(f"{v:.6g}" for v in row))
    return 2 if failed else 0


def export_force_systems(directory: str, paths: list[str], boxes_list, scores, config) -> bool:
    """Write ``DIRECTORY/STEM.forces.json`` for every scored shape; a shape that cannot be
    written gets one line on stderr naming its file and the others are still written.
    Returns whether all were written."""
    from jaxstruct.physics.export import export_path, force_system_record, write_force_system

    try:
        os.makedirs(directory, exist_ok=True)
    except OSError as e:
        print(f"jaxstruct moi: error: {directory}: cannot create export directory ({e.strerror or e})",
              file=sys.stderr)
        return False
    written_by: dict[str, str] = {}
    ok = True
    for path, boxes, score in zip(paths, boxes_list, scores):
        target = export_path(directory, path)
        try:
            if target in written_by:
                raise ValueError(f"its export {target} would overwrite that of {written_by[target]}")
            write_force_system(force_system_record(boxes, score, config, source=path), target)
            written_by[target] = path
        except (OSError, ValueError) as e:
            reason = f"{e.strerror} ({target})" if isinstance(e, OSError) and e.strerror else str(e)
            print(f"jaxstruct moi: error: {path}: not exported: {reason}", file=sys.stderr)
            ok = False
    return ok

"""``jaxstruct demo --out DIR``: the main job on the embedded default data.

For now (the physics core): synthesise a few chairs, feasible and with each defect, plus the real
PartNet example; score them (MOI, Hover Penalty); write a render per shape and a summary.
"""

from __future__ import annotations

import json
import os

# One real PartNet chair (StructureNet's example_boxshape.json, MIT licence, Kaichun Mo et al.).
EXAMPLE_CHAIR = os.path.join(os.path.dirname(os.path.dirname(__file__)), "data", "partnet_chair_example.json")
DEMO_DEFECTS = ((), ("hovering",), ("short_leg",), ("overhanging_back",), ("tilted_legs",))


def register(sub) -> None:
    p = sub.add_parser("demo", help="run the main job on the embedded data, writing to --out")
    p.add_argument("--out", default="out")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--per-kind", type=int, default=2, help="chairs per defect kind")
    p.set_defaults(handler=run)


def run(args) -> int:
    import jax

    jax.config.update("jax_enable_x64", True)
    import numpy as np

    from jaxstruct.cli.render import render_shape
    from jaxstruct.data.synth import generate_chair
    from jaxstruct.io import load_shape, save_shape
    from jaxstruct.physics.pipeline import score_shapes
    from jaxstruct.physics.solver import status_message
    from jaxstruct.shape import leaf_boxes

    shapes_dir = os.path.join(args.out, "shapes")
    renders_dir = os.path.join(args.out, "renders")
    os.makedirs(shapes_dir, exist_ok=True)
    os.makedirs(renders_dir, exist_ok=True)
    named = [("partnet_example", load_shape(EXAMPLE_CHAIR))]
    for defects in DEMO_DEFECTS:
        for i in range(args.per_kind):
            rng = np.random.default_rng([args.seed, len(named), i])
            named.append((f"{'_'.join(defects) or 'feasible'}_{i}", generate_chair(rng, defects=defects)))
    scores = score_shapes([leaf_boxes(s) for _, s in named], with_grad=True)
    rows = []
    for (name, shape), score in zip(named, scores):
        save_shape(shape, os.path.join(shapes_dir, f"{name}.json"))
        png = os.path.join(renders_dir, f"{name}.png")
        render_shape(shape, png, title=f"{name}: MOI {score.moi:.3g}, HP {score.hover_penalty:.3g}", score=score)
        rows.append({"name": name, "moi": score.moi, "hover_penalty": score.hover_penalty,
                     "residual": score.residual, "status": status_message(score.status),
                     "n_parts": score.interfaces.n_parts, "n_interfaces": score.interfaces.n_interfaces,
                     "hovering_parts": int((~score.grounded).sum()),
                     "grad_norm": float(np.linalg.norm(score.grad)), "render": png})
    with open(os.path.join(args.out, "summary.json"), "w") as f:
        json.dump(rows, f, indent=1)
    lines = [f"{'shape':<28} {'parts':>5} {'MOI':>11} {'hover':>8} {'hovering':>8} {'|grad|':>10}"]
    lines += [f"{r['name']:<28} {r['n_parts']:>5} {r['moi']:>11.4g} {r['hover_penalty']:>8.3g} "
              f"{r['hovering_parts']:>8} {r['grad_norm']:>10.3g}" for r in rows]
    with open(os.path.join(args.out, "summary.txt"), "w") as f:
        f.write("\n".join(lines) + "\n")
    print("\n".join(lines))
    print(f"wrote {len(rows)} shapes, renders and summary.json to {args.out}/")
    return 0

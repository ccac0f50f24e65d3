"""``jaxstruct demo --out DIR``: the main job on the embedded default data, in a few minutes.

Synthesise the smoke config's procedural chairs and train the box VAE on them
(``DIR/run``), sample chairs from the trained model (``DIR/samples``), score every sample
and the real PartNet example with the physics core (MOI, Hover Penalty), and write a render
per shape (``DIR/renders``) and a summary (``DIR/summary.json``, ``DIR/summary.txt``).
"""

from __future__ import annotations

import json
import os

# One real PartNet chair (StructureNet's example_boxshape.json, MIT licence, Kaichun Mo et al.).
EXAMPLE_CHAIR = os.path.join(os.path.dirname(os.path.dirname(__file__)), "data", "partnet_chair_example.json")
DEMO_CONFIG = "smoke"


def register(sub) -> None:
    p = sub.add_parser("demo", help="train on the embedded data, sample, score the samples' physics; "
                                    "writes to --out")
    p.add_argument("--out", default="out", help="output directory (default out/)")
    p.add_argument("--samples", type=int, default=16, help="chairs to sample (default 16)")
    p.add_argument("--seed", type=int, default=0, help="seed of the sampled latents (default 0)")
    p.add_argument("--no-progress", action="store_true", help="no training progress bar")
    p.add_argument("overrides", nargs="*", metavar="section.key=value",
                   help=f"overrides of the {DEMO_CONFIG} training config, e.g. train.epochs=2")
    p.set_defaults(handler=run)


def _train(args) -> dict:
    from jaxstruct.cli.train import load_run_config, run_training
    from jaxstruct.train.config import resolve_config_path

    config = load_run_config(resolve_config_path(DEMO_CONFIG), args.overrides, args.no_progress)
    run_dir = os.path.join(args.out, "run")
    if os.path.isdir(run_dir):  # a demo starts afresh: the run directory is ours
        import shutil

        shutil.rmtree(run_dir)
    return run_training(config, run_dir)


def _summary_row(name: str, shape, score, png: str) -> dict:
    import numpy as np

    from jaxstruct.physics.solver import status_message
    from jaxstruct.shape import count_nodes

    return {"name": name, "nodes": count_nodes(shape), "parts": score.interfaces.n_parts,
            "interfaces": score.interfaces.n_interfaces, "moi": score.moi,
            "hover_penalty": score.hover_penalty, "hovering_parts": int((~score.grounded).sum()),
            "grad_norm": float(np.linalg.norm(score.grad)), "residual": score.residual,
            "status": status_message(score.status), "render": png}


def format_table(rows: list[dict]) -> str:
    lines = [f"{'shape':<18} {'nodes':>5} {'parts':>5} {'MOI':>11} {'hover':>8} {'hovering':>8} {'|d(MOI+HP)|':>12}"]
    lines += [f"{r['name']:<18} {r['nodes']:>5} {r['parts']:>5} {r['moi']:>11.4g} {r['hover_penalty']:>8.3g} "
              f"{r['hovering_parts']:>8} {r['grad_norm']:>12.3g}" for r in rows]
    return "\n".join(lines)


def run(args) -> int:
    from jaxstruct.cli import UsageError

    if args.samples < 1:
        raise UsageError(f"--samples must be at least 1 (got {args.samples})")
    try:
        os.makedirs(args.out, exist_ok=True)
    except OSError as e:
        raise UsageError(f"--out {args.out}: cannot create directory ({e.strerror or e})") from None
    summary = _train(args)

    from jaxstruct.cli.train import format_summary
    from jaxstruct.train.inference import load_trained, sample_trees

    print(format_summary(summary))
    model = load_trained(summary["checkpoint"])
    samples = sample_trees(model, args.samples, seed=args.seed)

    import numpy as np

    from jaxstruct import api
    from jaxstruct.io import load_shape, save_shape

    named = [(f"sample_{i:02d}", tree) for i, tree in enumerate(samples)]
    named.append(("partnet_example", load_shape(EXAMPLE_CHAIR)))
    scores = api.physics([s for _, s in named], grad=True)  # float64 physics (training above was float32)
    shapes_dir, renders_dir = os.path.join(args.out, "samples"), os.path.join(args.out, "renders")
    os.makedirs(shapes_dir, exist_ok=True)
    os.makedirs(renders_dir, exist_ok=True)
    rows = []
    for (name, shape), score in zip(named, scores):
        if name.startswith("sample_"):
            save_shape(shape, os.path.join(shapes_dir, f"{name}.json"))
        png = os.path.join(renders_dir, f"{name}.png")
        api.render(score, png, title=f"{name}: MOI {score.moi:.3g}, HP {score.hover_penalty:.3g}")
        rows.append(_summary_row(name, shape, score, png))
    sampled = rows[:-1]
    overview = {
        "training": {k: summary.get(k) for k in ("run_dir", "steps", "wall_s", "shapes_per_s", "final_train",
                                                 "final_val", "checkpoint")},
        "samples": {"n": len(sampled),
                    "mean_parts": float(np.mean([r["parts"] for r in sampled])),
                    "mean_moi": float(np.mean([r["moi"] for r in sampled])),
                    "median_moi": float(np.median([r["moi"] for r in sampled])),
                    "with_hovering_parts": sum(r["hovering_parts"] > 0 for r in sampled),
                    "hovering_parts": sum(r["hovering_parts"] for r in sampled)},
        "shapes": rows,
    }
    with open(os.path.join(args.out, "summary.json"), "w") as f:
        json.dump(overview, f, indent=1)
    s = overview["samples"]
    table = format_table(rows) + (
        f"\n\n{s['n']} samples: {s['mean_parts']:.1f} parts on average, mean MOI {s['mean_moi']:.4g} "
        f"(median {s['median_moi']:.4g}), {s['with_hovering_parts']} with hovering parts "
        f"({s['hovering_parts']} parts in all)")
    with open(os.path.join(args.out, "summary.txt"), "w") as f:
        f.write(table + "\n")
    print(table)
    print(f"wrote the run, {len(sampled)} samples, {len(rows)} renders and summary.json to {args.out}/")
    return 0

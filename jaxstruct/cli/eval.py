"""``jaxstruct eval recon`` and ``jaxstruct eval gen``: scores as JSON plus a short table.

recon: reconstruct a split with a checkpoint; leaf-box chamfer distance (2048 points on the
leaf-box surfaces, StructureNet's eval_recon_box.py), structure distance, leaf-count error,
edge precision / recall. gen: minimal matching distance and coverage of sample files
against a split, with the same chamfer distance, and how many distinct structures the samples
have. Coverage is measured with as many samples as reference shapes (with fewer it cannot
reach 1; ``eval gen`` warns).
"""

from __future__ import annotations

import json
import os
import sys

import numpy as np

from jaxstruct.eval.metrics import DEFAULT_POINTS  # noqa: F401  (NumPy only; no JAX import)


def register(sub) -> None:
    parser = sub.add_parser("eval", help="reconstruction and generation scores")
    kinds = parser.add_subparsers(dest="eval_kind", required=True)

    p = kinds.add_parser("recon", help="reconstruct a split and score it",
                         description="Reconstruct every shape of a split (posterior mean) and score it.")
    p.add_argument("--checkpoint", required=True, metavar="RUN_DIR_or_CHECKPOINT")
    p.add_argument("--raw-params", action="store_true",
                   help="the trained parameters, not the run's parameter average (train.ema_decay)")
    p.add_argument("--data", metavar="DIR", help="data directory (default: the run's)")
    p.add_argument("--split", metavar="LIST", help="split list file (default: the run's data.test_split)")
    p.add_argument("--limit", type=int, help="score only the first N shapes of the split")
    _common(p)
    p.set_defaults(handler=run_recon)

    p = kinds.add_parser("gen", help="score generated samples against a split",
                         description="Minimal matching distance and coverage of samples against reference shapes.")
    p.add_argument("--samples", required=True, metavar="DIR", help="directory of sample JSON files")
    p.add_argument("--data", required=True, metavar="DIR", help="data directory with the split list")
    p.add_argument("--split", default="test.txt", metavar="LIST", help="split list file (default test.txt)")
    _common(p)
    p.set_defaults(handler=run_gen)


def _common(p) -> None:
    p.add_argument("--points", type=int, default=DEFAULT_POINTS,
                   help=f"surface points per shape (default {DEFAULT_POINTS}, as StructureNet)")
    p.add_argument("--seed", type=int, default=0, help="point-sampling seed (default 0)")
    p.add_argument("--out", required=True, metavar="FILE.json", help="where to write the scores")


def _load_split(data_dir: str, split: str):
    from jaxstruct.cli import UsageError
    from jaxstruct.io import ShapeError
    from jaxstruct.train.input_pipeline import DataError, load_split_trees

    try:
        ids, trees = load_split_trees(data_dir, split)
    except (DataError, ShapeError) as e:
        raise UsageError(str(e)) from None
    if not trees:
        raise UsageError(f"{os.path.join(data_dir, split)}: the split is empty")
    return ids, trees


def _write_json(path: str, payload: dict) -> None:
    from jaxstruct.cli import UsageError

    try:
        os.makedirs(os.path.dirname(os.path.abspath(path)), exist_ok=True)
        tmp = f"{path}.tmp{os.getpid()}"
        with open(tmp, "w", encoding="utf-8") as f:
            json.dump(payload, f, indent=1)
        os.replace(tmp, path)
    except OSError as e:
        raise UsageError(f"--out {path}: cannot write ({e.strerror or e})") from None


def format_table(title: str, scores: dict[str, float]) -> str:
    width = max(len(k) for k in scores)
    def shown(v):
        return str(v) if isinstance(v, (int, np.integer)) else f"{v:.4f}"

    return "\n".join([title] + [f"  {k:<{width}}  {shown(v)}" for k, v in scores.items()])


def _check_points(args) -> None:
    from jaxstruct.cli import UsageError

    if args.points < 1:
        raise UsageError(f"--points must be at least 1 (got {args.points})")


def run_recon(args) -> int:
    from jaxstruct.cli import UsageError
    from jaxstruct.cli.sample import load_model
    from jaxstruct.eval.metrics import mean_scores, reconstruction_scores
    from jaxstruct.eval.posterior import posterior_statistics, structure_diversity
    from jaxstruct.train.input_pipeline import DataError, prepare_data_dir
    from jaxstruct.train.inference import InferenceError

    _check_points(args)
    if args.limit is not None and args.limit < 1:
        raise UsageError(f"--limit must be at least 1 (got {args.limit})")
    model = load_model(args.checkpoint, average=not args.raw_params)
    if args.data is not None:
        data_dir = args.data
    else:
        try:
            data_dir = prepare_data_dir(model.config.data, model.run_dir)
        except DataError as e:
            raise UsageError(str(e)) from None
    split = args.split or model.config.data.test_split
    ids, gts = _load_split(data_dir, split)
    if args.limit is not None:
        ids, gts = ids[: args.limit], gts[: args.limit]
    try:
        preds = model.reconstruct(gts)
    except InferenceError as e:
        raise UsageError(str(e)) from None
    per_shape = reconstruction_scores(gts, preds, n_points=args.points, seed=args.seed)
    means = mean_scores(per_shape)
    posterior = posterior_statistics(*model.posterior(gts))
    diversity = structure_diversity(preds, gts)
    _write_json(args.out, {"kind": "recon", "checkpoint": model.checkpoint, "step": model.step,
                           "data": data_dir, "split": split, "n_shapes": len(gts), "n_points": args.points,
                           "seed": args.seed, "scores": means, "posterior": posterior,
                           "reconstruction_structures": diversity,
                           "per_shape": [{"id": i, **row} for i, row in zip(ids, per_shape)]})
    shown = dict(means, posterior_kl_nats=posterior["kl_nats"], active_latent_dims=posterior["active_dims"],
                 active_latent_units=posterior["active_units"],
                 posterior_mu_spread=posterior["mu_spread"],
                 min_pairwise_posterior_kl=posterior["min_pairwise_kl"],
                 median_pairwise_posterior_kl=posterior["median_pairwise_kl"],
                 distinct_reconstructed_structures=diversity["distinct_structures"],
                 distinct_reconstructed_part_trees=diversity["distinct_part_trees"],
                 reconstructions_with_a_test_part_tree=diversity["samples_with_reference_part_tree"])
    print(format_table(f"recon: {len(gts)} shapes of {split} (checkpoint step {model.step})", shown))
    return 0


def run_gen(args) -> int:
    from jaxstruct.cli import UsageError
    from jaxstruct.cli.sample import load_shapes
    from jaxstruct.eval.metrics import generation_scores
    from jaxstruct.eval.posterior import structure_diversity

    _check_points(args)
    if not os.path.isdir(args.samples):
        raise UsageError(f"--samples {args.samples}: no such directory")
    files = sorted(f for f in os.listdir(args.samples) if f.endswith(".json"))
    if not files:
        raise UsageError(f"--samples {args.samples}: no .json files")
    samples = load_shapes([os.path.join(args.samples, f) for f in files])
    _, references = _load_split(args.data, args.split)
    if len(samples) < len(references):
        print(f"jaxstruct eval gen: warning: {len(samples)} samples against {len(references)} references: "
              f"coverage cannot exceed {len(samples) / len(references):.2f} (the convention is as many "
              "samples as references)", file=sys.stderr)
    scores = generation_scores(samples, references, n_points=args.points, seed=args.seed)
    scores.update(structure_diversity(samples, references))
    _write_json(args.out, {"kind": "gen", "samples": args.samples, "data": args.data, "split": args.split,
                           "seed": args.seed, **scores})
    shown = {k: scores[k] for k in ("mmd", "coverage", "sample_to_nearest_reference",
                                    "mean_sample_leaves", "mean_reference_leaves", "distinct_structures",
                                    "samples_with_reference_structure", "distinct_part_trees",
                                    "samples_with_reference_part_tree")}
    print(format_table(f"gen: {len(samples)} samples against {len(references)} shapes of {args.split}", shown))
    return 0

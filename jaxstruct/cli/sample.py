"""``jaxstruct sample``, ``jaxstruct reconstruct`` and ``jaxstruct interpolate``: decode
hierarchies from a trained checkpoint into StructureNet JSON files (with sibling edges)."""

from __future__ import annotations

import os


def register(sub) -> None:
    from jaxstruct.train.config import LATENT_PRIORS

    p = sub.add_parser("sample", help="decode random latents into new hierarchies",
                       description="Decode random latents into hierarchies; writes DIR/object-0000.json ...")
    _checkpoint_argument(p)
    p.add_argument("--n", type=int, default=100, help="number of shapes (default 100, as eval_gen_box_vae_chair.sh)")
    p.add_argument("--seed", type=int, default=0, help="seed of the latents (default 0)")
    p.add_argument("--prior", choices=LATENT_PRIORS, default=None,
                   help="standard: z ~ N(0, I) (StructureNet's); fitted: the Gaussian fitted to the training "
                        "shapes' posteriors; aggregate: the mixture of those posteriors "
                        "(default: the run's sample.prior)")
    p.add_argument("--out", required=True, metavar="DIR", help="output directory")
    p.set_defaults(handler=run_sample)

    p = sub.add_parser("reconstruct", help="encode and decode hierarchy files",
                       description="Encode each file (posterior mean) and decode it; writes DIR/<name>.json.")
    _checkpoint_argument(p)
    p.add_argument("paths", nargs="+", metavar="PATH", help="StructureNet JSON files")
    p.add_argument("--out", required=True, metavar="DIR", help="output directory")
    p.set_defaults(handler=run_reconstruct)

    p = sub.add_parser("interpolate", help="decode points on the line between two encoded shapes",
                       description="Decode (1 - t) z_A + t z_B for STEPS values of t in [0, 1]; "
                                   "writes DIR/interp-00.json ...")
    _checkpoint_argument(p)
    p.add_argument("a", metavar="A", help="first shape (JSON)")
    p.add_argument("b", metavar="B", help="second shape (JSON)")
    p.add_argument("--steps", type=int, default=8, help="number of shapes including both ends (default 8)")
    p.add_argument("--out", required=True, metavar="DIR", help="output directory")
    p.set_defaults(handler=run_interpolate)


def _checkpoint_argument(parser) -> None:
    parser.add_argument("--checkpoint", required=True, metavar="RUN_DIR_or_CHECKPOINT",
                        help="a run directory (its newest checkpoint) or a checkpoints/step_N directory")
    parser.add_argument("--raw-params", action="store_true",
                        help="the trained parameters, not the run's parameter average (train.ema_decay)")


def load_model(path: str, average: bool = True):
    """The trained model (``jaxstruct.api.Model``; ``average``: its parameter average where the
    run keeps one), with checkpoint / config problems as UsageError."""
    from jaxstruct import api
    from jaxstruct.cli import UsageError
    from jaxstruct.train.checkpoint import CheckpointError
    from jaxstruct.train.config import ConfigError
    from jaxstruct.train.loop import TrainError

    try:
        return api.load_model(path, average=average)
    except (CheckpointError, ConfigError, TrainError) as e:
        raise UsageError(str(e)) from None


def load_shapes(paths: list[str]):
    from jaxstruct.cli import UsageError
    from jaxstruct.io import ShapeError, load_shape

    try:
        return [load_shape(p) for p in paths]
    except ShapeError as e:
        raise UsageError(str(e)) from None


def write_shapes(out_dir: str, names: list[str], trees) -> None:
    from jaxstruct.cli import UsageError
    from jaxstruct.io import save_shape

    try:
        os.makedirs(out_dir, exist_ok=True)
    except OSError as e:
        raise UsageError(f"--out {out_dir}: cannot create directory ({e.strerror or e})") from None
    for name, tree in zip(names, trees):
        save_shape(tree, os.path.join(out_dir, name))


def _tree_size(tree) -> str:
    from jaxstruct.shape import count_nodes, iter_leaves, iter_nodes

    edges = sum(len(n.edges) for _, n in iter_nodes(tree))
    return f"{count_nodes(tree)} nodes, {sum(1 for _ in iter_leaves(tree))} leaves, {edges} edges"


def run_sample(args) -> int:
    from jaxstruct.cli import UsageError

    if args.n < 1:
        raise UsageError(f"--n must be at least 1 (got {args.n})")
    from jaxstruct.train.inference import InferenceError

    model = load_model(args.checkpoint, average=not args.raw_params)
    prior = args.prior or model.config.sample.prior
    try:
        trees = model.sample(args.n, seed=args.seed, prior=prior)
    except InferenceError as e:
        raise UsageError(f"{args.checkpoint}: {e}") from None
    write_shapes(args.out, [f"object-{i:04d}.json" for i in range(len(trees))], trees)
    print(f"wrote {len(trees)} shapes to {args.out} (checkpoint step {model.step}, {prior} prior)")
    return 0


def unique_names(paths: list[str]) -> list[str]:
    """Output file names: each input's base name, ``-2``, ``-3`` … appended to repeats."""
    names, seen = [], {}
    for path in paths:
        stem = os.path.splitext(os.path.basename(path))[0]
        seen[stem] = seen.get(stem, 0) + 1
        names.append(f"{stem}.json" if seen[stem] == 1 else f"{stem}-{seen[stem]}.json")
    return names


def run_reconstruct(args) -> int:
    from jaxstruct.cli import UsageError
    from jaxstruct.train.inference import InferenceError

    shapes = load_shapes(args.paths)
    model = load_model(args.checkpoint, average=not args.raw_params)
    try:
        trees = model.reconstruct(shapes)
    except InferenceError as e:
        raise UsageError(str(e)) from None
    names = unique_names(args.paths)
    write_shapes(args.out, names, trees)
    for name, original, tree in zip(names, shapes, trees):
        print(f"{name}: {_tree_size(original)} -> {_tree_size(tree)}")
    return 0


def run_interpolate(args) -> int:
    from jaxstruct.cli import UsageError
    from jaxstruct.train.inference import InferenceError

    if args.steps < 2:
        raise UsageError(f"--steps must be at least 2 (got {args.steps})")
    shape_a, shape_b = load_shapes([args.a, args.b])
    model = load_model(args.checkpoint, average=not args.raw_params)
    try:
        trees = model.interpolate(shape_a, shape_b, args.steps)
    except InferenceError as e:
        raise UsageError(str(e)) from None
    names = [f"interp-{i:02d}.json" for i in range(len(trees))]
    write_shapes(args.out, names, trees)
    for name, tree in zip(names, trees):
        print(f"{name}: {_tree_size(tree)}")
    return 0

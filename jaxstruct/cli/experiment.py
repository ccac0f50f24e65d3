"""``jaxstruct experiment physics --config NAME --out DIR [section.key=value ...]``: the baseline
and the physics-trained model, same seed, data and epochs, scored side by side
(``jaxstruct.eval.physics_experiment``)."""

from __future__ import annotations

import sys


def register(sub) -> None:
    p = sub.add_parser("experiment", help="baseline vs physics-trained model (the paper's experiment)")
    kinds = p.add_subparsers(dest="experiment", required=True)
    e = kinds.add_parser("physics", help="train both models, sample, score, write DIR/report.md and report.json",
                         description="Trains DIR/baseline (physics off) and DIR/physics (physics on) from one config, "
                                     "samples the same latents from each (as many as the test shapes), scores them "
                                     "with MOI and Hover Penalty, reconstruction and generation metrics; writes "
                                     "DIR/report.md, DIR/report.json and their figures. A finished model is reused.")
    e.add_argument("--config", required=True, metavar="FILE", help="YAML config or a shipped name (quick_chair)")
    e.add_argument("--out", required=True, metavar="DIR", help="output directory")
    e.add_argument("--samples", type=int, default=None, help="samples a model (default: as many as the test shapes)")
    e.add_argument("--seed", type=int, default=0, help="seed of the sampled latents (default 0)")
    e.add_argument("--repair", action="store_true",
                   help="also repair each model's samples (jaxstruct repair) into DIR/MODEL/repaired/ and score them")
    e.add_argument("--no-progress", action="store_true", help="no progress bar")
    e.add_argument("overrides", nargs="*", metavar="section.key=value", help="config overrides for both models")
    e.set_defaults(handler=run)


def run(args) -> int:
    from jaxstruct.cli import UsageError
    from jaxstruct.cli.train import check_overrides, load_run_config, run_training
    from jaxstruct.eval.physics_experiment import MODELS, REPAIR_KEYS, REPORT_KEYS, run_experiment, text_table
    from jaxstruct.train.config import resolve_config_path
    from jaxstruct.train.input_pipeline import DataError
    from jaxstruct.train.loop import TrainingInterrupted

    check_overrides(args.overrides)
    if args.samples is not None and args.samples < 1:
        raise UsageError(f"--samples must be at least 1 (got {args.samples})")
    config = load_run_config(resolve_config_path(args.config), args.overrides, args.no_progress)
    try:
        report = run_experiment(config, args.out, n_samples=args.samples, seed=args.seed, train=run_training,
                                repair=args.repair)
    except TrainingInterrupted as e:
        print(f"jaxstruct experiment: {e}", file=sys.stderr)
        return 130
    except DataError as e:
        raise UsageError(str(e)) from None
    width = max(len(k) for k in REPORT_KEYS + REPAIR_KEYS)
    print("\n".join(text_table({name: report[name] for name in MODELS}, REPORT_KEYS, width)))
    if args.repair:
        print("repaired:")
        print("\n".join(text_table({name: report[name]["repaired"] for name in MODELS}, REPAIR_KEYS, width)))
    print(f"report: {args.out}/report.md")
    return 0

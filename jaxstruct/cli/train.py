"""``jaxstruct train [--config FILE] [--out RUN_DIR] [--resume] [--no-progress] [section.key=value ...]``."""

from __future__ import annotations

import os
import sys


def register(sub) -> None:
    parser = sub.add_parser(
        "train", help="train the box-hierarchy VAE",
        description="Train StructureNet's box VAE. The run directory gets config.yaml, metrics.csv, "
                    "checkpoints/ and summary.json; --resume continues a stopped run exactly.")
    parser.add_argument("--config", metavar="FILE",
                        help="YAML config (a bare name such as smoke also finds configs/NAME.yaml); "
                             "default: the embedded synthetic_chair config, or the run's config.yaml with --resume")
    parser.add_argument("--out", metavar="RUN_DIR", help="run directory (default: runs/CONFIG_NAME)")
    parser.add_argument("--resume", action="store_true", help="continue the run in RUN_DIR from its newest checkpoint")
    parser.add_argument("--no-progress", action="store_true", help="no progress bar")
    parser.add_argument("overrides", nargs="*", metavar="section.key=value",
                        help="config overrides, values parsed as YAML (e.g. train.lr=1e-4 data.n=500)")
    parser.set_defaults(handler=run)


def _choose_config(args):
    from jaxstruct.train.config import DEFAULT_CONFIG_NAME, resolve_config_path
    from jaxstruct.train.loop import CONFIG_FILE

    if args.config is not None:
        path = resolve_config_path(args.config)
        return path, os.path.splitext(os.path.basename(path))[0]
    if args.resume and args.out and os.path.isfile(os.path.join(args.out, CONFIG_FILE)):
        return os.path.join(args.out, CONFIG_FILE), None
    return None, DEFAULT_CONFIG_NAME


def run(args) -> int:
    from jaxstruct.cli import UsageError
    from jaxstruct.train.config import ConfigError, load_config

    for text in args.overrides:
        if "=" not in text:
            raise UsageError(f"'{text}' is not an override (expected section.key=value)")
    config_path, name = _choose_config(args)
    if args.resume and args.out is None:
        raise UsageError("--resume needs --out RUN_DIR")
    if args.no_progress:
        args.overrides = list(args.overrides) + ["train.progress=false"]
    try:
        config = load_config(config_path, args.overrides)
    except ConfigError as e:
        raise UsageError(str(e)) from None
    run_dir = args.out or os.path.join("runs", name)

    from jaxstruct.train.loop import TrainError, TrainingInterrupted, train

    try:
        summary = train(config, run_dir, resume=args.resume)
    except TrainError as e:
        raise UsageError(str(e)) from None
    except TrainingInterrupted as e:
        print(f"jaxstruct train: {e}", file=sys.stderr)
        return 130
    print(format_summary(summary))
    return 0


def format_summary(summary: dict) -> str:
    """A short human-readable table of a training summary."""
    lines = [f"run          {summary['run_dir']}",
             f"steps        {summary['steps']} ({summary['epochs_completed']} epochs of "
             f"{summary['batches_per_epoch']} batches; {summary['n_train']} train / {summary['n_val']} val shapes)",
             f"skipped      {summary['skipped_updates']} non-finite updates",
             f"wall time    {summary['wall_s']:.1f} s"]
    if summary.get("shapes_per_s"):
        lines.append(f"throughput   {summary['shapes_per_s']:.1f} shapes/s after compilation")
    for split in ("final_train", "final_val"):
        row = summary.get(split) or {}
        if row:
            terms = "  ".join(f"{k}={row[k]:.4g}" for k in ("total", "recon", "box", "kldiv") if k in row)
            lines.append(f"{split[6:]:<12} {terms}")
    lines.append(f"checkpoint   {summary['checkpoint']}")
    return "\n".join(lines)

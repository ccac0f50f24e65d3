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
                        help="YAML config (a bare name such as smoke finds ./configs/NAME.yaml, then the shipped config); "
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


def check_overrides(overrides: list[str]) -> None:
    from jaxstruct.cli import UsageError

    for text in overrides:
        if "=" not in text:
            raise UsageError(f"'{text}' is not an override (expected section.key=value)")


def load_run_config(config_path: str | None, overrides: list[str], no_progress: bool = False):
    """The config at ``config_path`` (None: the embedded default) with ``section.key=value``
    overrides; a malformed override or config is a ``UsageError`` (one line, exit 2)."""
    from jaxstruct.cli import UsageError
    from jaxstruct.train.config import ConfigError, load_config

    check_overrides(overrides)
    try:
        return load_config(config_path, list(overrides) + (["train.progress=false"] if no_progress else []))
    except ConfigError as e:
        raise UsageError(str(e)) from None


def warn_of_unset_keys(saved_config: str, overrides: list[str]) -> None:
    """One stderr line when the run's saved config predates keys that change training (and no
    override sets them): its resumed steps take those keys' defaults, which may not be what the
    run was trained with. Called after ``load_run_config`` has read the file and the overrides."""
    from jaxstruct.train.config import parse_override, unset_training_keys

    overridden = {parse_override(text)[0] for text in overrides}
    unset = [k for k in unset_training_keys(saved_config) if k not in overridden]
    if unset:
        print(f"jaxstruct train: warning: {saved_config} does not set {', '.join(unset)} (written before "
              f"{'they' if len(unset) > 1 else 'it'} existed): the resumed steps use the default"
              f"{'s' if len(unset) > 1 else ''}; pass {unset[0]}=VALUE to choose", file=sys.stderr)


def run_training(config, run_dir: str, resume: bool = False) -> dict:
    """``train`` with its user mistakes (``TrainError``) as a ``UsageError``."""
    from jaxstruct.cli import UsageError
    from jaxstruct.train.loop import TrainError, train

    try:
        return train(config, run_dir, resume=resume)
    except TrainError as e:
        raise UsageError(str(e)) from None


def run(args) -> int:
    from jaxstruct.cli import UsageError

    check_overrides(args.overrides)  # before the other checks, so a malformed override is what is reported
    config_path, name = _choose_config(args)
    if args.resume and args.out is None:
        raise UsageError("--resume needs --out RUN_DIR")
    config = load_run_config(config_path, args.overrides, args.no_progress)
    run_dir = args.out or os.path.join("runs", name)
    if args.resume and name is None:
        warn_of_unset_keys(config_path, args.overrides)

    from jaxstruct.train.loop import TrainingInterrupted

    try:
        summary = run_training(config, run_dir, resume=args.resume)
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

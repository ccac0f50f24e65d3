"""``jaxstruct data synth``: write a procedural chair dataset laid out like StructureNet's chair_hier/."""

from __future__ import annotations

import os


def register(sub) -> None:
    parser = sub.add_parser("data", help="datasets: procedural PartNet-style chairs")
    commands = parser.add_subparsers(dest="data_command", required=True)
    synth = commands.add_parser(
        "synth", help="write N procedural chairs (<id>.json) and train/val/test split lists into DIR")
    synth.add_argument("--n", type=int, required=True, metavar="N", help="number of chairs")
    synth.add_argument("--out", required=True, metavar="DIR", help="output directory (created if needed)")
    synth.add_argument("--seed", type=int, default=0, metavar="S", help="dataset seed (default 0)")
    synth.add_argument("--defects", default="", metavar="A,B",
                       help="comma-separated defects: hovering, short_leg, overhanging_back, tilted_legs")
    synth.add_argument("--n-parts", type=int, default=None, metavar="K",
                       help="aim for about K leaf parts per chair (4-64)")
    synth.set_defaults(handler=run_synth)


def parse_defects(text: str) -> tuple[str, ...]:
    """``"a, b"`` → ``("a", "b")``; raises UsageError for names not in synth.DEFECTS."""
    from jaxstruct.cli import UsageError
    from jaxstruct.data.synth import check_defects

    names = tuple(name.strip() for name in text.split(",") if name.strip())
    try:
        check_defects(names)
    except ValueError as e:
        raise UsageError(f"--defects: {e}") from None
    return names


def run_synth(args) -> int:
    from jaxstruct.cli import UsageError
    from jaxstruct.data import synth
    from jaxstruct.shape import iter_leaves

    defects = parse_defects(args.defects)
    if args.n < 1:
        raise UsageError(f"--n must be at least 1 (got {args.n})")
    if args.seed < 0:
        raise UsageError(f"--seed must be non-negative (got {args.seed})")
    lo, hi = synth.N_PARTS_RANGE
    if args.n_parts is not None and not lo <= args.n_parts <= hi:
        raise UsageError(f"--n-parts must be between {lo} and {hi} (got {args.n_parts})")
    if os.path.exists(args.out) and not os.path.isdir(args.out):
        raise UsageError(f"--out {args.out}: exists and is not a directory")

    leaf_counts: list[int] = []
    try:
        synth.generate_dataset(args.out, args.n, seed=args.seed, defects=defects, n_parts=args.n_parts,
                               on_shape=lambda _id, chair: leaf_counts.append(sum(1 for _ in iter_leaves(chair))))
    except OSError as e:
        raise UsageError(f"--out {args.out}: cannot write ({e.strerror or e})") from None
    counts = synth.split_counts(args.n, synth.DEFAULT_SPLITS)
    mean = sum(leaf_counts) / len(leaf_counts)
    print(f"wrote {args.n} chairs to {args.out} (mean {mean:.1f} leaf parts; "
          f"train/val/test {counts[0]}/{counts[1]}/{counts[2]})")
    return 0

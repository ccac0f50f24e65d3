"""``jaxstruct gallery SAMPLES_DIR... --out DIR``: a static page of every shape with its render,
MOI and Hover Penalty, sortable and filterable; two directories side by side."""

from __future__ import annotations

import sys


def register(sub) -> None:
    p = sub.add_parser("gallery", help="a static HTML page of the shapes in one or more directories")
    p.add_argument("dirs", nargs="+", metavar="SAMPLES_DIR", help="directories of StructureNet JSON files")
    p.add_argument("--out", required=True, metavar="DIR", help="output directory (index.html and its files)")
    p.add_argument("--titles", default=None, metavar="A,B", help="column titles (default: the directory names)")
    p.set_defaults(handler=run)


def run(args) -> int:
    from jaxstruct.cli import UsageError
    from jaxstruct.gallery import KINDS, write_gallery

    titles = None
    if args.titles is not None:
        titles = [t.strip() for t in args.titles.split(",")]
        if len(titles) != len(args.dirs):
            raise UsageError(f"--titles has {len(titles)} names for {len(args.dirs)} directories")
    try:
        result = write_gallery(args.dirs, args.out, titles)
    except ValueError as e:
        raise UsageError(str(e)) from None
    for line in result.errors:
        print(f"jaxstruct gallery: error: {line}", file=sys.stderr)
    for column, title in enumerate(titles or args.dirs):
        cards = [c for c in result.cards if c.column == column]
        counts = ", ".join(f"{sum(c.kind == k for c in cards)} {k}" for k in KINDS)
        print(f"{title}: {len(cards)} shapes ({counts})")
    print(f"wrote {result.page}")
    return 2 if result.errors else 0

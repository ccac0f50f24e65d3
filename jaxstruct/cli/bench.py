"""``jaxstruct bench moi|train``.

Each ``jaxstruct.bench.NAME`` module defines ``add_arguments(parser)`` and ``run(args) -> int``,
and imports JAX only inside ``run`` so that building the parser stays fast.
"""

from __future__ import annotations

import importlib

_BENCHES = {"moi": "batched MOI + gradient vs the seed paper's scipy solver",
            "train": "jitted StructureNet train step: cold and warm compile time, steps/s, shapes/s"}


def register(sub) -> None:
    parser = sub.add_parser("bench", help="speed benchmarks with in-run baselines")
    benches = parser.add_subparsers(dest="bench", required=True)
    for name, help_text in _BENCHES.items():
        p = benches.add_parser(name, help=help_text)
        p.add_argument("--json", action="store_true", help="print one JSON object")
        module = importlib.import_module(f"jaxstruct.bench.{name}")
        module.add_arguments(p)
        p.set_defaults(handler=module.run)

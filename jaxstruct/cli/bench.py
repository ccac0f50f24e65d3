"""``jaxstruct bench moi|train``."""

from __future__ import annotations

import importlib

_BENCHES = {"moi": "batched MOI + gradient vs the seed paper's scipy solver",
            "train": "jitted StructureNet train step: compile time, steps/s, shapes/s"}


def register(sub) -> None:
    parser = sub.add_parser("bench", help="speed benchmarks with in-run baselines")
    benches = parser.add_subparsers(dest="bench", required=True)
    for name, help_text in _BENCHES.items():
        p = benches.add_parser(name, help=help_text)
        p.add_argument("--json", action="store_true", help="print one JSON object")
        p.set_defaults(handler=lambda args, name=name: _run(name, args), bench_name=name)
        # Each benchmark module adds its own options lazily (it may import JAX).
        p.set_defaults(_bench_parser=p)


def _run(name: str, args) -> int:
    module = importlib.import_module(f"jaxstruct.bench.{name}")
    return module.run(args)

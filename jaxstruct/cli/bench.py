"""``jaxstruct bench moi|train``.

Each ``jaxstruct.bench.NAME`` module defines ``add_arguments(parser)`` and ``run(args) -> int``,
and imports JAX only inside ``run`` so that building the parser stays fast.
"""

from __future__ import annotations

import importlib

_BENCHES = {"moi": "batched MOI, with and without its gradient, vs the seed paper's scipy solver (in-run)",
            "train": "jitted StructureNet train step: cold and warm compile time, steps/s, shapes/s "
                     "(vs a recorded PyTorch figure)"}


def register(sub) -> None:
    parser = sub.add_parser("bench", help="speed benchmarks against baselines (moi: measured in-run; "
                                          "train: a recorded PyTorch figure)")
    benches = parser.add_subparsers(dest="bench", required=True)
    for name, help_text in _BENCHES.items():
        p = benches.add_parser(name, help=help_text)
        p.add_argument("--json", action="store_true", help="print one JSON object")
        module = importlib.import_module(f"jaxstruct.bench.{name}")
        module.add_arguments(p)
        p.set_defaults(handler=module.run)

"""Benchmarks (``jaxstruct bench NAME``): each module has ``add_arguments(parser)`` and ``run(args)``.

Each prints ratios against a baseline. ``bench moi`` measures its baseline, the seed paper's scipy
solver, in the same run on the same force systems. ``bench train``'s PyTorch baseline is a
recorded figure (StructureNet's ``train_box.py`` measured once on this machine,
``bench.train.PYTORCH_SHAPES_PER_S``), not re-measured; its ``--physics`` overhead compares two
steps timed in the same run.
"""

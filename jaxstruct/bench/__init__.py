"""Benchmarks (``jaxstruct bench NAME``): each module has ``add_arguments(parser)`` and ``run(args)``.

Every benchmark measures its baseline in the same run and prints ratios against it.
"""

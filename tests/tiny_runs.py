"""Settings of the tests' training runs, and the one tiny physics experiment they share."""

from __future__ import annotations

import contextlib
import dataclasses
import fcntl
import os

REPO = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
SMOKE = os.path.join(REPO, "configs", "smoke.yaml")

# A training run small enough for tests: tiny chairs, a tiny model, 2 epochs of 4 batches.
TINY = ["data.n=48", "data.n_parts=5", "data.bucket_sizes=[16]",
        "model.feature_size=8", "model.hidden_size=8", "model.decode_max_nodes=16", "model.decode_level_width=4",
        "train.epochs=2", "train.batch_size=8", "train.checkpoint_every=3", "train.log_every=2",
        "train.progress=false", "train.tensorboard=false"]


def tiny_config(data_cache: str):
    from jaxstruct.train.config import load_config

    return load_config(SMOKE, TINY + [f"data.dir={data_cache}"])


def compile_bound_xla_flags(extra: str = "") -> str:
    """XLA_FLAGS for the child processes that compile much and run little (notebook kernels,
    the forced two-device process), the flags ``jax_disable_most_optimizations`` sets
    (``xla_optimisations_off``): LLVM at optimisation level 0 compiles a tiny model's training
    step in 41 s instead of 72 s on 2 CPU cores. Not for the test processes: their training
    loops (the overfit fixture's 1000 steps, the demo) run 3-6x slower at level 0 (measured: the
    demo 277 -> 851 s)."""
    off = "--xla_backend_optimization_level=0 --xla_llvm_disable_expensive_passes=true"
    return " ".join(filter(None, [os.environ.get("XLA_FLAGS", ""), off, extra]))


@contextlib.contextmanager
def xla_optimisations_off():
    """JAX's ``jax_disable_most_optimizations`` for the programs compiled inside: the in-process
    counterpart of ``compile_bound_xla_flags``, for the test files that compile much and run
    little (``COMPILE_BOUND = True`` in the module; tests/conftest.py). Measured on the physics
    loss's gradient of a tiny network: compiled in 28 s instead of 44 s, run in 0.48 s instead of
    0.07 s. The persistent cache keys on it, so such programs are not shared with the others.

    The flag is read when a program compiles and is not in the jit cache's key, so the programs
    compiled inside are dropped from memory on the way out: otherwise the library's jitted
    functions would go on running them in the later tests of the process (measured: the
    gallery's MOI, compiled during test_train.py, 1e-15 off the same MOI compiled with the
    optimisations on)."""
    import jax

    before = jax.config.read("jax_disable_most_optimizations")
    jax.config.update("jax_disable_most_optimizations", True)
    try:
        yield
    finally:
        jax.config.update("jax_disable_most_optimizations", before)
        jax.clear_caches()


FORK_STEP = 3  # TINY's checkpoint_every


def shared_experiment(root) -> tuple[str, object, dict]:
    """``(out_dir, config, report)`` of the tiny physics experiment (one epoch a model) under
    ``root``, run once for every test process that asks (a file lock: xdist workers share it)."""
    import json

    from jaxstruct.eval.physics_experiment import run_experiment

    out = os.path.join(root, "tiny_experiment")
    config = tiny_config(os.path.join(root, "tiny_experiment_data"))
    # the physics model forks from the baseline's step-3 checkpoint (``physics.start_step``)
    config = dataclasses.replace(config, train=dataclasses.replace(config.train, epochs=1),
                                 physics=dataclasses.replace(config.physics, start_step=FORK_STEP))
    with open(os.path.join(root, "tiny_experiment.lock"), "w") as lock:
        fcntl.flock(lock, fcntl.LOCK_EX)
        report_path = os.path.join(out, "report.json")
        if not os.path.isfile(report_path):
            with xla_optimisations_off():  # a few steps a model: the compiles are the cost
                run_experiment(config, out)
        with open(report_path, encoding="utf-8") as f:
            report = json.load(f)
    return out, config, report


def metrics_rows(run_dir: str, drop=("wall_s",)) -> list[dict]:
    """A run's metrics.csv rows (dicts of strings), without the ``drop`` columns."""
    import csv

    with open(os.path.join(run_dir, "metrics.csv"), newline="") as f:
        return [{k: v for k, v in row.items() if k not in drop} for row in csv.DictReader(f)]

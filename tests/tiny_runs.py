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


def compile_bound_env(xla_flags: str = "") -> dict[str, str]:
    """The environment variables to set for a child process that compiles much and runs little
    (notebook kernels, the forced two-device process): ``jax_disable_most_optimizations`` on, as
    ``xla_optimisations_off`` does in process (LLVM at optimisation level 0: a tiny model's
    training step compiles in 41 s instead of 72 s on 2 CPU cores), float64 on from the start
    as in the test processes (conftest), and ``xla_flags`` added to ``XLA_FLAGS``. Set as JAX's
    own options rather than the XLA flags they stand for, so that the persistent cache's key is
    the in-process tests' (XLA_FLAGS are in it, and float64 changes the programs): notebook 02
    loads the training steps the tiny experiment compiled. Not for the test processes
    themselves: their training loops (the overfit fixture's 1000 steps, the demo) run 3-6x slower
    at level 0 (measured: the demo 277 -> 851 s)."""
    flags = " ".join(filter(None, [os.environ.get("XLA_FLAGS", ""), xla_flags]))
    return {"JAX_DISABLE_MOST_OPTIMIZATIONS": "true", "JAX_ENABLE_X64": "true", "XLA_FLAGS": flags}


@contextlib.contextmanager
def xla_optimisations_off():
    """JAX's ``jax_disable_most_optimizations`` for the programs compiled inside: the in-process
    counterpart of ``compile_bound_env``, for the test files that compile much and run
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
FORK_CLIP = 1.0


def shared_experiment(root) -> tuple[str, object, dict, dict]:
    """``(out_dir, config, report, steps)`` of the tiny physics experiment (one epoch a model)
    under ``root``, run once for every test process that asks (a file lock: xdist workers share
    it); ``steps``: ``step_before_the_fork`` of its two train steps."""
    import json

    from jaxstruct.eval.physics_experiment import run_experiment

    out = os.path.join(root, "tiny_experiment")
    steps_path = os.path.join(root, "tiny_experiment_steps.json")
    config = tiny_config(os.path.join(root, "tiny_experiment_data"))
    # the physics model forks from the baseline's step-3 checkpoint (``physics.start_step``); its
    # gradient clip, below the untrained network's gradient norm, is on from there only
    config = dataclasses.replace(config, train=dataclasses.replace(config.train, epochs=1),
                                 physics=dataclasses.replace(config.physics, start_step=FORK_STEP,
                                                             clip_grad_norm=FORK_CLIP))
    with open(os.path.join(root, "tiny_experiment.lock"), "w") as lock:
        fcntl.flock(lock, fcntl.LOCK_EX)
        report_path = os.path.join(out, "report.json")
        if not os.path.isfile(report_path):
            with xla_optimisations_off():  # a few steps a model: the compiles are the cost
                run_experiment(config, out)
                steps = step_before_the_fork(config, os.path.join(root, "tiny_experiment_steps"))
            with open(steps_path, "w", encoding="utf-8") as f:
                json.dump(steps, f)
        with open(report_path, encoding="utf-8") as f:
            report = json.load(f)
        with open(steps_path, encoding="utf-8") as f:
            steps = json.load(f)
    return out, config, report, steps


def step_before_the_fork(config, run_dir: str) -> dict:
    """The physics model's train step and the baseline's, each from the same state (after one
    baseline step) on the first training batch, as the training loop sets them up for
    ``config``'s two models (``loop.step_functions`` keeps the experiment's compiled steps, so
    nothing compiles again while they are in memory). Before ``physics.start_step`` the physics weight is zero and the
    update must be the baseline's, which is what lets the experiment fork the physics model from
    the baseline's checkpoint there, its gradient clip included. ``{"step", "physics",
    "physics_left_out", "grad_norm", "largest_difference"}``: the physics step's metrics, the
    baseline step's gradient norm and the largest difference between the two updated parameter
    vectors."""
    import jax
    import numpy as np

    from jaxstruct.eval.physics_experiment import model_configs
    from jaxstruct.train import input_pipeline as pipeline
    from jaxstruct.train import loop, sharding

    configs = model_configs(config)
    physics, baseline = (loop._setup(configs[name], run_dir) for name in ("physics", "baseline"))
    batch_size = config.train.batch_size
    first = pipeline.fixed_batches(physics.train.buckets, batch_size)[0]
    batch = sharding.shard_batch(pipeline.assemble_batch(physics.train, first, batch_size), physics.mesh)
    # one baseline step first: with Adam's moments still empty a gradient scaled by the clip
    # would make nearly the same first update
    state, _ = baseline.train_step(sharding.replicate(physics.initial_state, physics.mesh), batch)
    held, metrics = physics.train_step(state, batch)
    plain, plain_metrics = baseline.train_step(state, batch)

    def flat(params):
        return np.concatenate([np.ravel(x) for x in jax.tree.leaves(params)])

    return {"step": int(state.step), "physics": float(metrics["physics"]),
            "physics_left_out": float(metrics["physics_left_out"]), "grad_norm": float(plain_metrics["grad_norm"]),
            "largest_difference": float(np.max(np.abs(flat(held.params) - flat(plain.params))))}


def metrics_rows(run_dir: str, drop=("wall_s",)) -> list[dict]:
    """A run's metrics.csv rows (dicts of strings), without the ``drop`` columns."""
    import csv

    with open(os.path.join(run_dir, "metrics.csv"), newline="") as f:
        return [{k: v for k, v in row.items() if k not in drop} for row in csv.DictReader(f)]

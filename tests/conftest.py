"""Shared test set-up: float64 JAX (as the CLI uses) and small analytic shapes."""

import os

os.environ.setdefault("XLA_FLAGS", "--xla_cpu_multi_thread_eigen=false intra_op_parallelism_threads=1")

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")  # threaded BLAS thrashes on 2 shared cores

# Commands run by the tests leave the user's persistent compilation cache alone (and the test
# process's JAX config as it was); tests/test_compile_cache.py turns it on where it tests it.
os.environ.setdefault("JAXSTRUCT_NO_COMPILE_CACHE", "1")

import jax  # noqa: E402

jax.config.update("jax_enable_x64", True)

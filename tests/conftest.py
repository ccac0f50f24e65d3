"""Shared test set-up: float64 JAX (as the CLI uses) and small analytic shapes.

No eager JAX in tests: a test or fixture jits its JAX arithmetic as one program (``jax.jit`` of
the value, its gradient and whatever else it checks), or does it in numpy. Eagerly, each
operation compiles a program of its own for each new shape: before stop 39 the suite compiled
5153 such one-operation programs, 186 s of its 887 s of XLA compiling, 659 of them in one
fixture and its test. ``jax.eval_shape`` checks shapes without compiling anything."""

import os

# (XLA reads the flags up to the first token without "--": append only "--" flags here.)
os.environ.setdefault("XLA_FLAGS", "--xla_cpu_multi_thread_eigen=false")

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")  # threaded BLAS thrashes on 2 shared cores

# One persistent compilation cache for the whole session, in a temporary directory (never the
# user's) that the xdist workers and every child process (CLI runs, notebook kernels) inherit:
# a program compiled by one test is loaded, not compiled again, by the next test, worker or
# process that builds the same one (most tests jit fresh closures of the same functions).
# tests/test_compile_cache.py points its own checks at directories of their own.
if not os.environ.get("JAXSTRUCT_TEST_CACHE_DIR"):
    import atexit
    import shutil
    import tempfile

    os.environ["JAXSTRUCT_TEST_CACHE_DIR"] = tempfile.mkdtemp(prefix="jaxstruct-test-cache-")
    atexit.register(shutil.rmtree, os.environ["JAXSTRUCT_TEST_CACHE_DIR"], True)
os.environ["JAXSTRUCT_CACHE_DIR"] = os.environ["JAXSTRUCT_TEST_CACHE_DIR"]
os.environ.pop("JAXSTRUCT_NO_COMPILE_CACHE", None)

import jax  # noqa: E402
import pytest  # noqa: E402

jax.config.update("jax_enable_x64", True)

from jaxstruct.compile_cache import enable_compile_cache  # noqa: E402

enable_compile_cache()


@pytest.fixture(scope="session")
def tiny_experiment(tmp_path_factory):
    """The tiny physics experiment (``tiny_runs.shared_experiment``), in this session's temporary
    directory: under xdist the one the workers' directories share."""
    from tiny_runs import shared_experiment

    base = tmp_path_factory.getbasetemp()
    return shared_experiment(str(base.parent if os.environ.get("PYTEST_XDIST_WORKER") else base))


# Longest first (the xdist workers take whole files, ``--dist loadfile``): the files whose
# tests compile or train the most start at once, instead of one of them starting last. The
# Makefile passes ``--no-loadscope-reorder``: xdist otherwise queues the files by their number of
# tests, which put the two-test files (the two-device step, the demo) last (measured: a clean
# clone's ``make test`` ended with both, 1141 s). test_train.py comes before the notebooks: it
# runs the tiny experiment (its reference run loads the experiment's compiled steps), which
# notebook 03 then only reads.
HEAVY_FIRST = ("test_physics_train_steps.py", "test_demo.py", "test_train.py", "test_physics_training.py",
               "test_notebooks.py", "test_model.py", "test_physics.py")


@pytest.fixture(autouse=True, scope="module")
def _compile_bound_module(request):
    """XLA's optimisations off while a ``COMPILE_BOUND = True`` module runs (its fixtures too):
    its tests compile many programs and run each a few times (``tiny_runs.xla_optimisations_off``).
    Its compiled programs are dropped from memory when it ends."""
    if not getattr(request.module, "COMPILE_BOUND", False):
        yield
        return
    from tiny_runs import xla_optimisations_off

    with xla_optimisations_off():
        yield


def pytest_collection_modifyitems(items):
    def rank(item):
        name = os.path.basename(str(item.fspath))
        return HEAVY_FIRST.index(name) if name in HEAVY_FIRST else len(HEAVY_FIRST)

    items.sort(key=rank)  # stable: the order inside a file is kept

"""JAX's persistent compilation cache for the ``jaxstruct`` commands.

Compiling is most of a short run: ``jaxstruct moi`` on one shape spends most of its seconds
compiling the physics solver, and a small ``train`` / ``sample`` / ``eval`` run compiles the
encoder, decoder and train step before doing any work. With the persistent cache on, XLA writes
every compiled executable to a directory and a later process with the same program, shapes,
JAX version and device loads it instead of compiling again, so the second run of a command
starts at once.

Where the cache lives: ``$JAXSTRUCT_CACHE_DIR`` if set, else ``$XDG_CACHE_HOME/jaxstruct/jax``,
else ``~/.cache/jaxstruct/jax``. It is off when ``JAXSTRUCT_NO_COMPILE_CACHE`` is set (to
anything but ``""``, ``0``, ``false`` or ``no``) or a command is given ``--no-compile-cache``.
The cache is trusted code: do not point it at a directory others can write to.
"""

from __future__ import annotations

import contextlib
import os
from collections.abc import Iterator

from jaxstruct.machine import env_flag

ENV_DIR = "JAXSTRUCT_CACHE_DIR"
ENV_OFF = "JAXSTRUCT_NO_COMPILE_CACHE"

# Every compile is written, however quick or small: the small ones add up over a short run, and
# JAX's defaults (1 s) would skip most of them.
MIN_COMPILE_TIME_S = 0.0
MIN_ENTRY_SIZE_BYTES = 0

_OPTIONS = ("jax_compilation_cache_dir", "jax_persistent_cache_min_compile_time_secs",
            "jax_persistent_cache_min_entry_size_bytes")


def default_cache_dir() -> str:
    """``$JAXSTRUCT_CACHE_DIR``, else ``$XDG_CACHE_HOME/jaxstruct/jax``, else ``~/.cache/jaxstruct/jax``."""
    if os.environ.get(ENV_DIR):
        return os.path.expanduser(os.environ[ENV_DIR])
    base = os.environ.get("XDG_CACHE_HOME") or os.path.join(os.path.expanduser("~"), ".cache")
    return os.path.join(base, "jaxstruct", "jax")


def disabled_by_env() -> bool:
    """Whether ``JAXSTRUCT_NO_COMPILE_CACHE`` turns the cache off."""
    return env_flag(ENV_OFF)


def _set(values: tuple) -> None:
    import jax
    from jax.experimental.compilation_cache import compilation_cache

    for name, value in zip(_OPTIONS, values):
        jax.config.update(name, value)
    # JAX opens its cache once, at the first compile; forget it so the next compile uses the
    # directory set here.
    compilation_cache.reset_cache()


def enable_compile_cache(path: str | None = None) -> str | None:
    """Turn on JAX's persistent compilation cache in ``path`` (default: :func:`default_cache_dir`)
    for the rest of the process and return that directory, or turn it off and return None when
    ``JAXSTRUCT_NO_COMPILE_CACHE`` is set. Call it before the first jit compile that should be
    cached (compiles before it are neither saved nor looked up)."""
    if disabled_by_env():
        disable_compile_cache()
        return None
    path = os.path.abspath(path or default_cache_dir())
    os.makedirs(path, exist_ok=True)
    _set((path, MIN_COMPILE_TIME_S, MIN_ENTRY_SIZE_BYTES))
    return path


def disable_compile_cache() -> None:
    """Turn the persistent cache off (what ``--no-compile-cache`` does)."""
    import jax

    if jax.config.jax_compilation_cache_dir is not None:
        _set((None, jax.config.jax_persistent_cache_min_compile_time_secs,
              jax.config.jax_persistent_cache_min_entry_size_bytes))


@contextlib.contextmanager
def compile_cache_at(path: str) -> Iterator[str]:
    """The persistent cache in ``path`` inside the block (whatever the environment says), and
    the earlier cache settings back after it. For measuring cold and warm compiles."""
    import jax

    before = tuple(getattr(jax.config, name) for name in _OPTIONS)
    os.makedirs(path, exist_ok=True)
    _set((os.path.abspath(path), MIN_COMPILE_TIME_S, MIN_ENTRY_SIZE_BYTES))
    try:
        yield os.path.abspath(path)
    finally:
        _set(before)

"""The machine: what a run's numbers depend on beyond its config and seed, and how the process
asks it for memory.

A training is chaotic in its float rounding (README, "Is it StructureNet?"), and XLA compiles
different CPU code for different vector extensions, so one command can train to different models
on two machines with the same packages. ``train`` writes ``describe()`` into ``summary.json``
(``machine``) and the benchmarks into their JSON, so a rerun that differs can be told from a bug.

XLA's CPU runtime allocates each execution's temporaries as one block (445 MB for the quick
chairs' train step) with ``posix_memalign`` from a worker thread. glibc serves a block that large
with a fresh ``mmap`` and unmaps it when it is freed, so every step faults its whole buffer in
again, page by page: on 2 cores that was a third of a training's CPU time, in the kernel.
:func:`keep_large_blocks` (called when ``jaxstruct`` is imported) has glibc keep such blocks for
the next step instead; the numbers computed are the same to the bit. The trainings measured gain
1.3-1.85x; ``jaxstruct bench train``'s step, repeated on one batch, loses 1.14-1.22x to the one
arena (README, "Commands": figures, and ``bench train --malloc`` to measure both).
"""

from __future__ import annotations

import ctypes
import os
import platform
import sys

ENV_NO_MALLOC_TUNING = "JAXSTRUCT_NO_MALLOC_TUNING"

# glibc's mallopt parameters (malloc.h)
_M_TRIM_THRESHOLD, _M_MMAP_MAX, _M_ARENA_MAX = -1, -4, -8
# Every thread in the main heap (a worker thread's own arena is made of 64 MB heaps, so its large
# blocks are mmap-ed whatever the settings), no block mmap-ed, and free memory at the heap's top
# handed back to the system only beyond 2 GiB.
_KEEP_LARGE_BLOCKS = ((_M_ARENA_MAX, 1), (_M_MMAP_MAX, 0), (_M_TRIM_THRESHOLD, 2**31 - 1))

_malloc_tuned = False


def env_flag(name: str) -> bool:
    """Whether the environment variable ``name`` is set to anything but ``""``, ``0``, ``false``
    or ``no``."""
    return os.environ.get(name, "").strip().lower() not in ("", "0", "false", "no")


def runs_on_glibc() -> bool:
    """Whether this process's C library is glibc."""
    try:
        return sys.platform.startswith("linux") and (os.confstr("CS_GNU_LIBC_VERSION") or "").startswith("glibc")
    except (ValueError, OSError):
        return False


def keep_large_blocks() -> bool:
    """Tell glibc's malloc to keep freed large blocks for reuse instead of unmapping them (the
    module's docstring says why), and return whether it was done: not off Linux or glibc, and not
    under ``JAXSTRUCT_NO_MALLOC_TUNING=1``. It acts on the whole process and cannot be undone;
    call it before JAX starts its threads (``import jaxstruct`` does). The cost: memory a process
    has freed stays in its heap, up to 2 GiB, for its next allocations."""
    global _malloc_tuned
    if _malloc_tuned or env_flag(ENV_NO_MALLOC_TUNING) or not runs_on_glibc():
        return _malloc_tuned
    try:
        mallopt = ctypes.CDLL(None).mallopt
    except (OSError, AttributeError):
        return False
    mallopt.argtypes, mallopt.restype = (ctypes.c_int, ctypes.c_int), ctypes.c_int
    _malloc_tuned = all(mallopt(param, value) == 1 for param, value in _KEEP_LARGE_BLOCKS)
    return _malloc_tuned


# the x86 vector extensions XLA's CPU backend chooses code by (a subset of /proc/cpuinfo's flags)
VECTOR_FLAGS = ("sse4_2", "avx", "avx2", "fma", "avx512f", "avx512bw", "avx512vl", "avx512_bf16",
                "avx512_fp16", "amx_bf16")


def cpu_description(cpuinfo: str) -> dict:
    """``{"cpu", "cpu_family", "cpu_model", "cpu_vector"}`` from the text of ``/proc/cpuinfo``
    (its first processor's block; family and model are the numbers that tell, say, two AMD EPYCs
    apart where the name does not)."""
    fields: dict[str, str] = {}
    for line in cpuinfo.split("\n\n", 1)[0].splitlines():
        key, sep, value = line.partition(":")
        if sep:
            fields.setdefault(key.strip(), value.strip())
    flags = set(fields.get("flags", "").split())
    return {"cpu": fields.get("model name") or platform.processor() or platform.machine(),
            "cpu_family": fields.get("cpu family"), "cpu_model": fields.get("model"),
            "cpu_vector": [f for f in VECTOR_FLAGS if f in flags]}


def describe() -> dict:
    """The JAX and jaxlib versions, the default device, the CPU (``cpu_description``) and whether
    :func:`keep_large_blocks` is in force, as plain JSON values."""
    from importlib.metadata import PackageNotFoundError, version

    import jax

    try:
        jaxlib = version("jaxlib")  # the distribution's metadata: jaxlib is jax's, not ours to import
    except PackageNotFoundError:
        jaxlib = None
    device = jax.devices()[0]
    try:
        with open("/proc/cpuinfo", encoding="utf-8") as f:
            cpu = cpu_description(f.read())
    except OSError:
        cpu = cpu_description("")
    return {"jax": jax.__version__, "jaxlib": jaxlib, "python": platform.python_version(),
            "device": f"{device.platform}:{getattr(device, 'device_kind', '')}",
            "device_count": jax.device_count(), "cpu_count": os.cpu_count(), **cpu,
            "malloc_keeps_large_blocks": _malloc_tuned}

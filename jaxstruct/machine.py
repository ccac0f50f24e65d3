"""What a run's numbers depend on beyond its config and seed: the machine.

A training is chaotic in its float rounding (README, "Is it StructureNet?"), and XLA compiles
different CPU code for different vector extensions, so one command can train to different models
on two machines with the same packages. ``train`` writes ``describe()`` into ``summary.json``
(``machine``) and the benchmarks into their JSON, so a rerun that differs can be told from a bug.
"""

from __future__ import annotations

import os
import platform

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
    """The JAX and jaxlib versions, the default device and the CPU (``cpu_description``), as plain
    JSON values."""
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
            "device_count": jax.device_count(), "cpu_count": os.cpu_count(), **cpu}

"""The machine module: the CPU a run is described by, and glibc told to keep XLA's large buffers."""

from __future__ import annotations

import json
import os
import subprocess
import sys

import pytest

from jaxstruct.machine import ENV_NO_MALLOC_TUNING, cpu_description, runs_on_glibc

REPO = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))


def test_cpu_description_reads_the_first_processor_of_cpuinfo():
    block = ("processor\t: {n}\nvendor_id\t: AuthenticAMD\ncpu family\t: 26\nmodel\t\t: 2\n"
             "model name\t: AMD EPYC\nflags\t\t: fpu sse4_2 avx avx2 fma avx512f avx512bw\n")
    got = cpu_description(block.format(n=0) + "\n" + block.format(n=1).replace("26", "25"))
    assert got == {"cpu": "AMD EPYC", "cpu_family": "26", "cpu_model": "2",
                   "cpu_vector": ["sse4_2", "avx", "avx2", "fma", "avx512f", "avx512bw"]}
    assert cpu_description("")["cpu_vector"] == [] and cpu_description("")["cpu_family"] is None


# A jitted function whose temporaries XLA allocates as one 192 MB block (three 4096 x 4096 float32
# arrays), called 8 times; prints the minor page faults of each call and whether the tuning is on.
_FAULTS_PER_CALL = """
import json, resource
import jaxstruct
from jaxstruct.machine import describe
import jax, jax.numpy as jnp

@jax.jit
def f(x):
    y = jnp.sin(jnp.outer(x, x))
    return jnp.cumsum(y, axis=0)[::512].sum() + jnp.cumsum(y, axis=1)[:, ::512].sum()

x = jnp.linspace(0.0, 1.0, 4096)
faults = []
for _ in range(8):
    before = resource.getrusage(resource.RUSAGE_SELF).ru_minflt
    f(x).block_until_ready()
    faults.append(resource.getrusage(resource.RUSAGE_SELF).ru_minflt - before)
print(json.dumps({"faults": faults, "tuned": describe()["malloc_keeps_large_blocks"]}))
"""

BLOCK_PAGES = 3 * 4096 * 4096 * 4 // 4096


def _faults_per_call(tuning_off: bool) -> dict:
    env = {k: v for k, v in os.environ.items() if k != ENV_NO_MALLOC_TUNING}
    if tuning_off:
        env[ENV_NO_MALLOC_TUNING] = "1"
    proc = subprocess.run([sys.executable, "-c", _FAULTS_PER_CALL], env=env, cwd=REPO,
                          capture_output=True, text=True, timeout=300, check=True)
    return json.loads(proc.stdout.strip().splitlines()[-1])


@pytest.mark.skipif(not runs_on_glibc(), reason="the tuning is glibc's")
def test_importing_jaxstruct_keeps_the_large_buffer_of_a_repeated_call():
    # Without the tuning glibc maps the block afresh each call, so every call faults in each of
    # its pages; with it the block is reused and some call after the first two faults in none of
    # them (a free that lands after the next call's allocation can cost one more block first).
    tuned, untuned = _faults_per_call(tuning_off=False), _faults_per_call(tuning_off=True)
    assert tuned["tuned"] is True and untuned["tuned"] is False
    assert min(untuned["faults"][1:]) >= BLOCK_PAGES
    assert min(tuned["faults"][2:]) < BLOCK_PAGES // 100


def test_bench_malloc_runs_the_bench_without_then_with_the_tuning(monkeypatch):
    # the two child processes stood in for: each reports a step time by whether the variable
    # that turns the tuning off reached it
    import jaxstruct.bench.train as bench

    calls = []

    def fake_run(command, env, capture_output, text):
        off = env.get(ENV_NO_MALLOC_TUNING) == "1"
        calls.append((command[-5:], off))
        report = {"step_s": 0.5 if off else 0.4, "machine": {"malloc_keeps_large_blocks": not off}}
        return subprocess.CompletedProcess(command, 0, stdout="compiling\n" + json.dumps(report) + "\n", stderr="")

    monkeypatch.setenv(ENV_NO_MALLOC_TUNING, "1")  # the parent's setting does not leak into the 'with' child
    monkeypatch.setattr(subprocess, "run", fake_run)
    args = type("Args", (), dict(steps=3, batch_size=4, feature_size=8, distinct=2, seed=5))()
    got = bench.compare_malloc(bench._bench_args(args))
    assert [off for _, off in calls] == [True, False]
    assert calls[0][0] == ["--steps=3", "--batch-size=4", "--feature-size=8", "--distinct=2", "--seed=5"]
    assert got["runs"]["without"]["malloc_keeps_large_blocks"] is False
    assert got["runs"]["with"]["malloc_keeps_large_blocks"] is True
    assert got["speedup"] == pytest.approx(0.5 / 0.4, rel=1e-12)

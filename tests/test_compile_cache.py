"""The persistent compilation cache: a second process compiles nothing, and it can be turned off."""

from __future__ import annotations

import json
import os
import subprocess
import sys

import jax
import pytest
from jax.experimental.compilation_cache import compilation_cache as jax_cache

from jaxstruct import compile_cache as cc
from jaxstruct.cli import build_parser, main

REPO = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
EXAMPLE = os.path.join(REPO, "tests", "data", "partnet_chair_example.json")

# Counts JAX's persistent-cache events in the child process, runs CODE, then prints the counts
# as the last line of stderr.
_CHILD = """
import json, sys
from jax import monitoring
counts = {"requests": 0, "hits": 0, "misses": 0}
names = {"/jax/compilation_cache/compile_requests_use_cache": "requests",
         "/jax/compilation_cache/cache_hits": "hits", "/jax/compilation_cache/cache_misses": "misses"}
def listen(event, **kwargs):
    if event in names:
        counts[names[event]] += 1
monitoring.register_event_listener(listen)
try:
    CODE
finally:
    print(json.dumps(counts), file=sys.stderr)
"""

_JIT_SMALL_FUNCTION = """
import jax, jax.numpy as jnp
from jaxstruct.compile_cache import enable_compile_cache
print(enable_compile_cache())
jax.block_until_ready(jax.jit(lambda a: jnp.sin(a) @ a.T + 1.0)(jnp.arange(9.0).reshape(3, 3)))
"""

_CLI_MOI = f"""
from jaxstruct.cli import main
assert main(["moi", {EXAMPLE!r}, "--json"]) == 0
"""


_API_PHYSICS = f"""
import jaxstruct as js
js.physics([{EXAMPLE!r}], grad=True)
"""


def _run_child(code: str, cache_dir) -> tuple[str, dict]:
    env = dict(os.environ, JAXSTRUCT_CACHE_DIR=str(cache_dir))
    env.pop(cc.ENV_OFF, None)
    body = "\n".join("    " + line for line in code.strip().splitlines())
    script = _CHILD.replace("    CODE", body)
    proc = subprocess.run([sys.executable, "-c", script], env=env, cwd=REPO, capture_output=True, text=True,
                          timeout=240)
    assert proc.returncode == 0, proc.stderr
    return proc.stdout, json.loads(proc.stderr.strip().splitlines()[-1])


def _entries(cache_dir) -> set[str]:
    return set(os.listdir(cache_dir))


@pytest.fixture
def restore_jax_cache_config():
    """Give the rest of the test process back the cache settings it had."""
    names = ("jax_compilation_cache_dir", "jax_persistent_cache_min_compile_time_secs",
             "jax_persistent_cache_min_entry_size_bytes")
    before = [getattr(jax.config, name) for name in names]
    yield
    for name, value in zip(names, before):
        jax.config.update(name, value)
    jax_cache.reset_cache()


@pytest.mark.parametrize("code", [_JIT_SMALL_FUNCTION, _CLI_MOI, _API_PHYSICS], ids=["jit", "cli_moi", "api_physics"])
def test_a_second_process_loads_every_compile_from_the_cache(tmp_path, code):
    cache_dir = tmp_path / "cache"
    out, first = _run_child(code, cache_dir)
    if code is _JIT_SMALL_FUNCTION:
        assert out.strip() == str(cache_dir)
    written = _entries(cache_dir)
    assert first["misses"] >= 1 and first["hits"] == 0 and len(written) >= first["misses"], first
    _, second = _run_child(code, cache_dir)
    assert second["requests"] == second["hits"] >= 1 and second["misses"] == 0, second
    assert _entries(cache_dir) == written  # nothing new was compiled and written


def test_default_directory(monkeypatch, tmp_path):
    monkeypatch.setenv(cc.ENV_DIR, str(tmp_path / "mine"))
    assert cc.default_cache_dir() == str(tmp_path / "mine")
    monkeypatch.delenv(cc.ENV_DIR)
    monkeypatch.setenv("XDG_CACHE_HOME", str(tmp_path / "xdg"))
    assert cc.default_cache_dir() == str(tmp_path / "xdg" / "jaxstruct" / "jax")
    monkeypatch.delenv("XDG_CACHE_HOME")
    monkeypatch.setenv("HOME", str(tmp_path / "home"))
    assert cc.default_cache_dir() == str(tmp_path / "home" / ".cache" / "jaxstruct" / "jax")


def test_enable_then_the_environment_variable_turns_it_off(monkeypatch, tmp_path, restore_jax_cache_config):
    monkeypatch.delenv(cc.ENV_OFF, raising=False)
    assert cc.enable_compile_cache(str(tmp_path)) == str(tmp_path)
    assert jax.config.jax_compilation_cache_dir == str(tmp_path)
    assert jax.config.jax_persistent_cache_min_compile_time_secs == 0
    assert jax.config.jax_persistent_cache_min_entry_size_bytes == 0
    for off in ("1", "true"):
        monkeypatch.setenv(cc.ENV_OFF, off)
        assert cc.enable_compile_cache(str(tmp_path)) is None
        assert jax.config.jax_compilation_cache_dir is None
    monkeypatch.setenv(cc.ENV_OFF, "0")
    assert cc.enable_compile_cache(str(tmp_path)) == str(tmp_path)


@pytest.mark.parametrize("argv", [
    ["train"], ["demo"], ["sample", "--checkpoint", "R", "--out", "D"],
    ["reconstruct", "--checkpoint", "R", "A.json", "--out", "D"],
    ["interpolate", "--checkpoint", "R", "A.json", "B.json", "--out", "D"],
    ["eval", "recon", "--checkpoint", "R", "--out", "F.json"],
    ["eval", "gen", "--samples", "S", "--data", "D", "--out", "F.json"],
    ["moi", "A.json"], ["render", "A.json", "--out", "F.png"], ["gallery", "S", "--out", "D"],
    ["bench", "train"], ["bench", "moi"],
])
def test_every_command_takes_no_compile_cache_before_or_after_it(argv):
    parser = build_parser()
    assert parser.parse_args(argv).no_compile_cache is False
    assert parser.parse_args(["--no-compile-cache", *argv]).no_compile_cache is True
    assert parser.parse_args([*argv, "--no-compile-cache"]).no_compile_cache is True


def test_the_cli_turns_the_cache_on_before_the_command_unless_told_not_to(monkeypatch, tmp_path,
                                                                          restore_jax_cache_config):
    seen = []
    monkeypatch.setattr("jaxstruct.cli.moi.run", lambda args: seen.append(jax.config.jax_compilation_cache_dir))
    monkeypatch.delenv(cc.ENV_OFF, raising=False)
    monkeypatch.setenv(cc.ENV_DIR, str(tmp_path))
    assert main(["moi", EXAMPLE]) == 0
    assert main(["--no-compile-cache", "moi", EXAMPLE]) == 0
    assert main(["moi", EXAMPLE]) == 0
    assert main(["moi", "--no-compile-cache", EXAMPLE]) == 0
    monkeypatch.setenv(cc.ENV_OFF, "1")
    assert main(["moi", EXAMPLE]) == 0
    assert seen == [str(tmp_path), None, str(tmp_path), None, None]


def test_the_api_turns_the_cache_on_unless_jax_already_has_one(monkeypatch, tmp_path, restore_jax_cache_config):
    from jaxstruct.api import use_compile_cache

    monkeypatch.delenv(cc.ENV_OFF, raising=False)
    monkeypatch.setenv(cc.ENV_DIR, str(tmp_path / "ours"))
    jax.config.update("jax_compilation_cache_dir", str(tmp_path / "theirs"))
    use_compile_cache()
    assert jax.config.jax_compilation_cache_dir == str(tmp_path / "theirs")
    cc.disable_compile_cache()
    use_compile_cache()
    assert jax.config.jax_compilation_cache_dir == str(tmp_path / "ours")

"""The physics train step (jaxstruct.train.physics_loss in ``train.step``), in a process of its
own with 2 forced CPU devices: data parallel over 2 devices it gives the loss and update of 1
(that before its start step it updates as the plain step is checked on the tiny experiment's
steps, in tests/test_train.py). Apart from tests/test_physics_training.py so that the two xdist
workers (``--dist loadfile``) share the load."""

import os
import subprocess
import sys
import textwrap

import pytest

from tiny_runs import compile_bound_env

# ----------------------------------------------------------------------------- train steps

# The physics step, compiled for one device and for two, physics in its first update (its
# gradient clip, set, applies from there): the same loss and update on both.
_TRAIN_STEPS = textwrap.dedent("""
    import jax, numpy as np
    jax.config.update("jax_enable_x64", True)
    from jaxstruct.data.batch import TreeSpec, fit_spec, trees_to_batch
    from jaxstruct.data.semantics import load_semantics
    from jaxstruct.data.synth import generate_chair, shape_rng
    from jaxstruct.model.config import ModelConfig
    from jaxstruct.train import physics_loss as pl, sharding
    from jaxstruct.train.step import init_train_state, make_optimizer, make_train_step
    assert len(jax.devices()) == 2
    sem = load_semantics()
    trees = [generate_chair(shape_rng(0, i), n_parts=5) for i in range(4)]
    config = ModelConfig(feature_size=16, hidden_size=16, n_semantics=sem.n_semantics,
                         decode_max_nodes=16, decode_level_width=4)
    spec = fit_spec(trees, TreeSpec(max_children=config.max_children, n_semantics=sem.n_semantics))
    batch = pl.as_model_batch(trees_to_batch(trees, spec, sem))
    # max_vertices: this network's piles of parts have many interface vertices
    settings = pl.PhysicsLossSettings(decoding="teacher_forced", max_parts=8, max_vertices=384)
    optimizer = make_optimizer()
    physics = make_train_step(config, optimizer, extra_loss=pl.PhysicsLoss(settings, config), extra_clip_norm=50.0)
    held = init_train_state(jax.random.key(0), config, optimizer)
    for devices in (jax.devices()[:1], jax.devices()):
        mesh = sharding.data_mesh(devices)
        new, metrics = physics(sharding.replicate(held, mesh), sharding.shard_batch(batch, mesh))
        print(len(devices), repr(float(metrics["total"])), repr(float(metrics["physics"])),
              repr(float(np.abs(np.asarray(new.params["decoder"]["box"]["center"]["w"])).sum())))
""")


@pytest.fixture(scope="module")
def train_step_checks():
    env = dict(os.environ, **compile_bound_env("--xla_force_host_platform_device_count=2"))
    out = subprocess.run([sys.executable, "-c", _TRAIN_STEPS], env=env, capture_output=True, text=True, timeout=900)
    assert out.returncode == 0, out.stderr[-2000:]
    return [line.split() for line in out.stdout.splitlines() if line.split()[:1] in (["1"], ["2"])]


@pytest.mark.slow
def test_two_forced_cpu_devices_give_the_loss_of_one(train_step_checks):
    one, two = train_step_checks
    assert (one[0], two[0]) == ("1", "2")
    assert float(one[2]) > 100  # the physics is in this update
    for a, b in zip(one[1:], two[1:]):
        assert float(b) == pytest.approx(float(a), rel=1e-5)

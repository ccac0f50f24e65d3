"""The physics train step (jaxstruct.train.physics_loss in ``train.step``), in a process of its
own with 2 forced CPU devices: before its start step it updates exactly as the plain step, and
data parallel over 2 devices it gives the loss and update of 1. Apart from
tests/test_physics_training.py so that the two xdist workers (``--dist loadfile``) share the load."""

import os
import subprocess
import sys
import textwrap

import pytest

from tiny_runs import compile_bound_xla_flags

# ----------------------------------------------------------------------------- train steps

# One process with 2 forced CPU devices serves both train-step checks, so the physics step is
# compiled once for one device: its weight starts at step 1 (``extra_warmup=(1, 0)``), so its
# first update is checked against the plain step's (its gradient clip, set, is off before the
# start too) and its second (physics in the gradient, clipped) against the same update on 2 devices.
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
    plain = make_train_step(config, optimizer)
    physics = make_train_step(config, optimizer, extra_loss=pl.PhysicsLoss(settings, config), extra_warmup=(1, 0),
                              extra_clip_norm=50.0)
    state = init_train_state(jax.random.key(0), config, optimizer)
    def flat(params):
        return np.concatenate([np.ravel(x) for x in jax.tree.leaves(params)])
    one = sharding.data_mesh(jax.devices()[:1])
    state, batch1 = sharding.replicate(state, one), sharding.shard_batch(batch, one)
    held, metrics = physics(state, batch1)
    print("start", float(metrics["physics"]), float(metrics["physics_left_out"]),
          float(np.max(np.abs(flat(held.params) - flat(plain(state, batch1)[0].params)))))
    for devices in (jax.devices()[:1], jax.devices()):
        mesh = sharding.data_mesh(devices)
        new, metrics = physics(sharding.replicate(held, mesh), sharding.shard_batch(batch, mesh))
        print(len(devices), repr(float(metrics["total"])), repr(float(metrics["physics"])),
              repr(float(np.abs(np.asarray(new.params["decoder"]["box"]["center"]["w"])).sum())))
""")


@pytest.fixture(scope="module")
def train_step_checks():
    env = dict(os.environ, XLA_FLAGS=compile_bound_xla_flags("--xla_force_host_platform_device_count=2"))
    out = subprocess.run([sys.executable, "-c", _TRAIN_STEPS], env=env, capture_output=True, text=True, timeout=900)
    assert out.returncode == 0, out.stderr[-2000:]
    return [line.split() for line in out.stdout.splitlines() if line.split()[:1] in (["start"], ["1"], ["2"])]


@pytest.mark.slow
def test_before_its_start_step_the_physics_step_updates_as_the_baseline(train_step_checks):
    """The weight is zero before ``start_step``: the same update as the step without physics
    (what lets the experiment fork the physics model from the baseline's checkpoint there)."""
    _, physics, left_out, largest_difference = train_step_checks[0]
    assert float(physics) > 100 and float(left_out) == 0  # the physics is computed, just not weighted
    assert float(largest_difference) < 1e-7


@pytest.mark.slow
def test_two_forced_cpu_devices_give_the_loss_of_one(train_step_checks):
    one, two = train_step_checks[1:]
    assert (one[0], two[0]) == ("1", "2")
    assert float(one[2]) > 100  # the physics is in this update
    for a, b in zip(one[1:], two[1:]):
        assert float(b) == pytest.approx(float(a), rel=1e-5)

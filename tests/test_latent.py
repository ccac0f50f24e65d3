"""Is the latent used? Posterior statistics, free bits, KL warm-up, initialisation, diversity."""

from __future__ import annotations

import dataclasses
import os

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from jaxstruct.data.batch import fit_spec, trees_to_batch
from jaxstruct.eval.posterior import (kl_per_dimension, pairwise_posterior_kl, posterior_statistics,
                                      structure_diversity, structure_signature)
from jaxstruct.io import load_shape
from jaxstruct.model.layers import init_dense
from jaxstruct.model.losses import free_nats_kl, kl_divergence
from jaxstruct.model.vae import ModelConfig, encode, init_params
from jaxstruct.shape import Edge, make_box, make_leaf, make_node
from jaxstruct.train.step import clip_to_norm, warmup_scale

EXAMPLE = os.path.join(os.path.dirname(__file__), "data", "partnet_chair_example.json")


def test_kl_per_dimension_analytic():
    mu = np.array([[1.0, 0.0, 2.0]])
    logvar = np.array([[0.0, np.log(4.0), 0.0]])
    expected = [0.5, 0.5 * (4.0 - 1.0 - np.log(4.0)), 2.0]
    np.testing.assert_allclose(kl_per_dimension(mu, logvar)[0], expected, rtol=1e-12)
    # StructureNet's training term is twice the nats
    np.testing.assert_allclose(float(kl_divergence(jnp.asarray(mu), jnp.asarray(logvar))[0]),
                               2 * sum(expected), rtol=1e-6)


def test_posterior_statistics_count_active_dimensions_and_spread():
    mu = np.zeros((4, 5))
    mu[:, 0] = [-1.0, 1.0, -1.0, 1.0]  # dimension 0 carries a bit (KL 0.5 nats each)
    mu[:, 1] = 0.1  # KL 0.005 nats: below the 0.01 threshold
    mu[:, 2] = 0.5  # an offset shared by all shapes: KL 0.125 nats, but it tells nothing apart
    stats = posterior_statistics(mu, np.zeros((4, 5)))
    assert stats["active_dims"] == 2 and stats["active_units"] == 1
    assert stats["kl_nats"] == pytest.approx(0.5 + 0.005 + 0.125)
    assert stats["mu_spread"] == pytest.approx(np.sqrt(1.0 / 5))  # var 1 in one dim of five
    # pairs differ by 2 in dim 0 in 4 of 6 pairs
    assert stats["mean_pairwise_mu_distance"] == pytest.approx(4 * 2.0 / 6)
    assert len(stats["kl_per_dim"]) == 5


def _two_leaf_chair(label_b: str = "back_surface", swap: bool = False, edge: bool = True):
    seat = make_leaf("seat_surface", make_box((0, 0, 0), (1, 0.1, 1)))
    back = make_leaf(label_b, make_box((0, 0.5, -0.45), (1, 1, 0.1)))
    kids = (back, seat) if swap else (seat, back)
    edges = (Edge(part_a=0, part_b=1, type="ADJ"),) if edge else ()
    return make_node("chair", list(kids), list(edges))


def test_structure_signature_ignores_boxes_and_child_order_only():
    a = _two_leaf_chair()
    assert structure_signature(a) == structure_signature(_two_leaf_chair(swap=True))
    assert structure_signature(a) != structure_signature(_two_leaf_chair(label_b="back_frame"))
    assert structure_signature(a) != structure_signature(_two_leaf_chair(edge=False))
    div = structure_diversity([a, _two_leaf_chair(swap=True), _two_leaf_chair(edge=False)], [a])
    assert div["distinct_structures"] == 2
    assert div["most_common_structure_share"] == pytest.approx(2 / 3)
    assert div["samples_with_reference_structure"] == 2
    # without edges the three share one part tree, which the reference has
    assert (div["distinct_part_trees"], div["samples_with_reference_part_tree"]) == (1, 3)
    assert structure_diversity([_two_leaf_chair(label_b="back_frame")], [a])["samples_with_reference_part_tree"] == 0


def test_free_nats_floor_the_kl_of_each_dimension():
    b, f = 3, 4
    mu = jnp.zeros((b, f)).at[:, 0].set(jnp.array([1.0, -1.0, 2.0]))  # dim 0: mean KL 1 nat
    logvar = jnp.zeros((b, f))
    valid = jnp.array([True, True, True])
    floor = 0.25
    value = free_nats_kl(mu, logvar, valid, floor)
    # dim 0 above the floor counts as is; dims 1-3 (KL 0) count as the floor
    expected = kl_divergence(mu, logvar) + 2 * floor * (f - 1)
    np.testing.assert_allclose(np.asarray(value), np.asarray(expected), rtol=1e-6)
    grad = jax.grad(lambda m: jnp.mean(free_nats_kl(m, logvar, valid, floor)))(mu)
    assert np.all(np.asarray(grad[:, 1:]) == 0.0)
    np.testing.assert_allclose(np.asarray(grad[:, 0]), 2 * np.asarray(mu[:, 0]) / b, rtol=1e-6)
    # padding shapes do not enter the batch mean that is compared with the floor
    big = mu.at[2, 1].set(10.0)
    masked = free_nats_kl(big, logvar, jnp.array([True, True, False]), floor)
    assert float(masked[0]) == pytest.approx(float(expected[0]), rel=1e-6)


def test_kl_warmup_rises_linearly_then_stays_at_one():
    scales = [float(warmup_scale(jnp.asarray(s), 4)) for s in range(6)]
    assert scales == pytest.approx([0.25, 0.5, 0.75, 1.0, 1.0, 1.0])
    assert float(warmup_scale(jnp.asarray(0), 0)) == 1.0
    # a delayed start (the physics terms): 0 before it, then the same ramp
    delayed = [float(warmup_scale(jnp.asarray(s), 2, start_step=3)) for s in range(7)]
    assert delayed == pytest.approx([0.0, 0.0, 0.0, 0.5, 1.0, 1.0, 1.0])
    assert [float(warmup_scale(jnp.asarray(s), 0, start_step=2)) for s in range(4)] == [0.0, 0.0, 1.0, 1.0]


def test_clip_to_norm_scales_a_tree_down_to_the_limit_and_never_up():
    tree = {"a": jnp.array([3.0, 0.0], jnp.float32), "b": jnp.array([[4.0]], jnp.float32)}  # norm 5
    clipped = clip_to_norm(tree, jnp.asarray(5.0), jnp.asarray(1.0))
    np.testing.assert_allclose(clipped["a"], [0.6, 0.0], rtol=1e-6)
    np.testing.assert_allclose(clipped["b"], [[0.8]], rtol=1e-6)
    assert clipped["a"].dtype == jnp.float32
    for limit in (5.0, 10.0, jnp.inf):
        same = clip_to_norm(tree, jnp.asarray(5.0), jnp.asarray(limit))
        np.testing.assert_array_equal(same["a"], tree["a"])


def test_init_schemes_match_their_distributions():
    torch_layer = init_dense(jax.random.key(0), 400, 300, "torch")
    he_layer = init_dense(jax.random.key(0), 400, 300, "he")
    # U(-a, a) has variance a^2 / 3
    assert float(jnp.var(torch_layer["w"])) == pytest.approx(1 / 400 / 3, rel=0.02)
    assert float(jnp.var(torch_layer["b"])) == pytest.approx(1 / 400 / 3, rel=0.2)
    assert float(jnp.var(he_layer["w"])) == pytest.approx(2 / 400, rel=0.02)
    assert float(jnp.max(jnp.abs(he_layer["b"]))) == 0.0
    with pytest.raises(ValueError, match="unknown init scheme"):
        init_dense(jax.random.key(0), 2, 2, "xavier")


def test_he_init_keeps_different_chairs_apart_at_the_root():
    """PyTorch's default init shrinks the differences between shapes through the encoder's
    ReLU stack (measured: 3.5e-4 spread of mu on procedural chairs); He init keeps them."""
    from test_model import armchair, simple_chair

    trees = [load_shape(EXAMPLE), simple_chair(), armchair()]
    batch = trees_to_batch(trees, fit_spec(trees))
    spreads = {}
    for scheme in ("torch", "he"):
        config = ModelConfig(feature_size=64, hidden_size=64, encoder_init=scheme)
        mu, _ = jax.jit(encode, static_argnums=2)(init_params(jax.random.key(0), config), batch, config)
        mu = np.asarray(mu)
        spreads[scheme] = float(np.sqrt(np.mean(np.var(mu, axis=0))))
    assert spreads["he"] > 30 * spreads["torch"], spreads


def test_posterior_logvar_init_starts_the_posterior_narrow():
    """``model.posterior_logvar_init``: the logvar head's bias is the value and its weights a
    tenth of the scheme's, so every chair starts with log sigma^2 near it; None leaves the head
    as every other layer (StructureNet's), with sigma near 1."""
    from test_model import armchair, simple_chair

    trees = [load_shape(EXAMPLE), simple_chair(), armchair()]
    batch = trees_to_batch(trees, fit_spec(trees))
    plain = ModelConfig(feature_size=64, hidden_size=64, encoder_init="he")
    narrow = dataclasses.replace(plain, posterior_logvar_init=-6.0)
    p_plain, p_narrow = (init_params(jax.random.key(0), c) for c in (plain, narrow))
    head, plain_head = p_narrow["encoder"]["sampler"]["logvar"], p_plain["encoder"]["sampler"]["logvar"]
    np.testing.assert_array_equal(head["w"], 0.1 * plain_head["w"])
    assert float(jnp.min(head["b"])) == float(jnp.max(head["b"])) == -6.0
    mu_plain, logvar_plain = jax.jit(encode, static_argnums=2)(p_plain, batch, plain)
    mu_narrow, logvar_narrow = jax.jit(encode, static_argnums=2)(p_narrow, batch, narrow)
    np.testing.assert_array_equal(mu_plain, mu_narrow)  # only the variance head differs
    assert abs(float(jnp.mean(logvar_narrow)) + 6.0) < 0.2 and float(jnp.max(jnp.abs(logvar_narrow + 6.0))) < 1.5
    assert abs(float(jnp.mean(logvar_plain))) < 1.0 and float(jnp.std(logvar_plain)) > 5 * float(jnp.std(logvar_narrow))


def test_pairwise_posterior_kl_is_the_gaussian_kl():
    mu, logvar = np.array([[0.0, 0.0], [1.0, 0.0]]), np.array([[0.0, 0.0], [0.0, np.log(4.0)]])
    # dim 0: KL(N(0, 1) || N(1, 1)) = 1/2 both ways; dim 1: KL(N(0, 1) || N(0, 4)) = (1/4 - 1 + log 4) / 2
    # and KL(N(0, 4) || N(0, 1)) = (4 - 1 - log 4) / 2
    forward = 0.5 + 0.5 * (0.25 - 1 + np.log(4.0))
    backward = 0.5 + 0.5 * (4.0 - 1 - np.log(4.0))
    np.testing.assert_allclose(pairwise_posterior_kl(mu, logvar), [[0, forward], [backward, 0]], rtol=1e-12, atol=1e-15)
    stats = posterior_statistics(mu, logvar)
    assert stats["min_pairwise_kl"] == pytest.approx(forward) and stats["median_pairwise_kl"] == pytest.approx((forward + backward) / 2)



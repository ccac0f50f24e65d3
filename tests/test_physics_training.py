"""MOI + Hover Penalty as training losses (jaxstruct.train.physics_loss): leaf selection, real
gradients into the network (central differences), physics-only training, the two host modes,
the training loop's columns (the train steps: tests/test_physics_train_steps.py)."""

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from jaxstruct.data.batch import TreeSpec, fit_spec, trees_to_batch
from jaxstruct.data.semantics import load_semantics
from jaxstruct.data.synth import generate_chair, shape_rng
from jaxstruct.model import vae
from jaxstruct.model.config import ModelConfig
from jaxstruct.physics.moi import TENSION_FLOOR
from jaxstruct.physics.system import UNIT_BOX
from jaxstruct.shape import count_nodes, leaf_boxes
from jaxstruct.train import physics_loss as pl
from jaxstruct.train.step import make_eval_step

# compiles a physics loss for each setting and runs it a few times: XLA's optimisations off (conftest)
COMPILE_BOUND = True

SETTINGS = pl.PhysicsLossSettings(decoding="teacher_forced", max_parts=8, max_vertices=96)


@pytest.fixture(scope="module")
def sem():
    return load_semantics()


@pytest.fixture(scope="module")
def config(sem):
    return ModelConfig(feature_size=16, hidden_size=16, n_semantics=sem.n_semantics, variational=False,
                       decode_max_nodes=16, decode_level_width=4)


@pytest.fixture(scope="module")
def trees():
    return [generate_chair(shape_rng(0, i), n_parts=5) for i in range(4)]


@pytest.fixture(scope="module")
def batch(trees, config, sem):
    spec = fit_spec(trees, TreeSpec(max_children=config.max_children, n_semantics=sem.n_semantics))
    return pl.as_model_batch(trees_to_batch(trees, spec, sem))


@pytest.fixture(scope="module")
def params(config):
    return vae.init_params(jax.random.key(0), config)


KEY = jax.random.key(3)


def _physics_of(config, batch, settings=SETTINGS):
    loss = pl.PhysicsLoss(settings, config)
    return lambda p: loss(p, batch, vae.forward(p, batch, KEY, config, held_boxes=loss.needs_held_boxes), KEY)


@pytest.fixture(scope="module")
def physics_value_and_grad(config, batch):
    return jax.jit(jax.value_and_grad(_physics_of(config, batch), has_aux=True))


# ----------------------------------------------------------------------------- leaves

def test_leaf_selection_keeps_real_leaves_in_node_order_and_leaves_out_big_shapes():
    node_box = jnp.arange(5 * 12, dtype=jnp.float32).reshape(1, 5, 12)
    is_leaf = jnp.array([[False, True, False, True, True]])
    picked = pl.select_leaves(node_box, is_leaf, jnp.array([True]), max_parts=4)
    np.testing.assert_array_equal(picked.mask, [[True, True, True, False]])
    np.testing.assert_array_equal(picked.boxes[0, :3], node_box[0, [1, 3, 4]])
    np.testing.assert_array_equal(picked.boxes[0, 3], UNIT_BOX)
    assert bool(picked.scored[0])
    too_many = pl.select_leaves(node_box, is_leaf, jnp.array([True]), max_parts=2)
    assert not bool(too_many.scored[0])
    padding = pl.select_leaves(node_box, is_leaf, jnp.array([False]), max_parts=4)
    assert not bool(padding.scored[0])


def test_teacher_forced_and_free_leaves_match_the_trees(batch, trees, config, params, sem):
    """Teacher forced: the ground-truth leaves; ``posterior``: the leaves of the free decodings
    of the step's own posterior samples z, one per valid row."""
    posterior = pl.PhysicsLoss(dataclasses.replace(SETTINGS, decoding="posterior", max_parts=64), config)

    @jax.jit
    def leaves_of(params, batch):
        forward = vae.forward(params, batch, KEY, config)
        return (pl.teacher_forced_leaves(forward.decoded.node_box, batch, 8),
                posterior.leaves(params, batch, forward, KEY), vae.decode(params, forward.z, config))

    tf, leaves, free = leaves_of(params, batch)
    assert np.asarray(tf.mask).sum(1).tolist() == [len(leaf_boxes(t)) for t in trees]
    np.testing.assert_array_equal(leaves.scored, np.asarray(batch.shape_valid))
    for row, tree in enumerate(vae.decoded_to_trees(free, sem)):
        want = np.sort(leaf_boxes(tree)[:, :6], axis=0)
        got = np.sort(np.asarray(leaves.boxes[row])[np.asarray(leaves.mask[row])][:, :6], axis=0)
        np.testing.assert_allclose(got, want, atol=1e-5)  # decoded_to_trees clamps sizes at 1e-6


def test_capped_free_decodings_are_the_models_or_flagged_and_left_out(config, sem):
    """``physics.decode_caps``: a free decoding under tighter caps is the model's own decoding
    unless ``truncated`` says a cap changed it; the physics leaves those out."""
    params = vae.init_params(jax.random.key(3), config)
    z = 2 * jax.random.normal(jax.random.key(8), (12, config.feature_size), jnp.float32)
    decode = jax.jit(vae.decode, static_argnums=2)
    full = vae.decoded_to_trees(decode(params, z, config), sem)
    capped_decoding = decode(params, z, pl.PhysicsLossSettings(decode_caps=(10, 2, 4)).decode_config(config))
    capped = vae.decoded_to_trees(capped_decoding, sem)
    truncated = np.asarray(capped_decoding.truncated)
    sizes = [count_nodes(t) for t in full]
    assert 0 < truncated.sum() < len(truncated) and max(sizes) > 10  # the caps bind on some rows only
    assert any(not t and n > 1 for t, n in zip(truncated, sizes))  # ... and leave some real trees alone
    for flagged, whole, cut in zip(truncated, full, capped):
        if flagged:
            assert count_nodes(cut) < count_nodes(whole)
        else:
            assert count_nodes(cut) == count_nodes(whole)
            np.testing.assert_allclose(np.sort(leaf_boxes(cut), axis=0), np.sort(leaf_boxes(whole), axis=0), atol=1e-6)
    scored = np.asarray(pl.free_decoded_leaves(capped_decoding, 16, keep_truncated=False).scored)
    np.testing.assert_array_equal(scored, ~truncated)


# ----------------------------------------------------------------------------- gradients

def test_physics_gradient_into_the_network_matches_central_differences(config, batch, params, physics_value_and_grad):
    (value, metrics), grads = physics_value_and_grad(params)
    assert float(metrics["moi"]) > 1.0  # the random network's chairs are far from standing
    assert float(metrics["physics_left_out"]) == 0
    # the arithmetic on the parameter trees in numpy (conftest: no eager JAX)
    grads, params = (jax.tree.map(np.asarray, tree) for tree in (grads, params))
    grad_norm = float(np.sqrt(sum(np.sum(g.astype(np.float64) ** 2) for g in jax.tree.leaves(grads))))
    assert grad_norm > 1.0
    # the physics trains the decoder only: z is held (``through_encoder`` off)
    assert all(float(np.max(np.abs(g))) == 0.0 for g in jax.tree.leaves(grads["encoder"]))
    # the value of the compiled value-and-gradient: a second, forward-only program would cost a compile
    f = lambda p: physics_value_and_grad(p)[0][0]  # noqa: E731
    rng = np.random.default_rng(0)
    direction = jax.tree.map(lambda x: rng.standard_normal(x.shape).astype(x.dtype), params)
    along = sum(float(np.sum(g.astype(np.float64) * d)) for g, d in zip(jax.tree.leaves(grads), jax.tree.leaves(direction)))
    for h in (1e-4, 3e-5):  # small enough that no contact changes (3e-4 changes some), large for float32 boxes
        plus = float(f(jax.tree.map(lambda p, d: p + np.float32(h) * d, params, direction)))
        minus = float(f(jax.tree.map(lambda p, d: p - np.float32(h) * d, params, direction)))
        assert (plus - minus) / (2 * h) == pytest.approx(along, rel=2e-3)


def test_held_boxes_send_their_gradient_to_the_decoder_and_not_to_z(config, batch, params):
    """``vae.teacher_forced_held``: one decoding, whose boxes' second copy carries a gradient to
    the parameters and none to z: the gradients of decoding a second time from stop_gradient(z)."""
    z = jax.random.normal(KEY, (batch.node_exists.shape[0], config.feature_size))
    rng = np.random.default_rng(1)
    w_box, w_held = (jnp.asarray(rng.standard_normal(batch.node_box.shape), jnp.float32) for _ in range(2))

    def loss(decoded, held_box):  # a reconstruction-like part of the decoding, a physics-like one of the held boxes
        return (jnp.sum(decoded.node_box * w_box) + 0.1 * jnp.sum(jnp.tanh(decoded.slot_exists_logits))
                + jnp.sum(jnp.sin(3 * held_box) * w_held))

    def held(p, latent):
        return loss(*vae.teacher_forced_held(p, latent, batch, config))

    def twice(p, latent):
        again = vae.teacher_forced(p, jax.lax.stop_gradient(latent), batch, config).node_box
        return loss(vae.teacher_forced(p, latent, batch, config), again)

    def through_z(p, latent):
        decoded = vae.teacher_forced(p, latent, batch, config)
        return loss(decoded, decoded.node_box)

    grads = jax.jit(lambda p, latent: ([jax.grad(f, argnums=(0, 1))(p, latent) for f in (held, twice, through_z)],
                                       vae.teacher_forced_held(p, latent, batch, config)))
    ((p_held, z_held), (p_twice, z_twice), (_, z_through)), (decoded, boxes) = jax.tree.map(np.asarray, grads(params, z))
    np.testing.assert_array_equal(boxes, decoded.node_box)
    for a, b in zip(jax.tree.leaves(p_held), jax.tree.leaves(p_twice)):
        np.testing.assert_allclose(a, b, rtol=1e-4, atol=1e-5 * float(np.max(np.abs(b))) + 1e-7)
    np.testing.assert_allclose(z_held, z_twice, rtol=1e-4, atol=1e-6)
    # the held boxes' term does reach z when not held: the test can tell the two apart
    assert float(np.max(np.abs(z_through - z_twice))) > 0.1 * float(np.max(np.abs(z_twice)))


def test_hovering_box_moves_towards_the_grounded_parts_and_lands():
    """Gradient descent on the training term with boxes as the parameters: a block floating
    0.2 above a slab on two legs drifts down until it rests on it (HP 0)."""
    legs = [[x, 0.25, 0, 0.1, 0.5, 0.1] for x in (-0.4, 0.4)]
    slab = [[0, 0.55, 0, 1.0, 0.1, 0.4]]
    block = [[0.0, 0.9, 0, 0.2, 0.2, 0.2]]
    boxes = np.array([b + [1, 0, 0, 0, 1, 0] for b in legs + slab + block], np.float32)[None]
    settings = dataclasses.replace(SETTINGS, max_parts=4, max_vertices=48)
    mask = jnp.ones((1, 4), bool)

    def loss(b):
        return pl.physics_term(pl.LeafBoxes(b, mask, jnp.ones(1, bool)), settings)

    step = jax.jit(jax.value_and_grad(loss, has_aux=True))
    x = jnp.asarray(boxes)
    (_, first), grad = step(x)
    assert float(first["hover_penalty"]) == pytest.approx(0.9 - 0.55, abs=1e-6)  # centroid distance
    np.testing.assert_allclose(grad[0, 3, :3], [0, 1, 0], atol=1e-6)  # straight down (descent: -grad)
    history = []
    for _ in range(40):
        (_, metrics), grad = step(x)
        history.append(float(metrics["hover_penalty"]))
        x = x - 0.01 * grad
    assert history[0] > 0.3 and history[-1] == 0.0
    # the block came down and the slab up (HP pulls both centroids together) until they touch
    gap = (x[0, 3, 1] - x[0, 3, 4] / 2) - (x[0, 2, 1] + x[0, 2, 4] / 2)
    assert float(gap) < SETTINGS.physics.contact.contact_tol and float(x[0, 3, 1]) < 0.9 - 0.05


def test_training_on_the_physics_alone_makes_the_chairs_stand(params, physics_value_and_grad):
    """Adam on MOI + HP alone (the network's gradient, through decoder and encoder) from the
    random network, whose parts are all piled in one place (MOI in the hundreds), drives the
    physics down by 100x."""
    import optax

    optimizer = optax.adam(3e-3)

    @jax.jit
    def update(grads, state, p):
        updates, state = optimizer.update(grads, state, p)
        return optax.apply_updates(p, updates), state

    state, p = optimizer.init(params), params
    history = []
    for _ in range(60):
        (value, _), grads = physics_value_and_grad(p)
        history.append(float(value))
        p, state = update(grads, state, p)
    assert all(x.dtype == jnp.float32 for x in jax.tree.leaves(p))  # float64 physics, float32 model
    assert history[0] > 100 and min(history[-10:]) < history[0] / 100, history[::10]


def test_prepass_and_callback_give_the_same_loss(config, batch, params):
    """The pre-pass reproduces the step's forward pass (same key), so the host sees the same
    boxes and both modes score the same physics."""
    loss = pl.PhysicsLoss(dataclasses.replace(SETTINGS, decoding="both"), config)
    jitted = make_eval_step(config, extra_loss=loss)
    by_callback = jitted(params, batch, KEY)
    by_prepass = pl.prepass_eval_step(jitted, loss)(params, batch, KEY)
    assert float(by_callback["physics"]) > 1.0
    for name in ("total", "moi", "hover_penalty", "physics_left_out"):
        assert float(by_prepass[name]) == pytest.approx(float(by_callback[name]), rel=1e-6, abs=1e-9)


def test_physics_settings_resolve_from_the_config_and_data(trees):
    from jaxstruct.train.config import ConfigError, load_config
    from jaxstruct.train.loop import physics_settings

    assert physics_settings(load_config(None), trees) is None
    on = load_config(None, ["physics.enabled=true", "physics.decoding=both", "physics.fraction=0.125"])
    settings = physics_settings(on, trees)
    assert settings.max_parts == pl.part_bucket(max(len(leaf_boxes(t)) for t in trees)) == 8
    assert (settings.max_vertices, settings.decoding, settings.fraction) == (96, "both", 0.125)
    assert (settings.w_moi, settings.w_hp) == (1.0, 1.0)
    assert settings.physics.exact is False  # training scores the relaxed MOI by default
    spec = fit_spec(trees)  # the free decodings' caps: the training chairs' node count, level width, depth
    assert settings.decode_caps == (spec.max_nodes, spec.level_width, spec.max_depth)
    assert max(count_nodes(t) for t in trees) == spec.max_nodes
    model_caps = physics_settings(load_config(None, ["physics.enabled=true", "physics.decode_caps=model"]), trees)
    assert model_caps.decode_caps is None and model_caps.decode_config(on.model) == on.model
    exact = physics_settings(load_config(None, ["physics.enabled=true", "physics.exact=true"]), trees)
    assert exact.physics.exact is True
    assert (settings.reach, settings.w_gap, settings.through_encoder) == (0.0, 0.0, False)
    assert (settings.gap_power, settings.clip_grad_norm, settings.w_hover_gap) == (2.0, 0.0, 0.0)
    assert settings.host_contact() == settings.physics.contact
    gaps = physics_settings(load_config(None, ["physics.enabled=true", "physics.reach=0.08", "physics.w_gap=5",
                                               "physics.through_encoder=true", "physics.decoding=posterior",
                                               "physics.gap_power=1", "physics.clip_grad_norm=100",
                                               "physics.w_hover_gap=2", "physics.hover_gap_tol=0.5",
                                               "physics.moi_loss=tension", "physics.clip_shape_grad_norm=10",
                                               "physics.solver_start=smoothing"]), trees)
    assert (settings.moi_loss, gaps.moi_loss) == ("moi", "tension")
    assert (settings.solver_start, gaps.solver_start) == ("interior_point", "smoothing")
    assert (settings.clip_shape_grad_norm, gaps.clip_shape_grad_norm) == (0.0, 10.0)
    assert (gaps.reach, gaps.w_gap, gaps.through_encoder, gaps.decoding) == (0.08, 5.0, True, "posterior")
    assert (gaps.gap_power, gaps.clip_grad_norm, gaps.w_hover_gap) == (1.0, 100.0, 2.0)
    assert (gaps.hover_contact().contact_tol, gaps.hover_contact().ground_tol) == (0.005, 0.01)
    assert settings.hover_contact() == settings.physics.contact
    assert (gaps.host_contact().contact_tol, gaps.host_contact().ground_tol) == (0.08, 0.08)
    assert gaps.solved_physics().contact == gaps.host_contact()
    with pytest.raises(ConfigError, match="physics.reach"):
        load_config(None, ["physics.reach=-1"])
    with pytest.raises(ConfigError, match="physics.gap_power"):
        load_config(None, ["physics.gap_power=3"])
    with pytest.raises(ConfigError, match="physics.clip_grad_norm"):
        load_config(None, ["physics.clip_grad_norm=-1"])
    with pytest.raises(ConfigError, match="physics.w_hover_gap"):
        load_config(None, ["physics.w_hover_gap=-1"])
    with pytest.raises(ConfigError, match="physics.hover_gap_tol"):
        load_config(None, ["physics.hover_gap_tol=0"])
    with pytest.raises(ConfigError, match="physics.exact"):
        load_config(None, ["physics.exact=3"])
    with pytest.raises(ConfigError, match="physics.solver_start"):
        load_config(None, ["physics.solver_start=simplex"])
    with pytest.raises(ConfigError, match="physics.decoding"):
        load_config(None, ["physics.decoding=free"])
    with pytest.raises(ConfigError, match="physics.fraction"):
        load_config(None, ["physics.fraction=0"])
    with pytest.raises(ConfigError, match="physics.decode_caps"):
        load_config(None, ["physics.decode_caps=none"])
    with pytest.raises(ConfigError, match="physics.clip_shape_grad_norm"):
        load_config(None, ["physics.clip_shape_grad_norm=-1"])
    with pytest.raises(ConfigError, match="physics.moi_loss"):
        load_config(None, ["physics.moi_loss=sqrt"])


def test_host_bridges_of_a_batch_with_no_scored_shape_are_empty():
    boxes = np.tile(UNIT_BOX, (3, 4, 1))
    slots, hovering = pl.host_bridges(boxes, np.ones((3, 4), bool), np.zeros(3, bool), SETTINGS.physics.contact)
    assert slots.part.shape == (3, 4) and not slots.mask.any() and not hovering.any()
    stacked = np.stack([UNIT_BOX, UNIT_BOX + np.r_[0, 3.0, 0, np.zeros(9)]])  # the second 2.0 above the first
    slots, hovering = pl.host_bridges(np.stack([stacked, stacked]), np.ones((2, 2), bool), np.array([False, True]),
                                      SETTINGS.physics.contact)
    assert list(hovering) == [False, True] and slots.mask.sum() == 1
    assert (slots.part[1, 0], slots.support[1, 0]) == (1, 0)


def test_host_physics_finds_the_same_hovering_and_structures_with_and_without_the_bridge_search():
    """Without ``w_hover_gap`` the host skips the closest-gap search but flags the same shapes as
    hovering; the structures, padded all at once, are each shape's own ``pad_structure``."""
    from jaxstruct.geometry.interfaces import compute_interfaces
    from jaxstruct.physics.system import empty_structure, pad_structure

    rng = np.random.default_rng(3)
    trees = [generate_chair(shape_rng(5, i)) for i in range(6)]
    boxes, mask = np.tile(UNIT_BOX, (6, 32, 1)), np.zeros((6, 32), bool)
    for r, tree in enumerate(trees):
        b = np.asarray(leaf_boxes(tree), np.float64)
        if r % 2:
            b[:, :3] += rng.normal(0, 0.02, (len(b), 3))  # some parts lift off
        boxes[r, :len(b)], mask[r, :len(b)] = b, True
    scored = np.array([True, True, False, True, True, True])
    settings = dataclasses.replace(SETTINGS, max_parts=32, max_vertices=384)
    plain = pl.host_physics(boxes, mask, scored, settings)
    searched = pl.host_physics(boxes, mask, scored, dataclasses.replace(settings, w_hover_gap=1.0))
    assert not plain.bridges.mask.any() and searched.bridges.mask.any()
    np.testing.assert_array_equal(plain.hovering, searched.hovering)
    assert 0 < plain.hovering.sum() < scored.sum() and not plain.hovering[2]
    np.testing.assert_array_equal(plain.hovering, np.any(searched.bridges.mask, axis=1))
    for r in range(6):
        own = pad_structure(compute_interfaces(boxes[r][mask[r]]), 32, 384) if scored[r] else None
        for name, field in zip(plain.structure._fields, plain.structure):
            expected = getattr(own, name) if own is not None else getattr(empty_structure(32, 384), name)
            np.testing.assert_array_equal(field[r], expected, err_msg=f"row {r} {name}")


def test_fraction_scores_a_random_subset_of_rows(config, batch, params):
    loss = pl.PhysicsLoss(dataclasses.replace(SETTINGS, fraction=0.5), config)
    leaves = jax.eval_shape(lambda p, b: loss.leaves(p, b, vae.forward(p, b, KEY, config), KEY), params, batch)
    assert leaves.mask.shape == (2, 8)  # (traced for its shapes only: nothing compiles)


def test_gap_term_brings_a_part_within_reach_down_onto_its_support():
    """An arm-like block 0.04 above a slab's edge touches nothing: the Hover Penalty pulls its
    centroid toward the slab's, partly sideways. With ``reach`` the host counts it as resting on
    the slab (HP 0), the gap penalty of its loaded vertices is analytic, its gradient points
    straight down, and descent closes the gap to within the ordinary contact tolerance."""
    from jaxstruct.physics.solver.problem import scales

    legs = [[x, 0.25, 0, 0.1, 0.5, 0.1] for x in (-0.4, 0.4)]
    slab = [[0, 0.55, 0, 1.0, 0.1, 0.4]]
    block = [[0.35, 0.74, 0, 0.2, 0.2, 0.2]]  # bottom at 0.64, the slab's top at 0.60
    boxes = jnp.asarray(np.array([b + [1, 0, 0, 0, 1, 0] for b in legs + slab + block], np.float32)[None])
    mask = jnp.ones((1, 4), bool)
    plain = dataclasses.replace(SETTINGS, max_parts=4, max_vertices=48)
    reach = dataclasses.replace(plain, w_hp=0.0, reach=0.08, w_gap=1.0)

    def step_of(settings):
        return jax.jit(jax.value_and_grad(lambda b: pl.physics_term(pl.LeafBoxes(b, mask, jnp.ones(1, bool)),
                                                                     settings), has_aux=True))

    (_, without), hp_grad = step_of(plain)(boxes)
    assert float(without["hover_penalty"]) > 0.3 and abs(float(hp_grad[0, 3, 0])) > 0.5  # sideways pull
    step = step_of(reach)
    (value, metrics), grad = step(boxes)
    assert float(metrics["hover_penalty"]) == 0.0
    _, length = scales(jnp.prod(boxes[0, :, 3:6], axis=1).astype(jnp.float64), boxes[0, :, :3].astype(jnp.float64),
                       mask[0])
    tol = 0.5 * SETTINGS.physics.contact.contact_tol
    loaded_vertices = float(metrics["gap"]) / ((0.04 - tol) / float(length)) ** 2
    assert loaded_vertices == pytest.approx(round(loaded_vertices), abs=1e-3) and round(loaded_vertices) >= 3
    assert float(grad[0, 3, 1]) > 0 and abs(float(grad[0, 3, 0])) < 1e-6 * abs(float(grad[0, 3, 1]))
    x = boxes
    for _ in range(60):
        (_, metrics), grad = step(x)
        x = x - 0.02 * grad
    gap = (x[0, 3, 1] - x[0, 3, 4] / 2) - (x[0, 2, 1] + x[0, 2, 4] / 2)
    assert float(gap) < SETTINGS.physics.contact.contact_tol and float(metrics["gap"]) < 1e-6
    # gap_power 1: the sum of the loaded vertices' excess gaps, and a pull that does not shrink
    # with the gap: d/d(height) = loaded vertices / length
    n = round(loaded_vertices)
    (_, linear), linear_grad = step_of(dataclasses.replace(reach, gap_power=1.0, w_moi=0.0))(boxes)
    assert float(linear["gap"]) == pytest.approx(n * (0.04 - tol) / float(length), rel=1e-5)
    assert float(linear_grad[0, 3, 1]) == pytest.approx(n / float(length), rel=1e-4)
    assert abs(float(linear_grad[0, 3, 0])) < 1e-6
    # the hover gap term: one pull a hovering cluster, on its closest gap (the block's 0.04 to
    # the slab, no reach): (gap - tol) / length, d/d(height) = 1/length, the slab pulled up as much
    hover_gap = dataclasses.replace(plain, w_moi=0.0, w_hp=0.0, w_hover_gap=1.0)
    step = step_of(hover_gap)
    (_, metrics), grad = step(boxes)
    assert float(metrics["hovering"]) == 1.0
    assert float(metrics["hover_gap"]) == pytest.approx((0.04 - tol) / float(length), rel=1e-5)
    np.testing.assert_allclose(np.asarray(grad[0, 3, :3]), [0, 1 / float(length), 0], rtol=1e-4, atol=1e-6)
    assert float(grad[0, 2, 1]) == pytest.approx(-1 / float(length), rel=1e-4)
    x = boxes
    for _ in range(20):
        (_, metrics), grad = step(x)
        x = x - 0.005 * grad
    assert float(metrics["hovering"]) == 0.0 and float(metrics["hover_gap"]) == 0.0
    # hover_gap_tol 0.5: the block 0.008 above the slab touches by the verdict (within 0.01), so
    # it is not hovering and the plain term leaves it; found with half the tolerances it is still
    # pulled, to a quarter of the verdict's: (0.008 - 0.0025) / length
    touching = boxes.at[0, 3, 1].add(0.008 - 0.04)
    (_, metrics), grad = step(touching)
    assert float(metrics["hovering"]) == 0.0 and float(metrics["hover_gap"]) == 0.0 and not np.any(grad)
    (_, metrics), grad = step_of(dataclasses.replace(hover_gap, hover_gap_tol=0.5))(touching)
    _, length = scales(jnp.prod(touching[0, :, 3:6], axis=1).astype(jnp.float64),
                       touching[0, :, :3].astype(jnp.float64), mask[0])
    assert float(metrics["hovering"]) == 0.0
    assert float(metrics["hover_gap"]) == pytest.approx((0.008 - tol / 2) / float(length), rel=1e-4)
    assert float(grad[0, 3, 1]) == pytest.approx(1 / float(length), rel=1e-4)


def _cantilever_term(moi_loss: str):
    """The training term (MOI only, w_hp 0) of a column with an arm glued to its side, which
    needs tension to hold up (MOI ~1e-5, the tension 7 % of the weight), as a function of the boxes."""
    column, arm = [0, 0.5, 0, 0.2, 1.0, 0.2], [0.25, 0.8, 0, 0.3, 0.1, 0.1]
    boxes = jnp.asarray(np.array([b + [1, 0, 0, 0, 1, 0] for b in (column, arm)], np.float64)[None])
    settings = dataclasses.replace(SETTINGS, w_hp=0.0, moi_loss=moi_loss, max_parts=2, max_vertices=24)
    leaves = lambda b: pl.LeafBoxes(b, jnp.ones((1, 2), bool), jnp.ones(1, bool))  # noqa: E731
    return boxes, jax.jit(jax.value_and_grad(lambda b: pl.physics_term(leaves(b), settings), has_aux=True))


def test_tension_loss_is_the_tension_share_and_keeps_its_pull_where_the_moi_fades():
    """``moi_loss="tension"``: sqrt(MOI) / W with W the total box volume; its gradient is the
    MOI's times 1 / (2 W sqrt(MOI)) (W held), here 3800x larger, and the MOI's matches central
    differences; a standing shape (MOI 0) gets a finite, zero pull."""
    pl.enable_float64()
    boxes, moi_term = _cantilever_term("moi")
    _, tension_term = _cantilever_term("tension")
    (moi_value, metrics), moi_grad = moi_term(boxes)
    (value, _), grad = tension_term(boxes)
    moi, weight = float(metrics["moi"]), 0.2 * 1.0 * 0.2 + 0.3 * 0.1 * 0.1
    assert 1e-6 < moi < 1e-4 and float(moi_value) == pytest.approx(moi, rel=1e-6)
    assert float(value) == pytest.approx(np.sqrt(moi) / weight - TENSION_FLOOR, rel=1e-6)
    assert 0.05 < float(value) < 0.1
    gain = 1 / (2 * weight * np.sqrt(moi))
    assert gain > 1000
    np.testing.assert_allclose(np.asarray(grad), gain * np.asarray(moi_grad), rtol=1e-4, atol=1e-9)
    # with W held, the gradient is that of sqrt(MOI) / W0: the MOI's own gradient (central
    # differences, the arm widening in z and lengthening in x) times the gain above
    along = np.zeros(boxes.shape)
    along[0, 1, 3], along[0, 1, 5] = 1.0, 0.5
    h = 1e-5
    plus, minus = float(moi_term(boxes + h * along)[0][0]), float(moi_term(boxes - h * along)[0][0])
    assert (plus - minus) / (2 * h) == pytest.approx(float(jnp.sum(moi_grad * along)), rel=1e-3)
    standing = boxes.at[0, 1].set(jnp.asarray([0, 1.05, 0, 0.3, 0.1, 0.3, 1, 0, 0, 0, 1, 0], jnp.float64))
    (value, metrics), grad = tension_term(standing)  # the arm laid flat on the column's top
    assert float(metrics["moi"]) < 1e-12 and float(value) < 1e-6
    assert np.all(np.isfinite(np.asarray(grad))) and float(jnp.max(jnp.abs(grad))) < 1e-3


def test_clip_shape_grad_norm_caps_each_shapes_gradient_on_its_boxes_and_keeps_its_direction():
    """``clip_shape_grad_norm``: two copies of the side-glued arm, the term their mean, so each
    row of the gradient has norm g, half the shape's own gradient 2 g. The clip caps the shape's
    own: at clip g each row is halved, in the same direction; a clip of 4 g changes nothing."""
    pl.enable_float64()
    boxes, _ = _cantilever_term("tension")
    two = jnp.concatenate([boxes, boxes])
    leaves = lambda b: pl.LeafBoxes(b, jnp.ones((2, 2), bool), jnp.ones(2, bool))  # noqa: E731

    def grad_of(clip):
        settings = dataclasses.replace(SETTINGS, w_hp=0.0, moi_loss="tension", max_parts=2, max_vertices=24,
                                       clip_shape_grad_norm=clip)
        return np.asarray(jax.jit(jax.grad(lambda b: pl.physics_term(leaves(b), settings)[0]))(two))

    free = grad_of(0.0)
    g = float(np.linalg.norm(free[0]))
    assert g > 0.1 and float(np.linalg.norm(free[1])) == pytest.approx(g, rel=1e-9)
    clipped = grad_of(g)
    for row in (0, 1):
        assert float(np.linalg.norm(clipped[row])) == pytest.approx(g / 2, rel=1e-5)
        np.testing.assert_allclose(clipped[row], free[row] / 2, rtol=1e-5, atol=1e-12)
    np.testing.assert_allclose(grad_of(4 * g), free, rtol=1e-9, atol=0)

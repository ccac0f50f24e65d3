"""The StructureNet box VAE: batching, losses, matching, training, sampling."""

from __future__ import annotations

import os

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from jaxstruct.data.batch import TreeSpec, batch_to_trees, bucket_by_size, fit_spec, trees_to_batch
from jaxstruct.data.semantics import label_id, load_semantics
from jaxstruct.data.synth import generate_chair
from jaxstruct.io import load_shape, shape_from_dict, shape_to_dict
from jaxstruct.model import boxes, losses
from jaxstruct.model import decoder as dec
from jaxstruct.model.decoder import match_children
from jaxstruct.model.vae import ModelConfig, decode, decoded_to_trees, encode, init_params, loss_fn, reconstruct
from jaxstruct.eval.posterior import posterior_statistics, structure_signature
from jaxstruct.shape import Edge, Node, count_nodes, iter_leaves, iter_nodes, make_box, make_leaf, make_node
from jaxstruct.train.step import init_train_state, make_optimizer, make_train_step

EXAMPLE = os.path.join(os.path.dirname(__file__), "data", "partnet_chair_example.json")

_encode = jax.jit(encode, static_argnums=2)
# The step at which the three posteriors part moves with the last bits of the float32 loss sums,
# and so with the code and the CPU: with this seed 12.4 nats at step 1000 before the losses'
# chamfers were evaluated in one call, 5.55 at 1250 after (an earlier session's machine); on an AMD EPYC,
# the same code, 0.12 at 1250 (two trees: the tests below failed at 1250 steps) and 5.0 at 1500.
# There, init seeds 1 / 2 / 3 decode to the data's three trees with their leaf counts from steps
# 1750 / 1250 / 1250 on, at least 13.6 nats apart from 1750 on: 2000 leaves a margin.
N_OVERFIT_STEPS = 2000


# ----------------------------------------------------------------------------- shapes

def _legs(xs, zs, height=0.5, top=-0.05, width=0.05):
    return [make_leaf("leg", make_box((x, top - height / 2, z), (width, height, width))) for x in xs for z in zs]


def simple_chair() -> Node:
    """Four legs (TRANS / REF symmetric, exactly) and a stretcher; back and seat surfaces."""
    legs = _legs((-0.25, 0.25), (-0.25, 0.25))
    stretcher = make_leaf("bar_stretcher", make_box((0, -0.4, 0.25), (0.45, 0.04, 0.04)))
    base = make_node("regular_leg_base", legs + [stretcher], edges=[
        Edge(0, 2, "TRANS_SYM", (0.5, 0.0, 0.0)),
        Edge(0, 1, "REF_SYM", (-0.25, -0.3, 0.0, 0.0, 0.0, 1.0)),
        Edge(1, 4, "ADJ", (), dist=0.0),
        Edge(4, 1, "ADJ", ()),
    ])
    seat = make_node("chair_seat", [make_node("seat_surface", [
        make_leaf("seat_single_surface", make_box((0, 0, 0), (0.6, 0.08, 0.6)))])])
    back = make_node("chair_back", [make_node("back_surface", [
        make_leaf("back_single_surface", make_box((0, 0.35, -0.27), (0.6, 0.62, 0.06)))])])
    return make_node("chair", [back, seat, make_node("chair_base", [base])], edges=[
        Edge(0, 1, "ADJ", ()), Edge(1, 0, "ADJ", ()), Edge(1, 2, "ADJ", ()), Edge(2, 1, "ADJ", ())])


def armchair() -> Node:
    """The simple chair with two mirrored inner arms (a subtree symmetry and adjacency)."""
    base = simple_chair()

    def arm(x):
        return make_node("chair_arm", [
            make_leaf("arm_horizontal_bar", make_box((x, 0.25, 0.0), (0.06, 0.04, 0.5))),
            make_leaf("arm_near_vertical_bar", make_box((x, 0.14, 0.2), (0.04, 0.18, 0.04)))],
            edges=[Edge(0, 1, "ADJ", ())])

    children = list(base.children) + [arm(-0.28), arm(0.28)]
    edges = list(base.edges) + [Edge(3, 4, "REF_SYM", (0.0, 0.25, 0.1, 1.0, 0.0, 0.0)),
                                Edge(1, 3, "ADJ", ()), Edge(3, 1, "ADJ", ())]
    return make_node("chair", children, edges=edges)


def star_chair(n_legs: int = 5) -> Node:
    """A swivel chair: depth 6 (chair/chair_base/star_leg_base/star_leg_set/caster/wheel)."""
    legs, casters, edges = [], [], []
    for k in range(n_legs):
        a = 2 * np.pi * k / n_legs
        d = np.array([np.cos(a), 0.0, np.sin(a)])
        side = np.array([-np.sin(a), 0.0, np.cos(a)])
        legs.append(make_leaf("leg", make_box(0.15 * d + [0, -0.45, 0], (0.3, 0.04, 0.05), d, (0, 1, 0))))
        casters.append(make_node("caster", [
            make_leaf("wheel", make_box(0.3 * d + [0, -0.53, 0], (0.05, 0.05, 0.03), d, (0, 1, 0))),
            make_leaf("caster_stem", make_box(0.3 * d + [0, -0.49, 0], (0.02, 0.04, 0.02), side, (0, 1, 0)))],
            edges=[Edge(0, 1, "ADJ", ())]))
    for k in range(1, n_legs):
        angle = 2 * np.pi * k / n_legs
        edges.append(Edge(0, k, "ROT_SYM", (0.0, -0.45, 0.0, 0.0, 1.0, 0.0, angle)))
        edges.append(Edge(n_legs, n_legs + k, "ROT_SYM", (0.0, -0.5, 0.0, 0.0, 1.0, 0.0, angle)))
    edges += [Edge(k, n_legs + k, "ADJ", ()) for k in range(n_legs)]
    leg_set = make_node("star_leg_set", legs + casters, edges=edges)
    column = make_leaf("central_support", make_box((0, -0.22, 0), (0.06, 0.42, 0.06)))
    base = make_node("chair_base", [make_node("star_leg_base", [column, leg_set], edges=[Edge(0, 1, "ADJ", ())])])
    seat = make_node("chair_seat", [make_node("seat_surface", [
        make_leaf("seat_single_surface", make_box((0, 0, 0), (0.55, 0.08, 0.55)))])])
    return make_node("chair", [seat, base], edges=[Edge(0, 1, "ADJ", ()), Edge(1, 0, "ADJ", ())])


def shuffled(node: Node, rng: np.random.Generator) -> Node:
    """The same tree with every child list permuted (edges remapped, edge order kept)."""
    if node.is_leaf:
        return node
    perm = rng.permutation(len(node.children))  # new position p holds old child perm[p]
    new_pos = np.argsort(perm)
    children = tuple(shuffled(node.children[i], rng) for i in perm)
    edges = tuple(Edge(int(new_pos[e.part_a]), int(new_pos[e.part_b]), e.type, e.params, e.dist, e.extra)
                  for e in node.edges)
    return node.replace(children=children, edges=edges)


def _dicts(trees):
    return [shape_to_dict(t) for t in trees]


# ----------------------------------------------------------------------------- fixtures

@pytest.fixture(scope="module")
def sem():
    return load_semantics()


@pytest.fixture(scope="module")
def trees():
    """The real PartNet chair and two hand-built ones: the training set of the overfit test."""
    return [load_shape(EXAMPLE), simple_chair(), armchair()]


@pytest.fixture(scope="module")
def all_trees(trees):
    """Plus a deep swivel chair (depth 6, ten children under one node)."""
    return trees + [star_chair()]


@pytest.fixture(scope="module")
def spec(trees):
    return fit_spec(trees, TreeSpec())


@pytest.fixture(scope="module")
def config(spec):
    # The quick config's settings (He init: with StructureNet's the overfit test's chairs decode
    # alike, see its test; a narrow initial posterior) and existence-aware matching
    return ModelConfig(feature_size=32, hidden_size=32, max_depth=spec.max_depth, decode_max_nodes=40,
                       decode_level_width=6, encoder_init="he", decoder_init="he", posterior_logvar_init=-6.0,
                       match_existence=True)


@pytest.fixture(scope="module")
def batch(trees, spec, sem):
    return trees_to_batch(trees, spec, sem)


@pytest.fixture(scope="module")
def params(config):
    return jax.jit(init_params, static_argnums=1)(jax.random.key(0), config)


@pytest.fixture(scope="module")
def scaled_loss(config):
    """``loss_fn``'s metrics with the KL warm-up factor traced, ``scaled_loss(params, batch, key,
    kl_scale)``: one compiled program for the tests of the loss terms and of the factor."""
    jitted = jax.jit(loss_fn, static_argnums=(3, 4))
    return lambda params, batch, key, kl_scale=1.0: jitted(params, batch, key, config, None, kl_scale)[1]


@pytest.fixture(scope="module")
def eval_step(scaled_loss):
    """What ``make_eval_step`` computes (the loss terms at full KL weight), from that program."""
    return lambda params, batch, key: scaled_loss(params, batch, key, 1.0)


@pytest.fixture(scope="module")
def trained(config, batch):
    """The VAE trained ``N_OVERFIT_STEPS`` steps on the three shapes (lr 2e-3, a 250-step KL warm-up), the
    children matched to slots on box and existence (``match_existence``): one training for the
    overfit, posterior-collapse, NaN-guard and sampling tests."""
    probe = lambda params, b, fwd, key, inputs: (0.0 * jnp.mean(fwd.decoded.node_box), {"probe": jnp.mean(fwd.decoded.node_box)})  # noqa: E731
    optimizer = make_optimizer(lr=2e-3, weight_decay=0.0)
    step = make_train_step(config, optimizer, kl_warmup_steps=250, extra_loss=probe)
    state = init_train_state(jax.random.key(1), config, optimizer)
    history = []
    for _ in range(N_OVERFIT_STEPS):
        state, metrics = step(state, batch)
        history.append({k: float(v) for k, v in metrics.items()})
    return state, history, step


# ----------------------------------------------------------------------------- semantics

def test_semantics_table_and_label_ids(sem):
    assert sem.n_semantics == 58 and sem.names[1] == "chair" and sem.root_id == 1
    assert sem.names[0] == "" and sem.kinds[23] == "subtypes"
    assert label_id(sem, [], "chair") == 1
    assert label_id(sem, ["chair", "chair_base", "regular_leg_base"], "leg") == 39
    assert label_id(sem, ["chair", "chair_base", "star_leg_base", "star_leg_set"], "leg") == 29
    assert label_id(sem, ["chair", "footrest"], "chair_base") == 54
    # an ancestor the table does not know: the longest matching parent suffix wins
    assert label_id(sem, ["chair", "chair_base", "extra_group", "regular_leg_base"], "leg") == 39
    assert label_id(sem, ["chair", "chair_seat"], "seat_surface") == 50
    with pytest.raises(ValueError, match="chair/chair_back/cushion"):
        label_id(sem, ["chair", "chair_back"], "cushion")
    assert sem.is_leaf_kind(39) and not sem.is_leaf_kind(34)


# ----------------------------------------------------------------------------- batching

def test_round_trip_real_and_hand_built(all_trees, sem):
    spec = fit_spec(all_trees)
    assert spec.max_depth == 6 and spec.max_nodes == count_nodes(all_trees[-1])
    batch = trees_to_batch(all_trees, spec, sem, batch_size=6)
    assert batch.node_box.shape == (6, spec.max_nodes, 12) and batch.node_box.dtype == np.float64
    assert batch.shape_valid.tolist() == [True] * 4 + [False] * 2
    assert _dicts(batch_to_trees(batch, sem)) == _dicts(all_trees)
    # a roomier spec holds the same trees identically
    roomy = spec._replace(max_nodes=spec.max_nodes + 7, level_width=spec.level_width + 2,
                          max_edges=spec.max_edges + 5, max_depth=spec.max_depth + 1)
    assert _dicts(batch_to_trees(trees_to_batch(all_trees, roomy, sem), sem)) == _dicts(all_trees)


def test_batch_layout_of_example(sem):
    chair = load_shape(EXAMPLE)
    b = trees_to_batch([chair], fit_spec([chair]), sem)
    assert b.node_exists.sum() == count_nodes(chair) == 13
    assert b.node_parent[0, :4].tolist() == [-1, 0, 0, 0] and b.node_depth[0, 12] == 3
    assert b.graph_node[0, 0, 0] == 0 and b.graph_children[0, 0, 0, :4].tolist() == [1, 2, 3, -1]
    assert b.edge_exists.sum() == 40 and sorted(set(b.edge_type[0, b.edge_exists[0]])) == [0, 1, 2, 3]
    # seat–base adjacency: the base is inner, so leaf boxes of both sides form a subtree term
    assert b.adj_exists.sum() == 4 and b.sub_exists.sum() == 0


def test_round_trip_synthetic_chairs(sem):
    chairs = [generate_chair(np.random.default_rng(seed)) for seed in range(12)]
    spec = fit_spec(chairs, TreeSpec())
    assert _dicts(batch_to_trees(trees_to_batch(chairs, spec, sem), sem)) == _dicts(chairs)


def test_spec_limits_name_the_node(sem, all_trees):
    spec = fit_spec(all_trees)
    leaf = lambda: make_leaf("leg", make_box((0, 0, 0), (0.1, 0.1, 0.1)))  # noqa: E731
    wide = make_node("chair", [make_node("chair_base", [make_node("regular_leg_base", [leaf() for _ in range(11)])])])
    with pytest.raises(ValueError, match=r"chair/chair_base\[0\]/regular_leg_base\[0\]: has 11 children"):
        trees_to_batch([wide], spec._replace(max_nodes=64), sem)
    deep = make_node("chair", [make_node("chair_base", [make_node("regular_leg_base", [leaf()])])])
    with pytest.raises(ValueError, match=r"regular_leg_base\[0\]/leg\[0\]: at depth 3"):
        trees_to_batch([deep], spec._replace(max_depth=3), sem)
    unknown = make_node("chair", [make_node("chair_back", [make_leaf("cushion", leaf().box)])])
    with pytest.raises(ValueError, match="chair/chair_back/cushion"):
        trees_to_batch([unknown], spec, sem)
    with pytest.raises(ValueError, match="max_nodes"):
        trees_to_batch([star_chair()], spec._replace(max_nodes=10), sem)
    with pytest.raises(ValueError, match=r"caster\[7\]: inner node number 3 at depth 4"):
        trees_to_batch([star_chair()], spec._replace(level_width=2), sem)


def test_bucket_by_size(all_trees):
    sizes = [count_nodes(t) for t in all_trees]
    assert sizes == [13, 14, 20, 28]
    assert bucket_by_size(all_trees, [32, 16, 64]) == {16: [0, 1], 32: [2, 3]}
    with pytest.raises(ValueError, match="shape 3 .* 28 nodes, more than the largest bucket size 24"):
        bucket_by_size(all_trees, [24])


# ----------------------------------------------------------------------------- geometry and losses

def _random_boxes(rng, n):
    axes = np.linalg.qr(rng.normal(size=(n, 3, 3)))[0]
    return np.concatenate([rng.normal(size=(n, 3)) * 0.3, rng.uniform(0.05, 0.8, (n, 3)),
                           axes[:, :, 0] * 2.0, axes[:, :, 1]], axis=1).astype(np.float32)


@jax.jit
def _nearest_both_ways(points, box):
    """Fast and brute-force nearest-sample distances² and their gradients in the box."""
    fast = lambda b: boxes.nearest_sample_squared(points, b)  # noqa: E731
    brute = lambda b: jnp.min(boxes.squared_distances(points, boxes.box_points(b)), -1)  # noqa: E731
    grad = lambda f: jax.grad(lambda b: jnp.sum(f(b)))(box)  # noqa: E731
    return fast(box), brute(box), grad(fast), grad(brute)


def test_nearest_sample_matches_brute_force():
    rng = np.random.default_rng(0)
    a, b = jnp.asarray(_random_boxes(rng, 16)), jnp.asarray(_random_boxes(rng, 16))
    points = jnp.concatenate([boxes.box_points(a), jnp.asarray(rng.normal(size=(16, 50, 3)), jnp.float32)], 1)
    fast, brute, grad_fast, grad_brute = _nearest_both_ways(points, b)
    np.testing.assert_allclose(fast, brute, rtol=1e-4, atol=1e-5)
    np.testing.assert_allclose(grad_fast, grad_brute, rtol=1e-3, atol=1e-3)


@jax.jit
def _box_points_gradients(box, weights):
    """The samples and the gradient of a nonlinear function of them, through each of
    ``box_points``' two backward passes."""
    loss = lambda backward: lambda b: jnp.sum(jnp.sin(3 * boxes.box_points(b, backward)) * weights)  # noqa: E731
    return (boxes.box_points(box, "autodiff"), boxes.box_points(box, "matmul"),
            jax.grad(loss("autodiff"))(box), jax.grad(loss("matmul"))(box))


def test_box_points_matmul_backward_is_autodiffs():
    """``box_points(..., "matmul")``: the same samples, and autodiff's gradient in every box
    parameter (centre, size and both axes, unnormalised: ``_random_boxes`` doubles x)."""
    rng = np.random.default_rng(3)
    box = jnp.asarray(_random_boxes(rng, 12).reshape(3, 4, 12))
    weights = jnp.asarray(rng.normal(size=(3, 4, 150, 3)), jnp.float32)
    points, points_matmul, grad, grad_matmul = _box_points_gradients(box, weights)
    np.testing.assert_array_equal(points_matmul, points)
    scale = float(jnp.max(jnp.abs(grad)))
    np.testing.assert_allclose(grad_matmul, grad, rtol=1e-5, atol=1e-6 * scale)
    for part in (slice(0, 3), slice(3, 6), slice(6, 9), slice(9, 12)):  # each block carries gradient
        assert float(jnp.min(jnp.max(jnp.abs(grad[..., part]), -1))) > 1e-3 * scale
    with pytest.raises(ValueError, match="backward"):
        boxes.box_points(box, "finite_differences")


def test_the_losses_take_box_points_backward_from_the_config(params, batch, config):
    """``model.box_points_backward`` reaches every ``box_points`` of the loss with a gradient:
    the box loss's, the sibling and subtree terms' (one call), and the subtree symmetry's."""
    import dataclasses

    def custom_calls(cfg):  # the forward program: each custom-gradient function is one call there
        return str(jax.make_jaxpr(lambda p: loss_fn(p, batch, jax.random.key(0), cfg)[0])(params)).count(
            "custom_vjp_call")

    assert custom_calls(dataclasses.replace(config, box_points_backward="matmul")) == custom_calls(config) + 2


def test_min_along_is_the_minimum_with_its_gradient_on_the_first_one():
    """The adjacency and anchor terms' minimum: jnp.min's value, and the gradient of torch.min(x,
    dim) (all on the first of tied minima, where jnp.min splits it among them)."""
    x = jnp.asarray([[3.0, 1.0, 1.0, 2.0], [0.5, 4.0, -2.0, -2.0]])
    np.testing.assert_array_equal(boxes.min_along(x, -1), [1.0, -2.0])
    np.testing.assert_array_equal(boxes.min_along(x, 0), [0.5, 1.0, -2.0, -2.0])
    weights = jnp.asarray([1.0, 10.0])
    grad = jax.grad(lambda v: jnp.sum(weights * boxes.min_along(v, -1)))(x)
    np.testing.assert_array_equal(grad, [[0, 1, 0, 0], [0, 0, 10, 0]])
    np.testing.assert_array_equal(jax.grad(lambda v: jnp.sum(jnp.min(v, -1)))(x)[0], [0, 0.5, 0.5, 0])
    grad0 = jax.grad(lambda v: jnp.sum(boxes.min_along(v, 0)))(x)
    np.testing.assert_array_equal(grad0, [[0, 1, 0, 0], [1, 0, 1, 1]])


def test_surface_mean_is_the_area_weighted_mean():
    """Each face's 25 samples share its area: the mean is sum_f A_f mean_f(values) / sum_f A_f. The
    face of each block of 25 samples is read off the unit cube (the coordinate that is ±0.5 on
    all of them), its area is the product of the other two sizes."""
    faces = np.asarray(boxes.UNIT_CUBE).reshape(6, boxes.GRID**2, 3)
    normal_axis = [int(np.flatnonzero(np.all(np.abs(face) == 0.5, axis=0)).item()) for face in faces]
    assert sorted(normal_axis) == [0, 0, 1, 1, 2, 2]
    rng = np.random.default_rng(4)
    values = rng.uniform(size=(5, 150)).astype(np.float32)
    size = rng.uniform(0.1, 1.0, (5, 3)).astype(np.float32)
    areas = np.prod(size.astype(np.float64), axis=1, keepdims=True) / size[:, normal_axis]  # (5, 6)
    face_means = values.reshape(5, 6, -1).mean(axis=2)
    expected = np.sum(areas * face_means, axis=1) / np.sum(areas, axis=1)
    mean = jax.jit(boxes.surface_mean)
    np.testing.assert_allclose(mean(jnp.asarray(values), jnp.asarray(size)), expected, rtol=1e-5)
    # a 1 x 2 x 3 box with value 1 on its two z faces (area 2 each) of total area 2 (2 + 6 + 3): 2/11
    on_z = np.repeat(np.asarray(normal_axis) == 2, boxes.GRID**2).astype(np.float32)
    assert float(mean(jnp.asarray(on_z), jnp.asarray([1.0, 2.0, 3.0], jnp.float32))) == pytest.approx(2 / 11, rel=1e-6)


def _dense_child_decoder(params, latent, graph_valid, config, keep=None):
    """StructureNet's GNNChildDecoder written densely over all (i, j, type) slot pairs: the
    reference for the decoder's flat edge list. ``keep`` (G, C, C, T) restricts the edges."""
    p = params["child"]
    c, h = config.max_children, config.hidden_size
    feats = jax.nn.relu(latent @ p["parent"]["w"] + p["parent"]["b"]).reshape(-1, c, h)
    exists = (feats @ p["exists"]["w"] + p["exists"]["b"])[..., 0]
    pair_in = jnp.concatenate([jnp.broadcast_to(feats[:, :, None], (len(feats), c, c, h)),
                               jnp.broadcast_to(feats[:, None], (len(feats), c, c, h))], -1)
    pair = jax.nn.relu(pair_in @ p["edge_latent"]["w"] + p["edge_latent"]["b"])
    logits = pair @ p["edge_exists"]["w"] + p["edge_exists"]["b"]
    present = (exists > 0) & graph_valid[:, None]
    mask = (logits > 0) & present[:, :, None, None] & present[:, None, :, None]
    if keep is not None:
        mask = mask & keep
    mask = mask.astype(feats.dtype)
    has_edges = jnp.any(mask > 0, axis=(1, 2, 3))[:, None, None]
    degree = jnp.sum(mask, axis=(2, 3))[..., None]
    rounds = [feats]
    for layer in p["message"]:
        t = logits.shape[-1]
        one_hot = jnp.eye(t)[None, None, None] * logits[..., None]  # (G, C, C, T, T)
        inputs = jnp.concatenate([jnp.broadcast_to(feats[:, :, None, None], (len(feats), c, c, t, h)),
                                  jnp.broadcast_to(feats[:, None, :, None], (len(feats), c, c, t, h)),
                                  jnp.broadcast_to(pair[:, :, :, None], (len(feats), c, c, t, h)), one_hot], -1)
        msg = jax.nn.relu(inputs @ layer["w"] + layer["b"])  # (G, C, C, T, H)
        summed = jnp.einsum("gijt,gijth->gih", mask, msg)
        feats = jnp.where(has_edges, summed / jnp.maximum(degree, 1.0), feats)
        rounds.append(feats)
    feats = jax.nn.relu(jnp.concatenate(rounds, -1) @ p["child"]["w"] + p["child"]["b"])
    return (jax.nn.relu(feats @ p["child2"]["w"] + p["child2"]["b"]), feats @ p["sem"]["w"] + p["sem"]["b"],
            exists, logits)


@pytest.mark.parametrize("per_graph", [400, 4])
def test_decoder_edge_list_matches_dense_message_passing(per_graph):
    """With room for every edge the flat edge list is StructureNet's dense message passing
    (values and gradients); with a small budget it keeps exactly each shape's most confident
    edges."""
    config = ModelConfig(feature_size=16, hidden_size=16, message_edges_per_graph=per_graph)
    params = dec.init_decoder(jax.random.key(3), config)
    params["child"]["exists"]["b"] = params["child"]["exists"]["b"] + 2.0  # most slots present
    latent = 3 * jax.random.normal(jax.random.key(4), (2, 3, 16))  # 2 shapes x 3 graphs
    valid = jnp.array([[True, True, False], [True, True, True]])
    flat_latent, flat_valid = latent.reshape(6, 16), valid.reshape(6)
    keep = None
    if per_graph < 400:
        _, _, exists, logits = _dense_child_decoder(params, flat_latent, flat_valid, config)
        present = np.asarray((exists > 0) & flat_valid[:, None])
        edge = (np.asarray(logits) > 0) & present[:, :, None, None] & present[:, None, :, None]
        score = np.where(edge, np.asarray(logits), -np.inf).reshape(2, -1)
        assert (np.isfinite(score).sum(1) > per_graph * 3).all()  # the budget binds in both shapes
        keep = np.zeros(score.shape, bool)
        for b in range(2):
            keep[b, np.argsort(-score[b], kind="stable")[:per_graph * 3]] = True
        keep = jnp.asarray(keep.reshape(logits.shape))

    def flat(params):
        out = dec.decode_children(params, latent, valid, config)
        return tuple(x.reshape((6,) + x.shape[2:]) for x in out[:4]), out.edges_over_budget

    def dense(params):
        return tuple(_dense_child_decoder(params, flat_latent, flat_valid, config, keep)), None

    def outputs_and_gradient(fn):  # one compiled program each: the outputs and a test loss's gradient
        loss = lambda params: sum(jnp.sum(jnp.sin(x)) for x in fn(params)[0])  # noqa: E731
        return jax.jit(lambda params: (fn(params), jax.grad(loss)(params)))(params)

    ((out_flat, over_budget), g_flat), ((out_dense, _), g_dense) = (outputs_and_gradient(f) for f in (flat, dense))
    # the budget binds in both shapes exactly when it is small, and the slots say so
    np.testing.assert_array_equal(over_budget, [per_graph < 400] * 2)
    for a, b in zip(out_flat, out_dense):
        np.testing.assert_allclose(a, b, rtol=1e-5, atol=1e-5)
    for a, b in zip(jax.tree.leaves(g_flat), jax.tree.leaves(g_dense)):
        np.testing.assert_allclose(a, b, rtol=1e-4, atol=1e-4)


def test_box_loss_zero_at_ground_truth_and_matching_recovers_permutation():
    rng = np.random.default_rng(1)
    gt = jnp.asarray(_random_boxes(rng, 10))
    flipped = gt.at[:, 6:12].multiply(-1.0)  # the same boxes, axes reversed
    shifted = gt.at[:, 0].add(0.05)
    distances = jax.jit(lambda a, b: (boxes.box_distance(a, b), boxes.anchor_distance(a, b)))
    for same in (gt, flipped):
        box_d, anchor_d = distances(same, gt)
        assert float(jnp.max(box_d)) < 1e-6 and float(jnp.max(anchor_d)) < 1e-6
    assert float(jnp.min(distances(shifted, gt)[0])) > 1e-4
    holder = rng.permutation(10)  # slot s predicts ground-truth child holder[s] exactly
    exists = jnp.arange(10) < 7  # children 7..9 are padding
    gt_to_slot = np.asarray(jax.jit(match_children)(gt[None], exists[None], gt[holder][None])[0])
    np.testing.assert_array_equal(gt_to_slot[:7], np.argsort(holder)[:7])
    assert sorted(gt_to_slot.tolist()) == list(range(10))


def test_existence_aware_matching_takes_the_slot_the_existence_loss_prefers():
    """``match_existence``: a child whose box two slots predict almost equally well (box costs
    d and d + e) goes to the slot whose existence logit is higher by more than e / ratio, the
    existence BCE it saves (-l_j a slot); with the box cost alone (StructureNet's) to the
    closer slot: the flip sits between 0.5 and 1.5 times e / ratio, so sign and ratio both count."""
    gt = jnp.asarray(_random_boxes(np.random.default_rng(4), 2))
    near = gt.at[0, 0].add(0.01)   # slot 0 predicts child 0 a little off ...
    far = gt.at[0, 0].add(0.02)    # ... slot 1 further off; slot 2 predicts child 1 exactly
    slots = jnp.stack([near[0], far[0], gt[1]])[None]
    children = jnp.concatenate([gt, jnp.asarray(_random_boxes(np.random.default_rng(5), 1))])[None]
    exists = jnp.asarray([[True, True, False]])
    match = jax.jit(match_children, static_argnums=4)
    assert np.asarray(match(children, exists, slots))[0, :2].tolist() == [0, 2]
    d = boxes.box_distance_value(slots[0, :2], gt[0][None].repeat(2, 0))
    margin = float(d[1] - d[0])  # slot 1's extra box cost for child 0
    assert margin > 0
    ratio = 0.05  # loss_weight_exists / loss_weight_box
    for gap, expected in ((1.5 * margin / ratio, 1), (0.5 * margin / ratio, 0)):
        logits = jnp.asarray([[0.0, gap, 3.0]])  # slot 1 believed to exist by `gap` nats more
        assert np.asarray(match(children, exists, slots, logits, ratio))[0, 0] == expected, gap
    config = ModelConfig()
    assert not config.match_existence  # StructureNet's box cost by default


@jax.jit
def _recovered_map_error(affine, box_a, edge_type):
    box_b = boxes.map_box(affine, box_a)
    return boxes.mapped_chamfer(boxes.symmetry_map(box_a, box_b, edge_type), box_a, box_b)


@pytest.mark.parametrize("edge_type", [1, 2, 3])
def test_symmetry_maps_carry_a_onto_b(edge_type):
    rng = np.random.default_rng(2)
    a = _random_boxes(rng, 1)[0]
    if edge_type == 1:  # 72° about a tilted axis through a pivot
        n = np.array([0.2, 1.0, 0.1]) / np.linalg.norm([0.2, 1.0, 0.1])
        k = np.array([[0, -n[2], n[1]], [n[2], 0, -n[0]], [-n[1], n[0], 0]])
        lin = np.eye(3) + np.sin(1.2566) * k + (1 - np.cos(1.2566)) * k @ k
        shift = (np.eye(3) - lin) @ np.array([0.1, 0.0, 0.3])
    elif edge_type == 2:
        lin, shift = np.eye(3), np.array([0.5, 0.1, 0.0])
    else:
        d = np.array([1.0, 0.0, 0.0])
        lin, shift = np.eye(3) - 2 * np.outer(d, d), np.zeros(3)
        a[6:12] = [1, 0, 0, 0, 1, 0]  # an axis-aligned box reflects onto a box
    affine = jnp.asarray(np.concatenate([lin, shift[:, None]], 1), jnp.float32)
    to_b, to_a = _recovered_map_error(affine, jnp.asarray(a), edge_type)
    assert float(jnp.max(to_b)) < 1e-8 and float(jnp.max(to_a)) < 1e-8


def test_subtree_terms_match_brute_force(sem):
    """Subtree adjacency (closest leaf samples) and symmetry (mapped descendants' chamfer)
    against all-pairs sample distances, on perturbed boxes of the armchair."""
    chair = armchair()
    b = trees_to_batch([chair], fit_spec([chair]), sem)
    assert b.adj_exists.sum() > 0 and b.sub_exists.sum() == 1
    rng = np.random.default_rng(5)
    node_box = jnp.asarray(b.node_box + rng.normal(0, 0.02, b.node_box.shape), jnp.float32)

    @jax.jit
    def terms(node_box):
        fake = losses.TeacherForced(*([None] * 8))._replace(node_box=node_box)
        _, _, maps = losses.edge_maps(fake, b)
        return (losses.subtree_adjacency(fake, b)[0], losses.subtree_symmetry(fake, b, maps)[0], maps,
                boxes.box_points(node_box[0]))

    adj, sym, maps, points = terms(node_box)
    adj, sym, points = float(adj), float(sym), np.asarray(points, np.float64)  # points (N, 150, 3)
    def d2(p, q):
        return np.sum((p[:, None] - q[None]) ** 2, -1)
    expected_adj = 0.0
    for t in np.flatnonzero(b.adj_exists[0]):
        pairs = np.flatnonzero(b.adj_pair_term[0] == t)
        expected_adj += 2 * min(d2(points[b.adj_pair_a[0, k]], points[b.adj_pair_b[0, k]]).min() for k in pairs)
    (t,) = np.flatnonzero(b.sub_exists[0])
    side_a, side_b = (n[n >= 0] for n in (b.sub_nodes_a[0, t], b.sub_nodes_b[0, t]))
    mapped = np.asarray(jax.jit(lambda m, x: boxes.box_points(boxes.map_box(m, x)))(maps[0, b.sub_edge[0, t]],
                                                                                    node_box[0, side_a]))
    pa, pb = mapped.reshape(-1, 3), points[side_b].reshape(-1, 3)
    d = d2(pa, pb)
    expected_sym = (d.min(1).mean() + d.min(0).mean()) * b.sub_weight[0, t]
    np.testing.assert_allclose(adj, expected_adj, rtol=1e-4, atol=1e-7)
    np.testing.assert_allclose(sym, expected_sym, rtol=1e-3, atol=1e-7)


def test_sibling_losses_vanish_on_exact_ground_truth(sem):
    chair = simple_chair()
    b = trees_to_batch([chair], fit_spec([chair]), sem)
    fake = losses.TeacherForced(*([None] * 8))

    @jax.jit
    def sibling(node_box):
        return losses.sibling_losses(b, *losses.edge_maps(fake._replace(node_box=node_box), b))

    gt = jnp.asarray(b.node_box, jnp.float32)
    exact = sibling(gt)
    assert float(exact["sym"][0]) < 1e-8  # the legs are exactly TRANS / REF symmetric
    adj_edge = int(np.flatnonzero((b.edge_type[0] == 0) & (b.edge_graph[0] > 0) & b.edge_exists[0])[0])
    moved = sibling(gt.at[0, b.edge_node_a[0, adj_edge], 0].add(-0.2))  # pull that leg off the stretcher
    assert float(moved["adj"][0]) > float(exact["adj"][0]) + 1e-2
    # the reflection plane follows the boxes (as StructureNet's compute_sym); only the
    # now oblique plane's effect on the boxes' orientation is left to penalise
    assert float(moved["sym"][0]) > 1e-5


# ----------------------------------------------------------------------------- the model

def test_shapes_and_dtypes(params, batch, config, eval_step):
    mu, logvar = _encode(params, batch, config)
    assert mu.shape == logvar.shape == (3, config.feature_size) and mu.dtype == jnp.float32
    metrics = eval_step(params, batch, jax.random.key(0))
    expected = {"box", "anchor", "leaf", "exists", "semantic", "edge_exists", "kldiv", "sym", "adj", "recon", "total"}
    assert expected <= set(metrics) and all(np.isfinite(float(v)) for v in metrics.values())
    assert metrics["total"].dtype == jnp.float32
    # kldiv is beta = 0.05 times StructureNet's KL, -sum(1 + logvar - mu^2 - exp(logvar)) (not halved),
    # averaged over the 3 shapes; recon sums the eight reconstruction terms, total adds the KL
    mu, logvar = np.asarray(mu, np.float64), np.asarray(logvar, np.float64)
    kl = -np.sum(1 + logvar - mu**2 - np.exp(logvar), axis=1)
    assert float(metrics["kldiv"]) == pytest.approx(0.05 * kl.mean(), rel=1e-5)
    recon = sum(float(metrics[name]) for name in ("box", "anchor", "leaf", "exists", "semantic", "edge_exists",
                                                  "sym", "adj"))
    assert float(metrics["recon"]) == pytest.approx(recon, rel=1e-6)
    assert float(metrics["total"]) == pytest.approx(recon + float(metrics["kldiv"]), rel=1e-6)


def test_loss_invariant_to_child_order(params, trees, spec, sem, eval_step):
    rng = np.random.default_rng(3)
    original = eval_step(params, trees_to_batch(trees, spec, sem), jax.random.key(5))
    for _ in range(2):
        mixed = [shuffled(t, rng) for t in trees]
        other = eval_step(params, trees_to_batch(mixed, spec, sem), jax.random.key(5))
        for name in ("total", "box", "exists", "semantic", "edge_exists", "sym", "adj"):
            np.testing.assert_allclose(float(other[name]), float(original[name]), rtol=2e-4, atol=1e-6, err_msg=name)


def test_padding_shapes_are_ignored(params, trees, spec, sem, config, eval_step):
    padded = trees_to_batch(trees[:1], spec, sem, batch_size=3)
    garbage = trees_to_batch(trees, spec, sem)
    garbage = garbage._replace(shape_valid=padded.shape_valid)  # rows 2, 3 hold data but are invalid
    clean, dirty = eval_step(params, padded, jax.random.key(5)), eval_step(params, garbage, jax.random.key(5))
    for name in clean:
        np.testing.assert_allclose(float(dirty[name]), float(clean[name]), rtol=1e-5, err_msg=name)
    mu, logvar = _encode(params, padded, config)
    kl = -jnp.sum(1 + logvar - mu**2 - jnp.exp(logvar), axis=1)
    np.testing.assert_allclose(float(clean["kldiv"]), 0.05 * float(kl[0]), rtol=1e-4)


def test_nan_guard_skips_the_update(trained, config, batch):
    state, _, step = trained
    poisoned = batch._replace(node_box=np.where(batch.node_exists[..., None], np.nan, batch.node_box))
    new_state, metrics = step(state, poisoned)
    assert int(metrics["skipped"]) == 1 and int(new_state.n_skipped) == 1
    assert int(new_state.step) == int(state.step) + 1
    unchanged = jax.tree.map(lambda a, b: bool(jnp.all(a == b)), (state.params, state.opt_state),
                             (new_state.params, new_state.opt_state))
    assert all(jax.tree.leaves(unchanged))
    newer, metrics = step(new_state, batch)
    assert int(metrics["skipped"]) == 0 and int(newer.n_skipped) == 1
    moved = jax.tree.map(lambda a, b: bool(jnp.all(a == b)), state.params, newer.params)
    assert not all(jax.tree.leaves(moved))


def test_config_dict_round_trip():
    config = ModelConfig(feature_size=64, loss_weight_kldiv=0.1)
    assert ModelConfig.from_dict(config.to_dict()) == config
    assert ModelConfig().loss_weights() == {"box": 20.0, "anchor": 10.0, "leaf": 1.0, "exists": 1.0,
                                            "semantic": 0.1, "edge_exists": 1.0, "kldiv": 0.05,
                                            "sym": 1.0, "adj": 1.0}
    with pytest.raises(ValueError, match="feature_sise"):
        ModelConfig.from_dict({"feature_sise": 3})


@pytest.mark.slow
def test_overfit_drives_reconstruction_down(trained):
    state, history, _ = trained
    first = np.mean([h["recon"] for h in history[:5]])
    # the median of the last 50 steps: Adam at this learning rate has the odd spike when
    # a matching flips
    last = np.median([h["recon"] for h in history[-50:]])
    # measured: 227 -> 4.5 (an autoencoder: 49 -> 0.5 in 1500 steps; with StructureNet's
    # box-only matching 61 -> 12, where it stops)
    assert last < first / 30, (first, last)
    assert all(h["skipped"] == 0 for h in history)
    assert "probe" in history[-1]  # the extra_loss hook reports its metrics


@pytest.mark.slow
def test_overfit_shapes_reconstruct_to_distinct_trees(trained, config, batch, trees):
    """The decoder must read the code, and fit what it reads: the three chairs' posterior means
    decode to three trees with the data's leaf counts (6 / 7 / 11; measured on an AMD EPYC, init
    seed 1: 7 / 7 / 11, two trees, at steps 750 to 1250, 6 / 6 / 11 at 1500, these three from 1750
    to 3000). With PyTorch's init the three codes are nearly collinear (|mu| ratios 1.00 /
    1.08 / 1.04) and all decode to one 7-leaf tree. With StructureNet's box-only matching
    (``match_existence`` off; an autoencoder) the trees differ but their leaf counts wander from one
    checkpoint to the next (every 250 steps from 1500 to 3000: 8/8/9, 5/7/4, 11/3/12, 5/8/10,
    3/3/11, 8/10/12, 4/9/9): children change slot in half the steps, and the loss stops near 12."""
    state, _, _ = trained
    recon = reconstruct(state.params, batch, config)
    assert len({structure_signature(r) for r in recon}) == 3
    assert [sum(1 for _ in iter_leaves(r)) for r in recon] == [sum(1 for _ in iter_leaves(t)) for t in trees] == [6, 7, 11]


@pytest.mark.slow
def test_posterior_is_not_collapsed_after_a_short_training_on_distinct_shapes(trained, config, batch):
    """A VAE trained on three distinct chairs, with the quick config's settings (He init, a
    narrow initial posterior, KL warm-up) and existence-aware matching, must keep codes that tell
    them apart: every posterior at least 1 nat (KL) from the others', so a code drawn for one
    chair is at least e times likelier under its own posterior on average (the distinct free
    decodings of their means: the test above). Counting "active units", Var over shapes of
    mu_d > 0.01, was misleading here: 0 to 13 of them come and go between checkpoints of runs
    whose posteriors overlap to 0.01-0.07 nats.

    Measured on an AMD EPYC, init seed 1: the closest two posteriors 0.06 nats apart at step 500,
    0.02 at 750, 0.05 at 1000, 0.12 at 1250, 5.0 at 1500, 13.6 at 1750, 16.9 at 2000
    (``N_OVERFIT_STEPS``; seeds 2 and 3: 38.7 and 14.9 at 2000);
    with StructureNet's box-only matching 0.001 nats and two trees at 1000 steps, 0.009 nats and
    one tree at 500 (this test was a strict xfail on it)."""
    state, _, _ = trained
    mu, logvar = (np.asarray(a) for a in _encode(state.params, batch, config))
    assert posterior_statistics(mu, logvar)["min_pairwise_kl"] >= 1.0


def _check_valid(tree: Node, sem) -> None:
    again = shape_from_dict(shape_to_dict(tree))  # raises on an invalid hierarchy
    assert shape_to_dict(again) == shape_to_dict(tree)
    for path, node in iter_nodes(tree):
        assert np.all(node.box[3:6] > 0), path
        x, y = node.box[6:9], node.box[9:12]
        assert abs(np.linalg.norm(x) - 1) < 1e-9 and abs(np.dot(x, y)) < 1e-9, path
        labels = [p.rsplit("[", 1)[0].rsplit("/", 1)[-1] for p in path.split("/")]
        label_id(sem, labels[:-1], node.label)
        for e in node.edges:
            assert 0 <= e.part_a < len(node.children) and 0 <= e.part_b < len(node.children)


@pytest.mark.slow
def test_sampling_and_reconstruction_give_valid_hierarchies(trained, config, batch, sem, trees):
    state, _, _ = trained
    recon = reconstruct(state.params, batch, config)
    assert len(recon) == 3
    for tree in recon:
        _check_valid(tree, sem)
    assert all(r.label == "chair" and not r.is_leaf for r in recon)
    z = jax.random.normal(jax.random.key(7), (6, config.feature_size))
    decoded = jax.jit(decode, static_argnums=2)(state.params, z, config)
    sampled = decoded_to_trees(decoded, sem)
    assert len(sampled) == 6
    for tree in sampled:
        _check_valid(tree, sem)
        assert count_nodes(tree) <= config.decode_max_nodes


def test_kl_scale_weights_only_the_kl_in_the_minimised_total(params, batch, scaled_loss):
    """The warm-up factor multiplies β·KL in ``total`` and nothing else; ``kldiv`` is reported at
    full weight."""
    key = jax.random.key(3)
    full = {k: float(v) for k, v in scaled_loss(params, batch, key, 1.0).items()}
    quarter = {k: float(v) for k, v in scaled_loss(params, batch, key, 0.25).items()}
    assert full["kldiv"] > 0
    assert quarter["recon"] == pytest.approx(full["recon"], rel=1e-6)
    assert quarter["kldiv"] == pytest.approx(full["kldiv"], rel=1e-6)
    assert full["total"] == pytest.approx(full["recon"] + full["kldiv"], rel=1e-6)
    assert quarter["total"] == pytest.approx(full["recon"] + 0.25 * full["kldiv"], rel=1e-6)

"""Training infrastructure: configs, checkpoints, the loop (resume is bit-exact), metrics, CLI."""

from __future__ import annotations

import csv
import dataclasses
import json
import os
import signal

import numpy as np
import pytest
import yaml
from scipy.spatial import cKDTree

from jaxstruct.eval import metrics as M
from jaxstruct.io import load_shape
from jaxstruct.shape import Edge, count_nodes, make_box, make_leaf, make_node
from jaxstruct.train import checkpoint as ckpt
from jaxstruct.train import input_pipeline as pipeline
from jaxstruct.train.config import ConfigError, config_to_dict, default_config, load_config

REPO = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
CONFIGS = os.path.join(REPO, "configs")
# tiny runs of a few steps each, compiled anew for each config: XLA's optimisations off (conftest)
COMPILE_BOUND = True
EXAMPLE = os.path.join(REPO, "tests", "data", "partnet_chair_example.json")

from tiny_runs import FORK_STEP, SMOKE, TINY, metrics_rows, tiny_config as make_tiny_config  # noqa: E402


def _one_line_error(capsys) -> str:
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "Traceback" not in err, err
    return err


def _cli(argv: list[str]) -> int:
    from jaxstruct.cli import main

    return main(argv)


# ----------------------------------------------------------------------------- config

def test_synthetic_chair_yaml_is_the_embedded_default():
    assert load_config(os.path.join(CONFIGS, "synthetic_chair.yaml")) == default_config()
    assert load_config(None) == default_config()
    config = default_config()
    assert (config.model.feature_size, config.model.hidden_size) == (256, 256)
    t = config.train
    assert (t.lr, t.lr_decay_by, t.lr_decay_every, t.weight_decay, t.batch_size) == (1e-3, 0.9, 500, 0.0, 32)
    # StructureNet's init and plain KL by default; He init and a KL warm-up one override away
    assert (config.model.encoder_init, config.model.decoder_init, t.kl_warmup_steps) == ("torch", "torch", 0)
    ours = load_config(None, ["model.encoder_init=he", "model.decoder_init=he", "train.kl_warmup_steps=500"])
    assert (ours.model.encoder_init, ours.model.decoder_init, ours.train.kl_warmup_steps) == ("he", "he", 500)


def test_learning_rate_schedules_step_is_structurenets_and_cosine_ends_at_its_fraction():
    from jaxstruct.train.loop import schedule_settings
    from jaxstruct.train.step import learning_rate_schedule

    step = learning_rate_schedule(*schedule_settings(default_config(), 10_000))
    np.testing.assert_allclose([step(499), step(500), step(1499), step(1500)], [1e-3, 9e-4, 8.1e-4, 7.29e-4], rtol=1e-6)
    config = load_config(None, ["train.lr_schedule=cosine", "train.lr_final_fraction=0.1"])
    cosine = learning_rate_schedule(*schedule_settings(config, 1000))
    np.testing.assert_allclose([cosine(0), cosine(500), cosine(1000), cosine(3000)], [1e-3, 5.5e-4, 1e-4, 1e-4],
                               rtol=1e-6)
    with pytest.raises(ConfigError, match="train.lr_schedule"):
        load_config(None, ["train.lr_schedule=linear"])
    with pytest.raises(ConfigError, match="train.lr_cooldown_steps"):
        load_config(None, ["train.lr_cooldown_steps=-1"])
    with pytest.raises(ConfigError, match="sample.prior"):
        load_config(None, ["sample.prior=uniform"])


def test_a_final_decay_takes_the_staircase_linearly_to_zero_and_ties_the_schedule_to_the_run_length():
    """``train.lr_cooldown_steps``: the staircase as it is up to the last N steps of the run,
    then a straight line from its rate there to 0 at the run's last step (2e-3, decay 0.9 every
    500: 2e-3 * 0.9^5 = 1.18098e-3 at step 2500 of 3200)."""
    from jaxstruct.train.config import training_differences
    from jaxstruct.train.loop import schedule_settings
    from jaxstruct.train.step import learning_rate_schedule

    config = load_config(None, ["train.lr=2e-3", "train.lr_cooldown_steps=700"])
    lr = learning_rate_schedule(*schedule_settings(config, 3200))
    stair = learning_rate_schedule(*schedule_settings(load_config(None, ["train.lr=2e-3"]), 3200))
    steps = [0, 1900, 2499, 2500, 2850, 3199, 3200]
    np.testing.assert_allclose([lr(s) for s in steps],
                               [2e-3, 2e-3 * 0.9 ** 3, 2e-3 * 0.9 ** 4, 1.18098e-3, 1.18098e-3 / 2, 1.18098e-3 / 700, 0.0],
                               rtol=1e-5, atol=1e-12)
    assert [float(lr(s)) for s in steps[:3]] == [float(stair(s)) for s in steps[:3]]
    # a cooldown longer than the run: one straight line from train.lr
    whole = learning_rate_schedule(*schedule_settings(config, 500))
    np.testing.assert_allclose([whole(0), whole(250), whole(500)], [2e-3, 1e-3, 0.0], rtol=1e-6, atol=1e-12)
    # the run's length now changes what it trains: train.epochs may no longer change on resume ...
    longer = load_config(None, ["train.lr=2e-3", "train.lr_cooldown_steps=700", "train.epochs=60"])
    assert training_differences(config, longer) == ["train.epochs"]
    # ... but a staircase run may be continued with a final decay of its new length
    assert training_differences(load_config(None, ["train.lr=2e-3"]), longer) == ["train.lr_cooldown_steps"]


def test_partnet_and_smoke_configs_load():
    partnet = load_config(os.path.join(CONFIGS, "partnet_chair.yaml"))
    assert partnet.data.source == "files"
    assert partnet.data.train_split == "train_no_other_less_than_10_parts.txt"
    assert partnet.data.val_split == "val_no_other_less_than_10_parts.txt"
    assert partnet.train.epochs == 200
    smoke = load_config(os.path.join(CONFIGS, "smoke.yaml"))
    assert smoke.data.source == "synthetic" and 100 <= smoke.data.n <= 1000
    quick = load_config(os.path.join(CONFIGS, "quick_chair.yaml"))
    assert (quick.data.n, quick.data.n_parts, quick.data.bucket_sizes) == (1000, 14, (26,))
    assert quick.data.test_split == "test_no_other_less_than_10_parts.txt"
    assert (quick.model.encoder_init, quick.model.decoder_init, quick.train.kl_warmup_steps) == ("he", "he", 500)
    assert (quick.model.posterior_logvar_init, quick.model.feature_size, quick.train.epochs) == (-6.0, 128, 76)
    assert quick.sample.prior == "fitted" and default_config().sample.prior == "standard" and quick.train.lr == 2e-3
    assert quick.model.loss_weight_kldiv == 0.01 and default_config().model.loss_weight_kldiv == 0.05
    assert quick.model.box_points_backward == "matmul" and default_config().model.box_points_backward == "autodiff"
    # one override string away from StructureNet's settings at the same sizes
    sn = load_config(os.path.join(CONFIGS, "quick_chair.yaml"), QUICK_STRUCTURENET_OVERRIDES)
    assert (sn.model.encoder_init, sn.model.decoder_init, sn.model.posterior_logvar_init,
            sn.train.kl_warmup_steps, sn.sample.prior, sn.train.lr) == ("torch", "torch", None, 0, "standard", 1e-3)
    # ... and the model section is StructureNet's (the default's) but for the sizes
    structurenet = default_config().model
    assert dataclasses.replace(sn.model, feature_size=structurenet.feature_size, hidden_size=structurenet.hidden_size,
                               decode_max_nodes=structurenet.decode_max_nodes,
                               decode_level_width=structurenet.decode_level_width) == structurenet


def test_our_default_data_config_is_the_default_with_the_runs_overrides():
    """configs/synthetic_chair_ours.yaml: the embedded default with exactly the overrides of the
    README's feature-128 free-bits run on the default data (``runs/default_ours_f128_fb1``)."""
    ours = load_config(os.path.join(CONFIGS, "synthetic_chair_ours.yaml"))
    as_run = load_config(os.path.join(CONFIGS, "synthetic_chair.yaml"), [
        "model.feature_size=128", "model.hidden_size=128", "model.encoder_init=he", "model.decoder_init=he",
        "model.posterior_logvar_init=-6", "model.kl_free_nats=1.0", "train.kl_warmup_steps=500", "train.lr=2e-3",
        "sample.prior=fitted"])
    assert ours == as_run and ours != default_config()
    assert (ours.data, ours.train.epochs) == (default_config().data, 30)


# the README's StructureNet-settings run of the quick chairs
QUICK_STRUCTURENET_OVERRIDES = ["model.encoder_init=torch", "model.decoder_init=torch",
                                "model.posterior_logvar_init=null", "model.loss_weight_kldiv=0.05",
                                "train.kl_warmup_steps=0", "train.lr=1e-3", "sample.prior=standard",
                                "model.box_points_backward=autodiff"]


def test_physics_configs_extend_their_base_and_turn_physics_on():
    assert not default_config().physics.enabled  # StructureNet's configs: off
    for name, base in (("quick_chair_physics", "quick_chair"), ("partnet_chair_physics", "partnet_chair")):
        on = load_config(os.path.join(CONFIGS, f"{name}.yaml"))
        off = load_config(os.path.join(CONFIGS, f"{base}.yaml"))
        assert on.physics.enabled and not off.physics.enabled
        # the measured recipe (README): the paper's MOI weight, HP at 0.1, gaps within reach closed
        assert (on.physics.w_moi, on.physics.w_hp, on.physics.fraction) == (1.0, 0.1, 1.0)
        assert (on.physics.reach, on.physics.w_gap, on.physics.decoding) == (0.08, 0.5, "posterior")
        assert on.physics.w_hover_gap == 10.0  # each hovering cluster's closest gap closed (README)
        assert on.physics.start_step % on.train.checkpoint_every == 0  # the experiment forks there
        # a parameter average for both of the experiment's models, sampled from the training
        # chairs' posteriors (README)
        assert (on.train.ema_decay, off.train.ema_decay) == (0.99, 0.0)
        assert on.sample.prior == "aggregate" and off.sample.prior != "aggregate"
        longer = {"quick_chair_physics": 88}.get(name, off.train.epochs)  # a longer physics phase at the end
        # the quick experiment keeps StructureNet's KL weight, with which it was measured (README)
        beta = {"quick_chair_physics": 0.05}.get(name, off.model.loss_weight_kldiv)
        backward = {"quick_chair_physics": "autodiff"}.get(name, off.model.box_points_backward)  # ... and gradient
        assert (on.data, on.model, on.train) == (off.data, dataclasses.replace(off.model, loss_weight_kldiv=beta,
                                                                               box_points_backward=backward),
                                                 dataclasses.replace(off.train, ema_decay=0.99, epochs=longer))


def test_extends_merges_sections_and_reports_cycles(tmp_path):
    (tmp_path / "base.yaml").write_text("train:\n  epochs: 7\n  lr: 2.0e-3\nmodel:\n  feature_size: 64\n")
    (tmp_path / "child.yaml").write_text("extends: base\ntrain:\n  epochs: 9\n")
    child = load_config(str(tmp_path / "child.yaml"), ["model.hidden_size=32"])
    assert (child.train.epochs, child.train.lr, child.model.feature_size, child.model.hidden_size) == (9, 2e-3, 64, 32)
    (tmp_path / "a.yaml").write_text("extends: b.yaml\n")
    (tmp_path / "b.yaml").write_text("extends: a\n")
    with pytest.raises(ConfigError, match="cycle"):
        load_config(str(tmp_path / "a.yaml"))
    (tmp_path / "orphan.yaml").write_text("extends: missing\n")
    with pytest.raises(ConfigError, match="missing.yaml: cannot read config .*extended by"):
        load_config(str(tmp_path / "orphan.yaml"))


def test_overrides_are_yaml_scalars_checked_against_the_schema():
    config = load_config(os.path.join(CONFIGS, "smoke.yaml"),
                         ["train.lr=1e-4", "data.bucket_sizes=[8, 24]", "model.feature_size=16",
                          "train.max_steps=null", "train.max_steps=7", "model.variational=false",
                          "train.weight_decay=0"])
    assert config.train.lr == 1e-4 and isinstance(config.train.lr, float)
    assert config.data.bucket_sizes == (8, 24)
    assert config.model.feature_size == 16 and config.model.variational is False
    assert config.train.max_steps == 7
    assert config.train.weight_decay == 0.0 and isinstance(config.train.weight_decay, float)
    assert config.data.n == 300  # untouched keys keep the file's values


@pytest.mark.parametrize("text, expected", [
    ("train:\n  lrr: 1\n", "unknown key 'train.lrr'"),
    ("optim:\n  lr: 1\n", "unknown section 'optim'"),
    ("model:\n  feature_sise: 3\n", "unknown key 'model.feature_sise'"),
    ("train:\n  lr: fast\n", "'train.lr' must be a number"),
    ("train:\n  epochs: 1.5\n", "'train.epochs' must be an integer"),
    ("train: [1, 2]\n", "section 'train' must be a mapping"),
    ("train:\n  lr: [1\n", "YAML syntax error"),
    ("data:\n  source: web\n", "'data.source' must be one of"),
])
def test_config_file_errors_name_the_file_and_key(tmp_path, text, expected):
    path = tmp_path / "bad.yaml"
    path.write_text(text)
    with pytest.raises(ConfigError) as info:
        load_config(path)
    message = str(info.value)
    assert "\n" not in message and str(path) in message and expected in message, message


@pytest.mark.parametrize("override, expected", [
    ("train.lrr=1", "unknown key 'train.lrr'"),
    ("lr=1", "expected section.key=value"),
    ("train.batch_size=many", "'train.batch_size' must be an integer"),
    ("train.batch_size=0", "'train.batch_size' must be at least 1"),
    ("model.encoder_init=xavier", "'model.encoder_init' must be one of he, torch"),
    ("train.kl_warmup_steps=-1", "'train.kl_warmup_steps' must be non-negative"),
    ("train.kl_warmup_fraction=1.5", "'train.kl_warmup_fraction' must be in [0, 1] (0: off)"),
    ("model.posterior_logvar_init=-50", "'model.posterior_logvar_init' must be null or a number in [-20, 5]"),
    ("train.ema_decay=1", "'train.ema_decay' must be in [0, 1) (0: off)"),
])
def test_override_errors_name_the_override(override, expected):
    with pytest.raises(ConfigError) as info:
        load_config(os.path.join(CONFIGS, "smoke.yaml"), [override])
    assert "\n" not in str(info.value) and expected in str(info.value)
    assert override in str(info.value) or "smoke.yaml" in str(info.value)


def test_missing_config_file(tmp_path):
    with pytest.raises(ConfigError, match="nope.yaml: cannot read config"):
        load_config(tmp_path / "nope.yaml")


def test_saved_config_round_trips(tmp_path):
    from jaxstruct.train.config import save_config

    config = load_config(os.path.join(CONFIGS, "smoke.yaml"), ["train.lr=3e-4"])
    save_config(config, tmp_path / "config.yaml")
    assert load_config(tmp_path / "config.yaml") == config
    assert config_to_dict(load_config(tmp_path / "config.yaml")) == config_to_dict(config)


def _without_key(path, section: str, key: str) -> None:
    """Rewrite a saved config file as one written before ``section.key`` existed."""
    with open(path) as f:
        data = yaml.safe_load(f)
    del data[section][key]
    with open(path, "w") as f:
        yaml.safe_dump(data, f)


def test_unset_training_keys_are_the_training_keys_a_saved_file_lacks(tmp_path):
    from jaxstruct.train.config import save_config, unset_training_keys

    path = tmp_path / "config.yaml"
    save_config(load_config(os.path.join(CONFIGS, "smoke.yaml")), path)
    assert unset_training_keys(path) == []
    _without_key(path, "model", "box_points_backward")
    _without_key(path, "train", "epochs")         # resumable: may differ anyway
    _without_key(path, "sample", "prior")         # how a model is sampled, not trained
    _without_key(path, "physics", "w_moi")        # physics is off in this config
    _without_key(path, "data", "bucket_sizes")
    assert unset_training_keys(path) == ["data.bucket_sizes", "model.box_points_backward"]
    # a shipped config sets few keys; one that extends another inherits its keys as set
    physics = unset_training_keys(os.path.join(CONFIGS, "quick_chair_physics.yaml"))
    assert "physics.w_moi" not in physics and "model.box_points_backward" not in physics
    assert "model.feature_size" not in physics and "physics.exact" in physics and "sample.prior" not in physics


# ----------------------------------------------------------------------------- checkpoints

def _example_tree():
    import jax
    import jax.numpy as jnp
    import optax

    params = {"enc": {"w": jnp.arange(12.0).reshape(3, 4), "b": jnp.zeros(4)}, "dec": [jnp.ones(2), jnp.eye(2)]}
    optimizer = optax.adam(1e-3)
    state = optimizer.init(params)
    state = optimizer.update(params, state, params)[1]
    return {"step": jnp.asarray(5, jnp.int32), "params": params, "opt_state": state,
            "rng": jax.random.key(7), "raw_rng": jax.random.PRNGKey(3), "count": 3, "scale": 0.5}


def _leaves_equal(a, b) -> bool:
    import jax

    def host(x):
        if hasattr(x, "dtype") and jax.dtypes.issubdtype(x.dtype, jax.dtypes.prng_key):
            return np.asarray(jax.random.key_data(x))
        return np.asarray(x)

    la, lb = jax.tree.leaves(a), jax.tree.leaves(b)
    return (jax.tree.structure(a) == jax.tree.structure(b) and len(la) == len(lb)
            and all(host(x).dtype == host(y).dtype and np.array_equal(host(x), host(y)) for x, y in zip(la, lb)))


def test_checkpoint_round_trip_is_exact(tmp_path):
    tree = _example_tree()
    rng = np.random.default_rng(11)
    rng.random(3)
    meta = {"position": {"epoch": 2, "rng": pipeline.generator_state(rng)}, "note": "x"}
    path = ckpt.save_checkpoint(tmp_path, 5, tree, meta)
    assert os.path.basename(path) == "step_00000005"
    assert sorted(os.listdir(path)) == [ckpt.ARRAYS_FILE, ckpt.TREE_FILE]
    restored, restored_meta = ckpt.load_pytree(path, like=tree)
    assert _leaves_equal(restored, tree)
    assert restored_meta["step"] == 5 and restored_meta["note"] == "x"
    again = pipeline.generator_from_state(restored_meta["position"]["rng"])
    assert np.array_equal(again.random(4), rng.random(4))
    plain, _ = ckpt.load_pytree(path)  # without a template: nested dicts and lists
    assert np.array_equal(plain["params"]["enc"]["w"], tree["params"]["enc"]["w"])
    assert plain["count"] == 3 and plain["scale"] == 0.5


def test_latest_checkpoint_keep_and_partial_writes(tmp_path):
    tree = {"w": np.ones(3, np.float32)}
    assert ckpt.latest_checkpoint(tmp_path) is None
    for step in (3, 6, 9, 12):
        ckpt.save_checkpoint(tmp_path, step, tree, {}, keep=2)
    assert [s for s, _ in ckpt.list_checkpoints(tmp_path)] == [9, 12]
    # an interrupted write (no tree.json yet) and a stray temporary directory are ignored
    os.makedirs(tmp_path / "checkpoints" / "step_00000099")
    os.makedirs(tmp_path / "checkpoints" / ".tmp-step_00000100-1")
    assert ckpt.latest_checkpoint(tmp_path).endswith("step_00000012")
    assert ckpt.resolve_checkpoint(tmp_path) == ckpt.latest_checkpoint(tmp_path)
    assert ckpt.resolve_checkpoint(tmp_path / "checkpoints" / "step_00000009" / ckpt.TREE_FILE).endswith("step_00000009")


def test_checkpoint_mismatch_is_one_line(tmp_path):
    path = ckpt.save_checkpoint(tmp_path, 1, {"w": np.ones(3, np.float32)}, {})
    with pytest.raises(ckpt.CheckpointError, match="shape"):
        ckpt.load_pytree(path, like={"w": np.ones(4, np.float32)})
    with pytest.raises(ckpt.CheckpointError, match="holds 1 arrays"):
        ckpt.load_pytree(path, like={"w": np.ones(3, np.float32), "v": np.ones(1)})
    os.makedirs(tmp_path / "empty")
    with pytest.raises(ckpt.CheckpointError, match="no checkpoint here"):
        ckpt.resolve_checkpoint(tmp_path / "empty")
    with pytest.raises(ckpt.CheckpointError, match="no such file"):
        ckpt.resolve_checkpoint(tmp_path / "missing")


# ----------------------------------------------------------------------------- batch order

def test_epoch_plan_is_seeded_and_covers_every_shape_once():
    buckets = [pipeline.Bucket(16, None, tuple(range(0, 13))), pipeline.Bucket(24, None, tuple(range(13, 20)))]
    plan = pipeline.plan_epoch(buckets, 4, np.random.default_rng(1))
    again = pipeline.plan_epoch(buckets, 4, np.random.default_rng(1))
    assert [p.indices.tolist() for p in plan] == [p.indices.tolist() for p in again]
    assert sorted(np.concatenate([p.indices for p in plan]).tolist()) == list(range(20))
    for p in plan:
        assert set(p.indices.tolist()) <= set(buckets[p.bucket].indices) and len(p.indices) <= 4
    assert len(plan) == 4 + 2


def test_small_buckets_merge_upward():
    # 8 (1 shape) joins 16 (now 4); 24 (1) joins 32, which with 2 is still short and, being the
    # largest, takes in the one below it: everything ends in 32
    assert pipeline.merge_small_buckets({8: [0], 16: [1, 2, 3], 24: [4], 32: [5]}, min_count=3) == {32: [0, 1, 2, 3, 4, 5]}
    assert pipeline.merge_small_buckets({8: [0], 16: [1, 2, 3], 24: [4, 5, 6]}, min_count=3) == {16: [0, 1, 2, 3],
                                                                                              24: [4, 5, 6]}
    assert pipeline.merge_small_buckets({8: [0, 1], 16: [2]}, min_count=2) == {16: [0, 1, 2]}
    # a carried bucket that reaches min_count stays: 8 joins 16, and 24 holds enough alone
    assert pipeline.merge_small_buckets({8: [0], 16: [1], 24: [2, 3]}, min_count=2) == {16: [0, 1], 24: [2, 3]}
    assert pipeline.merge_small_buckets({8: [0, 1, 2]}, min_count=8) == {8: [0, 1, 2]}


# ----------------------------------------------------------------------------- metrics

def _unit_box(center, size=(1.0, 1.0, 1.0)):
    return make_box(np.asarray(center, float), np.asarray(size, float))


def _two_box_chair(offset=(0.0, 0.0, 0.0)):
    offset = np.asarray(offset, float)
    seat = make_leaf("seat_single_surface", _unit_box(offset + [0, 0.5, 0], (1.0, 0.1, 1.0)))
    leg = make_leaf("leg", _unit_box(offset + [0, 0.0, 0], (0.1, 1.0, 0.1)))
    return make_node("chair", [seat, leg], edges=[Edge(0, 1, "ADJ"), Edge(1, 0, "ADJ")])


def test_point_cloud_chamfer_analytic_cases():
    a = np.zeros((1, 3))
    assert M.chamfer_distance(a, a + [0.3, 0.4, 0.0]) == pytest.approx(0.5)
    # A = {0, 1} on a line, B = {0}: A→B mean (0 + 1) / 2, B→A 0; cd = 0.25
    line = np.array([[0.0, 0, 0], [1.0, 0, 0]])
    assert M.chamfer_distance(line, line[:1]) == pytest.approx(0.25)
    cloud = np.random.default_rng(0).random((500, 3))
    assert M.chamfer_distance(cloud, cloud) == 0.0


def test_box_surface_samples_lie_on_faces_in_proportion_to_area():
    box = _unit_box((1.0, 2.0, 3.0), (2.0, 1.0, 0.5))
    points = M.sample_box_surface(box[None], 20000, np.random.default_rng(0)) - [1.0, 2.0, 3.0]
    half = np.array([1.0, 0.5, 0.25])
    on_face = np.isclose(np.abs(points), half, atol=1e-9)
    assert np.all(on_face.sum(axis=1) >= 1) and np.all(np.abs(points) <= half + 1e-9)
    areas = np.array([0.5, 1.0, 2.0])  # faces normal to x (1 x 0.5), y (2 x 0.5), z (2 x 1)
    share = on_face.sum(axis=0) / len(points)
    assert share == pytest.approx(areas / areas.sum(), abs=0.02)


def test_box_set_chamfer_self_is_zero_and_translation_known():
    chair = _two_box_chair()
    assert M.chamfer_distance(M.shape_point_cloud(chair, 2048, 3), M.shape_point_cloud(chair, 2048, 3)) == 0.0
    # tiny boxes (size 1e-4, half diagonal 0.87e-4) moved by (3, 4, 0): every distance is 5 ± 1.8e-4
    tiny = make_node("chair", [make_leaf("leg", _unit_box((0, 0, 0), (1e-4,) * 3))])
    moved = make_node("chair", [make_leaf("leg", _unit_box((3.0, 4.0, 0), (1e-4,) * 3))])
    cd = M.chamfer_distance(M.shape_point_cloud(tiny, 256, 0), M.shape_point_cloud(moved, 256, 0))
    assert cd == pytest.approx(5.0, abs=1.8e-4)
    # the same seed samples a moved box set at the same places, moved. A move t shorter than half the
    # closest two points' distance delta keeps each point's nearest neighbour its own image
    # (|a - (b + t)| >= delta - |t| > |t| for b != a), so the chamfer distance is exactly |t|
    cloud = M.shape_point_cloud(chair, 2048, 1)
    delta = float(cKDTree(cloud).query(cloud, k=2)[0][:, 1].min())
    shift = np.array([1.0, 2.0, 2.0]) / 3.0 * (delta / 4)  # |shift| = delta / 4
    shifted = M.shape_point_cloud(_two_box_chair(offset=shift), 2048, 1)
    assert delta > 1e-5  # 6.8e-4 for this cloud: the move is not lost in rounding
    assert M.chamfer_distance(cloud, shifted) == pytest.approx(delta / 4, rel=1e-9)


def test_reconstruction_scores_of_a_perfect_and_a_damaged_reconstruction():
    gt = load_shape(EXAMPLE)
    assert count_nodes(gt) == 13
    perfect = M.reconstruction_scores([gt], [gt])[0]
    assert perfect == {"chamfer": 0.0, "structure_distance": 0.0, "leaf_count_error": 0.0,
                       "leaf_count_relative_error": 0.0, "edge_precision": 1.0, "edge_recall": 1.0}
    # drop leg 3 of regular_leg_base and its symmetry edges (36 -> 18 among the legs)
    base = gt.children[2].children[0]
    assert base.label == "regular_leg_base" and len(base.children) == 4
    kept_edges = tuple(e for e in base.edges if 3 not in (e.part_a, e.part_b))
    damaged_base = base.replace(children=base.children[:3], edges=kept_edges)
    damaged = gt.replace(children=(gt.children[0], gt.children[1],
                                   gt.children[2].replace(children=(damaged_base,))))
    scores = M.structure_scores(gt, damaged)
    assert scores["structure_distance"] == pytest.approx(1 / 13)
    assert scores["leaf_count_error"] == 1.0 and scores["leaf_count_relative_error"] == pytest.approx(1 / 6)
    assert scores["edge_precision"] == 1.0
    assert scores["edge_recall"] == pytest.approx((4 + 18) / 40)


def test_structure_matching_follows_labels_and_boxes():
    gt = _two_box_chair()
    swapped = gt.replace(children=gt.children[::-1], edges=(Edge(0, 1, "ADJ"),))
    scores = M.structure_scores(gt, swapped)
    assert scores["structure_distance"] == 0.0
    assert scores["edge_precision"] == 1.0 and scores["edge_recall"] == 0.5
    relabelled = gt.replace(children=(gt.children[0], gt.children[1].replace(label="caster")))
    assert M.structure_scores(gt, relabelled)["structure_distance"] == pytest.approx(2 / 3)


def test_mmd_and_coverage_on_small_sets():
    distances = np.array([[0.0, 1.0, 2.0],
                          [1.0, 0.0, 2.0]])  # 2 samples x 3 references
    assert M.minimum_matching_distance(distances) == pytest.approx((0 + 0 + 2) / 3)
    assert M.coverage(distances) == pytest.approx(2 / 3)
    assert M.coverage(np.array([[0.0, 1.0], [0.5, 1.0]])) == 0.5
    refs = [_two_box_chair((x, 0, 0)) for x in (0.0, 2.0, 4.0)]
    same = M.generation_scores(refs, refs, n_points=512)
    assert same["coverage"] == 1.0 and same["mmd"] < 0.05
    far = M.generation_scores([_two_box_chair((10.0, 0, 0))], refs, n_points=512)
    assert far["coverage"] == pytest.approx(1 / 3) and far["mmd"] > 5.0


# ----------------------------------------------------------------------------- training runs

EXPECTED_COLUMNS = ["split", "epoch", "step", "lr", "wall_s", "adj", "anchor", "box", "edge_exists", "exists",
                    "grad_norm", "kldiv", "leaf", "recon", "semantic", "sym", "total", "skipped_updates"]


@pytest.fixture(scope="module")
def tiny_config(tmp_path_factory):
    return make_tiny_config(str(tmp_path_factory.mktemp("data_cache")))


@pytest.fixture(scope="module")
def reference_run(tiny_config, tmp_path_factory, tiny_experiment):
    """One uninterrupted tiny run; its compiled steps are reused by every later run here. After
    the tiny experiment, whose baseline has the same steps: they load from the persistent cache
    (measured: 73 -> 26 s for this run)."""
    from jaxstruct.train.loop import train

    run_dir = str(tmp_path_factory.mktemp("runs") / "reference")
    return run_dir, train(tiny_config, run_dir)


def _final_state(run_dir):
    return ckpt.load_pytree(ckpt.latest_checkpoint(run_dir))[0]


def test_training_run_writes_config_checkpoints_and_summary(reference_run, tiny_config):
    run_dir, summary = reference_run
    assert load_config(os.path.join(run_dir, "config.yaml")) == tiny_config
    assert summary["n_train"] == 38 and summary["batches_per_epoch"] == 5
    assert summary["steps"] == 10 and summary["epochs_completed"] == 2
    assert summary["skipped_updates"] == 0
    assert [s for s, _ in ckpt.list_checkpoints(run_dir)] == [3, 6, 9, 10]
    assert summary["checkpoint"] == ckpt.latest_checkpoint(run_dir)
    with open(os.path.join(run_dir, "summary.json")) as f:
        written = json.load(f)
    assert written["steps"] == 10
    from importlib.metadata import version

    import jax

    machine = written["machine"]  # what a rerun's rounding depends on
    assert (machine["jax"], machine["jaxlib"]) == (jax.__version__, version("jaxlib"))
    assert machine["device"] == f"cpu:{jax.devices()[0].device_kind}" and machine["cpu_count"] == os.cpu_count()
    from jaxstruct.machine import ENV_NO_MALLOC_TUNING, env_flag, runs_on_glibc

    tuned = runs_on_glibc() and not env_flag(ENV_NO_MALLOC_TUNING)
    assert machine["malloc_keeps_large_blocks"] is tuned  # import jaxstruct tuned glibc's malloc
    assert np.isfinite(summary["final_train"]["total"]) and np.isfinite(summary["final_val"]["total"])
    meta = ckpt.read_metadata(summary["checkpoint"])
    assert meta["position"]["epoch"] == 2 and meta["reason"] == "final"


def test_metrics_csv_columns_and_rows(reference_run, tiny_config):
    run_dir, _ = reference_run
    with open(os.path.join(run_dir, "metrics.csv"), newline="") as f:
        header = next(csv.reader(f))
    assert header == EXPECTED_COLUMNS
    rows = metrics_rows(run_dir, drop=())
    train_rows = [r for r in rows if r["split"] == "train"]
    val_rows = [r for r in rows if r["split"] == "val"]
    assert [int(r["step"]) for r in train_rows] == [2, 4, 6, 8, 10]
    assert [(int(r["epoch"]), int(r["step"])) for r in val_rows] == [(0, 5), (1, 10)]
    assert all(float(r["lr"]) == tiny_config.train.lr for r in rows)
    assert all(r["skipped_updates"] == "0" for r in rows)
    assert all(r["grad_norm"] == "" for r in val_rows)
    assert all(np.isfinite(float(r["total"])) for r in rows)


def test_sample_physics_takes_the_standing_median_over_the_samples_that_stand():
    """A hovering part carries no force, so the MOI of a shape that hovers is its grounded parts'
    (here a lone block's, 0): the median over all four shapes is 0, the standing two's is half
    the overhang's MOI; where every shape hovers there is no standing median."""
    from jaxstruct.eval.physics_experiment import format_value, sample_physics
    from shapes import block_on_ground, floating_block, overhang

    scored = sample_physics([overhang(0.7), block_on_ground(), floating_block(), floating_block(3.0)])
    assert scored["hovering"] == [False, False, True, True] and scored["hovering_samples"] == 2
    tipping, standing_block = scored["moi"][:2]
    assert tipping > 1e-3 and standing_block < 1e-12 and max(scored["moi"][2:]) < 1e-12
    assert scored["median_moi"] < 1e-12
    assert scored["median_moi_standing"] == pytest.approx((tipping + standing_block) / 2, rel=1e-12)
    none_stand = sample_physics([floating_block(), floating_block(3.0)])
    assert none_stand["median_moi_standing"] is None and format_value(none_stand["median_moi_standing"]) == "none"


@pytest.mark.slow
def test_physics_experiment_trains_both_models_logs_moi_and_writes_the_report(tiny_experiment):
    """``run_experiment`` (the tiny one the tests share): the baseline and the physics model (MOI +
    HP in the loss on every shape: metrics.csv gains their columns, train and val, and the total is
    StructureNet's terms plus the physics term), samples from each, the report with its figures."""
    import dataclasses

    from jaxstruct.eval.physics_experiment import FORK_FILE, REPORT_KEYS, finished_run, model_configs
    from jaxstruct.train.config import SampleConfig

    out, config, saved, _ = tiny_experiment
    all_rows = metrics_rows(os.path.join(out, "physics"), drop=())
    assert set(EXPECTED_COLUMNS) | {"moi", "hover_penalty", "hovering", "physics", "physics_left_out"} == set(all_rows[0])
    shares = [float(r["hovering"]) for r in all_rows if r["hovering"] != ""]
    assert shares and all(0.0 <= x <= 1.0 for x in shares)  # the share of the scored shapes that hover
    # forked from the baseline's checkpoint at physics.start_step: its rows up to there, then its own
    with open(os.path.join(out, "physics", FORK_FILE), encoding="utf-8") as f:
        fork = json.load(f)
    assert fork["step"] == FORK_STEP == config.physics.start_step and fork["train_seconds"] > 0
    baseline_rows = metrics_rows(os.path.join(out, "baseline"), drop=())
    copied = [r for r in all_rows if int(r["step"]) <= FORK_STEP]
    assert [{k: r[k] for k in baseline_rows[0]} for r in copied] == [r for r in baseline_rows
                                                                     if int(r["step"]) <= FORK_STEP]
    assert all(r["moi"] == "" for r in copied)
    rows = [r for r in all_rows if int(r["step"]) > FORK_STEP]
    assert rows and [s for s, _ in ckpt.list_checkpoints(os.path.join(out, "physics"))][0] == FORK_STEP
    for row in rows:
        moi, hover, physics = float(row["moi"]), float(row["hover_penalty"]), float(row["physics"])
        assert moi >= 0 and hover >= 0 and physics == pytest.approx(moi + hover, rel=1e-5)
        parts = float(row["recon"]) + float(row["kldiv"]) + physics
        assert float(row["total"]) == pytest.approx(parts, rel=1e-5)
    assert {r["split"] for r in rows} == {"train", "val"}
    assert max(float(r["physics"]) for r in rows) > 0  # the random network's chairs do not stand
    assert set(EXPECTED_COLUMNS) == set(metrics_rows(os.path.join(out, "baseline"), drop=())[0])

    data_dir = pipeline.prepare_data_dir(config.data, os.path.join(out, "baseline"))
    n_test = len(pipeline.load_split_trees(data_dir, config.data.test_split)[1])
    for name in ("baseline", "physics"):
        details = saved["details"]["models"][name]
        assert saved[name] == {k: details[k] for k in REPORT_KEYS}
        assert saved[name]["n_samples"] == n_test
        assert sorted(os.listdir(os.path.join(out, name, "samples"))) == [f"object-{i:04d}.json" for i in range(n_test)]
        assert 0 <= saved[name]["hovering_samples"] == sum(details["hovering"]) <= n_test
        assert [gap is not None for gap in details["hovering_gap"]] == details["hovering"]
        assert saved[name]["median_moi"] == pytest.approx(float(np.median(details["moi"])))
        standing = [m for m, hovers in zip(details["moi"], details["hovering"]) if not hovers]
        assert saved[name]["median_moi_standing"] == (pytest.approx(float(np.median(standing))) if standing else None)
        assert 0 < saved[name]["coverage"] <= 1 and saved[name]["recon_chamfer"] > 0 and saved[name]["train_seconds"] > 0
    assert saved["details"]["physics_curves"]["step"] == [int(r["step"]) for r in rows if r["split"] == "train"]
    with open(os.path.join(out, "report.md"), encoding="utf-8") as f:
        text = f.read()
    for figure in ("histograms.png", "worst_samples.png", "physics_losses.png"):
        assert f"]({figure})" in text and os.path.getsize(os.path.join(out, figure)) > 5000
    assert all(key in text for key in REPORT_KEYS)
    # a finished run is reused where only keys that do not change training differ
    configs = model_configs(config)
    baseline_dir, physics_dir = os.path.join(out, "baseline"), os.path.join(out, "physics")
    assert finished_run(baseline_dir, configs["baseline"]) and finished_run(physics_dir, configs["physics"])
    assert finished_run(baseline_dir, dataclasses.replace(configs["baseline"], sample=SampleConfig(prior="fitted")))
    assert not finished_run(baseline_dir, dataclasses.replace(configs["baseline"], train=dataclasses.replace(
        config.train, lr=5e-4)))
    assert not finished_run(physics_dir, configs["baseline"]) and not finished_run(baseline_dir, configs["physics"])


@pytest.mark.slow
def test_before_its_start_step_the_physics_step_updates_as_the_baseline(tiny_experiment):
    """The physics weight is zero before ``physics.start_step``: from the same state and batch the
    experiment's physics step makes the baseline step's update, unclipped (what lets the experiment
    fork the physics model from the baseline's checkpoint there; ``tiny_runs.step_before_the_fork``)."""
    _, config, _, steps = tiny_experiment
    assert steps["step"] == 1 < config.physics.start_step
    assert steps["physics"] > 100 and steps["physics_left_out"] == 0  # computed, just not weighted
    assert steps["grad_norm"] > 10 * config.physics.clip_grad_norm  # the clip, set, would bite
    assert steps["largest_difference"] < 1e-7


def test_experiment_cli_reports_a_bad_override_in_one_line(capsys):
    assert _cli(["experiment", "physics", "--config", "smoke", "--out", "unused", "train.epochs=zero"]) == 2
    assert "train.epochs" in _one_line_error(capsys)


def test_experiment_cli_prints_both_models_scores_and_with_repair_the_repaired_ones(monkeypatch, capsys):
    """The CLI's tables hold each report key's value of each model, formatted as report.md's, the
    repaired samples' under "repaired:" (the experiment itself stubbed: its report is what is printed)."""
    from jaxstruct.eval import physics_experiment as pe

    def report_of(keys, offset):
        return {key: (i + offset if key.endswith("samples") else (i + offset) * 1.234567e-5) for i, key in enumerate(keys)}

    report = {name: {**report_of(pe.REPORT_KEYS, 10 * m), "repaired": report_of(pe.REPAIR_KEYS, 100 + 10 * m)}
              for m, name in enumerate(pe.MODELS)}
    report["baseline"]["median_moi_standing"] = None  # printed as "none"
    calls = []
    monkeypatch.setattr(pe, "run_experiment", lambda config, out, **kw: calls.append(kw) or report)
    for repair in (False, True):
        assert _cli(["experiment", "physics", "--config", "smoke", "--out", "unused", "--seed", "3"]
                    + ["--repair"] * repair) == 0
        assert calls[-1]["seed"] == 3 and calls[-1]["repair"] is repair
        text = capsys.readouterr().out
        tables = text.split("repaired:\n")
        assert len(tables) == 1 + repair
        for table, section in zip(tables, (None, "repaired")):
            rows = {line.split()[0]: line.split()[1:] for line in table.splitlines()[1:] if not line.startswith("report:")}
            keys = pe.REPAIR_KEYS if section else pe.REPORT_KEYS
            assert list(rows) == list(keys) and table.splitlines()[0].split() == list(pe.MODELS)
            for key in keys:
                expected = [pe.format_value((report[n][section] if section else report[n])[key]) for n in pe.MODELS]
                assert rows[key] == expected, key


def _killed_then_resumed(config, run_dir: str, kill_at: int, before_resume=None) -> dict:
    """Train ``config`` in ``run_dir`` until an exception at step ``kill_at``, call
    ``before_resume(run_dir)``, then resume it to the end; the resumed run's summary."""
    from jaxstruct.train.loop import train

    class Killed(Exception):
        pass

    def kill(step):
        if step == kill_at:
            raise Killed

    with pytest.raises(Killed):
        train(config, run_dir, on_step=kill)
    if before_resume is not None:
        before_resume(run_dir)
    return train(config, run_dir, resume=True)


def test_resume_after_a_kill_is_bit_exact(reference_run, tiny_config, tmp_path):
    def only_the_periodic_checkpoint(run_dir):
        assert [s for s, _ in ckpt.list_checkpoints(run_dir)] == [3]

    run_dir = str(tmp_path / "killed")
    summary = _killed_then_resumed(tiny_config, run_dir, 4, only_the_periodic_checkpoint)
    assert summary["resumed_from_step"] == 3 and summary["steps"] == 10
    assert _leaves_equal(_final_state(run_dir), _final_state(reference_run[0]))
    assert metrics_rows(run_dir) == metrics_rows(reference_run[0])


def test_resume_after_sigint_is_bit_exact(reference_run, tiny_config, tmp_path):
    from jaxstruct.train.loop import TrainingInterrupted, train

    def interrupt_at_step_7(step):
        if step == 7:
            os.kill(os.getpid(), signal.SIGINT)

    run_dir = str(tmp_path / "interrupted")
    with pytest.raises(TrainingInterrupted, match="checkpoint saved"):
        train(tiny_config, run_dir, on_step=interrupt_at_step_7)
    assert ckpt.latest_checkpoint(run_dir).endswith("step_00000007")
    train(tiny_config, run_dir, resume=True)
    assert _leaves_equal(_final_state(run_dir), _final_state(reference_run[0]))
    assert metrics_rows(run_dir) == metrics_rows(reference_run[0])
    # resuming a finished run changes nothing
    again = train(tiny_config, run_dir, resume=True)
    assert again["steps"] == 10 and again["final_val"]["total"] == pytest.approx(float(metrics_rows(run_dir)[-1]["total"]))
    assert _leaves_equal(_final_state(run_dir), _final_state(reference_run[0]))


def test_run_directory_mistakes(reference_run, tiny_config):
    from dataclasses import replace

    from jaxstruct.train.loop import TrainError, train

    run_dir, _ = reference_run
    with pytest.raises(TrainError, match="already holds a run: pass --resume"):
        train(tiny_config, run_dir)
    changed = replace(tiny_config, train=replace(tiny_config.train, lr=0.5))
    with pytest.raises(TrainError, match="differs .* in train.lr"):
        train(changed, run_dir, resume=True)


def test_resuming_a_config_that_predates_a_key_warns_and_lets_the_key_be_chosen(reference_run, tiny_config,
                                                                                 tmp_path, capsys):
    """A run saved before ``model.box_points_backward`` existed: ``--resume`` says that its steps
    take the key's default, and an override may set the key (the file records no value to keep);
    a key the file does set still may not change."""
    import shutil
    from dataclasses import replace

    from jaxstruct.train.loop import TrainError, _check_run_dir

    run_dir = str(tmp_path / "old")
    shutil.copytree(reference_run[0], run_dir)
    saved = os.path.join(run_dir, "config.yaml")
    _without_key(saved, "model", "box_points_backward")
    matmul = replace(tiny_config, model=replace(tiny_config.model, box_points_backward="matmul"))
    assert _check_run_dir(matmul, run_dir, resume=True) == ckpt.latest_checkpoint(run_dir)
    with pytest.raises(TrainError, match="differs .* in train.lr"):
        _check_run_dir(replace(matmul, train=replace(tiny_config.train, lr=0.5)), run_dir, resume=True)
    capsys.readouterr()
    assert _cli(["train", "--out", run_dir, "--resume", "--no-progress"]) == 0
    warning = [line for line in capsys.readouterr().err.splitlines() if "warning" in line]
    assert warning == [f"jaxstruct train: warning: {saved} does not set model.box_points_backward (written before "
                       "it existed): the resumed steps use the default; pass model.box_points_backward=VALUE to choose"]
    assert load_config(saved).model.box_points_backward == "autodiff"   # rewritten whole: warned once
    _without_key(saved, "model", "box_points_backward")
    assert _cli(["train", "--out", run_dir, "--resume", "--no-progress", "model.box_points_backward=autodiff"]) == 0
    assert "warning" not in capsys.readouterr().err
    assert _leaves_equal(_final_state(run_dir), _final_state(reference_run[0]))


def test_parameter_average_follows_its_recurrence_leaves_training_alone_and_is_what_sampling_uses(
        reference_run, tiny_config, tmp_path):
    """``train.ema_decay``: a checkpoint every step shows the average's recurrence exactly
    (debiased, the default: ``ema_k = sum_j (1 - d) d^(k-j) params_j / (1 - d^k)``, the trained
    parameters alone; ``train.ema_debias=false``: ``ema_k = d ema_(k-1) + (1 - d) params_k`` from
    ``ema_0 = params_0``); the parameters are the reference run's bit for bit; a killed and resumed
    run ends with the same average; the loaded model samples with the average unless asked for the
    trained parameters."""
    from dataclasses import replace

    import jax

    import jaxstruct as js
    from jaxstruct.train.inference import prior_file
    from jaxstruct.train.loop import TrainError, train
    from jaxstruct.train.step import init_train_state, make_optimizer

    decay = 0.75
    config = replace(tiny_config, train=replace(tiny_config.train, ema_decay=decay))
    every_step = replace(config, train=replace(config.train, checkpoint_every=1, keep_checkpoints=0))
    run_dir = str(tmp_path / "ema")
    train(every_step, run_dir)
    states = [ckpt.load_pytree(path)[0] for _, path in ckpt.list_checkpoints(run_dir)]
    assert [int(s["step"]) for s in states] == list(range(1, 11))
    trained = [jax.tree.map(lambda p: np.asarray(p, np.float64), s["params"]) for s in states]
    for k, state in enumerate(states, start=1):
        weights = [(1 - decay) * decay ** (k - j) / (1 - decay ** k) for j in range(1, k + 1)]
        expected = jax.tree.map(lambda *ps: sum(w * p for w, p in zip(weights, ps)), *trained[:k])
        for e, a in zip(jax.tree.leaves(expected), jax.tree.leaves(state["ema_params"])):
            np.testing.assert_allclose(a, e, rtol=1e-5, atol=1e-6)
    assert all(np.array_equal(a, b) for a, b in zip(jax.tree.leaves(states[0]["ema_params"]),
                                                    jax.tree.leaves(states[0]["params"])))
    biased_dir = str(tmp_path / "ema_biased")
    train(replace(config, train=replace(config.train, ema_debias=False)), biased_dir)
    expected = jax.tree.map(lambda p: np.asarray(p, np.float64), init_train_state(
        jax.random.key(config.train.seed), config.model, make_optimizer()).params)
    for params in trained:
        expected = jax.tree.map(lambda e, p: decay * e + (1 - decay) * p, expected, params)
    for e, a in zip(jax.tree.leaves(expected), jax.tree.leaves(_final_state(biased_dir)["ema_params"])):
        np.testing.assert_allclose(a, e, rtol=1e-5, atol=1e-6)
    final = states[-1]
    reference = _final_state(reference_run[0])
    assert _leaves_equal({k: final[k] for k in reference}, reference)  # the average does not steer training
    moved = max(float(np.max(np.abs(np.asarray(a) - np.asarray(p))))
                for a, p in zip(jax.tree.leaves(final["ema_params"]), jax.tree.leaves(final["params"])))
    assert moved > 1e-4

    resumed = str(tmp_path / "ema_resumed")
    _killed_then_resumed(config, resumed, 5)
    assert _leaves_equal(_final_state(resumed), final)
    with pytest.raises(TrainError, match="differs .* in train.ema_decay"):
        train(tiny_config, resumed, resume=True)

    averaged, trained = js.load_model(run_dir), js.load_model(run_dir, average=False)
    assert averaged.averaged and not trained.averaged and not js.load_model(reference_run[0]).averaged
    for got, want in ((averaged, final["ema_params"]), (trained, final["params"])):
        assert all(np.array_equal(a, b) for a, b in zip(jax.tree.leaves(got.trained.params), jax.tree.leaves(want)))
    assert not _same_shapes(averaged.decode(np.ones((1, 8), np.float32))[0],
                            trained.decode(np.ones((1, 8), np.float32))[0])
    assert not all(_same_shapes(a, b) for a, b in zip(averaged.sample(2, seed=1), trained.sample(2, seed=1)))
    for flags, model in (([], averaged), (["--raw-params"], trained)):  # the CLI loads what it is asked for
        out = tmp_path / f"cli{len(flags)}"
        assert _cli(["sample", "--checkpoint", run_dir, "--n", "2", "--seed", "1", *flags, "--out", str(out)]) == 0
        written = [load_shape(out / name) for name in sorted(os.listdir(out))]
        assert all(_same_shapes(a, b) for a, b in zip(model.sample(2, seed=1), written))
    averaged.latent_prior("fitted"), trained.latent_prior("fitted")  # each cached under its own name
    assert {prior_file("fitted", False), prior_file("fitted", True)} <= set(os.listdir(averaged.checkpoint))


def test_nan_updates_are_skipped_and_counted(tiny_config, reference_run, tmp_path, monkeypatch):
    from dataclasses import replace

    from jaxstruct.train import loop

    calls = {"n": 0}
    real_assemble = loop.assemble_batch

    def assemble_with_a_nan(prepared, planned, batch_size):
        batch = real_assemble(prepared, planned, batch_size)
        calls["n"] += 1
        if calls["n"] == 2:  # the second training batch
            box = batch.node_box.copy()
            box[0, 0, 3] = np.nan
            batch = batch._replace(node_box=box)
        return batch

    monkeypatch.setattr(loop, "assemble_batch", assemble_with_a_nan)
    config = replace(tiny_config, train=replace(tiny_config.train, max_steps=4))
    summary = loop.train(config, str(tmp_path / "nan"))
    assert summary["skipped_updates"] == 1 and summary["steps"] == 4
    rows = metrics_rows(str(tmp_path / "nan"))
    assert [r["skipped_updates"] for r in rows if r["split"] == "train"] == ["1", "1"]
    assert all(np.isfinite(float(r["total"])) for r in rows if r["split"] == "val")


def test_tensorboard_scalars_when_a_writer_is_importable(tiny_config, reference_run, tmp_path, monkeypatch):
    import sys
    import types
    from dataclasses import replace

    from jaxstruct.train import loop

    logged: list[tuple[str, float, int]] = []

    class FakeWriter:  # stand-in for tensorboardX.SummaryWriter (not installed here)
        def __init__(self, log_dir):
            self.log_dir = log_dir

        def add_scalar(self, tag, value, step):
            logged.append((tag, value, step))

        def flush(self):
            pass

        def close(self):
            pass

    monkeypatch.setitem(sys.modules, "tensorboardX", types.SimpleNamespace(SummaryWriter=FakeWriter))
    config = replace(tiny_config, train=replace(tiny_config.train, max_steps=2, tensorboard=True))
    loop.train(config, str(tmp_path / "tb"))
    tags = {tag for tag, _, _ in logged}
    assert {"train/total", "train/box", "train/lr", "val/total", "train/skipped_updates"} <= tags
    assert {step for tag, _, step in logged if tag == "train/total"} == {2}


# ----------------------------------------------------------------------------- CLI on a trained run

def test_cli_sample_reconstruct_interpolate_write_loadable_json(reference_run, tmp_path, capsys):
    run_dir, _ = reference_run
    out = tmp_path / "samples"
    assert _cli(["sample", "--checkpoint", run_dir, "--n", "3", "--seed", "1", "--out", str(out)]) == 0
    files = sorted(os.listdir(out))
    assert files == ["object-0000.json", "object-0001.json", "object-0002.json"]
    for name in files:
        assert load_shape(out / name).label == "chair"
    data_dir = pipeline.synthetic_data_dir(load_config(os.path.join(run_dir, "config.yaml")).data, run_dir)
    test_ids = pipeline.load_split_trees(data_dir, "test.txt")[0][:2]
    paths = [os.path.join(data_dir, f"{i}.json") for i in test_ids]
    assert _cli(["reconstruct", "--checkpoint", run_dir, *paths, "--out", str(tmp_path / "recon")]) == 0
    assert sorted(os.listdir(tmp_path / "recon")) == sorted(f"{i}.json" for i in test_ids)
    assert _cli(["interpolate", "--checkpoint", ckpt.latest_checkpoint(run_dir), *paths, "--steps", "3",
                 "--out", str(tmp_path / "interp")]) == 0
    assert sorted(os.listdir(tmp_path / "interp")) == ["interp-00.json", "interp-01.json", "interp-02.json"]
    for name in os.listdir(tmp_path / "interp"):
        load_shape(tmp_path / "interp" / name)
    capsys.readouterr()


def _same_shapes(a, b) -> bool:
    """Same labels and structure, leaf boxes equal to float32 rounding."""
    from jaxstruct.shape import iter_nodes

    nodes_a, nodes_b = [n for _, n in iter_nodes(a)], [n for _, n in iter_nodes(b)]
    return ([(p, n.label, len(n.children), len(n.edges)) for p, n in iter_nodes(a)]
            == [(p, n.label, len(n.children), len(n.edges)) for p, n in iter_nodes(b)]
            and all(np.allclose(x.box, y.box, atol=1e-5) for x, y in zip(nodes_a, nodes_b)))


def test_python_api_model_agrees_with_the_cli_and_with_itself(reference_run, tmp_path, capsys):
    import jaxstruct as js

    run_dir, summary = reference_run
    model = js.load_model(run_dir)
    assert model.step == summary["steps"] and model.checkpoint == summary["checkpoint"]
    samples = model.sample(3, seed=1)
    assert _cli(["sample", "--checkpoint", run_dir, "--n", "3", "--seed", "1", "--out", str(tmp_path / "cli")]) == 0
    written = [load_shape(tmp_path / "cli" / name) for name in sorted(os.listdir(tmp_path / "cli"))]
    assert all(_same_shapes(a, b) for a, b in zip(samples, written)) and len(written) == 3
    data_dir = pipeline.synthetic_data_dir(load_config(os.path.join(run_dir, "config.yaml")).data, run_dir)
    paths = [os.path.join(data_dir, f"{i}.json") for i in pipeline.load_split_trees(data_dir, "test.txt")[0][:2]]
    mu = model.encode(paths)
    assert mu.shape == (2, model.config.model.feature_size)
    posterior_mean, logvar = model.posterior(paths)
    np.testing.assert_array_equal(posterior_mean, mu)
    assert logvar.shape == mu.shape and np.all(np.isfinite(logvar))
    reconstructions = model.reconstruct(paths)
    assert all(_same_shapes(a, b) for a, b in zip(model.decode(mu), reconstructions))
    ends = model.interpolate(paths[0], paths[1], steps=3)
    assert len(ends) == 3 and _same_shapes(ends[0], reconstructions[0]) and _same_shapes(ends[2], reconstructions[1])
    with pytest.raises(ValueError, match="at least 2 steps"):
        model.interpolate(paths[0], paths[1], steps=1)
    capsys.readouterr()


def test_fitted_and_aggregate_priors_are_the_training_posteriors_and_the_cli_samples_from_them(
        reference_run, tmp_path, capsys):
    import shutil

    import jax

    import jaxstruct as js
    from jaxstruct.model.prior import draw
    from jaxstruct.train.inference import prior_file

    run_dir = shutil.copytree(reference_run[0], tmp_path / "run")  # the fitted prior is cached beside it
    model = js.load_model(run_dir)
    data_dir = pipeline.synthetic_data_dir(model.config.data, str(run_dir))
    mu, logvar = model.posterior(pipeline.load_split_trees(data_dir, model.config.data.train_split)[1])
    fitted = model.latent_prior("fitted")
    np.testing.assert_allclose(fitted.mean, mu.mean(axis=0), rtol=1e-5, atol=1e-6)
    cov = np.cov(mu.T.astype(np.float64), bias=True) + np.diag(np.exp(logvar.astype(np.float64)).mean(axis=0))
    np.testing.assert_allclose(fitted.scale_tril @ fitted.scale_tril.T, cov, rtol=1e-4, atol=1e-6)
    assert os.path.isfile(os.path.join(model.checkpoint, prior_file("fitted", False)))
    np.testing.assert_array_equal(model.latent_prior("fitted").scale_tril, fitted.scale_tril)  # the cached copy
    assert model.config.sample.prior == "standard"
    np.testing.assert_array_equal(model.latent_prior().scale_tril, np.eye(len(fitted.mean)))
    eps = np.asarray(jax.random.normal(jax.random.key(4), (2, len(fitted.mean)), np.float32))
    samples = model.sample(2, seed=4, prior="fitted")
    assert all(_same_shapes(a, b) for a, b in zip(samples, model.decode(draw(fitted, eps))))
    mixture = model.latent_prior("aggregate")  # the training posteriors themselves
    np.testing.assert_allclose(mixture.mean, mu, rtol=1e-6)
    np.testing.assert_allclose(mixture.scale, np.exp(0.5 * logvar.astype(np.float64)), rtol=1e-6)
    assert os.path.isfile(os.path.join(model.checkpoint, prior_file("aggregate", False)))
    pick = np.asarray(jax.random.uniform(jax.random.fold_in(jax.random.key(4), 1), (2,), np.float32))
    aggregate = model.sample(2, seed=4, prior="aggregate")  # from the cached copy
    assert all(_same_shapes(a, b) for a, b in zip(aggregate, model.decode(draw(mixture, eps, pick))))
    assert _cli(["sample", "--checkpoint", str(run_dir), "--n", "2", "--seed", "4", "--prior", "fitted",
                 "--out", str(tmp_path / "cli")]) == 0
    written = [load_shape(tmp_path / "cli" / name) for name in sorted(os.listdir(tmp_path / "cli"))]
    assert all(_same_shapes(a, b) for a, b in zip(samples, written)) and len(written) == 2
    assert "fitted prior" in capsys.readouterr().out


def test_samples_of_a_seed_do_not_depend_on_float64_being_on(reference_run):
    """The physics turns float64 on for the whole process: the experiment samples the baseline
    before it and the physics model after it, and both must get the same latents."""
    import jax

    import jaxstruct as js

    model = js.load_model(reference_run[0])
    before = jax.config.jax_enable_x64
    try:
        jax.config.update("jax_enable_x64", False)
        single = model.sample(3, seed=5)
        jax.config.update("jax_enable_x64", True)
        double = model.sample(3, seed=5)
    finally:
        jax.config.update("jax_enable_x64", before)
    assert all(_same_shapes(a, b) for a, b in zip(single, double))


def test_a_kl_warmup_fraction_caps_the_warmup_at_that_share_of_the_run(tiny_config, tmp_path, monkeypatch):
    """``train.kl_warmup_fraction``: the warm-up is ``kl_warmup_steps`` or that share of the
    planned steps, whichever is shorter, and the training's step is built with that length."""
    from jaxstruct.train import loop

    def warmup(steps, fraction, planned):
        train = dataclasses.replace(tiny_config.train, kl_warmup_steps=steps, kl_warmup_fraction=fraction)
        return loop.kl_warmup_length(dataclasses.replace(tiny_config, train=train), planned)

    assert warmup(500, 0.3, 1900) == 500    # the quick chairs' 1900 steps: 570 > 500, unchanged
    assert warmup(500, 0.3, 160) == 48      # the p8 chairs' 20 epochs
    assert warmup(500, 0.3, 480) == 144     # ... and 60
    assert warmup(500, 0.0, 160) == 500     # off: the configured steps
    assert warmup(0, 0.3, 160) == 0         # no warm-up stays none (StructureNet's)
    assert warmup(500, 0.3, 1) == 1         # at least one step
    built = []
    real = loop.step_functions
    monkeypatch.setattr(loop, "step_functions", lambda *args: built.append(args[3]) or real(*args))
    config = load_config(SMOKE, TINY + [f"data.dir={tiny_config.data.dir}", "train.kl_warmup_steps=500",
                                        "train.kl_warmup_fraction=0.3"])
    loop._setup(config, str(tmp_path / "run"))  # 2 epochs of 5 batches: 10 planned steps
    assert built == [3]


def test_python_api_train_is_the_training_run(reference_run, tiny_config, tmp_path):
    import jaxstruct as js

    summary = js.train(tiny_config, tmp_path / "api")
    assert summary["steps"] == reference_run[1]["steps"]
    assert _leaves_equal(_final_state(str(tmp_path / "api")), _final_state(reference_run[0]))
    shorter = js.train(tiny_config, tmp_path / "short", train={"max_steps": 4})
    assert shorter["steps"] == 4


def test_cli_eval_recon_and_gen(reference_run, tmp_path, capsys):
    run_dir, _ = reference_run
    recon_json = tmp_path / "recon.json"
    assert _cli(["eval", "recon", "--checkpoint", run_dir, "--limit", "3", "--points", "256",
                 "--out", str(recon_json)]) == 0
    report = json.loads(recon_json.read_text())
    assert report["n_shapes"] == 3 and len(report["per_shape"]) == 3
    assert set(report["scores"]) == set(M.RECON_SCORE_NAMES)
    assert report["scores"]["chamfer"] > 0 and 0 <= report["scores"]["edge_recall"] <= 1
    assert "chamfer" in capsys.readouterr().out
    samples = tmp_path / "samples"
    assert _cli(["sample", "--checkpoint", run_dir, "--n", "4", "--out", str(samples)]) == 0
    gen_json = tmp_path / "gen.json"
    data_dir = report["data"]
    assert _cli(["eval", "gen", "--samples", str(samples), "--data", data_dir, "--points", "256",
                 "--out", str(gen_json)]) == 0
    gen = json.loads(gen_json.read_text())
    assert gen["n_samples"] == 4 and gen["n_references"] == 5
    assert 0 < gen["coverage"] <= 1 and gen["mmd"] > 0
    assert "coverage" in capsys.readouterr().out


@pytest.mark.parametrize("argv, expected", [
    (["train", "--config", "/nonexistent/x.yaml"], "x.yaml: cannot read config"),
    (["train", "--config", os.path.join(CONFIGS, "smoke.yaml"), "train.lrr=1"], "unknown key 'train.lrr'"),
    (["train", "--config", os.path.join(CONFIGS, "smoke.yaml"), "notanoverride"], "not an override"),
    (["train", "--resume"], "--resume needs --out"),
    (["train", "--config", os.path.join(CONFIGS, "partnet_chair.yaml"), "data.dir=/nonexistent/chair_hier",
      "--out", "/tmp/jaxstruct-test-never"], "no such directory"),
    (["sample", "--checkpoint", "/nonexistent/run", "--out", "/tmp/x"], "no such file or directory"),
    (["sample", "--checkpoint", REPO, "--n", "0", "--out", "/tmp/x"], "--n must be at least 1"),
    (["reconstruct", "--checkpoint", REPO, "/nonexistent.json", "--out", "/tmp/x"], "cannot read file"),
    (["interpolate", "--checkpoint", REPO, EXAMPLE, EXAMPLE, "--steps", "1", "--out", "/tmp/x"], "--steps must be"),
    (["eval", "recon", "--checkpoint", CONFIGS, "--out", "/tmp/x.json"], "no checkpoint here"),
    (["eval", "gen", "--samples", "/nonexistent", "--data", CONFIGS, "--out", "/tmp/x.json"], "no such directory"),
    (["eval", "gen", "--samples", CONFIGS, "--data", CONFIGS, "--out", "/tmp/x.json"], "no .json files"),
    (["bench", "train", "--steps", "0"], "--steps must be at least 1"),
])
def test_cli_mistakes_exit_2_with_one_line(argv, expected, capsys):
    assert _cli(argv) == 2
    assert not os.path.exists("/tmp/jaxstruct-test-never")
    err = _one_line_error(capsys)
    assert err.startswith(f"jaxstruct {argv[0]}: error: ") and expected in err, err


def test_cli_train_refuses_an_existing_run(reference_run, capsys):
    assert _cli(["train", "--config", os.path.join(CONFIGS, "smoke.yaml"), "--out", reference_run[0]]) == 2
    assert "already holds a run" in _one_line_error(capsys)


def test_cli_eval_gen_reports_a_broken_sample(tmp_path, capsys):
    (tmp_path / "s").mkdir()
    (tmp_path / "s" / "object-0000.json").write_text("{not json")
    assert _cli(["eval", "gen", "--samples", str(tmp_path / "s"), "--data", CONFIGS, "--out", str(tmp_path / "g.json")]) == 2
    assert "malformed JSON" in _one_line_error(capsys)

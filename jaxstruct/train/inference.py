"""A trained model from a checkpoint, and what the CLI does with one: sample, reconstruct,
interpolate (batched, padded to fixed shapes so each jitted function compiles once)."""

from __future__ import annotations

import os
from typing import NamedTuple, Sequence

import numpy as np

from jaxstruct.shape import Node
from jaxstruct.train import checkpoint as ckpt
from jaxstruct.train.config import RunConfig, config_from_dict, load_config

DEFAULT_BATCH = 32


class InferenceError(ValueError):
    """A shape the model cannot take (e.g. more children than ``max_children``); one line."""


class TrainedModel(NamedTuple):
    config: RunConfig
    params: dict               # the parameter average when ``averaged``, else the trained parameters
    step: int
    checkpoint: str            # the checkpoint directory
    run_dir: str
    sem: object                # jaxstruct.data.semantics.Semantics
    averaged: bool = False     # params is the run's ``train.ema_decay`` average


def load_trained(path: str, average: bool = True) -> TrainedModel:
    """The parameters of a run directory's newest checkpoint (or of a given checkpoint) and the
    run's config: the parameter average when the run keeps one (``train.ema_decay`` > 0) and
    ``average``, else the trained parameters. Raises ``CheckpointError`` / ``ConfigError`` (one line)."""
    import jax

    from jaxstruct.train.loop import CONFIG_FILE, load_model_semantics
    from jaxstruct.train.step import init_train_state, make_optimizer

    checkpoint_dir = ckpt.resolve_checkpoint(path)
    run_dir = ckpt.run_dir_of(checkpoint_dir)
    config_path = os.path.join(run_dir, CONFIG_FILE)
    if os.path.isfile(config_path):
        config = load_config(config_path)
    else:
        config = config_from_dict(ckpt.read_metadata(checkpoint_dir).get("config"), checkpoint_dir)
    t = config.train
    optimizer = make_optimizer(weight_decay=t.weight_decay)  # the state's structure; its schedule is not used
    template = init_train_state(jax.random.key(0), config.model, optimizer, ema=t.ema_decay > 0)
    state, meta = ckpt.load_pytree(checkpoint_dir, like=template)
    averaged = average and state.ema_params is not None
    return TrainedModel(config, state.ema_params if averaged else state.params,
                        int(meta.get("step", int(state.step))), checkpoint_dir, run_dir,
                        load_model_semantics(config), averaged)


def _chunks(n: int, size: int):
    for start in range(0, n, size):
        yield start, min(start + size, n)


def prior_file(kind: str, averaged: bool) -> str:
    """The file in the checkpoint directory that keeps its ``kind`` prior (fitted or aggregate),
    for the trained parameters or their average, written on first use."""
    return f"latent_prior_{kind}{'_ema' if averaged else ''}.npz"


def latent_prior(model: TrainedModel, kind: str | None = None):
    """The prior to sample from: ``kind`` (default the run's ``sample.prior``) ``"standard"`` is
    N(0, I); ``"fitted"`` the ``LatentGaussian`` moment-matched to the posteriors of the run's
    training split; ``"aggregate"`` the ``LatentMixture`` of those posteriors. The last two are
    computed once a checkpoint and kept beside it. Raises ``InferenceError``."""
    from jaxstruct.model import prior
    from jaxstruct.train.config import LATENT_PRIORS

    kind = model.config.sample.prior if kind is None else kind
    if kind not in LATENT_PRIORS:
        raise InferenceError(f"latent prior must be one of {', '.join(LATENT_PRIORS)} (got {kind!r})")
    f = model.config.model.feature_size
    if kind == "standard":
        return prior.standard(f)
    kept = prior.LatentGaussian if kind == "fitted" else prior.LatentMixture
    cached = os.path.join(model.checkpoint, prior_file(kind, model.averaged))
    if os.path.isfile(cached):
        with np.load(cached) as saved:
            return kept(*(saved[name] for name in kept._fields))
    posterior = posteriors(model, _training_trees(model))
    made = prior.fit_gaussian(*posterior) if kind == "fitted" else prior.aggregate_posterior(*posterior)
    try:
        np.savez(cached, **made._asdict())
    except OSError:
        pass  # a read-only checkpoint: made again next time
    return made


def _training_trees(model: TrainedModel) -> list[Node]:
    from jaxstruct.train import input_pipeline as pipeline

    data = model.config.data
    try:
        return pipeline.load_split_trees(pipeline.prepare_data_dir(data, model.run_dir), data.train_split)[1]
    except pipeline.DataError as e:
        raise InferenceError(f"the fitted prior needs the run's training shapes: {e} "
                             "(or sample from the standard prior)") from None


def sample_trees(model: TrainedModel, n: int, seed: int = 0, batch_size: int = DEFAULT_BATCH,
                 prior: str | None = None) -> list[Node]:
    """``n`` hierarchies decoded from latents drawn with ``seed`` from ``latent_prior(model, prior)``;
    the same seed gives the same standard-normal draws whatever the prior."""
    import jax

    from jaxstruct.model.prior import draw

    # float32 whether or not float64 is on (the physics turns it on): the same seed, the same draws
    key = jax.random.key(seed)
    eps = np.asarray(jax.random.normal(key, (n, model.config.model.feature_size), np.float32))
    pick = np.asarray(jax.random.uniform(jax.random.fold_in(key, 1), (n,), np.float32))  # a mixture's components
    return decode_latents(model, draw(latent_prior(model, prior), eps, pick), batch_size)


def decode_latents(model: TrainedModel, z: np.ndarray, batch_size: int = DEFAULT_BATCH) -> list[Node]:
    """Free decoding of latents z (n, feature_size), in padded batches of ``batch_size``."""
    from jaxstruct.model.vae import decode_jit, decoded_to_trees

    trees: list[Node] = []
    for start, stop in _chunks(len(z), batch_size):
        chunk = np.zeros((batch_size, z.shape[1]), np.float32)
        chunk[: stop - start] = z[start:stop]
        decoded = decode_jit(model.params, chunk, model.config.model)
        trees += decoded_to_trees(decoded, model.sem)[: stop - start]
    return trees


def _batches_by_bucket(model: TrainedModel, trees: Sequence[Node], batch_size: int):
    """``(indices, TreeBatch)`` pairs covering ``trees``, one spec per size bucket."""
    from jaxstruct.data.batch import trees_to_batch
    from jaxstruct.train.input_pipeline import base_spec, make_buckets

    spec = base_spec(model.config, model.sem)
    for bucket in make_buckets(list(trees), model.config.data.bucket_sizes, spec, min_count=1):
        for start, stop in _chunks(len(bucket.indices), batch_size):
            idx = list(bucket.indices[start:stop])
            try:
                batch = trees_to_batch([trees[i] for i in idx], bucket.spec, model.sem, batch_size=batch_size)
            except ValueError as e:
                raise InferenceError(str(e)) from None
            yield idx, batch


def reconstruct_trees(model: TrainedModel, trees: Sequence[Node], batch_size: int = DEFAULT_BATCH) -> list[Node]:
    """Encode (posterior mean) and free-decode each tree; results in input order."""
    from jaxstruct.model.vae import reconstruct

    out: list[Node | None] = [None] * len(trees)
    for idx, batch in _batches_by_bucket(model, trees, batch_size):
        for i, tree in zip(idx, reconstruct(model.params, batch, model.config.model)):
            out[i] = tree
    return out


def posteriors(model: TrainedModel, trees: Sequence[Node], batch_size: int = DEFAULT_BATCH
               ) -> tuple[np.ndarray, np.ndarray]:
    """Posterior means and log-variances, each (len(trees), feature_size)."""
    from jaxstruct.model.vae import encode_jit

    f = model.config.model.feature_size
    mu, logvar = np.zeros((len(trees), f), np.float32), np.zeros((len(trees), f), np.float32)
    for idx, batch in _batches_by_bucket(model, trees, batch_size):
        m, lv = encode_jit(model.params, batch, model.config.model)
        mu[idx], logvar[idx] = np.asarray(m)[: len(idx)], np.asarray(lv)[: len(idx)]
    return mu, logvar


def encode_trees(model: TrainedModel, trees: Sequence[Node], batch_size: int = DEFAULT_BATCH) -> np.ndarray:
    """Posterior means, (len(trees), feature_size)."""
    return posteriors(model, trees, batch_size)[0]


def interpolate_trees(model: TrainedModel, tree_a: Node, tree_b: Node, steps: int) -> list[Node]:
    """Decodings of ``(1 - t) mu_a + t mu_b`` for ``steps`` values of t from 0 to 1."""
    mu = encode_trees(model, [tree_a, tree_b], batch_size=2)
    ts = np.linspace(0.0, 1.0, steps, dtype=np.float32)[:, None]
    return decode_latents(model, (1.0 - ts) * mu[0] + ts * mu[1], batch_size=min(DEFAULT_BATCH, steps))

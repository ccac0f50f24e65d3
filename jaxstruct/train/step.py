"""The jitted training and evaluation steps.

StructureNet (code/train_box.py): Adam at lr 1e-3, StepLR every 500 steps by 0.9 (stepped
per batch), the mean loss over a batch of 32 shapes. ``config.py`` defines
``weight_decay=1e-5`` but ``train_box.py`` never passes it to Adam, so the default here is
0; a positive value is applied the way ``torch.optim.Adam(weight_decay=...)`` would (L2 added
to the gradient before Adam).
"""

from __future__ import annotations

from typing import Callable, NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
import optax

from jaxstruct.data.batch import TreeBatch
from jaxstruct.model.vae import ExtraLoss, ModelConfig, init_params, loss_fn


class TrainState(NamedTuple):
    step: jax.Array  # () int32, steps attempted
    params: dict
    opt_state: optax.OptState
    rng: jax.Array  # PRNG key for the posterior samples
    n_skipped: jax.Array = np.zeros((), np.int32)  # steps skipped by the NaN guard
    # an exponential moving average of params (``train.ema_decay`` > 0), what sampling uses;
    # None (no leaves: checkpoints without it keep their layout) when off
    ema_params: dict | None = None


LR_SCHEDULES = ("step", "cosine")


def learning_rate_schedule(lr: float = 1e-3, decay_every: int = 500, decay_rate: float = 0.9,
                           kind: str = "step", total_steps: int = 0,
                           final_fraction: float = 0.01, cooldown_steps: int = 0) -> optax.Schedule:
    """The learning rate at each optimizer step. ``"step"``: StructureNet's staircase StepLR,
    ``lr * decay_rate ** (step // decay_every)``; ``"cosine"``: a cosine from ``lr`` down to
    ``lr * final_fraction`` at ``total_steps`` (a short run that ends converged), flat after.
    ``cooldown_steps`` > 0: the last that many of ``total_steps`` fall linearly from the
    schedule's rate at their start to 0 at ``total_steps`` (the whole run when it is shorter)."""
    if kind == "cosine":
        base = optax.cosine_decay_schedule(lr, decay_steps=max(int(total_steps), 1), alpha=final_fraction)
    elif kind == "step":
        base = optax.exponential_decay(lr, transition_steps=decay_every, decay_rate=decay_rate, staircase=True)
    else:
        raise ValueError(f"learning-rate schedule must be one of {', '.join(LR_SCHEDULES)} (got {kind!r})")
    if cooldown_steps <= 0:
        return base
    start = max(int(total_steps) - int(cooldown_steps), 0)
    cooldown = optax.linear_schedule(float(base(start)), 0.0, max(int(total_steps) - start, 1))
    return optax.join_schedules([base, cooldown], [start])


def make_optimizer(lr: float = 1e-3, decay_every: int = 500, decay_rate: float = 0.9,
                   weight_decay: float = 0.0, schedule: optax.Schedule | None = None) -> optax.GradientTransformation:
    """Adam on ``schedule`` (default: StructureNet's staircase ``lr * decay_rate ** (step // decay_every)``)."""
    if schedule is None:
        schedule = learning_rate_schedule(lr, decay_every, decay_rate)
    return optax.chain(optax.add_decayed_weights(weight_decay), optax.scale_by_adam(),
                       optax.scale_by_learning_rate(schedule))


def init_train_state(key: jax.Array, config: ModelConfig, optimizer: optax.GradientTransformation,
                     params: dict | None = None, ema: bool = False) -> TrainState:
    """A fresh state (new parameters unless ``params`` is given); with ``ema`` its parameter
    average starts at the parameters."""
    k_params, k_rng = jax.random.split(key)
    params = init_params(k_params, config) if params is None else params
    return TrainState(step=jnp.zeros((), jnp.int32), params=params, opt_state=optimizer.init(params),
                      rng=k_rng, n_skipped=jnp.zeros((), jnp.int32),
                      ema_params=jax.tree.map(jnp.array, params) if ema else None)


def ema_decay_at(decay: float, updates: int, debias: bool = True) -> float:
    """The decay of the parameter average's ``updates``-th step (1, 2, ...). Debiased, it is
    ``decay (1 - decay^(k-1)) / (1 - decay^k)``: the recurrence then gives what an average from
    zero divided by ``1 - decay^k`` gives (optax's ``ema(debias=True)``), the trained parameters
    alone, the first step's weighted 1 after one step; otherwise ``decay`` itself. Past about
    1400 steps at 0.99 the two round to the same float32."""
    if not debias:
        return decay
    if updates < 1:
        raise ValueError(f"the average's step count starts at 1 (got {updates})")
    return decay * (1.0 - decay ** (updates - 1)) / (1.0 - decay ** updates)


@jax.jit
def ema_update(average, params, decay):
    """``decay * average + (1 - decay) * params``, leaf by leaf (in each leaf's dtype): one step of
    ``train.ema_decay``'s parameter average. Jitted apart from the train step, which passes
    ``ema_params`` through untouched, so runs with and without an average share its compilation."""
    return jax.tree.map(lambda a, p: (decay * a + (1.0 - decay) * p).astype(a.dtype), average, params)


def _all_finite(tree) -> jax.Array:
    leaves = jax.tree.leaves(tree)
    return jnp.all(jnp.stack([jnp.all(jnp.isfinite(x)) for x in leaves]))


def clip_to_norm(tree, norm: jax.Array, limit: jax.Array):
    """``tree`` scaled by min(1, limit / norm) (``norm``: the tree's global norm; limit may be inf)."""
    shrink = jnp.minimum(1.0, limit / jnp.maximum(norm, 1e-30))
    return jax.tree.map(lambda g: (g * shrink).astype(g.dtype), tree)


def warmup_scale(step: jax.Array, warmup_steps: int, start_step: int = 0) -> jax.Array:
    """A loss weight's factor at optimizer step ``step``: 0 before ``start_step``, then rising
    linearly to 1 over ``warmup_steps`` steps (1 from ``start_step`` on when 0; 1 throughout
    with both 0, StructureNet's setting for the KL)."""
    step = step.astype(jnp.float32) - start_step
    if warmup_steps <= 0:
        return (step >= 0).astype(jnp.float32)
    return jnp.clip((step + 1.0) / warmup_steps, 0.0, 1.0)


def step_keys(state: TrainState) -> tuple[jax.Array, jax.Array]:
    """``(next state's rng, this step's key)``: the key that samples the posterior and that an
    ``extra_loss`` folds in, so a host pre-pass can reproduce the step's forward pass."""
    rng, key = jax.random.split(state.rng)
    return rng, key


def make_train_step(config: ModelConfig, optimizer: optax.GradientTransformation,
                    extra_loss: ExtraLoss | None = None, kl_warmup_steps: int = 0,
                    extra_warmup: tuple[int, int] = (0, 0), extra_clip_norm: float = 0.0
                    ) -> Callable[[TrainState, TreeBatch], tuple[TrainState, dict[str, jax.Array]]]:
    """``train_step(state, batch, extra_inputs=None) -> (state, metrics)``, jitted
    (``extra_inputs`` is handed to ``extra_loss``; ``extra_warmup`` = (start step, warm-up
    steps) of its weight, see ``warmup_scale``). ``extra_clip_norm`` > 0: while the extra term
    is weighted, a gradient of larger global norm is scaled down to it (a physics term can spike
    the gradient, and one spike in Adam's second moment slows the later steps; StructureNet clips
    nothing, nor does this step before the extra term starts).

    A non-finite loss or gradient leaves params and optimizer state unchanged and counts in
    ``state.n_skipped``. Metrics: the terms of ``loss_fn`` (and of ``extra_loss``), the
    global ``grad_norm`` (0 for a skipped step) and ``skipped`` (1 for a skipped step).
    """
    grad_fn = jax.value_and_grad(loss_fn, has_aux=True)

    def train_step(state: TrainState, batch: TreeBatch, extra_inputs=None) -> tuple[TrainState, dict[str, jax.Array]]:
        _, key = step_keys(state)
        kl_scale = warmup_scale(state.step, kl_warmup_steps)
        extra_scale = warmup_scale(state.step, extra_warmup[1], extra_warmup[0])
        (loss, metrics), grads = grad_fn(state.params, batch, key, config, extra_loss, kl_scale, extra_inputs,
                                         extra_scale)
        finite = jnp.isfinite(loss) & _all_finite(grads)
        safe_grads = jax.tree.map(lambda g: jnp.where(finite, g, 0.0), grads)
        grad_norm = optax.tree.norm(safe_grads)
        if extra_clip_norm > 0:
            safe_grads = clip_to_norm(safe_grads, grad_norm, jnp.where(extra_scale > 0, extra_clip_norm, jnp.inf))
        updates, new_opt_state = optimizer.update(safe_grads, state.opt_state, state.params)
        new_params = optax.apply_updates(state.params, updates)
        def keep(new, old):
            return jnp.where(finite, new, old)

        state = TrainState(step=state.step + 1, params=jax.tree.map(keep, new_params, state.params),
                           opt_state=jax.tree.map(keep, new_opt_state, state.opt_state),
                           rng=step_keys(state)[0],
                           n_skipped=state.n_skipped + (~finite).astype(jnp.int32),
                           ema_params=state.ema_params)
        metrics = dict(metrics, grad_norm=grad_norm,
                       skipped=(~finite).astype(jnp.int32))
        return state, metrics

    return jax.jit(train_step)


def make_eval_step(config: ModelConfig, extra_loss: ExtraLoss | None = None
                   ) -> Callable[[dict, TreeBatch, jax.Array], dict[str, jax.Array]]:
    """``eval_step(params, batch, key, extra_inputs=None) -> metrics`` (the loss terms), jitted."""

    def eval_step(params: dict, batch: TreeBatch, key: jax.Array, extra_inputs=None) -> dict[str, jax.Array]:
        return loss_fn(params, batch, key, config, extra_loss, extra_inputs=extra_inputs)[1]

    return jax.jit(eval_step)

"""The training loop: ``train(config, run_dir, resume=False) -> summary``.

A run directory holds

* ``config.yaml`` — the configuration used (``jaxstruct.train.config`` layout);
* ``metrics.csv`` — one row per ``train.log_every`` optimizer steps (``split=train``, means
  over those steps) and one per epoch (``split=val``, the mean over all validation shapes);
  columns ``split, epoch, step, lr, wall_s``, the loss terms of ``loss_fn`` (sorted), then
  ``grad_norm`` (train rows) and ``skipped_updates`` (the NaN guard's running count);
* ``checkpoints/step_<N>/`` — every ``train.checkpoint_every`` steps, on SIGINT/SIGTERM and at
  the end (``jaxstruct.train.checkpoint`` format): the ``TrainState`` and, as metadata, the
  position in the epoch, the state of the numpy Generator that orders the data, and the
  partial sums of the pending metrics row;
* ``summary.json`` — what ``train`` returns; ``tb/`` — TensorBoard scalars when
  ``tensorboardX`` is importable.

Resuming replays the epoch's batch plan from the saved Generator state and skips the batches
already done, so a resumed run ends with the same parameters, bit for bit, as one that was
never interrupted (on the same machine and software).
"""

from __future__ import annotations

import csv
import functools
import json
import math
import os
import signal
import sys
import time
from typing import Callable, NamedTuple, Sequence

import numpy as np

from jaxstruct.machine import describe as describe_machine
from jaxstruct.train import checkpoint as ckpt
from jaxstruct.train import input_pipeline as pipeline
from jaxstruct.train.input_pipeline import Prepared, assemble_batch, base_spec, encode_split
from jaxstruct.train import sharding
from jaxstruct.train.config import (RunConfig, config_to_dict, load_config, save_config, schedule_follows_run_length,
                                    training_differences, unset_training_keys)

CONFIG_FILE = "config.yaml"
METRICS_FILE = "metrics.csv"
SUMMARY_FILE = "summary.json"
LEADING_COLUMNS = ("split", "epoch", "step", "lr", "wall_s")
TRAILING_COLUMNS = ("skipped_updates",)


class TrainError(ValueError):
    """A user mistake that stops training before it starts; ``str()`` is one line."""


class TrainingInterrupted(KeyboardInterrupt):
    """SIGINT / SIGTERM: a checkpoint was saved; ``str()`` says where and how to resume."""


class Position(NamedTuple):
    """Where the loop is, as saved in a checkpoint's metadata."""

    epoch: int                 # 0-based epoch in progress
    batch_in_epoch: int        # batches of this epoch already trained on
    epoch_rng_state: dict      # data-order Generator state at the start of this epoch
    metrics_rows: int          # data rows of metrics.csv written so far
    pending: dict              # metric name -> sum over the steps since the last train row
    pending_steps: int
    last_val_step: int         # optimizer step of the latest validation row (-1: none)


# ----------------------------------------------------------------------------- small helpers

def schedule_settings(config: RunConfig, total_steps: int) -> tuple:
    """The arguments of ``step.learning_rate_schedule`` for a run of ``total_steps`` updates."""
    t = config.train
    # StepLR does not depend on the run's length: runs of any length share one compiled step
    total = int(total_steps) if schedule_follows_run_length(t) else 0
    return (t.lr, t.lr_decay_every, t.lr_decay_by, t.lr_schedule, total, t.lr_final_fraction, t.lr_cooldown_steps)


def kl_warmup_length(config: RunConfig, total_steps: int) -> int:
    """The KL warm-up's length in steps for a run of ``total_steps`` updates: ``train.kl_warmup_steps``,
    or ``train.kl_warmup_fraction`` of the run where that is shorter (at least one step)."""
    t = config.train
    if t.kl_warmup_fraction <= 0 or t.kl_warmup_steps == 0:
        return t.kl_warmup_steps
    return min(t.kl_warmup_steps, max(1, round(t.kl_warmup_fraction * int(total_steps))))


def planned_steps(config: RunConfig, train: Prepared) -> int:
    """Optimizer steps the configured run makes: epochs of ``train``'s batches, capped by max_steps."""
    t = config.train
    total = batches_per_epoch(train, t.batch_size) * t.epochs
    return total if t.max_steps is None else min(total, t.max_steps)


# progress-bar name -> summed loss terms (StructureNet's console columns)
PROGRESS_TERMS = {"loss": ("total",), "box": ("box",), "struct": ("leaf", "exists", "semantic"),
                  "edge": ("edge_exists",), "kl": ("kldiv",)}


def running_losses(running: dict[str, float], values: dict[str, float], decay: float = 0.9) -> dict[str, float]:
    """Exponential moving averages of a few loss terms for the progress bar (non-finite values,
    from skipped steps, are left out)."""
    out = dict(running)
    for short, names in PROGRESS_TERMS.items():
        if not all(n in values for n in names):
            continue
        value = sum(values[n] for n in names)
        if math.isfinite(value):
            out[short] = value if short not in out else decay * out[short] + (1 - decay) * value
    return out


def _mean_rows(rows: Sequence[dict], weights: Sequence[float] | None = None) -> dict[str, float]:
    weights = np.ones(len(rows)) if weights is None else np.asarray(weights, float)
    return {k: float(np.dot([r[k] for r in rows], weights) / weights.sum()) for k in rows[0]}


def _host_metrics(metrics: dict) -> dict[str, float]:
    import jax

    return {k: float(v) for k, v in jax.device_get(metrics).items()}


class _StopFlag:
    """SIGINT/SIGTERM set a flag that the loop checks between steps (a second signal aborts)."""

    def __init__(self):
        self.signal_name: str | None = None
        self._previous: dict = {}

    def __enter__(self):
        try:
            for sig in (signal.SIGINT, signal.SIGTERM):
                self._previous[sig] = signal.signal(sig, self._handle)
        except ValueError:  # not the main thread: no graceful stop
            self._previous.clear()
        return self

    def _handle(self, signum, frame):
        self.signal_name = signal.Signals(signum).name
        for sig, handler in self._previous.items():
            signal.signal(sig, handler)

    def __exit__(self, *exc):
        for sig, handler in self._previous.items():
            signal.signal(sig, handler)
        return False


class _MetricsLog:
    """metrics.csv (append-only, truncated to a checkpoint's row count on resume) and TensorBoard."""

    def __init__(self, run_dir: str, keep_rows: int | None, tensorboard: bool):
        self.path = os.path.join(run_dir, METRICS_FILE)
        self.columns: list[str] | None = None
        self.rows = 0
        if keep_rows is not None and os.path.isfile(self.path):
            with open(self.path, newline="", encoding="utf-8") as f:
                reader = csv.reader(f)
                header = next(reader, None)
                kept = [row for _, row in zip(range(keep_rows), reader)]
            if header:
                self.columns = header
                self._rewrite(kept)
                self.rows = len(kept)
        elif os.path.exists(self.path):
            os.remove(self.path)
        self.writer = _open_tensorboard(os.path.join(run_dir, "tb")) if tensorboard else None

    def _rewrite(self, rows: list[list[str]]) -> None:
        tmp = f"{self.path}.tmp{os.getpid()}"
        with open(tmp, "w", newline="", encoding="utf-8") as f:
            writer = csv.writer(f)
            writer.writerow(self.columns)
            writer.writerows(rows)
        os.replace(tmp, self.path)

    def write(self, values: dict) -> None:
        if self.columns is None:
            names = sorted(k for k in values if k not in LEADING_COLUMNS + TRAILING_COLUMNS)
            self.columns = list(LEADING_COLUMNS) + names + list(TRAILING_COLUMNS)
            self._rewrite([])
        elif any(k not in self.columns for k in values):
            self._add_columns(values)
        with open(self.path, "a", newline="", encoding="utf-8") as f:
            csv.writer(f).writerow([_csv_value(values.get(c, "")) for c in self.columns])
        self.rows += 1
        if self.writer is not None:
            for name, value in values.items():
                if name not in ("split", "epoch", "step") and isinstance(value, (int, float)):
                    self.writer.add_scalar(f"{values['split']}/{name}", value, values["step"])
            self.writer.flush()

    def _add_columns(self, values: dict) -> None:
        """New metrics (a run forked from one without physics): the earlier rows get empty cells."""
        with open(self.path, newline="", encoding="utf-8") as f:
            old = list(csv.DictReader(f))
        named = [c for c in self.columns if c not in LEADING_COLUMNS + TRAILING_COLUMNS]
        names = sorted(set(named) | {k for k in values if k not in LEADING_COLUMNS + TRAILING_COLUMNS})
        self.columns = list(LEADING_COLUMNS) + names + list(TRAILING_COLUMNS)
        self._rewrite([[row.get(c, "") for c in self.columns] for row in old])

    def last_rows(self) -> tuple[dict, dict]:
        """The latest train and val rows already in the file (after a resume), as dicts."""
        found: dict[str, dict] = {"train": {}, "val": {}}
        if self.rows and os.path.isfile(self.path):
            with open(self.path, newline="", encoding="utf-8") as f:
                for row in csv.DictReader(f):
                    found[row["split"]] = {k: _parse_csv_value(v) for k, v in row.items() if v != ""}
        return found["train"], found["val"]

    def close(self) -> None:
        if self.writer is not None:
            self.writer.close()


def _csv_value(value) -> str:
    return repr(value) if isinstance(value, float) else str(value)


def _parse_csv_value(text: str):
    for kind in (int, float):
        try:
            return kind(text)
        except ValueError:
            pass
    return text


def _open_tensorboard(log_dir: str):
    """A SummaryWriter from tensorboardX (or torch), or None when neither is installed."""
    try:
        from tensorboardX import SummaryWriter
    except ImportError:
        try:
            from torch.utils.tensorboard import SummaryWriter
        except ImportError:
            return None
    return SummaryWriter(log_dir)


def _progress_bar(total: int, initial: int, enabled: bool):
    from tqdm import tqdm

    return tqdm(total=total, initial=initial, file=sys.stderr, unit="step", dynamic_ncols=True,
                disable=not (enabled and sys.stderr.isatty()), leave=True)


# ----------------------------------------------------------------------------- setup

class _Setup(NamedTuple):
    data_dir: str
    sem: object
    train: Prepared
    val: Prepared
    optimizer: object
    learning_rate: Callable    # optimizer step -> learning rate
    train_step: Callable
    eval_step: Callable
    initial_state: object
    mesh: object               # jax.sharding.Mesh over the local devices (batch axis)


def load_model_semantics(config: RunConfig):
    from jaxstruct.data.semantics import load_semantics

    try:
        sem = load_semantics(config.model.semantics_path)
    except (OSError, ValueError) as e:
        raise TrainError(f"model.semantics_path: {e}") from None
    if sem.n_semantics != config.model.n_semantics:
        raise TrainError(f"model.n_semantics is {config.model.n_semantics} but the semantics table "
                         f"has {sem.n_semantics} ids")
    return sem


def _setup(config: RunConfig, run_dir: str) -> _Setup:
    import jax

    from jaxstruct.train.step import init_train_state, learning_rate_schedule

    sem = load_model_semantics(config)
    try:
        data_dir = pipeline.prepare_data_dir(config.data, run_dir)
        _, train_trees = pipeline.load_split_trees(data_dir, config.data.train_split)
        _, val_trees = pipeline.load_split_trees(data_dir, config.data.val_split)
    except (pipeline.DataError, ValueError) as e:
        raise TrainError(str(e)) from None
    if not train_trees or not val_trees:
        raise TrainError(f"{data_dir}: the train and val splits must not be empty "
                         f"({len(train_trees)} and {len(val_trees)} shapes)")
    try:
        buckets = pipeline.make_buckets(train_trees + val_trees, config.data.bucket_sizes,
                                     base_spec(config, sem), min_count=config.train.batch_size)
    except pipeline.DataError as e:
        raise TrainError(str(e)) from None
    n_train = len(train_trees)
    try:
        train = encode_split(train_trees, pipeline.split_buckets(buckets, 0, n_train), sem, "train")
        val = encode_split(val_trees, pipeline.split_buckets(buckets, n_train, n_train + len(val_trees)), sem, "val")
    except pipeline.DataError as e:
        raise TrainError(str(e)) from None
    t = config.train
    physics = physics_settings(config, train_trees)
    total_steps = planned_steps(config, train)
    schedule = schedule_settings(config, total_steps)
    optimizer, train_step, eval_step = step_functions(config.model, schedule, t.weight_decay,
                                                      kl_warmup_length(config, total_steps), physics)
    mesh = sharding.data_mesh()
    problem = sharding.check_batch_size(t.batch_size, mesh)
    if problem:
        raise TrainError(problem)
    state = init_train_state(jax.random.key(t.seed), config.model, optimizer, ema=t.ema_decay > 0)
    return _Setup(data_dir, sem, train, val, optimizer, learning_rate_schedule(*schedule), train_step,
                  eval_step, state, mesh)


def physics_settings(config: RunConfig, train_trees: list):
    """The resolved ``PhysicsLossSettings`` of a run (None when physics is off); turns on float64.
    ``max_parts`` 0 becomes the part bucket of the largest training shape's leaf count;
    ``decode_caps: data`` the training shapes' largest node count, level width and depth."""
    from jaxstruct.data.batch import fit_spec
    from jaxstruct.shape import leaf_boxes
    from jaxstruct.train import physics_loss as pl

    p = config.physics
    if not p.enabled:
        return None
    pl.enable_float64()
    max_parts = p.max_parts or pl.part_bucket(max(len(leaf_boxes(t)) for t in train_trees))
    decode_caps = pl.data_decode_caps(fit_spec(train_trees)) if p.decode_caps == "data" else None
    return pl.PhysicsLossSettings(w_moi=p.w_moi, w_hp=p.w_hp, moi_loss=p.moi_loss, decoding=p.decoding,
                                  prior_samples=p.prior_samples, max_parts=max_parts,
                                  max_vertices=p.max_vertices or 12 * max_parts, fraction=p.fraction,
                                  start_step=p.start_step, warmup_steps=p.warmup_steps, host=p.host,
                                  physics=pl.PhysicsConfig(exact=p.exact), reach=p.reach, w_gap=p.w_gap,
                                  gap_power=p.gap_power, through_encoder=p.through_encoder,
                                  clip_grad_norm=p.clip_grad_norm, clip_shape_grad_norm=p.clip_shape_grad_norm,
                                  w_hover_gap=p.w_hover_gap,
                                  hover_gap_tol=p.hover_gap_tol, decode_caps=decode_caps,
                                  solver_start=p.solver_start)


@functools.lru_cache(maxsize=4)
def step_functions(model_config, schedule: tuple, weight_decay: float, kl_warmup_steps: int = 0, physics=None):
    """``(optimizer, train_step, eval_step)``, cached so that runs in one process (a resumed run,
    tests) reuse the compiled steps. ``schedule``: ``schedule_settings``; ``physics``:
    ``PhysicsLossSettings`` or None."""
    from jaxstruct.train import physics_loss as pl
    from jaxstruct.train.step import learning_rate_schedule, make_eval_step, make_optimizer, make_train_step

    optimizer = make_optimizer(weight_decay=weight_decay, schedule=learning_rate_schedule(*schedule))
    extra = None if physics is None else pl.PhysicsLoss(physics, model_config)
    warmup = (0, 0) if physics is None else (physics.start_step, physics.warmup_steps)
    clip = 0.0 if physics is None else physics.clip_grad_norm
    train_step = make_train_step(model_config, optimizer, extra_loss=extra, kl_warmup_steps=kl_warmup_steps,
                                 extra_warmup=warmup, extra_clip_norm=clip)
    eval_step = make_eval_step(model_config, extra_loss=extra)
    if physics is not None and physics.host == "prepass":
        train_step, eval_step = pl.prepass_train_step(train_step, extra), pl.prepass_eval_step(eval_step, extra)
    return optimizer, train_step, eval_step


def _start_position(config: RunConfig) -> Position:
    rng = np.random.default_rng([config.train.seed, 1])
    return Position(epoch=0, batch_in_epoch=0, epoch_rng_state=pipeline.generator_state(rng),
                    metrics_rows=0, pending={}, pending_steps=0, last_val_step=-1)


def _check_run_dir(config: RunConfig, run_dir: str, resume: bool) -> str | None:
    """The checkpoint to resume from (None: start fresh); raises TrainError."""
    latest = ckpt.latest_checkpoint(run_dir)
    saved_config = os.path.join(run_dir, CONFIG_FILE)
    if not resume:
        if latest is not None or os.path.exists(os.path.join(run_dir, METRICS_FILE)):
            raise TrainError(f"{run_dir} already holds a run: pass --resume to continue it, or choose another --out")
        return None
    if os.path.isfile(saved_config):
        try:
            previous = load_config(saved_config)
        except ValueError as e:
            raise TrainError(str(e)) from None
        # a key the saved file does not set (it predates the key) records nothing to keep
        unset = set(unset_training_keys(saved_config))
        changed = [k for k in training_differences(previous, config) if k not in unset]
        if changed:
            raise TrainError(f"{run_dir}: the config differs from the run's {CONFIG_FILE} in "
                             f"{', '.join(changed)} (resume with the saved config)")
    return latest


# ----------------------------------------------------------------------------- validation

def validate(eval_step, params, prepared: Prepared, batch_size: int, seed: int, mesh=None) -> dict[str, float]:
    """Mean loss terms over every shape of a split (batch means weighted by valid shapes).
    The posterior samples use keys fixed by ``seed`` and the batch number."""
    import jax

    mesh = sharding.data_mesh() if mesh is None else mesh
    rows, weights = [], []
    base_key = jax.random.key(seed)
    for k, planned in enumerate(pipeline.fixed_batches(prepared.buckets, batch_size)):
        batch = sharding.shard_batch(assemble_batch(prepared, planned, batch_size), mesh)
        rows.append(_host_metrics(eval_step(params, batch, jax.random.fold_in(base_key, k))))
        weights.append(len(planned.indices))
    return _mean_rows(rows, weights)


# ----------------------------------------------------------------------------- the loop

class _Run:
    """The mutable side of a run: the TrainState, the loop position, the log and timings."""

    def __init__(self, config: RunConfig, run_dir: str, setup: _Setup, state, position: Position,
                 log: _MetricsLog, started: float):
        self.config, self.run_dir, self.setup = config, run_dir, setup
        self.state, self.position, self.log, self.started = state, position, log, started
        self.last_train_row, self.last_val_row = log.last_rows()
        self.compile_s: dict[int, float] = {}
        self.steps_timed, self.time_in_steps = 0, 0.0
        self.running: dict[str, float] = {}

    @property
    def step(self) -> int:
        return int(self.state.step)

    @property
    def n_skipped(self) -> int:
        return int(self.state.n_skipped)

    def _row(self, split: str, values: dict[str, float], n_updates: int) -> dict:
        return {"split": split, "epoch": self.position.epoch, "step": self.step,
                "lr": float(self.setup.learning_rate(n_updates)), "wall_s": time.perf_counter() - self.started,
                **values, "skipped_updates": self.n_skipped}

    def train_on(self, planned: pipeline.PlannedBatch, batch_number: int) -> dict[str, float]:
        """One optimizer step on a planned batch, then the metrics bookkeeping."""
        t = self.config.train
        batch = sharding.shard_batch(assemble_batch(self.setup.train, planned, t.batch_size), self.setup.mesh)
        tick = time.perf_counter()
        self.state, metrics = self._step(batch)
        values = _host_metrics(metrics)
        elapsed = time.perf_counter() - tick
        bucket_size = self.setup.train.buckets[planned.bucket].size
        if bucket_size in self.compile_s:
            self.steps_timed, self.time_in_steps = self.steps_timed + 1, self.time_in_steps + elapsed
        else:
            self.compile_s[bucket_size] = elapsed  # the first step of a bucket compiles it
        values.pop("skipped", None)
        pos = self.position
        pending = {name: pos.pending.get(name, 0.0) + v for name, v in values.items()}
        self.position = pos._replace(batch_in_epoch=batch_number + 1, pending=pending,
                                     pending_steps=pos.pending_steps + 1)
        if self.position.pending_steps >= t.log_every:
            means = {n: total / self.position.pending_steps for n, total in pending.items()}
            self.last_train_row = self._row("train", means, self.step - 1 - self.n_skipped)
            self.log.write(self.last_train_row)
            self.position = self.position._replace(metrics_rows=self.log.rows, pending={}, pending_steps=0)
        self.running = running_losses(self.running, values)
        return values

    def _step(self, batch):
        """The jitted train step, then the parameter average's step (``train.ema_decay``)."""
        from jaxstruct.train.step import ema_decay_at, ema_update

        average = self.state.ema_params
        if average is None:
            return self.setup.train_step(self.state, batch)
        t = self.config.train
        decay = ema_decay_at(t.ema_decay, self.step + 1, t.ema_debias)
        state, metrics = self.setup.train_step(self.state._replace(ema_params=None), batch)
        return state._replace(ema_params=ema_update(average, state.params, decay)), metrics

    def validate(self) -> None:
        t = self.config.train
        val = validate(self.setup.eval_step, self.state.params, self.setup.val, t.batch_size, t.seed + 2,
                       self.setup.mesh)
        self.last_val_row = self._row("val", val, self.step - self.n_skipped)
        self.log.write(self.last_val_row)
        self.position = self.position._replace(metrics_rows=self.log.rows, last_val_step=self.step)

    def save(self, reason: str) -> str:
        meta = {"position": self.position._asdict(), "epoch": self.position.epoch, "reason": reason,
                "n_skipped": self.n_skipped, "config": config_to_dict(self.config)}
        return ckpt.save_checkpoint(self.run_dir, self.step, self.state, meta, keep=self.config.train.keep_checkpoints)

    def summary(self, checkpoint: str | None, resumed_step: int | None) -> dict:
        t, setup = self.config.train, self.setup
        timed = self.time_in_steps > 0
        return {
            "run_dir": self.run_dir, "data_dir": setup.data_dir, "steps": self.step,
            "epochs_completed": self.position.epoch, "batches_per_epoch": batches_per_epoch(setup.train, t.batch_size),
            "n_train": len(setup.train.trees), "n_val": len(setup.val.trees),
            "buckets": [{"size": b.size, "n_train": len(b.indices)} for b in setup.train.buckets],
            "skipped_updates": self.n_skipped, "resumed_from_step": resumed_step,
            "kl_warmup_steps": kl_warmup_length(self.config, planned_steps(self.config, setup.train)),
            "final_train": self.last_train_row, "final_val": self.last_val_row, "checkpoint": checkpoint,
            "compile_s": {str(k): v for k, v in self.compile_s.items()},
            "steps_per_s": self.steps_timed / self.time_in_steps if timed else None,
            "shapes_per_s": self.steps_timed * t.batch_size / self.time_in_steps if timed else None,
            "wall_s": time.perf_counter() - self.started,
            "machine": describe_machine(),
        }


def batches_per_epoch(train: Prepared, batch_size: int) -> int:
    return sum(math.ceil(len(b.indices) / batch_size) for b in train.buckets)


def _restore(setup: _Setup, config: RunConfig, checkpoint: str | None):
    """``(state, position, resumed step or None)`` from a checkpoint, or the fresh start."""
    if checkpoint is None:
        return setup.initial_state, _start_position(config), None
    try:
        state, meta = ckpt.load_pytree(checkpoint, like=setup.initial_state)
    except ckpt.CheckpointError as e:
        raise TrainError(str(e)) from None
    return state, Position(**meta["position"]), int(meta["step"])


def _write_summary(run_dir: str, summary: dict) -> None:
    tmp = os.path.join(run_dir, f"{SUMMARY_FILE}.tmp{os.getpid()}")
    with open(tmp, "w", encoding="utf-8") as f:
        json.dump(summary, f, indent=1)
    os.replace(tmp, os.path.join(run_dir, SUMMARY_FILE))


def train(config: RunConfig, run_dir: str, resume: bool = False, *,
          on_step: Callable[[int], None] | None = None) -> dict:
    """Train (or, with ``resume``, continue) a run in ``run_dir``; returns the summary dict.

    ``on_step(step)`` is called after every optimizer step and its bookkeeping (hooks, tests).
    Raises ``TrainError`` for user mistakes and ``TrainingInterrupted`` after SIGINT/SIGTERM
    (a checkpoint is saved first).
    """
    started = time.perf_counter()
    run_dir = os.fspath(run_dir)
    resume_from = _check_run_dir(config, run_dir, resume)
    setup = _setup(config, run_dir)  # data problems stop here, before the run directory is written
    os.makedirs(run_dir, exist_ok=True)
    save_config(config, os.path.join(run_dir, CONFIG_FILE))
    state, position, resumed_step = _restore(setup, config, resume_from)
    state = sharding.replicate(state, setup.mesh)
    log = _MetricsLog(run_dir, position.metrics_rows if resume_from is not None else None, config.train.tensorboard)
    run = _Run(config, run_dir, setup, state, position, log, started)
    t = config.train

    def budget_left() -> bool:
        return t.max_steps is None or run.step < t.max_steps

    total_steps = planned_steps(config, setup.train)
    bar = _progress_bar(total_steps, min(run.step, total_steps), t.progress)
    checkpoint = resume_from
    try:
        with _StopFlag() as stop:
            while run.position.epoch < t.epochs and budget_left():
                rng = pipeline.generator_from_state(run.position.epoch_rng_state)
                plan = pipeline.plan_epoch(setup.train.buckets, t.batch_size, rng)  # replays on resume
                for k in range(run.position.batch_in_epoch, len(plan)):
                    if not budget_left():
                        break
                    run.train_on(plan[k], k)
                    bar.set_postfix({**{name: f"{v:.3f}" for name, v in run.running.items()},
                                     "skipped": run.n_skipped}, refresh=False)
                    bar.update(1)
                    if run.step % t.checkpoint_every == 0:
                        checkpoint = run.save("periodic")
                    if on_step is not None:
                        on_step(run.step)
                    if stop.signal_name is not None:
                        checkpoint = run.save(stop.signal_name)
                        raise TrainingInterrupted(f"{stop.signal_name} at step {run.step}: checkpoint saved "
                                                  f"to {checkpoint}; continue with --resume")
                else:  # the epoch is complete
                    run.validate()
                    run.position = run.position._replace(epoch=run.position.epoch + 1, batch_in_epoch=0,
                                                         epoch_rng_state=pipeline.generator_state(rng))
                    continue
                break  # max_steps reached inside the epoch
            if run.position.last_val_step != run.step:
                run.validate()
            checkpoint = run.save("final")
    finally:
        bar.close()
        log.close()
    summary = run.summary(checkpoint, resumed_step)
    _write_summary(run_dir, summary)
    return summary

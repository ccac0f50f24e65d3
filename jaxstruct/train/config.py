"""Run configuration: YAML files with sections kept apart — ``data``, ``model``, ``train``,
``physics`` (the MOI + Hover Penalty terms, off unless ``physics.enabled``) and ``sample`` (the
latent distribution new shapes are drawn from).

``load_config(path, overrides)`` reads a file (any subset of keys; the rest take the defaults
below, which are ``configs/synthetic_chair.yaml``; ``extends: NAME`` starts from the file NAME
beside it, else from the shipped config NAME), applies ``section.key=value`` overrides
(values parsed as YAML scalars or flow lists), and checks every key and type. Mistakes raise
``ConfigError`` whose message is one line naming the file (or the override) and the key.

The ``model`` section is ``jaxstruct.model.vae.ModelConfig``'s fields; it is validated
against that class, imported only when a config is loaded.
"""

from __future__ import annotations

import dataclasses
import os
import re
import types
import typing
from typing import Any

import yaml

SECTIONS = ("data", "model", "train", "physics", "sample")
LATENT_PRIORS = ("standard", "fitted", "aggregate")
DATA_SOURCES = ("synthetic", "files")
DEFAULT_CONFIG_NAME = "synthetic_chair"


class ConfigError(ValueError):
    """A user mistake in a config file or override; ``str()`` is one line."""


@dataclasses.dataclass(frozen=True)
class DataConfig:
    """Where shapes come from and how they are split and bucketed."""

    source: str = "synthetic"          # "synthetic": generated on the fly; "files": a chair_hier/ dir
    dir: str | None = None             # files: the data dir; synthetic: the cache dir (None: RUN_DIR/data)
    n: int = 4000                      # synthetic: number of shapes (all splits)
    seed: int = 0                      # synthetic: generator seed
    n_parts: int | None = None         # synthetic: aim for about this many leaves (None: natural chairs)
    train_split: str = "train.txt"     # split list file names inside the data dir
    val_split: str = "val.txt"
    test_split: str = "test.txt"
    bucket_sizes: tuple[int, ...] = (16, 24, 32, 48, 64)  # node-count buckets, one compiled step each


@dataclasses.dataclass(frozen=True)
class TrainConfig:
    """Optimisation, schedule, logging and checkpointing (StructureNet's defaults)."""

    seed: int = 3124256514             # StructureNet's default seed
    epochs: int = 30
    batch_size: int = 32
    lr: float = 1e-3
    lr_decay_by: float = 0.9           # multiply the learning rate by this ...
    lr_decay_every: int = 500          # ... every this many optimizer steps (StepLR)
    lr_schedule: str = "step"          # step: StructureNet's StepLR; cosine: lr -> lr * lr_final_fraction over the run
    lr_final_fraction: float = 0.01    # cosine: the last step's learning rate over train.lr
    # > 0: the run's last this many steps take the schedule's learning rate linearly down to 0
    # (README, "The quick chairs": a final decay); 0: StructureNet's schedule as it is
    lr_cooldown_steps: int = 0
    weight_decay: float = 0.0          # StructureNet defines 1e-5 but never passes it to Adam
    kl_warmup_steps: int = 0           # KL weight ramps 0 -> 1 over this many steps (0: StructureNet)
    # > 0: ... or over this share of the run's planned steps where that is fewer, so that a
    # short run's warm-up ends (README, "A warm-up scaled to the run"); 0: kl_warmup_steps always
    kl_warmup_fraction: float = 0.0
    # > 0: the checkpoints also keep an exponential moving average of the parameters with this
    # decay a step, and sampling, reconstruction and the experiment use it (0: StructureNet's raw
    # parameters; README, "A parameter average")
    ema_decay: float = 0.0
    # the average as Adam's moments are: from zero, divided by 1 - decay^k after k steps, so it
    # holds only trained parameters from the first step on (false: from the initial parameters,
    # which keep decay^k of its weight: 20 % after 160 steps at 0.99; README, "A parameter average")
    ema_debias: bool = True
    checkpoint_every: int = 500        # optimizer steps between checkpoints (and one at the end)
    keep_checkpoints: int = 5          # newest checkpoints kept; 0 keeps all
    log_every: int = 10                # optimizer steps per metrics.csv row (means over the interval)
    max_steps: int | None = None       # stop after this many optimizer steps in total
    progress: bool = True              # tqdm bar on stderr (only when it is a terminal)
    tensorboard: bool = True           # also log to TensorBoard when tensorboardX is importable


@dataclasses.dataclass(frozen=True)
class PhysicsTrainConfig:
    """MOI + Hover Penalty in the loss (``jaxstruct.train.physics_loss``): off in StructureNet's
    configs, on in ``configs/*_physics.yaml``."""

    enabled: bool = False
    w_moi: float = 1.0                 # the paper's weights
    w_hp: float = 1.0
    moi_loss: str = "moi"              # moi (the paper's) | tension: sqrt(MOI) / weight, whose pull does not fade near 0 (README)
    decoding: str = "teacher_forced"   # teacher_forced | posterior | prior | both: which leaf boxes are scored (README)
    prior_samples: int = 0             # prior / both: free decodings of z ~ N(0, I) a step (0: batch_size)
    reach: float = 0.0                 # > 0: parts this close count as touching in the loss, and ...
    w_gap: float = 0.0                 # ... their loaded gaps are closed with this weight (the repair's gap term)
    gap_power: float = 2.0             # 2: squared excess gaps (the repair's); 1: linear (an even pull at every gap)
    through_encoder: bool = False      # the physics gradient also trains the encoder, through z (README)
    clip_grad_norm: float = 0.0        # > 0: from start_step, gradients of larger global norm are scaled down to it
    clip_shape_grad_norm: float = 0.0  # > 0: each shape's MOI + HP gradient on its leaf boxes is clipped to this (README)
    w_hover_gap: float = 0.0           # each hovering cluster's closest gap (verdict's tolerances) is closed with this weight
    hover_gap_tol: float = 1.0         # < 1: ... its clusters found with the verdict's tolerances times this (README)
    # posterior / prior / both: the free decodings' caps; data: the training data's node count,
    # level width and depth (decodings they change are left out); model: the model's caps
    decode_caps: str = "data"
    max_parts: int = 0                 # leaves a shape's physics holds (0: the training data's largest, bucketed)
    max_vertices: int = 0              # interface vertices a shape's physics holds (0: 12 per part)
    # where the batched MOI solve starts Newton: interior_point (Mehrotra's method, then its
    # active set) or smoothing (lambda = 0 on the smoothing path); README, "The batched solve"
    solver_start: str = "interior_point"
    fraction: float = 1.0              # share of each batch scored (the seed paper: 0.125)
    start_step: int = 0                # weight 0 before this optimizer step (the MOI is still logged) ...
    warmup_steps: int = 0              # ... then rising linearly to 1 over this many steps
    host: str = "callback"             # callback (inside the jitted step) | prepass (a forward pass first)
    # polish each MOI to the exact optimum (as ``jaxstruct moi`` reports it); off: the relaxed
    # optimum (1e-5 to 3e-2 relative below it) and its implicit gradient, which is all a loss
    # needs, and saves the polish's 1.1-1.7x of the solve
    exact: bool = False


@dataclasses.dataclass(frozen=True)
class SampleConfig:
    """Where ``sample`` (and the demo, the experiment) draws latents from."""

    # standard: z ~ N(0, I), StructureNet's; fitted: the Gaussian moment-matched to the training
    # shapes' aggregate posterior (README, "The quick chairs"); aggregate: that mixture of
    # posteriors itself (README, "The physics experiment")
    prior: str = "standard"


@dataclasses.dataclass(frozen=True)
class RunConfig:
    """A whole run's configuration; ``model`` is a ``ModelConfig``."""

    data: DataConfig
    model: Any
    train: TrainConfig
    physics: PhysicsTrainConfig = PhysicsTrainConfig()
    sample: SampleConfig = SampleConfig()
    path: str | None = dataclasses.field(default=None, compare=False)  # the file it came from


# Keys that may differ between a run's saved config and a resumed run.
RESUMABLE_KEYS = frozenset({"train.epochs", "train.max_steps", "train.progress", "train.tensorboard",
                            "train.checkpoint_every", "train.keep_checkpoints"})


# ----------------------------------------------------------------------------- YAML

class _Loader(yaml.SafeLoader):
    """SafeLoader that also reads ``1e-3`` (no dot) as a float, as YAML 1.2 does."""


_Loader.add_implicit_resolver(
    "tag:yaml.org,2002:float",
    re.compile(r"""^(?:[-+]?(?:[0-9][0-9_]*)\.[0-9_]*(?:[eE][-+]?[0-9]+)?
                  |[-+]?(?:[0-9][0-9_]*)(?:[eE][-+]?[0-9]+)
                  |\.[0-9_]+(?:[eE][-+][0-9]+)?
                  |[-+]?\.(?:inf|Inf|INF)
                  |\.(?:nan|NaN|NAN))$""", re.X),
    list("-+0123456789."))


def _parse_yaml(text: str, source: str) -> Any:
    try:
        return yaml.load(text, Loader=_Loader)
    except yaml.YAMLError as e:
        mark = getattr(e, "problem_mark", None)
        where = f" at line {mark.line + 1}" if mark is not None else ""
        problem = getattr(e, "problem", None) or str(e).splitlines()[0]
        raise ConfigError(f"{source}: YAML syntax error{where}: {problem}") from None


# ----------------------------------------------------------------------------- schema

def _model_config_class():
    from jaxstruct.model.vae import ModelConfig

    return ModelConfig


def _section_fields(section: str) -> dict[str, Any]:
    """key → type hint of one section."""
    cls = {"data": DataConfig, "train": TrainConfig, "physics": PhysicsTrainConfig,
           "sample": SampleConfig}.get(section) or _model_config_class()
    hints = typing.get_type_hints(cls)
    return {f.name: hints[f.name] for f in dataclasses.fields(cls)}


def _type_name(hint: Any) -> str:
    args = [a for a in typing.get_args(hint) if a is not type(None)]
    origin = typing.get_origin(hint)
    if origin in (typing.Union, types.UnionType):
        return " or ".join([_type_name(a) for a in args] + ["null"])
    if origin in (tuple, list):
        return f"a list of {_type_name(args[0])}s" if args else "a list"
    return {int: "an integer", float: "a number", bool: "true or false", str: "a string"}.get(hint, str(hint))


def _coerce(value: Any, hint: Any) -> Any:
    """``value`` converted to ``hint``; raises TypeError when it does not fit."""
    origin = typing.get_origin(hint)
    if origin in (typing.Union, types.UnionType):
        if value is None and type(None) in typing.get_args(hint):
            return None
        for arg in typing.get_args(hint):
            if arg is type(None):
                continue
            try:
                return _coerce(value, arg)
            except TypeError:
                pass
        raise TypeError
    if origin in (tuple, list):
        if not isinstance(value, (list, tuple)):
            raise TypeError
        item = typing.get_args(hint)[0] if typing.get_args(hint) else Any
        items = [v if item is Any else _coerce(v, item) for v in value]
        return tuple(items) if origin is tuple else items
    if hint is bool:
        if isinstance(value, bool):
            return value
        raise TypeError
    if hint is int:
        if isinstance(value, int) and not isinstance(value, bool):
            return value
        raise TypeError
    if hint is float:
        if isinstance(value, (int, float)) and not isinstance(value, bool):
            return float(value)
        raise TypeError
    if hint is str:
        if isinstance(value, str):
            return value
        raise TypeError
    return value


def _apply(sections: dict[str, dict], dotted: str, value: Any, source: str) -> None:
    """Set ``sections[section][key] = value`` after checking the key and the value's type."""
    section, _, key = dotted.partition(".")
    if section not in SECTIONS:
        raise ConfigError(f"{source}: unknown section '{section}' (expected one of {', '.join(SECTIONS)})")
    fields = _section_fields(section)
    if key not in fields:
        raise ConfigError(f"{source}: unknown key '{dotted}'")
    try:
        sections[section][key] = _coerce(value, fields[key])
    except TypeError:
        raise ConfigError(f"{source}: '{dotted}' must be {_type_name(fields[key])} (got {value!r})") from None


# ----------------------------------------------------------------------------- load / save

def default_config() -> RunConfig:
    """The embedded default (identical to ``configs/synthetic_chair.yaml``)."""
    return RunConfig(data=DataConfig(), model=_model_config_class()(), train=TrainConfig())


def config_to_dict(config: RunConfig) -> dict[str, dict]:
    """Plain nested dict (lists for tuples), the layout of a config file."""

    def plain(v):
        return [plain(x) for x in v] if isinstance(v, (list, tuple)) else v

    model = config.model.to_dict() if hasattr(config.model, "to_dict") else dataclasses.asdict(config.model)
    return {"data": {k: plain(v) for k, v in dataclasses.asdict(config.data).items()},
            "model": {k: plain(v) for k, v in model.items()},
            "train": {k: plain(v) for k, v in dataclasses.asdict(config.train).items()},
            "physics": dataclasses.asdict(config.physics), "sample": dataclasses.asdict(config.sample)}


def config_from_dict(data: Any, source: str = "<dict>", overrides: list[str] = ()) -> RunConfig:
    """Build and validate a config from a nested dict plus ``section.key=value`` overrides."""
    if data is None:
        data = {}
    if not isinstance(data, dict):
        raise ConfigError(f"{source}: the top level must be a mapping with sections {', '.join(SECTIONS)}")
    sections: dict[str, dict] = {s: {} for s in SECTIONS}
    for section, body in data.items():
        if section not in SECTIONS:
            raise ConfigError(f"{source}: unknown section '{section}' (expected one of {', '.join(SECTIONS)})")
        if body is None:
            continue
        if not isinstance(body, dict):
            raise ConfigError(f"{source}: section '{section}' must be a mapping")
        for key, value in body.items():
            _apply(sections, f"{section}.{key}", value, source)
    for text in overrides:
        dotted, value = parse_override(text)
        _apply(sections, dotted, value, f"override '{text}'")
    model_cls = _model_config_class()
    config = RunConfig(data=DataConfig(**sections["data"]),
                       model=_build_model_config(model_cls, sections["model"], source),
                       train=TrainConfig(**sections["train"]),
                       physics=PhysicsTrainConfig(**sections["physics"]),
                       sample=SampleConfig(**sections["sample"]),
                       path=None if source.startswith(("<", "override")) else source)
    validate_config(config, source)
    return config


def _build_model_config(model_cls, values: dict, source: str):
    base = model_cls().to_dict() if hasattr(model_cls, "to_dict") else dataclasses.asdict(model_cls())
    merged = {**base, **values}
    try:
        return model_cls.from_dict(merged) if hasattr(model_cls, "from_dict") else model_cls(**merged)
    except (TypeError, ValueError) as e:
        raise ConfigError(f"{source}: model: {str(e).splitlines()[0] if str(e) else type(e).__name__}") from None


def parse_override(text: str) -> tuple[str, Any]:
    """``"train.lr=1e-4"`` → ``("train.lr", 0.0001)``; the value is parsed as YAML."""
    dotted, sep, raw = text.partition("=")
    dotted = dotted.strip()
    if not sep or "." not in dotted or not dotted.replace(".", "").replace("_", "").isalnum():
        raise ConfigError(f"override '{text}': expected section.key=value (e.g. train.lr=1e-4)")
    return dotted, _parse_yaml(raw, f"override '{text}'") if raw.strip() else None


def load_config(path: str | os.PathLike | None, overrides: list[str] = ()) -> RunConfig:
    """Read a YAML config (None: the embedded default) and apply overrides."""
    if path is None:
        return config_from_dict({}, "<default config>", overrides)
    source = os.fspath(path)
    return config_from_dict(_read_with_base(source, ()), source, overrides)


def _read_with_base(source: str, chain: tuple[str, ...]) -> Any:
    """A config file's mapping; ``extends: NAME`` (a file beside it, ``.yaml`` optional) is read
    first and this file's keys override its keys section by section."""
    try:
        with open(source, encoding="utf-8") as f:
            text = f.read()
    except OSError as e:
        where = f" (extended by {chain[-1]})" if chain else ""
        raise ConfigError(f"{source}: cannot read config ({e.strerror or e}){where}") from None
    data = _parse_yaml(text, source)
    if not isinstance(data, dict) or "extends" not in data:
        return data
    data = dict(data)
    name = data.pop("extends")
    if not isinstance(name, str) or not name:
        raise ConfigError(f"{source}: 'extends' must name a config file beside it (got {name!r})")
    parent = os.path.join(os.path.dirname(source), _yaml_file_name(name))
    shipped = shipped_config_path(name) if _is_bare_name(name) else None
    if not os.path.exists(parent) and shipped is not None and os.path.exists(shipped):
        parent = shipped  # a config of one's own may extend a shipped one by name
    if os.path.abspath(parent) in [os.path.abspath(c) for c in chain + (source,)]:
        raise ConfigError(f"{source}: 'extends: {name}' makes a cycle")
    merged = _read_with_base(parent, chain + (source,)) or {}
    if not isinstance(merged, dict):
        raise ConfigError(f"{parent}: the top level must be a mapping with sections {', '.join(SECTIONS)}")
    merged = {k: dict(v) if isinstance(v, dict) else v for k, v in merged.items()}
    for section, body in data.items():
        if isinstance(body, dict) and isinstance(merged.get(section), dict):
            merged[section].update(body)
        else:
            merged[section] = body
    return merged


def config_dir() -> str:
    """The directory of the shipped configs: ``jaxstruct/configs/`` in an installed wheel, else the
    top-level ``configs/`` beside the package (an editable install or a source checkout; the wheel
    is built from that directory, so there is one copy)."""
    package = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
    installed = os.path.join(package, "configs")
    return installed if os.path.isdir(installed) else os.path.join(os.path.dirname(package), "configs")


def _yaml_file_name(name: str) -> str:
    return name if name.endswith((".yaml", ".yml")) else f"{name}.yaml"


def _is_bare_name(name: str) -> bool:
    return bool(name) and os.sep not in name and not (os.altsep and os.altsep in name)


def shipped_config_path(name: str) -> str:
    """``config_dir()/NAME.yaml`` for a bare name such as ``smoke`` (``.yaml`` optional)."""
    return os.path.join(config_dir(), _yaml_file_name(name))


def resolve_config_path(name_or_path: str, search_dir: str = "configs") -> str:
    """A config path, from any working directory: an existing file as given; for a bare name such
    as ``smoke``, ``search_dir/smoke.yaml`` when it exists (relative to the working directory),
    else the shipped ``config_dir()/smoke.yaml``. A bare name found nowhere gives the shipped path,
    so that loading it names where it was looked for; any other missing path comes back as given."""
    if os.path.exists(name_or_path) or not _is_bare_name(name_or_path):
        return name_or_path
    candidate = os.path.join(search_dir, _yaml_file_name(name_or_path))
    return candidate if os.path.exists(candidate) else shipped_config_path(name_or_path)


def save_config(config: RunConfig, path: str | os.PathLike) -> None:
    """Write the config as YAML (atomic replace)."""
    path = os.fspath(path)
    tmp = f"{path}.tmp{os.getpid()}"
    with open(tmp, "w", encoding="utf-8") as f:
        yaml.safe_dump(config_to_dict(config), f, sort_keys=False, default_flow_style=None)
    os.replace(tmp, path)


def config_differences(a: RunConfig, b: RunConfig) -> list[str]:
    """Dotted keys whose values differ between two configs."""
    da, db = config_to_dict(a), config_to_dict(b)
    return [f"{s}.{k}" for s in SECTIONS for k in da[s] if da[s][k] != db[s].get(k)]


def schedule_follows_run_length(train: "TrainConfig") -> bool:
    """Whether the learning rate at a step depends on how many steps the run makes (a cosine, a
    final decay), so that ``train.epochs`` and ``train.max_steps`` change what it trains."""
    return train.lr_schedule == "cosine" or train.lr_cooldown_steps > 0


def training_differences(a: RunConfig, b: RunConfig) -> list[str]:
    """The keys of ``config_differences`` between a saved run's config ``a`` and a new one ``b``
    that change what the run trains: not the ``RESUMABLE_KEYS`` (but the run's length where
    ``a``'s schedule follows it: its steps so far were taken on that length), not ``sample.*``
    (how a trained model is sampled), and not ``physics.*`` where physics is off in both."""
    length_matters = schedule_follows_run_length(a.train)
    resumable = RESUMABLE_KEYS - ({"train.epochs", "train.max_steps"} if length_matters else set())
    return _training_keys(config_differences(a, b), not a.physics.enabled and not b.physics.enabled, resumable)


def _training_keys(keys: list[str], physics_off: bool, resumable: frozenset = RESUMABLE_KEYS) -> list[str]:
    """Those of the dotted ``keys`` that change what a run trains: not ``resumable``, not
    ``sample.*`` (how a trained model is sampled), not ``physics.*`` when physics is off."""
    return [k for k in keys if k not in resumable and not k.startswith("sample.")
            and not (physics_off and k.startswith("physics."))]


def unset_training_keys(path: str | os.PathLike) -> list[str]:
    """The keys that change what a run trains (as in ``training_differences``) which the config
    file at ``path`` (with what it ``extends``) does not set: a run's saved config written
    before a key existed, whose resumed run would silently take the key's default."""
    source = os.fspath(path)
    written = _read_with_base(source, ()) or {}
    config = config_from_dict(written, source)  # raises unless written is a mapping of sections
    unset = [f"{section}.{k}" for section, body in config_to_dict(config).items()
             for k in body if k not in (written.get(section) or {})]
    return _training_keys(unset, not config.physics.enabled)


def validate_config(config: RunConfig, source: str) -> None:
    """Range checks beyond types; raises ``ConfigError``."""
    from jaxstruct.model.config import BOX_POINTS_BACKWARDS, INIT_SCHEMES
    from jaxstruct.physics.solver.root_find import START_MODES
    from jaxstruct.train.physics_loss import DECODE_CAPS, DECODINGS, HOST_MODES, MAX_PARTS, MOI_LOSSES
    from jaxstruct.train.step import LR_SCHEDULES

    data, train, physics = config.data, config.train, config.physics
    checks = [
        (data.source in DATA_SOURCES, "data.source", f"must be one of {', '.join(DATA_SOURCES)}"),
        (data.source != "files" or bool(data.dir), "data.dir", "must name the data directory when data.source is files"),
        (data.n >= 3, "data.n", "must be at least 3 (one shape per split)"),
        (data.n_parts is None or 4 <= data.n_parts <= 80, "data.n_parts", "must be between 4 and 80"),
        (all(b > 0 for b in data.bucket_sizes), "data.bucket_sizes", "must be positive"),
        (list(data.bucket_sizes) == sorted(set(data.bucket_sizes)), "data.bucket_sizes", "must be increasing"),
        (train.epochs >= 1, "train.epochs", "must be at least 1"),
        (train.batch_size >= 1, "train.batch_size", "must be at least 1"),
        (train.lr > 0, "train.lr", "must be positive"),
        (0 < train.lr_decay_by <= 1, "train.lr_decay_by", "must be in (0, 1]"),
        (train.lr_decay_every >= 1, "train.lr_decay_every", "must be at least 1"),
        (train.lr_schedule in LR_SCHEDULES, "train.lr_schedule", f"must be one of {', '.join(LR_SCHEDULES)}"),
        (0 <= train.lr_final_fraction <= 1, "train.lr_final_fraction", "must be in [0, 1]"),
        (train.lr_cooldown_steps >= 0, "train.lr_cooldown_steps", "must be at least 0"),
        (config.sample.prior in LATENT_PRIORS, "sample.prior", f"must be one of {', '.join(LATENT_PRIORS)}"),
        (train.weight_decay >= 0, "train.weight_decay", "must be non-negative"),
        (train.kl_warmup_steps >= 0, "train.kl_warmup_steps", "must be non-negative"),
        (0 <= train.kl_warmup_fraction <= 1, "train.kl_warmup_fraction", "must be in [0, 1] (0: off)"),
        (0 <= train.ema_decay < 1, "train.ema_decay", "must be in [0, 1) (0: off)"),
        (config.model.encoder_init in INIT_SCHEMES, "model.encoder_init", f"must be one of {', '.join(INIT_SCHEMES)}"),
        (config.model.decoder_init in INIT_SCHEMES, "model.decoder_init", f"must be one of {', '.join(INIT_SCHEMES)}"),
        (config.model.box_points_backward in BOX_POINTS_BACKWARDS, "model.box_points_backward",
         f"must be one of {', '.join(BOX_POINTS_BACKWARDS)}"),
        (config.model.kl_free_nats >= 0, "model.kl_free_nats", "must be non-negative"),
        (config.model.posterior_logvar_init is None
         or (isinstance(config.model.posterior_logvar_init, (int, float))
             and -20 <= config.model.posterior_logvar_init <= 5),
         "model.posterior_logvar_init", "must be null or a number in [-20, 5]"),
        (train.checkpoint_every >= 1, "train.checkpoint_every", "must be at least 1"),
        (train.keep_checkpoints >= 0, "train.keep_checkpoints", "must be non-negative"),
        (train.log_every >= 1, "train.log_every", "must be at least 1"),
        (train.max_steps is None or train.max_steps >= 1, "train.max_steps", "must be at least 1"),
        (0 <= train.seed < 2 ** 63, "train.seed", "must be a non-negative 63-bit integer"),
        (physics.w_moi >= 0 and physics.w_hp >= 0, "physics.w_moi/w_hp", "must be non-negative"),
        (physics.w_gap >= 0, "physics.w_gap", "must be non-negative"),
        (physics.solver_start in START_MODES, "physics.solver_start", f"must be one of {', '.join(START_MODES)}"),
        (physics.clip_grad_norm >= 0, "physics.clip_grad_norm", "must be non-negative (0: off)"),
        (physics.clip_shape_grad_norm >= 0, "physics.clip_shape_grad_norm", "must be non-negative (0: off)"),
        (physics.w_hover_gap >= 0, "physics.w_hover_gap", "must be non-negative"),
        (0 < physics.hover_gap_tol <= 1, "physics.hover_gap_tol", "must be in (0, 1]"),
        (isinstance(physics.gap_power, (int, float)) and 1 <= physics.gap_power <= 2, "physics.gap_power",
         "must be a number in [1, 2]"),
        (0 <= physics.reach <= 1, "physics.reach", "must be between 0 (off) and 1 (shape units)"),
        (physics.moi_loss in MOI_LOSSES, "physics.moi_loss", f"must be one of {', '.join(MOI_LOSSES)}"),
        (physics.decoding in DECODINGS, "physics.decoding", f"must be one of {', '.join(DECODINGS)}"),
        (physics.host in HOST_MODES, "physics.host", f"must be one of {', '.join(HOST_MODES)}"),
        (physics.decode_caps in DECODE_CAPS, "physics.decode_caps", f"must be one of {', '.join(DECODE_CAPS)}"),
        (0 <= physics.max_parts <= MAX_PARTS, "physics.max_parts", f"must be between 0 (automatic) and {MAX_PARTS}"),
        (physics.max_vertices >= 0, "physics.max_vertices", "must be non-negative (0: 12 per part)"),
        (physics.prior_samples >= 0, "physics.prior_samples", "must be non-negative (0: batch_size)"),
        (0 < physics.fraction <= 1, "physics.fraction", "must be in (0, 1]"),
        (physics.start_step >= 0 and physics.warmup_steps >= 0, "physics.start_step/warmup_steps",
         "must be non-negative"),
    ]
    for ok, key, message in checks:
        if not ok:
            raise ConfigError(f"{source}: '{key}' {message}")

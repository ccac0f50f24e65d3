"""The Python API, for notebooks and scripts: the functions the CLI commands call.

    import jaxstruct as js

    chair = js.load_shape("tests/data/partnet_chair_example.json")
    (score,) = js.physics([chair], grad=True)         # MOI, Hover Penalty, forces, d/d boxes
    js.render(score, "chair.png")                     # or a matplotlib axes in a notebook
    model = js.load_model("runs/smoke")
    samples = model.sample(16, seed=0)

Shapes are ``jaxstruct.shape.Node`` trees (StructureNet's hierarchy); anywhere a shape is taken,
a path to a StructureNet JSON file works too. Leaf boxes are (P, 12) float64 arrays in
StructureNet's layout (centre, size, x axis, y axis). Errors in user input are ``ValueError``
subclasses with one-line messages (``ShapeError``, ``ConfigError``, ``CheckpointError``,
``InferenceError``, ``TrainError``).
"""

from __future__ import annotations

import dataclasses
import os
from typing import TYPE_CHECKING, Union

import numpy as np

from jaxstruct.io import load_shape, save_shape
from jaxstruct.shape import Node, leaf_boxes, leaf_labels

if TYPE_CHECKING:
    import trimesh

    from jaxstruct.physics.moi import PhysicsConfig
    from jaxstruct.physics.pipeline import ShapeScore
    from jaxstruct.physics.repair import RepairConfig, RepairResult
    from jaxstruct.train.config import RunConfig
    from jaxstruct.train.inference import TrainedModel

ShapeLike = Union[Node, str, os.PathLike]
__all__ = ["Model", "ShapeLike", "leaf_boxes", "load_config", "load_model", "load_shape", "physics",
           "render", "repair", "save_shape", "to_trimesh", "train"]


def use_compile_cache() -> None:
    """JAX's persistent compilation cache, as the CLI commands use it (``jaxstruct.compile_cache``:
    ``$JAXSTRUCT_CACHE_DIR``, else ``~/.cache/jaxstruct/jax``), so that a notebook's second run
    loads its compiled programs; the API's compiling functions call it first. Left alone where
    JAX's cache directory is already set, and off under ``JAXSTRUCT_NO_COMPILE_CACHE=1``."""
    import jax

    from jaxstruct.compile_cache import enable_compile_cache

    if jax.config.jax_compilation_cache_dir is None:
        enable_compile_cache()


def as_shape(shape: ShapeLike) -> Node:
    """A ``Node`` as given, or loaded from a StructureNet JSON path."""
    return shape if isinstance(shape, Node) else load_shape(shape)


def _as_shapes(shapes) -> list[Node]:
    if isinstance(shapes, (Node, str, os.PathLike)):
        shapes = [shapes]
    return [as_shape(s) for s in shapes]


# ----------------------------------------------------------------------------- physics

def physics(shapes_or_boxes, grad: bool = False, config: PhysicsConfig | None = None) -> list[ShapeScore]:
    """MOI and Hover Penalty of each shape, batched (one compiled function per size bucket).

    shapes_or_boxes  a shape, a path, a (P, 12) array of leaf boxes, or a list of any of these
    grad             also return d(MOI + HP)/d(leaf boxes), (P, 12) per shape (implicit
                     differentiation through the tension-minimising QP)
    config           ``jaxstruct.physics.moi.PhysicsConfig`` (contact tolerances, solver); default
                     as ``jaxstruct moi``

    Returns one ``jaxstruct.physics.pipeline.ShapeScore`` per input: ``moi``, ``hover_penalty``,
    ``residual``, ``status`` (0 = converged), ``grounded`` (P,), ``interfaces`` (polygons and
    vertices), ``compression`` / ``tension`` / ``normal_forces`` (V,) at the interface vertices,
    ``grad`` (P, 12) or None, and the ``boxes`` and ``labels`` scored. The physics runs in float64,
    so this turns on ``jax_enable_x64`` for the process (models keep their float32 parameters).
    """
    import jax

    from jaxstruct.physics.moi import PhysicsConfig
    from jaxstruct.physics.pipeline import score_shapes

    use_compile_cache()
    jax.config.update("jax_enable_x64", True)
    if isinstance(shapes_or_boxes, np.ndarray) or not isinstance(shapes_or_boxes, (list, tuple)):
        shapes_or_boxes = [shapes_or_boxes]
    boxes_list, labels_list = [], []
    for item in shapes_or_boxes:
        if isinstance(item, (Node, str, os.PathLike)):
            shape = as_shape(item)
            boxes_list.append(leaf_boxes(shape))
            labels_list.append(leaf_labels(shape))
        else:
            boxes = np.asarray(item, dtype=np.float64)
            if boxes.ndim != 2 or boxes.shape[1] != 12 or not len(boxes):
                raise ValueError(f"leaf boxes must be a (P, 12) array with P >= 1 (got shape {boxes.shape})")
            boxes_list.append(boxes)
            labels_list.append(["part"] * len(boxes))
    return score_shapes(boxes_list, config or PhysicsConfig(), with_grad=grad, labels_list=labels_list)


def repair(shape_or_boxes, config: RepairConfig | None = None) -> RepairResult:
    """Move and resize the leaf boxes (P, 12) of a shape (or path, or boxes) a little until it
    stands: gradient descent on MOI + Hover Penalty + a gap and a proximity term
    (``jaxstruct.physics.repair``; README, "Repair").

    Returns a ``RepairResult``: ``boxes`` (P, 12), ``before`` / ``after`` (``ShapeScore``),
    ``feasible``, ``iterations``, ``max_displacement`` and, for a shape, ``shape``: the repaired
    tree (same structure, labels and edges). Turns on ``jax_enable_x64``, like ``physics``."""
    from jaxstruct.physics.repair import RepairConfig, repair_boxes
    from jaxstruct.shape import replace_leaf_boxes

    use_compile_cache()
    config = config or RepairConfig()
    if isinstance(shape_or_boxes, (Node, str, os.PathLike)):
        shape = as_shape(shape_or_boxes)
        result = repair_boxes(leaf_boxes(shape), config, labels=leaf_labels(shape))
        return result._replace(shape=replace_leaf_boxes(shape, result.boxes))
    boxes = np.asarray(shape_or_boxes, dtype=np.float64)
    if boxes.ndim != 2 or boxes.shape[1] != 12 or not len(boxes):
        raise ValueError(f"leaf boxes must be a (P, 12) array with P >= 1 (got shape {boxes.shape})")
    return repair_boxes(boxes, config)


# ----------------------------------------------------------------------------- pictures and meshes

def render(shape_or_score, target, *, title: str | None = None, forces: bool = True):
    """Draw a shape (its leaf boxes by label, interfaces, contact forces, hovering parts).

    shape_or_score  a shape or path (scored here) or a ``ShapeScore`` from ``physics``
    target          a file path (``.png``; ``.glb`` / ``.obj`` write a mesh instead) or a
                    matplotlib axes (a 2D axes is replaced by a 3D one in the same place)
    Returns the ``ShapeScore`` drawn.
    """
    from jaxstruct.geometry.interfaces import vertex_normals
    from jaxstruct.render import draw_scene, export_mesh, render_png

    score = shape_or_score if hasattr(shape_or_score, "moi") else physics(shape_or_score)[0]
    boxes, labels, interfaces = score.boxes, list(score.labels), score.interfaces
    drawing = dict(interfaces=interfaces.polygons(), grounded=score.grounded)
    if forces:
        drawing.update(vertices=interfaces.vertices, normals=vertex_normals(boxes, interfaces),
                       normal_forces=score.normal_forces)
    if isinstance(target, (str, os.PathLike)):
        path = os.fspath(target)
        if path.lower().endswith((".glb", ".obj")):
            export_mesh(path, boxes, labels, interfaces=interfaces.polygons())
        else:
            render_png(path, boxes, labels, title=title or _score_title(score), **drawing)
        return score
    ax = target
    if getattr(ax, "name", None) != "3d":
        figure, position = ax.figure, ax.get_position()
        ax.remove()
        ax = figure.add_axes(position, projection="3d")
    draw_scene(ax, boxes, labels, **drawing)
    ax.set_title(title or _score_title(score), fontsize=9)
    return score


def _score_title(score) -> str:
    return f"MOI {score.moi:.3g}   hover penalty {score.hover_penalty:.3g}"


def to_trimesh(shape: ShapeLike) -> trimesh.Scene:
    """The leaf boxes as a ``trimesh.Scene`` of coloured box meshes (``scene.export("x.glb")``)."""
    from jaxstruct.render import shape_scene

    shape = as_shape(shape)
    return shape_scene(leaf_boxes(shape), leaf_labels(shape))


# ----------------------------------------------------------------------------- models

@dataclasses.dataclass(frozen=True)
class Model:
    """A trained box VAE: ``load_model(run_dir)``. Latents are (n, feature_size) float32."""

    trained: TrainedModel

    @property
    def config(self) -> RunConfig:
        return self.trained.config

    @property
    def step(self) -> int:
        return self.trained.step

    @property
    def run_dir(self) -> str:
        return self.trained.run_dir

    @property
    def checkpoint(self) -> str:
        """The checkpoint directory the parameters came from."""
        return self.trained.checkpoint

    @property
    def averaged(self) -> bool:
        """Whether the parameters are the run's average (``train.ema_decay``), not the trained ones."""
        return self.trained.averaged

    def sample(self, n: int, seed: int = 0, prior: str | None = None) -> list[Node]:
        """``n`` shapes decoded from latents drawn with ``seed``: ``prior`` ``"standard"`` is
        z ~ N(0, I), ``"fitted"`` the Gaussian fitted to the training shapes' posteriors,
        ``"aggregate"`` the mixture of those posteriors (None: the run's ``sample.prior``)."""
        from jaxstruct.train.inference import sample_trees

        return sample_trees(self.trained, int(n), seed=int(seed), prior=prior)

    def latent_prior(self, prior: str | None = None):
        """What ``sample`` draws from: a ``LatentGaussian`` (mean (F,), scale_tril (F, F)) for the
        standard and fitted priors, a ``LatentMixture`` (mean (N, F), scale (N, F)) for the aggregate."""
        from jaxstruct.train.inference import latent_prior

        return latent_prior(self.trained, prior)

    def decode(self, z: np.ndarray) -> list[Node]:
        """Free decodings of latents z (n, feature_size)."""
        from jaxstruct.train.inference import decode_latents

        return decode_latents(self.trained, np.asarray(z, np.float32).reshape(-1, self.config.model.feature_size))

    def encode(self, shapes) -> np.ndarray:
        """Posterior means (n, feature_size) of shapes (or paths)."""
        from jaxstruct.train.inference import encode_trees

        return encode_trees(self.trained, _as_shapes(shapes))

    def posterior(self, shapes) -> tuple[np.ndarray, np.ndarray]:
        """Posterior means and log-variances, each (n, feature_size)."""
        from jaxstruct.train.inference import posteriors

        return posteriors(self.trained, _as_shapes(shapes))

    def reconstruct(self, shapes) -> list[Node]:
        """Each shape encoded (posterior mean) and decoded freely, in input order."""
        from jaxstruct.train.inference import reconstruct_trees

        return reconstruct_trees(self.trained, _as_shapes(shapes))

    def interpolate(self, a: ShapeLike, b: ShapeLike, steps: int = 5) -> list[Node]:
        """Decodings of ``(1 - t) mu_a + t mu_b`` for ``steps`` values of t from 0 to 1."""
        from jaxstruct.train.inference import interpolate_trees

        if int(steps) < 2:
            raise ValueError(f"interpolate needs at least 2 steps (got {steps})")
        return interpolate_trees(self.trained, as_shape(a), as_shape(b), int(steps))


def load_model(run_dir: str | os.PathLike, average: bool = True) -> Model:
    """The newest checkpoint of a run directory (or a given checkpoint directory); with
    ``average`` its parameter average where the run keeps one (``train.ema_decay`` > 0)."""
    from jaxstruct.train.inference import load_trained

    use_compile_cache()
    return Model(load_trained(os.fspath(run_dir), average=average))


# ----------------------------------------------------------------------------- configs and training

def load_config(name_or_path: str | os.PathLike | None = None, **overrides) -> RunConfig:
    """A run config: a shipped name (``"smoke"``, ``"quick_chair"``), a YAML path, or None for the
    embedded default; keyword overrides use ``section__key=value`` or a dict per section, e.g.
    ``load_config("smoke", train={"epochs": 2})`` or ``load_config("smoke", train__epochs=2)``."""
    from jaxstruct.train.config import load_config as read_config, resolve_config_path

    path = None if name_or_path is None else resolve_config_path(os.fspath(name_or_path))
    return read_config(path, _override_strings(overrides))


def _override_strings(overrides: dict) -> list[str]:
    """``{"train": {"epochs": 2}, "model__feature_size": 64}`` → ``["train.epochs=2", "model.feature_size=64"]``."""
    import yaml

    out = []
    for key, value in overrides.items():
        if isinstance(value, dict):
            out += [f"{key}.{k}={_yaml_scalar(yaml, v)}" for k, v in value.items()]
        else:
            section, sep, name = key.partition("__")
            if not sep:
                raise ValueError(f"override {key!r}: use section__key=value or section={{key: value}}")
            out.append(f"{section}.{name}={_yaml_scalar(yaml, value)}")
    return out


def _yaml_scalar(yaml, value) -> str:
    return yaml.safe_dump(value, default_flow_style=True).strip().removesuffix("\n...").strip()


def train(config_or_path, out: str | os.PathLike, resume: bool = False, **overrides) -> dict:
    """Train a model into the run directory ``out`` (as ``jaxstruct train``) and return the run's
    summary (``summary.json``). ``config_or_path``: a ``RunConfig`` or what ``load_config`` takes;
    ``overrides`` as for ``load_config``."""
    from jaxstruct.train.config import RunConfig
    from jaxstruct.train.loop import train as run_training

    if isinstance(config_or_path, RunConfig):
        config = config_or_path
        if overrides:
            from jaxstruct.train.config import config_from_dict, config_to_dict

            config = config_from_dict(config_to_dict(config), "<config>", _override_strings(overrides))
    else:
        config = load_config(config_or_path, **overrides)
    use_compile_cache()
    return run_training(config, os.fspath(out), resume=resume)


"""jaxstruct: StructureNet part hierarchies in JAX with differentiable physical feasibility.

Pipeline, one subpackage a stage: ``io`` (JSON) → ``data`` (synthetic chairs, batching) →
``model`` (the VAE) → ``geometry`` (host: contacts and interfaces with manifold3d) →
``physics`` (JAX: relaxed MOI, Hover Penalty) → ``train`` → ``cli``. The Python API
(``jaxstruct.api``, re-exported here) is what notebooks call and what the CLI commands use::

    import jaxstruct as js
    (score,) = js.physics([js.load_shape("chair.json")], grad=True)
"""

__version__ = "0.1.0"

# before jax starts its threads: glibc keeps the train step's large buffers (jaxstruct.machine)
from jaxstruct.machine import keep_large_blocks  # noqa: E402

keep_large_blocks()

# physics, render and train are the modules of those names, callable as jaxstruct.api.physics,
# .render and .train (jaxstruct._callable_module says why)
from jaxstruct import physics, render, train  # noqa: E402
from jaxstruct.api import (Model, leaf_boxes, load_config, load_model, load_shape, repair, save_shape,  # noqa: E402
                           to_trimesh)

__all__ = ["Model", "__version__", "leaf_boxes", "load_config", "load_model", "load_shape", "physics",
           "render", "repair", "save_shape", "to_trimesh", "train"]

"""jaxstruct: StructureNet part hierarchies in JAX with differentiable physical feasibility.

Pipeline, one subpackage a stage: ``io`` (JSON) → ``data`` (synthetic chairs, batching) →
``model`` (the VAE) → ``geometry`` (host: contacts and interfaces with manifold3d) →
``physics`` (JAX: relaxed MOI, Hover Penalty) → ``train`` → ``cli``.
"""

__version__ = "0.1.0"

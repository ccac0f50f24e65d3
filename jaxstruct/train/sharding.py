"""Data parallelism over the local devices with ``jax.sharding``: batches split on their first
(batch) axis, the train state replicated. One device is the same code with a mesh of one.

The jitted steps are not changed: ``jax.jit`` partitions them from the input shardings (the
gradient's batch mean becomes an all-reduce). Multi-host: call ``jax.distributed.initialize()``
first in every process; each process then builds its mesh from ``jax.devices()`` and feeds its
own rows with ``jax.make_array_from_process_local_data`` (see the README).
"""

from __future__ import annotations

import jax
import numpy as np
from jax.sharding import Mesh, NamedSharding, PartitionSpec

BATCH_AXIS = "batch"


def data_mesh(devices=None) -> Mesh:
    """A 1-D mesh over ``devices`` (default: all local devices) named ``batch``."""
    devices = jax.local_devices() if devices is None else list(devices)
    return Mesh(np.array(devices), (BATCH_AXIS,))


def check_batch_size(batch_size: int, mesh: Mesh) -> str | None:
    """None when ``batch_size`` splits evenly over the mesh, else the reason it does not."""
    n = mesh.devices.size
    if batch_size % n:
        return f"train.batch_size {batch_size} does not split over {n} devices (use a multiple of {n})"
    return None


def shard_batch(batch, mesh: Mesh):
    """Every array of a batch pytree placed with its first axis split over the mesh."""
    sharding = NamedSharding(mesh, PartitionSpec(BATCH_AXIS))
    return jax.tree.map(lambda x: jax.device_put(x, sharding), batch)


def replicate(tree, mesh: Mesh):
    """A pytree (parameters, optimizer state, keys) copied to every device of the mesh."""
    sharding = NamedSharding(mesh, PartitionSpec())
    return jax.tree.map(lambda x: jax.device_put(x, sharding), tree)

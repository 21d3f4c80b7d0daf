"""A batch of independent runs spread over every visible device.

A one-axis mesh (``jax.sharding.Mesh``, axis ``"batch"``) over the devices; the rows of
a batch (B, ...) are padded to a multiple of the device count and placed with
``NamedSharding(mesh, PartitionSpec("batch"))``. A jitted, vmapped function of the
placed rows then runs each device's rows on that device (jax's automatic partitioning
follows the sharding of its input); its outputs keep the leading axis, whose padding
:func:`unpad` drops. The padding repeats the last row, so a padded member is a valid
run (its result is discarded). On one device :func:`spread` returns the rows unchanged
and :func:`unpad` is the identity.

On the CPU, ``XLA_FLAGS=--xla_force_host_platform_device_count=N`` (set before jax
starts) gives N host devices.
"""

from __future__ import annotations

from collections.abc import Sequence

import jax
import numpy as np
from jax.sharding import Mesh, NamedSharding, PartitionSpec

AXIS = "batch"


def batch_mesh(devices: Sequence | None = None) -> Mesh | None:
    """A one-axis mesh ``("batch",)`` over ``devices`` (default: every visible device);
    None for a single device."""
    devices = list(jax.devices() if devices is None else devices)
    if not devices:
        raise ValueError("no devices to spread a batch over")
    return Mesh(np.array(devices), (AXIS,)) if len(devices) > 1 else None


def n_devices(mesh: Mesh | None) -> int:
    """The devices of ``mesh`` (1 for None)."""
    return 1 if mesh is None else int(mesh.devices.size)


def padded_size(size: int, n: int) -> int:
    """The smallest multiple of ``n`` that holds ``size`` rows (at least ``n``)."""
    if size < 0 or n < 1:
        raise ValueError(f"padded_size({size}, {n}): need size >= 0 and n >= 1")
    return max(1, -(-size // n)) * n


def pad_rows(rows, n: int) -> np.ndarray:
    """``rows`` (B, ...) with its last row repeated to ``padded_size(B, n)`` rows."""
    rows = np.asarray(rows)
    if rows.ndim == 0 or rows.shape[0] == 0:
        raise ValueError(f"pad_rows: need a batch of at least one row, got shape {rows.shape}")
    extra = padded_size(rows.shape[0], n) - rows.shape[0]
    if extra == 0:
        return rows
    return np.concatenate([rows, np.repeat(rows[-1:], extra, axis=0)])


def batch_sharding(mesh: Mesh) -> NamedSharding:
    """The leading axis split over the mesh, the others whole on each device."""
    return NamedSharding(mesh, PartitionSpec(AXIS))


def spread(rows, mesh: Mesh | None, dtype=None):
    """``rows`` (B, ...) as an array on the mesh: padded (:func:`pad_rows`) and placed
    with :func:`batch_sharding`; on one device (mesh None) ``jnp.asarray(rows)``."""
    rows = np.asarray(rows, dtype)
    if mesh is None:
        return jax.numpy.asarray(rows)
    return jax.device_put(pad_rows(rows, n_devices(mesh)), batch_sharding(mesh))


def unpad(tree, size: int):
    """Every leaf of ``tree`` cut to its first ``size`` rows (the batch without padding)."""
    return jax.tree_util.tree_map(lambda a: a[:size], tree)

"""Checkpoints: the driver's :class:`~porisph_jax.simulate.Carry` on disk, to restart a run.

A checkpoint is one HDF5 file, written atomically (``io.atomic_write``: a temporary file
in the same folder, fsynced, then ``os.replace``), so a run killed while writing one
leaves the previous checkpoint intact. Layout::

    checkpoint.h5
      attrs       format, format_version, scene_hash, identity (JSON), dtype, step, t,
                  chunk_steps, capacity_multiplier, reason ("output" | "end" |
                  "failure"), message, checksum (sha256 of every dataset)
      particles/  x (N, D), u (N, D), p (N,), mass (N,), t (), step ()
      neighbours/ idx (N + Nb, K) int32, reference_position (N + Nb, D);
                  attrs max_occupancy K, cell_list_capacity (-1: none)

Bit-exact restart needs more than the particles: the neighbour list of the uninterrupted
run was built at its last rebuild (``reference_position``), with a buffer width K and a
cell-list capacity fixed at its allocation. A list re-allocated from the restored
positions rebuilds at other steps and orders (and pads) the neighbours differently, which
changes the floating-point sums in the last bits. So the checkpoint stores the buffer,
the reference positions and both capacities, and :func:`restore` rebuilds the same list;
the chunk boundaries must also be the same (same ``chunk_steps``, chunks at multiples of
it counted from step 0, and the checkpoint at such a boundary, which it always is).

The scene identity (:func:`scene_identity`) is the static facts, the parameters, the
dtype and digests of the initial arrays of the scene the run started from; a checkpoint
of another scene is refused with a message naming the file and what differs. ``t_end``,
the output interval and the chunk length are not part of it (a restart may run longer).
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
from dataclasses import dataclass
from pathlib import Path

import h5py
import jax.numpy as jnp
import numpy as np
from jax_md import partition

from porisph_jax import io, neighbors
from porisph_jax.config import ConfigError
from porisph_jax.simulate import Carry
from porisph_jax.state import Particles, Scene

FORMAT = "porisph checkpoint"
FORMAT_VERSION = 1
FILE_NAME = "checkpoint.h5"
PARTICLE_FIELDS = ("x", "u", "p", "mass", "t", "step")
REASONS = ("output", "end", "failure")
MAX_SHOWN = 6  # differences named in a refusal


class CheckpointError(ConfigError):
    """A checkpoint that cannot be used: ``source`` is the file, ``path`` the field."""

    def __init__(self, file, field: str, message: str):
        super().__init__(str(file), field, message)


@dataclass(frozen=True)
class Checkpoint:
    """A checkpoint as read from disk (numpy arrays).

    particles: dict of the ``Particles`` fields; idx, reference_position: the neighbour
    buffer and the positions of its last rebuild; max_occupancy, cell_list_capacity:
    its static capacities (None: no cell list); identity: :func:`scene_identity` of the
    run's scene; the rest as in the module docstring.
    """

    path: Path
    particles: dict
    idx: np.ndarray
    reference_position: np.ndarray
    max_occupancy: int
    cell_list_capacity: int | None
    capacity_multiplier: float
    chunk_steps: int
    identity: dict
    scene_hash: str
    dtype: str
    reason: str
    message: str

    @property
    def step(self) -> int:
        return int(self.particles["step"])

    @property
    def t(self) -> float:
        return float(self.particles["t"])


# --------------------------------------------------------------------------- identity


def _digest(*arrays) -> str:
    """sha256 over the dtype, shape and bytes of numpy-convertible arrays."""
    h = hashlib.sha256()
    for a in arrays:
        a = np.ascontiguousarray(np.asarray(a))
        h.update(f"{a.dtype.str}{a.shape}".encode())
        h.update(a.tobytes())
    return h.hexdigest()


def _plain(value):
    """A params field as JSON: nested pytrees (``Materials``) field by field."""
    if dataclasses.is_dataclass(value):
        return {f.name: _plain(getattr(value, f.name)) for f in dataclasses.fields(value)}
    return np.asarray(value).tolist()


def scene_identity(scene: Scene) -> dict:
    """What makes two scenes the same run: facts, params, dtype, initial-array digests."""
    p, b = scene.particles, scene.boundary
    return json.loads(
        json.dumps(
            {
                "facts": dataclasses.asdict(scene.facts),
                "params": {
                    f.name: _plain(getattr(scene.params, f.name))
                    for f in dataclasses.fields(scene.params)
                },
                "dtype": str(p.x.dtype),
                "initial particles": _digest(p.x, p.u, p.p, p.mass, p.t, p.step),
                "boundary": _digest(b.normal, b.dist, b.slip, b.wet_sum),
                "kind": _digest(scene.kind) if scene.kind is not None else None,
            }
        )
    )


def identity_hash(identity: dict) -> str:
    """Short hex digest of an identity dict (stored and compared)."""
    text = json.dumps(identity, sort_keys=True)
    return hashlib.sha256(text.encode()).hexdigest()[:16]


def differences(saved: dict, current: dict, prefix: str = "") -> list[str]:
    """Human-readable list of the entries in which two identities differ."""
    out = []
    for key in sorted(set(saved) | set(current)):
        a, b = saved.get(key), current.get(key)
        where = f"{prefix}{key}"
        if isinstance(a, dict) and isinstance(b, dict):
            out += differences(a, b, f"{where}.")
        elif a != b:
            if isinstance(a, str) and len(a) == 64:  # a digest
                out.append(f"the {where} arrays differ")
            else:
                out.append(f"{where}: checkpoint {a!r}, this scene {b!r}")
    return out


# --------------------------------------------------------------------------- write / read


def _arrays(carry: Carry) -> dict[str, np.ndarray]:
    """The datasets of a checkpoint, by HDF5 path."""
    out = {f"particles/{k}": np.asarray(getattr(carry.particles, k)) for k in PARTICLE_FIELDS}
    out["neighbours/idx"] = np.asarray(carry.nbrs.idx)
    out["neighbours/reference_position"] = np.asarray(carry.nbrs.reference_position)
    return out


def _checksum(arrays: dict[str, np.ndarray]) -> str:
    return _digest(*(arrays[k] for k in sorted(arrays)))


def save(
    path,
    carry: Carry,
    scene: Scene,
    *,
    chunk_steps: int,
    reason: str = "output",
    message: str = "",
) -> Path:
    """Write ``carry`` of a run of ``scene`` to ``path`` atomically; returns the path.

    ``chunk_steps``: the run's chunk length (a restart needs the same for bit-exactness);
    ``reason``: one of ``REASONS``; ``message``: the failure message, if any.
    """
    if reason not in REASONS:
        raise ValueError(f"checkpoint reason must be one of {REASONS}, got {reason!r}")
    arrays = _arrays(carry)
    identity = scene_identity(scene)
    cl_cap = carry.nbrs.cell_list_capacity

    def write(tmp: Path) -> None:
        with h5py.File(tmp, "w") as f:
            f.attrs["format"] = FORMAT
            f.attrs["format_version"] = FORMAT_VERSION
            f.attrs["scene_hash"] = identity_hash(identity)
            f.attrs["identity"] = json.dumps(identity, sort_keys=True)
            f.attrs["dtype"] = identity["dtype"]
            f.attrs["step"] = int(carry.particles.step)
            f.attrs["t"] = float(carry.particles.t)
            f.attrs["chunk_steps"] = int(chunk_steps)
            f.attrs["capacity_multiplier"] = float(carry.capacity_multiplier)
            f.attrs["reason"] = reason
            f.attrs["message"] = message
            f.attrs["checksum"] = _checksum(arrays)
            for key, arr in arrays.items():
                f.create_dataset(key, data=arr)
            f["neighbours"].attrs["max_occupancy"] = int(carry.nbrs.max_occupancy)
            f["neighbours"].attrs["cell_list_capacity"] = -1 if cl_cap is None else int(cl_cap)

    return io.atomic_write(path, write)


def read(path) -> Checkpoint:
    """Read a checkpoint; raises :class:`CheckpointError` naming the file and the field.

    A missing file, a file that is not HDF5 (truncated, corrupt), one of another format,
    a missing field or a checksum mismatch are all errors with a clear message.
    """
    path = Path(path)
    if not path.is_file():
        raise CheckpointError(path, "", "no such checkpoint file")
    field = ""
    try:
        with h5py.File(path, "r") as f:
            if f.attrs.get("format") != FORMAT:
                raise CheckpointError(
                    path, "", f"not a porisph checkpoint (format {f.attrs.get('format')!r})"
                )
            version = int(f.attrs["format_version"])
            if version != FORMAT_VERSION:
                raise CheckpointError(
                    path,
                    "format_version",
                    f"version {version}; this porisph reads version {FORMAT_VERSION}",
                )
            arrays = {}
            for key in [f"particles/{k}" for k in PARTICLE_FIELDS] + [
                "neighbours/idx",
                "neighbours/reference_position",
            ]:
                field = key
                arrays[key] = f[key][()]
            field = "attrs"
            attrs = {k: f.attrs[k] for k in f.attrs}
            nb_attrs = dict(f["neighbours"].attrs)
            stored_sum = str(attrs["checksum"])
            cl_cap = int(nb_attrs["cell_list_capacity"])
            ckpt = Checkpoint(
                path=path,
                particles={k: arrays[f"particles/{k}"] for k in PARTICLE_FIELDS},
                idx=arrays["neighbours/idx"],
                reference_position=arrays["neighbours/reference_position"],
                max_occupancy=int(nb_attrs["max_occupancy"]),
                cell_list_capacity=None if cl_cap < 0 else cl_cap,
                capacity_multiplier=float(attrs["capacity_multiplier"]),
                chunk_steps=int(attrs["chunk_steps"]),
                identity=json.loads(str(attrs["identity"])),
                scene_hash=str(attrs["scene_hash"]),
                dtype=str(attrs["dtype"]),
                reason=str(attrs["reason"]),
                message=str(attrs["message"]),
            )
    except CheckpointError:
        raise
    except KeyError as e:
        raise CheckpointError(
            path, field, f"missing from the checkpoint ({e}): the file is incomplete"
        ) from None
    except (OSError, ValueError, TypeError) as e:
        raise CheckpointError(
            path,
            field,
            f"cannot read the checkpoint (truncated or corrupt file?): {e}; restart from an "
            "older checkpoint or from the start",
        ) from None
    if _checksum(arrays) != stored_sum:
        raise CheckpointError(
            path, "checksum", "the stored arrays do not match their checksum: the file is corrupt"
        )
    return ckpt


def check_scene(ckpt: Checkpoint, scene: Scene) -> None:
    """Refuse a checkpoint written by a run of another scene (or dtype)."""
    current = scene_identity(scene)
    if identity_hash(current) == ckpt.scene_hash and identity_hash(ckpt.identity) == (
        ckpt.scene_hash
    ):
        return
    if ckpt.identity.get("dtype") != current["dtype"]:
        diff = [f"dtype: checkpoint {ckpt.identity.get('dtype')}, this scene {current['dtype']}"]
    else:
        diff = differences(ckpt.identity, current) or ["the scene hash"]
    if len(diff) > MAX_SHOWN:
        diff = diff[:MAX_SHOWN] + [f"{len(diff) - MAX_SHOWN} more"]
    raise CheckpointError(
        ckpt.path,
        "scene",
        f"written by a run of another scene ({'; '.join(diff)}); restart with the "
        "config that wrote it, or start this scene from t = 0",
    )


def restore(ckpt: Checkpoint, scene: Scene) -> Carry:
    """The :class:`Carry` of a checkpoint, its neighbour list rebuilt exactly.

    The list is allocated from the restored positions (for its cell-list and update
    functions), then given the stored buffer, reference positions and capacities, so the
    next chunk sees the same list as in the uninterrupted run.
    """
    check_scene(ckpt, scene)
    like = scene.particles
    particles = Particles(
        **{k: jnp.asarray(ckpt.particles[k], getattr(like, k).dtype) for k in PARTICLE_FIELDS}
    )
    facts = scene.facts
    nfn = neighbors.neighbor_fn(facts, ckpt.capacity_multiplier)
    template = nfn.allocate(neighbors.union_positions(particles.x, scene.boundary, facts))
    if ckpt.idx.shape[0] != template.idx.shape[0]:
        raise CheckpointError(
            ckpt.path,
            "neighbours/idx",
            f"{ckpt.idx.shape[0]} rows, the scene has {template.idx.shape[0]} points",
        )
    nbrs = template.set(
        idx=jnp.asarray(ckpt.idx, template.idx.dtype),
        reference_position=jnp.asarray(ckpt.reference_position, like.x.dtype),
        error=partition.PartitionError(jnp.zeros((), jnp.uint8)),
        max_occupancy=ckpt.max_occupancy,
        cell_list_capacity=ckpt.cell_list_capacity,
    )
    return Carry(particles, nbrs, ckpt.capacity_multiplier)


def load(path, scene: Scene) -> Carry:
    """Read ``path``, check it belongs to ``scene`` and return the :class:`Carry`."""
    return restore(read(path), scene)

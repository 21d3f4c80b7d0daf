"""The whole run as a pure, differentiable function of the traced parameters.

``make_rollout(facts, n_records, every, probes)`` returns

    rollout(params, particles0, nbrs0, boundary) -> Rollout

``n_records`` chunks of ``every`` steps (``simulate.make_chunk``'s step, a ``lax.scan``
over chunks of a ``lax.scan`` over steps) that records the ``probes`` (gauges: mean Darcy
velocity, water level, pressure, discharged volume) at the start and after every chunk.
``jax.grad``, ``jax.jvp`` and ``jax.jacfwd`` of any function of its outputs work:

* the CG solve is ``lax.custom_linear_solve`` (``ppe.solve``): its derivative is one more
  solve with the same operator (implicit differentiation, no unrolled iterations); the
  warm start and the preconditioner are constants of the solve, whose tangents JAX drops,
  as it should (the solution does not depend on them);
* the neighbour list is allocated once, outside (its integer indices carry no
  derivative); ``nbrs.update`` inside the loop rebuilds it when particles have moved by
  half the skin (a ``lax.cond``), and the caller must check ``Rollout.stats.overflow``
  after the run (``check``): a buffer that overflowed has dropped pairs;
* reverse mode stores one carry per chunk and recomputes the steps of a chunk when it
  needs them (``jax.checkpoint`` per chunk, ``checkpoint="chunk"``), or also one carry per
  step inside the chunk (``"step"``: less memory, one more forward pass).

Which parameters can be traced (``TRACED_KEYS``): those that keep the particle layout,
named by their config keys (``porous[0].alpha_factor``, ``physics.nu``, ...).
:class:`Model` binds a scene, the keys to vary, the probes and the neighbour list into
``model.outputs(theta)``, a pure function of the (K,) vector of their values.
"""

from __future__ import annotations

import math
import re
from dataclasses import dataclass, field

import jax
import jax.numpy as jnp
import numpy as np
from jax import lax

from porisph_jax import kernels, neighbors
from porisph_jax.config import ConfigError
from porisph_jax.operators import safe_norm
from porisph_jax.simulate import SimulationError
from porisph_jax.state import Params, Particles, Scene, SceneFacts, StepStats, _pytree
from porisph_jax.step import make_step, scene_medium

Array = jax.Array

# config key -> Params field (scalars); per-material keys are porous[i].<name>
SCALAR_KEYS = {
    "physics.nu": "nu",
    "physics.cs": "cs",
    "physics.cm": "cm",
    "numerics.alpha_r": "alpha_r",
    "numerics.beta_n": "beta_n",
}
MATERIAL_KEYS = {
    "d50": "d50",
    "alpha": "alpha_const",
    "alpha_factor": "alpha_mult",
    "beta": "beta_const",
    "beta_factor": "beta_mult",
}
TRACED_KEYS = tuple(SCALAR_KEYS) + tuple(f"porous[i].{k}" for k in MATERIAL_KEYS)
_MATERIAL = re.compile(r"^porous\[(\d+)\]\.(\w+)$")
CHECKPOINTS = ("chunk", "step", "none")


def _material_key(key: str):
    m = _MATERIAL.match(key)
    if m is None or m.group(2) not in MATERIAL_KEYS:
        return None
    return int(m.group(1)), MATERIAL_KEYS[m.group(2)]


def is_traced_key(key: str) -> bool:
    """True for a parameter that keeps the particle layout (it can be vmapped/traced)."""
    return key in SCALAR_KEYS or _material_key(key) is not None


def check_key(params: Params, key: str, source: str = "<parameters>") -> None:
    """Raise ConfigError unless ``key`` names a traced parameter that acts in this scene.

    A factor on the Du Plessis closure does nothing for a material with a constant
    coefficient (and a constant does nothing for one on the closure): both are refused.
    """
    if key in SCALAR_KEYS:
        return
    mk = _material_key(key)
    if mk is None:
        raise ConfigError(
            source,
            key,
            "not a traced parameter; traced (layout-keeping) ones: " + ", ".join(TRACED_KEYS),
        )
    i, name = mk
    mats = params.materials
    n = 0 if mats is None else int(mats.eps0.shape[0])
    if i >= n:
        raise ConfigError(source, key, f"the scene has {n} porous material(s)")
    coef = name.split("_")[0]
    if name.endswith("_mult") and float(getattr(mats, f"{coef}_mult")[i]) == 0.0:
        raise ConfigError(
            source, key, f"material {i} has a constant {coef}: fit porous[{i}].{coef} instead"
        )
    if name.endswith("_const") and float(getattr(mats, f"{coef}_mult")[i]) != 0.0:
        raise ConfigError(
            source,
            key,
            f"material {i} uses the Du Plessis {coef}: fit porous[{i}].{coef}_factor, or set "
            f"a constant {coef} in the config",
        )


def get_param(params: Params, key: str) -> Array:
    """The value of a traced parameter (a scalar array)."""
    if key in SCALAR_KEYS:
        return getattr(params, SCALAR_KEYS[key])
    i, name = _material_key(key)
    return getattr(params.materials, name)[i]


def set_param(params: Params, key: str, value) -> Params:
    """``params`` with one traced parameter replaced (functional; value may be traced)."""
    if key in SCALAR_KEYS:
        old = getattr(params, SCALAR_KEYS[key])
        return params.set(**{SCALAR_KEYS[key]: jnp.asarray(value, old.dtype)})
    i, name = _material_key(key)
    mats = params.materials
    old = getattr(mats, name)
    new = old.at[i].set(jnp.asarray(value, old.dtype))
    return params.set(materials=mats.set(**{name: new}))


def with_values(params: Params, keys, theta) -> Params:
    """``params`` with ``keys[k]`` set to ``theta[k]`` ((K,) array)."""
    for k, key in enumerate(keys):
        params = set_param(params, key, theta[k])
    return params


# --- probes ---------------------------------------------------------------------------

PROBE_KINDS = ("velocity", "level", "pressure", "volume")


@dataclass(frozen=True)
class Probe:
    """A gauge recorded during a rollout (static, hashable).

    kind "velocity": mean Darcy velocity of the fluid along gravity [m/s] (``at`` empty);
    "level": depth of the wet column at the horizontal position ``at`` ((D-1,) [m]),
    sum_i V_i W_{D-1}(|x_i - at|) over the fluid, V_i = m_i / (eps_i rho) (the height of
    the region the water fills, pores included, above the lowest fluid: a smooth water
    depth; add the floor elevation for a free-surface elevation);
    "pressure": Shepard-interpolated pressure at the point ``at`` ((D,) [m]) [Pa];
    "volume": water volume sum m_i / rho beyond the plane x[axis] = position, ``at`` =
    (axis, position), smoothed over hk (a tanh step) [m^D]; its time derivative is the
    discharge through the plane.
    """

    kind: str
    at: tuple[float, ...] = ()

    def __post_init__(self):
        if self.kind not in PROBE_KINDS:
            raise ValueError(f"probe kind '{self.kind}': one of {', '.join(PROBE_KINDS)}")


def _line_kernel(r, h: float, dim: int):
    """Cubic spline in dim - 1 dimensions (sigma_1 = 2 / (3 h) for a 2D scene)."""
    if dim == 3:
        return kernels.w(r, h, 2)
    q = r / h
    inner = 1.0 - 1.5 * q**2 + 0.75 * q**3
    outer = 0.25 * jnp.where(q < 2.0, 2.0 - q, 0.0) ** 3
    return 2.0 / (3.0 * h) * jnp.where(q < 1.0, inner, outer)


def _fluid_volumes(particles: Particles, boundary, params: Params, facts: SceneFacts):
    """V_i = m_i / (eps_i rho) of the fluid at the particles' current positions."""
    nf = facts.n_fluid
    mass = particles.mass[:nf]
    if not facts.porous:
        return mass / params.rho
    eps = scene_medium(particles.x, boundary, params, facts).eps
    return mass / (eps * params.rho)


def _one_probe(probe: Probe, particles, vol, params: Params, facts: SceneFacts):
    nf, dim, h = facts.n_fluid, facts.dim, facts.h
    x = particles.x[:nf]
    if probe.kind == "velocity":
        g = params.gravity
        down = g / jnp.sqrt(jnp.sum(g * g))
        return jnp.mean(particles.u[:nf] @ down)
    if probe.kind == "volume":
        axis, position = int(probe.at[0]), probe.at[1]
        step = 0.5 * (1.0 + jnp.tanh((x[:, axis] - position) / h))
        return jnp.sum(particles.mass[:nf] / params.rho * step)
    at = jnp.asarray(probe.at, x.dtype)
    if probe.kind == "level":
        r = safe_norm(x[:, : dim - 1] - at)
        return jnp.sum(vol * _line_kernel(r, h, dim))
    w = vol * kernels.w(safe_norm(x - at), h, dim)
    total = jnp.sum(w)
    ok = total > 0.0
    return jnp.where(ok, jnp.sum(w * particles.p[:nf]) / jnp.where(ok, total, 1.0), 0.0)


def measure(probes, particles, boundary, params: Params, facts: SceneFacts):
    """(P,) the probe values of a state (empty without probes)."""
    if not probes:
        return jnp.zeros((0,), particles.x.dtype)
    needs_vol = any(p.kind in ("level", "pressure") for p in probes)
    vol = _fluid_volumes(particles, boundary, params, facts) if needs_vol else None
    return jnp.stack([_one_probe(p, particles, vol, params, facts) for p in probes])


# --- rollout --------------------------------------------------------------------------


@_pytree
@dataclass(frozen=True)
class Rollout:
    """What a rollout returns.

    particles, nbrs: the final state and neighbour list; records: (n_records + 1, P) the
    probe values at steps 0, every, 2 every, ...; stats: ``StepStats`` with arrays of
    shape (n_records, every), one value per step.
    """

    particles: Particles
    nbrs: object
    records: Array
    stats: StepStats


def make_rollout(
    facts: SceneFacts,
    n_records: int,
    every: int,
    probes: tuple[Probe, ...] = (),
    checkpoint: str = "chunk",
    medium_fn=None,
):
    """Build ``rollout(params, particles0, nbrs0, boundary) -> Rollout`` (module docstring).

    ``checkpoint``: "chunk" (reverse mode keeps one carry per chunk of ``every`` steps and
    the residuals of one chunk at a time), "step" (one carry per step as well; least
    memory) or "none" (every residual of the run kept: only for short runs).
    """
    if checkpoint not in CHECKPOINTS:
        raise ValueError(f"checkpoint '{checkpoint}': one of {', '.join(CHECKPOINTS)}")
    step = make_step(facts, medium_fn)
    if checkpoint == "step":
        step = jax.checkpoint(step)
    probes = tuple(probes)

    def chunk(carry, boundary, params):
        """``every`` steps, then the probes (checkpointed together: the probes' own
        temporaries, e.g. the porosity of a level gauge, are not stored per record)."""

        def body(c, _):
            p, nb = c
            p, nb, stats = step(p, nb, boundary, params)
            return (p, nb), stats

        carry, stats = lax.scan(body, carry, None, length=every)
        return carry, (measure(probes, carry[0], boundary, params, facts), stats)

    if checkpoint != "none":
        chunk = jax.checkpoint(chunk)

    def rollout(params: Params, particles0: Particles, nbrs0, boundary) -> Rollout:
        def outer(carry, _):
            return chunk(carry, boundary, params)

        rec0 = measure(probes, particles0, boundary, params, facts)
        (p, nb), (recs, stats) = lax.scan(outer, (particles0, nbrs0), None, length=n_records)
        records = jnp.concatenate([rec0[None], recs])
        return Rollout(particles=p, nbrs=nb, records=records, stats=stats)

    return rollout


@_pytree
@dataclass(frozen=True)
class Health:
    """What ``check`` reads of the step statistics: overflow and nonfinite per step.

    (Keep this, not the whole ``StepStats``, as the auxiliary output of a derivative:
    under ``jax.jacfwd`` the CG iteration count of the tangent solves is batched.)
    """

    overflow: Array
    nonfinite: Array


def health(stats: StepStats) -> Health:
    return Health(overflow=stats.overflow, nonfinite=stats.nonfinite)


def update_batch(particles: Particles, nbrs, boundary, facts: SceneFacts):
    """Update a batch of neighbour lists (leading batch axis) with one shared decision.

    Under ``jax.vmap`` jax-md's ``lax.cond`` (rebuild or keep) becomes a select that
    rebuilds every list at every step; here the cond is taken once for the batch, on
    "any member moved by half the skin", and inside it each member keeps its list unless
    it needs the rebuild itself, exactly as it would alone.
    """
    union = jax.vmap(lambda x: neighbors.union_positions(x, boundary, facts))
    pos = lax.stop_gradient(union(particles.x))
    need = jnp.any(jax.vmap(lambda nb, q: neighbors.needs_rebuild(nb, q, facts))(nbrs, pos))
    return lax.cond(need, lambda: jax.vmap(lambda nb, q: nb.update(q))(nbrs, pos), lambda: nbrs)


def make_batched_rollout(
    facts: SceneFacts,
    n_records: int,
    every: int,
    probes: tuple[Probe, ...] = (),
    checkpoint: str = "chunk",
    medium_fn=None,
):
    """``rollout(params_b, particles0, nbrs0, boundary) -> Rollout`` for a batch.

    ``params_b``: Params whose leaves have a leading batch axis B; the initial state and
    neighbour list are shared. The same steps as ``make_rollout`` per member (the
    physics vmapped, the neighbour update by ``update_batch``), so each member's result
    equals its own ``make_rollout`` run to rounding; every output has the axis B first.
    """
    if checkpoint not in CHECKPOINTS:
        raise ValueError(f"checkpoint '{checkpoint}': one of {', '.join(CHECKPOINTS)}")
    vstep = jax.vmap(make_step(facts, medium_fn, update_neighbors=False), (0, 0, None, 0))
    vmeasure = jax.vmap(lambda p, par, b: measure(probes, p, b, par, facts), (0, 0, None))
    probes = tuple(probes)

    def one_step(carry, boundary, params_b):
        p, nb = carry
        nb_new = update_batch(p, nb, boundary, facts)
        p, _, stats = vstep(p, nb_new, boundary, params_b)
        rebuilt = jnp.any(nb_new.reference_position != nb.reference_position, axis=(1, 2))
        return (p, nb_new), stats.set(rebuilt=rebuilt)

    if checkpoint == "step":
        one_step = jax.checkpoint(one_step)

    def chunk(carry, boundary, params_b):
        (p, nb), stats = lax.scan(
            lambda c, _: one_step(c, boundary, params_b), carry, None, length=every
        )
        return (p, nb), (vmeasure(p, params_b, boundary), stats)

    if checkpoint != "none":
        chunk = jax.checkpoint(chunk)

    def rollout(params_b: Params, particles0: Particles, nbrs0, boundary) -> Rollout:
        size = jax.tree_util.tree_leaves(params_b)[0].shape[0]
        bcast = lambda a: jnp.broadcast_to(a, (size,) + jnp.shape(a))  # noqa: E731
        carry = jax.tree_util.tree_map(bcast, (particles0, nbrs0))

        def outer(carry, _):
            return chunk(carry, boundary, params_b)

        rec0 = vmeasure(carry[0], params_b, boundary)
        (p, nb), (recs, stats) = lax.scan(outer, carry, None, length=n_records)
        swap = lambda a: jnp.moveaxis(a, 2, 0)  # noqa: E731  (records, every, B) -> B first
        stats = jax.tree_util.tree_map(swap, stats)
        records = jnp.concatenate([rec0[:, None], jnp.moveaxis(recs, 1, 0)], axis=1)
        return Rollout(particles=p, nbrs=nb, records=records, stats=stats)

    return rollout


def check(stats: StepStats | Health, first_step: int = 0) -> None:
    """Raise ``SimulationError`` for a non-finite value or a neighbour-buffer overflow.

    ``stats`` from a rollout (any leading batch axes). Call it after every rollout whose
    derivatives you use: an overflowed buffer silently drops pairs.
    """
    over = np.asarray(stats.overflow).reshape(-1)
    bad = np.asarray(stats.nonfinite).reshape(-1)
    per_run = np.asarray(stats.overflow).shape[-2:]
    n = int(np.prod(per_run)) if per_run else 1
    if over.any():
        k = int(np.argmax(over)) % n
        raise SimulationError(f"the neighbour buffer overflowed at step {first_step + k + 1}")
    if bad.any():
        k = int(np.argmax(bad > 0)) % n
        raise SimulationError(f"non-finite values at step {first_step + k + 1}")


def allocate(scene: Scene, particles: Particles | None = None, capacity_multiplier: float = 1.5):
    """A neighbour list for the scene's (or the given) particles."""
    particles = scene.particles if particles is None else particles
    nfn = neighbors.neighbor_fn(scene.facts, capacity_multiplier)
    return nfn.allocate(neighbors.union_positions(particles.x, scene.boundary, scene.facts))


def n_chunks(n_steps: int, every: int) -> int:
    """Chunks of ``every`` steps that cover ``n_steps`` (the run is rounded up)."""
    return max(1, math.ceil(n_steps / every))


@dataclass(frozen=True)
class Model:
    """A scene, the traced parameters to vary and the probes to record: ``outputs(theta)``.

    keys: config keys of the varied parameters (``TRACED_KEYS``); n_steps: steps of the
    run, rounded up to a multiple of ``every``; probes: the gauges recorded every
    ``every`` steps. ``outputs(theta)`` (theta: (K,) values in the order of ``keys``) is a
    pure function: jit it, vmap it, differentiate it; then ``check`` its stats (or use
    ``run``, which checks and grows the neighbour buffer). ``capacity_multiplier``: the
    neighbour buffer's room (the list is allocated once, from the initial state).
    """

    scene: Scene
    keys: tuple[str, ...]
    n_steps: int
    every: int = 10
    probes: tuple[Probe, ...] = ()
    checkpoint: str = "chunk"
    capacity_multiplier: float = 1.5
    nbrs0: object = field(default=None, compare=False, repr=False)

    def __post_init__(self):
        for key in self.keys:
            check_key(self.scene.params, key)
        if self.nbrs0 is None:
            object.__setattr__(self, "nbrs0", allocate(self.scene, None, self.capacity_multiplier))

    @property
    def n_records(self) -> int:
        return n_chunks(self.n_steps, self.every)

    @property
    def times(self) -> np.ndarray:
        """(n_records + 1,) the record times [s]."""
        dt = float(self.scene.params.dt)
        return np.arange(self.n_records + 1) * self.every * dt

    def theta0(self) -> Array:
        """(K,) the scene's values of ``keys``."""
        p = self.scene.params
        return jnp.stack([jnp.asarray(get_param(p, k)) for k in self.keys])

    def params(self, theta) -> Params:
        return with_values(self.scene.params, self.keys, theta)

    def outputs(self, theta) -> Rollout:
        fn = make_rollout(
            self.scene.facts, self.n_records, self.every, self.probes, self.checkpoint
        )
        s = self.scene
        return fn(self.params(theta), s.particles, self.nbrs0, s.boundary)

    def batch_outputs(self, thetas) -> Rollout:
        """Rollouts at every row of ``thetas`` (B, K) as one batch (every output B first)."""
        fn = make_batched_rollout(
            self.scene.facts, self.n_records, self.every, self.probes, self.checkpoint
        )
        s = self.scene
        return fn(jax.vmap(self.params)(thetas), s.particles, self.nbrs0, s.boundary)

    def grown(self) -> Model:
        """The same model with 1.25 times the neighbour-buffer room."""
        m = self.capacity_multiplier * 1.25
        return Model(
            self.scene, self.keys, self.n_steps, self.every, self.probes, self.checkpoint, m
        )


def memo(make):
    """``make(model)``, built once per model (each compiles once; a grown model anew)."""
    built: dict = {}

    def get(model):
        if id(model) not in built:
            built.clear()
            built[id(model)] = (model, make(model))
        return built[id(model)][1]

    return get


def run(model: Model, make_fn, *args, max_grow: int = 6):
    """``make_fn(model)(*args) -> (out, stats)``, checked (``check``).

    ``make_fn`` builds the (jitted) function of a model. On a neighbour-buffer overflow
    the model's buffer grows and the call is redone with a new function. Returns
    (out, model), the model that had room.
    """
    for _ in range(max_grow + 1):
        out, stats = make_fn(model)(*args)
        try:
            check(stats)
        except SimulationError as err:
            if "overflowed" not in str(err):
                raise
            model = model.grown()
            continue
        return out, model
    raise SimulationError(f"the neighbour buffer kept overflowing after {max_grow} reallocations")

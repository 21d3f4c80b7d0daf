"""SPH probes of the piping check (METHOD.md §9): gauges, and fields on the porous markers.

* Piezometric head of a particle, ``Piezo = P / (rho_w |g|) + z - z_datum`` (T5.1).
* Gauges (fixed points): the Shepard mean of the head of the fluid particles in the
  support (eq. G1, ``sum_j V_j Piezo_j W_gj / sum_j V_j W_gj``), the segment from the gauge
  to a particle crossing no thin wall (§8: a sheet pile separates two heads). The head,
  not the pressure, is interpolated: it is nearly uniform, so a one-sided support (a
  gauge near the caisson base) does not bias it by rho g times the offset.
* On the porous markers (fixed points filling the material, §2): the hydraulic gradient
  ``i_i = grad Piezo_i`` of every fluid particle by the renormalised difference form
  (``operators.gradient_renormalised`` over the fluid neighbours, below),
  Shepard-interpolated to the markers (T5.4),
  and likewise the head and the Darcy velocity. Markers see the fluid on their own side
  of a thin wall only, as the gauges do: the head jumps across a sheet pile, and a
  marker beside one took the other side's heads into its mean (Case 2 at d = 10 mm,
  five frames: 327 of 17,716 markers changed by more than 1 mm, up to 19 mm next to the
  harbour pile; the exit-zone mean |i| 0.0861 -> 0.0863). The porosity sums of §2 still
  ignore thin walls (a pile does not change the material around it).
* [beyond the thesis] The gradient sums over fluid neighbours only. A wall particle's
  output pressure (``boundary.wall_pressure``) counts the part of its marker's support
  that the fluid does not fill as air at P = 0; under a porous mound the pore lattice
  fills less of the floor markers' support than open water (their kernel sums 3 % short
  on average, 23 % at worst at d = 20 mm), so the floor's wall heads read ~15 mm low
  and a head gradient through them points up out of the floor (|i| 0.4 where the steady
  solver has 0.06 in the caisson's floor band). L_i^-1 over the fluid pairs is exact for
  a linear head on a one-sided support, as at a material's surface.
* [beyond the thesis] One-sided at a material's surface: a fluid particle is inside a
  material where its material fraction chi >= 1/2 (``porosity.material_fraction``);
  its gradient sums over the particles on its own side only (a boundary particle is on
  the side of the fluid at its virtual marker), and the markers average the pore water
  only. The head is continuous across the surface but its gradient is not (zero in the
  hydrostatic open water, the seepage gradient in the soil), so a support that
  straddles the surface averages the two: at the caisson's exit zone (Case 1, d = 10
  mm) the two-sided estimate read 0.225 against the steady solver's 0.330 and the
  one-sided one 0.272, from the same five frames (docs/method.md §9). Both
  sides are exact for a linear head (L^-1 renormalises over the pairs kept).
* :class:`Recorder`: an observer of ``simulate.run`` that records the gauge heads after
  every chunk and averages the marker fields over the steady window ``t >=
  average_from`` (each chunk end one sample).

The probes keep their own neighbour list (updated, not rebuilt, from chunk to chunk):
the observers see the particles only.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import jax.numpy as jnp
import numpy as np

from porisph_jax import kernels, marker_grid, neighbors, operators, porosity, xla_options
from porisph_jax.state import Scene
from porisph_jax.step import scene_medium, volumes


def piezometric_head(p, z, rho: float, g: float, datum: float):
    """Piezo = P / (rho_w |g|) + z - z_datum [m] (T5.1)."""
    return p / (rho * g) + z - datum


def shepard_at(points, x_f, values, vol_f, h: float, dim: int, walls=None):
    """(G, ...) Shepard mean ``sum_j V_j a_j W_gj / sum_j V_j W_gj`` of fluid values
    ``values`` (n_fluid, ...) at the points (G, D) (eq. G1); NaN at a point with no fluid
    in its support. ``walls``: thin walls a pair may not cross."""
    rel = points[:, None, :] - x_f[None, :, :]
    r = jnp.sqrt(jnp.sum(rel**2, axis=-1))
    w = kernels.w(r, h, dim) * (r < kernels.SUPPORT * h)
    if walls is not None:
        w = jnp.where(neighbors.crossed(points[:, None, :], x_f[None, :, :], walls), 0.0, w)
    weight = w * vol_f[None, :]
    total = jnp.sum(weight, axis=1)
    mean = jnp.tensordot(weight, values, axes=1)
    shape = (-1,) + (1,) * (values.ndim - 1)
    has = (total > 0.0).reshape(shape)
    return jnp.where(has, mean / jnp.where(has, total.reshape(shape), 1.0), jnp.nan)


def gauge_heads(points, x_f, head_f, vol_f, h: float, dim: int, walls=None):
    """(G,) Shepard mean of the fluid heads at the gauge points (eq. G1), NaN for a gauge
    with no fluid in its support (:func:`shepard_at`)."""
    return shepard_at(points, x_f, head_f, vol_f, h, dim, walls)


def _constants(scene: Scene, points):
    """(rho_w, |g|, the points (G, D) in the scene's dtype, the thin walls a pair may not
    cross or None): what a probe holds fixed."""
    facts = scene.facts
    pts = jnp.asarray(np.asarray(points, float).reshape(-1, facts.dim), scene.particles.x.dtype)
    walls = scene.boundary.thin if facts.thin else None
    return float(scene.params.rho), float(jnp.linalg.norm(scene.params.gravity)), pts, walls


def make_point_probe(scene: Scene, points):
    """``probe(particles) -> dict`` of jnp arrays at the points (G, D) [m]: ``head`` (G,)
    Piezo = P / (rho_w |g|) + z [m] (datum z = 0); ``pressure`` (G,) rho_w |g| (head - z_g)
    [Pa]; ``velocity`` (G, D) the Darcy velocity [m/s]; ``porosity`` (G,) [-]: Shepard
    means of the fluid in the support (eq. G1, not across a thin wall), NaN with none;
    ``volume`` (n_fluid,) the fluid volumes V_i = m_i / (eps_i rho_w) [m^D] (§3).

    The pressure comes from the interpolated head, as the gauges' does: a support cut by
    a wall or the surface biases a mean of P by rho g times the offset, not the head."""
    facts, boundary, params = scene.facts, scene.boundary, scene.params
    nf = facts.n_fluid
    rho, g, pts, walls = _constants(scene, points)

    @xla_options.jit
    def probe(particles):
        x = particles.x[:nf]
        eps = scene_medium(particles.x, boundary, params, facts).eps
        vol_f, _ = volumes(particles.mass, eps, rho, facts)

        def at(values):
            return shepard_at(pts, x, values, vol_f, facts.h, facts.dim, walls)

        head = at(piezometric_head(particles.p[:nf], x[:, -1], rho, g, 0.0))
        return {
            "head": head,
            "pressure": rho * g * (head - pts[:, -1]),
            "velocity": at(particles.u[:nf]),
            "porosity": at(eps),
            "volume": vol_f,
        }

    return probe


def same_side(inside_all, pairs, n_fluid: int):
    """(n_fluid, K) bool: neighbour j lies on row i's side of the material surface
    (``inside_all``: (N,) bool over all particles), the one-sided support."""
    return inside_all[pairs.j] == inside_all[:n_fluid, None]


def inside_material(x, nbrs, boundary, facts, vol_f):
    """(N,) bool: the particle is inside a porous material. Fluid: its material fraction
    chi >= 1/2 (``porosity.material_fraction``); a boundary particle: the Shepard mean
    of chi over the fluid at its virtual marker >= 1/2 (the fluid its pressure comes
    from, §6)."""
    nf = facts.n_fluid
    chi = porosity.material_fraction(x[:nf], boundary.porous, facts)
    parts = [chi]
    if facts.has_walls:
        mpairs = neighbors.marker_pairs(x, boundary, nbrs, facts)
        pad = jnp.zeros((x.shape[0] - nf,), x.dtype)
        parts.append(
            operators.shepard(jnp.concatenate([chi, pad]), jnp.concatenate([vol_f, pad]), mpairs)
        )
    return jnp.concatenate(parts) >= 0.5


def make_probe(scene: Scene, points, datum: float):
    """``probe(particles, nbrs) -> dict`` of jnp arrays: ``gauges`` (G,) heads [m];
    ``head`` (Np,), ``gradient`` (Np, D) (i = grad Piezo, all D components) and
    ``velocity`` (Np, D) on the porous markers.
    """
    facts, boundary, params = scene.facts, scene.boundary, scene.params
    nf = facts.n_fluid
    rho, g, pts, walls = _constants(scene, points)

    @xla_options.jit
    def probe(particles, nbrs):
        x = particles.x
        eps = scene_medium(x, boundary, params, facts).eps
        vol_f, vol_all = volumes(particles.mass, eps, rho, facts)
        head_all = piezometric_head(particles.p, x[:, -1], rho, g, datum)
        out = {"gauges": gauge_heads(pts, x[:nf], head_all[:nf], vol_f, facts.h, facts.dim, walls)}
        if facts.porous:
            pairs = neighbors.fluid_pairs(x, nbrs, facts, boundary)
            inside = inside_material(x, nbrs, boundary, facts, vol_f)
            pairs = neighbors.restrict(pairs, same_side(inside, pairs, nf) & (pairs.j < nf))
            grad = operators.gradient_renormalised(head_all[:nf], head_all, vol_all, pairs)
            pore_water = jnp.where(inside[:nf], vol_f, 0.0)

            def to_markers(values):
                return marker_grid.shepard_to_markers(
                    x[:nf], pore_water, values, boundary.porous.grid, facts.h, facts.dim, walls
                )

            out["head"] = to_markers(head_all[:nf])
            out["gradient"] = to_markers(grad)
            out["velocity"] = to_markers(particles.u[:nf])
        return out

    return probe


class ProbeNeighbours:
    """``neighbours(particles) -> nbrs``: a probe's own neighbour list (module doc),
    updated from call to call and allocated again when it overflows."""

    def __init__(self, scene: Scene):
        self._scene = scene
        self._nfn = neighbors.neighbor_fn(scene.facts, 1.5)
        self._nbrs = None

    def __call__(self, particles):
        x = neighbors.union_positions(particles.x, self._scene.boundary, self._scene.facts)
        if self._nbrs is not None:
            self._nbrs = self._nbrs.update(x)
        if self._nbrs is None or bool(neighbors.overflowed(self._nbrs)):
            self._nbrs = self._nfn.allocate(x)
        return self._nbrs


@dataclass
class Recorder:
    """Observer ``recorder(particles, stats)`` for ``simulate.run`` (module doc).

    times, gauges: the gauge series (one row per chunk end); sums / samples: the marker
    fields summed over the steady window (``mean()`` gives the averages).
    """

    scene: Scene
    points: tuple
    datum: float
    average_from: float
    times: list = field(default_factory=list)
    gauges: list = field(default_factory=list)
    sums: dict = field(default_factory=dict)
    samples: int = 0

    def __post_init__(self):
        self._probe = make_probe(self.scene, self.points, self.datum)
        self._neighbours = ProbeNeighbours(self.scene)

    def __call__(self, particles, stats=None):
        out = self._probe(particles, self._neighbours(particles))
        t = float(particles.t)
        self.times.append(t)
        self.gauges.append(np.asarray(out["gauges"]))
        if t >= self.average_from - 1e-9 and "head" in out:
            for key in ("head", "gradient", "velocity"):
                value = np.asarray(out[key])
                self.sums[key] = self.sums.get(key, 0.0) + value
            self.samples += 1

    def series(self) -> tuple[np.ndarray, np.ndarray]:
        """(T,) times [s] and (T, G) gauge heads [m]."""
        return np.asarray(self.times), np.asarray(self.gauges)

    def _window(self) -> np.ndarray:
        t, heads = self.series()
        keep = t >= self.average_from - 1e-9
        if not keep.any():
            raise ValueError(
                f"no gauge sample at t >= average_from = {self.average_from:g} s: the run "
                f"ended at t = {t.max() if t.size else 0.0:g} s"
            )
        return heads[keep]

    def window_gauges(self) -> np.ndarray:
        """(G,) the gauge heads averaged over the steady window [m]."""
        return self._window().mean(axis=0)

    def window_spread(self) -> np.ndarray:
        """(G,) the standard deviation of each gauge head over the steady window [m]:
        how steady the window is (a mean of an oscillating head is no steady head)."""
        return self._window().std(axis=0)

    def mean(self) -> dict:
        """The marker fields averaged over the steady window (``head``, ``gradient``,
        ``velocity``)."""
        if not self.samples:
            raise ValueError(f"no sample of the marker fields at t >= {self.average_from:g} s")
        return {k: v / self.samples for k, v in self.sums.items()}

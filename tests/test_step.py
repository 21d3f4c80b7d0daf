"""One projection step (``step.make_step``): only what the scene needs is traced, and a
block of water at rest stays at rest.

"Only what the scene needs" (STYLE.md habit 2) is checked on the jaxpr of the step: the
eigenvalue of §7 (an ``eigh`` primitive) only with a free surface, fewer equations
without turbulence, no marker gathers without walls. Equations are counted recursively
through the sub-jaxprs (``while`` of the CG, ``custom_linear_solve``, ``pjit`` ...).
"""

import dataclasses
import functools
from collections import Counter

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from jax.extend import core as jex

from porisph_jax import config, free_surface, neighbors, scheme, simulate
from porisph_jax import step as step_mod
from porisph_jax.scene import build_scene
from porisph_jax.step import make_step, mixed_lattice, scene_medium, volumes

D = 0.02


def _scene(
    *, walls=True, free_surface=True, turbulence=True, periodic=False, depth=0.1, thin=False
):
    raw = {
        "scene": {"name": "step", "dim": 2, "dx": D, "dt": 1e-3},
        "physics": {"turbulence": turbulence},
        "numerics": {"free_surface": free_surface, "periodic": periodic},
        "fluid": [{"shape": "box", "min": [0.0, 0.0], "max": [0.2, depth]}],
    }
    if walls:
        raw["wall"] = [{"shape": "tank", "min": [0.0, 0.0], "max": [0.2, 0.16]}]
    if periodic:
        raw["domain"] = {"min": [0.0, 0.0], "max": [0.2, depth]}
    if thin:
        raw["thin_wall"] = [{"start": [0.1, 0.04], "end": [0.1, 0.16]}]
    return build_scene(config.parse_config(raw))


def _nbrs(scene):
    facts = scene.facts
    return neighbors.neighbor_fn(facts).allocate(
        neighbors.union_positions(scene.particles.x, scene.boundary, facts)
    )


@functools.cache
def _jit_step(facts):
    """``jax.jit(make_step(facts))``, one per ``SceneFacts``: the tests that step scenes
    with equal facts (and arrays of equal shapes) share one compilation."""
    return jax.jit(make_step(facts))


def _sub_jaxprs(params):
    for value in params.values():
        for v in value if isinstance(value, (list, tuple)) else (value,):
            if isinstance(v, jex.ClosedJaxpr):
                yield v.jaxpr
            elif isinstance(v, jex.Jaxpr):
                yield v


def primitive_counts(jaxpr, counts=None) -> Counter:
    """Primitive name -> number of equations, through every sub-jaxpr; the keys
    ``"scope:thin_walls"`` and ``"scope:free_surface"`` count the equations traced under
    the thin walls' and the free-surface detection's name scopes."""
    counts = Counter() if counts is None else counts
    for eqn in jaxpr.eqns:
        counts[eqn.primitive.name] += 1
        for scope in (neighbors.THIN_SCOPE, free_surface.SCOPE):
            if scope in str(eqn.source_info.name_stack):
                counts["scope:" + scope] += 1
        for sub in _sub_jaxprs(eqn.params):
            primitive_counts(sub, counts)
    return counts


_TRACES = {}


def traced(**flags) -> Counter:
    key = tuple(sorted(flags.items()))
    if key not in _TRACES:
        scene = _scene(**flags)
        jaxpr = jax.make_jaxpr(make_step(scene.facts))(
            scene.particles, _nbrs(scene), scene.boundary, scene.params
        )
        _TRACES[key] = primitive_counts(jaxpr.jaxpr)
    return _TRACES[key]


def total(counts: Counter) -> int:
    return sum(v for k, v in counts.items() if not k.startswith("scope:"))


def test_surface_detection_only_with_a_free_surface():
    with_surface = traced(free_surface=True)
    without = traced(free_surface=False)
    scope = "scope:" + free_surface.SCOPE
    assert with_surface[scope] >= 20  # L_i, lambda_i, n_i and the umbrella scan
    assert without[scope] == 0
    assert total(without) < total(with_surface)


def test_turbulence_off_traces_fewer_equations():
    on = traced(turbulence=True)
    off = traced(turbulence=False)
    assert total(off) < total(on)
    assert off["sqrt"] < on["sqrt"]  # the strain rate magnitude S = sqrt(S^2)
    assert on["eigh"] == off["eigh"]  # nothing else changes


def test_no_walls_traces_no_marker_gathers():
    # the same flags with and without walls: the periodic box has no marker pairs, no
    # wall velocity/pressure interpolation, hence fewer gathers
    periodic = traced(walls=False, periodic=True, free_surface=False)
    tank = traced(walls=True, free_surface=False)
    assert periodic["gather"] < tank["gather"]
    assert total(periodic) < total(tank)
    assert periodic["eigh"] == 0


def test_no_thin_wall_code_without_thin_walls():
    scope = "scope:" + neighbors.THIN_SCOPE
    plain = traced(free_surface=False)
    thin = traced(free_surface=False, thin=True)
    assert plain[scope] == 0  # the visibility test and the move guard are not traced
    assert thin[scope] > 0
    assert total(plain) < total(thin)


@pytest.fixture(scope="module")
def at_rest():
    scene = _scene(walls=True, free_surface=True, turbulence=True, depth=0.1)
    nbrs = _nbrs(scene)
    new, new_nbrs, stats = _jit_step(scene.facts)(
        scene.particles, nbrs, scene.boundary, scene.params
    )
    return scene, new, new_nbrs, jax.tree_util.tree_map(np.asarray, stats)


def test_one_step_of_water_at_rest_stays_at_rest(at_rest):
    scene, new, _, stats = at_rest
    nf = scene.facts.n_fluid
    assert nf == 50
    speed = np.linalg.norm(np.asarray(new.u[:nf]), axis=1)
    assert speed.max() < 1e-2
    np.testing.assert_allclose(float(stats.max_speed), speed.max(), rtol=1e-12)
    # positions moved by dt u^{n+1} (eps = 1), walls fixed
    dx = np.asarray(new.x) - np.asarray(scene.particles.x)
    np.testing.assert_allclose(dx[:nf], 1e-3 * np.asarray(new.u[:nf]), rtol=1e-9, atol=1e-16)
    assert np.all(dx[nf:] == 0.0)
    assert float(new.t) == pytest.approx(1e-3) and int(new.step) == 1


def test_one_step_surface_pressure_is_hydrostatic_half_a_cell_down(at_rest):
    # the free surface lies d/2 above the top particles: their Dirichlet value is
    # rho g d/2 where the outward normal is vertical (free_surface.dirichlet_value)
    scene, new, _, _ = at_rest
    nf = scene.facts.n_fluid
    x = np.asarray(scene.particles.x[:nf])
    p = np.asarray(new.p[:nf])
    top = np.isclose(x[:, 1], x[:, 1].max())
    half_cell = 1000.0 * 9.81 * D / 2
    middle = top & (x[:, 1] > 0) & (np.abs(x[:, 0] - x[:, 0].mean()) < 2 * D)
    np.testing.assert_allclose(p[middle], half_cell, rtol=1e-6)
    assert np.all((p[top] >= 0.0) & (p[top] <= half_cell * (1 + 1e-9)))
    assert np.all(p[~top] > half_cell)
    # deeper is higher: the mean pressure of each layer grows downwards
    layers = sorted(set(np.round(x[:, 1], 6)))
    means = [p[np.isclose(x[:, 1], z)].mean() for z in layers]
    assert np.all(np.diff(means) < 0.0)


def test_one_step_pressure_is_zero_on_the_surface_particles_in_thesis_mode():
    scene = _scene(walls=True, free_surface=True, turbulence=True, depth=0.1)
    facts = dataclasses.replace(scene.facts, surface_offset=False)
    new, _, stats = _jit_step(facts)(scene.particles, _nbrs(scene), scene.boundary, scene.params)
    x, p = np.asarray(scene.particles.x[: facts.n_fluid]), np.asarray(new.p[: facts.n_fluid])
    top = np.isclose(x[:, 1], x[:, 1].max())
    assert np.all(p[top] == 0.0) and np.all(p[~top] > 0.0)


def test_one_step_stats_are_finite_and_sensible(at_rest):
    scene, _, new_nbrs, stats = at_rest
    for name, value in vars(stats).items():
        assert np.all(np.isfinite(np.asarray(value, float))), name
    assert int(stats.nonfinite) == 0
    assert not bool(stats.overflow) and not bool(neighbors.overflowed(new_nbrs))
    assert int(stats.n_surface) == 10  # the top layer of a 10 x 5 block
    assert float(stats.cg_residual) <= float(scene.params.cg_rtol)
    assert 0 < int(stats.cg_iters) < scene.facts.cg_maxiter
    assert float(stats.volume) == pytest.approx(50 * D**2, rel=1e-3)  # at rest: rho_hat = rho_w
    assert float(stats.cfl) < 1e-3
    assert not bool(stats.rebuilt)


def test_porous_terms_only_in_a_porous_scene():
    # the porosity of §2 gathers the porous markers' properties through their lattice
    # (``marker_grid``) and Du Plessis' closure takes cube roots: a scene without porous
    # materials traces none of it
    plain = traced(walls=True, free_surface=False)
    raw = _frozen_block_raw()  # walls, a porous block under water
    raw["numerics"]["free_surface"] = False
    scene = build_scene(config.parse_config(raw))
    jaxpr = jax.make_jaxpr(make_step(scene.facts))(
        scene.particles, _nbrs(scene), scene.boundary, scene.params
    )
    porous = primitive_counts(jaxpr.jaxpr)
    assert porous["gather"] > plain["gather"] and porous["cbrt"] > plain["cbrt"]
    assert total(plain) < total(porous)


@pytest.mark.integration  # the bundled case at its own d through the driver (~30 s)
def test_the_porous_columns_wetting_front_reaches_the_floor_without_blowing_up():
    """The porous column from its state at step 1900 (t = 0.95 s, ``tests/data``), 11 ms
    before its wetting front reaches the floor. With the boundary particles' Shepard
    pressure in the corrector (not the PPE's Neumann values,
    ``boundary.neumann_pair_pressure``, tested alone in tests/test_boundary.py) the
    arrival's pressure impulse pulls the front into the floor: 7 m/s at step 1950, CFL 19
    at step 1951."""
    from pathlib import Path

    from porisph_jax import cases, simulate
    from porisph_jax.state import Particles

    scene = build_scene(cases.load_case("porous_column"))
    saved = np.load(Path(__file__).parent / "data" / "porous_column_step1900.npz")
    like = scene.particles
    start = Particles(**{k: jax.numpy.asarray(saved[k], getattr(like, k).dtype) for k in saved})
    result = simulate.run(scene, 0.976, chunk_steps=52, start=start)
    assert result.steps == 52  # before: SimulationError, CFL 19.4 at step 1951
    # free fall from the top of the tank (0.6 m) reaches 3.4 m/s; 3.3 m/s measured here
    assert float(np.max(result.stats["max_speed"])) < 5.0


def test_renormalised_pressure_gradient_rows():
    """L^-1 grad on interior rows with a regular L; grad / c on a free-surface row and
    on a row with a (near) singular L; tr L / D as the surface divisor."""
    from porisph_jax.step import renormalised_pressure_gradient, surface_moment

    lmat = jnp.asarray(
        [
            [[0.9, 0.1], [0.0, 0.8]],  # interior, regular
            [[0.9, 0.1], [0.0, 0.8]],  # the same L, a free-surface row
            [[1e-3, 0.0], [0.0, 1e-3]],  # interior, nearly alone
        ]
    )
    grad = jnp.asarray([[1.0, 2.0], [1.0, 2.0], [1.0, 2.0]])
    moment = jnp.asarray([0.93, 0.93, 0.93])
    interior = jnp.asarray([True, False, True])
    got = np.asarray(renormalised_pressure_gradient(grad, lmat, moment, interior))
    assert np.allclose(got[0], np.linalg.solve(np.asarray(lmat[0]), [1.0, 2.0]))
    assert np.allclose(got[1:], np.asarray(grad[1:]) / 0.93)
    assert np.allclose(np.asarray(surface_moment(lmat, moment)), [0.85, 0.85, 0.93])
    # several gradients at once, shape (R, D, m)
    both = renormalised_pressure_gradient(jnp.stack([grad, 2 * grad], -1), lmat, moment, interior)
    assert np.allclose(np.asarray(both[..., 0]), got)
    assert np.allclose(np.asarray(both[..., 1]), 2 * got)


@pytest.mark.integration
def test_two_level_preconditioner_changes_the_iterations_not_the_step():
    # the coarse cells (ppe.with_coarse) solve the same PPE: same step to the CG
    # tolerance, in fewer iterations (a deeper tank than ``_scene``'s, 0.2 m x 0.3 m)
    out = {}
    raw = {
        "scene": {"name": "step", "dim": 2, "dx": D, "dt": 1e-3},
        "numerics": {"cg_rtol": 1e-12},
        "fluid": [{"shape": "box", "min": [0.0, 0.0], "max": [0.2, 0.3]}],
        "wall": [{"shape": "tank", "min": [0.0, 0.0], "max": [0.2, 0.36]}],
    }
    built = build_scene(config.parse_config(raw))
    assert built.facts.coarse_cell == 0  # the scheme's choice for a box this small
    for cell in (0, 3):
        scene = dataclasses.replace(built, facts=dataclasses.replace(built.facts, coarse_cell=cell))
        new, _, stats = _jit_step(scene.facts)(
            scene.particles, _nbrs(scene), scene.boundary, scene.params
        )
        out[cell] = (np.asarray(new.p), np.asarray(new.x), int(stats.cg_iters))
    (p0, x0, it0), (p1, x1, it1) = out[0], out[3]
    np.testing.assert_allclose(p1, p0, rtol=0, atol=1e-8 * np.abs(p0).max())
    np.testing.assert_allclose(x1, x0, rtol=0, atol=1e-12)
    assert it1 < it0


def _frozen_block_raw(scheme: str = "porisph", alpha_r: float = 0.0) -> dict:
    """A porous block (eps0 = 0.498) under 0.3 m of still water on its initial lattice."""
    return {
        "scene": {"name": "frozen", "dim": 2, "dx": D, "dt": 1e-3},
        "numerics": {"alpha_r": alpha_r, "scheme": scheme},
        "wall": [{"shape": "tank", "min": [0.0, 0.0], "max": [0.4, 0.4]}],
        "porous": [
            {"shape": "box", "min": [0.2, 0.0], "max": [0.4, 0.12], "eps0": 0.498, "d50": 3.1e-3}
        ],
        "fluid": [{"shape": "box", "min": [0.0, 0.0], "max": [0.4, 0.3]}],
    }


def _frozen_pressure(raw: dict, **facts):
    """The scene of ``raw`` (its ``SceneFacts`` changed by ``facts``; P = 0 on the top
    row, z = 0.29 m) with the pressure of 30 steps whose positions and velocities are
    reset each time (the PPE's answer for this arrangement at rest, beta_N's lag
    converged): (scene, nbrs, jitted step, the start with that pressure, the last
    step's output)."""
    scene = build_scene(config.parse_config(raw))
    facts = {"surface_offset": False, **facts}
    scene = dataclasses.replace(scene, facts=dataclasses.replace(scene.facts, **facts))
    step = _jit_step(scene.facts)
    nbrs, start = _nbrs(scene), scene.particles
    particles = start
    for _ in range(30):
        new, _, _ = step(particles, nbrs, scene.boundary, scene.params)
        particles = start.set(p=new.p)
    return scene, nbrs, step, particles, new


def _frozen_head_error(scheme: str = "porisph", **facts) -> tuple[float, float]:
    """The frozen block (``_frozen_block_raw``, alpha_r = 0: the relaxation left out) at
    its ``_frozen_pressure``. Returns the max |head - level| [m] over the fluid, and the
    largest speed one step gives [m/s]."""
    scene, _, _, start, new = _frozen_pressure(_frozen_block_raw(scheme), **facts)
    nf = scene.facts.n_fluid
    x, p = np.asarray(start.x[:nf]), np.asarray(new.p[:nf])
    head = p / (1000.0 * 9.81) + x[:, 1]
    u = np.asarray(new.u[:nf])
    return float(np.max(np.abs(head - 0.29))), float(np.max(np.abs(u)))


def _mixed_rows(scene, particles, nbrs):
    """(n_fluid,) ``step.mixed_lattice`` of the scene's fluid rows at ``particles``."""
    facts = scene.facts
    pairs = neighbors.fluid_pairs(particles.x, nbrs, facts, scene.boundary)
    eps = scene_medium(particles.x, scene.boundary, scene.params, facts).eps
    vol_f, vol_all = volumes(particles.mass, eps, scene.params.rho, facts)
    return mixed_lattice(vol_f, vol_all, pairs)


def test_consistent_ppe_holds_a_submerged_porous_block_at_hydrostatic_pressure():
    """The scheme's consistent PPE (ppe.consistent_source) is exact at rest where the
    porous lattice meets open water and the walls; the thesis' form is not (its
    (eps/Cr) lap P misses grad(eps/Cr) . grad P at the block's surface)."""
    err, speed = _frozen_head_error("porisph")
    assert err < 1e-6
    err_thesis, _ = _frozen_head_error("thesis")
    assert err_thesis > 0.01
    # the same exact pressure, pushed by the plain symmetric gradient (no correction for
    # the pore lattice): a spurious velocity where the scheme's gradient gives little
    err_plain, speed_plain = _frozen_head_error("porisph", pressure_gradient="plain")
    assert err_plain < 1e-6 and speed < 0.5 * speed_plain


def test_the_fills_mixed_rows_keep_the_density_term_and_push_a_sunk_particle_back():
    """The rows whose support mixes lattices in the fill keep the density-invariance
    term, aimed at their particle's kernel sum in the fill (step.initial_kernel_sum):
    zero at rest on the fill (``test_rows_that_come_to_mix_...``); a particle of such a
    row pushed towards the floor is pushed back harder than without the term."""
    up, mixed, target = {}, None, None
    for alpha_r in (0.0, 0.01):
        raw = _frozen_block_raw(alpha_r=alpha_r)
        scene, nbrs, step, particles, new = _frozen_pressure(raw)
        nf = scene.facts.n_fluid
        target = np.asarray(scene.boundary.relax_target)
        x = np.asarray(particles.x[:nf])
        mixed = np.asarray(_mixed_rows(scene, particles, nbrs))
        # the open-water particle on the floor row next to the block's side (mixed)
        k = int(np.argmin(np.abs(x[:, 0] - (0.2 - 0.5 * D)) + np.abs(x[:, 1] - 0.5 * D)))
        sunk = particles.set(x=particles.x.at[k, 1].add(-0.3 * D))
        new, _, _ = step(sunk, nbrs, scene.boundary, scene.params)
        assert mixed[k] and bool(_mixed_rows(scene, sunk, nbrs)[k])
        up[alpha_r] = float(new.u[k, 1])
    assert 0 < mixed.sum() < len(mixed)
    np.testing.assert_array_equal(target > 0.0, mixed)  # the fill's mixed rows only
    assert up[0.0] > 0.0 and up[0.01] > 1.3 * up[0.0]  # after one step of 1 ms


def _surface(scene, particles, nbrs, boundary, facts):
    """(loc, surf): the step's local and free-surface stages on this state."""
    loc = step_mod.local(particles, nbrs, boundary, scene.params, facts, None)
    pred = step_mod.predictor(particles, loc, boundary, scene.params, facts)
    return loc, step_mod.surface_stage(loc, pred, boundary, scene.params, facts)


def test_rows_that_come_to_mix_keep_the_density_term_aimed_at_their_lattice():
    """A row whose support mixes lattices without a fill target (it came to mix after
    the fill: water entering the pores beside a wall) keeps the density-invariance term,
    aimed at its own lattice's s0 (step.lattice_references); a row that mixed in the
    fill aims at its fill's kernel sum, which it has on the fill."""
    scene = build_scene(config.parse_config(_frozen_block_raw(alpha_r=0.01)))
    facts, particles = scene.facts, scene.particles
    nbrs = _nbrs(scene)
    target = np.asarray(scene.boundary.relax_target)
    late = scene.boundary.set(relax_target=jnp.zeros_like(scene.boundary.relax_target))

    def rel_of(boundary):
        loc, surf = _surface(scene, particles, nbrs, boundary, facts)
        return loc, surf, step_mod.relaxation(loc, surf, boundary, facts)

    loc, surf, rel = rel_of(scene.boundary)
    _, _, rel_late = rel_of(late)
    mixed = np.asarray(rel.mixed) & ~np.asarray(surf.surface)
    s0, _ = step_mod.lattice_references(loc.vol_f, facts)
    assert mixed.sum() > 10
    np.testing.assert_allclose(np.asarray(rel.ksum_ref)[mixed], target[mixed], rtol=1e-12)
    # on the fill the term is zero in those rows: their kernel sum is their target
    np.testing.assert_allclose(np.asarray(rel.ksum)[mixed], target[mixed], rtol=1e-12)
    np.testing.assert_allclose(np.asarray(rel_late.ksum_ref)[mixed], np.asarray(s0)[mixed])
    assert np.asarray(rel_late.relax)[mixed].all()
    # the fill's sum differs from the lattice's where lattices meet: the two targets differ
    assert np.max(np.abs(target[mixed] / np.asarray(s0)[mixed] - 1.0)) > 1e-3


def test_a_fill_target_whose_support_the_surface_cuts_is_at_least_the_lattices_s0():
    """A porous block up to the water level: the rows at the surface where the lattices
    meet are short of their sum for want of neighbours. Their fill target is at least
    their lattice's s0 (a particle carrying the short sum into the interior would be held
    compressed), and on the fill the term still acts on none of them (at rest)."""
    raw = _frozen_block_raw(alpha_r=0.01)
    raw["porous"][0]["max"] = [0.4, 0.3]
    scene = build_scene(config.parse_config(raw))
    facts, particles = scene.facts, scene.particles
    nbrs = _nbrs(scene)
    loc, surf = _surface(scene, particles, nbrs, scene.boundary, facts)
    rel = step_mod.relaxation(loc, surf, scene.boundary, facts)
    s0 = np.asarray(step_mod.lattice_references(loc.vol_f, facts)[0])
    ksum, target = np.asarray(rel.ksum), np.asarray(scene.boundary.relax_target)
    cut = np.asarray(surf.surface | step_mod.near_surface_rows(surf.surface, loc.pairs, facts))
    mixed = np.asarray(rel.mixed)
    raised = mixed & cut & (ksum < s0)
    assert raised.sum() >= 2
    np.testing.assert_allclose(target[mixed & cut], np.maximum(ksum, s0)[mixed & cut], rtol=1e-12)
    np.testing.assert_allclose(target[mixed & ~cut], ksum[mixed & ~cut], rtol=1e-12)
    assert not np.asarray(rel.relax)[raised].any()


def _one_step_velocity(pressure_gradient: str):
    """One step of the frozen block (``_frozen_block_raw``: a porous block under and
    beside open water, P = 0 on the top row) from a jittered state, with the given
    pressure gradient: (u_new, plain) with plain the rows in open water whose support
    holds one lattice (``mixed_lattice``). The neighbour list is the fill's, updated to
    the jittered positions: the steps are those ``_frozen_pressure`` compiles."""
    scene = build_scene(config.parse_config(_frozen_block_raw()))
    facts = dataclasses.replace(
        scene.facts, pressure_gradient=pressure_gradient, surface_offset=False
    )
    nf = facts.n_fluid
    # off the lattice by up to 0.05 d: on a uniform lattice sum_j V_j grad W_ij = 0 and
    # every form of the gradient is the same
    jitter = np.random.default_rng(0).uniform(-0.05 * D, 0.05 * D, (nf, 2))
    start = scene.particles.set(x=scene.particles.x.at[:nf].add(jnp.asarray(jitter)))
    nbrs = neighbors.update(_nbrs(scene), start.x, scene.boundary, facts)
    assert not bool(neighbors.overflowed(nbrs))
    new, _, _ = _jit_step(facts)(start, nbrs, scene.boundary, scene.params)
    eps = scene_medium(start.x, scene.boundary, scene.params, facts).eps
    plain = (eps >= 1.0) & ~_mixed_rows(scene, start, nbrs)
    return np.asarray(new.u[:nf]), np.asarray(plain)


def test_interface_shifted_gradient_is_symmetric_in_open_water_only():
    """pressure_gradient = "interface_shifted": the rows in open water on one lattice
    move as with the plain symmetric form (as in a scene without porous media), the
    others by the renormalised minimum-pressure form (the PPE does not depend on the
    choice, only the corrector does)."""
    u_mix, plain = _one_step_velocity("interface_shifted")
    u_sym, _ = _one_step_velocity("plain")
    assert 0 < plain.sum() < len(plain)
    scale = np.max(np.abs(u_sym))
    assert np.allclose(u_mix[plain], u_sym[plain], rtol=0, atol=1e-12 * scale)
    assert np.max(np.abs(u_mix - u_sym)[~plain]) > 1e-3 * scale


def _step_with_relaxation(scene, particles, nbrs, mode: str):
    facts = dataclasses.replace(scene.facts, surface_relaxation=mode)
    new, _, stats = _jit_step(facts)(particles, nbrs, scene.boundary, scene.params)
    assert not bool(stats.overflow)
    return np.asarray(new.u[: facts.n_fluid])


def test_compressed_surface_relaxation_pushes_a_closed_up_top_layer_apart_only():
    # ppe.relaxed_rows: "compressed" adds the near-surface rows whose kernel sum is
    # above s0. On the lattice at rest every such row's support is cut (its sum is
    # below s0), so the step is the same (to rounding: the two compile differently);
    # with the top layer lowered by 0.3 d onto the one below, the rows next to it are
    # compressed, and the term pushes them apart. Both states share one neighbour
    # buffer (updated to the moved layer), hence one compiled step per mode
    scene = _scene(walls=True, free_surface=True, turbulence=True, depth=0.1)
    nf = scene.facts.n_fluid
    nbrs = _nbrs(scene)
    off, on = (
        _step_with_relaxation(scene, scene.particles, nbrs, m) for m in ("off", "compressed")
    )
    np.testing.assert_allclose(on, off, rtol=0.0, atol=1e-15)

    x = np.asarray(scene.particles.x).copy()
    top = np.isclose(x[:nf, 1], x[:nf, 1].max())
    below = np.isclose(x[:nf, 1], x[:nf, 1].max() - D)
    x[:nf][top, 1] -= 0.3 * D
    closed = dataclasses.replace(scene.particles, x=jnp.asarray(x))
    nbrs = neighbors.update(nbrs, closed.x, scene.boundary, scene.facts)
    assert not bool(neighbors.overflowed(nbrs))
    off, on = (_step_with_relaxation(scene, closed, nbrs, m) for m in ("off", "compressed"))
    opening = [u[top, 1].mean() - u[below, 1].mean() for u in (off, on)]
    assert opening[1] > opening[0] + 1e-3  # [m/s] after one 1 ms step
    assert np.abs(on - off).max() > 1e-3


@pytest.mark.integration  # 300 steps of a 3D tank through the driver
def test_a_still_3d_tank_stays_still_with_the_3d_default_kernel_width():
    """A 0.12 x 0.12 x 0.2 m tank of still water at d = 20 mm (360 particles), 0.3 s.

    Reference: water at rest stays at rest (speed 0). With the thesis' hk = 1.2 d the
    water next to the side walls starts moving and speeds up about e-fold every 0.05 s
    (108 mm/s at 0.3 s here, 7.7 % of sqrt(g H)); with the 3-D default
    (``scheme.H_OVER_D_3D`` = 1.3) it peaks at 11 mm/s and decays. Bound: 2 % of
    sqrt(g H) (the 2-D hydrostatic case's bound is 1 % after 1 s).
    """
    raw = {
        "scene": {"name": "still3d", "dim": 3, "dx": D, "dt": 1e-3, "t_end": 0.3},
        "numerics": {"cg_rtol": 1e-8},
        "fluid": [{"shape": "box", "min": [0.0, 0.0, 0.0], "max": [0.12, 0.12, 0.2]}],
        "wall": [{"shape": "tank", "min": [0.0, 0.0, 0.0], "max": [0.12, 0.12, 0.2]}],
    }
    scene = build_scene(config.parse_config(raw))
    assert scene.facts.h_over_d == scheme.H_OVER_D_3D
    nf = scene.facts.n_fluid
    speeds = []

    def observer(particles, stats):
        speeds.append(float(jnp.max(jnp.linalg.norm(particles.u[:nf], axis=1))))

    simulate.run(scene, 0.3, chunk_steps=50, observers=[observer])
    assert len(speeds) == 7 and max(speeds) < 0.02 * np.sqrt(9.81 * 0.2)


def test_the_water_volume_sees_a_compressed_interior():
    # A periodic box of water squeezed to 0.95 d along x: each particle's SPH density is
    # rho_w sum_j V_j W_ij / s0 = rho_w / 0.95 (to the kernel's sampling error), so the
    # volume sum m / rho_hat is the box's own area, 0.95 of the nominal sum m / rho_w.
    # A drift check on it can fail; one on sum m / rho_w can only see particles leave.
    scene = _scene(walls=False, free_surface=False, periodic=True, turbulence=False)
    facts = scene.facts
    nominal = float(jnp.sum(scene.particles.mass[: facts.n_fluid])) / float(scene.params.rho)
    x = scene.particles.x * jnp.asarray([0.95, 1.0])
    facts = dataclasses.replace(facts, box=(0.95 * facts.box[0], facts.box[1]))
    squeezed = scene.particles.set(x=x)
    nbrs = neighbors.neighbor_fn(facts).allocate(
        neighbors.union_positions(x, scene.boundary, facts)
    )
    _, _, stats = _jit_step(facts)(squeezed, nbrs, scene.boundary, scene.params)
    assert float(stats.volume) == pytest.approx(0.95 * nominal, rel=2e-3)
    assert float(stats.density_error) == pytest.approx(1 / 0.95 - 1, rel=0.05)
    assert float(stats.density_error_max) >= float(stats.density_error)


def _corner_normal(wall_top: float, dry_walls: bool) -> np.ndarray:
    """The outward normal (2,) of the free-surface particle in the corner of still water
    (0.2 m deep, d = 10 mm) and a side wall rising to ``wall_top``."""
    d = 0.01
    raw = {
        "scene": {"name": "corner", "dim": 2, "dx": d, "dt": 5e-4},
        "fluid": [{"shape": "box", "min": [0.0, 0.0], "max": [0.2, 0.2]}],
        "wall": [{"shape": "tank", "min": [0.0, 0.0], "max": [0.2, wall_top], "condition": "slip"}],
    }
    scene = build_scene(config.parse_config(raw))
    facts = dataclasses.replace(scene.facts, surface_dry_walls=dry_walls)
    particles, nbrs = scene.particles, _nbrs(scene)
    _, surf = _surface(scene, particles, nbrs, scene.boundary, facts)
    x = np.asarray(particles.x[: facts.n_fluid])
    k = int(np.argmin(np.abs(x[:, 0] - 0.5 * d) + np.abs(x[:, 1] - (0.2 - 0.5 * d))))
    assert bool(surf.surface[k])
    return np.asarray(surf.geometry.normal[k])


def test_a_wall_above_the_water_does_not_tilt_the_surface_normal_at_the_waterline():
    """With the wall particles whose marker is dry taken as air (the scheme's
    ``surface_dry_walls``, ``boundary.submerged``), the waterline particle beside a wall
    that rises 0.1 m above the water has the vertical normal of a flat surface, as beside
    a wall that ends at the water; with every wall particle counted it tilts off the
    wall (and the surface gradient along it would push the particle off the wall)."""
    n_low = _corner_normal(0.2, True)
    n_tall = _corner_normal(0.3, True)
    n_counted = _corner_normal(0.3, False)
    np.testing.assert_allclose(n_low, [0.0, 1.0], atol=1e-9)
    np.testing.assert_allclose(n_tall, [0.0, 1.0], atol=1e-6)
    assert n_counted[0] > 0.2  # tilted away from the left wall

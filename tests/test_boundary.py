"""Wall boundary helpers (``porisph_jax.boundary``): the wall guard on a tank floor."""

import jax.numpy as jnp
import numpy as np

from porisph_jax import boundary, config, neighbors
from porisph_jax.scene import build_scene

D = 0.02


def _tank():
    raw = {
        "scene": {"name": "guard", "dim": 2, "dx": D, "t_end": 0.1, "dt": 1e-3},
        "fluid": [{"shape": "box", "min": [0.0, 0.0], "max": [0.2, 0.1]}],
        "wall": [{"shape": "tank", "min": [0.0, 0.0], "max": [0.2, 0.2]}],
    }
    return build_scene(config.parse_config(raw))


def _fluid_pairs(scene):
    """The fluid rows' pairs of the scene's initial state."""
    x, facts = scene.particles.x, scene.facts
    nbrs = neighbors.neighbor_fn(facts).allocate(
        neighbors.union_positions(x, scene.boundary, facts)
    )
    return neighbors.fluid_pairs(x, nbrs, facts, scene.boundary)


def test_a_particle_moved_behind_the_floor_is_put_back_on_it_and_stops_sinking():
    scene = _tank()
    facts, nf = scene.facts, scene.facts.n_fluid
    x, pairs = scene.particles.x, _fluid_pairs(scene)
    x_f = np.asarray(x[:nf])
    bottom_mid = int(np.argmin(np.abs(x_f[:, 0] - 0.1) + 10 * x_f[:, 1]))
    x_new = x_f.copy()
    x_new[bottom_mid, 1] = -0.004  # 4 mm into the floor (surface z = 0)
    u_new = np.zeros_like(x_f)
    u_new[bottom_mid] = [0.3, -2.0]
    xo, uo, held = boundary.hold_at_walls(
        jnp.asarray(x_new), jnp.asarray(u_new), pairs, x, scene.boundary, facts
    )
    xo, uo, held = map(np.asarray, (xo, uo, held))
    assert held.sum() == 1 and held[bottom_mid]
    np.testing.assert_allclose(xo[bottom_mid], [x_new[bottom_mid, 0], 0.0], atol=1e-12)
    np.testing.assert_allclose(uo[bottom_mid], [0.3, 0.0], atol=1e-12)  # tangential kept
    others = np.arange(nf) != bottom_mid
    np.testing.assert_array_equal(xo[others], x_new[others])
    np.testing.assert_array_equal(uo[others], u_new[others])


def _corner_hold(d: float, fluid_top: float, moves: dict):
    """A tank with a box hanging from its lid (base z = 0.15 m, harbour-like face
    x = 0.185 m) at spacing ``d``; ``moves`` {name: ((x0, z0), (x, z))} moves the fluid
    particle nearest (x0, z0) to (x, z). ``hold_at_walls`` on the moves: {name: (x_out,
    held)} of each moved particle."""
    raw = {
        "scene": {"name": "corner", "dim": 2, "dx": d, "t_end": 0.1, "dt": 1e-3},
        "fluid": [{"shape": "box", "min": [0.0, 0.0], "max": [0.4, fluid_top]}],
        "wall": [
            {"shape": "tank", "min": [0.0, 0.0], "max": [0.4, 0.3]},
            {"shape": "box", "min": [0.1, 0.15], "max": [0.185, 0.3]},
        ],
    }
    scene = build_scene(config.parse_config(raw))
    facts, nf = scene.facts, scene.facts.n_fluid
    x, pairs = scene.particles.x, _fluid_pairs(scene)
    x_f = np.asarray(x[:nf])
    x_new = x_f.copy()
    index = {}
    for name, (near, to) in moves.items():
        index[name] = int(np.argmin(np.linalg.norm(x_f - near, axis=1)))
        x_new[index[name]] = to
    xo, _, held = boundary.hold_at_walls(
        jnp.asarray(x_new), jnp.zeros_like(x[:nf]), pairs, x, scene.boundary, facts
    )
    xo, held = np.asarray(xo), np.asarray(held)
    return {name: (xo[i], bool(held[i])) for name, i in index.items()}


def test_a_particle_beside_a_convex_corner_off_the_wall_lattice_is_not_moved():
    """The caisson's case: a box whose face (x = 0.185 m) is off the wall lattice of
    d = 10 mm (its last wall column at 0.175 m). A particle just beside the face, above
    the base's level, has the base's corner particle as its nearest wall particle; it is
    in front of the face's surface and must stay where it is (it was moved 1 cm down
    onto the base's plane). One that went 2 mm into the face is put back on it."""
    out = _corner_hold(
        0.01,
        0.25,
        {
            # 3.9 mm beside the face, 9 mm above the base
            "beside": ((0.19, 0.155), (0.1889, 0.159)),
            "into": ((0.19, 0.2), (0.183, 0.2)),  # 2 mm into the face
        },
    )
    (x_beside, held_beside), (x_into, held_into) = out["beside"], out["into"]
    assert not held_beside
    np.testing.assert_array_equal(x_beside, [0.1889, 0.159])
    assert held_into
    np.testing.assert_allclose(x_into, [0.185, 0.2], atol=1e-12)


def test_a_particle_past_a_convex_corner_below_the_base_plane_is_not_moved():
    """The caisson's harbour corner at d = 20 mm: the face (x = 0.185 m) lies 0.75 d
    beyond the last wall column (0.17 m), so the base's corner marker (0.17, 0.15) is the
    nearest one of a particle that leaves the gap under the base just past the corner.
    It is behind the base's plane but beyond the base: it must stay (it was put on the
    plane, a ledge on which the outflow slid along z = 0.15 into the harbour)."""
    out = _corner_hold(
        0.02,
        0.24,
        {
            # 11 mm past the face, 0.5 mm above the base's plane
            "past": ((0.19, 0.15), (0.196, 0.1505)),
            "under": ((0.13, 0.13), (0.13, 0.152)),  # 2 mm into the base
        },
    )
    (x_past, held_past), (x_under, held_under) = out["past"], out["under"]
    assert not held_past
    np.testing.assert_array_equal(x_past, [0.196, 0.1505])
    assert held_under
    np.testing.assert_allclose(x_under, [0.13, 0.15], atol=1e-12)


def test_the_gradient_sees_the_neumann_wall_pressure_of_the_ppe():
    """A boundary neighbour of row i takes P_i + rho f . (x_j - x_i) (§5), not its
    Shepard value: under fluid at 10 kPa it is ~10 kPa whatever its marker sees."""
    scene = _tank()
    facts = scene.facts
    x = scene.particles.x
    nbrs = neighbors.neighbor_fn(facts).allocate(
        neighbors.union_positions(x, scene.boundary, facts)
    )
    pairs = neighbors.fluid_pairs(x, nbrs, facts, scene.boundary)
    nf = facts.n_fluid
    p_rows = jnp.full((nf,), 1.0e4)
    p_all = jnp.concatenate([p_rows, jnp.zeros((facts.n_solid,))])  # Shepard-diluted walls
    force = jnp.zeros((x.shape[0], 2)).at[nf:].set(jnp.array([0.0, -9.81]))
    is_fluid = pairs.j < nf
    got = boundary.neumann_pair_pressure(p_rows, p_all, force, pairs, is_fluid, 1000.0)
    wall = pairs.valid & ~is_fluid
    dy = x[pairs.j][..., 1] - x[:nf, None, 1]  # x_j - x_i, vertical
    want = 1.0e4 - 1000.0 * 9.81 * dy
    assert bool(jnp.any(wall))
    np.testing.assert_allclose(
        np.asarray(got)[np.asarray(wall)], np.asarray(want)[np.asarray(wall)]
    )
    np.testing.assert_allclose(np.asarray(got)[np.asarray(is_fluid & pairs.valid)], 1.0e4)


def test_the_wall_particles_above_the_water_are_dry_and_those_below_it_wet():
    """boundary.submerged: a marker whose fluid kernel sum is at least half its submerged
    one lies in the water. In the tank (water 0.1 m deep, walls to 0.2 m) the side walls'
    markers below the surface are wet, those a support above it dry, the floor's wet."""
    scene = _tank()
    facts, x = scene.facts, scene.particles.x
    nbrs = neighbors.neighbor_fn(facts).allocate(
        neighbors.union_positions(x, scene.boundary, facts)
    )
    mpairs = neighbors.marker_pairs(x, scene.boundary, nbrs, facts)
    vol_all = scene.particles.mass / 1000.0  # open water: V = m / rho_w for every particle
    wet = np.asarray(
        boundary.submerged(vol_all, mpairs, scene.boundary, facts.n_wall, scene.params.gravity)
    )
    marker = np.asarray(x[facts.n_fluid :] + scene.boundary.dist[:, None] * scene.boundary.normal)
    side = np.abs(scene.boundary.normal[:, 0]) > 0.5
    below = marker[:, 1] < 0.1 - 0.5 * D
    above = marker[:, 1] > 0.1 + 2 * facts.h
    assert wet[np.asarray(side) & below].all()
    assert not wet[np.asarray(side) & above].any()
    assert (np.asarray(side) & above).sum() > 4
    assert wet[np.asarray(scene.boundary.normal[:, 1]) > 0.5].all()  # the floor

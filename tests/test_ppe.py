"""The scaled PPE operator and its CG solve (METHOD.md §5, ``porisph_jax.ppe``).

The test scene: a 20 x 10 block of water (200 particles, d = 1 cm) in a tank with walls,
jittered by 0.1 d and with masses varied by +-20 % so that the volumes V_j differ (the
unscaled Laplacian 2 V_j F_ij is then not symmetric; the -V_i scaling must make it so),
free surface detected. The operator is assembled densely by applying ``ppe.matvec`` to
unit vectors.
"""

import dataclasses
import functools

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from porisph_jax import config, free_surface, neighbors, ppe
from porisph_jax.scene import build_scene

D = 0.01
BETA_N = 0.015


def _scene(periodic):
    if periodic:
        raw = {
            "scene": {"name": "ppe-periodic", "dim": 2, "dx": D},
            "numerics": {"periodic": True, "free_surface": False},
            "domain": {"min": [0.0, 0.0], "max": [0.12, 0.12]},
            "fluid": [{"shape": "box", "min": [0.0, 0.0], "max": [0.12, 0.12]}],
        }
    else:
        raw = {
            "scene": {"name": "ppe-tank", "dim": 2, "dx": D},
            "fluid": [{"shape": "box", "min": [0.0, 0.0], "max": [0.2, 0.1]}],
            "wall": [{"shape": "tank", "min": [0.0, 0.0], "max": [0.2, 0.15]}],
        }
    return build_scene(config.parse_config(raw))


@jax.jit
def _dense(system):
    n = system.diag.shape[0]
    return jax.vmap(lambda e: ppe.matvec(system, e))(jnp.eye(n, dtype=system.diag.dtype)).T


@functools.partial(jax.jit, static_argnums=(3, 4))
def _assemble(x, nbrs, mass, facts, singular, boundary):
    """Free surface (§7) and the scaled system (§5) of a scene, volumes V = m / rho."""
    nf = facts.n_fluid
    pairs = neighbors.fluid_pairs(x, nbrs, facts)
    vol = mass / 1000.0
    if facts.free_surface:
        surface = free_surface.detect(vol, pairs, jnp.ones(nf), facts, None, boundary)
    else:
        surface = jnp.zeros(nf, bool)
    system = ppe.build_system(vol[:nf], vol, pairs, ~surface, pairs.j < nf, BETA_N, singular)
    return surface, system


class Problem:
    """Pairs, volumes, free surface and the assembled system of a jittered scene."""

    def __init__(self, periodic, seed=0):
        scene = _scene(periodic)
        facts = self.facts = scene.facts
        nf = self.nf = facts.n_fluid
        rng = np.random.default_rng(seed)
        x = np.asarray(scene.particles.x).copy()
        x[:nf] += rng.uniform(-0.1, 0.1, (nf, facts.dim)) * D
        x = jnp.asarray(neighbors.wrap(jnp.asarray(x), facts))
        mass = np.asarray(scene.particles.mass).copy()
        mass[:nf] *= rng.uniform(0.8, 1.2, nf)
        nbrs = neighbors.neighbor_fn(facts).allocate(
            neighbors.union_positions(x, scene.boundary, facts)
        )
        assert not bool(neighbors.overflowed(nbrs))
        self.vol_f = np.asarray(mass[:nf]) / 1000.0
        self.singular = not facts.has_walls and not facts.free_surface
        self.surface, self.system = _assemble(
            x, nbrs, jnp.asarray(mass), facts, self.singular, scene.boundary
        )
        self.x_rows = x[:nf]
        self.matrix = np.asarray(_dense(self.system))
        self.rng = rng

    def mv(self, v):
        return ppe.matvec(self.system, v)

    def rhs(self):
        b = self.rng.standard_normal(self.nf) * np.where(np.asarray(self.surface), 0.0, 1.0)
        if self.singular:
            b -= b.mean()
        return jnp.asarray(b)


@pytest.fixture(scope="module")
def tank():
    prob = Problem(periodic=False)
    n_surface = int(prob.surface.sum())
    assert 20 <= n_surface < 40  # the top layer (and maybe a jittered few below it)
    return prob


@pytest.fixture(scope="module")
def periodic():
    return Problem(periodic=True)


def test_operator_is_symmetric(tank):
    m = tank.matrix
    assert m.shape == (200, 200)
    asym = np.max(np.abs(m - m.T)) / np.max(np.abs(m))
    assert asym <= 1e-12


def test_unscaled_operator_is_not_symmetric(tank):
    # sanity check of the test scene: undoing the -V_i row scaling of §5 (rows / V_i:
    # the Laplacian 2 V_j F_ij itself) breaks the symmetry, since the volumes differ
    interior = ~np.asarray(tank.surface)
    m = tank.matrix[np.ix_(interior, interior)] / tank.vol_f[interior][:, None]
    assert np.max(np.abs(m - m.T)) / np.max(np.abs(m)) > 1e-2


def test_operator_is_positive_definite(tank):
    eig = np.linalg.eigvalsh(tank.matrix)
    assert eig[0] > 0.0
    # Dirichlet rows are identity rows
    surface = np.asarray(tank.surface)
    np.testing.assert_array_equal(tank.matrix[surface][:, surface], np.eye(surface.sum()))
    assert np.all(tank.matrix[surface][:, ~surface] == 0.0)


def test_pcg_converges_and_matches_dense_solve(tank):
    b = tank.rhs()
    inv_diag = 1.0 / tank.system.diag
    x, (iters, res) = jax.jit(ppe.pcg, static_argnums=(0, 5, 6))(
        tank.mv, b, jnp.zeros_like(b), inv_diag, 1e-8, 1000, False
    )
    assert 0 < int(iters) < 1000
    assert float(res) <= 1e-8
    true_res = np.linalg.norm(np.asarray(b) - tank.matrix @ np.asarray(x)) / np.linalg.norm(b)
    np.testing.assert_allclose(float(res), true_res, rtol=1e-6, atol=1e-14)
    exact = np.linalg.solve(tank.matrix, np.asarray(b))
    err = np.linalg.norm(np.asarray(x) - exact) / np.linalg.norm(exact)
    assert err <= 1e-8 * np.linalg.cond(tank.matrix)
    assert err <= 1e-6


def test_pcg_warm_start_from_solution_takes_no_iteration(tank):
    b = tank.rhs()
    exact = jnp.asarray(np.linalg.solve(tank.matrix, np.asarray(b)))
    _, (iters, res) = ppe.pcg(tank.mv, b, exact, 1.0 / tank.system.diag, 1e-8, 1000)
    assert int(iters) == 0 and float(res) <= 1e-8


def test_pcg_matches_jax_cg_with_jacobi(tank):
    b = tank.rhs()
    inv_diag = 1.0 / tank.system.diag
    x0 = jnp.zeros_like(b)
    ours, _ = ppe.pcg(tank.mv, b, x0, inv_diag, 1e-12, 1000)
    theirs, _ = jax.scipy.sparse.linalg.cg(
        tank.mv, b, x0, tol=1e-12, maxiter=1000, M=lambda v: inv_diag * v
    )
    np.testing.assert_allclose(ours, theirs, rtol=0, atol=1e-8 * float(jnp.max(jnp.abs(theirs))))
    # same algorithm and stopping rule: the same iterate at a loose tolerance too
    ours, _ = ppe.pcg(tank.mv, b, x0, inv_diag, 1e-4, 1000)
    theirs, _ = jax.scipy.sparse.linalg.cg(
        tank.mv, b, x0, tol=1e-4, maxiter=1000, M=lambda v: inv_diag * v
    )
    np.testing.assert_allclose(ours, theirs, rtol=0, atol=1e-8 * float(jnp.max(jnp.abs(theirs))))


def test_solve_returns_stats_and_solution(tank):
    b = tank.rhs()
    p, (iters, res) = _solve(tank.system, b, jnp.zeros_like(b), 1e-10, 1000)
    assert float(res) <= 1e-10 and int(iters) > 0
    exact = np.linalg.solve(tank.matrix, np.asarray(b))
    np.testing.assert_allclose(p, exact, rtol=0, atol=1e-7 * np.max(np.abs(exact)))


def test_singular_periodic_system(periodic):
    assert periodic.singular and not bool(periodic.surface.any())
    m = periodic.matrix
    assert m.shape == (144, 144)
    assert np.max(np.abs(m - m.T)) / np.max(np.abs(m)) <= 1e-12
    # the constants are its null space, the rest of the spectrum is positive
    np.testing.assert_allclose(m @ np.ones(144), 0.0, atol=1e-12 * np.max(np.abs(m)))
    eig = np.linalg.eigvalsh(m)
    assert abs(eig[0]) <= 1e-10 * eig[-1] and eig[1] > 1e-6 * eig[-1]
    b = periodic.rhs()
    assert abs(float(jnp.mean(b))) < 1e-14
    p, (iters, res) = _solve(periodic.system, b, jnp.zeros_like(b), 1e-8, 1000)
    assert float(res) <= 1e-8 and int(iters) < 1000
    assert abs(float(jnp.mean(p))) <= 1e-12 * float(jnp.max(jnp.abs(p)))
    pinv = np.linalg.lstsq(m, np.asarray(b), rcond=None)[0]  # the zero-mean solution
    np.testing.assert_allclose(p, pinv, rtol=0, atol=1e-6 * np.max(np.abs(pinv)))


def test_singular_system_projects_a_non_zero_mean_rhs_and_warm_start(periodic):
    b = periodic.rhs() + 3.0
    x0 = jnp.full_like(b, 50.0)
    p, (_, res) = _solve(periodic.system, b, x0, 1e-8, 1000)
    assert float(res) <= 1e-8  # residual against the projected rhs
    assert abs(float(jnp.mean(p))) <= 1e-12 * float(jnp.max(jnp.abs(p)))


_solve = jax.jit(ppe.solve, static_argnums=4)


def _solution_functional(system, b, w):
    def f(scale):
        p, _ = ppe.solve(system, scale * b, jnp.zeros_like(b), 1e-13, 2000)
        return jnp.sum(w * p**2)  # non-linear in the solution

    return jax.jit(f)


def test_solve_gradient_wrt_rhs_scale_matches_finite_difference(tank):
    b = tank.rhs()
    w = jnp.asarray(np.random.default_rng(5).random(tank.nf))
    scale = jnp.asarray(1.0 + 0.3 * np.random.default_rng(6).random(tank.nf))
    f = _solution_functional(tank.system, b, w)
    grad = jax.jit(jax.grad(f))(scale)
    direction = jnp.asarray(np.random.default_rng(7).standard_normal(tank.nf))
    eps = 1e-4
    fd = (f(scale + eps * direction) - f(scale - eps * direction)) / (2 * eps)
    np.testing.assert_allclose(float(jnp.vdot(grad, direction)), float(fd), rtol=1e-5)
    # forward mode agrees with reverse mode
    _, jvp = jax.jvp(f, (scale,), (direction,))
    np.testing.assert_allclose(float(jvp), float(jnp.vdot(grad, direction)), rtol=1e-8)


def test_solve_gradient_wrt_operator_matches_finite_difference(tank):
    # through the matrix too: d/dbeta of a functional of M(beta) p = b, M = D + beta I
    b = tank.rhs()
    w = jnp.asarray(np.random.default_rng(8).random(tank.nf))

    @jax.jit
    def f(beta):
        system = dataclasses.replace(tank.system, diag=tank.system.diag + beta)
        p, _ = ppe.solve(system, b, jnp.zeros_like(b), 1e-13, 2000)
        return jnp.sum(w * p)

    beta = 0.01
    grad = float(jax.jit(jax.grad(f))(beta))
    eps = 1e-5
    fd = float((f(beta + eps) - f(beta - eps)) / (2 * eps))
    np.testing.assert_allclose(grad, fd, rtol=1e-5)


def test_warm_start_of_derivative_systems():
    """The primal system keeps its warm start exactly; another rhs gets it scaled to its
    component along b (nothing, for an rhs orthogonal to b)."""
    rng = np.random.default_rng(11)
    b, x0 = jnp.asarray(rng.standard_normal(50)), jnp.asarray(rng.standard_normal(50))
    assert np.array_equal(ppe.warm_start(x0, b, b), x0)
    np.testing.assert_allclose(ppe.warm_start(x0, b, -3.0 * b), -3.0 * x0, rtol=1e-14)
    other = jnp.asarray(rng.standard_normal(50))
    ortho = other - jnp.vdot(other, b) / jnp.vdot(b, b) * b
    np.testing.assert_allclose(ppe.warm_start(x0, b, ortho), 0.0, atol=1e-14)
    assert np.all(ppe.warm_start(x0, jnp.zeros(50), b) == 0.0)


def test_solve_derivative_is_implicit_and_ignores_the_warm_start(tank):
    """Forward and reverse derivatives of the solve go through custom_linear_solve (one
    more solve, no unrolled CG), and a warm start (here the exact solution, as the
    previous pressure nearly is) does not change them."""
    b = tank.rhs()
    w = jnp.asarray(np.random.default_rng(12).random(tank.nf))
    exact = jnp.asarray(np.linalg.solve(tank.matrix, np.asarray(b)))

    def f(scale, x0):
        p, _ = ppe.solve(tank.system, scale * b, x0, 1e-12, 2000)
        return jnp.sum(w * p)

    jaxpr = str(jax.make_jaxpr(jax.grad(f))(1.0, exact))
    assert "linear_solve" in jaxpr
    cold = float(jax.grad(f)(1.0, jnp.zeros_like(b)))
    warm = float(jax.grad(f)(1.0, exact))
    tangent = float(jax.jvp(lambda s: f(s, exact), (1.0,), (1.0,))[1])
    reference = float(jnp.sum(w * exact))  # d/dscale of w . M^-1 (scale b) at scale 1
    np.testing.assert_allclose([cold, warm, tangent], reference, rtol=1e-9)


def _coarse(prob, cell_d):
    """The tank's system with coarse cells of ``cell_d`` d (the tank's own grid)."""
    x = prob.x_rows
    shape = tuple(int(np.ceil(v / (cell_d * D))) + 1 for v in np.ptp(np.asarray(x), axis=0))
    lo = tuple(float(v) for v in np.min(np.asarray(x), axis=0))
    agg = ppe.aggregates(x, ~prob.surface, lo, cell_d * D, shape)
    return ppe.with_coarse(prob.system, agg, int(np.prod(shape))), agg, int(np.prod(shape))


def test_coarse_matrix_is_the_galerkin_product(tank):
    # Z^T M Z against the dense operator: Z the 0/1 aggregation of the interior rows
    system, agg, nc = _coarse(tank, 4)
    z = np.zeros((tank.nf, nc))
    inside = np.asarray(agg) < nc
    z[np.flatnonzero(inside), np.asarray(agg)[inside]] = 1.0
    galerkin = z.T @ tank.matrix @ z
    empty = np.diag(galerkin) == 0.0
    galerkin[empty, empty] = 1.0
    coarse = np.asarray(ppe.coarse_matrix(tank.system, agg, nc))
    np.testing.assert_allclose(coarse, galerkin, rtol=0, atol=1e-12 * np.max(np.abs(galerkin)))
    assert np.all(np.asarray(agg)[np.asarray(tank.surface)] == nc)  # Dirichlet rows: no cell
    # the preconditioner B = D^-1 + Z (Z^T M Z)^-1 Z^T, applied to unit vectors
    apply = ppe.preconditioner(system)
    b_mat = np.asarray(jax.vmap(apply)(jnp.eye(tank.nf, dtype=system.diag.dtype))).T
    nonempty = ~empty
    zc = z[:, nonempty]
    expected = np.diag(1.0 / tank.matrix.diagonal()) + zc @ np.linalg.solve(
        galerkin[np.ix_(nonempty, nonempty)], zc.T
    )
    np.testing.assert_allclose(b_mat, expected, rtol=0, atol=1e-9 * np.max(np.abs(expected)))


def test_coarse_preconditioner_same_solution_fewer_iterations(tank):
    b = tank.rhs()
    exact = np.linalg.solve(tank.matrix, np.asarray(b))
    system, _, _ = _coarse(tank, 2)
    x0 = jnp.zeros_like(b)
    iters = {}
    for name, sys_ in (("jacobi", tank.system), ("two-level", system)):
        x, (k, res) = ppe.solve(sys_, b, x0, 1e-10, 1000)
        err = np.linalg.norm(np.asarray(x) - exact) / np.linalg.norm(exact)
        assert float(res) <= 1e-10 and err <= 1e-7
        iters[name] = int(k)
    assert iters["two-level"] <= 0.75 * iters["jacobi"]


def test_failed_coarse_factor_falls_back_to_jacobi(tank):
    system, _, _ = _coarse(tank, 4)
    broken = dataclasses.replace(system, chol=system.chol.at[0, 0].set(jnp.nan))
    r = tank.rhs()
    np.testing.assert_allclose(ppe.preconditioner(broken)(r), r / tank.system.diag, rtol=1e-14)
    x, (k, res) = ppe.solve(broken, r, jnp.zeros_like(r), 1e-10, 1000)
    assert float(res) <= 1e-10 and np.all(np.isfinite(np.asarray(x)))


def _jittered(seed: int, amplitude: float):
    """The tank scene with its fluid moved by up to ``amplitude`` d: (scene, rng, x, pairs)."""
    scene = _scene(False)
    facts, nf = scene.facts, scene.facts.n_fluid
    rng = np.random.default_rng(seed)
    x = np.asarray(scene.particles.x).copy()
    x[:nf] += rng.uniform(-amplitude, amplitude, (nf, facts.dim)) * D
    x = jnp.asarray(x)
    nbrs = neighbors.neighbor_fn(facts).allocate(
        neighbors.union_positions(x, scene.boundary, facts)
    )
    return scene, rng, x, neighbors.fluid_pairs(x, nbrs, facts)


def _mobility(prob):
    """Random row mobilities k in [0.3, 1] and their pair values (ppe.pair_mobility)."""
    scene, _, _, pairs = _jittered(seed=0, amplitude=0.0)
    k = jnp.asarray(prob.rng.uniform(0.3, 1.0, prob.nf))
    fluid = pairs.j < prob.nf
    return scene, pairs, fluid, k, ppe.pair_mobility(k, fluid, pairs)


def test_pair_mobility_is_the_harmonic_mean_and_the_rows_own_at_walls(tank):
    _, pairs, fluid, k, kpair = _mobility(tank)
    kp, kk, j, fl = (np.asarray(a) for a in (kpair, k, pairs.j, fluid))
    rows, cols = np.nonzero(fl & np.asarray(pairs.valid))
    want = 2 * kk[rows] * kk[j[rows, cols]] / (kk[rows] + kk[j[rows, cols]])
    np.testing.assert_allclose(kp[rows, cols], want, rtol=1e-14)
    rows, cols = np.nonzero(~fl & np.asarray(pairs.valid))
    assert rows.size > 0
    np.testing.assert_allclose(kp[rows, cols], kk[rows], rtol=1e-14)


def test_consistent_form_holds_the_body_force_pressure_exactly():
    """For P with grad P = rho f (f uniform) the consistent rows' pair sums
    sum_j c_ij k_ij (P_i - P_j) equal -V_i times force_term, for any particle
    arrangement and any mobilities: the pressure the body force needs is an exact
    discrete solution (ppe.consistent_source)."""
    scene, rng, x, pairs = _jittered(seed=3, amplitude=0.2)
    nf = scene.facts.n_fluid
    vol = jnp.asarray(np.asarray(scene.particles.mass) / 1000.0 * rng.uniform(0.8, 1.2, x.shape[0]))
    fluid = pairs.j < nf
    kpair = ppe.pair_mobility(jnp.asarray(rng.uniform(0.3, 1.0, nf)), fluid, pairs)
    interior = jnp.asarray(rng.uniform(size=nf) > 0.2)  # some Dirichlet rows
    f = jnp.array([0.3, -9.81])
    p = 1000.0 * (x[:nf] @ f)  # grad P = rho f
    system = ppe.build_system(vol[:nf], vol, pairs, interior, fluid, 0.0, kpair=kpair)
    lhs = ppe.matvec(system, jnp.where(interior, p, 0.0)) - ppe.dirichlet_rhs(
        vol[:nf], vol, pairs, interior, fluid, p, kpair
    )  # sum over all fluid pairs of c_ij k_ij (P_i - P_j) on the interior rows
    term = ppe.force_term(vol, pairs, fluid, kpair, jnp.broadcast_to(f, (nf, 2)), 1000.0)
    rows = np.asarray(interior)
    scale = np.max(np.abs(np.asarray(lhs)[rows]))
    assert scale > 1.0  # a non-trivial sum
    np.testing.assert_allclose(
        np.asarray(lhs)[rows], -np.asarray(vol[:nf] * term)[rows], atol=1e-10 * scale
    )
    dense = np.asarray(_dense(system))  # and the operator stays symmetric
    np.testing.assert_allclose(dense, dense.T, atol=1e-12 * np.abs(dense).max())

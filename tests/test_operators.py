"""SPH operators of METHOD.md §3, §7 and §9 on lattices, 2D and 3D.

Two kinds of scene:

* a periodic box full of water (no wall, no free surface): every particle has a full
  support, so the lattice sums hold exactly. Fields that are not periodic (linear,
  quadratic) are only checked on the rows whose support does not wrap around the box.
* a free-standing block (no wall, not periodic) jittered by 0.1 d: the renormalised
  gradient must stay exact there, edges and corners included.

Neighbours come from a brute-force numpy query fed to ``neighbors.pair_geometry`` (the
jax-md list is checked against the same brute force in test_neighbors.py); the operators
are jitted so that each lattice compiles them once.
"""

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from scipy.spatial import cKDTree

from porisph_jax import config, kernels, neighbors, operators
from porisph_jax.scene import build_scene

D = 0.01
N_SIDE = {2: 18, 3: 8}  # 324 particles in 2D, 512 in 3D


def lattice_moment(dim: int, h_over_d: float = 1.2) -> float:
    """sum_k d^D (x_k)_0^2 |dW/dr| / r over the lattice: the diagonal of L_i (numpy).

    L_i = sum_j V_j (x_j - x_i) (x) grad W_ij = sum_k d^D x_k x_k |W'| / |x_k| for a full
    lattice support; isotropic, 0.9908 in 2D and 0.9817 in 3D for hk = 1.2 d.
    """
    k = np.arange(-3, 4)
    pts = np.stack(np.meshgrid(*([k] * dim), indexing="ij"), -1).reshape(-1, dim)
    pts = pts.astype(float)
    r = np.linalg.norm(pts, axis=1)
    pts, r = pts[r > 0], r[r > 0]
    q = r / h_over_d
    sig = kernels.sigma(dim, h_over_d)
    dwdr = sig / h_over_d * np.where(q < 1, -3 * q + 2.25 * q**2, -0.75 * np.maximum(2 - q, 0) ** 2)
    return float(np.sum(pts[:, 0] ** 2 * -dwdr / r))


def _raw(dim, periodic, n):
    lo, hi = [0.0] * dim, [n * D] * dim
    raw = {
        "scene": {"name": "ops", "dim": dim, "dx": D},
        "numerics": {"free_surface": False, "periodic": periodic},
        "fluid": [{"shape": "box", "min": lo, "max": hi}],
    }
    if periodic:
        raw["domain"] = {"min": lo, "max": hi}
    return raw


def neighbour_indices(x, facts):
    """(N, K) indices of the neighbours within 2 hk (brute force, numpy), padded with N.

    The jax-md list of ``neighbors.neighbor_fn`` is checked against the same brute force
    in test_neighbors.py; here it is skipped to keep the file fast.
    """
    boxsize = np.asarray(facts.box) if facts.periodic else None
    origin = np.asarray(facts.origin)
    pts = np.mod(x - origin, boxsize) if facts.periodic else x
    tree = cKDTree(pts, boxsize=boxsize)
    lists = tree.query_ball_point(pts, kernels.SUPPORT * facts.h)
    n, k = len(x), max(len(row) for row in lists)
    idx = np.full((n, k), n)
    for i, row in enumerate(lists):
        idx[i, : len(row)] = row
    return jnp.asarray(idx)


_pair_geometry = jax.jit(neighbors.pair_geometry, static_argnums=3)
divergence = jax.jit(operators.divergence)
laplacian = jax.jit(operators.laplacian)
viscous = jax.jit(operators.viscous)
gradient_symmetric = jax.jit(operators.gradient_symmetric)
gradient_renormalised = jax.jit(operators.gradient_renormalised)
gradient_difference = jax.jit(operators.gradient_difference)
correction_matrix = jax.jit(operators.correction_matrix)
shepard = jax.jit(operators.shepard)
kernel_sum = jax.jit(operators.kernel_sum, static_argnums=3)
strain_rate_sq = jax.jit(operators.strain_rate_sq)


class Lattice:
    """A scene with its neighbour pairs and volumes (all fluid, no walls)."""

    def __init__(self, dim, periodic, n, jitter=0.0, seed=0):
        scene = build_scene(config.parse_config(_raw(dim, periodic, n)))
        # the thesis' hk = 1.2 d in 3D too (the references below are its lattice sums)
        self.facts = facts = dataclasses.replace(scene.facts, h_over_d=1.2)
        assert facts.n_wall == 0 and facts.n_fluid == n**dim
        x = self.x0 = np.asarray(scene.particles.x)
        if jitter:
            x = x + np.random.default_rng(seed).uniform(-jitter, jitter, x.shape) * D
        self.x = jnp.asarray(x)
        self.pairs = _pair_geometry(self.x, neighbour_indices(x, facts), self.x, facts)
        self.vol = scene.particles.mass / 1000.0  # V = m / rho_hat, eps = 1
        # rows whose support does not leave the box (or wrap around it)
        margin = kernels.SUPPORT * facts.h + 1e-9
        lo = np.asarray(facts.origin) if periodic else self.x0.min(0) - 0.5 * D
        hi = lo + (np.asarray(facts.box) if periodic else n * D)
        self.inner = np.all((self.x0 - lo > margin) & (hi - self.x0 > margin), axis=1)
        assert self.inner.sum() > 0


_CACHE = {}


def lattice(dim, periodic=True):
    """The periodic lattice, or (periodic=False) a free-standing block jittered by 0.1 d."""
    key = (dim, periodic)
    if key not in _CACHE:
        n = N_SIDE[dim] if periodic else {2: 10, 3: 6}[dim]
        _CACHE[key] = Lattice(dim, periodic, n, jitter=0.0 if periodic else 0.1)
    return _CACHE[key]


def test_lattice_moment_reference_values():
    # the factors quoted in the docstrings (2D: 0.9908)
    assert abs(lattice_moment(2) - 0.9908) < 1e-4
    assert abs(lattice_moment(3) - 0.9817) < 1e-4


@pytest.mark.parametrize("dim", [2, 3])
def test_correction_matrix_is_lattice_moment_times_identity(dim):
    lat = lattice(dim)
    lmat = np.asarray(correction_matrix(lat.vol, lat.pairs))
    expected = lattice_moment(dim) * np.eye(dim)
    np.testing.assert_allclose(lmat, np.broadcast_to(expected, lmat.shape), atol=1e-12)
    np.testing.assert_allclose(lmat, np.broadcast_to(np.eye(dim), lmat.shape), atol=0.02)


@pytest.mark.parametrize("dim", [2, 3])
def test_divergence_of_linear_field_is_trace(dim):
    # u = G x: <div u>_i = G : L_i = tr(G) * lattice moment on a full support
    lat = lattice(dim)
    g = np.random.default_rng(dim).standard_normal((dim, dim))
    u = lat.x @ jnp.asarray(g).T + 0.3
    div = np.asarray(divergence(u, u, lat.vol, lat.pairs))[lat.inner]
    np.testing.assert_allclose(div, np.trace(g) * lattice_moment(dim), rtol=1e-10)
    assert np.max(np.abs(div / np.trace(g) - 1.0)) <= 0.02  # relative error <= 1-2 %
    if dim == 2:
        assert np.max(np.abs(div / np.trace(g) - 1.0)) <= 0.01


@pytest.mark.parametrize("dim", [2, 3])
def test_divergence_of_constant_field_is_zero_everywhere(dim):
    lat = lattice(dim)
    u = jnp.broadcast_to(jnp.arange(1.0, dim + 1.0), lat.x.shape)
    div = divergence(u, u, lat.vol, lat.pairs)
    assert float(jnp.max(jnp.abs(div))) < 1e-10


@pytest.mark.parametrize("dim", [2, 3])
def test_laplacian_of_quadratic_field(dim):
    # P = |x|^2: lap P = 2 D (4 in 2D, 6 in 3D), to the lattice-sum accuracy (~1-2 %)
    lat = lattice(dim)
    p = jnp.sum((lat.x - 0.037) ** 2, axis=1)
    lap = np.asarray(laplacian(p, p, lat.vol, lat.pairs))[lat.inner]
    np.testing.assert_allclose(lap, 2.0 * dim, rtol=0.03)
    assert np.ptp(lap) < 1e-9  # the same value on every row (lattice invariance)


@pytest.mark.parametrize("dim", [2, 3])
def test_laplacian_of_linear_field_is_zero(dim):
    lat = lattice(dim)
    p = lat.x @ jnp.arange(1.0, dim + 1.0)
    lap = np.asarray(laplacian(p, p, lat.vol, lat.pairs))[lat.inner]
    assert np.max(np.abs(lap)) < 1e-9


@pytest.mark.parametrize("dim", [2, 3])
def test_viscous_term_of_quadratic_velocity(dim):
    # <nuE lap u> with nu_pair = 2 nu is nu lap u; u_k = c_k |x|^2 -> lap u_k = 2 D c_k
    lat = lattice(dim)
    nu = 1e-3
    c = jnp.arange(1.0, dim + 1.0)
    u = jnp.sum(lat.x**2, axis=1)[:, None] * c
    nu_pair = jnp.full(lat.pairs.w.shape, 2.0 * nu)
    visc = np.asarray(viscous(u, u, nu_pair, lat.vol, lat.pairs))[lat.inner]
    lap_p = np.asarray(laplacian(u[:, 0], u[:, 0], lat.vol, lat.pairs))[lat.inner]
    # the viscous term has the opposite sign convention of F (U_i - U_j) but the same F
    np.testing.assert_allclose(visc, nu * lap_p[:, None] * np.asarray(c), rtol=1e-10)
    np.testing.assert_allclose(
        visc, np.broadcast_to(nu * 2.0 * dim * np.asarray(c), visc.shape), rtol=0.03
    )


@pytest.mark.parametrize("dim", [2, 3])
def test_symmetric_gradient_of_linear_field(dim):
    # sum_j V_j (P_j + P_i) grad W_ij = L^T c + 2 P_i sum_j V_j grad W_ij = moment * c
    lat = lattice(dim)
    c = np.random.default_rng(10 + dim).standard_normal(dim)
    p = lat.x @ jnp.asarray(c) + 2.0
    grad = np.asarray(gradient_symmetric(p, p, lat.vol, lat.pairs))[lat.inner]
    np.testing.assert_allclose(
        grad, np.broadcast_to(lattice_moment(dim) * c, grad.shape), rtol=1e-9, atol=1e-9
    )
    np.testing.assert_allclose(grad, np.broadcast_to(c, grad.shape), rtol=0.02, atol=1e-12)


@pytest.mark.parametrize("dim", [2, 3])
def test_symmetric_gradient_of_constant_is_zero_with_full_support(dim):
    lat = lattice(dim)
    p = jnp.full((lat.facts.n_fluid,), 3.0e3)
    grad = gradient_symmetric(p, p, lat.vol, lat.pairs)
    assert float(jnp.max(jnp.abs(grad))) < 1e-9


@pytest.mark.parametrize("dim", [2, 3])
@pytest.mark.parametrize("periodic", [True, False])
def test_renormalised_gradient_exact_for_linear_fields(dim, periodic):
    # periodic lattice (inner rows), and a free-standing block jittered by 0.1 d, whose
    # edges and corners have a truncated support
    lat = lattice(dim, periodic=periodic)
    c = np.random.default_rng(20 + dim).standard_normal(dim)
    phi = lat.x @ jnp.asarray(c) - 5.0
    rows = lat.inner if periodic else slice(None)  # phi is not periodic
    grad = np.asarray(gradient_renormalised(phi, phi, lat.vol, lat.pairs))[rows]
    np.testing.assert_allclose(grad, np.broadcast_to(c, grad.shape), rtol=0, atol=1e-10)
    if not periodic:  # the un-renormalised sum is far from exact at the free edges
        raw = np.asarray(gradient_symmetric(phi, phi, lat.vol, lat.pairs))
        assert np.max(np.abs(raw - c)) > 0.1


@pytest.mark.parametrize("dim", [2, 3])
def test_shepard_of_constant_is_exact(dim):
    lat = lattice(dim, periodic=False)
    n = lat.facts.n_fluid
    val = shepard(jnp.full((n,), 7.25), lat.vol, lat.pairs)
    np.testing.assert_allclose(val, 7.25, rtol=1e-13)
    vec = shepard(jnp.broadcast_to(jnp.arange(1.0, dim + 1.0), (n, dim)), lat.vol, lat.pairs)
    np.testing.assert_allclose(
        vec, np.broadcast_to(np.arange(1.0, dim + 1.0), (n, dim)), rtol=1e-13
    )


def test_shepard_with_no_neighbour_is_zero():
    lat = lattice(2, periodic=False)
    empty = dataclasses.replace(
        lat.pairs, valid=jnp.zeros_like(lat.pairs.valid), w=jnp.zeros_like(lat.pairs.w)
    )
    val = shepard(jnp.ones((lat.facts.n_fluid,)), lat.vol, empty)
    assert np.all(np.asarray(val) == 0.0)


@pytest.mark.parametrize("dim", [2, 3])
def test_kernel_sum_equals_lattice_sum(dim):
    lat = lattice(dim)
    ksum = kernel_sum(lat.vol, lat.vol, lat.pairs, lat.facts)
    np.testing.assert_allclose(ksum, kernels.lattice_sum(dim), rtol=1e-12)
    assert abs(kernels.lattice_sum(2) - 0.99976) < 1e-5
    assert abs(kernels.lattice_sum(3) - 1.00081) < 1e-5


@pytest.mark.parametrize("dim", [2, 3])
def test_strain_rate_of_rigid_translation_is_zero(dim):
    lat = lattice(dim, periodic=False)
    u = jnp.broadcast_to(jnp.linspace(-1.0, 2.0, dim), lat.x.shape)
    s2 = strain_rate_sq(u, u, lat.vol, lat.pairs)
    assert float(jnp.max(jnp.abs(s2))) < 1e-20


@pytest.mark.parametrize("dim", [2, 3])
def test_strain_rate_of_shear_flow(dim):
    # u_x = gamma z: S^2 = -1/2 gamma^2 sum_j V_j z_ij^2 F_ij, and with F_ij ~ W'/r
    # the sum is -moment on a full lattice support, so S^2 = gamma^2 moment / 2
    lat = lattice(dim)
    gamma = 3.0
    u = jnp.zeros_like(lat.x).at[:, 0].set(gamma * lat.x[:, -1])
    s2 = np.asarray(strain_rate_sq(u, u, lat.vol, lat.pairs))[lat.inner]
    assert np.all(s2 > 0.0)
    # (eta^2 = 1e-4 hk^2 in F changes it by < 2e-4)
    np.testing.assert_allclose(s2, 0.5 * gamma**2 * lattice_moment(dim), rtol=1e-3)


@pytest.mark.parametrize("dim", [2, 3])
def test_correction_matrix_inside_and_at_a_face_of_a_free_block(dim):
    # jittered free block: inside L ~ I (within the jitter); at a face the support is
    # cut in half, so the normal-normal component drops to about one half and is the
    # smallest (the tangential ones keep the in-plane layer: ~0.8)
    lat = lattice(dim, periodic=False)
    lmat = np.asarray(correction_matrix(lat.vol, lat.pairs))
    inner = lmat[lat.inner]
    np.testing.assert_allclose(inner, np.broadcast_to(np.eye(dim), inner.shape), atol=0.1)
    x0 = lat.x0
    face = np.isclose(x0[:, 0], x0[:, 0].min()) & np.all(
        (x0[:, 1:] > x0[:, 1:].min() + 1.9 * D) & (x0[:, 1:] < x0[:, 1:].max() - 1.9 * D), axis=1
    )
    assert face.any()
    np.testing.assert_allclose(lmat[face, 0, 0], 0.5, atol=0.1)
    assert np.all(lmat[face, -1, -1] > lmat[face, 0, 0] + 0.15)


@pytest.mark.parametrize("dim", [2, 3])
def test_shifted_gradient_is_difference_form_plus_min_shift(dim):
    """gradient_shifted = sum V_j (P_j - P^_i) grad W_ij with P^_i = min(P_i, min_j P_j):
    on the jittered free block (where sum_j V_j grad W_ij is not zero) it is the
    difference form plus (P_i - P^_i) sum_j V_j grad W_ij, every pair weight P_j - P^_i is
    >= 0 (repulsive), and a constant pressure gives no force at all (the symmetric form
    gives 2 P sum_j V_j grad W_ij there)."""
    lat = lattice(dim, periodic=False)
    n = lat.facts.n_fluid
    p = jnp.asarray(np.random.default_rng(7 + dim).uniform(1e3, 2e3, n))
    got = np.asarray(jax.jit(operators.gradient_shifted)(p, p, lat.vol, lat.pairs))
    p_j = np.where(np.asarray(lat.pairs.valid), np.asarray(p)[np.asarray(lat.pairs.j)], np.inf)
    p_hat = np.minimum(np.asarray(p), p_j.min(axis=1))
    vol_j = np.asarray(lat.vol)[np.asarray(lat.pairs.j)]
    sum_gw = np.sum(vol_j[..., None] * np.asarray(lat.pairs.gw), axis=1)
    diff = np.asarray(gradient_difference(p, p, lat.vol, lat.pairs))
    np.testing.assert_allclose(got, diff + (np.asarray(p) - p_hat)[:, None] * sum_gw, atol=1e-8)
    assert np.all(np.where(np.asarray(lat.pairs.valid), p_j - p_hat[:, None], 0.0) >= 0.0)
    flat = jnp.full((n,), 3.0e3)
    assert (
        float(jnp.max(jnp.abs(operators.gradient_shifted(flat, flat, lat.vol, lat.pairs)))) < 1e-9
    )
    assert float(jnp.max(jnp.abs(gradient_symmetric(flat, flat, lat.vol, lat.pairs)))) > 1e3

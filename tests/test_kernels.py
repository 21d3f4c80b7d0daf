"""Kernel normalisation and gradient, 2D and 3D."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from porisph_jax import kernels


@pytest.mark.parametrize("dim", [2, 3])
def test_normalisation_integral_is_one(dim):
    # Integral of W over R^D by the radial quadrature 2 pi r dr (2D) / 4 pi r^2 dr (3D).
    h = 0.7
    r = np.linspace(0.0, 2.0 * h, 200001)
    shell = 2 * np.pi * r if dim == 2 else 4 * np.pi * r**2
    integral = np.trapezoid(np.asarray(kernels.w(jnp.asarray(r), h, dim)) * shell, r)
    assert abs(integral - 1.0) < 1e-8


@pytest.mark.parametrize("dim", [2, 3])
def test_compact_support_and_continuity(dim):
    h = 1.0
    r = jnp.array([1.0 - 1e-12, 1.0 + 1e-12, 2.0, 2.5])
    values = kernels.w(r, h, dim)
    assert abs(values[0] - values[1]) < 1e-9
    assert values[2] == 0.0 and values[3] == 0.0
    d = kernels.dw_dr(r, h, dim)
    assert abs(d[0] - d[1]) < 1e-9


@pytest.mark.parametrize("dim", [2, 3])
def test_gradient_matches_autodiff(dim):
    h = 0.5
    key = jax.random.PRNGKey(dim)
    rij = jax.random.uniform(key, (50, dim), minval=-0.6, maxval=0.6)
    r = jnp.linalg.norm(rij, axis=-1)
    analytic = kernels.grad_w(rij, r, h, dim)
    auto = jax.vmap(jax.grad(lambda v: kernels.w(jnp.linalg.norm(v), h, dim)))(rij)
    np.testing.assert_allclose(analytic, auto, rtol=1e-10, atol=1e-12)


def test_gradient_safe_at_zero():
    rij = jnp.zeros((1, 2))
    g = kernels.grad_w(rij, jnp.zeros(1), 1.0, 2)
    assert np.all(g == 0.0)
    jac = jax.jacfwd(lambda v: kernels.grad_w(v, jnp.linalg.norm(v, axis=-1), 1.0, 2))(rij)
    assert np.all(np.isfinite(jac))


def _brute_points(dim, reach=12, lift=0.0):
    """(K, D) the offsets k + lift e_z of a lattice far wider than any support here."""
    k = np.arange(-reach, reach + 1)
    pts = np.stack(np.meshgrid(*([k] * dim), indexing="ij"), -1).reshape(-1, dim) + 0.0
    pts[:, -1] += lift
    return pts


def _brute_lattice(dim, spacing, h, reach=12, lift=0.0):
    """|k + lift e_z| s over a lattice far wider than any support here (numpy)."""
    return np.linalg.norm(_brute_points(dim, reach, lift), axis=1) * spacing


@pytest.mark.parametrize("dim", [2, 3])
@pytest.mark.parametrize("h_over_d", [1.2, 1.3, 1.9])
def test_face_sum_is_twice_a_half_filled_lattice_at_its_face(dim, h_over_d):
    """kernels.face_sum against a brute-force lattice lifted by half a spacing, and half
    of it is what the layers below the face give (the level gauge's reference)."""
    r = _brute_lattice(dim, 1.0, h_over_d, lift=0.5)
    assert kernels.face_sum(dim, h_over_d) == pytest.approx(
        float(np.sum(kernels.w(r, h_over_d, dim))), rel=1e-12
    )
    pts = _brute_points(dim, lift=-0.5)
    below = pts[pts[:, -1] < 0]
    half = float(np.sum(kernels.w(np.linalg.norm(below, axis=1), h_over_d, dim)))
    assert half == pytest.approx(0.5 * kernels.face_sum(dim, h_over_d), rel=1e-12)


@pytest.mark.parametrize("dim", [2, 3])
@pytest.mark.parametrize("h_over_d", [1.2, 1.9, 2.5])
def test_lattice_sums_cover_a_wider_kernel(dim, h_over_d):
    """The lattice sum and moment of hk = h_over_d d (``scheme.h_over_d``) against a
    brute-force sum over a lattice wider than the support, at spacings d (open water)
    and d / 0.2^(1/D) (pore water of eps0 = 0.2)."""
    d = 0.01
    h = h_over_d * d
    r = _brute_lattice(dim, 1.0, h_over_d)
    brute = float(np.sum(kernels.w(r, h_over_d, dim)))
    assert kernels.lattice_sum(dim, h_over_d) == pytest.approx(brute, rel=1e-12)
    for s in (d, d / 0.2 ** (1.0 / dim)):
        r = _brute_lattice(dim, s, h)
        w_sum = np.sum(kernels.w(r, h, dim)) * s**dim
        q = r / h
        dwdr = (
            kernels.sigma(dim, h)
            / h
            * np.where(q < 1, -3 * q + 2.25 * q**2, -0.75 * np.maximum(2 - q, 0) ** 2)
        )
        moment = -np.sum(dwdr * r) * s**dim / dim
        got_w = kernels.lattice_sum_at(jnp.asarray(s), h, dim, d)
        got_c = kernels.lattice_moment_at(jnp.asarray(s), h, dim, d)
        np.testing.assert_allclose(got_w, w_sum, rtol=1e-12)
        np.testing.assert_allclose(got_c, moment, rtol=1e-12)

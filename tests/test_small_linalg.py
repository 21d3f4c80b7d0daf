"""The closed-form 2x2 / 3x3 forms against numpy's LAPACK routines."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from porisph_jax import small_linalg


def _matrices(dim, n=200, seed=0):
    """Near-identity matrices like L_i, random ones, and degenerate symmetric ones."""
    rng = np.random.default_rng(seed)
    near = np.eye(dim) + 0.3 * rng.standard_normal((n, dim, dim))
    wild = 3.0 * rng.standard_normal((n, dim, dim))
    q = np.linalg.qr(rng.standard_normal((n, dim, dim)))[0]
    repeated = np.ones((n, dim))
    repeated[:, 0] = rng.uniform(-2.0, 2.0, n)  # a double eigenvalue 1 (a triple at times)
    repeated[: n // 4] = 0.7  # exactly 0.7 I after rotation, up to round-off
    degenerate = np.einsum("nij,nj,nkj->nik", q, repeated, q)
    return np.concatenate([near, wild, degenerate, np.tile(np.eye(dim), (3, 1, 1))])


@pytest.mark.parametrize("dim", [2, 3])
def test_det_and_solve_match_numpy(dim):
    a = _matrices(dim)
    b = np.random.default_rng(1).standard_normal((len(a), dim, 4))
    assert np.allclose(small_linalg.det(jnp.asarray(a)), np.linalg.det(a), rtol=1e-10, atol=1e-12)
    x = small_linalg.solve(jnp.asarray(a), jnp.asarray(b))
    assert np.allclose(np.einsum("rij,rjm->rim", a, x), b, rtol=1e-8, atol=1e-8)
    x1 = small_linalg.solve(jnp.asarray(a), jnp.asarray(b[..., 0]))
    assert np.allclose(x1, np.asarray(x)[..., 0], rtol=1e-12, atol=1e-12)


@pytest.mark.parametrize("dim", [2, 3])
def test_smallest_eigenvalue_matches_numpy(dim):
    a = _matrices(dim)
    sym = 0.5 * (a + np.swapaxes(a, -1, -2))
    lam = small_linalg.smallest_symmetric_eigenvalue(jnp.asarray(sym))
    ref = np.linalg.eigvalsh(sym)[:, 0]
    scale = np.maximum(np.abs(np.linalg.eigvalsh(sym)).max(axis=1), 1.0)
    assert np.all(np.isfinite(lam))
    assert np.max(np.abs(lam - ref) / scale) < 1e-7


@pytest.mark.parametrize("dim", [2, 3])
def test_float32_accuracy_at_the_detection_thresholds(dim):
    """float32: the eigenvalue within 1e-5 near L ~ I (thresholds 0.20 and 0.75)."""
    sym = _matrices(dim, seed=3)[:200]
    sym = 0.5 * (sym + np.swapaxes(sym, -1, -2))
    lam = small_linalg.smallest_symmetric_eigenvalue(jnp.asarray(sym, jnp.float32))
    assert lam.dtype == jnp.float32
    assert np.max(np.abs(np.asarray(lam, np.float64) - np.linalg.eigvalsh(sym)[:, 0])) < 1e-5


def test_solve_gradient_matches_the_inverse():
    """d(A^-1 b)/db = A^-1 and d/dA = -A^-1 (A^-1 b)^T, as for any linear solve."""
    a = jnp.asarray(_matrices(3, n=5)[:5])
    b = jnp.asarray(np.random.default_rng(2).standard_normal((5, 3)))
    jac_b = jax.jacobian(lambda v: small_linalg.solve(a, v))(b)
    inv = np.linalg.inv(np.asarray(a))
    assert np.allclose(np.einsum("rirj->rij", jac_b), inv, rtol=1e-9, atol=1e-12)
    grad_a = jax.grad(lambda m: jnp.sum(small_linalg.solve(m, b)))(a)
    x = np.linalg.solve(np.asarray(a), np.asarray(b)[..., None])[..., 0]
    ref = -np.einsum("rji,rj,rk->rik", inv, np.ones((5, 3)), x)
    assert np.allclose(grad_a, ref, rtol=1e-8, atol=1e-10)


def test_other_sizes_are_refused():
    with pytest.raises(ValueError, match="2x2 or 3x3"):
        small_linalg.det(jnp.eye(4)[None])
    with pytest.raises(ValueError, match="2x2 or 3x3"):
        small_linalg.smallest_symmetric_eigenvalue(jnp.eye(4)[None])


def test_solve_where_leaves_the_guarded_rows_and_their_gradient_finite():
    """Singular rows (ok False) return b exactly, with finite gradients everywhere."""
    a = jnp.asarray(np.stack([np.eye(2) * 2.0, np.zeros((2, 2)), [[1.0, 2.0], [2.0, 4.0]]]))
    b = jnp.asarray([[1.0, 2.0], [3.0, 4.0], [5.0, 6.0]])
    ok = jnp.asarray([True, False, False])
    x = small_linalg.solve_where(ok, a, b)
    np.testing.assert_array_equal(x, [[0.5, 1.0], [3.0, 4.0], [5.0, 6.0]])
    grads = jax.grad(lambda m, v: jnp.sum(small_linalg.solve_where(ok, m, v)), (0, 1))(a, b)
    assert all(np.all(np.isfinite(g)) for g in grads)
    np.testing.assert_array_equal(grads[1], [[0.5, 0.5], [1.0, 1.0], [1.0, 1.0]])

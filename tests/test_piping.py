"""Piping diagnostics (``piping``, METHOD.md §9): the critical gradient of the thesis,
the safety factor and upward component on numpy and jax arrays, and the exit-zone
summary on a hand-made field."""

import json

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from porisph_jax import piping
from porisph_jax.geometry import Box, Polygon


def test_critical_gradient_of_the_thesis_mound():
    """Gs = 2.63, eps0 = 0.498: e = 0.992, i_c = 1.63 / 1.992 = 0.818 (thesis: 0.82)."""
    assert piping.void_ratio(0.498) == pytest.approx(0.498 / 0.502, rel=1e-15)
    i_c = piping.critical_gradient(2.63, 0.498)
    assert i_c == pytest.approx(1.63 / (1.0 + 0.498 / 0.502), rel=1e-15)
    assert i_c == pytest.approx(0.82, abs=0.005)


@pytest.mark.parametrize("lib", [np, jnp])
def test_safety_factor_and_upward_component(lib):
    i = lib.asarray([[3.0, -4.0], [0.0, 0.0], [0.0, 0.5]])
    np.testing.assert_allclose(piping.gradient_magnitude(i), [5.0, 0.0, 0.5])
    np.testing.assert_allclose(piping.upward_component(i), [4.0, 0.0, -0.5])  # -i_z
    f = piping.safety_factor(i, 0.8)
    assert isinstance(f, jax.Array) == (lib is jnp)
    np.testing.assert_allclose(f, [0.16, np.inf, 1.6])


def test_safety_factor_traces_and_differentiates_at_zero():
    """Under jit, and with a finite gradient where |i| = 0 (where on input and output)."""
    f = jax.jit(lambda i: piping.safety_factor(i, 0.8))
    np.testing.assert_allclose(f(jnp.array([[0.0, 0.4]])), [2.0])
    capped = lambda i: jnp.sum(jnp.minimum(piping.safety_factor(i, 0.8), 10.0))  # noqa: E731
    assert np.all(np.isfinite(jax.grad(capped)(jnp.array([[0.0, 0.0], [0.3, 0.4]]))))


def _field():
    """A 4 x 3 lattice of points, i = (0.1 x, -z) so that |i| grows upwards."""
    xx, zz = np.meshgrid([0.0, 1.0, 2.0, 3.0], [0.0, 0.5, 1.0])
    p = np.stack([xx.ravel(), zz.ravel()], axis=1)
    i = np.stack([0.1 * p[:, 0], -p[:, 1]], axis=1)
    return p, i


def test_exit_zone_summary_on_a_hand_made_field():
    p, i = _field()
    zone = Box((0.5, 0.5), (2.5, 1.0))  # closed: the points (1, 0.5), (2, 0.5), (1, 1), (2, 1)
    s = piping.exit_zone_summary(p, i, zone, i_c=0.9)
    mags = np.hypot([0.1, 0.2, 0.1, 0.2], [0.5, 0.5, 1.0, 1.0])
    assert s.n_points == 4
    assert s.mean_abs == pytest.approx(mags.mean(), rel=1e-14)
    assert s.max_abs == pytest.approx(np.hypot(0.2, 1.0), rel=1e-14)
    assert s.argmax == (2.0, 1.0)
    assert s.mean_upward == pytest.approx(0.75) and s.max_upward == pytest.approx(1.0)
    assert s.exceed == ((1.0, 1.0), (2.0, 1.0)) and s.piping
    assert s.min_safety_factor == pytest.approx(0.9 / np.hypot(0.2, 1.0))
    verdict = json.loads(json.dumps(s.verdict(), allow_nan=False))
    assert verdict["piping"] is True and verdict["n_exceed"] == 2
    assert verdict["exceed"] == [[1.0, 1.0], [2.0, 1.0]]


def test_exit_zone_summary_polygon_zone_safe_and_jax_input():
    p, i = _field()
    tri = Polygon(((-0.1, -0.1), (4.0, -0.1), (-0.1, 0.6)))  # the bottom row and (0, 0.5)
    s = piping.exit_zone_summary(jnp.asarray(p), jnp.asarray(i), tri, i_c=0.82)
    assert s.n_points == 5 and not s.piping and s.exceed == ()
    assert json.dumps(s.verdict(), allow_nan=False)


def test_exit_zone_summary_rejects_an_empty_zone_and_bad_shapes():
    p, i = _field()
    with pytest.raises(ValueError, match="zone"):
        piping.exit_zone_summary(p, i, Box((10.0, 10.0), (11.0, 11.0)), 0.8)
    with pytest.raises(ValueError, match="shape"):
        piping.exit_zone_summary(p, i[:3], Box((0.0, 0.0), (1.0, 1.0)), 0.8)


def test_exit_zone_summary_in_3d_is_the_2d_one_across_y_with_the_3d_norm():
    """The 2D field laid on three planes y = 0, 0.5, 1 (a box across them): the same
    mean and max |i| and upward parts as 2D, three times the points, the argmax in
    (x, y, z); a y-component i_y = 0.3 on the planes enters |i| as the 3D norm."""
    p2, i2 = _field()
    ys = (0.0, 0.5, 1.0)
    p3 = np.concatenate([np.insert(p2, 1, y, axis=1) for y in ys])
    i3 = np.concatenate([np.insert(i2, 1, 0.0, axis=1) for _ in ys])
    flat = piping.exit_zone_summary(p2, i2, Box((0.5, 0.5), (2.5, 1.0)), i_c=0.9)
    zone = Box((0.5, 0.0, 0.5), (2.5, 1.0, 1.0))
    deep = piping.exit_zone_summary(p3, i3, zone, i_c=0.9)
    assert deep.n_points == 3 * flat.n_points
    for key in ("mean_abs", "max_abs", "mean_upward", "max_upward", "min_safety_factor"):
        assert getattr(deep, key) == pytest.approx(getattr(flat, key), rel=1e-14), key
    assert deep.argmax == (2.0, 0.0, 1.0) and len(deep.exceed) == 3 * len(flat.exceed)
    i3[:, 1] = 0.3
    tilted = piping.exit_zone_summary(p3, i3, zone, i_c=0.9)
    mags = np.sqrt(np.hypot([0.1, 0.2, 0.1, 0.2], [0.5, 0.5, 1.0, 1.0]) ** 2 + 0.3**2)
    assert tilted.mean_abs == pytest.approx(mags.mean(), rel=1e-14)
    assert tilted.mean_upward == pytest.approx(flat.mean_upward, rel=1e-14)

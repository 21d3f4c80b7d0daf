"""xla_options: the solver's jit turns the CPU's YNN fusions off, safely."""

from functools import partial

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from porisph_jax import xla_options


def outer_sum(x, w):
    """sum_j w_ij x_ij (x) x_ij, (N, D, D): the shape of the correction matrix's sum."""
    return jnp.sum(w[..., None, None] * x[..., :, None] * x[..., None, :], axis=1)


@pytest.fixture
def fresh_options(monkeypatch):
    """compiler_options() recomputed under the test's environment, and again after."""
    xla_options.compiler_options.cache_clear()
    yield monkeypatch
    monkeypatch.undo()
    xla_options.compiler_options.cache_clear()


def test_the_cpu_gets_no_ynn_fusion_and_the_same_numbers():
    opts = xla_options.compiler_options()
    if jax.default_backend() != "cpu" or not opts:
        pytest.skip("not the CPU, or a jaxlib without the option")
    assert opts == xla_options.NO_YNN
    rng = np.random.default_rng(0)
    x, w = jnp.asarray(rng.normal(size=(300, 31, 2))), jnp.asarray(rng.random((300, 31)))
    ours = xla_options.jit(outer_sum)
    assert "__ynn_fusion" not in ours.lower(x, w).compile().as_text()
    np.testing.assert_allclose(ours(x, w), jax.jit(outer_sum)(x, w), rtol=1e-12, atol=1e-12)


def test_static_arguments_pass_through_as_with_jax_jit():
    @partial(xla_options.jit, static_argnames="k")
    def power(x, k):
        return x**k

    assert float(power(jnp.asarray(2.0), k=3)) == 8.0
    assert power.__name__ == "power"


def test_the_environment_keeps_xla_default(fresh_options):
    fresh_options.setenv("PORISPH_XLA_YNN", "1")
    assert xla_options.compiler_options() == {}
    assert xla_options.ynn_fusions()


def test_an_option_the_jaxlib_does_not_know_falls_back_to_the_default(fresh_options):
    fresh_options.delenv("PORISPH_XLA_YNN", raising=False)
    fresh_options.setattr(xla_options, "NO_YNN", {"xla_no_such_option_anywhere": ""})
    assert xla_options.compiler_options() == {}  # the trial compile failed, no crash
    assert float(xla_options.jit(jnp.negative)(1.0)) == -1.0


def test_a_call_inside_another_trace_runs_nested():
    inner = xla_options.jit(outer_sum)
    x, w = jnp.ones((4, 3, 2)), jnp.ones((4, 3))
    outer = xla_options.jit(lambda x, w: 2.0 * inner(x, w))  # options on the outer only
    np.testing.assert_allclose(outer(x, w), 2.0 * outer_sum(x, w))
    grad = jax.grad(lambda s: jnp.sum(inner(s * x, w)))(1.0)
    np.testing.assert_allclose(grad, 2 * 48.0)  # d(48 s^2)/ds

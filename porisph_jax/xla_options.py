"""XLA compiler options of the solver's compiled functions: CPU without YNN fusions.

jaxlib 0.10's CPU compiler hands reductions and elementwise fusions to the YNNPACK
library (``__ynn_fusion`` in the compiled HLO). For the SPH sums over the neighbour
axis, e.g. the (N, K, D, D) outer products summed over K of the correction matrix
(``operators.correction_matrix``), those fusions run many times slower than XLA's own
loops on the 2-core CPU (docs/performance.md): a step
of the 2D dam break, 6,368 particles in float32, takes 114 ms with them and 54 ms
without (1.7-2.2x over six scenes). So every function the solver compiles passes
``xla_cpu_experimental_ynn_fusion_type = ""`` (an explicitly empty list of YNN fusion
types) when the default backend is the CPU:

- ``compiler_options()`` returns it only if the installed jaxlib accepts it (one trial
  compile; an unknown option is an error, caught, never a crash), else {};
- ``jit`` is ``jax.jit`` with those options, resolved at the first call (importing the
  package starts no backend);
- ``PORISPH_XLA_YNN=1`` in the environment keeps XLA's default (for comparisons).

The option changes how XLA runs the sums, not what it computes: results agree to
round-off (summation order).
"""

from __future__ import annotations

import functools
import os

import jax
import jax.numpy as jnp

NO_YNN = {"xla_cpu_experimental_ynn_fusion_type": ""}


@functools.cache
def compiler_options() -> dict:
    """The options every solver jit passes (module docstring): NO_YNN or {}."""
    if os.environ.get("PORISPH_XLA_YNN") == "1" or jax.default_backend() != "cpu":
        return {}
    try:
        jax.jit(jnp.negative, compiler_options=NO_YNN).lower(1.0).compile()
    except Exception:  # an older or newer jaxlib without the option: XLA's default
        return {}
    return dict(NO_YNN)


class _Jit:
    """``jax.jit(fun, compiler_options=compiler_options(), **kwargs)``, built lazily.

    Compiler options are refused on a jit nested in another one's trace, where the
    outer function's options apply anyway: a call with traced arguments goes to a plain
    ``jax.jit`` of the same function.
    """

    def __init__(self, fun, kwargs):
        functools.update_wrapper(self, fun)
        self._fun, self._kwargs, self._top, self._nested = fun, kwargs, None, None

    def _get(self):
        if self._top is None:
            opts = compiler_options() or None
            self._top = jax.jit(self._fun, compiler_options=opts, **self._kwargs)
        return self._top

    def __call__(self, *args, **kwargs):
        leaves = jax.tree_util.tree_leaves((args, kwargs))
        if any(isinstance(leaf, jax.core.Tracer) for leaf in leaves):
            if self._nested is None:
                self._nested = jax.jit(self._fun, **self._kwargs)
            return self._nested(*args, **kwargs)
        return self._get()(*args, **kwargs)

    def lower(self, *args, **kwargs):
        return self._get().lower(*args, **kwargs)


def jit(fun=None, /, **kwargs):
    """``jax.jit`` with the solver's compiler options; usable as ``@jit`` or
    ``@partial(jit, static_argnames=...)`` like ``jax.jit``."""
    if fun is None:
        return functools.partial(jit, **kwargs)
    return _Jit(fun, kwargs)


def ynn_fusions() -> bool:
    """Whether compiled code keeps the YNN fusions (recorded with every benchmark)."""
    return not compiler_options()

"""Closed-form 2x2 / 3x3 linear algebra against LAPACK: step time of the solver's chunk.

    python benchmarks/closed_forms.py [--cases hydrostatic:0.01:float64 ...] [--steps 10]
        [--repeats 3] [--json benchmarks/results/closed_forms.json]

``porisph_jax.small_linalg`` computes the per-row determinants, solves and smallest
eigenvalues of the correction matrices L_i in closed form. For each case:d:dtype, one
chunk is compiled with them and once with ``jnp.linalg``'s ``det``, ``solve`` and
``eigvalsh`` swapped in (LAPACK's batched routines), both
with ``xla_options``' compiler options, and timed alternately (``ab_chunk``). The end
differences show that the two agree to round-off.
"""

from __future__ import annotations

import contextlib
from unittest import mock

import jax.numpy as jnp
from ab_chunk import main

from porisph_jax import small_linalg, xla_options


def _lapack_solve(a, b):
    if b.ndim == a.ndim - 1:
        return jnp.linalg.solve(a, b[..., None])[..., 0]
    return jnp.linalg.solve(a, b)


@contextlib.contextmanager
def lapack():
    """``small_linalg`` with jnp.linalg's routines in place of its closed forms."""
    with (
        mock.patch.object(small_linalg, "det", jnp.linalg.det),
        mock.patch.object(small_linalg, "solve", _lapack_solve),
        mock.patch.object(
            small_linalg, "smallest_symmetric_eigenvalue", lambda s: jnp.linalg.eigvalsh(s)[..., 0]
        ),
    ):
        yield


DEFAULT = [
    "hydrostatic:0.01:float64",
    "hydrostatic:0.01:float32",
    "dam_break:0.02:float32",
    "porous_column:0.01:float64",
    "hydrostatic_3d:0.02:float32",
]
OPTIONS = xla_options.compiler_options() or None
VARIANTS = {"lapack": (OPTIONS, lapack), "closed_form": (OPTIONS, None)}

if __name__ == "__main__":
    main(VARIANTS, DEFAULT, "benchmarks/results/closed_forms.json")

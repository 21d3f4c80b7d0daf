"""Test-suite settings: float64 where accuracy is checked (STYLE.md habit 8)."""

import jax

jax.config.update("jax_enable_x64", True)

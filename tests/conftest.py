"""Test-suite settings.

- float64 where accuracy is checked (STYLE.md habit 8).
- A compilation cache private to the test session (a fresh temporary folder, removed
  at exit): the solver builds a new closure for every run (``simulate.run``,
  ``calibrate.calibrate``, ``differentiable.Model``), so two tests that run the same
  scene with the same chunk length compile the same program; the cache compiles it
  once. Only programs that take over half a second to compile are stored, and nothing
  outlives the session, so every session starts cold.
"""

import atexit
import shutil
import tempfile

import jax

jax.config.update("jax_enable_x64", True)

_CACHE = tempfile.mkdtemp(prefix="porisph-test-jax-cache-")
atexit.register(shutil.rmtree, _CACHE, ignore_errors=True)
jax.config.update("jax_compilation_cache_dir", _CACHE)
jax.config.update("jax_persistent_cache_min_compile_time_secs", 0.5)
jax.config.update("jax_persistent_cache_min_entry_size_bytes", 0)

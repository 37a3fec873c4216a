"""Test-wide settings: CPU only, fast-compile XLA flags, a persistent compile cache so repeated
jit programs are cheap."""

import os

os.environ.setdefault("JAX_PLATFORMS", "cpu")
# The suite compiles many MJX programs and runs each for a few steps: LLVM's optimization level 0
# compiles them ~1/3 faster (measured: 260 -> 190 s for two env-step tests, cold cache). Only
# when the caller set no XLA flags of their own; subprocesses inherit it.
os.environ.setdefault("XLA_FLAGS", "--xla_backend_optimization_level=0")
os.environ.setdefault(
    "JAX_COMPILATION_CACHE_DIR", os.path.join(os.path.dirname(__file__), "..", ".jax_cache")
)

import jax  # noqa: E402

jax.config.update("jax_compilation_cache_dir", os.environ["JAX_COMPILATION_CACHE_DIR"])
jax.config.update("jax_persistent_cache_min_compile_time_secs", 0.5)
jax.config.update("jax_persistent_cache_min_entry_size_bytes", 0)

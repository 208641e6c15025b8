"""Shared, compiled-once fixtures: the env and its jitted reset/step are the expensive parts of the suite."""

import os

import jax
import pytest

import mjx_gait  # noqa: F401  (before any computation: sizes XLA:CPU's thread pool, see its __init__)

# Reuse XLA executables across test files, notebooks and CI runs (mjx.step compiles in ~30 s on CPU).
jax.config.update("jax_compilation_cache_dir", os.environ.get("JAX_COMPILATION_CACHE_DIR", ".jax_cache"))
jax.config.update("jax_persistent_cache_min_compile_time_secs", 1.0)


@pytest.fixture(scope="session")
def exo_env():
    from mjx_gait.env import make_env

    return make_env(exo=True)


@pytest.fixture(scope="session")
def exo_env_fns(exo_env):
    return jax.jit(exo_env.reset), jax.jit(exo_env.step)

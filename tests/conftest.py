"""Shared, compiled-once fixtures: the env and its jitted reset/step are the expensive parts of the suite.

Also the order in which `pytest -n auto --dist loadfile` hands the test files to its workers (`FILE_ORDER`).
"""

import os

import jax
import pytest

import mjx_gait  # noqa: F401  (before any computation: sizes XLA:CPU's thread pool, see its __init__)

# Reuse XLA executables across test files, notebooks and CI runs (mjx.step compiles in ~30 s on CPU).
jax.config.update("jax_compilation_cache_dir", os.environ.get("JAX_COMPILATION_CACHE_DIR", ".jax_cache"))
jax.config.update("jax_persistent_cache_min_compile_time_secs", 1.0)

# The files that compile MJX programs, longest first (each about 0.5-3.5 minutes on 2 CPU cores with a
# cold compilation cache; order from a profiled run on 2026-12-24 less the -O0 savings), so that the files
# of seconds fill the end; files not named follow in their usual (alphabetical) order. xdist's loadfile
# scheduling hands a worker the next file of this order whenever it has two tests or fewer left; by
# default it first sorts the files by test count, which leaves these one- and two-test files for the end,
# where one worker may still run several of them while the other idles. tests/test_evaluate.py comes
# first, so that its worker traces the zero-policy rollout as a fresh process does (the same program
# text, so the same persistent-cache key): that is notebooks/03_study's unassisted evaluation, which then
# finds it compiled.
FILE_ORDER = (
    "test_evaluate.py",
    "test_training_gait.py",
    "test_notebook_03_study.py",
    "test_batched.py",
    "test_ppo.py",
    "test_physics.py",
    "test_notebook_02_train.py",
    "test_cpu_batch.py",
    "test_brax_ppo.py",
    "test_notebook_01_model_and_env.py",
    "test_termination.py",
    "test_env.py",
    "test_checkpoint.py",
    "test_train_cli.py",
    "test_limits.py",
    "test_distributed.py",
    "test_cli_light.py",
    "test_train_devices.py",
    "test_baseline.py",
    "test_symmetry.py",
    "test_warp.py",
    "test_reference.py",
    "test_metrics.py",
)


def pytest_configure(config):
    # As `--no-loadscope-reorder`: xdist's loadfile keeps the collection order below (no-op without xdist).
    if hasattr(config.option, "loadscopereorder"):
        config.option.loadscopereorder = False


def pytest_collection_modifyitems(config, items):
    rank = {name: i for i, name in enumerate(FILE_ORDER)}
    items.sort(key=lambda item: rank.get(item.path.name, len(rank)))  # stable: each file keeps its order


@pytest.fixture(scope="session")
def exo_env():
    from mjx_gait.env import make_env

    return make_env(exo=True)


# XLA options for programs of tests that check what the env computes, not how fast: LLVM at -O0 compiles
# the gait env's step in about half the time (it then runs about 7x slower: these tests step it a few
# times). Per program only: suite-wide it changed a training test's numbers (results/NOTES.md).
QUICK_COMPILE = {"xla_backend_optimization_level": 0}


@pytest.fixture(scope="session")
def quick_compile():
    return QUICK_COMPILE


@pytest.fixture(scope="session")
def exo_env_fns(exo_env):
    return (
        jax.jit(exo_env.reset, compiler_options=QUICK_COMPILE),
        jax.jit(exo_env.step, compiler_options=QUICK_COMPILE),
    )

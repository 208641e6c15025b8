"""impl="warp" (MJX's MuJoCo-Warp backend) on the CPU: physics against native MuJoCo, and the batched env.

Skipped where warp-lang is not installed (`pip install -e ".[warp]"`). Warp also runs on the CPU (slower
than impl="jax" there: 16 vs ~80 control steps/s at 16 envs on 2 cores), which is enough to check it.
"""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

pytest.importorskip("warp")

from mjx_gait import env as env_lib  # noqa: E402
from mjx_gait import model as model_lib  # noqa: E402
from mjx_gait import validation  # noqa: E402


def test_warp_float32_matches_native():
    r = validation.compare_to_native(model_lib.build_model(exo=True), n_control=2, impl="warp")
    # Measured on CPU: 2.4e-6 and 3.8e-6 rad after 1 and 2 control steps (impl="jax" float32: 1e-3, 6e-3).
    assert r["finite"] and r["dtype"] == "float32"
    assert max(r["qpos_err"]) < 1e-4, r


def test_warp_env_batches_and_auto_resets():
    env = env_lib.make_env(exo=True, impl="warp", episode_length=3)
    assert env.impl == "warp" and env.max_contacts == 8 and env.max_constraint_rows == 72
    wrapped = env_lib.wrap_for_training(env)
    batch = 4
    state = jax.jit(wrapped.reset)(jax.random.split(jax.random.PRNGKey(0), batch))
    data = state.pipeline_state
    # One contact buffer for the whole batch, sized by the wrapper for it; per-env fields batched.
    assert data._impl.contact__dist.shape == (env.max_contacts * batch,)
    assert data.qpos.shape == (batch, env.mj_model.nq)
    first_qpos = np.asarray(data.qpos)
    step = jax.jit(wrapped.step)
    action = jnp.zeros((batch, env.action_size))
    for _ in range(3):
        state = step(state, action)
        assert np.isfinite(np.asarray(state.obs["state"])).all()
        assert float(state.metrics["nan"].sum()) == 0
    # The time limit ended every episode at step 3 and the auto-reset restored the start state.
    assert np.all(np.asarray(state.info["truncation"]) == 1)
    np.testing.assert_array_equal(np.asarray(state.pipeline_state.qpos), first_qpos)
    assert state.pipeline_state._impl.contact__dist.shape == (env.max_contacts * batch,)
    # Stepping on from the reset matches stepping the fresh reset state.
    again = step(state, action)
    fresh = step(jax.jit(wrapped.reset)(jax.random.split(jax.random.PRNGKey(0), batch)), action)
    np.testing.assert_allclose(np.asarray(again.pipeline_state.qpos), np.asarray(fresh.pipeline_state.qpos),
                               atol=1e-6)

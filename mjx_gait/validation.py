"""MJX against native MuJoCo on the same model, controls and start state (tests and benchmarks use it)."""

from __future__ import annotations

import functools

import mujoco
import numpy as np


def standing_data(m: mujoco.MjModel) -> mujoco.MjData:
    """myolegs26's default pose lowered until the lowest foot sphere touches the floor."""
    d = mujoco.MjData(m)
    mujoco.mj_forward(m, d)
    spheres = [i for i in range(m.ngeom) if m.geom(i).name.startswith("contact_")]
    lowest = min(d.geom_xpos[i, 2] - m.geom_size[i, 0] for i in spheres)
    d.qpos[2] -= lowest - 1e-3
    mujoco.mj_forward(m, d)
    return d


def random_controls(m: mujoco.MjModel, n_control: int, n_substeps: int, seed: int = 0) -> np.ndarray:
    """Random excitations in [0, 1] (exo in [-1, 0]) held for `n_substeps`: `[n_control, nu]`."""
    rng = np.random.default_rng(seed)
    lo, hi = m.actuator_ctrlrange[:, 0], m.actuator_ctrlrange[:, 1]
    return lo + (hi - lo) * rng.uniform(size=(n_control, m.nu))


def compare_to_native(m: mujoco.MjModel, n_control: int = 3, n_substeps: int = 40, seed: int = 0,
                      impl: str = "jax", native: mujoco.MjModel | None = None) -> dict:
    """Max |qpos| and |qvel| differences between jit(vmap(mjx.step)) (one env) and mujoco.mj_step after
    each control step, with MJX's `impl` ("jax", or "warp" where warp-lang is installed).

    `native` (default `m`) is the model native MuJoCo steps: another solver setting of the same model
    (e.g. MJX at 2 iterations against native at the default) measures what the setting costs in accuracy.
    Runs in the dtype JAX is configured for (enable x64 for a float64 comparison; warp is float32).
    """
    native = m if native is None else native
    if (native.nq, native.nv, native.nu) != (m.nq, m.nv, m.nu):
        raise ValueError(f"native model (nq, nv, nu) {(native.nq, native.nv, native.nu)} differs from "
                         f"{(m.nq, m.nv, m.nu)}")
    import jax
    import jax.numpy as jnp
    from mujoco import mjx

    from mjx_gait.env import per_env_capacity

    d = standing_data(native)
    mx = mjx.put_model(m, impl=impl)
    if impl == "warp":
        ncon, njmax = per_env_capacity(m)
        dx = jax.vmap(lambda _: mjx.make_data(m, impl="warp", naconmax=ncon, njmax=njmax))(jnp.arange(1))
    else:
        dx = jax.tree.map(lambda x: x[None], mjx.put_data(m, d))
    dx = dx.replace(
        qpos=jnp.asarray(d.qpos[None], dx.qpos.dtype),
        qvel=jnp.asarray(d.qvel[None], dx.qvel.dtype),
        act=jnp.asarray(d.act[None], dx.act.dtype),
    )
    step = jax.vmap(mjx.step, in_axes=(None, 0))
    if impl == "warp":
        # make_data holds no kinematics of the start state yet.
        dx = jax.jit(jax.vmap(mjx.forward, in_axes=(None, 0)))(mx, dx)
    else:
        # No compiled MJX forward (a compilation about as long as the step's): put_data holds native
        # mj_forward's kinematics of the start state, and step() recomputes them from the state anyway.
        # What the forward also did, done here: the index dtypes become step()'s (int64 under x64), and
        # the arrays are copies on the device (put_data's may share the memory of `d`, which mj_step
        # overwrites below).
        like = jax.eval_shape(step, mx, dx)
        dx = jax.device_put(jax.tree.map(lambda x, s: np.array(x, s.dtype), dx, like), jax.devices()[0])
    control_step = _control_step(n_substeps)

    ctrls = random_controls(m, n_control, n_substeps, seed)
    qpos_err, qvel_err, finite = [], [], True
    for c in ctrls:
        d.ctrl[:] = c
        for _ in range(n_substeps):
            mujoco.mj_step(native, d)
        dx = control_step(mx, dx, jnp.asarray(c[None], dx.qpos.dtype))
        q, v = np.asarray(dx.qpos[0]), np.asarray(dx.qvel[0])
        finite &= bool(np.isfinite(q).all() and np.isfinite(v).all())
        qpos_err.append(float(np.abs(q - d.qpos).max()))
        qvel_err.append(float(np.abs(v - d.qvel).max()))
    return {"qpos_err": qpos_err, "qvel_err": qvel_err, "finite": finite, "dtype": str(dx.qpos.dtype)}


@functools.cache
def _control_step(n_substeps: int):
    """jit of: set ctrl, then n_substeps of vmap(mjx.step). The model is an argument, not a constant, so
    models of one structure (e.g. other armatures) share one compilation in a process."""
    import jax
    from mujoco import mjx

    step = jax.vmap(mjx.step, in_axes=(None, 0))

    @jax.jit
    def control_step(mx, dx, ctrl):
        dx = dx.replace(ctrl=ctrl)
        return jax.lax.fori_loop(0, n_substeps, lambda _, x: step(mx, x), dx)

    return control_step

"""Shims for third-party code that trails the pinned JAX (jax 0.10 removed APIs that brax 0.14.2 calls)."""

import jax
import jax.numpy as jnp


def enable_brax_training() -> None:
    """Let `brax.training.agents.ppo.train` run on jax 0.10: restore `jax.device_put_replicated`.

    The replacement follows JAX's pmap migration guide: stack one copy per device on a leading axis,
    which is what `jax.pmap` then splits across the devices.
    """
    try:
        jax.device_put_replicated  # noqa: B018
        return
    except AttributeError:
        pass

    def device_put_replicated(x, devices):
        n = len(devices)
        return jax.tree.map(lambda a: jnp.stack([jnp.asarray(a)] * n), x)

    jax.device_put_replicated = device_put_replicated

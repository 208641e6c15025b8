"""mjx_gait: unilateral weakness and ankle-exoskeleton assistance in a 26-muscle gait model on batched MJX.

Reproduces Yuan, Androwis & Zhou, "Gait asymmetry from unilateral weakness and improvement with ankle
assistance: a reinforcement-learning based simulation study".
"""

import os as _os

import jax as _jax

__version__ = "0.1.0"

# XLA:CPU's asynchronous dispatch can wedge, every thread idle while the caller waits on a result
# (jax-ml/jax#25861; seen here in CPU training runs and tests): run CPU computations inline instead. It
# is read when JAX creates its CPU client, so it applies only if mjx_gait is imported before the first
# computation. MJX_GAIT_CPU_ASYNC_DISPATCH=1 keeps JAX's default. GPUs are unaffected.
if _os.environ.get("MJX_GAIT_CPU_ASYNC_DISPATCH", "0") != "1":
    _jax.config.update("jax_cpu_enable_async_dispatch", False)


def build_model(*, exo: bool = False, alpha=1.0, **options):
    """Build the native MuJoCo model (see `mjx_gait.model.build_model`)."""
    from mjx_gait.model import build_model as _build

    return _build(exo=exo, alpha=alpha, **options)


def make_env(*, exo: bool = False, alpha: float = 1.0, **options):
    """Make the brax environment (see `mjx_gait.env.make_env`)."""
    from mjx_gait.env import make_env as _make

    return _make(exo=exo, alpha=alpha, **options)


__all__ = ["build_model", "make_env", "__version__"]

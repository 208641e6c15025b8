"""mjx_gait: unilateral weakness and ankle-exoskeleton assistance in a 26-muscle gait model on batched MJX.

Reproduces Yuan, Androwis & Zhou, "Gait asymmetry from unilateral weakness and improvement with ankle
assistance: a reinforcement-learning based simulation study".

Importing the package loads neither jax nor mujoco (the CLIs check their arguments first); the modules
that need them import them.
"""

import os as _os

from mjx_gait import _import_hooks

__version__ = "0.1.0"


def _run_cpu_computations_inline(jax) -> None:
    jax.config.update("jax_cpu_enable_async_dispatch", False)


# XLA:CPU's asynchronous dispatch can wedge, every thread idle while the caller waits on a result
# (jax-ml/jax#25861; seen here in CPU training runs and tests): run CPU computations inline instead. It
# is read when JAX creates its CPU client, so it applies only if mjx_gait is imported before the first
# computation; it is set as soon as jax is imported (now, if it already is). MJX_GAIT_CPU_ASYNC_DISPATCH=1
# keeps JAX's default. GPUs are unaffected.
if _os.environ.get("MJX_GAIT_CPU_ASYNC_DISPATCH", "0") != "1":
    _import_hooks.after_import("jax", _run_cpu_computations_inline)
_import_hooks.quiet_missing_warp()


def build_model(*, exo: bool = False, alpha=1.0, **options):
    """Build the native MuJoCo model (see `mjx_gait.model.build_model`)."""
    from mjx_gait.model import build_model as _build

    return _build(exo=exo, alpha=alpha, **options)


def make_env(*, exo: bool = False, alpha: float = 1.0, **options):
    """Make the brax environment (see `mjx_gait.env.make_env`)."""
    from mjx_gait.env import make_env as _make

    return _make(exo=exo, alpha=alpha, **options)


__all__ = ["build_model", "make_env", "__version__"]

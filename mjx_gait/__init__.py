"""mjx_gait: unilateral weakness and ankle-exoskeleton assistance in a 26-muscle gait model on batched MJX.

Reproduces Yuan, Androwis & Zhou, "Gait asymmetry from unilateral weakness and improvement with ankle
assistance: a reinforcement-learning based simulation study".

Importing the package loads neither jax nor mujoco (the CLIs check their arguments first); the modules
that need them import them.
"""

import functools as _functools
import os as _os

from mjx_gait import _import_hooks

__version__ = "0.1.0"


def _jaxlib_version() -> tuple[int, ...] | None:
    """The installed jaxlib's version, read without importing it (the package import stays light)."""
    from importlib import metadata

    try:
        return tuple(int(p) for p in metadata.version("jaxlib").split(".")[:3] if p.isdigit())
    except metadata.PackageNotFoundError:
        return None


@_functools.cache  # two import-time settings ask; scanning the installed plugins takes about 11 ms
def _cpu_only() -> bool:
    """Whether JAX will make only a CPU client (JAX_PLATFORMS, else no accelerator plugin installed)."""
    from importlib import metadata, util

    platforms = _os.environ.get("JAX_PLATFORMS", "")
    if platforms:
        return set(platforms.lower().split(",")) <= {"cpu"}
    return not (util.find_spec("jax_plugins") or metadata.entry_points(group="jax_plugins"))


def _single_thread_lapack_pool() -> None:
    """Work around a deadlock of jaxlib 0.10.0-0.11.0 on the CPU (its LAPACK kernels, not MJX or XLA).

    Those jaxlibs split a batched LAPACK call (MJX's Cholesky factorizations and triangular solves, in
    every `mjx.step`) into chunks on XLA:CPU's intra-op thread pool, then block the pool thread that made
    the call until the chunks are done. When every pool thread is so blocked (independent calls run in
    parallel: on 2 cores, 2 of them), no thread is left to run a chunk and the process sleeps for good.
    With a pool of one thread jaxlib runs the batch inline; jaxlib 0.11.1 does so in every case. Read
    when JAX creates its CPU client, so it applies only if mjx_gait is imported before the first
    computation. Skipped where the user sizes the pool (PJRT_NPROC, NPROC) and on hosts with an
    accelerator plugin, whose client the variable would also size.
    """
    version = _jaxlib_version()
    if version is None or not (0, 10, 0) <= version < (0, 11, 1):
        return
    if {"PJRT_NPROC", "NPROC"} & set(_os.environ):
        return
    if _cpu_only():
        _os.environ["PJRT_NPROC"] = "1"


CPU_CODEGEN_FLAG = "--xla_cpu_use_fusion_emitters=false"


def _cpu_codegen() -> None:
    """XLA:CPU's older loop emitters instead of its fusion emitters, on the jaxlibs the project pins.

    For the 26-muscle model on 2 CPU cores (jaxlib 0.10.2) they compile the wrapped env step in 45 s
    instead of 53 (means of 4 runs each, benchmarks/README.md) at the same speed within the host's noise;
    four of the slowest tests, run in turn, took 518 s instead of 623. Float32 results agree to about 1e-7
    (reduction order). Only where JAX makes a CPU client alone: an unknown flag in XLA_FLAGS aborts the
    process, and other jaxlibs may not know this one. The user's own setting of the flag wins; read
    when JAX creates its client, as PJRT_NPROC.
    """
    version = _jaxlib_version()
    flags = _os.environ.get("XLA_FLAGS", "")
    if version is None or not (0, 10, 0) <= version < (0, 11, 0) or "xla_cpu_use_fusion_emitters" in flags:
        return
    if _cpu_only():
        _os.environ["XLA_FLAGS"] = f"{flags} {CPU_CODEGEN_FLAG}".strip()


_single_thread_lapack_pool()
_cpu_codegen()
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

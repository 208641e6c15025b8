"""mjx_gait: unilateral weakness and ankle-exoskeleton assistance in a 26-muscle gait model on batched MJX.

Reproduces Yuan, Androwis & Zhou, "Gait asymmetry from unilateral weakness and improvement with ankle
assistance: a reinforcement-learning based simulation study".
"""

__version__ = "0.1.0"


def build_model(*, exo: bool = False, alpha=1.0, **options):
    """Build the native MuJoCo model (see `mjx_gait.model.build_model`)."""
    from mjx_gait.model import build_model as _build

    return _build(exo=exo, alpha=alpha, **options)


def make_env(*, exo: bool = False, alpha: float = 1.0, **options):
    """Make the brax environment (see `mjx_gait.env.make_env`)."""
    from mjx_gait.env import make_env as _make

    return _make(exo=exo, alpha=alpha, **options)


__all__ = ["build_model", "make_env", "__version__"]

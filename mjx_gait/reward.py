"""The imitation reward of Yuan, Androwis & Zhou (paper eqs. 3-4), as small pure functions.

Each `compute_*` returns one unweighted term already multiplied by the control time step, as in
eq. 4; `RewardConfig` holds the weights of eq. 3 and the per-joint weights w_i. One term beyond the
paper, off by default: `effort`, MyoAssist's muscle-activation penalty.
"""

from __future__ import annotations

import dataclasses

import jax.numpy as jnp

from mjx_gait import model as model_lib

# Tracked coordinates of r_qpos: the leg joints and the pelvis tilt/list (radians).
QPOS_TERMS = model_lib.TRACKED_JOINTS + ("pelvis_list", "pelvis_tilt")
# Tracked velocities of r_qvel: the same leg joints (rad/s) and the pelvis forward speed (m/s).
QVEL_TERMS = QPOS_TERMS[:10] + ("pelvis_tx",)


@dataclasses.dataclass(frozen=True)
class RewardConfig:
    """Weights of paper eq. 3 and the per-joint weights w_i of eq. 4.

    The paper gives the form of the terms but not the weights; these defaults sum to 1 so that a
    perfect imitation step earns `ctrl_dt` (1 per simulated second).
    """

    qpos: float = 0.5
    qvel: float = 0.1
    ee: float = 0.3
    delta_a: float = 0.1
    qpos_joint_weights: tuple[float, ...] = (1.0,) * 10 + (0.5, 0.5)
    """w_i for `QPOS_TERMS`, normalized to sum 1 inside the reward."""
    qvel_joint_weights: tuple[float, ...] = (1.0,) * 10 + (2.0,)
    """w_i for `QVEL_TERMS`, normalized to sum 1; the forward speed gets twice a joint's weight."""
    qpos_scale: float = 8.0  # exp(-8 (q - q_ref)^2), eq. 4a
    qvel_scale: float = 8.0  # eq. 4b
    ee_scale: float = 5.0  # eq. 4c
    delta_a_scale: float = 4.0  # eq. 4d
    effort: float = 0.0
    """Not in the paper's eq. 3: the weight of -dt * mean_j a_j^2 over the muscles, the squared-activation
    penalty of MyoAssist's own reward (its `muscle_activation_penalty`, 0.1 in its documented example),
    which gives an exo a reason to take load off the muscles. 0 (the default) leaves eq. 3 as it is."""

    def __post_init__(self):
        for name in ("qpos", "qvel", "ee", "delta_a", "effort"):
            if getattr(self, name) < 0:
                raise ValueError(f"reward weight {name} must be >= 0, got {getattr(self, name)!r}")
        for name, terms in (("qpos_joint_weights", QPOS_TERMS), ("qvel_joint_weights", QVEL_TERMS)):
            w = getattr(self, name)
            if len(w) != len(terms) or min(w) < 0 or sum(w) <= 0:
                raise ValueError(
                    f"{name} must be {len(terms)} non-negative weights (not all 0) for {terms}, got {w!r}"
                )

    @property
    def weights(self) -> dict[str, float]:
        """Eq. 3's weights by term, `effort` among them only where it is on."""
        out = {"qpos": self.qpos, "qvel": self.qvel, "ee": self.ee, "delta_a": self.delta_a}
        return {**out, "effort": self.effort} if self.effort > 0 else out


def _normalized(w) -> jnp.ndarray:
    w = jnp.asarray(w, dtype=jnp.float32)
    return w / jnp.sum(w)


def compute_qpos_reward(q, q_ref, joint_weights, dt, scale=8.0):
    """r_qpos = dt * sum_i w_i exp(-scale (q_i - q_ref_i)^2), w normalized (eq. 4a)."""
    return dt * jnp.sum(_normalized(joint_weights) * jnp.exp(-scale * jnp.square(q - q_ref)))


def compute_qvel_reward(qd, qd_ref, rho, joint_weights, dt, scale=8.0):
    """r_qvel = dt * sum_i w_i exp(-scale (qd_i - rho qd_ref_i)^2), w normalized (eq. 4b)."""
    return dt * jnp.sum(_normalized(joint_weights) * jnp.exp(-scale * jnp.square(qd - rho * qd_ref)))


def compute_ee_reward(p, p_ref, dt, scale=5.0):
    """r_ee = dt * mean_k exp(-scale ||p_k - p_ref_k||^2) over end effectors `[K, 3]` (eq. 4c)."""
    return dt * jnp.mean(jnp.exp(-scale * jnp.sum(jnp.square(p - p_ref), axis=-1)))


def compute_delta_a_reward(act, prev_act, dt, scale=4.0):
    """r_delta_a = dt * mean_j exp(-scale (a_j,t - a_j,t-1)^2) over muscles (eq. 4d)."""
    return dt * jnp.mean(jnp.exp(-scale * jnp.square(act - prev_act)))


def compute_effort_reward(act, dt):
    """r_effort = -dt * mean_j a_j^2 over muscles (MyoAssist's penalty; not in the paper)."""
    return -dt * jnp.mean(jnp.square(act))


def compute_reward_terms(config: RewardConfig, *, q, q_ref, qd, qd_ref, rho, p, p_ref, act, prev_act, dt):
    """All unweighted terms of eq. 4 as a dict (and `effort` where its weight is on)."""
    terms = {
        "qpos": compute_qpos_reward(q, q_ref, config.qpos_joint_weights, dt, config.qpos_scale),
        "qvel": compute_qvel_reward(qd, qd_ref, rho, config.qvel_joint_weights, dt, config.qvel_scale),
        "ee": compute_ee_reward(p, p_ref, dt, config.ee_scale),
        "delta_a": compute_delta_a_reward(act, prev_act, dt, config.delta_a_scale),
    }
    if config.effort > 0:
        terms["effort"] = compute_effort_reward(act, dt)
    return terms


def combine(config: RewardConfig, terms: dict) -> jnp.ndarray:
    """Eq. 3: the weighted sum of the terms."""
    return sum(config.weights[k] * terms[k] for k in config.weights)

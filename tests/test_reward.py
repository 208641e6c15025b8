"""Each reward term of paper eq. 4 against a hand computation."""

import math

import jax.numpy as jnp
import numpy as np
import pytest

from mjx_gait import reward as R

DT = 1 / 30


def test_qpos_term_by_hand():
    q = jnp.array([0.1, -0.2])
    q_ref = jnp.array([0.0, 0.0])
    w = (1.0, 3.0)  # normalized to 0.25, 0.75
    # dt * (0.25 e^{-8*0.01} + 0.75 e^{-8*0.04})
    expect = DT * (0.25 * math.exp(-0.08) + 0.75 * math.exp(-0.32))
    assert float(R.compute_qpos_reward(q, q_ref, w, DT)) == pytest.approx(expect, rel=1e-6)


def test_qvel_term_scales_reference_by_rho():
    qd = jnp.array([1.0, 2.0])
    qd_ref = jnp.array([1.0, 1.0])
    # rho = 2: errors (1-2)^2 = 1 and (2-2)^2 = 0; weights 0.5 each.
    expect = DT * (0.5 * math.exp(-8.0) + 0.5)
    assert float(R.compute_qvel_reward(qd, qd_ref, 2.0, (1.0, 1.0), DT)) == pytest.approx(expect, rel=1e-6)


def test_ee_term_by_hand():
    p = jnp.zeros((4, 3))
    p_ref = jnp.array([[0.1, 0.0, 0.0], [0.0, 0.2, 0.0], [0.0, 0.0, 0.0], [0.1, 0.1, 0.1]])
    sq = [0.01, 0.04, 0.0, 0.03]
    expect = DT * np.mean([math.exp(-5 * s) for s in sq])
    assert float(R.compute_ee_reward(p, p_ref, DT)) == pytest.approx(expect, rel=1e-6)


def test_delta_a_term_by_hand():
    a = jnp.array([0.5, 0.5, 1.0])
    a_prev = jnp.array([0.5, 0.0, 0.0])
    expect = DT * (1 + math.exp(-1.0) + math.exp(-4.0)) / 3
    assert float(R.compute_delta_a_reward(a, a_prev, DT)) == pytest.approx(expect, rel=1e-6)


def test_combine_and_validation():
    cfg = R.RewardConfig(qpos=1.0, qvel=2.0, ee=3.0, delta_a=4.0)
    terms = {"qpos": 1.0, "qvel": 10.0, "ee": 100.0, "delta_a": 1000.0}
    assert R.combine(cfg, terms) == pytest.approx(4321.0)
    with pytest.raises(ValueError, match="qvel"):
        R.RewardConfig(qvel=-1.0)
    with pytest.raises(ValueError, match="qpos_joint_weights"):
        R.RewardConfig(qpos_joint_weights=(1.0, 2.0))


def test_effort_term_by_hand_and_off_by_default():
    a = jnp.array([0.5, 0.0, 1.0, 0.1])
    expect = -DT * (0.25 + 0.0 + 1.0 + 0.01) / 4
    assert float(R.compute_effort_reward(a, DT)) == pytest.approx(expect, rel=1e-6)
    # Off: eq. 3's four terms, nothing else computed or weighted.
    assert list(R.RewardConfig().weights) == ["qpos", "qvel", "ee", "delta_a"]
    on = R.RewardConfig(effort=0.1)
    assert on.weights["effort"] == 0.1
    terms = {"qpos": 1.0, "qvel": 10.0, "ee": 100.0, "delta_a": 1000.0, "effort": -2.0}
    assert R.combine(on, terms) == pytest.approx(0.5 + 1.0 + 30.0 + 100.0 - 0.2)
    with pytest.raises(ValueError, match="effort must be >= 0, got -0.1"):
        R.RewardConfig(effort=-0.1)

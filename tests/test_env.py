"""The gait env: jit reset/step, documented shapes, reward at the reference, NaN handling, batched alpha."""

import copy
import dataclasses

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
import pytest
from mujoco import mjx

from mjx_gait import env as env_lib
from mjx_gait import model as model_lib


def test_shapes_and_agents(exo_env, exo_env_fns):
    reset, _ = exo_env_fns
    s = reset(jax.random.PRNGKey(0))
    assert s.obs["state"].shape == (65,)
    assert s.obs["critic"].shape == (65 + 10 + 26 + 1,)
    assert exo_env.observation_size == {"state": (65,), "critic": (102,)}
    assert exo_env.action_size == 27
    np.testing.assert_array_equal(exo_env.agent_actions["human"], np.arange(26))
    np.testing.assert_array_equal(exo_env.agent_actions["exo"], [26])


def test_reset_is_on_the_reference(exo_env, exo_env_fns):
    reset, _ = exo_env_fns
    for seed in range(3):
        s = reset(jax.random.PRNGKey(seed))
        d = s.pipeline_state
        assert 0.85 < float(d.qpos[2]) < 0.97  # pelvis height of the reference pose
        assert float(jnp.abs(d.act).max()) == 0.0
        terms, joint_err = exo_env.reward_terms(d, d.act)
        dt = exo_env.config.ctrl_dt
        # On the reference every term is at its maximum dt (eq. 4), up to table interpolation.
        assert float(terms["qpos"]) == pytest.approx(dt, rel=1e-3)
        assert float(terms["ee"]) == pytest.approx(dt, rel=1e-3)
        assert float(terms["qvel"]) == pytest.approx(dt, rel=2e-2)
        assert float(terms["delta_a"]) == pytest.approx(dt, rel=1e-6)
        assert float(joint_err) < 1e-2
        obs = np.asarray(s.obs["state"])
        phase = float(exo_env.phase(d))
        angle = 2 * np.pi * phase
        np.testing.assert_allclose(obs[63:65], [np.cos(angle), np.sin(angle)], atol=1e-5)
        np.testing.assert_allclose(obs[24], d.qpos[2], atol=1e-6)


def test_tracked_angles_are_each_joint_against_its_reference(exo_env, exo_env_fns):
    from mjx_gait import reward as reward_lib

    d = exo_env_fns[0](jax.random.PRNGKey(0)).pipeline_state
    names = [*exo_env.reference.joint_names, "pelvis_list", "pelvis_tilt"]
    assert tuple(names) == reward_lib.QPOS_TERMS
    knee = names.index("knee_angle_l")
    adr = exo_env.mj_model.jnt_qposadr[mujoco.mj_name2id(exo_env.mj_model, mujoco.mjtObj.mjOBJ_JOINT,
                                                         "knee_angle_l")]
    bent = d.replace(qpos=d.qpos.at[adr].add(-0.3))
    q, q_ref = map(np.asarray, exo_env.tracked_angles(bent))
    q0, q_ref0 = map(np.asarray, exo_env.tracked_angles(d))
    np.testing.assert_allclose(q_ref, q_ref0)  # the phase reads the clock, not the pose
    expected = q0 - q_ref0
    expected[knee] -= 0.3
    np.testing.assert_allclose(q - q_ref, expected, atol=1e-6)
    assert np.abs(q0 - q_ref0).max() < 1e-2  # a reset lies on the reference
    np.testing.assert_allclose((q - q_ref)[:-2], exo_env.joint_errors(bent), atol=1e-7)


def test_step_rollout_no_nan_and_metrics(exo_env, exo_env_fns):
    reset, step = exo_env_fns
    s = reset(jax.random.PRNGKey(1))
    rng = np.random.default_rng(0)
    t0 = float(s.pipeline_state.time)
    for _ in range(4):
        s = step(s, jnp.asarray(rng.uniform(-1, 1, 27), jnp.float32))
        assert np.isfinite(np.asarray(s.obs["state"])).all()
        assert np.isfinite(float(s.reward))
    assert float(s.pipeline_state.time) - t0 == pytest.approx(4 / 30, abs=1e-4)
    for key in ("reward/qpos", "reward/qvel", "reward/ee", "reward/delta_a", "nan", "fell", "exo_torque"):
        assert key in s.metrics
    # Exo action -1 maps to ctrl -1 = -100 N·m; action +1 to no assistance.
    a = jnp.zeros(27).at[26].set(-1.0)
    s2 = step(s, a)
    assert float(s2.metrics["exo_torque"]) == pytest.approx(-100.0)
    assert float(step(s, a.at[26].set(1.0)).metrics["exo_torque"]) == pytest.approx(0.0, abs=1e-6)


def test_pelvis_lag_is_measured_from_the_start_and_ends_the_episode(exo_env, exo_env_fns):
    reset, step = exo_env_fns
    s0 = reset(jax.random.PRNGKey(4))
    a = jnp.zeros(27).at[26].set(1.0)
    s1 = step(step(s0, a), a)
    x = float(s1.pipeline_state.qpos[0])
    lag = 1.25 * 2 / 30 - x  # every episode starts at x = 0; two control steps at 1.25 m/s
    assert float(s1.metrics["pelvis_lag"]) == pytest.approx(lag, abs=1e-5)
    assert abs(lag) > 1e-3 and float(s1.done) == 0.0  # off by default (the paper's rules)
    # The same transition under a tolerance just below and just above |lag|; `_finish` is eager here.
    for tolerance, ended in ((abs(lag) * 0.9, 1.0), (abs(lag) * 1.1, 0.0)):
        lagged = copy.copy(exo_env)
        lagged.config = dataclasses.replace(exo_env.config, max_pelvis_lag=tolerance)
        out = lagged._finish(s1, s1.pipeline_state, a, jnp.array(False))
        assert float(out.done) == ended and float(out.metrics["off_reference"]) == ended
        assert float(out.metrics["lag_off"]) == ended  # the lag's share of off_reference


def test_termination_grace_holds_the_joint_and_lag_rules_but_not_a_fall(exo_env, exo_env_fns):
    reset, step = exo_env_fns
    a = jnp.zeros(27).at[26].set(1.0)
    s1 = step(step(reset(jax.random.PRNGKey(4)), a), a)
    since = float(s1.pipeline_state.time - s1.info["start_time"])
    assert since == pytest.approx(2 / 30, abs=1e-4)  # two control steps after the reset
    err, lag = float(s1.metrics["joint_error"]), abs(float(s1.metrics["pelvis_lag"]))
    strict = dataclasses.replace(exo_env.config, max_joint_error=err * 0.9, max_pelvis_lag=lag * 0.9)
    low = s1.pipeline_state.replace(qpos=s1.pipeline_state.qpos.at[2].set(0.5))  # below 0.65 m: a fall
    # Both rules would end it; a grace longer than the 2/30 s since the reset holds them, a shorter one not.
    for grace, ended in ((0.0, 1.0), (since * 0.9, 1.0), (since * 1.1, 0.0), (1.0, 0.0)):
        held = copy.copy(exo_env)
        held.config = dataclasses.replace(strict, termination_grace=grace)
        out = held._finish(s1, s1.pipeline_state, a, jnp.array(False))
        assert float(out.done) == ended and float(out.metrics["off_reference"]) == ended
        assert float(out.metrics["lag_off"]) == ended
        fallen = held._finish(s1, low, a, jnp.array(False))
        assert float(fallen.done) == 1.0 and float(fallen.metrics["fell"]) == 1.0
    for bad in (-0.1, 10.0, True):
        with pytest.raises(ValueError, match=rf"termination_grace must be in \[0, 10\) s .*got {bad!r}"):
            dataclasses.replace(exo_env.config, termination_grace=bad)


def test_the_effort_term_charges_the_muscles_activations_and_joins_the_reward(exo_env, exo_env_fns):
    reset, step = exo_env_fns
    a = jnp.full(27, 0.2).at[26].set(-1.0)  # the exo at full torque: not a muscle, so no effort
    s1 = step(reset(jax.random.PRNGKey(5)), a)
    s1 = s1.replace(pipeline_state=s1.pipeline_state.replace(act=jnp.linspace(0.0, 0.5, 26)))
    assert s1.pipeline_state.act.shape == (26,) and "reward/effort" not in s1.metrics  # off by default
    priced = copy.copy(exo_env)
    priced.config = dataclasses.replace(exo_env.config, reward=dataclasses.replace(exo_env.config.reward,
                                                                                   effort=0.1))
    plain = exo_env._finish(s1, s1.pipeline_state, a, jnp.array(False))
    out = priced._finish(s1, s1.pipeline_state, a, jnp.array(False))
    dt = exo_env.config.ctrl_dt
    expect = -dt * float(np.mean(np.square(np.linspace(0.0, 0.5, 26))))
    assert float(out.metrics["reward/effort"]) == pytest.approx(expect, rel=1e-5)
    assert float(out.reward) == pytest.approx(float(plain.reward) + 0.1 * expect, abs=1e-7)
    for key in ("qpos", "qvel", "ee", "delta_a"):
        assert float(out.metrics[f"reward/{key}"]) == float(plain.metrics[f"reward/{key}"])


def test_termination_critic_sees_the_lag_the_rule_error_and_the_tolerance(exo_env, exo_env_fns):
    reset, step = exo_env_fns
    s0 = reset(jax.random.PRNGKey(4))
    a = jnp.zeros(27).at[26].set(1.0)
    s1 = step(step(s0, a), a)
    seen = copy.copy(exo_env)
    seen.config = dataclasses.replace(exo_env.config, critic_obs="termination", termination="any")
    info = {**s1.info, "max_joint_error": jnp.asarray(0.45, jnp.float32)}
    out = seen._finish(s1.replace(info=info), s1.pipeline_state, a, jnp.array(False))
    critic = np.asarray(out.obs["critic"])
    assert critic.shape == (105,) and seen.observation_size["critic"] == (105,)
    # The privileged 102 inputs as before; then the lag of the test above, by hand, the largest
    # joint error against the reference at this phase, and the tolerance in info.
    np.testing.assert_allclose(critic[:102], np.asarray(s1.obs["critic"]), atol=1e-6)  # eager vs jit
    x = float(s1.pipeline_state.qpos[0])
    errors = np.asarray(seen.joint_errors(s1.pipeline_state))
    np.testing.assert_allclose(critic[102:], [1.25 * 2 / 30 - x, np.abs(errors).max(), 0.45], atol=1e-5)
    assert critic[103] == pytest.approx(float(out.metrics["joint_error"]))
    # Without a tolerance in info (no curriculum) the config's.
    plain = seen._finish(s1, s1.pipeline_state, a, jnp.array(False))
    assert float(plain.obs["critic"][104]) == pytest.approx(exo_env.config.max_joint_error)


def test_observation_layout_adds_up_to_the_observations():
    assert sum(n for _, n in env_lib.STATE_SEGMENTS) == env_lib.OBS_SIZE
    sizes = {"state": 65, "privileged": 102, "termination": 105}
    for critic_obs in env_lib.CRITIC_OBS:
        for heading in (False, True):
            layout = env_lib.observation_layout(
                env_lib.EnvConfig(critic_obs=critic_obs, observe_heading=heading), 10)
            assert sum(n for _, n in layout["state"]) == 65 + 2 * heading
            assert sum(n for _, n in layout["critic"]) == sizes[critic_obs] + 2 * heading
            assert layout["critic"][: len(layout["state"])] == layout["state"]


def test_joint_error_curriculum_moves_the_tolerance_that_ends_an_episode(exo_env, exo_env_fns):
    reset, step = exo_env_fns
    assert "max_joint_error" not in reset(jax.random.PRNGKey(4)).info  # no curriculum: state unchanged
    cur = copy.copy(exo_env)
    cur.config = dataclasses.replace(
        exo_env.config, max_joint_error=0.5, max_joint_error_start=1.0, curriculum_steps=1000,
        max_pelvis_lag=10.0,  # on, but far from ending it
    )
    # Linear from 1.0 to 0.5 over 1000 env steps, then held.
    for steps, limit in ((0, 1.0), (400, 0.8), (1000, 0.5), (5000, 0.5)):
        assert float(cur.training_schedule(jnp.asarray(steps))["max_joint_error"]) == pytest.approx(limit)
    s0 = reset(jax.random.PRNGKey(4))
    a = jnp.zeros(27).at[26].set(1.0)
    s1 = step(step(s0, a), a)
    err = float(s1.metrics["joint_error"])
    assert err > 1e-4 and float(s1.done) == 0.0
    # The same transition ends the episode under a tolerance in info just below the error, not above it.
    for tolerance, ended in ((err * 0.9, 1.0), (err * 1.1, 0.0)):
        info = {**s1.info, "max_joint_error": jnp.asarray(tolerance, jnp.float32)}
        out = cur._finish(s1.replace(info=info), s1.pipeline_state, a, jnp.array(False))
        assert float(out.done) == ended and float(out.metrics["off_reference"]) == ended
        assert float(out.metrics["lag_off"]) == 0.0  # a joint ended it, not the lag
    # A curriculum env's reset carries a tolerance in info (the final one, what evaluation applies), so
    # that auto-reset keeps it; traced only (compiling a second reset costs 20 s).
    assert jax.eval_shape(cur.reset, jax.random.PRNGKey(4)).info["max_joint_error"].shape == ()
    assert cur.schedule_start == {"max_joint_error": 0.5}
    assert cur.adapt_schedule({"max_joint_error": jnp.ones(3)}, jnp.asarray(0.5), 100) == {}


def test_adaptive_curriculum_tightens_while_episodes_stay_long_and_loosens_when_they_do_not(exo_env):
    cur = copy.copy(exo_env)
    cur.config = dataclasses.replace(
        exo_env.config, max_joint_error=0.5, max_joint_error_start=1.0, curriculum_steps=1000,
        curriculum_min_length=50,
    )
    assert cur.schedule_start == {"max_joint_error": 1.0}  # a fresh env starts at the start
    assert cur.training_schedule(jnp.asarray(400)) == {}  # nothing set before a rollout

    def after(limit, rate, steps=100):
        info = {"max_joint_error": jnp.full(4, limit, jnp.float32)}
        return float(cur.adapt_schedule(info, jnp.asarray(rate), steps)["max_joint_error"])

    # One iteration of 100 env steps moves it by 100 / 1000 of (0.5 - 1.0): 0.05 rad.
    assert after(0.8, 1 / 60) == pytest.approx(0.75)  # expected length 60 >= 50: tighten
    assert after(0.8, 1 / 50) == pytest.approx(0.75)  # exactly 50 holds
    assert after(0.8, 1 / 40) == pytest.approx(0.85)  # 40 < 50: loosen
    assert after(0.52, 0.0) == pytest.approx(0.5)  # clipped at the final tolerance
    assert after(0.98, 1.0) == pytest.approx(1.0)  # and at the start
    with pytest.raises(ValueError, match=r"curriculum_min_length must be in \[1, episode_length=300\].*400"):
        dataclasses.replace(cur.config, curriculum_min_length=400)
    with pytest.raises(ValueError, match=r"curriculum_min_length=50 needs max_joint_error_start"):
        dataclasses.replace(cur.config, max_joint_error_start=None, curriculum_steps=0)


def test_the_pushoff_burst_peaks_at_half_the_cycle_and_is_zero_outside_35_to_65_percent():
    phase = np.array([0.5, 0.35, 0.65, 0.425, 0.575, 0.2, 0.9, 0.0, 0.999])
    np.testing.assert_allclose(env_lib.pushoff_torque(phase, -20.0, xp=np),
                               [-20.0, 0.0, 0.0, -10.0, -10.0, 0.0, 0.0, 0.0, 0.0], atol=1e-12)
    # A burst across heel strike wraps: centered at 0.95, phase 0.02 is 0.07 past it.
    wrapped = env_lib.pushoff_torque(np.array([0.02, 0.88]), -1.0, center=0.95, half_width=0.1, xp=np)
    np.testing.assert_allclose(wrapped, -0.5 * (1 + np.cos(np.pi * 0.7)) * np.ones(2), atol=1e-12)
    # The same numbers under jax.numpy, as the env computes them.
    np.testing.assert_allclose(env_lib.pushoff_torque(jnp.asarray(phase), -20.0),
                               env_lib.pushoff_torque(phase, -20.0, xp=np), atol=1e-5)


def _assist_env(exo_env, **options):
    env = copy.copy(exo_env)
    env.config = dataclasses.replace(exo_env.config, **options)
    return env


def test_the_imposed_push_is_held_then_fades_and_evaluation_never_applies_it(exo_env):
    env = _assist_env(exo_env, assist_peak=-20.0, assist_hold=1000, assist_fade=2000)
    for steps, weight in ((0, 1.0), (1000, 1.0), (2000, 0.5), (2500, 0.25), (3000, 0.0), (9000, 0.0)):
        assert float(env.training_schedule(jnp.asarray(steps))["assist"]) == pytest.approx(weight)
    assert env.schedule_start == {"assist": 0.0}  # a fresh env (evaluation) pushes nothing
    assert jax.eval_shape(env.reset, jax.random.PRNGKey(0)).info["assist"].shape == ()
    # Beside a linear curriculum both are set before a rollout; beside an adaptive one, the push alone.
    linear = _assist_env(env, max_joint_error=0.5, max_joint_error_start=1.0, curriculum_steps=1000)
    assert sorted(linear.training_schedule(jnp.asarray(500))) == ["assist", "max_joint_error"]
    adaptive = _assist_env(linear, curriculum_min_length=50)
    assert list(adaptive.training_schedule(jnp.asarray(500))) == ["assist"]
    assert adaptive.schedule_start == {"max_joint_error": 1.0, "assist": 0.0}
    assert exo_env.training_schedule(jnp.asarray(500)) == {} and exo_env.schedule_start == {}


def test_the_imposed_push_moves_the_exo_command_by_its_torque(exo_env, exo_env_fns):
    reset, step = exo_env_fns
    env = _assist_env(exo_env, assist_peak=-20.0, assist_fade=100)
    s = reset(jax.random.PRNGKey(3))
    period = env.cycle_time  # s

    def at(phase, weight, exo_action):
        state = s.replace(pipeline_state=s.pipeline_state.replace(time=jnp.asarray(phase * period)),
                          info={**s.info, "assist": jnp.asarray(weight, jnp.float32)})
        action = jnp.linspace(-0.5, 0.5, 27).at[26].set(exo_action)
        out = env.assisted(state, action)
        np.testing.assert_array_equal(out[:26], action[:26])  # the muscles are untouched
        return float(out[26])

    # ctrl = (a - 1) / 2 and 100 N·m at ctrl -1: a push of t N·m lowers the exo action by t / 50.
    assert at(0.5, 1.0, 1.0) == pytest.approx(0.6, abs=1e-5)  # -20 N·m at the burst's peak
    assert at(0.425, 0.5, 1.0) == pytest.approx(0.9, abs=1e-5)  # half the peak, half the weight: -5
    assert at(0.5, 1.0, -0.5) == pytest.approx(-0.9, abs=1e-5)  # added to the actor's own -75 N·m
    assert at(0.5, 1.0, -0.9) == -1.0  # clipped at the motor's -100 N·m
    assert at(0.2, 1.0, 1.0) == 1.0 and at(0.5, 0.0, 1.0) == 1.0  # outside the burst; faded out
    assert at(0.5, 0.0, 3.0) == 1.0  # the actor's own command clipped to its range as the env does

    # step and step_with_trace hand the physics the pushed action (`_advance`, `_finish` recorded).
    seen = []
    env._advance = lambda data, action, record: (seen.append(action) or (data, jnp.array(False), None))
    env._finish = lambda state, data, action, nan: seen.append(action) or state
    state = s.replace(pipeline_state=s.pipeline_state.replace(time=jnp.asarray(0.5 * period)),
                      info={**s.info, "assist": jnp.asarray(1.0, jnp.float32)})
    env.step(state, jnp.ones(27))
    env.step_with_trace(state, jnp.ones(27))
    assert [round(float(a[26]), 5) for a in seen] == [0.6] * 4
    # And that action is -20 N·m at the ankle through the actuator, and the exo command the critic sees.
    out = step(s, jnp.zeros(27).at[26].set(0.6))
    assert float(out.metrics["exo_torque"]) == pytest.approx(-20.0, abs=1e-3)
    assert float(out.obs["critic"][-1]) == pytest.approx(-0.2, abs=1e-6)


def test_assist_options_name_the_bad_value():
    base = env_lib.EnvConfig(exo=True)
    for options, message in (
        ({"exo": False, "assist_peak": -20.0, "assist_fade": 10}, r"assist_peak=-20.0 .* needs exo=True"),
        ({"assist_peak": 5.0, "assist_fade": 10}, r"assist_peak must be in \[-100, 0\) N·m .* got 5.0"),
        ({"assist_peak": -150.0, "assist_fade": 10}, r"got -150.0"),
        ({"assist_peak": -20.0}, r"assist_fade must be an integer >= 1 env steps, got 0"),
        ({"assist_peak": -20.0, "assist_fade": 10, "assist_hold": -1}, r"assist_hold must be .* >= 0.*-1"),
        ({"assist_peak": -20.0, "assist_fade": 2.5}, r"assist_fade must be an integer >= 1 .* got 2.5"),
        ({"assist_hold": 100}, r"assist_hold=100 needs an assist_peak"),
    ):
        with pytest.raises(ValueError, match=message):
            dataclasses.replace(base, **options)


def test_a_substep_that_turns_non_finite_never_feeds_the_next(exo_env, exo_env_fns, monkeypatch,
                                                              quick_compile):
    """A fault planted inside env 0's control step (substep 11 of 40 returns NaN velocities): no substep
    of either env is handed a non-finite carried state, env 0 ends its episode back where its control
    step began, env 1 steps as if alone."""
    reset, step = exo_env_fns
    states = [reset(jax.random.PRNGKey(k)) for k in (2, 5)]
    dt = exo_env.config.sim_dt
    t_fault = float(states[0].pipeline_state.time) + 10 * dt
    assert abs(float(states[1].pipeline_state.time) - t_fault) % dt > 0.1 * dt  # env 1 never hits it
    real_step, inputs_finite = env_lib.mjx.step, []

    def faulty_step(sys, d):
        carried = [getattr(d, f) for f in env_lib.GaitEnv.CARRIED_FIELDS]
        finite = jnp.all(jnp.stack([jnp.isfinite(x).all() for x in carried]))
        jax.debug.callback(lambda ok: inputs_finite.append(np.asarray(ok)), finite)
        nd = real_step(sys, d)
        hit = jnp.abs(d.time - t_fault) < 0.1 * dt
        return nd.replace(qvel=jnp.where(hit, jnp.nan, nd.qvel))

    monkeypatch.setattr(env_lib.mjx, "step", faulty_step)
    batch = jax.tree.map(lambda *x: jnp.stack(x), *states)
    actions = jnp.zeros((2, 27))
    out = jax.jit(jax.vmap(exo_env.step), compiler_options=quick_compile)(batch, actions)
    jax.effects_barrier()
    monkeypatch.undo()
    seen = np.concatenate([np.ravel(x) for x in inputs_finite])
    assert seen.size == 2 * exo_env.config.n_substeps and seen.all()
    np.testing.assert_array_equal(np.asarray(out.metrics["nan"]), [1.0, 0.0])
    assert float(out.done[0]) == 1.0 and float(out.reward[0]) == 0.0
    assert np.isfinite(np.asarray(out.obs["state"])).all()
    start = states[0].pipeline_state
    np.testing.assert_array_equal(np.asarray(out.pipeline_state.qpos[0]), np.asarray(start.qpos))
    assert float(out.pipeline_state.time[0]) == float(start.time)
    alone = step(states[1], actions[1])
    np.testing.assert_allclose(np.asarray(out.pipeline_state.qpos[1]), np.asarray(alone.pipeline_state.qpos),
                               atol=1e-5)


def test_batched_alpha_changes_right_forces_only(exo_env, exo_env_fns, quick_compile):
    s = exo_env_fns[0](jax.random.PRNGKey(3))  # the compiled reset (an eager one dispatches op by op)
    d = s.pipeline_state.replace(act=jnp.full(26, 0.5), ctrl=jnp.zeros(exo_env.sys.nu))
    models = jax.vmap(exo_env.with_strength)(jnp.array([1.0, 0.5]))
    forward = jax.vmap(lambda m: mjx.forward(m, d).actuator_force, in_axes=(0,))
    forces = jax.jit(forward, compiler_options=quick_compile)(models)
    forces = np.asarray(forces)[:, :26]
    np.testing.assert_allclose(forces[1, :13], 0.5 * forces[0, :13], rtol=1e-5)
    np.testing.assert_allclose(forces[1, 13:], forces[0, 13:], rtol=1e-6)
    assert np.abs(forces[0, :13]).min() > 0


def test_strength_randomization_batches_only_strength(exo_env):
    sys_v, in_axes = exo_env.strength_randomization([1.0, 0.5, 0.25])(exo_env.sys)
    assert sys_v.actuator_gainprm.shape == (3,) + exo_env.sys.actuator_gainprm.shape
    assert sys_v.body_mass.shape == exo_env.sys.body_mass.shape  # unbatched, in_axes None
    assert in_axes.actuator_biasprm == 0 and in_axes.body_mass is None
    f0 = np.asarray(sys_v.actuator_gainprm[:, :26, 2])
    np.testing.assert_allclose(f0[2, :13] / f0[0, :13], 0.25, rtol=1e-6)
    np.testing.assert_allclose(f0[2, 13:], f0[0, 13:])


@pytest.fixture(scope="module")
def half_env():
    return env_lib.make_env(exo=True, alpha=0.5)


def _right_left(env):
    ids = model_lib.muscle_ids(env.mj_model)
    return ids[:13], ids[13:]


def test_env_at_half_strength_is_weakened_once(exo_env, exo_env_fns, half_env, quick_compile):
    # 0.5 is exact in binary: weakened once, F0 is 0.5 x full strength to the bit (twice: 0.25 x); the
    # float32 mjx.Model holds those values rounded, so 0.5 x the full one's too.
    right, left = _right_left(half_env)
    for field in model_lib.STRENGTH_FIELDS:
        native = (getattr(exo_env.mj_model, field), getattr(half_env.mj_model, field))
        mjx_model = (np.asarray(getattr(exo_env.sys, field)), np.asarray(getattr(half_env.sys, field)))
        for full, half in (native, mjx_model):
            np.testing.assert_array_equal(half[right, 2], 0.5 * full[right, 2])
            np.testing.assert_array_equal(half[left, 2], full[left, 2])
            np.testing.assert_array_equal(np.delete(half, 2, axis=1), np.delete(full, 2, axis=1))
    np.testing.assert_array_equal(np.asarray(exo_env.strength()), np.ones(26))
    np.testing.assert_array_equal(np.asarray(half_env.strength()), model_lib.strength_scale(0.5))
    # The critic observes the configured scales, and the physics runs at them: from the same reset pose
    # the passive forces (act = 0) of the right leg are half the full-strength env's, the left leg's equal.
    key = jax.random.PRNGKey(3)
    full, half = exo_env_fns[0](key), jax.jit(half_env.reset, compiler_options=quick_compile)(key)
    critic = np.asarray(half.obs["critic"])
    # After the state (65) and the reference (10); compiled, XLA divides by F0 as a multiply by its
    # rounded reciprocal, so to round-off (twice or not at all would be 0.25 or 1 on the right leg).
    np.testing.assert_allclose(critic[75:101], model_lib.strength_scale(0.5), rtol=1e-6)
    f_full = np.asarray(full.pipeline_state.actuator_force)[:26]
    f_half = np.asarray(half.pipeline_state.actuator_force)[:26]
    assert np.count_nonzero(f_full[:13]) >= 4
    np.testing.assert_allclose(f_half[:13], 0.5 * f_full[:13], rtol=1e-6)
    np.testing.assert_allclose(f_half[13:], f_full[13:], rtol=1e-6)


def test_strength_is_of_full_strength_not_of_the_configured_one(exo_env, half_env):
    # with_strength(0.25) of an alpha-0.5 env is 0.25 x full strength, not 0.125 x (0.25 x the env's).
    right, left = _right_left(half_env)
    full = np.asarray(exo_env.sys.actuator_gainprm)
    quarter = half_env.with_strength(0.25)
    sys_v, _ = half_env.strength_randomization([0.25, 1.0])(half_env.sys)
    for gain in (np.asarray(quarter.actuator_gainprm), np.asarray(sys_v.actuator_gainprm[0])):
        np.testing.assert_array_equal(gain[right, 2], 0.25 * full[right, 2])
        np.testing.assert_array_equal(gain[left, 2], full[left, 2])
    # At 1 the fields are the full-strength env's, at the env's own alpha its own model's.
    own = half_env.with_strength(0.5)
    for field in model_lib.STRENGTH_FIELDS:
        np.testing.assert_array_equal(np.asarray(getattr(sys_v, field)[1]), getattr(exo_env.sys, field))
        np.testing.assert_array_equal(np.asarray(getattr(own, field)), getattr(half_env.sys, field))
    read = model_lib.read_strength(quarter.actuator_gainprm, exo_env.mj_model.actuator_gainprm, right)  # 0.25
    np.testing.assert_array_equal(np.asarray(read), np.full(13, 0.25))


def test_config_validation():
    with pytest.raises(ValueError, match="integer"):
        env_lib.EnvConfig(ctrl_dt=1 / 30, sim_dt=1 / 1000.5)
    with pytest.raises(ValueError, match="critic_obs"):
        env_lib.EnvConfig(critic_obs="everything")
    with pytest.raises(ValueError, match="impl"):
        env_lib.EnvConfig(impl="cuda")
    with pytest.raises(ValueError, match=r"\(0, 1\]"):
        env_lib.EnvConfig(alpha=1.2)
    with pytest.raises(ValueError, match=r"max_pelvis_lag must be > 0 m or null \(off\), got 0.0"):
        env_lib.EnvConfig(max_pelvis_lag=0.0)
    with pytest.raises(ValueError, match=r"max_joint_error_start must be > 0 rad or null .*got -0.1"):
        env_lib.EnvConfig(max_joint_error_start=-0.1, curriculum_steps=10)
    with pytest.raises(ValueError, match=r"curriculum_steps must be an integer >= 1 .*got 0"):
        env_lib.EnvConfig(max_joint_error_start=1.0)
    with pytest.raises(ValueError, match=r"curriculum_steps=5 needs max_joint_error_start"):
        env_lib.EnvConfig(curriculum_steps=5)
    with pytest.raises(ValueError, match="unknown env option"):
        env_lib.make_env(speed=1.0)
    with pytest.raises(ValueError, match=r"\(0, 1\]"):
        env_lib.GaitEnv.strength_randomization(object.__new__(env_lib.GaitEnv), [1.0, 0.0])


def test_the_model_steps_at_sim_dt(exo_env, monkeypatch):
    assert exo_env.mj_model.opt.timestep == exo_env.config.sim_dt == model_lib.DEFAULT_TIMESTEP
    assert "timestep" not in dataclasses.asdict(exo_env.config.model)
    built = {}

    class Built(Exception):
        pass

    def build_model(**kwargs):
        built.update(kwargs)
        raise Built

    monkeypatch.setattr(model_lib, "build_model", build_model)
    with pytest.raises(Built):
        env_lib.GaitEnv(env_lib.EnvConfig(sim_dt=1 / 600, model=model_lib.ModelOptions(iterations=2)))
    assert built["timestep"] == 1 / 600 and built["iterations"] == 2


def test_muscle_order_matches_actuators(exo_env):
    names = [exo_env.mj_model.actuator(i).name for i in range(26)]
    assert tuple(names) == model_lib.MUSCLES


def test_resolve_impl():
    # On a CPU, "auto" is always jax (warp is the choice only on an NVIDIA GPU with warp-lang).
    assert jax.default_backend() != "gpu" and env_lib.resolve_impl("auto") == "jax"
    assert env_lib.resolve_impl("warp") == "warp"
    with pytest.raises(ValueError, match=r"impl must be one of \('jax', 'warp'\) or 'auto', got 'cuda'"):
        env_lib.resolve_impl("cuda")


@pytest.mark.parametrize("knees", [(0.03, -0.3), (-0.02, 0.004), (0.05, 0.01), (-1.0, -0.5), (0.0, 0.0)])
def test_knee_stop_flags_what_native_mujoco_activates(exo_env, knees):
    import mujoco

    m = exo_env.mj_model
    d = mujoco.MjData(m)
    d.qpos[:] = m.qpos0
    for side, q in zip("rl", knees, strict=True):
        d.joint(f"knee_angle_{side}").qpos = q
    mujoco.mj_forward(m, d)
    knee_ids = {m.joint(f"knee_angle_{side}").id for side in "rl"}
    rows = (d.efc_type == mujoco.mjtConstraint.mjCNSTR_LIMIT_JOINT) & np.isin(d.efc_id, list(knee_ids))
    native = rows.sum() / 2  # share of the two knees
    assert native == sum(q > 0 for q in knees) / 2  # the extension stop is at 0 rad, margin 0
    assert float(exo_env.knee_stop(mjx.put_data(m, d))) == native

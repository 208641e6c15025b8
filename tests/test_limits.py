"""benchmarks.limits: joint-limit torques read from MuJoCo's constraint rows (native, no JAX)."""

import mujoco
import numpy as np
import pytest

from benchmarks import limits
from mjx_gait import model as model_lib

KNEES = ("knee_angle_r", "knee_angle_l")


@pytest.fixture(scope="module")
def model():
    return model_lib.build_model()


def _state(m, knee_r):
    d = mujoco.MjData(m)
    d.qpos[:] = m.qpos0
    d.qpos[2] += 1.0  # lifted: no foot contact, only limits and equalities act
    d.qpos[m.jnt_qposadr[mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_JOINT, "knee_angle_r")]] = knee_r
    return {"qpos": d.qpos[None].copy(), "qvel": np.zeros((1, m.nv)), "act": np.zeros((1, m.na)),
            "ctrl": np.zeros((1, m.nu))}


@pytest.mark.parametrize("jacobian", [mujoco.mjtJacobian.mjJAC_DENSE, mujoco.mjtJacobian.mjJAC_SPARSE])
def test_a_knee_past_its_stop_is_pushed_back_and_one_inside_is_not(jacobian):
    m = model_lib.build_model()
    m.opt.jacobian = jacobian
    inside = limits.joint_loads(m, _state(m, -1.0), KNEES)["knee_angle_r"]
    past = limits.joint_loads(m, _state(m, 0.05), KNEES)["knee_angle_r"]
    assert inside["limit_active"] == 0.0 and inside["limit_torque_mean"] == 0.0
    assert past["limit_active"] == 1.0 and past["limit_torque_mean"] < -1.0  # toward flexion
    assert past["angle_min"] == pytest.approx(0.05)


def test_limit_rows_and_the_rest_add_up_to_mujocos_constraint_force(model):
    d = mujoco.MjData(model)
    state = _state(model, 0.05)
    for key in ("qpos", "qvel", "act", "ctrl"):
        getattr(d, key)[:] = state[key][0]
    mujoco.mj_forward(model, d)
    jac = np.zeros((d.nefc, model.nv))
    if mujoco.mj_isSparse(model):
        mujoco.mju_sparse2dense(jac, d.efc_J, d.efc_J_rownnz, d.efc_J_rowadr, d.efc_J_colind)
    else:
        jac[:] = d.efc_J.reshape(d.nefc, model.nv)
    joint = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_JOINT, "knee_angle_r")
    dof = model.jnt_dofadr[joint]
    own = limits.limit_torques(model, d, [dof], [joint])[0]
    is_own = (d.efc_type == mujoco.mjtConstraint.mjCNSTR_LIMIT_JOINT) & (d.efc_id == joint)
    rest = float(jac[~is_own, dof] @ d.efc_force[~is_own])
    assert own != 0.0
    np.testing.assert_allclose(own + rest, d.qfrc_constraint[dof], rtol=1e-9, atol=1e-9)


@pytest.mark.parametrize("argv, fragment", [
    (["--checkpoint", "/no/such/run"], "--checkpoint '/no/such/run' does not exist"),
    (["--variant", "nofile.json:x"], "--variant must be FILE:NAME of an existing sweep file, got 'nofile"),
    (["--variant", "benchmarks/sweeps/coact.json:lowact", "--n-envs", "0"], "--n-envs must be a positive"),
    (["--variant", "benchmarks/sweeps/coact.json:lowact", "--seconds", "2", "--skip", "2"],
     "--skip must be in [0, --seconds=2) s, got 2.0"),
    (["--checkpoint", "results/baseline", "--shift", "nan"], "--shift must be a finite number, got nan"),
    (["--variant", "benchmarks/sweeps/coact.json:lowact", "--shift", "-0.2"],
     "--shift -0.2 needs --checkpoint"),
])
def test_bad_arguments_exit_2_naming_the_value(argv, fragment, capsys, monkeypatch):
    monkeypatch.chdir(limits.Path(limits.__file__).resolve().parent.parent)
    with pytest.raises(SystemExit) as exc:
        limits.main(argv)
    assert exc.value.code == 2 and fragment in capsys.readouterr().err


@pytest.mark.parametrize("name, fragment", [
    ("nosuch", "has no variant 'nosuch'; it has anyadapt, fresh, lowact"),
    ("anyadapt", "starts from a checkpoint: pass that checkpoint instead"),
])
def test_a_variant_must_exist_and_start_fresh(name, fragment, monkeypatch):
    monkeypatch.chdir(limits.Path(limits.__file__).resolve().parent.parent)
    with pytest.raises(SystemExit, match=fragment):
        limits.main(["--variant", f"benchmarks/sweeps/coact.json:{name}"])


def test_uniform_activation_extends_the_knee_in_proportion(model):
    """Why a fresh policy locks its knees: action 0 is 50 % activation of every muscle, and the same
    activation everywhere nets a knee extension torque over the reference's poses (vasti win), about
    linear in the level: +161-165 N·m at 0.5, +18 N·m at 0.05 (README, results/NOTES.md)."""
    from mjx_gait import reference as ref_lib

    table = ref_lib.make_reference_table(model, ref_lib.load_reference(), num_phases=100)
    d = mujoco.MjData(model)
    muscles = [mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_ACTUATOR, n) for n in model_lib.MUSCLES]
    knees = [model.jnt_dofadr[mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_JOINT, n)] for n in KNEES]
    means = {}
    for level in (0.05, 0.5):
        torques = []
        for phase in np.linspace(0, 1, 20, endpoint=False):
            d.qpos[:], d.qvel[:] = np.asarray(table.qpos_at(phase)), 0.0
            d.act[:] = 0.0
            d.act[model.actuator_actadr[muscles]] = level
            d.ctrl[:] = 0.0
            d.ctrl[muscles] = level
            mujoco.mj_forward(model, d)
            torques.append(d.qfrc_actuator[knees])
        means[level] = np.mean(torques, axis=0)
    assert np.all(means[0.5] > 150.0) and np.all(means[0.05] > 10.0)
    np.testing.assert_allclose(means[0.5] / means[0.05], 10.0, rtol=0.15)


def test_a_head_shift_moves_every_mean_action_through_the_tanh_and_leaves_the_input_alone():
    import jax

    from mjx_gait import networks

    # 11 Dense layers: the head is hidden_10, which sorts before hidden_2 as text.
    nets = networks.make_ppo_networks(5, 3, {"human": 4}, {"human": (8,) * 10}, (8,),
                                      initial_mean={"human": 0.3})
    params = {"human": nets.actors["human"].init(jax.random.PRNGKey(0))}
    obs = jax.random.normal(jax.random.PRNGKey(1), (6, 5))
    before, _ = nets.actors["human"].apply(params["human"], obs)
    shifted = limits.shift_head(params, -0.5)
    after, _ = nets.actors["human"].apply(shifted["human"], obs)
    np.testing.assert_allclose(after, np.tanh(np.arctanh(before) - 0.5), rtol=1e-5, atol=1e-6)
    again, _ = nets.actors["human"].apply(params["human"], obs)
    np.testing.assert_array_equal(again, before)  # the caller's params are untouched


def test_mirror_residuals_are_the_ppo_mirror_loss_of_the_committed_baseline():
    """benchmarks.limits' mirror measure and `ppo`'s mirror loss, two code paths, on the committed
    baseline's networks at the observations of reference states (no MJX compiled)."""
    import dataclasses

    import jax
    import jax.numpy as jnp

    from mjx_gait import checkpoint, ppo
    from mjx_gait import env as env_lib

    root = limits.Path(limits.__file__).resolve().parent.parent
    net = checkpoint.restore_networks(root / "results/baseline_311")
    env = env_lib.GaitEnv(dataclasses.replace(net.run_config.env, impl="jax"))
    size = env.observation_size
    rng = np.random.default_rng(0)
    # Observations near the normalizer's mean, so that the networks see the inputs they were trained on.
    mean, std = net.normalizer.mean, net.normalizer.std
    obs = {k: (np.asarray(mean[k]) + np.asarray(std[k]) * rng.normal(size=(64, *size[k]))).astype(np.float32)
           for k in size}
    got = limits.mirror_residuals(env, net.run_config.ppo, net.params, net.normalizer, obs)
    config = dataclasses.replace(net.run_config.ppo, mirror_coef=1.0)
    loss_fn = ppo.make_loss_fn(ppo.make_networks(env, config), config, env.mirror_maps())
    zeros = jnp.zeros(64)
    batch = ppo.PPOBatch(observation={k: jnp.asarray(v) for k, v in obs.items()},
                         raw_action={a: jnp.zeros((64, len(i))) for a, i in env.agent_actions.items()},
                         log_prob={a: zeros for a in env.agent_actions}, value=zeros, advantage=zeros,
                         value_target=zeros)
    _, metrics = jax.jit(loss_fn)(net.params, batch, net.normalizer)
    assert got["loss"] == pytest.approx(float(metrics["loss/mirror/human"]), rel=1e-4)
    assert got["loss"] > 0.1  # the baseline is far from symmetric (3.4 over its own rollout, NOTES.md)
    diff = got["excitation_difference"]
    assert list(diff) == list(model_lib.MUSCLES) and all(0.0 <= v <= 1.0 for v in diff.values())


def test_tracking_shortfall_is_the_hand_computed_share_of_eq_4a():
    errors = np.array([[0.5, 0.0, 0.1], [0.0, 0.0, -0.1]])
    out = limits.tracking_shortfall(errors, (2.0, 1.0, 1.0), 8.0, ["a", "b", "c"])
    loss_a = 0.5 * (1 - (np.exp(-8 * 0.25) + 1) / 2)
    loss_c = 0.25 * (1 - np.exp(-8 * 0.01))
    assert out["kernel_mean"] == pytest.approx(1 - loss_a - loss_c)
    assert out["angles"]["a"]["share"] == pytest.approx(loss_a / (loss_a + loss_c))
    assert out["angles"]["b"]["share"] == 0.0
    assert out["angles"]["a"]["rms"] == pytest.approx(np.sqrt(0.125))
    assert out["angles"]["c"]["rms"] == pytest.approx(0.1)
    perfect = limits.tracking_shortfall(np.zeros((2, 3)), (1.0, 1.0, 1.0), 8.0, ["a", "b", "c"])
    assert perfect["kernel_mean"] == 1.0 and all(a["share"] == 0.0 for a in perfect["angles"].values())


def test_the_cli_on_the_committed_baseline_writes_its_tables(tmp_path, capsys, quick_compile):
    """One short rollout end to end (compiles the env step once): the recorded batch reaches every table."""
    from mjx_gait import reward as reward_lib

    root = limits.Path(limits.__file__).resolve().parent.parent
    result = limits.main(["--checkpoint", str(root / "results/baseline_311"), "--n-envs", "2",
                          "--seconds", "0.4", "--skip", "0", "--out", str(tmp_path)],
                         compiler_options=quick_compile)  # LLVM -O0 (tests/conftest.py): 12 steps
    assert result["n_states"] == 2 * 12  # 0.4 s at 30 Hz, both envs upright this early
    tracking = result["tracking"]
    assert tuple(tracking["angles"]) == reward_lib.QPOS_TERMS
    assert sum(a["share"] for a in tracking["angles"].values()) == pytest.approx(1.0)
    assert 0.0 < tracking["kernel_mean"] < 1.0
    # The baseline's knees reach their straight stop within 0.4 s of a reset (results/baseline_limits).
    assert result["joints"]["knee_angle_r"]["angle_max"] > -0.05
    text = (tmp_path / "limits.md").read_text()
    assert "Eq. 4a's kernel" in text and "| knee_angle_l |" in text and text in capsys.readouterr().out
    assert limits.json.loads((tmp_path / "limits.json").read_text())["tracking"] == tracking

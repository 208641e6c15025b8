"""The left-right mirror maps (`mjx_gait.symmetry`) against native MuJoCo, the env's observation, and the
PPO mirror-symmetry loss.

The physics check: for a mirror-symmetric model, stepping the mirror image of a state with the mirrored
excitation gives the mirror image of the stepped state. myo-sim's myolegs26 is symmetric but for a few
local offsets (pinned below), so the check runs on a copy with those mirrored from the right side; that
separates the maps (exact to rounding there) from the model's own asymmetry, measured on the stock model.
"""

import copy
import dataclasses
import functools

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
import pytest
from mujoco import mjx

from mjx_gait import networks, ppo, reference, symmetry
from mjx_gait.config import RunConfig
from mjx_gait.env import EnvConfig, make_env, put_model

# myo-sim myolegs26's local offsets (m) whose left value is not the mirror image of the right one:
# (body, field, component) -> (right, left). Mirror images would have left = -right in these components.
# The last three are the 1 g bodies of moving path points, whose pos and ipos agree.
STOCK_ASYMMETRIES = {
    ("toes_{s}", "body_ipos", 2): (-0.0175, -0.0175),
    **{(body, field, 2): values
       for body, values in (("vasti_{s}_vas_int_{s}-P4", (0.001799, 0.001799)),
                            ("hamstrings_{s}_semimem_{s}-P2", (-0.01957, 0.01891)),
                            ("rect_fem_{s}_rect_fem_{s}-P3", (0.001399, -0.001401)))
       for field in ("body_pos", "body_ipos")},
}
BODY = mujoco.mjtObj.mjOBJ_BODY


@pytest.fixture(scope="module")
def env():
    return make_env(exo=False)


@pytest.fixture(scope="module")
def mirror(env):
    return symmetry.ModelMirror(env.mj_model)


def _local_reflections(model, mirror) -> dict[int, np.ndarray]:
    """Per body b: the matrix taking a vector in b's frame to the mirror image's, in the partner's frame
    (standing pose, facing +x). For the root and unpaired bodies it is their own local reflection."""
    data = mujoco.MjData(model)
    data.qpos[:] = model.qpos0
    data.qpos[3:7] = mirror.facing
    mujoco.mj_kinematics(model, data)
    out = {}
    for b in range(model.nbody):
        k = symmetry._partner(model, BODY, b, strict=False)
        if k < 0:
            continue
        out[b] = data.xmat[k].reshape(3, 3).T @ symmetry.REFLECT @ data.xmat[b].reshape(3, 3)
    return out


def _inertia_tensor(model, b: int) -> np.ndarray:
    rot = np.zeros(9)
    mujoco.mju_quat2Mat(rot, model.body_iquat[b])
    rot = rot.reshape(3, 3)
    return rot @ np.diag(model.body_inertia[b]) @ rot.T


def _asymmetries(model, mirror, tol=1e-9) -> list[tuple[int, str, float]]:
    """(body id, field, largest error) where a left body's local pos, ipos or mass is not the mirror image
    of its right partner's, an unpaired body's centre of mass or inertia is not mirror symmetric, or a sided
    body has no partner ("partner", its mass)."""
    reflect = _local_reflections(model, mirror)
    found = []
    for b in range(1, model.nbody):
        k = symmetry._partner(model, BODY, b, strict=False)
        if k < 0:
            found.append((b, "partner", float(model.body_mass[b])))
            continue
        if k == b:
            if model.body_mass[b] == 0:
                continue
            err = float(np.abs(reflect[b] @ model.body_ipos[b] - model.body_ipos[b]).max())
            if err > tol:
                found.append((b, "body_ipos", err))
            inertia = _inertia_tensor(model, b)
            err = float(np.abs(reflect[b] @ inertia @ reflect[b].T - inertia).max())
            if err > tol * max(1.0, np.abs(inertia).max()):
                found.append((b, "body_inertia", err))
            continue
        if symmetry._SIDE.search(mujoco.mj_id2name(model, BODY, b)).group(1) != "r":
            continue
        for field, frame in (("body_pos", reflect[model.body_parentid[b]]), ("body_ipos", reflect[b])):
            err = float(np.abs(frame @ getattr(model, field)[b] - getattr(model, field)[k]).max())
            if err > tol:
                found.append((b, field, err))
        if abs(model.body_mass[b] - model.body_mass[k]) > tol:
            found.append((b, "body_mass", abs(model.body_mass[b] - model.body_mass[k])))
    return found


def _symmetrized(model, mirror):
    """A copy whose left bodies' local pos and ipos are the mirror images of the right ones', unpaired
    bodies' centres of mass and inertia mirror symmetric, and the one partner-less body without mass."""
    model = copy.deepcopy(model)
    reflect = _local_reflections(model, mirror)
    for b, field, _ in _asymmetries(model, mirror):
        k = symmetry._partner(model, BODY, b, strict=False)
        if field == "partner":
            model.body_mass[b], model.body_inertia[b] = 0.0, 0.0
        elif k == b and field == "body_ipos":
            model.body_ipos[b] = 0.5 * (model.body_ipos[b] + reflect[b] @ model.body_ipos[b])
        elif k == b:  # the inertia tensor: its mirror-symmetric part, in its principal axes
            inertia = _inertia_tensor(model, b)
            moments, axes = np.linalg.eigh(0.5 * (inertia + reflect[b] @ inertia @ reflect[b].T))
            axes[:, 2] *= np.linalg.det(axes)
            model.body_inertia[b] = moments
            mujoco.mju_mat2Quat(model.body_iquat[b], axes.ravel())
        else:
            frame = reflect[model.body_parentid[b]] if field == "body_pos" else reflect[b]
            getattr(model, field)[k] = frame @ getattr(model, field)[b]
    # What the compiler derived from the geometry: tendon and actuator lengths at qpos0, and the inverse
    # weights that scale every constraint's softness.
    mujoco.mj_setConst(model, mujoco.MjData(model))
    assert [field for _, field, _ in _asymmetries(model, mirror)] == ["partner"]
    return model


def _gait_state(env, phase: float, seed: int):
    """Reference pose and velocity at `phase`, random activations and excitations (float64, native)."""
    rng = np.random.default_rng(seed)
    qpos = np.asarray(env._table.qpos_at(phase), np.float64)
    qvel = np.asarray(env._table.qvel_at(phase), np.float64) * env._rho
    return qpos, qvel, rng.uniform(0.0, 1.0, env.mj_model.na), rng.uniform(0.0, 1.0, env.mj_model.nu)


def test_names_and_signs_follow_the_model(mirror):
    assert symmetry.mirror_name("rect_fem_r_rect_fem_r-P3_x") == "rect_fem_l_rect_fem_l-P3_x"
    assert symmetry.mirror_name("hip_rotation_l") == "hip_rotation_r"
    assert symmetry.mirror_name("pelvis") == "pelvis"
    # Derived from the joint axes: hip adduction and rotation (as reference.MIRROR_SIGNS says) and the
    # medio-lateral (z) slides of the moving path points turn sign; everything else keeps it.
    flipped = {n for n, s in mirror.joint_signs.items() if s == -1.0}
    expected = {f"{j}_{s}" for s in "rl" for j in reference.MIRROR_SIGNS}
    expected |= {f"gastroc_{s}_med_gas_{s}-P2_z" for s in "rl"}
    expected |= {f"iliopsoas_{s}_psoas_{s}-P3_z" for s in "rl"}
    assert flipped == expected
    assert set(mirror.joint_signs.values()) == {1.0, -1.0}
    assert len(mirror.joint_signs) == mirror.model.njnt - 1
    for m in (mirror.ctrl, mirror.act, mirror._joint_q, mirror._joint_v, symmetry.human_action_map()):
        assert m.is_involution()
    plain, heading = (symmetry.observation_map(mirror, observe_heading=h) for h in (False, True))
    assert plain.size == 65 and heading.size == 67 and heading.is_involution()
    np.testing.assert_array_equal(heading.perm[:65], plain.perm)
    np.testing.assert_array_equal(heading.sign[:65], plain.sign)
    assert heading.perm[65:].tolist() == [65, 66] and heading.sign[65:].tolist() == [1.0, -1.0]  # cos, sin
    # The root's angular velocity: its local x is the pelvis's lateral axis (pitch keeps its sign).
    assert mirror.omega_map() == symmetry.SignedPermutation(np.arange(3), np.array([1.0, -1.0, -1.0]))
    rng = np.random.default_rng(0)
    q, v = rng.normal(size=mirror.model.nq), rng.normal(size=mirror.model.nv)
    q[3:7] /= np.linalg.norm(q[3:7])
    back = mirror.qpos(mirror.qpos(q))
    back[3:7] *= np.sign(back[3] * q[3])  # q and -q are one rotation
    np.testing.assert_allclose(back, q, atol=1e-12)
    np.testing.assert_allclose(mirror.qvel(mirror.qvel(v)), v, atol=1e-12)


def test_signed_permutation_rejects_what_is_not_one():
    with pytest.raises(ValueError, match="permutation of 0..2"):
        symmetry.SignedPermutation(np.array([0, 0, 1]), np.ones(3))
    with pytest.raises(ValueError, match="not a signed permutation"):
        symmetry._as_signed_permutation(np.array([[0.6, 0.8], [-0.8, 0.6]]), "a rotation")


def test_stock_model_asymmetries_are_the_known_few(env, mirror):
    m = env.mj_model
    found = {(b, field): err for b, field, err in _asymmetries(m, mirror)}
    # One right body without a left partner: a 1 g marker on the chest, no joint, no muscle.
    expected = {(m.body("chest_r").id, "partner")}
    assert found[m.body("chest_r").id, "partner"] == pytest.approx(0.001)
    for (base, field, i), (right, left) in STOCK_ASYMMETRIES.items():
        b_r, b_l = (mujoco.mj_name2id(m, BODY, base.format(s=s)) for s in "rl")
        assert getattr(m, field)[b_r][i] == pytest.approx(right, abs=1e-9)
        assert getattr(m, field)[b_l][i] == pytest.approx(left, abs=1e-9)
        expected.add((b_r, field))
    # The neck and head: centres of mass 0.29 and 0.03 mm off the sagittal plane, products of inertia
    # within 0.1 % of the largest entry.
    for name, ipos_error, inertia_error in (("neck", 3e-4, 1e-6), ("head", 3e-5, 1e-5)):
        b = m.body(name).id
        assert found.get((b, "body_ipos"), 0.0) < ipos_error
        assert found.get((b, "body_inertia"), 0.0) < inertia_error
        expected |= {(b, "body_ipos"), (b, "body_inertia")} & set(found)
    assert set(found) == expected


@pytest.mark.parametrize("lift", [0.3, 0.0], ids=["in-the-air", "with-contact"])
def test_native_physics_commutes_with_the_mirror(env, mirror, lift):
    """40 physics steps (one control step) of a reference state with random activations and excitations,
    and of its mirror image: mirror images of each other to rounding (1e-7) on the symmetrized model. On the
    stock model the few asymmetric offsets part them by 0.27 rad/s in the air and 1.9 rad/s with contact
    (this host, 2026-12-21)."""
    qpos, qvel, act, ctrl = _gait_state(env, 0.3, seed=1)
    qpos[2] += lift

    def divergence(model):
        m = symmetry.ModelMirror(model)
        d1, d2 = mujoco.MjData(model), mujoco.MjData(model)
        d1.qpos[:], d1.qvel[:], d1.act[:], d1.ctrl[:] = qpos, qvel, act, ctrl
        d2.qpos[:], d2.qvel[:] = m.qpos(qpos), m.qvel(qvel)
        d2.act[:], d2.ctrl[:] = m.act(act), m.ctrl(ctrl)
        for _ in range(env.config.n_substeps):
            mujoco.mj_step(model, d1)
            mujoco.mj_step(model, d2)
        ncon = (d1.ncon, d2.ncon)
        return np.abs(m.qpos(d1.qpos) - d2.qpos).max(), np.abs(m.qvel(d1.qvel) - d2.qvel).max(), ncon

    dq, dv, ncon = divergence(_symmetrized(env.mj_model, mirror))
    assert ncon[0] == ncon[1] and (ncon[0] > 0) == (lift == 0.0)
    assert dq < 1e-7 and dv < 1e-6, (dq, dv)
    _, dv_stock, _ = divergence(env.mj_model)
    print(f"lift {lift}: symmetrized {dq:.1e} rad, {dv:.1e} rad/s; stock {dv_stock:.2e} rad/s")
    assert dv_stock > 1e3 * max(dv, 1e-12)


def test_env_observation_commutes_with_the_mirror(env, mirror, quick_compile):
    """`GaitEnv`'s observation of the mirror image of a state half a cycle on is `mirror_maps()["obs"]` of
    the state's observation (MJX, float32, the symmetrized model: contact forces included)."""
    sym = _symmetrized(env.mj_model, mirror)
    sym_env = copy.copy(env)
    sym_env.mj_model, sym_env.sys = sym, put_model(sym, "jax")
    obs_map = env.mirror_maps()["obs"]

    @functools.partial(jax.jit, compiler_options=quick_compile)  # LLVM -O0 (tests/conftest.py)
    def observe(qpos, qvel, act, time):
        data = sym_env.make_data().replace(qpos=qpos, qvel=qvel, act=act, time=time)
        return sym_env._observation(mjx.forward(sym_env.sys, data), jnp.zeros(()))["state"]

    qpos, qvel, act, _ = _gait_state(env, 0.3, seed=2)
    qpos[2] -= 0.01  # into the floor: both toes touch it, with different forces
    time = 0.3 * env.cycle_time
    obs = np.asarray(observe(qpos, qvel, act, time))
    obs_m = np.asarray(observe(mirror.qpos(qpos), mirror.qvel(qvel), mirror.act(act),
                               time + 0.5 * env.cycle_time))
    toes_l, toes_r = obs[60], obs[62]  # contact force / body weight
    assert min(toes_l, toes_r) > 0.3 and abs(toes_l - toes_r) > 0.3  # the check is not vacuous
    np.testing.assert_allclose(obs_m, obs_map(obs), atol=2e-4, rtol=2e-4)
    assert np.abs(obs_m - obs).max() > 0.1  # and the map moved something


def _toy_networks(obs_size=4, action_size=2):
    return networks.make_ppo_networks(obs_size, obs_size, {"human": action_size}, {"human": (8,)}, (8,))


def test_mirror_loss_is_the_hand_computed_one_and_trains_towards_symmetry():
    maps = {"obs": symmetry.SignedPermutation(np.array([1, 0, 2, 3]), np.array([1.0, 1.0, -1.0, 1.0])),
            "actions": {"human": symmetry.SignedPermutation(np.array([1, 0]), np.ones(2))}}
    nets = _toy_networks()
    config = dataclasses.replace(ppo.PRESETS["tiny"], mirror_coef=0.7, normalize_observations=False)
    params = nets.init(jax.random.PRNGKey(0))
    # Away from the small-output init, so that the actor is far from symmetric.
    leaves, tree = jax.tree.flatten(params)
    keys = jax.random.split(jax.random.PRNGKey(2), len(leaves))
    noisy = [x + 0.5 * jax.random.normal(k, x.shape) for x, k in zip(leaves, keys, strict=True)]
    params = jax.tree.unflatten(tree, noisy)
    obs = jax.random.normal(jax.random.PRNGKey(1), (32, 4))
    batch = ppo.PPOBatch(
        observation={"state": obs, "critic": obs},
        raw_action={"human": jnp.zeros((32, 2))},
        log_prob={"human": jnp.zeros(32)},
        value=jnp.zeros(32),
        advantage=jnp.zeros(32),
        value_target=jnp.zeros(32),
    )
    loss_fn = ppo.make_loss_fn(nets, config, maps)
    plain_fn = ppo.make_loss_fn(nets, dataclasses.replace(config, mirror_coef=0.0), maps)
    loss, metrics = loss_fn(params, batch, None)
    plain, _ = plain_fn(params, batch, None)
    mean, _ = nets.actors["human"].apply(params["human"], obs)
    mean_m, _ = nets.actors["human"].apply(params["human"], obs[:, [1, 0, 2, 3]] * jnp.array([1, 1, -1, 1.0]))
    hand = float(jnp.mean(jnp.sum((mean - mean_m[:, ::-1]) ** 2, axis=1)))
    assert float(metrics["loss/mirror/human"]) == pytest.approx(hand, rel=1e-5)
    assert hand > 1e-3
    assert float(loss) == pytest.approx(float(plain) + 0.7 * hand, rel=1e-5)
    # Gradient steps on the loss alone make the actor symmetric.
    grad = jax.jit(jax.grad(lambda p: loss_fn(p, batch, None)[1]["loss/mirror/human"]))
    p = params
    for _ in range(300):
        p = jax.tree.map(lambda x, g: x - 0.05 * g, p, grad(p))
    assert float(loss_fn(p, batch, None)[1]["loss/mirror/human"]) < 0.05 * hand


def test_mirror_loss_is_refused_where_it_would_bias_the_study():
    walk = dataclasses.replace(ppo.PRESETS["walk"], mirror_coef=1.0)
    RunConfig(stage="baseline", env=EnvConfig(), ppo=walk)
    for stage, env_config in (("weakness", EnvConfig(alpha=0.5)), ("exo", EnvConfig(exo=True, alpha=0.5))):
        with pytest.raises(ValueError, match=r"mirror_coef=1\.0 in stage '" + stage):
            RunConfig(stage=stage, env=env_config, ppo=walk)
    with pytest.raises(ValueError, match=r"mirror_coef=-0\.1; must be >= 0"):
        dataclasses.replace(ppo.PRESETS["walk"], mirror_coef=-0.1)


def test_the_cli_keeps_the_mirror_loss_to_the_baseline(tmp_path):
    from mjx_gait import train

    parser = train.build_parser()
    args = parser.parse_args(["--study", "--ppo", "mirror_coef=0.5", "--output-dir", str(tmp_path)])
    _, plan = train._study_from_args(args)
    assert [(name, run.ppo.mirror_coef) for name, run in plan] == [
        ("baseline", 0.5), ("weakness_0.75", 0.0), ("weakness_0.50", 0.0), ("weakness_0.25", 0.0),
        ("exo_0.50", 0.0)]
    args = parser.parse_args(["--stage", "weakness", "--ppo", "mirror_coef=0.5", "--init-checkpoint", "x"])
    refused = r"mirror_coef=0\.5 in stage 'weakness'.*only in stage 'baseline'"
    with pytest.raises(train.RunError, match=refused):
        train._make_run_config(args, train._ppo_config(args, 2048), "weakness", 0.5, False, "x")


def test_the_mirror_loss_needs_a_mirror_map_of_the_policy_observation(env):
    from toy_env import ToyReachEnv  # no mirror_maps

    walk = dataclasses.replace(ppo.PRESETS["tiny"], mirror_coef=1.0)
    with pytest.raises(ValueError, match=r"mirror_coef=1\.0 needs an env with mirror_maps\(\)"):
        ppo.make_ppo(ToyReachEnv(), walk, episode_length=10)
    critic = dataclasses.replace(walk, policy_obs_key="critic")
    sizes = r"mirror map is of a 65-D observation, policy_obs_key='critic' is 102-D"
    with pytest.raises(ValueError, match=sizes):
        ppo.make_ppo(env, critic)

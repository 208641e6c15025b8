"""Model facts: muscles, exoskeleton, weakness scaling and contacts of `mjx_gait.model`."""

import dataclasses

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
import pytest

from mjx_gait import build_model
from mjx_gait import model as model_lib


@pytest.fixture(scope="module")
def plain():
    return build_model()


@pytest.fixture(scope="module")
def exo():
    return build_model(exo=True)


def _actuators(m):
    return [m.actuator(i).name for i in range(m.nu)]


def test_muscles_and_structure(plain):
    names = _actuators(plain)
    assert names == list(model_lib.MUSCLES)
    assert len(names) == 26
    for base in ("abd", "add", "hamstrings", "bifemsh", "edl", "fdl", "glutmax", "iliopsoas", "rectfem",
                 "vasti", "gastroc", "soleus", "tibant"):
        assert f"{base}_r" in names and f"{base}_l" in names
    assert (plain.nq, plain.nv) == (47, 46)
    assert plain.jnt_type[0] == mujoco.mjtJoint.mjJNT_FREE
    assert plain.opt.timestep == pytest.approx(1 / 1200)
    assert plain.opt.solver == mujoco.mjtSolver.mjSOL_NEWTON
    assert plain.opt.jacobian == mujoco.mjtJacobian.mjJAC_DENSE
    assert plain.body_mass.sum() == pytest.approx(78.09, abs=0.01)  # myolegs26's own mass
    # No sensor MJX cannot run (jointlimitfrc, touch) is left.
    assert {int(t) for t in plain.sensor_type} == {int(mujoco.mjtSensor.mjSENS_CONTACT)}


def test_exo_only_when_asked(plain, exo):
    assert model_lib.EXO_ACTUATOR not in _actuators(plain)
    i = exo.actuator(model_lib.EXO_ACTUATOR).id
    assert exo.nu == 27
    assert exo.joint(exo.actuator_trnid[i, 0]).name == "ankle_angle_r"
    np.testing.assert_allclose(exo.actuator_ctrlrange[i], [-1.0, 0.0])
    assert exo.actuator_ctrllimited[i]
    assert exo.actuator_gear[i, 0] == pytest.approx(100.0)
    # ctrl -1 adds -100 N·m at the ankle (plantarflexion) on top of the muscles' passive forces.
    ankle = exo.jnt_dofadr[exo.joint("ankle_angle_r").id]
    torque = []
    for ctrl in (0.0, -1.0):
        d = mujoco.MjData(exo)
        d.ctrl[i] = ctrl
        mujoco.mj_forward(exo, d)
        torque.append(d.qfrc_actuator[ankle])
    assert torque[1] - torque[0] == pytest.approx(-100.0)
    assert exo.body_mass.sum() - plain.body_mass.sum() == pytest.approx(1.165, abs=1e-9)
    cuff = exo.body(model_lib.EXO_BODY)
    assert exo.body(int(exo.body_parentid[cuff.id])).name == "tibia_r"  # on the right shank


def test_alpha_scales_right_leg_only(plain):
    weak = build_model(alpha=0.5)
    ids = model_lib.muscle_ids(plain)
    ratio_gain = weak.actuator_gainprm[ids, 2] / plain.actuator_gainprm[ids, 2]
    ratio_bias = weak.actuator_biasprm[ids, 2] / plain.actuator_biasprm[ids, 2]
    np.testing.assert_allclose(ratio_gain[:13], 0.5)
    np.testing.assert_allclose(ratio_gain[13:], 1.0)
    np.testing.assert_allclose(ratio_bias, ratio_gain)
    # Everything else about the muscles is unchanged.
    mask = np.ones(10, bool)
    mask[2] = False
    np.testing.assert_array_equal(weak.actuator_gainprm[:, mask], plain.actuator_gainprm[:, mask])


def test_alpha_mapping_per_muscle(plain):
    m = build_model(alpha={"soleus_r": 0.3, "gastroc_l": 0.8})
    ratio = m.actuator_gainprm[:, 2] / plain.actuator_gainprm[:, 2]
    expect = np.ones(26)
    expect[model_lib.MUSCLES.index("soleus_r")] = 0.3
    expect[model_lib.MUSCLES.index("gastroc_l")] = 0.8
    np.testing.assert_allclose(ratio, expect)


def test_alpha_is_applied_once_to_f_max_exactly(plain, exo):
    # 0.5 and 0.25 are exact in binary, so once is 0.5 x F0 to the bit (twice would be 0.25 x F0).
    ids = model_lib.muscle_ids(exo)
    weak = build_model(exo=True, alpha={"soleus_r": 0.5, "gastroc_l": 0.25})
    expect = np.ones(26)
    expect[model_lib.MUSCLES.index("soleus_r")] = 0.5
    expect[model_lib.MUSCLES.index("gastroc_l")] = 0.25
    for field in model_lib.STRENGTH_FIELDS:
        full, got = getattr(exo, field), getattr(weak, field)
        np.testing.assert_array_equal(got[ids, 2], expect * full[ids, 2])
        got = got.copy()
        got[ids, 2] = full[ids, 2]
        np.testing.assert_array_equal(got, full)  # the exo actuator and every other column untouched
    np.testing.assert_array_equal(model_lib.read_strength(weak.actuator_gainprm, exo.actuator_gainprm, ids),
                                  expect)


def test_strength_params_by_hand():
    # Two actuators of three are "muscles" (ids 2 and 0); only column 2 (F0) scales.
    gain = np.arange(30.0).reshape(3, 10)
    bias = -gain
    ids, scale = np.array([2, 0]), np.array([0.5, 0.25])
    expect = gain.copy()
    expect[2, 2] = 22.0 * 0.5  # 11
    expect[0, 2] = 2.0 * 0.25  # 0.5
    for xp in (np, jnp):
        g, b = model_lib.strength_params(gain, bias, scale, ids, xp=xp)
        np.testing.assert_array_equal(np.asarray(g), expect)
        np.testing.assert_array_equal(np.asarray(b), -expect)
        np.testing.assert_array_equal(np.asarray(model_lib.read_strength(g, gain, ids)), scale)
    traced = jax.jit(lambda s: model_lib.strength_params(gain, bias, s, ids, xp=jnp)[0])(jnp.asarray(scale))
    np.testing.assert_array_equal(np.asarray(traced), expect)


def test_right_leg_scale_numpy_and_traced():
    expect = np.r_[np.full(13, 0.3), np.ones(13)]
    np.testing.assert_array_equal(model_lib.right_leg_scale(0.3), expect)
    np.testing.assert_array_equal(model_lib.strength_scale(0.3), expect)
    traced = jax.jit(lambda a: model_lib.right_leg_scale(a, jnp))(jnp.float32(0.3))
    np.testing.assert_array_equal(np.asarray(traced), expect.astype(np.float32))


@pytest.mark.parametrize("bad", [0.0, -0.1, 1.5, float("nan"), "weak", None])
def test_bad_alpha_rejected(bad):
    with pytest.raises(ValueError, match=r"\(0, 1\]"):
        model_lib.strength_scale(bad)


def test_bad_muscle_name_rejected():
    with pytest.raises(ValueError, match="soleus_x"):
        model_lib.strength_scale({"soleus_x": 0.5})
    with pytest.raises(ValueError, match="unknown model option"):
        build_model(timestpe=0.001)


def test_the_physics_step_is_an_argument_not_a_model_option(plain):
    # One source: the env's EnvConfig.sim_dt is passed as build_model's timestep (ModelOptions has none).
    assert "timestep" not in {f.name for f in dataclasses.fields(model_lib.ModelOptions)}
    with pytest.raises(TypeError, match="timestep"):
        model_lib.ModelOptions(timestep=0.001)
    assert plain.opt.timestep == model_lib.DEFAULT_TIMESTEP
    assert build_model(timestep=1 / 600).opt.timestep == pytest.approx(1 / 600)
    with pytest.raises(ValueError, match=r"timestep must be in \(0, 0.01\] s, got 0.02"):
        build_model(timestep=0.02)


def test_contacts_are_fitted_spheres(plain):
    colliding = [i for i in range(plain.ngeom) if plain.geom_contype[i] or plain.geom_conaffinity[i]]
    kinds = {plain.geom(i).name: int(plain.geom_type[i]) for i in colliding}
    assert kinds.pop("floor") == mujoco.mjtGeom.mjGEOM_PLANE
    assert len(kinds) == 8 and set(kinds.values()) == {int(mujoco.mjtGeom.mjGEOM_SPHERE)}
    assert plain.npair == 0 and np.all(plain.geom_margin == 0)
    d = mujoco.MjData(plain)
    mujoco.mj_kinematics(plain, d)
    for side in "rl":
        # The heel sphere's lowest point is the lowest calcaneus vertex near the heel (the fit's definition).
        g = plain.geom(f"contact_heel_{side}")
        verts = model_lib._mesh_vertices_in_body(plain, f"calcn_{side}_geom_1")
        region = verts[(verts[:, 0] >= -0.01) & (verts[:, 0] <= 0.04)]
        assert g.pos[1] - g.size[0] == pytest.approx(region[:, 1].min(), abs=1e-9)
    with pytest.raises(ValueError, match="iterations"):
        build_model(iterations=0)


def test_leg_collisions_option():
    m = build_model(leg_collisions=True)
    assert m.geom("shank_capsule_r").contype == 2 and m.geom("shank_capsule_l").conaffinity == 2


@pytest.mark.parametrize("alpha", [1.0, 0.25])
def test_the_right_knee_can_flex_as_far_and_as_fast_as_the_reference_swing(alpha):
    """The baseline policy walks with straight knees (results/NOTES.md): this shows that it is a learned
    choice, not a limit of the muscles. From the reference pose where the right knee passes -0.3 rad into
    swing (phase ~0.57), pelvis held, full activation of the right knee flexors (hamstrings, bifemsh,
    gastroc) bends the knee past the reference's peak swing flexion (-1.06 rad) within the time the
    reference takes to get there (0.22 s at 1.25 m/s), also at a quarter strength; without activation
    the leg swings only part of the way."""
    from mjx_gait import reference as reference_lib

    ref = reference_lib.load_reference()
    m = model_lib.build_model(alpha=alpha)
    table = reference_lib.make_reference_table(m, ref, num_phases=200)
    phases = np.linspace(0.0, 1.0, 201)[:-1]
    knee = np.array([float(ref.qpos(p)[ref.joint_names.index("knee_angle_r")]) for p in phases])
    peak = int(np.argmin(knee))
    start = max(i for i in range(1, peak) if knee[i] < -0.3 <= knee[i - 1])
    rho = float(ref.speed_scale(1.25))
    t_peak = (phases[peak] - phases[start]) * ref.period / rho
    assert knee[peak] < -1.0 and 0.1 < t_peak < 0.4
    adr = m.jnt_qposadr[mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_JOINT, "knee_angle_r")]

    def deepest_flexion(muscles) -> float:
        d = mujoco.MjData(m)
        d.qpos[:] = np.asarray(table.qpos_at(phases[start]))
        d.qvel[:] = np.asarray(table.qvel_at(phases[start])) * rho
        mujoco.mj_forward(m, d)
        root = d.qpos[:7].copy()
        for name in muscles:
            d.ctrl[model_lib.MUSCLES.index(name)] = 1.0
        deepest = 0.0
        for _ in range(int(round(t_peak / m.opt.timestep))):
            mujoco.mj_step(m, d)
            d.qpos[:7], d.qvel[:6] = root, 0.0
            deepest = min(deepest, float(d.qpos[adr]))
        return deepest

    assert deepest_flexion(["hamstrings_r", "bifemsh_r", "gastroc_r"]) < knee[peak] - 0.2
    assert deepest_flexion([]) > knee[peak] + 0.1

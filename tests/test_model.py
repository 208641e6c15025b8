"""Model facts: muscles, exoskeleton, weakness scaling and contacts of `mjx_gait.model`."""

import dataclasses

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

"""Tests of mjx_gait.reference (built-in reference, retiming, JSON, forward kinematics) and of
mjx_gait.reference_import (file import/export, the CLI), whose names stay reachable from
mjx_gait.reference."""

import json
import math
import os
import subprocess
import sys
import warnings
from pathlib import Path

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
import pytest

from mjx_gait import reference as R
from mjx_gait import reference_import
from mjx_gait._assets import asset_path

SOURCE_CSV = Path(__file__).resolve().parents[2] / "shared/data/normative/myosuite_sample_gait_cycle.csv"
PHASES = np.arange(1000) / 1000


@pytest.fixture(scope="module")
def ref():
    return R.load_reference()


@pytest.fixture(scope="module")
def ref_full():
    return R.load_reference(num_harmonics=20)


@pytest.fixture(scope="module")
def stored():
    return json.loads(asset_path("reference_gait.json").read_text())


@pytest.fixture(scope="module")
def model():
    myo_sim = pytest.importorskip("myo_sim")
    with warnings.catch_warnings():
        warnings.filterwarnings("ignore", message="Attaching a spec with an empty prefix")
        return myo_sim.load_spec("myolegs26").compile()


def deg(x):
    return np.degrees(np.asarray(x))


def test_builtin_metadata(ref, stored):
    assert ref.joint_names == R.REFERENCE_JOINTS
    assert ref.num_harmonics == stored["default_num_harmonics"] == 8
    assert ref.coeffs.shape == (10, 17) and ref.pelvis_coeffs.shape == (4, 17)
    # Speed 1.24 m/s (the source's mean pelvis velocity); stride 1.0-1.25 s; both written in the JSON.
    assert float(ref.speed) == pytest.approx(stored["speed_m_per_s"]) == pytest.approx(1.242, abs=1e-3)
    assert 1.0 < float(ref.period) < 1.25
    assert float(ref.stride_length) == pytest.approx(stored["stride_length_m"])
    for key in ("source", "derivation", "convention", "events", "fit_rms_deg"):
        assert stored[key]
    assert stored["source"]["license"] == "Apache-2.0"


@pytest.mark.parametrize("fixture", ["ref", "ref_full"])
def test_periodic(fixture, request):
    r = request.getfixturevalue(fixture)
    ends = jnp.asarray([0.0, 1.0])
    for f in (r.qpos, r.qvel, r.pelvis_euler, r.pelvis_forward_velocity):
        v = np.asarray(f(ends))
        np.testing.assert_allclose(v[0], v[1], atol=1e-4)


def test_qvel_is_time_derivative_of_qpos(ref):
    # Central differences over +-1 ms: truncation ~ q''' dt^2 / 6 < 1e-3 rad/s for these smooth curves.
    dt = 1e-3
    dphase = dt / float(ref.period)
    fd = (np.asarray(ref.qpos(PHASES + dphase)) - np.asarray(ref.qpos(PHASES - dphase))) / (2 * dt)
    np.testing.assert_allclose(np.asarray(ref.qvel(PHASES)), fd, atol=3e-3)
    fd_e = (np.asarray(ref.pelvis_euler(PHASES + dphase)) - np.asarray(ref.pelvis_euler(PHASES - dphase))) / (
        2 * dt
    )
    np.testing.assert_allclose(np.asarray(ref.pelvis_euler_rate(PHASES)), fd_e, atol=3e-3)


def test_speed_scale_and_retiming(ref):
    fast = ref.at_speed()  # default target 1.25 m/s
    assert float(fast.speed) == pytest.approx(R.DEFAULT_TARGET_SPEED, rel=1e-6)
    mean_v = float(jnp.mean(fast.pelvis_forward_velocity(jnp.asarray(PHASES))))
    assert mean_v == pytest.approx(1.25, rel=1e-5)
    # Stride length kept: the period shrinks by rho, the joint velocities grow by rho.
    rho = float(ref.speed_scale(1.25))
    assert rho == pytest.approx(1.25 / float(ref.speed))
    assert float(fast.period) == pytest.approx(float(ref.period) / rho, rel=1e-6)
    assert float(fast.stride_length) == pytest.approx(float(ref.stride_length), rel=1e-6)
    np.testing.assert_allclose(np.asarray(fast.qpos(PHASES)), np.asarray(ref.qpos(PHASES)), atol=1e-6)
    np.testing.assert_allclose(
        np.asarray(fast.qvel(PHASES)), rho * np.asarray(ref.qvel(PHASES)), rtol=1e-5, atol=1e-5
    )
    # The forward displacement integrates the velocity to one stride length.
    assert float(fast.pelvis_forward_displacement(1.0)) == pytest.approx(float(fast.stride_length), rel=1e-5)


def test_jit_and_vmap_over_phase_and_speed(ref):
    phases = jnp.linspace(0.0, 0.99, 7)
    np.testing.assert_allclose(jax.jit(lambda r, p: r.qpos(p))(ref, phases), ref.qpos(phases), atol=1e-6)
    speeds = jnp.asarray([1.0, 1.25, 1.5])
    periods = jax.vmap(lambda v: ref.at_speed(v).period)(speeds)
    np.testing.assert_allclose(periods, float(ref.stride_length) / np.asarray(speeds), rtol=1e-5)
    qvel = jax.jit(jax.vmap(lambda v: ref.at_speed(v).qvel(phases)))(speeds)
    np.testing.assert_allclose(qvel[1], ref.at_speed(1.25).qvel(phases), rtol=1e-4, atol=1e-4)
    quat = jax.jit(ref.pelvis_quat)(phases)
    np.testing.assert_allclose(jnp.linalg.norm(quat, axis=-1), 1.0, atol=1e-6)


@pytest.mark.parametrize("fixture", ["ref", "ref_full"])
def test_within_model_joint_ranges(fixture, request, model):
    r = request.getfixturevalue(fixture)
    q = np.asarray(r.qpos(PHASES))
    for i, name in enumerate(r.joint_names):
        lo, hi = model.joint(name).range
        assert lo <= q[:, i].min() and q[:, i].max() <= hi, (name, q[:, i].min(), q[:, i].max(), (lo, hi))


def test_sagittal_pattern(ref, stored):
    q = deg(ref.qpos(PHASES))
    knee_r, knee_l = q[:, ref.index("knee_angle_r")], q[:, ref.index("knee_angle_l")]
    # Knee flexion is negative in the model and peaks at 55-70 deg in swing (after right toe-off at ~0.63).
    assert knee_r.max() <= 0.0 and knee_l.max() <= 0.0
    assert 55.0 < -knee_r.min() < 70.0 and 55.0 < -knee_l.min() < 70.0
    assert stored["events"]["right_toe_off"] < PHASES[np.argmin(knee_r)] < 0.9
    # Hip flexed about 30 deg at heel strike (phase 0), extended in late stance; ankle plantarflexed at
    # push-off.
    assert 20.0 < q[0, ref.index("hip_flexion_r")] < 35.0
    assert q[:, ref.index("hip_flexion_r")].min() < -10.0
    assert q[:, ref.index("ankle_angle_r")].min() < -15.0
    # The left leg repeats the right about half a cycle later.
    shifts = np.arange(1000)
    score = [np.dot(knee_r, np.roll(knee_l, -s)) for s in shifts]
    assert abs(shifts[int(np.argmax(score))] / 1000 - 0.5) < 0.05
    assert 0.45 < stored["events"]["left_heel_strike"] < 0.55


def test_fit_reproduces_source_samples(ref, ref_full, stored):
    phase = np.asarray(stored["samples"]["phase"])
    assert len(phase) >= 40
    for r, key in ((ref_full, "20"), (ref, "8")):
        fit = np.asarray(r.qpos(jnp.asarray(phase)))
        for i, name in enumerate(r.joint_names):
            rms = deg(np.sqrt(np.mean((fit[:, i] - np.asarray(stored["samples"]["joints"][name])) ** 2)))
            stated = stored["fit_rms_deg_by_harmonics"][key][name]
            # A subsample of the rows: its RMS estimates the stated one.
            assert rms < 1.5 * stated + 0.1, (name, key, rms, stated)
    # The stored 20-harmonic fit meets the 0.5 deg target; the default keeps the ankles within about 1.1 deg.
    assert max(stored["fit_rms_deg"].values()) < 0.5
    assert max(stored["fit_rms_deg_by_harmonics"]["8"].values()) < 1.2


@pytest.mark.skipif(not SOURCE_CSV.exists(), reason="source data (../shared) not present")
def test_fit_reproduces_source_csv(ref_full, stored):
    table = np.genfromtxt(SOURCE_CSV, delimiter=",", names=True)
    n = len(table)
    assert stored["source_alignment"]["rows"] == n
    phase = (np.arange(n) - stored["source_alignment"]["row_of_phase_zero"]) / n
    columns = {"knee_angle_r": "osl_knee_angle_r", "ankle_angle_r": "osl_ankle_angle_r"}
    fit = np.asarray(ref_full.qpos(jnp.asarray(phase % 1.0)))
    for i, name in enumerate(ref_full.joint_names):
        src = table[columns.get(name, name)] * R.ANATOMICAL_SIGNS.get(name, 1.0)
        rms = deg(np.sqrt(np.mean((fit[:, i] - src) ** 2)))
        assert rms <= stored["fit_rms_vs_unclosed_source_deg"]["20"][name] + 1e-3


def test_shift_and_symmetry(ref):
    shifted = ref.shifted(0.25)
    p = jnp.asarray(PHASES[::10])
    np.testing.assert_allclose(shifted.qpos(p), ref.qpos(p + 0.25), atol=1e-5)
    np.testing.assert_allclose(
        shifted.pelvis_forward_velocity(p), ref.pelvis_forward_velocity(p + 0.25), atol=1e-5
    )
    sym = ref.symmetrized()
    q = np.asarray(sym.qpos(p))
    q_half = np.asarray(sym.qpos(p + 0.5))
    for j in ("hip_flexion", "hip_adduction", "hip_rotation", "knee_angle", "ankle_angle"):
        mirror = R.MIRROR_SIGNS.get(j, 1.0)
        np.testing.assert_allclose(q[:, sym.index(f"{j}_l")], mirror * q_half[:, sym.index(f"{j}_r")],
                                   atol=1e-5)
        # Each leg is the mean of itself and the other's mirror image: the patterns survive.
        original = np.asarray(ref.qpos(p))[:, ref.index(f"{j}_r")]
        assert np.corrcoef(q[:, sym.index(f"{j}_r")], original)[0, 1] > 0.95, j
    e, e_half = np.asarray(sym.pelvis_euler(p)), np.asarray(sym.pelvis_euler(p + 0.5))
    np.testing.assert_allclose(e[:, 1], e_half[:, 1], atol=1e-6)  # pitch repeats each step
    np.testing.assert_allclose(e[:, [0, 2]], -e_half[:, [0, 2]], atol=1e-6)  # roll and yaw alternate
    assert float(sym.speed) == pytest.approx(float(ref.speed))


def test_mirror_signs_follow_the_model_axes_and_the_reference_follows_them(ref):
    """Reflecting a rotation about axis a by theta across the sagittal plane gives a rotation about S a by
    -theta (S flips the lateral axis): a left joint whose world axis is +-S (right axis) mirrors the right
    angle theta with -+theta. From the model's own axes (native MuJoCo, standing pose), then the built-in
    reference: its left leg half a cycle on is the mirror image of its right (up to the data's asymmetry)."""
    from mjx_gait import model as model_lib

    model = model_lib.build_model()
    data = mujoco.MjData(model)
    mujoco.mj_kinematics(model, data)
    lateral = data.xpos[model.body("femur_l").id] - data.xpos[model.body("femur_r").id]
    lateral /= np.linalg.norm(lateral)
    reflect = np.eye(3) - 2.0 * np.outer(lateral, lateral)
    q, q_half = np.asarray(ref.qpos(PHASES)), np.asarray(ref.qpos(PHASES + 0.5))
    for j in ("hip_flexion", "hip_adduction", "hip_rotation", "knee_angle", "ankle_angle"):
        axis_r, axis_l = (data.xaxis[model.joint(f"{j}_{side}").id] for side in "rl")
        alignment = float(np.dot(axis_l, reflect @ axis_r))
        assert abs(alignment) > 0.99, (j, alignment)  # the model is mirror-symmetric at rest
        assert R.MIRROR_SIGNS.get(j, 1.0) == -np.sign(alignment), j
        mirrored_right = R.MIRROR_SIGNS.get(j, 1.0) * q[:, ref.index(f"{j}_r")]
        r = np.corrcoef(q_half[:, ref.index(f"{j}_l")], mirrored_right)[0, 1]
        assert r > 0.85, (j, r)


def independent_fk(model, ref, phase):
    """Feet/toes positions relative to the root, by joint name, with the equality polynomials written out."""
    data = mujoco.MjData(model)
    qpos = model.qpos0.copy()
    for name, value in zip(ref.joint_names, np.asarray(ref.qpos(phase), dtype=np.float64), strict=True):
        qpos[model.joint(name).qposadr[0]] = value
    qpos[3:7] = np.asarray(ref.pelvis_quat(phase), dtype=np.float64)  # root is joint 0 in myolegs26
    qpos[3:7] /= np.linalg.norm(qpos[3:7])
    for e in range(model.neq):
        if model.eq_type[e] == mujoco.mjtEq.mjEQ_JOINT:
            a, b = model.jnt_qposadr[model.eq_obj1id[e]], model.jnt_qposadr[model.eq_obj2id[e]]
            x = qpos[b] - model.qpos0[b]
            qpos[a] = model.qpos0[a] + np.polyval(model.eq_data[e][4::-1], x)
    data.qpos[:] = qpos
    mujoco.mj_kinematics(model, data)
    return np.stack([data.body(b).xpos - data.body("Full Body").xpos for b in R.END_EFFECTOR_BODIES]), data


def test_end_effectors_match_mujoco(model, ref):
    phases = np.asarray([0.0, 0.13, 0.37, 0.5, 0.71, 0.9])
    rel = R.end_effector_positions(model, ref, phases, frame="pelvis")
    world = R.end_effector_positions(model, ref, phases, frame="world")
    assert rel.shape == world.shape == (6, 4, 3)
    qpos = R.model_qpos(model, ref, phases)
    for i, p in enumerate(phases):
        expected, _ = independent_fk(model, ref, p)
        np.testing.assert_allclose(rel[i], expected, atol=1e-5)
        np.testing.assert_allclose(world[i] - qpos[i, :3], expected, atol=1e-5)
    # World frame: pelvis forward displacement since phase 0, no lateral offset; feet below the pelvis.
    np.testing.assert_allclose(qpos[:, 0], np.asarray(ref.pelvis_forward_displacement(phases)), atol=1e-5)
    np.testing.assert_allclose(qpos[:, 1], 0.0)
    # The heel rises about 25 cm in swing; some heel or toes origin is always within a few cm of the floor
    # (the origins lie 1-3 cm above the sole), with the pelvis about 0.9 m above.
    assert np.all(world[..., 2] < 0.3) and np.all(world[..., 2].min(axis=1) < 0.06)
    assert np.all((0.85 < qpos[:, 2]) & (qpos[:, 2] < 1.05))
    # The right heel leads at right heel strike, the left one half a cycle on.
    assert world[0, 0, 0] > world[0, 2, 0] and world[3, 2, 0] > world[3, 0, 0]


def test_pelvis_orientation_semantics(model, ref):
    # In the reference frame (x forward, y left, z up), R = Rz(yaw) Ry(pitch) Rx(roll) maps the neutral pelvis
    # axes: anterior -> (cos p cos y, cos p sin y, -sin p), left -> z component sin r cos p. The myolegs26
    # pelvis body keeps OpenSim axes: local x anterior, y up, z right.
    phases = np.asarray([0.1, 0.35, 0.6, 0.85])
    qpos = R.model_qpos(model, ref, phases)
    euler = np.asarray(ref.pelvis_euler(phases), dtype=np.float64)
    data = mujoco.MjData(model)
    for q, (roll, pitch, yaw) in zip(qpos, euler, strict=True):
        data.qpos[:] = q
        mujoco.mj_kinematics(model, data)
        axes = data.body("pelvis").xmat.reshape(3, 3)
        anterior, left = axes[:, 0], -axes[:, 2]
        assert math.atan2(anterior[1], anterior[0]) == pytest.approx(yaw, abs=1e-6)
        assert math.asin(-anterior[2]) == pytest.approx(pitch, abs=1e-6)
        assert left[2] == pytest.approx(math.sin(roll) * math.cos(pitch), abs=1e-6)
    # Forward tilt of a few degrees on average; yaw zero-mean (the reference walks along its mean heading).
    e = deg(ref.pelvis_euler(PHASES))
    assert 0.0 < e[:, 1].mean() < 6.0 and abs(e[:, 2].mean()) < 1e-3


def test_lowest_foot_point_on_floor(model, ref):
    phases = np.asarray([0.05, 0.3, 0.6])
    qpos = R.model_qpos(model, ref, phases, floor_height=0.0)
    data = mujoco.MjData(model)
    feet = {model.body(b).id for b in R.END_EFFECTOR_BODIES}
    for q in qpos:
        data.qpos[:] = q
        mujoco.mj_kinematics(model, data)
        low = np.inf
        for g in range(model.ngeom):
            if model.geom_bodyid[g] not in feet or not (model.geom_contype[g] or model.geom_conaffinity[g]):
                continue
            assert model.geom_type[g] == mujoco.mjtGeom.mjGEOM_MESH  # the raw myo_sim feet are meshes
            m = model.geom_dataid[g]
            verts = model.mesh_vert[model.mesh_vertadr[m] : model.mesh_vertadr[m] + model.mesh_vertnum[m]]
            world = data.geom_xpos[g] + verts @ data.geom_xmat[g].reshape(3, 3).T
            low = min(low, world[:, 2].min())
        assert low == pytest.approx(0.0, abs=1e-9)


def test_model_qvel(model, ref):
    phases = np.asarray([0.2, 0.8])
    qvel = R.model_qvel(model, ref, phases)
    assert qvel.shape == (2, model.nv)
    for name in ("knee_angle_r", "hip_flexion_l"):
        np.testing.assert_allclose(
            qvel[:, model.joint(name).dofadr[0]], np.asarray(ref.qvel(phases))[:, ref.index(name)], rtol=1e-5
        )
    np.testing.assert_allclose(qvel[:, 0], np.asarray(ref.pelvis_forward_velocity(phases)), rtol=1e-3)
    # Coupled knee translation: finite differences of model_qpos over time.
    h = 1e-4
    qa, qb = R.model_qpos(model, ref, phases + h), R.model_qpos(model, ref, phases - h)
    j = model.joint("knee_r_translation2")
    fd = (qa[:, j.qposadr[0]] - qb[:, j.qposadr[0]]) / (2 * h * float(ref.period))
    np.testing.assert_allclose(qvel[:, j.dofadr[0]], fd, rtol=1e-3, atol=1e-6)


def test_reference_table_lookup(model, ref):
    table = R.make_reference_table(model, ref, num_phases=50)
    assert table.qpos.shape == (51, model.nq) and table.ee_pelvis.shape == (51, 4, 3)
    lookup = jax.jit(lambda t, p: (t.qpos_at(p), t.qvel_at(p), t.ee_at(p), t.ee_at(p, "world")))
    phases = jnp.asarray([0.0, 0.2, 0.31, 0.999])
    qpos, qvel, ee, ee_world = lookup(table, phases)
    assert qpos.shape == (4, model.nq) and qvel.shape == (4, model.nv) and ee.shape == (4, 4, 3)
    np.testing.assert_allclose(np.linalg.norm(qpos[:, 3:7], axis=-1), 1.0, atol=1e-6)
    # At a node the table is exact; between nodes linear interpolation stays within a few mm.
    exact = R.end_effector_positions(model, ref, np.asarray(phases), frame="pelvis")
    np.testing.assert_allclose(ee[:2], exact[:2], atol=1e-5)
    np.testing.assert_allclose(ee, exact, atol=5e-3)
    exact_world = R.end_effector_positions(model, ref, np.asarray(phases))
    np.testing.assert_allclose(ee_world, exact_world, atol=5e-3)


def write_csv(path, ref, *, degrees=False, cycles=2, rows_per_cycle=60, extra=True):
    t = np.arange(cycles * rows_per_cycle + 1) / rows_per_cycle * float(ref.period)
    q = np.asarray(R.fourier_eval(np.asarray(ref.coeffs, dtype=np.float64), t / float(ref.period), np))
    scale = 180 / np.pi if degrees else 1.0
    header = ["time", *ref.joint_names] + (["mtp_angle_r"] if extra else [])
    with open(path, "w") as f:
        f.write(",".join(header) + "\n")
        for i, ti in enumerate(t):
            row = [ti, *(q[i] * scale)] + ([0.0] if extra else [])
            f.write(",".join(f"{v:.12g}" for v in row) + "\n")


@pytest.mark.parametrize("in_degrees", [True, False])
def test_mot_round_trip(tmp_path, ref, in_degrees):
    path = tmp_path / "gait.mot"
    R.write_mot(ref, path, in_degrees=in_degrees, num_cycles=2)
    header = path.read_text().split("endheader")[0]
    assert f"inDegrees={'yes' if in_degrees else 'no'}" in header
    back = R.import_reference(path, num_cycles=2, num_harmonics=ref.num_harmonics)
    assert back.joint_names == ref.joint_names
    np.testing.assert_allclose(back.coeffs, ref.coeffs, atol=1e-6)
    np.testing.assert_allclose(back.pelvis_coeffs, ref.pelvis_coeffs, atol=1e-6)
    assert back.period == pytest.approx(float(ref.period), abs=1e-9)
    # load_reference dispatches on the suffix.
    again = R.load_reference(path, num_cycles=2)
    np.testing.assert_allclose(again.coeffs, ref.coeffs, atol=1e-6)


def test_mot_anatomical_convention(tmp_path, ref):
    path = tmp_path / "opensim.mot"
    R.write_mot(ref, path, convention="anatomical")
    text = path.read_text().split("endheader")[1].split("\n")
    knee = text[1].split("\t").index("knee_angle_r")
    assert max(float(r.split("\t")[knee]) for r in text[2:] if r) > 55.0  # flexion positive, degrees
    with pytest.raises(ValueError, match="convention='anatomical'"):
        R.import_reference(path)
    back = R.import_reference(path, convention="anatomical")
    np.testing.assert_allclose(back.coeffs, ref.coeffs, atol=1e-6)


def test_opensim_sto_paths_and_cycle(tmp_path, ref):
    # OpenSim 4 state files name coordinates by path; a cycle inside a longer file is selected by time.
    path = tmp_path / "states.sto"
    R.write_mot(ref, path, num_cycles=3, in_degrees=False)
    text = path.read_text().replace("\thip_flexion_r\t", "\t/jointset/hip_r/hip_flexion_r/value\t")
    path.write_text(text)
    t = float(ref.period)
    back = R.import_reference(path, cycle=(t, 2 * t))
    np.testing.assert_allclose(back.coeffs, ref.coeffs, atol=1e-6)
    assert back.period == pytest.approx(t)


@pytest.mark.parametrize("degrees", [False, True])
def test_csv_import(tmp_path, ref, degrees):
    path = tmp_path / "gait.csv"
    write_csv(path, ref, degrees=degrees)
    back = R.import_reference(path, degrees=degrees, num_cycles=2, speed=1.3)
    np.testing.assert_allclose(back.coeffs, ref.coeffs, atol=1e-6)
    assert back.period == pytest.approx(float(ref.period))
    assert float(back.speed) == 1.3
    np.testing.assert_allclose(back.pelvis_coeffs[:3], 0.0)  # no pelvis columns: orientation zero
    with pytest.raises(ValueError, match="speed="):
        R.import_reference(path, degrees=degrees, num_cycles=2)


def test_missing_joints_are_named(tmp_path, ref):
    path = tmp_path / "partial.csv"
    write_csv(path, ref, extra=False)
    lines = path.read_text().splitlines()
    drop = [lines[0].split(",").index(n) for n in ("knee_angle_l", "ankle_angle_r")]
    kept = [",".join(v for k, v in enumerate(line.split(",")) if k not in drop) for line in lines]
    path.write_text("\n".join(kept) + "\n")
    with pytest.raises(ValueError, match="knee_angle_l") as err:
        R.import_reference(path, speed=1.25)
    message = str(err.value)
    assert (
        "ankle_angle_r" in message.split("Allowed")[0] and "hip_flexion_r" not in message.split("Allowed")[0]
    )
    assert all(n in message.split("Allowed")[1] for n in R.REFERENCE_JOINTS)
    # joint_map renames file columns onto model joints.
    path.write_text(path.read_text().replace("hip_flexion_r", "RHipFlex"))
    with pytest.raises(ValueError) as err:
        R.import_reference(path, speed=1.25)
    assert "hip_flexion_r" in str(err.value).split("Allowed")[0]
    with pytest.raises(ValueError) as err:
        R.import_reference(path, speed=1.25, joint_map={"RHipFlex": "hip_flexion_r"})
    assert "hip_flexion_r" not in str(err.value).split("Allowed")[0]


def test_save_and_load_json(tmp_path, ref):
    path = tmp_path / "mine.json"
    R.save_reference(ref.at_speed(1.1), path, name="test")
    back = R.load_reference(path)
    np.testing.assert_allclose(back.coeffs, ref.coeffs, atol=1e-9)
    assert float(back.speed) == pytest.approx(1.1) and float(back.stride_length) == pytest.approx(
        float(ref.stride_length)
    )


def test_facing_quat(model):
    np.testing.assert_allclose(R.facing_quat(model), R.MYOLEGS26_FACING_QUAT, atol=1e-9)
    assert math.isclose(float(np.linalg.norm(R.MYOLEGS26_FACING_QUAT)), 1.0)


def write_strides(
    path,
    gen,
    durations,
    *,
    first_phase=0.3,
    last_phase=0.6,
    rate=100.0,
    noise_deg=0.0,
    convention="model",
    sagittal=False,
    treadmill=False,
    seed=0,
):
    """A .mot (degrees) of `gen` walked through strides of `durations` s, from `first_phase` of the first to
    `last_phase` of the last, with Gaussian noise on the angles. Every stride is `gen.stride_length` long;
    treadmill: pelvis_tx only ripples about 0.6 m. Sagittal: no hip adduction/rotation, pelvis tilt only.
    Returns the start times (phase 0 of `gen`) of the strides."""
    gen = R._as_host(gen)
    d = np.asarray(durations, dtype=np.float64)
    starts = np.r_[0.0, np.cumsum(d)[:-1]]
    t = np.arange(first_phase * d[0], starts[-1] + last_phase * d[-1], 1.0 / rate)
    k = np.searchsorted(starts, t, side="right") - 1
    p = (t - starts[k]) / d[k]
    signs = R.CONVENTION_SIGNS[convention]
    q = R.fourier_eval(gen.coeffs, p, np) * np.asarray([signs.get(j, 1.0) for j in gen.joint_names])
    euler = R.fourier_eval(gen.pelvis_coeffs[:3], p, np)
    walked = R.forward_displacement(gen.pelvis_coeffs[3], gen.period, p, np)  # 0 .. stride length
    length = float(gen.stride_length)
    rng = np.random.default_rng(seed)
    cols = {"time": t}
    for i, name in enumerate(gen.joint_names):
        if not (sagittal and ("adduction" in name or "rotation" in name)):
            cols[name] = np.degrees(q[:, i]) + noise_deg * rng.standard_normal(len(t))
    cols["pelvis_tilt"] = -np.degrees(euler[:, 1])
    if not sagittal:
        cols["pelvis_list"], cols["pelvis_rotation"] = np.degrees(euler[:, 0]), np.degrees(euler[:, 2])
    cols["pelvis_tx"] = 0.6 + walked - length * p if treadmill else k * length + walked
    with open(path, "w") as f:
        f.write("synthetic\nversion=1\ninDegrees=yes\nendheader\n" + "\t".join(cols) + "\n")
        for row in np.column_stack(list(cols.values())):
            f.write("\t".join(f"{v:.10g}" for v in row) + "\n")
    return starts


def ankle_max_phase(gen):
    """Phase of the right ankle's most anterior point (hip-knee-ankle with 0.395 m and 0.4 m segments)."""
    fine = np.arange(100000) / 100000
    q = R.fourier_eval(np.asarray(gen.coeffs, dtype=np.float64), fine, np)
    return float(fine[np.argmax(0.395 * np.sin(q[:, 0]) + 0.4 * np.sin(q[:, 0] + q[:, 3]))])


# Strides of 1.10-1.16 s and one odd stride of 1.6 s (a hesitation); the file starts at 30 % of the first and
# ends at 60 % of the last, so strides 1..7 have their heel strikes inside it: 6 candidate strides, 5 used.
DURATIONS = np.asarray([1.10, 1.16, 1.13, 1.60, 1.12, 1.15, 1.14, 1.11])
USED = np.asarray([1, 2, 4, 5, 6])  # indices into DURATIONS of the strides averaged


@pytest.mark.parametrize(
    "case",
    [
        dict(treadmill=True, convention="gait2392", speed=1.25),
        dict(convention="anatomical"),
        dict(sagittal=True, missing_joints="zero"),
    ],
    ids=["treadmill_3d", "overground_3d", "overground_sagittal"],
)
def test_multi_stride_file(tmp_path, ref, case):
    path = tmp_path / "walk.mot"
    case = dict(case)
    speed, missing = case.pop("speed", None), case.pop("missing_joints", "error")
    starts = write_strides(path, ref, DURATIONS, noise_deg=0.5, **case)
    opts = dict(convention=case.get("convention", "model"), speed=speed, missing_joints=missing)
    if case.get("sagittal"):
        with pytest.raises(R.ReferenceFileError, match="missing_joints='zero'"):
            R.fit_reference(path, **{**opts, "missing_joints": "error"})
        with pytest.warns(
            UserWarning, match="hip_adduction_r, hip_rotation_r, hip_adduction_l, hip_rotation_l"
        ):
            fit = R.fit_reference(path, **opts)
    else:
        fit = R.fit_reference(path, **opts)
    st = fit.strides
    assert fit.phase_origin == "right heel strike"
    # Heel strikes at the ankle's most anterior point, a fixed phase of each stride; the odd stride left out.
    delta = ankle_max_phase(ref)
    assert 0.0 < delta < 0.03  # the built-in's phase 0 is heel strike by the same criterion on other points
    events = (starts + delta * DURATIONS)[1:]
    np.testing.assert_allclose(np.r_[st.starts, st.ends[-1]], events, atol=0.02)
    np.testing.assert_array_equal(st.used, [True, True, False, True, True, True])
    np.testing.assert_allclose(st.durations[st.used], DURATIONS[USED], atol=0.02)
    assert float(fit.reference.period) == pytest.approx(DURATIONS[USED].mean(), abs=0.01)
    assert fit.curves.shape == (5, 101, len(fit.channels))
    # The ensemble mean is the source gait from its heel strike; event jitter (few ms, 0.3 % of a stride)
    # on the knee's steepest slope (~600 deg per stride) blurs it by up to about 2 deg.
    phases = np.arange(200) / 200
    got = np.degrees(R.fourier_eval(np.asarray(fit.reference.coeffs), phases, np))
    want = np.degrees(R.fourier_eval(np.asarray(ref.coeffs, dtype=np.float64), phases + delta, np))
    sagittal = [i for i, j in enumerate(R.REFERENCE_JOINTS) if not ("adduction" in j or "rotation" in j)]
    tracked = sagittal if case.get("sagittal") else list(range(len(R.REFERENCE_JOINTS)))
    rms = np.sqrt(np.mean((got - want) ** 2, axis=0))
    assert rms[tracked].max() < 1.0 and np.abs(got - want)[:, tracked].max() < 3.0, rms
    # Stride-to-stride SD: the 0.5 deg noise where the curve is flat enough for jitter not to matter.
    sd = dict(zip(fit.channels, np.degrees(np.sqrt(np.mean(fit.sd**2, axis=0))), strict=True))
    if case.get("sagittal"):
        np.testing.assert_allclose(got[:, [i for i in range(10) if i not in sagittal]], 0.0, atol=1e-9)
        assert sd["hip_adduction_r"] == 0.0 and "pelvis_roll" not in fit.channels
        assert fit.filled_joints == ("hip_adduction_r", "hip_rotation_r", "hip_adduction_l", "hip_rotation_l")
    else:
        assert 0.35 < sd["hip_adduction_r"] < 0.75 and 0.35 < sd["hip_rotation_l"] < 0.75, sd
    # Speed: given, or the 5 stride lengths over their durations.
    length = float(ref.stride_length)
    expect = speed if speed else 5 * length / DURATIONS[USED].sum()
    assert float(fit.reference.speed) == pytest.approx(expect, rel=0.01)
    assert fit.speed_source == ("speed=" if speed else "pelvis_tx")
    # The forward-velocity ripple: the source's, at the new stride duration (same length, shorter time).
    v = R.fourier_eval(np.asarray(fit.reference.pelvis_coeffs[3:]), phases, np)[:, 0] - expect
    v_src = (
        (
            R.fourier_eval(np.asarray(ref.pelvis_coeffs[3:], dtype=np.float64), phases + delta, np)[:, 0]
            - float(ref.speed)
        )
        * float(ref.period)
        / float(fit.reference.period)
    )
    assert np.sqrt(np.mean((v - v_src) ** 2)) < 0.2 * np.std(v_src)


def test_treadmill_needs_speed(tmp_path, ref):
    path = tmp_path / "treadmill.mot"
    write_strides(path, ref, DURATIONS[:4], treadmill=True)
    with pytest.raises(
        R.ReferenceFileError, match=r"0\.000 m/s, not a walking speed \(0\.3-3\.0 m/s\).*speed="
    ):
        R.import_reference(path)
    assert float(R.import_reference(path, speed=1.1).speed) == 1.1


def test_span_of_several_strides_is_not_one_cycle(tmp_path, ref):
    # 3 strides of the built-in, closed; the whole span as one cycle is refused, as three it is exact.
    path = tmp_path / "three.mot"
    R.write_mot(ref, path, num_cycles=3)
    t = 3 * float(ref.period)
    with pytest.raises(R.ReferenceFileError, match="holds about 3.0 strides.*num_cycles=3"):
        R.import_reference(path, cycle=(0.0, t))
    with pytest.raises(R.ReferenceFileError, match="num_cycles=3"):
        R.import_reference(path, num_cycles=1)
    back = R.import_reference(path, cycle=(0.0, t), num_cycles=3)
    np.testing.assert_allclose(back.coeffs, ref.coeffs, atol=1e-6)
    # Default: the one whole stride between the two heel strikes inside the file, phase 0 at heel strike.
    fit = R.fit_reference(path)
    assert int(fit.strides.used.sum()) == 1 and fit.phase_origin == "right heel strike"
    delta = ankle_max_phase(ref)
    np.testing.assert_allclose(fit.strides.starts, [(1 + delta) * float(ref.period)], atol=2e-3)
    phases = jnp.asarray(PHASES)
    np.testing.assert_allclose(deg(fit.reference.qpos(phases)), deg(ref.qpos(phases + delta)), atol=1.0)


def test_no_whole_stride_is_refused(tmp_path, ref):
    # 0.3 of a stride to 0.6 of the next: one heel strike, and the ends differ.
    path = tmp_path / "short.mot"
    write_strides(path, ref, [1.1, 1.1])
    with pytest.raises(R.ReferenceFileError, match=r"no whole stride found: 1 right heel strike\(s\)"):
        R.import_reference(path)


def test_one_cycle_file_not_starting_at_heel_strike(tmp_path, ref):
    path = tmp_path / "from_left.mot"
    R.write_mot(ref.shifted(0.5), path)
    fit = R.fit_reference(path)
    assert fit.phase_origin == "span start"
    np.testing.assert_allclose(fit.reference.coeffs, ref.shifted(0.5).coeffs, atol=1e-6)
    late = (ankle_max_phase(ref) - 0.5) % 1.0
    assert any(f"phase {late:.2f}" in n for n in fit.notes), fit.notes


def test_mirrored_left_hip_is_refused(tmp_path, ref):
    path = tmp_path / "gait2392.mot"
    write_strides(path, ref, DURATIONS[:4], convention="gait2392")
    with pytest.raises(ValueError, match="convention='gait2392'"):
        R.import_reference(path)
    back = R.import_reference(path, convention="gait2392")
    assert float(back.speed) == pytest.approx(float(ref.stride_length) / DURATIONS[1:3].mean(), rel=0.01)


def valid_mot(tmp_path, ref, **kw):
    path = tmp_path / "ok.mot"
    R.write_mot(ref, path, **kw)
    return path, path.read_text().splitlines()


@pytest.mark.parametrize(
    "cell, fragment",
    [
        ("nan", "'knee_angle_r': nan is not a finite number"),
        ("inf", "'knee_angle_r': inf is not a finite number"),
        ("-1e30", "'knee_angle_r': -1e+30 deg is out of range; allowed |value| <= 180 deg"),
        ("abc", "'knee_angle_r': 'abc' is not a number"),
    ],
)
def test_bad_values_name_file_line_column(tmp_path, ref, cell, fragment):
    path, lines = valid_mot(tmp_path, ref)
    # write_mot: 6 header lines, the column names on line 7, data row r on line 8 + r.
    columns = lines[6].split("\t")
    row = lines[17].split("\t")
    row[columns.index("knee_angle_r")] = cell
    lines[17] = "\t".join(row)
    path.write_text("\n".join(lines) + "\n")
    with pytest.raises(R.ReferenceFileError) as err:
        R.import_reference(path)
    assert str(err.value).startswith(f"{path}: line 18, column {fragment}")


def test_radians_read_as_degrees_hint(tmp_path, ref):
    path, lines = valid_mot(tmp_path, ref, in_degrees=False)
    lines[9] = lines[9].replace(lines[9].split("\t")[1], "1e30", 1)
    path.write_text("\n".join(lines) + "\n")
    with pytest.raises(
        R.ReferenceFileError,
        match=r"line 10, column 'hip_flexion_r': 1e\+30 rad is out of "
        r"range; allowed \|value\| <= 3.14159 rad \(degrees in a file read as radians",
    ):
        R.import_reference(path)


def test_malformed_files(tmp_path, ref):
    path, lines = valid_mot(tmp_path, ref)
    ragged = tmp_path / "ragged.mot"
    ragged.write_text("\n".join(lines[:20] + [lines[20] + "\t1.0"] + lines[21:]) + "\n")
    with pytest.raises(
        R.ReferenceFileError,
        match=f"{ragged}: line 21 has 16 values, but the header "
        r"\(line 7\) names 15 columns",
    ):
        R.import_reference(ragged)
    binary = tmp_path / "binary.mot"
    binary.write_bytes(b"\x89HDF\r\n\x1a\n\x00\x00\x00" + bytes(range(256)))
    with pytest.raises(R.ReferenceFileError, match=f"{binary}: binary data \\(NUL byte at offset 8\\)"):
        R.import_reference(binary)
    short = tmp_path / "short.mot"
    short.write_text("\n".join(lines[:12]) + "\n")  # 5 data rows
    with pytest.raises(
        R.ReferenceFileError, match=f"{short}: 5 data rows; fitting 8 harmonics needs at least 17"
    ):
        R.import_reference(short)
    empty = tmp_path / "empty.mot"
    empty.write_text("\n".join(lines[:7]) + "\n")
    with pytest.raises(
        R.ReferenceFileError, match=f"{empty}: no data rows after the column header \\(line 7\\)"
    ):
        R.import_reference(empty)
    backwards = tmp_path / "backwards.mot"
    swapped = lines[:30] + [lines[31], lines[30]] + lines[32:]
    backwards.write_text("\n".join(swapped) + "\n")
    with pytest.raises(R.ReferenceFileError, match=f"{backwards}: line 32: time .* does not increase"):
        R.import_reference(backwards)


def test_bad_json_reference(tmp_path, ref):
    path = tmp_path / "ref.json"
    R.save_reference(ref, path)
    data = json.loads(path.read_text())
    bad = dict(data, joints={**data["joints"], "knee_angle_r": [float("nan")] * 17})
    path.write_text(json.dumps(bad))  # json writes NaN, which json.load reads back
    with pytest.raises(R.ReferenceFileError, match=f"{path}: coefficients and period_s must be finite"):
        R.load_reference(path)
    bad = dict(data, joints={**data["joints"], "knee_angle_r": [1e30] + [0.0] * 16})
    path.write_text(json.dumps(bad))
    with pytest.raises(R.ReferenceFileError, match=r"knee_angle_r reaches 1e\+30 rad"):
        R.load_reference(path)
    bad = dict(data, pelvis={**data["pelvis"], "forward_velocity": [1e30] + [0.0] * 16})
    path.write_text(json.dumps(bad))
    with pytest.raises(R.ReferenceFileError, match=r"speed .* 1e\+30 m/s is not in \(0, 3\]"):
        R.load_reference(path)
    path.write_text("{not json")
    with pytest.raises(R.ReferenceFileError, match=f"{path}: not a reference JSON"):
        R.load_reference(path)


def test_fit_cli_writes_loadable_reference_and_plot(tmp_path, ref, capsys):
    src = tmp_path / "walk.mot"
    write_strides(src, ref, DURATIONS, sagittal=True, treadmill=True, noise_deg=0.5)
    out, png = tmp_path / "my_ref.json", tmp_path / "fit.png"
    argv = [str(src), "--speed", "1.25", "--missing-joints", "zero", "--out", str(out), "--plot", str(png)]
    assert R.main(argv) == 0
    captured = capsys.readouterr()
    assert "5 stride(s) used" in captured.out and f"--env reference={out}" in captured.out
    assert "warning:" in captured.err and "hip_rotation_l" in captured.err
    with pytest.warns(UserWarning, match="held at 0 rad"):
        fit = R.fit_reference(src, speed=1.25, missing_joints="zero")
    back = R.load_reference(out)
    np.testing.assert_allclose(back.coeffs, fit.reference.coeffs, atol=1e-12)
    assert float(back.period) == pytest.approx(float(fit.reference.period)) and float(back.speed) == 1.25
    stored = json.loads(out.read_text())
    assert stored["source"]["file"] == str(src) and len(stored["source"]["sha256"]) == 64
    assert stored["strides"]["durations_s"] == pytest.approx(list(DURATIONS[USED]), abs=0.02)
    assert len(stored["strides"]["left_out_s"]) == 1
    assert stored["speed"] == {"m_per_s": 1.25, "from": "speed="}
    assert stored["options"]["missing_joints"] == "zero" and stored["filled_joints"][0] == "hip_adduction_r"
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_clis_exit_2_on_bad_reference(tmp_path, ref, capsys):
    from mjx_gait import train

    path, lines = valid_mot(tmp_path, ref)
    row = lines[10].split("\t")
    row[3] = "nan"
    lines[10] = "\t".join(row)
    path.write_text("\n".join(lines) + "\n")
    for main, argv in (
        (R.main, [str(path), "--out", str(tmp_path / "x.json")]),
        (train.main, ["--env", f"reference={path}", "--output-dir", str(tmp_path / "run"), "--no-progress"]),
    ):
        with pytest.raises(SystemExit) as exit_info:
            main(argv)
        err = capsys.readouterr().err
        assert exit_info.value.code == 2
        assert f"{path}: line 11, column" in err and "not a finite number" in err and "Traceback" not in err
    assert not (tmp_path / "x.json").exists() and not (tmp_path / "run").exists()


OPENSIM_MODELS = os.environ.get("OPENSIM_MODELS")


@pytest.mark.skipif(
    not OPENSIM_MODELS, reason="set OPENSIM_MODELS to a checkout of opensim-org/opensim-models"
)
def test_opensim_example_ik_results():
    # OpenSim's example IK results (no licence stated, not committed): treadmill-like, ~1.22 s strides.
    pipelines = Path(OPENSIM_MODELS) / "Pipelines"
    fit = R.fit_reference(
        pipelines / "Gait2392_Simbody/subject01_walk1_ik.mot", convention="gait2392", speed=1.25
    )
    assert int(fit.strides.used.sum()) == 2
    np.testing.assert_allclose(fit.strides.durations, [1.224, 1.223], atol=0.01)
    with pytest.raises(R.ReferenceFileError, match="not a walking speed"):
        R.fit_reference(pipelines / "Gait2392_Simbody/subject01_walk1_ik.mot", convention="gait2392")
    with pytest.warns(UserWarning, match="hip_adduction_r"):
        fit = R.fit_reference(
            pipelines / "Gait10dof18musc/OutputReference/IK/subject01_walk_IK.mot",
            speed=1.25,
            missing_joints="zero",
        )
    np.testing.assert_allclose(fit.strides.durations, [1.229], atol=0.01)


def test_outside_joint_ranges(model, ref):
    assert R.outside_joint_ranges(model, ref) == []
    # Hip extension 0.5 rad (28.6 deg) further: past the model's -20 deg limit.
    i = ref.index("hip_flexion_r")
    coeffs = np.array(ref.coeffs)
    coeffs[i, 0] -= 0.5
    low = ref.replace(coeffs=coeffs)
    lo = deg(np.asarray(low.qpos(jnp.asarray(np.arange(200) / 200)))[:, i].min())
    (line,) = R.outside_joint_ranges(model, low)
    assert line.startswith(f"hip_flexion_r spans {lo:.1f} to") and "range -20.0 to 135.0 deg" in line


def test_the_import_names_moved_to_reference_import_stay_importable_from_reference():
    from mjx_gait.reference import ReferenceFit, fit_reference, main  # from-import goes through __getattr__

    assert (ReferenceFit, fit_reference, main) == (
        reference_import.ReferenceFit, reference_import.fit_reference, reference_import.main
    )
    for name in R._IMPORT_NAMES:
        assert getattr(R, name) is getattr(reference_import, name), name
        assert name in dir(R)
        assert name not in vars(R), name  # one definition, in reference_import
    with pytest.raises(AttributeError, match="no attribute 'not_a_name'"):
        R.not_a_name  # noqa: B018


def test_reference_loads_without_reference_import_and_its_cli_keeps_its_command(tmp_path):
    env = {**os.environ, "PYTHONPATH": str(Path(__file__).resolve().parents[1])}
    script = "import sys, mjx_gait.reference; print('mjx_gait.reference_import' in sys.modules)"
    lazy = subprocess.run(
        [sys.executable, "-c", script],
        cwd=tmp_path, env=env, capture_output=True, text=True, timeout=300,
    )
    assert lazy.returncode == 0 and lazy.stdout.split()[-1] == "False", lazy.stderr
    cli = subprocess.run(
        [sys.executable, "-m", "mjx_gait.reference", "--help"],
        cwd=tmp_path, env=env, capture_output=True, text=True, timeout=300,
    )
    assert cli.returncode == 0, cli.stderr
    assert cli.stdout.startswith("usage: python -m mjx_gait.reference [-h] --out OUT.json")

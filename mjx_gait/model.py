"""Build the 26-muscle gait model (myo-sim's myolegs26) for MJX, with an optional right-ankle exoskeleton.

Edits are made with `mujoco.MjSpec` on the model that `myo_sim.load_spec("myolegs26")` composes:
a flat floor at z = 0, sphere foot contacts fitted to the bone meshes, no decorative collisions,
MJX-compatible sensors, and solver settings measured for speed and float32 stability (see
`ModelOptions`). The exoskeleton follows Yuan, Androwis & Zhou (paper Method): a single-DoF
actuator `Exo_R` on `ankle_angle_r`, ctrl in [-1, 0], 100 N·m peak, 1.165 kg on the distal right shank.
"""

from __future__ import annotations

import contextlib
import dataclasses
import logging
import warnings
from collections.abc import Iterator, Mapping

import mujoco
import numpy as np

log = logging.getLogger(__name__)

# myo-sim composes myolegs26 with MjSpec.attach(prefix=""), which warns that the spec may not save as XML
# (names could clash); renaming with a prefix would change the model, and we never save it.
_EXPECTED_WARNINGS = ("Attaching a spec with an empty prefix",)

MUSCLE_BASES = (
    "abd",
    "add",
    "hamstrings",
    "bifemsh",
    "edl",
    "fdl",
    "glutmax",
    "iliopsoas",
    "rectfem",
    "vasti",
    "gastroc",
    "soleus",
    "tibant",
)
RIGHT_MUSCLES = tuple(f"{b}_r" for b in MUSCLE_BASES)
LEFT_MUSCLES = tuple(f"{b}_l" for b in MUSCLE_BASES)
MUSCLES = RIGHT_MUSCLES + LEFT_MUSCLES

# Sagittal and frontal joints that the policy controls through muscles (reference gait and metrics).
LEG_JOINTS = (
    "hip_flexion_r",
    "hip_adduction_r",
    "hip_rotation_r",
    "knee_angle_r",
    "ankle_angle_r",
    "mtp_angle_r",
    "hip_flexion_l",
    "hip_adduction_l",
    "hip_rotation_l",
    "knee_angle_l",
    "ankle_angle_l",
    "mtp_angle_l",
)
# The joints the reference gait tracks (imitation reward, `reference.ReferenceGait.qpos` order): no toes.
TRACKED_JOINTS = tuple(j for j in LEG_JOINTS if not j.startswith("mtp_"))
# Joints of the gait metrics and Figs. 2 and 4 (`paper.LEGS` x `paper.JOINTS`): left leg, then right.
METRIC_JOINTS = tuple(f"{j}_{side}" for side in "lr" for j in ("hip_flexion", "knee_angle", "ankle_angle"))

EXO_ACTUATOR = "Exo_R"
EXO_JOINT = "ankle_angle_r"
EXO_PEAK_TORQUE = 100.0  # N·m at ctrl = -1 (paper Method)
EXO_MASS = 1.165  # kg, whole device (paper Method)
EXO_BODY = "exo_r_cuff"

FLOOR = "floor"
DEFAULT_TIMESTEP = 1.0 / 1200.0
"""Physics step (s) of `build_model` without `timestep`: the paper integrates at 1200 Hz."""

# Foot contact spheres: (name suffix, body prefix, x range, sole side, radius) in the bone's body frame,
# where x points forward, y up and z to the subject's right. Each sphere is placed on the lowest mesh
# vertex of its region (see `_fit_foot_spheres`). "medial"/"lateral" are resolved per side.
_FOOT_SPHERES = (
    ("heel", "calcn", (-0.010, 0.040), None, 0.020),
    ("fore_lat", "calcn", (0.120, 0.190), "lateral", 0.012),
    ("fore_med", "calcn", (0.120, 0.190), "medial", 0.012),
    ("toe", "toes", (0.000, 0.070), None, 0.010),
)
# Contact groups observed and reported: foot (calcn spheres) and toes, per side.
CONTACT_GROUPS = ("foot_l", "toes_l", "foot_r", "toes_r")


@dataclasses.dataclass(frozen=True)
class ModelOptions:
    """Structural and solver options of the gait model.

    The defaults are the ones measured for MJX (benchmarks/README.md records each measurement). The
    physics step is not one of them: it is `build_model`'s `timestep`, which the env sets to its
    `EnvConfig.sim_dt`.
    """

    solver: str = "newton"
    """Constraint solver: newton converges in few iterations on this small (nv = 46) dense system."""
    iterations: int = 4
    """Solver iterations. One NaN env makes a vmapped batch run every iteration, so keep this small."""
    ls_iterations: int = 8
    tolerance: float = 1e-6
    cone: str = "pyramidal"
    """Friction cone; pyramidal keeps the Newton Hessian cheap in MJX."""
    jacobian: str = "dense"
    path_point_armature: float = 1.0
    """Armature (kg) of the massless moving-path-point slide joints. Muscle force-velocity damping
    (explicit in MuJoCo) acts on these 1 g DoFs with a lever of 1, and float32 MJX cannot cancel it
    against the equality constraints: with myo-sim's 1e-5 the float32 trajectory leaves native MuJoCo
    by 0.1-1 rad within 0.2 s. 1.0 adds about 1e-3 kg·m² of apparent inertia per knee path point."""
    mtp_armature: float = 0.002
    """Armature (kg·m²) of the toe joints: the toes' 3.8e-4 kg·m² under flexor damping is the next
    stiffest mode in float32."""
    coupled_joint_limits: bool = False
    """Keep myo-sim's range limits on the 28 slide joints that the joint equalities drive. Off: the
    polynomials already fix them, the limits contradict the polynomials at the ends of the knee and
    hip ranges (over-constraining the solver there), and they cost 28 constraint rows per env."""
    foot_friction: float = 1.0
    """Sliding friction of the floor (MuJoCo takes the max over the two geoms)."""
    leg_collisions: bool = False
    """Add shank-shank capsule contacts. Off by default: hip adduction limits keep the legs apart in
    level walking and every pair costs solver rows on every env."""
    floor_size: float = 100.0

    def __post_init__(self):
        if self.solver not in _SOLVERS:
            raise ValueError(f"solver must be one of {sorted(_SOLVERS)}, got {self.solver!r}")
        if self.cone not in _CONES:
            raise ValueError(f"cone must be one of {sorted(_CONES)}, got {self.cone!r}")
        if self.jacobian not in _JACOBIANS:
            raise ValueError(f"jacobian must be one of {sorted(_JACOBIANS)}, got {self.jacobian!r}")
        for name in ("iterations", "ls_iterations"):
            v = getattr(self, name)
            if not (isinstance(v, int) and v >= 1):
                raise ValueError(f"{name} must be an integer >= 1, got {v!r}")
        for name in ("path_point_armature", "mtp_armature"):
            if not getattr(self, name) >= 0:
                raise ValueError(f"{name} must be >= 0, got {getattr(self, name)!r}")


_SOLVERS = {"newton": mujoco.mjtSolver.mjSOL_NEWTON, "cg": mujoco.mjtSolver.mjSOL_CG}
_CONES = {"pyramidal": mujoco.mjtCone.mjCONE_PYRAMIDAL, "elliptic": mujoco.mjtCone.mjCONE_ELLIPTIC}
_JACOBIANS = {"dense": mujoco.mjtJacobian.mjJAC_DENSE, "sparse": mujoco.mjtJacobian.mjJAC_SPARSE}


FMAX_PARAM = 2
"""Column of `actuator_gainprm` and `actuator_biasprm` that holds a MuJoCo muscle's F0 (maximum isometric
force), which scales both its active (gain) and passive (bias) force."""
STRENGTH_FIELDS = ("actuator_gainprm", "actuator_biasprm")
"""The model fields a strength changes (`strength_params`); batch only these over strengths."""


def strength_scale(alpha: float | Mapping[str, float] = 1.0) -> np.ndarray:
    """Per-muscle scale of the maximum isometric force, `[26]` in `MUSCLES` order (validated).

    A float scales all 13 right-leg muscles (paper eq. 2, `right_leg_scale`); a mapping scales the named
    muscles (any of `MUSCLES`), leaving the others at 1.
    """
    if not isinstance(alpha, Mapping):
        return right_leg_scale(_check_alpha(alpha, "right leg"))
    unknown = sorted(set(alpha) - set(MUSCLES))
    if unknown:
        raise ValueError(f"unknown muscle name(s) {unknown} in alpha; allowed: {list(MUSCLES)}")
    scale = np.ones(len(MUSCLES))
    for name, value in alpha.items():
        scale[MUSCLES.index(name)] = _check_alpha(value, name)
    return scale


def right_leg_scale(alpha, xp=np):
    """`[26]` scale: `alpha` for the 13 right-leg muscles, 1 for the left (unchecked; with xp=jax.numpy
    `alpha` may be traced)."""
    return xp.where(np.arange(len(MUSCLES)) < len(RIGHT_MUSCLES), alpha, 1.0)


def _check_alpha(value, what: str) -> float:
    try:
        v = float(value)
    except (TypeError, ValueError):
        raise ValueError(f"alpha for {what} must be a number in (0, 1], got {value!r}") from None
    if not (0.0 < v <= 1.0):
        raise ValueError(f"alpha for {what} must be in (0, 1], got {value!r}")
    return v


def build_spec(
    *, exo: bool = False, options: ModelOptions | None = None, timestep: float = DEFAULT_TIMESTEP
) -> mujoco.MjSpec:
    """The edited MjSpec at full strength (alpha is applied on the compiled model)."""
    import myo_sim

    options = options or ModelOptions()
    if not (isinstance(timestep, int | float) and 0.0 < timestep <= 0.01):
        raise ValueError(f"timestep must be in (0, 0.01] s, got {timestep!r}")
    with mujoco_warnings_logged():
        spec = myo_sim.load_spec("myolegs26")
    spec.modelname = "mjx_gait_myolegs26" + ("_exo" if exo else "")

    # Scene: drop the pedestal, scene mesh, logo and the floor at z = -0.4; add a flat floor at z = 0.
    for geom in list(spec.worldbody.geoms):
        spec.delete(geom)
    spec.worldbody.add_geom(
        name=FLOOR,
        type=mujoco.mjtGeom.mjGEOM_PLANE,
        size=[options.floor_size, options.floor_size, 0.1],
        contype=1,
        conaffinity=1,
        condim=3,
        friction=[options.foot_friction, 0.005, 0.0001],
        rgba=[0.8, 0.8, 0.8, 1.0],
    )
    # Every body geom becomes visual only; contacts come from the fitted primitives below.
    for geom in spec.geoms:
        if geom.name != FLOOR:
            geom.contype = 0
            geom.conaffinity = 0
    # myo-sim's explicit bone-floor and bone-bone pairs (mesh collisions) go too.
    for pair in list(spec.pairs):
        spec.delete(pair)
    for exclude in list(spec.excludes):
        spec.delete(exclude)
    # jointlimitfrc and touch sensors are not in MJX; contact sensors replace the touch ones below.
    for sensor in list(spec.sensors):
        spec.delete(sensor)

    for joint in spec.joints:
        # Slide joints of knee translations and moving path points are driven by equality constraints.
        if joint.type == mujoco.mjtJoint.mjJNT_SLIDE:
            if not options.coupled_joint_limits:
                joint.limited = mujoco.mjtLimited.mjLIMITED_FALSE
            if "translation" not in joint.name:
                joint.armature = options.path_point_armature
        if joint.name.startswith("mtp_angle"):
            joint.armature = options.mtp_armature
    _add_foot_spheres(spec)
    if options.leg_collisions:
        _add_shank_capsules(spec)
    if exo:
        _add_exo(spec)

    # MJX needs zero margins (myo-sim's default class sets 1 mm, also on the geoms added here).
    for geom in spec.geoms:
        geom.margin = 0.0
        geom.gap = 0.0

    opt = spec.option
    opt.timestep = timestep
    opt.solver = _SOLVERS[options.solver]
    opt.iterations = options.iterations
    opt.ls_iterations = options.ls_iterations
    opt.tolerance = options.tolerance
    opt.cone = _CONES[options.cone]
    opt.jacobian = _JACOBIANS[options.jacobian]
    return spec


def _compile(spec: mujoco.MjSpec) -> mujoco.MjModel:
    with mujoco_warnings_logged():
        return spec.compile()


@contextlib.contextmanager
def mujoco_warnings_logged() -> Iterator[None]:
    """MuJoCo's C warnings go to this module's logger meanwhile (debug for the expected ones above).

    MuJoCo's default handler prints them and appends them to MUJOCO_LOG.TXT in the current folder;
    `MjSpec.compile` repeats them as Python warnings, of which the expected ones are dropped."""

    def handler(message: str) -> None:
        expected = message.startswith(_EXPECTED_WARNINGS)
        log.log(logging.DEBUG if expected else logging.WARNING, "MuJoCo: %s", message)

    previous = mujoco.get_mju_user_warning()
    mujoco.set_mju_user_warning(handler)
    try:
        with warnings.catch_warnings():
            for text in _EXPECTED_WARNINGS:
                warnings.filterwarnings("ignore", message=text)
            yield
    finally:
        mujoco.set_mju_user_warning(previous)


def _foot_sphere_name(side: str, suffix: str) -> str:
    return f"contact_{suffix}_{side}"


def _fit_foot_spheres(spec: mujoco.MjSpec) -> list[tuple[str, str, np.ndarray, float]]:
    """Place each sphere so its lowest point is the lowest bone-mesh vertex of its region."""
    probe = _compile(spec)
    out = []
    for side in ("r", "l"):
        lateral_sign = 1.0 if side == "r" else -1.0
        for suffix, body_prefix, (x0, x1), sole_side, radius in _FOOT_SPHERES:
            body = f"{body_prefix}_{side}"
            verts = _mesh_vertices_in_body(probe, f"{body}_geom_1")
            sel = (verts[:, 0] >= x0) & (verts[:, 0] <= x1)
            if sole_side is not None:
                z = verts[:, 2] * lateral_sign
                sel &= (z > 0) if sole_side == "lateral" else (z <= 0)
            region = verts[sel]
            low = region[np.argmin(region[:, 1])]
            centre = np.array([low[0], low[1] + radius, low[2]])
            out.append((body, _foot_sphere_name(side, suffix), centre, radius))
    return out


def _mesh_vertices_in_body(m: mujoco.MjModel, geom_name: str) -> np.ndarray:
    g = m.geom(geom_name)
    mesh = m.geom_dataid[g.id]
    start, count = m.mesh_vertadr[mesh], m.mesh_vertnum[mesh]
    rot = np.zeros(9)
    mujoco.mju_quat2Mat(rot, m.geom_quat[g.id])
    return m.mesh_vert[start : start + count] @ rot.reshape(3, 3).T + m.geom_pos[g.id]


def _add_foot_spheres(spec: mujoco.MjSpec) -> None:
    for body_name, geom_name, centre, radius in _fit_foot_spheres(spec):
        body = spec.body(body_name)
        body.add_geom(
            name=geom_name,
            type=mujoco.mjtGeom.mjGEOM_SPHERE,
            size=[radius, 0, 0],
            pos=centre,
            # contype 0, conaffinity 1: hit by the floor (contype 1) only, never by each other.
            contype=0,
            conaffinity=1,
            condim=3,
            friction=[1.0, 0.005, 0.0001],
            group=3,
            mass=0.0,
            rgba=[0.9, 0.4, 0.2, 0.5],
        )
        # One contact sensor per sphere: MJX's JAX backend supports geom-matched contact sensors.
        spec.add_sensor(
            name=f"force_{geom_name}",
            type=mujoco.mjtSensor.mjSENS_CONTACT,
            objtype=mujoco.mjtObj.mjOBJ_GEOM,
            objname=geom_name,
            reftype=mujoco.mjtObj.mjOBJ_GEOM,
            refname=FLOOR,
            intprm=[2, 1, 1],  # data = force; reduce = mindist; num = 1
        )


def _add_shank_capsules(spec: mujoco.MjSpec) -> None:
    for side in ("r", "l"):
        spec.body(f"tibia_{side}").add_geom(
            name=f"shank_capsule_{side}",
            type=mujoco.mjtGeom.mjGEOM_CAPSULE,
            fromto=[0, -0.05, 0, 0, -0.35, 0],
            size=[0.04, 0, 0],
            contype=2,  # bit 2: the shanks collide with each other only
            conaffinity=2,
            group=3,
            mass=0.0,
        )


def _add_exo(spec: mujoco.MjSpec) -> None:
    """The device: one rigid body on the distal right shank carrying all 1.165 kg, and the actuator."""
    tibia = spec.body("tibia_r")
    # tibia_r's frame sits at the knee; the ankle (talus) is 0.4 m below along -y.
    # The cuff's mass centre is 0.30 m below the knee: distal shank, above the malleoli.
    radius, length = 0.055, 0.12
    ixx = EXO_MASS * (radius**2 / 2 + length**2 / 12)  # thin-walled tube: I_axis = m r^2, I_perp
    iyy = EXO_MASS * radius**2
    cuff = tibia.add_body(
        name=EXO_BODY,
        pos=[0.0, -0.30, 0.0],
        mass=EXO_MASS,
        ipos=[0.0, 0.0, 0.0],
        inertia=[ixx, iyy, ixx],
    )
    cuff.add_geom(
        name="exo_r_cuff_geom",
        type=mujoco.mjtGeom.mjGEOM_CYLINDER,
        size=[radius, length / 2, 0],
        quat=[0.7071068, 0.7071068, 0, 0],  # cylinder axis (z) along the shank (y)
        contype=0,
        conaffinity=0,
        mass=0.0,
        group=1,
        rgba=[0.2, 0.3, 0.8, 0.6],
    )
    spec.add_actuator(
        name=EXO_ACTUATOR,
        target=EXO_JOINT,
        trntype=mujoco.mjtTrn.mjTRN_JOINT,
        gaintype=mujoco.mjtGain.mjGAIN_FIXED,
        biastype=mujoco.mjtBias.mjBIAS_NONE,
        dyntype=mujoco.mjtDyn.mjDYN_NONE,
        gear=[EXO_PEAK_TORQUE, 0, 0, 0, 0, 0],
        gainprm=[1.0] + [0.0] * 9,
        ctrllimited=1,
        ctrlrange=[-1.0, 0.0],
    )


def build_model(
    *,
    exo: bool = False,
    alpha: float | Mapping[str, float] = 1.0,
    timestep: float = DEFAULT_TIMESTEP,
    **options,
) -> mujoco.MjModel:
    """The native MuJoCo model that the MJX environment runs.

    Args:
      exo: add the right-ankle exoskeleton (`Exo_R` and its 1.165 kg).
      alpha: right-leg strength (0, 1], or a mapping muscle name -> scale for per-muscle weakness.
      timestep: physics step (s), in (0, 0.01]; the env passes its `EnvConfig.sim_dt`.
      **options: fields of `ModelOptions` (iterations, solver, ...).
    Returns:
      The compiled `mujoco.MjModel` with muscle forces scaled by alpha: compiled at full strength, then
      weakened once (`apply_strength_np`).
    """
    model_options = _options(options)
    scale = strength_scale(alpha)
    m = _compile(build_spec(exo=exo, options=model_options, timestep=timestep))
    apply_strength_np(m, scale)
    return m


def _options(options: Mapping) -> ModelOptions:
    allowed = {f.name for f in dataclasses.fields(ModelOptions)}
    unknown = sorted(set(options) - allowed)
    if unknown:
        raise ValueError(f"unknown model option(s) {unknown}; allowed: {sorted(allowed | {'timestep'})}")
    return ModelOptions(**options)


def muscle_ids(m: mujoco.MjModel) -> np.ndarray:
    """Actuator ids of the 26 muscles in `MUSCLES` order."""
    return np.array([mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_ACTUATOR, n) for n in MUSCLES])


def strength_params(gainprm, biasprm, scale, ids, xp=np):
    """The actuator parameters at strength `scale`: each muscle's F0 (`FMAX_PARAM`) times its scale.

    The one definition of how a strength becomes model parameters, for native models (`xp=numpy`,
    float64) and mjx.Models (`xp=jax.numpy`: jit- and vmap-safe, `scale` may be traced).

    Args:
      gainprm, biasprm: `[nu, 10]` actuator parameters at full strength.
      scale: `[26]` per-muscle scale in `MUSCLES` order (`strength_scale`, `right_leg_scale`).
      ids: `[26]` numpy actuator ids of the muscles (`muscle_ids`).
    Returns:
      `(gainprm, biasprm)`, `[nu, 10]` each; every other entry is multiplied by exactly 1.
    """
    ids = np.asarray(ids)
    shape = np.shape(gainprm)
    is_fmax = np.zeros(shape, bool)
    is_fmax[ids, FMAX_PARAM] = True
    which = np.zeros(shape, int)  # the entry of `scale` that each F0 takes
    which[ids, FMAX_PARAM] = np.arange(len(ids))
    factor = xp.where(is_fmax, xp.asarray(scale)[which], 1.0)
    return xp.asarray(gainprm) * factor, xp.asarray(biasprm) * factor


def read_strength(gainprm, full_gainprm, ids):
    """`[26]` per-muscle scale of a model's `gainprm` against its full-strength one (`strength_params`'s
    inverse; numpy or jax arrays, `gainprm` may be traced)."""
    ids = np.asarray(ids)
    return gainprm[ids, FMAX_PARAM] / full_gainprm[ids, FMAX_PARAM]


def apply_strength_np(m: mujoco.MjModel, scale: np.ndarray) -> None:
    """Weaken the native model `m`, compiled at full strength, to `scale` (`[26]`) in place
    (`strength_params`; on a weakened model the scales would compound)."""
    gain, bias = strength_params(m.actuator_gainprm, m.actuator_biasprm, scale, muscle_ids(m))
    m.actuator_gainprm[:] = gain
    m.actuator_biasprm[:] = bias


def apply_strength(mx, full_gainprm, full_biasprm, scale, ids):
    """The mjx.Model `mx` at strength `scale` (`strength_params`; jit- and vmap-safe, `scale` may be traced).

    Args:
      mx: an `mjx.Model`.
      full_gainprm, full_biasprm: `[nu, 10]` full-strength actuator parameters.
      scale: `[26]` per-muscle scale in `MUSCLES` order.
      ids: `[26]` numpy actuator ids of the muscles.
    """
    import jax.numpy as jnp

    gain, bias = strength_params(full_gainprm, full_biasprm, scale, ids, xp=jnp)
    return mx.replace(actuator_gainprm=gain, actuator_biasprm=bias)


def contact_sensor_slices(m: mujoco.MjModel) -> dict[str, np.ndarray]:
    """Sensordata addresses of the normal force of each contact group (`CONTACT_GROUPS`)."""
    groups = {}
    for group in CONTACT_GROUPS:
        part, side = group.split("_")
        suffixes = [s for s, body, *_ in _FOOT_SPHERES if (body == "calcn") == (part == "foot")]
        adrs = []
        for suffix in suffixes:
            sid = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_SENSOR, f"force_{_foot_sphere_name(side, suffix)}")
            adrs.append(m.sensor_adr[sid])  # force data: normal component first, in the contact frame
        groups[group] = np.array(adrs)
    return groups


def describe(m: mujoco.MjModel) -> dict:
    """Facts of a built model for notebooks, logs and the README."""
    ids = muscle_ids(m)
    fmax = m.actuator_gainprm[ids, FMAX_PARAM]
    exo = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_ACTUATOR, EXO_ACTUATOR)
    return {
        "nq": int(m.nq),
        "nv": int(m.nv),
        "nu": int(m.nu),
        "neq": int(m.neq),
        "contact_geoms": [
            m.geom(i).name for i in range(m.ngeom) if m.geom_contype[i] or m.geom_conaffinity[i]
        ],
        "mass_kg": float(m.body_mass.sum()),
        "timestep": float(m.opt.timestep),
        "fmax_right_N": dict(zip(RIGHT_MUSCLES, fmax[:13].round(1).tolist(), strict=True)),
        "fmax_left_N": dict(zip(LEFT_MUSCLES, fmax[13:].round(1).tolist(), strict=True)),
        "exo": exo >= 0,
    }

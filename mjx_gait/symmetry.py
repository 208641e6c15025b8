"""Left-right mirror maps of the gait model: its state, the env's observation and the muscle action.

The sagittal mirror image of a gait state is a state of the other leg half a gait cycle later: mirror the
world across the walking plane (the plane through the pelvis's anterior and vertical axes when it faces
+x; `reference.facing_quat`), swap every `_r` joint, muscle and contact group with its `_l` partner, and
shift the phase by one half. For a healthy, symmetric model the physics commutes with this map (tests/
test_symmetry.py checks it against native MuJoCo), so a symmetric policy obeys
pi(M_s s) = M_a pi(s). `ppo.PPOConfig.mirror_coef` adds that as a loss (Yu, Turk & Liu 2018, "Learning
symmetric and low-energy locomotion", ACM TOG 37(4)); it is meant for the healthy baseline only, whose
left-right asymmetry is a training defect rather than the quantity the study measures.

Every joint's mirror sign is derived from the model: a hinge whose partner's world axis is the reflected
axis turns the other way (sign -1), one whose axis is the negated reflection keeps its sign; slides the
opposite way round. In myolegs26 that is -1 for hip adduction and rotation, whose left axes are not
mirrored (`reference.MIRROR_SIGNS`), and for the medio-lateral slides of the moving path points.

myo-sim's myolegs26 is mirror symmetric but for a few local offsets (tests/test_symmetry.py pins them): the
toes' centre of mass has the same lateral offset (z = -0.0175 m) on both sides (0.22 kg, 3.5 cm apart from
the mirror image), and the moving path points of vasti, hamstrings and rectus femoris sit 3.6, 0.66 and
0.002 mm off theirs. Over the reference gait (50 phases, native MuJoCo) that changes only the vasti's
length (by at most 0.9 mm, 0.9 % of its force at full activation) and the hamstrings' (0.06 mm, 0.1 %).
"""

from __future__ import annotations

import dataclasses
import re
from collections.abc import Sequence

import mujoco
import numpy as np

from mjx_gait import model as model_lib
from mjx_gait import reference as reference_lib

_SIDE = re.compile(r"_([rl])(?=$|[_-])")
_HINGE, _SLIDE = int(mujoco.mjtJoint.mjJNT_HINGE), int(mujoco.mjtJoint.mjJNT_SLIDE)
REFLECT = np.diag([1.0, -1.0, 1.0])
"""World reflection across the walking plane (x forward, z up): y -> -y."""


def mirror_name(name: str) -> str:
    """The other side's name: every `_r` that ends a word (before `_`, `-` or the end) becomes `_l` and
    vice versa (`rect_fem_r_rect_fem_r-P3_x` <-> `rect_fem_l_rect_fem_l-P3_x`; `hip_rotation_r` keeps
    its `_rotation`)."""
    return _SIDE.sub(lambda m: "_l" if m.group(1) == "r" else "_r", name)


@dataclasses.dataclass(frozen=True, eq=False)
class SignedPermutation:
    """`x -> x[..., perm] * sign`: a linear map that permutes and negates entries (numpy or jax arrays)."""

    perm: np.ndarray
    sign: np.ndarray

    def __post_init__(self):
        perm, sign = np.asarray(self.perm), np.asarray(self.sign, np.float32)
        if perm.ndim != 1 or perm.shape != sign.shape or sorted(perm.tolist()) != list(range(len(perm))):
            raise ValueError(f"perm must be a permutation of 0..{len(perm) - 1} with one sign each")
        object.__setattr__(self, "perm", perm)
        object.__setattr__(self, "sign", sign)

    def __call__(self, x):
        return x[..., self.perm] * self.sign.astype(x.dtype)

    def __eq__(self, other) -> bool:
        return (isinstance(other, SignedPermutation) and np.array_equal(self.perm, other.perm)
                and np.array_equal(self.sign, other.sign))

    __hash__ = None

    @property
    def size(self) -> int:
        return len(self.perm)

    def is_involution(self) -> bool:
        """M(M(x)) = x: the mirror of a mirror image is the original."""
        x = np.arange(1.0, self.size + 1.0)
        return bool(np.array_equal(self(self(x)), x))


def _partner(model: mujoco.MjModel, obj: mujoco.mjtObj, i: int, strict: bool = True) -> int:
    """The id of object i's mirror partner (i itself for a name without a side); -1 for a sided name
    without a partner unless `strict`, which makes that a ValueError."""
    name = mujoco.mj_id2name(model, obj, i)
    if name is None or mirror_name(name) == name:
        return i
    j = mujoco.mj_name2id(model, obj, mirror_name(name))
    if j < 0 and strict:
        raise ValueError(f"{name!r} has no mirror partner {mirror_name(name)!r} in the model")
    return j


def _quat_mat(q) -> np.ndarray:
    out = np.zeros(9)
    mujoco.mju_quat2Mat(out, np.asarray(q, np.float64))
    return out.reshape(3, 3)


class ModelMirror:
    """The mirror maps of one model's state: qpos, qvel, muscle activations and ctrl (numpy, float64)."""

    def __init__(self, model: mujoco.MjModel, pelvis_body: str = "pelvis"):
        self.model = m = model
        free = np.flatnonzero(m.jnt_type == int(mujoco.mjtJoint.mjJNT_FREE))
        if len(free) != 1 or m.jnt_qposadr[free[0]] != 0:
            raise ValueError("the mirror maps need one free joint (the root) at qpos[0:7]")
        self.facing = np.asarray(reference_lib.facing_quat(m, pelvis_body), np.float64)
        r0 = _quat_mat(self.facing)
        # The root frame's reflection: S_b = R0^T S R0, so that R -> S R S_b maps the facing pose to itself.
        self.body_reflect = r0.T @ REFLECT @ r0

        data = mujoco.MjData(m)
        data.qpos[:] = m.qpos0
        data.qpos[3:7] = self.facing
        mujoco.mj_kinematics(m, data)
        qperm, qsign = np.arange(m.nq), np.ones(m.nq)
        vperm, vsign = np.arange(m.nv), np.ones(m.nv)
        self.joint_signs: dict[str, float] = {}
        joint = mujoco.mjtObj.mjOBJ_JOINT
        for j in range(m.njnt):
            if j == free[0]:
                continue
            k = _partner(m, joint, j)
            if m.jnt_type[j] != m.jnt_type[k] or m.jnt_type[j] not in (_HINGE, _SLIDE):
                raise ValueError(f"joint {mujoco.mj_id2name(m, joint, j)!r}: only hinge and slide joints "
                                 "pair with a mirror partner of the same type")
            along = float(np.dot(REFLECT @ data.xaxis[j], data.xaxis[k]))
            if abs(abs(along) - 1.0) > 1e-6:
                raise ValueError(f"joint {mujoco.mj_id2name(m, joint, j)!r}: its partner's axis is not the "
                                 f"mirror image of its own (cosine {along:+.3f})")
            # A reflection reverses a rotation's sense and keeps a translation's.
            sign = float(np.round(-along if m.jnt_type[j] == _HINGE else along))
            qperm[m.jnt_qposadr[j]], qsign[m.jnt_qposadr[j]] = m.jnt_qposadr[k], sign
            vperm[m.jnt_dofadr[j]], vsign[m.jnt_dofadr[j]] = m.jnt_dofadr[k], sign
            self.joint_signs[mujoco.mj_id2name(m, joint, j)] = sign
        # Root: world position and linear velocity reflect; the root-frame angular velocity (a pseudovector)
        # maps by -S_b.
        qsign[:3] = np.diag(REFLECT)
        vsign[:3] = np.diag(REFLECT)
        self._joint_q = SignedPermutation(qperm, qsign)
        self._joint_v = SignedPermutation(vperm, vsign)
        self._omega = -self.body_reflect

        actuator = mujoco.mjtObj.mjOBJ_ACTUATOR
        partners = np.array([_partner(m, actuator, a) for a in range(m.nu)])
        self.ctrl = SignedPermutation(partners, np.ones(m.nu))
        act_of = {a: m.actuator_actadr[a] for a in range(m.nu) if m.actuator_actnum[a] == 1}
        if m.na != len(act_of):
            raise ValueError("the mirror maps need one activation per actuator with activation dynamics")
        aperm = np.arange(m.na)
        for a, adr in act_of.items():
            aperm[adr] = act_of[self.ctrl.perm[a]]
        self.act = SignedPermutation(aperm, np.ones(m.na))

    def qpos(self, qpos: np.ndarray) -> np.ndarray:
        """Mirror image of a qpos (root quaternion: R -> S R S_b)."""
        out = self._joint_q(np.asarray(qpos, np.float64))
        rot = REFLECT @ _quat_mat(qpos[3:7]) @ self.body_reflect
        quat = np.zeros(4)
        mujoco.mju_mat2Quat(quat, rot.ravel())
        out[3:7] = quat
        return out

    def qvel(self, qvel: np.ndarray) -> np.ndarray:
        out = self._joint_v(np.asarray(qvel, np.float64))
        out[3:6] = self._omega @ qvel[3:6]
        return out

    def omega_map(self) -> SignedPermutation:
        """-S_b as a signed permutation (it is one when the facing rotation is a multiple of 90 degrees)."""
        return _as_signed_permutation(self._omega, "the root-frame angular velocity's mirror map")


def _as_signed_permutation(matrix: np.ndarray, what: str) -> SignedPermutation:
    rounded = np.round(matrix)
    if not np.allclose(matrix, rounded, atol=1e-9) or not np.all(np.abs(rounded).sum(axis=1) == 1):
        raise ValueError(f"{what} is not a signed permutation: {np.array2string(matrix, precision=3)}")
    perm = np.abs(rounded).argmax(axis=1)
    return SignedPermutation(perm, rounded[np.arange(len(perm)), perm])


def observation_map(mirror: ModelMirror, *, observe_heading: bool) -> SignedPermutation:
    """Mirror map of `GaitEnv`'s `obs["state"]` (the layout in `env`'s docstring), for a phase half a
    cycle on."""
    m = mirror.model
    joint = mujoco.mjtObj.mjOBJ_JOINT
    legs = [mujoco.mj_name2id(m, joint, n) for n in model_lib.LEG_JOINTS]
    leg_index = {j: i for i, j in enumerate(legs)}
    leg_perm = np.array([leg_index[_partner(m, joint, j)] for j in legs])
    leg_sign = np.array([mirror.joint_signs[n] for n in model_lib.LEG_JOINTS])
    omega = mirror.omega_map()
    groups = list(model_lib.CONTACT_GROUPS)
    parts: list[tuple[Sequence[int], Sequence[float]]] = [
        (leg_perm, leg_sign),  # [0:12] angles
        (leg_perm, leg_sign),  # [12:24] velocities
        ([0], [1.0]),  # [24] pelvis height
        ([0, 1], [-1.0, 1.0]),  # [25:27] roll, pitch
        ([0, 1, 2], [1.0, -1.0, 1.0]),  # [27:30] heading-frame velocity: y is lateral
        (omega.perm, omega.sign),  # [30:33] root-frame angular velocity
        (mirror.act.perm, mirror.act.sign),  # [33:59] activations
        ([groups.index(mirror_name(g)) for g in groups], [1.0] * len(groups)),  # [59:63] contact forces
        ([0, 1], [-1.0, -1.0]),  # [63:65] cos, sin of 2 pi phase: half a cycle on
    ]
    if observe_heading:
        parts.append(([0, 1], [1.0, -1.0]))  # cos, sin of the yaw
    perm, sign, offset = [], [], 0
    for p, s in parts:
        perm.extend(np.asarray(p) + offset)
        sign.extend(s)
        offset += len(p)
    return SignedPermutation(np.array(perm), np.array(sign))


def human_action_map() -> SignedPermutation:
    """Mirror map of the human actor's action (`model.MUSCLES` order: the right muscles, then the left)."""
    muscles = list(model_lib.MUSCLES)
    partners = np.array([muscles.index(mirror_name(n)) for n in muscles])
    return SignedPermutation(partners, np.ones(len(muscles)))

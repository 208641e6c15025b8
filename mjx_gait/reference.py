"""Reference gait: periodic Fourier joint kinematics, retiming, the built-in gait, forward kinematics.

The imitation reward (paper, Method, "Reward Structure", eq. 4) tracks reference joint positions, joint
velocities scaled by rho, and feet/toes positions. The built-in reference is derived by
`scripts/derive_reference.py` from MyoSuite's sample gait cycle (Apache-2.0) and committed as
`assets/reference_gait.json`; the JSON holds the provenance, sign conventions and derivation notes.

Conventions (all joints in the myolegs26 model's own convention, radians):
  * phase in [0, 1), 0 = right heel strike;
    q(phase) = c0 + sum_n c_n cos(2 pi n phase) + s_n sin(2 pi n phase), stored as `[c0, c_1..c_H, s_1..s_H]`.
  * reference world frame: +x forward (the mean pelvis heading), +y left, +z up, floor at z = 0.
  * pelvis orientation: extrinsic x-y-z Euler angles (roll about x, then pitch about y, then yaw about z,
    i.e. R = Rz(yaw) Ry(pitch) Rx(roll)) of the pelvis relative to its neutral pose facing +x; positive
    pitch tilts the pelvis forward (anterior tilt), positive roll raises the left side.

This module is what the env and training read: `ReferenceGait`, the Fourier helpers, the reference JSON
(`load_reference`, `save_reference`) and the forward-kinematics tables (`make_reference_table`).

A user's recording (OpenSim `.mot`/`.sto` or CSV joint angles) becomes a reference in
`mjx_gait.reference_import` (parsing, sign conventions, stride detection, the fit, `write_mot`, and the
CLI `python -m mjx_gait.reference FILE --out my_ref.json`, which writes the JSON that
`EnvConfig.reference` (`python -m mjx_gait.train --env reference=my_ref.json`) loads). Its names stay
importable from here (`reference.fit_reference`, ...): the module `__getattr__` at the bottom loads them
on first use, and `load_reference` imports a `.mot`/`.sto`/`.csv` through it.

Device-side parts (`ReferenceGait` methods, `ReferenceTable` lookups, the Fourier helpers) are pure JAX and
jit/vmap-safe. Host-side parts (JSON, forward kinematics with native MuJoCo) use numpy.
"""

from __future__ import annotations

import json
import math
import sys
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
from flax import struct

from mjx_gait import model as model_lib
from mjx_gait._assets import asset_path

REFERENCE_JOINTS: tuple[str, ...] = model_lib.TRACKED_JOINTS
"""Tracked joints, in the order of `ReferenceGait.qpos`."""

PELVIS_CHANNELS: tuple[str, ...] = ("roll", "pitch", "yaw", "forward_velocity")
"""Rows of `ReferenceGait.pelvis_coeffs`: Euler angles (rad) and forward velocity (m/s)."""

END_EFFECTOR_BODIES: tuple[str, ...] = ("calcn_r", "toes_r", "calcn_l", "toes_l")
"""End effectors of the ee reward: body origins of the heel (calcaneus; near the ankle-side heel) and the
toes (at the metatarsophalangeal joint), right then left. Body origins exist in every myolegs variant,
whatever its contact geoms or sites."""

DEFAULT_TARGET_SPEED = 1.25
"""Nominal reference gait speed of the paper (m/s)."""

MYOLEGS26_FACING_QUAT: tuple[float, float, float, float] = (math.sqrt(0.5), 0.0, 0.0, math.sqrt(0.5))
"""Root-joint rotation (w, x, y, z) that turns myolegs26 from its native heading (-y) to +x."""

MAX_ANGLE = math.pi
"""Largest |angle| (rad) accepted from a file (reference JSON or recording): past half a turn it is no
joint angle (or degrees read as radians)."""

_BUILTIN_NAMES = ("myosuite", "default", "builtin")
_FORMAT = "mjx_gait.reference_gait/1"
_PELVIS_ANGLES = ("pelvis_roll", "pelvis_pitch", "pelvis_yaw")  # `ReferenceFit.channels` names


class ReferenceFileError(ValueError):
    """A reference file that cannot be used: unreadable, malformed, or holding impossible values."""


def fourier_basis(phase, num_harmonics: int, xp=jnp):
    """Fourier basis `[1, cos(2 pi n phase)_{n=1..H}, sin(2 pi n phase)_{n=1..H}]`: [...] -> [..., 2H+1]."""
    n = xp.arange(1, num_harmonics + 1)
    angle = 2.0 * np.pi * xp.asarray(phase)[..., None] * n
    return xp.concatenate([xp.ones_like(angle[..., :1]), xp.cos(angle), xp.sin(angle)], axis=-1)


def fourier_basis_derivative(phase, num_harmonics: int, xp=jnp):
    """d/dphase of `fourier_basis`: [...] -> [..., 2H+1]."""
    n = xp.arange(1, num_harmonics + 1)
    angle = 2.0 * np.pi * xp.asarray(phase)[..., None] * n
    w = 2.0 * np.pi * n
    return xp.concatenate([xp.zeros_like(angle[..., :1]), -w * xp.sin(angle), w * xp.cos(angle)], axis=-1)


def num_harmonics_of(coeffs) -> int:
    """Number of harmonics H of coefficients `[..., 2H+1]`."""
    return (coeffs.shape[-1] - 1) // 2


def fourier_eval(coeffs, phase, xp=jnp):
    """Evaluate coefficients `[C, 2H+1]` at `phase` [...] -> [..., C]."""
    return fourier_basis(phase, num_harmonics_of(coeffs), xp) @ xp.asarray(coeffs).T


def fourier_eval_derivative(coeffs, phase, xp=jnp):
    """d/dphase of `fourier_eval`: [..., C]."""
    return fourier_basis_derivative(phase, num_harmonics_of(coeffs), xp) @ xp.asarray(coeffs).T


def forward_displacement(velocity_coeffs, period, phase, xp=jnp):
    """Time integral from phase 0 of a velocity series [2H+1] over a stride of `period` s: [...] -> [...]."""
    v = xp.asarray(velocity_coeffs)
    h = num_harmonics_of(v)
    n = xp.arange(1, h + 1)
    phase = xp.asarray(phase)
    angle = 2.0 * np.pi * phase[..., None] * n
    periodic = (v[1 : h + 1] * xp.sin(angle) + v[h + 1 :] * (1.0 - xp.cos(angle))) / (2.0 * np.pi * n)
    return period * (v[0] * phase + periodic.sum(-1))


def fit_fourier(phase: np.ndarray, values: np.ndarray, num_harmonics: int) -> np.ndarray:
    """Least-squares periodic fit (host): phase [P] (period 1), values [P, C] -> coefficients [C, 2H+1]."""
    phase = np.asarray(phase, dtype=np.float64)
    values = np.asarray(values, dtype=np.float64).reshape(len(phase), -1)
    distinct = len(np.unique(np.round(np.mod(phase, 1.0), 12)))
    if distinct < 2 * num_harmonics + 1:
        raise ValueError(
            f"{distinct} distinct phases cannot determine {num_harmonics} harmonics "
            f"(need at least {2 * num_harmonics + 1}); pass fewer num_harmonics or more samples"
        )
    basis = fourier_basis(phase, num_harmonics, np)
    coeffs, *_ = np.linalg.lstsq(basis, values, rcond=None)
    return coeffs.T


def euler_xyz_to_quat(euler, xp=jnp):
    """Extrinsic x-y-z Euler angles [..., 3] (R = Rz(yaw) Ry(pitch) Rx(roll)) -> quaternion wxyz [..., 4]."""
    half = xp.asarray(euler) * 0.5
    cr, sr = xp.cos(half[..., 0]), xp.sin(half[..., 0])
    cp, sp = xp.cos(half[..., 1]), xp.sin(half[..., 1])
    cy, sy = xp.cos(half[..., 2]), xp.sin(half[..., 2])
    return xp.stack(
        [
            cr * cp * cy + sr * sp * sy,
            sr * cp * cy - cr * sp * sy,
            cr * sp * cy + sr * cp * sy,
            cr * cp * sy - sr * sp * cy,
        ],
        axis=-1,
    )


def quat_mul(a, b, xp=jnp):
    """Hamilton product of quaternions [..., 4] (w, x, y, z)."""
    a, b = xp.asarray(a), xp.asarray(b)
    aw, ax, ay, az = a[..., 0], a[..., 1], a[..., 2], a[..., 3]
    bw, bx, by, bz = b[..., 0], b[..., 1], b[..., 2], b[..., 3]
    return xp.stack(
        [
            aw * bw - ax * bx - ay * by - az * bz,
            aw * bx + ax * bw + ay * bz - az * by,
            aw * by - ax * bz + ay * bw + az * bx,
            aw * bz + ax * by - ay * bx + az * bw,
        ],
        axis=-1,
    )


@struct.dataclass
class ReferenceGait:
    """A periodic reference gait: J joint angles and the pelvis as Fourier series of the gait phase.

    Fields:
      joint_names: the J joint names (static), in the myolegs26 convention.
      coeffs: [J, 2H+1] joint angle coefficients (rad).
      pelvis_coeffs: [4, 2H+1] pelvis roll, pitch, yaw (rad) and forward velocity (m/s) coefficients.
      period: stride period (s) at which `qvel` and the pelvis velocity are expressed.
    """

    joint_names: tuple[str, ...] = struct.field(pytree_node=False)
    coeffs: Any
    pelvis_coeffs: Any
    period: Any

    @property
    def num_harmonics(self) -> int:
        return num_harmonics_of(self.coeffs)

    @property
    def speed(self):
        """Mean forward speed (m/s): the constant term of the forward velocity."""
        return self.pelvis_coeffs[3, 0]

    @property
    def stride_length(self):
        """Distance walked per stride (m)."""
        return self.speed * self.period

    def index(self, name: str) -> int:
        """Position of joint `name` in `qpos`."""
        if name not in self.joint_names:
            raise ValueError(
                f"joint {name!r} is not in the reference; allowed: {', '.join(self.joint_names)}"
            )
        return self.joint_names.index(name)

    def qpos(self, phase):
        """Joint angles (rad): phase [...] -> [..., J]."""
        return fourier_eval(self.coeffs, phase)

    def qvel(self, phase):
        """Joint angular velocities (rad/s) at this reference's own period: phase [...] -> [..., J]."""
        return fourier_eval_derivative(self.coeffs, phase) / self.period

    def pelvis_euler(self, phase):
        """Pelvis (roll, pitch, yaw) in rad, extrinsic x-y-z, reference world frame: [...] -> [..., 3]."""
        return fourier_eval(self.pelvis_coeffs[:3], phase)

    def pelvis_euler_rate(self, phase):
        """Time derivative (rad/s) of `pelvis_euler`: [...] -> [..., 3]."""
        return fourier_eval_derivative(self.pelvis_coeffs[:3], phase) / self.period

    def pelvis_quat(self, phase, facing=MYOLEGS26_FACING_QUAT):
        """Root free-joint quaternion (w, x, y, z), pelvis Euler rotation times `facing`: [...] -> [..., 4].

        `facing` turns the model's native heading to +x (`facing_quat(model)`); the default suits myolegs26.
        """
        q = euler_xyz_to_quat(self.pelvis_euler(phase))
        return quat_mul(q, jnp.broadcast_to(jnp.asarray(facing, dtype=q.dtype), q.shape))

    def pelvis_forward_velocity(self, phase):
        """Pelvis forward (+x) velocity (m/s): [...] -> [...]."""
        return fourier_eval(self.pelvis_coeffs[3:4], phase)[..., 0]

    def pelvis_forward_displacement(self, phase):
        """Pelvis forward distance (m) walked since phase 0, for phase in [0, 1]: [...] -> [...].

        Integral of `pelvis_forward_velocity` over time; equals `stride_length` at phase 1.
        """
        return forward_displacement(self.pelvis_coeffs[3], self.period, phase)

    def speed_scale(self, target_speed=DEFAULT_TARGET_SPEED):
        """rho of eq. 4: target speed / this reference's own speed.

        Keeping the kinematics per phase and the stride length, walking at `target_speed` shortens the
        period by rho, so the reference joint velocities at the target speed are `rho * qvel`.
        """
        return target_speed / self.speed

    def at_speed(self, target_speed=DEFAULT_TARGET_SPEED) -> ReferenceGait:
        """Retimed to `target_speed` (m/s): angles per phase and stride length kept, period divided by rho.

        `ref.at_speed(v).qvel(phase) == ref.speed_scale(v) * ref.qvel(phase)`.
        """
        xp = _xp(self.pelvis_coeffs, target_speed)
        rho = self.speed_scale(target_speed)
        scale = xp.stack([xp.ones_like(rho), xp.ones_like(rho), xp.ones_like(rho), rho])
        return self.replace(period=self.period / rho, pelvis_coeffs=self.pelvis_coeffs * scale[:, None])

    def truncate(self, num_harmonics: int) -> ReferenceGait:
        """Keep the first `num_harmonics` harmonics (a low-pass filter of the gait)."""
        if not 0 <= num_harmonics <= self.num_harmonics:
            raise ValueError(f"num_harmonics must be in [0, {self.num_harmonics}], got {num_harmonics}")
        h = self.num_harmonics
        keep = np.r_[0, 1 : num_harmonics + 1, h + 1 : h + 1 + num_harmonics]
        return self.replace(coeffs=self.coeffs[:, keep], pelvis_coeffs=self.pelvis_coeffs[:, keep])

    def shifted(self, offset: float) -> ReferenceGait:
        """This reference with its phase origin moved to `offset`: new.qpos(p) == self.qpos(p + offset)."""
        xp = _xp(self.coeffs, self.pelvis_coeffs, offset)
        h = self.num_harmonics
        angle = 2.0 * np.pi * xp.arange(1, h + 1) * offset
        c, s = xp.cos(angle), xp.sin(angle)

        def shift(x):
            a, b = x[:, 1 : h + 1], x[:, h + 1 :]
            return xp.concatenate([x[:, :1], a * c + b * s, b * c - a * s], axis=1)

        return self.replace(coeffs=shift(self.coeffs), pelvis_coeffs=shift(self.pelvis_coeffs))

    def symmetrized(self) -> ReferenceGait:
        """Left-right symmetric version: each leg the mean of itself and the other leg's mirror image half
        a cycle away (in myolegs26 the mirror image negates hip adduction and rotation: `MIRROR_SIGNS`).

        The pelvis keeps its symmetric parts: pitch and forward velocity (even harmonics), roll and yaw
        (odd harmonics, which change sign half a cycle later).
        """
        xp = _xp(self.coeffs, self.pelvis_coeffs)
        h = self.num_harmonics
        n = np.r_[0, np.arange(1, h + 1), np.arange(1, h + 1)]
        half = (-1.0) ** n  # q(phase + 1/2) flips the odd harmonics
        rows = list(self.coeffs)
        for j in _SIDED_JOINTS:
            side_r, side_l, mirror = self.index(f"{j}_r"), self.index(f"{j}_l"), MIRROR_SIGNS.get(j, 1.0)
            right = 0.5 * (self.coeffs[side_r] + mirror * half * self.coeffs[side_l])
            rows[side_r], rows[side_l] = right, mirror * half * right
        even = (n % 2 == 0).astype(np.float64)
        mask = np.stack([1.0 - even, even, 1.0 - even, even])
        return self.replace(coeffs=xp.stack(rows), pelvis_coeffs=self.pelvis_coeffs * mask)


_SIDED_JOINTS = ("hip_flexion", "hip_adduction", "hip_rotation", "knee_angle", "ankle_angle")
MIRROR_SIGNS: Mapping[str, float] = {"hip_adduction": -1.0, "hip_rotation": -1.0}
"""Left angle = sign x right angle for the mirror image of a leg pose: myolegs26's left hip adduction and
rotation axes are the right ones, not mirrored (`myolegs26_chain.xml`; tests/test_reference.py checks it on
the model), so the same anatomical motion has the opposite sign on the left."""


def _xp(*values):
    """numpy for host values (keeps float64), jax.numpy for device arrays and tracers."""
    return jnp if any(isinstance(v, jax.Array) for v in values) else np


def _as_host(reference: ReferenceGait) -> ReferenceGait:
    """Copy of `reference` with float64 numpy leaves, for host-side evaluation."""
    return jax.tree.map(lambda x: np.asarray(x, dtype=np.float64), reference)


def load_reference(
    name_or_path: str | Path | None = None, *, num_harmonics: int | None = None, **import_options
) -> ReferenceGait:
    """Load a reference gait.

    Args:
      name_or_path: None or "myosuite" for the built-in reference (`assets/reference_gait.json`); a path to a
        reference JSON (as written by `save_reference`); or a path to a `.mot`/`.sto`/`.csv` file, imported
        with `import_reference(path, **import_options)`.
      num_harmonics: keep this many harmonics; default: the JSON's `default_num_harmonics` (all for files).
    """
    if name_or_path is None or str(name_or_path).lower() in _BUILTIN_NAMES:
        path = asset_path("reference_gait.json")
    else:
        path = Path(name_or_path)
    if path.suffix.lower() in (".mot", ".sto", ".csv"):
        from mjx_gait.reference_import import import_reference  # lazy: that module imports this one

        ref = import_reference(path, **import_options)
        return ref if num_harmonics is None else ref.truncate(num_harmonics)
    if import_options:
        raise TypeError(f"options {sorted(import_options)} apply only to .mot/.sto/.csv imports")
    try:
        with open(path, encoding="utf-8") as f:
            data = json.load(f)
    except (UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise ReferenceFileError(
            f"{path}: not a reference JSON ({exc}); pass a .json written by `python -m mjx_gait.reference` "
            "or a .mot/.sto/.csv"
        ) from None
    try:
        return reference_from_dict(data, num_harmonics=num_harmonics)
    except ReferenceFileError as exc:
        raise ReferenceFileError(f"{path}: {exc}") from None


def reference_from_dict(data: Mapping[str, Any], *, num_harmonics: int | None = None) -> ReferenceGait:
    """Build a `ReferenceGait` from the JSON structure of `assets/reference_gait.json`.

    Raises `ReferenceFileError` for a wrong format, missing or ragged coefficients, an unknown joint, a
    period or coefficients that are not finite, and angles past half a turn.
    """
    if not isinstance(data, Mapping) or data.get("format") != _FORMAT:
        found = data.get("format") if isinstance(data, Mapping) else type(data).__name__
        raise ReferenceFileError(f"not a reference gait file: format is {found!r}, expected {_FORMAT!r}")
    try:
        names = tuple(data["joints"])
        coeffs = np.asarray([data["joints"][n] for n in names], dtype=np.float64)
        pelvis = np.asarray([data["pelvis"][c] for c in PELVIS_CHANNELS], dtype=np.float64)
        period = float(data["period_s"])
    except (KeyError, TypeError, ValueError) as exc:
        raise ReferenceFileError(
            f"reference JSON lacks or garbles {exc}: needs joints {{name: coefficients}}, pelvis "
            f"{{{', '.join(PELVIS_CHANNELS)}}} and period_s"
        ) from None
    unknown = [n for n in names if n not in REFERENCE_JOINTS]
    if unknown:
        raise ReferenceFileError(
            f"unknown joints {', '.join(unknown)}; allowed: {', '.join(REFERENCE_JOINTS)}"
        )
    if (
        coeffs.ndim != 2
        or pelvis.shape != (len(PELVIS_CHANNELS), coeffs.shape[-1])
        or coeffs.shape[1] % 2 != 1
    ):
        raise ReferenceFileError(
            "coefficients must all have the same odd length 2H+1; got joints "
            f"{coeffs.shape}, pelvis {pelvis.shape}"
        )
    if not (
        np.all(np.isfinite(coeffs)) and np.all(np.isfinite(pelvis)) and math.isfinite(period) and period > 0
    ):
        raise ReferenceFileError("coefficients and period_s must be finite, and period_s > 0")
    angles = np.concatenate([coeffs, pelvis[:3]])
    if np.any(np.abs(angles).sum(axis=1) > MAX_ANGLE):  # the sum bounds |q(phase)|; if over, look closer
        peak = np.abs(fourier_eval(angles, np.arange(256) / 256, np)).max(axis=0)
        if np.any(peak > MAX_ANGLE):
            j = int(np.argmax(peak))
            name = (*names, *_PELVIS_ANGLES)[j]
            raise ReferenceFileError(
                f"{name} reaches {peak[j]:g} rad; allowed |angle| <= {MAX_ANGLE:.4f} rad (half a turn)"
            )
    if not 0.0 < pelvis[3, 0] <= 3.0:
        raise ReferenceFileError(f"speed (pelvis forward_velocity[0]) {pelvis[3, 0]:g} m/s is not in (0, 3]")
    ref = ReferenceGait(joint_names=names, coeffs=coeffs, pelvis_coeffs=pelvis, period=period)
    h = num_harmonics if num_harmonics is not None else data.get("default_num_harmonics")
    return ref if h is None else ref.truncate(int(h))


def reference_to_dict(reference: ReferenceGait, **metadata) -> dict[str, Any]:
    """The JSON structure of `reference` (coefficients as lists), with `metadata` entries first."""
    ref = _as_host(reference)
    return {
        "format": _FORMAT,
        **metadata,
        "period_s": float(ref.period),
        "speed_m_per_s": float(ref.speed),
        "stride_length_m": float(ref.stride_length),
        "num_harmonics": ref.num_harmonics,
        "joints": {n: [float(c) for c in ref.coeffs[i]] for i, n in enumerate(ref.joint_names)},
        "pelvis": {c: [float(v) for v in ref.pelvis_coeffs[i]] for i, c in enumerate(PELVIS_CHANNELS)},
    }


def save_reference(reference: ReferenceGait, path: str | Path, **metadata) -> None:
    """Write `reference` as JSON readable by `load_reference` (e.g. after importing a `.mot`)."""
    with open(path, "w") as f:
        json.dump(reference_to_dict(reference, **metadata), f, indent=1)
        f.write("\n")


def outside_joint_ranges(model: mujoco.MjModel, reference: ReferenceGait, num_phases: int = 200) -> list[str]:
    """One line per tracked joint of `reference` that leaves its range in `model` (host): the model's joint
    limit stops it there, so it cannot follow the reference exactly."""
    ref = _as_host(reference)
    q = np.degrees(fourier_eval(ref.coeffs, np.arange(num_phases) / num_phases, np))
    out = []
    for i, name in enumerate(ref.joint_names):
        j = model.joint(name)
        if not model.jnt_limited[j.id]:
            continue
        lo, hi = np.degrees(j.range)
        if q[:, i].min() < lo - 0.05 or q[:, i].max() > hi + 0.05:
            out.append(
                f"{name} spans {q[:, i].min():.1f} to {q[:, i].max():.1f} deg, outside the model's range "
                f"{lo:.1f} to {hi:.1f} deg"
            )
    return out


def facing_quat(model: mujoco.MjModel, pelvis_body: str = "pelvis") -> np.ndarray:
    """Root rotation (w, x, y, z) about z turning the pelvis's anterior axis (local +x) to world +x."""
    data = mujoco.MjData(model)
    root = _free_joint(model)
    adr = model.jnt_qposadr[root]
    data.qpos[:] = model.qpos0
    data.qpos[adr + 3 : adr + 7] = (1.0, 0.0, 0.0, 0.0)
    mujoco.mj_kinematics(model, data)
    anterior = data.body(pelvis_body).xmat.reshape(3, 3)[:, 0]
    yaw = math.atan2(anterior[1], anterior[0])
    return np.asarray([math.cos(-yaw / 2), 0.0, 0.0, math.sin(-yaw / 2)])


def _free_joint(model: mujoco.MjModel) -> int:
    free = np.flatnonzero(model.jnt_type == mujoco.mjtJoint.mjJNT_FREE)
    if len(free) == 0:
        raise ValueError("the model has no free joint (root)")
    return int(free[0])


def _joint_addresses(model: mujoco.MjModel, names: Sequence[str]) -> tuple[np.ndarray, np.ndarray]:
    ids = np.asarray([mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_JOINT, n) for n in names])
    if np.any(ids < 0):
        missing = [n for n, i in zip(names, ids, strict=True) if i < 0]
        raise ValueError(f"the model has no joints {', '.join(missing)}")
    return model.jnt_qposadr[ids], model.jnt_dofadr[ids]


def _joint_couplings(model: mujoco.MjModel) -> list[tuple[int, int, int, int, np.ndarray]]:
    """Active joint equalities y = y0 + poly(x - x0).

    Returns [(y qpos adr, y dof adr, x qpos adr or -1, x dof adr or -1, polynomial coefficients [5])].
    """
    out = []
    for e in range(model.neq):
        if model.eq_type[e] != mujoco.mjtEq.mjEQ_JOINT or not model.eq_active0[e]:
            continue
        j1, j2 = model.eq_obj1id[e], model.eq_obj2id[e]
        x_q = model.jnt_qposadr[j2] if j2 >= 0 else -1
        x_v = model.jnt_dofadr[j2] if j2 >= 0 else -1
        out.append((model.jnt_qposadr[j1], model.jnt_dofadr[j1], x_q, x_v, model.eq_data[e][:5].copy()))
    return out


def _apply_couplings(model: mujoco.MjModel, qpos: np.ndarray, qvel: np.ndarray | None = None) -> None:
    """Set joints driven by joint equalities (knee translations, moving path points) in place."""
    for y_q, y_v, x_q, x_v, c in _joint_couplings(model):
        x = qpos[..., x_q] - model.qpos0[x_q] if x_q >= 0 else np.zeros(qpos.shape[:-1])
        qpos[..., y_q] = model.qpos0[y_q] + c[0] + c[1] * x + c[2] * x**2 + c[3] * x**3 + c[4] * x**4
        if qvel is not None:
            xdot = qvel[..., x_v] if x_v >= 0 else 0.0
            qvel[..., y_v] = (c[1] + 2 * c[2] * x + 3 * c[3] * x**2 + 4 * c[4] * x**3) * xdot


def _contact_geoms(model: mujoco.MjModel, bodies: Sequence[str]) -> list[int]:
    ids = {model.body(b).id for b in bodies}
    return [
        g
        for g in range(model.ngeom)
        if model.geom_bodyid[g] in ids and (model.geom_contype[g] or model.geom_conaffinity[g])
    ]


def _lowest_point(
    model: mujoco.MjModel, data: mujoco.MjData, geoms: Sequence[int], bodies: Sequence[str]
) -> float:
    """Lowest world z of the collision geoms `geoms` (or of the origins of `bodies` when there are none)."""
    if not geoms:
        return float(min(data.body(b).xpos[2] for b in bodies))
    low = np.inf
    t = mujoco.mjtGeom
    for g in geoms:
        z, rz, s = data.geom_xpos[g][2], data.geom_xmat[g].reshape(3, 3)[2], model.geom_size[g]
        kind = model.geom_type[g]
        if kind == t.mjGEOM_SPHERE:
            h = s[0]
        elif kind == t.mjGEOM_CAPSULE:
            h = abs(rz[2]) * s[1] + s[0]
        elif kind == t.mjGEOM_CYLINDER:
            h = abs(rz[2]) * s[1] + s[0] * math.sqrt(max(0.0, 1 - rz[2] ** 2))
        elif kind == t.mjGEOM_ELLIPSOID:
            h = math.sqrt(float(np.sum((rz * s) ** 2)))
        elif kind == t.mjGEOM_BOX:
            h = float(np.sum(np.abs(rz) * s))
        elif kind == t.mjGEOM_MESH:
            m = model.geom_dataid[g]
            verts = model.mesh_vert[model.mesh_vertadr[m] : model.mesh_vertadr[m] + model.mesh_vertnum[m]]
            h = -float(np.min(verts @ rz))
        else:
            continue
        low = min(low, z - h)
    return float(low)


def model_qpos(
    model: mujoco.MjModel,
    reference: ReferenceGait,
    phases,
    *,
    floor_height: float = 0.0,
    contact_bodies: Sequence[str] = END_EFFECTOR_BODIES,
) -> np.ndarray:
    """Full model qpos [P, nq] of the reference at `phases` [P] (host).

    Root: x = forward displacement since phase 0, y = 0, z such that the lowest collision point of
    `contact_bodies` touches `floor_height`; orientation `reference.pelvis_quat` with `facing_quat(model)`.
    Tracked joints from `reference.qpos`; joints driven by joint equalities (knee translations, moving path
    points) from their polynomials; all other joints (e.g. mtp) at `model.qpos0`.
    """
    ref = _as_host(reference)
    phases = np.atleast_1d(np.asarray(phases, dtype=np.float64))
    root = model.jnt_qposadr[_free_joint(model)]
    q_adr, _ = _joint_addresses(model, ref.joint_names)
    qpos = np.tile(model.qpos0, (len(phases), 1))
    qpos[:, q_adr] = fourier_eval(ref.coeffs, phases, np)
    euler = fourier_eval(ref.pelvis_coeffs[:3], phases, np)
    facing = np.broadcast_to(facing_quat(model), (len(phases), 4))
    qpos[:, root + 3 : root + 7] = quat_mul(euler_xyz_to_quat(euler, np), facing, np)
    qpos[:, root] = forward_displacement(ref.pelvis_coeffs[3], ref.period, phases, np)
    qpos[:, root + 1] = 0.0
    qpos[:, root + 2] = 0.0
    _apply_couplings(model, qpos)
    data = mujoco.MjData(model)
    geoms = _contact_geoms(model, contact_bodies)
    for i in range(len(phases)):
        data.qpos[:] = qpos[i]
        mujoco.mj_kinematics(model, data)
        qpos[i, root + 2] = floor_height - _lowest_point(model, data, geoms, contact_bodies)
    return qpos


def model_qvel(
    model: mujoco.MjModel,
    reference: ReferenceGait,
    phases,
    *,
    floor_height: float = 0.0,
    contact_bodies: Sequence[str] = END_EFFECTOR_BODIES,
    eps: float = 1e-4,
) -> np.ndarray:
    """Full model qvel [P, nv] of the reference at `phases` [P] (host), at the reference's own period.

    Tracked joints: analytic `reference.qvel`; coupled joints by the chain rule; root linear velocity
    (world) and angular velocity (local frame) by central differences over +-`eps` of phase.
    """
    ref = _as_host(reference)
    phases = np.atleast_1d(np.asarray(phases, dtype=np.float64))
    root = _free_joint(model)
    r_q, r_v = model.jnt_qposadr[root], model.jnt_dofadr[root]
    _, v_adr = _joint_addresses(model, ref.joint_names)
    qvel = np.zeros((len(phases), model.nv))
    qvel[:, v_adr] = fourier_eval_derivative(ref.coeffs, phases, np) / ref.period
    _apply_couplings(model, model_qpos(model, ref, phases, floor_height=floor_height), qvel)
    kw = dict(floor_height=floor_height, contact_bodies=contact_bodies)
    ahead = model_qpos(model, ref, phases + eps, **kw)
    behind = model_qpos(model, ref, phases - eps, **kw)
    dt = 2 * eps * ref.period
    qvel[:, r_v : r_v + 3] = (ahead[:, r_q : r_q + 3] - behind[:, r_q : r_q + 3]) / dt
    for i in range(len(phases)):
        mujoco.mju_subQuat(
            qvel[i, r_v + 3 : r_v + 6], ahead[i, r_q + 3 : r_q + 7], behind[i, r_q + 3 : r_q + 7]
        )
    qvel[:, r_v + 3 : r_v + 6] /= dt
    return qvel


def end_effector_positions(
    model: mujoco.MjModel,
    reference: ReferenceGait,
    phases,
    *,
    frame: str = "world",
    bodies: Sequence[str] = END_EFFECTOR_BODIES,
    floor_height: float = 0.0,
    contact_bodies: Sequence[str] = END_EFFECTOR_BODIES,
) -> np.ndarray:
    """Positions [P, K, 3] of the origins of `bodies` at `phases` [P], by native `mj_kinematics` (host).

    frame="world": reference world frame (pelvis as in `model_qpos`: floor at `floor_height`, x from the
    forward displacement since phase 0). frame="pelvis": minus the root body position, world axes.
    """
    if frame not in ("world", "pelvis"):
        raise ValueError(f"frame must be 'world' or 'pelvis', got {frame!r}")
    qpos = model_qpos(model, reference, phases, floor_height=floor_height, contact_bodies=contact_bodies)
    ids = [model.body(b).id for b in bodies]
    root_body = model.jnt_bodyid[_free_joint(model)]
    data = mujoco.MjData(model)
    out = np.zeros((len(qpos), len(ids), 3))
    for i, q in enumerate(qpos):
        data.qpos[:] = q
        mujoco.mj_kinematics(model, data)
        out[i] = data.xpos[ids] - (data.xpos[root_body] if frame == "pelvis" else 0.0)
    return out


def interpolate_table(values, phase):
    """Interpolate a table sampled at phases k / P, k = 0..P, linearly: [P+1, *S], phase [...] -> [..., *S].

    Phase is wrapped into [0, 1); the table's last row is phase 1 (the end of the stride), so quantities that
    progress over a stride (root x) interpolate correctly up to the wrap.
    """
    values = jnp.asarray(values)
    p = values.shape[0] - 1
    x = jnp.mod(jnp.asarray(phase), 1.0) * p
    i0 = jnp.clip(jnp.floor(x).astype(jnp.int32), 0, p - 1)
    w = (x - i0).reshape(x.shape + (1,) * (values.ndim - 1))
    return jnp.take(values, i0, axis=0) * (1.0 - w) + jnp.take(values, i0 + 1, axis=0) * w


@struct.dataclass
class ReferenceTable:
    """Reference states tabulated by native MuJoCo at phases k / P, k = 0..P (device-side lookups).

    Fields:
      qpos: [P+1, nq] full model qpos (`model_qpos`).
      qvel: [P+1, nv] full model qvel (`model_qvel`), at the reference's own period.
      ee_world: [P+1, K, 3] end-effector positions, reference world frame (floor z = 0).
      ee_pelvis: [P+1, K, 3] end-effector positions minus the pelvis (root) position, world axes.
      root_qposadr: qpos address of the root free joint (static).
    """

    qpos: Any
    qvel: Any
    ee_world: Any
    ee_pelvis: Any
    root_qposadr: int = struct.field(pytree_node=False)

    def qpos_at(self, phase):
        """Full qpos at phase [...] -> [..., nq], root quaternion renormalized."""
        q = interpolate_table(self.qpos, phase)
        a = self.root_qposadr + 3
        quat = q[..., a : a + 4]
        return q.at[..., a : a + 4].set(quat / jnp.linalg.norm(quat, axis=-1, keepdims=True))

    def qvel_at(self, phase):
        """Full qvel at phase [...] -> [..., nv]."""
        return interpolate_table(self.qvel, phase)

    def ee_at(self, phase, frame: str = "pelvis"):
        """End-effector positions at phase [...] -> [..., K, 3]; frame "pelvis" or "world"."""
        return interpolate_table(self.ee_pelvis if frame == "pelvis" else self.ee_world, phase)


def make_reference_table(
    model: mujoco.MjModel,
    reference: ReferenceGait,
    *,
    num_phases: int = 100,
    bodies: Sequence[str] = END_EFFECTOR_BODIES,
    floor_height: float = 0.0,
) -> ReferenceTable:
    """Tabulate `reference` on `model` at num_phases + 1 phases (host, at env construction)."""
    phases = np.arange(num_phases + 1) / num_phases
    kw = dict(floor_height=floor_height)
    return ReferenceTable(
        qpos=jnp.asarray(model_qpos(model, reference, phases, **kw)),
        qvel=jnp.asarray(model_qvel(model, reference, phases, **kw)),
        ee_world=jnp.asarray(end_effector_positions(model, reference, phases, bodies=bodies, **kw)),
        ee_pelvis=jnp.asarray(
            end_effector_positions(model, reference, phases, frame="pelvis", bodies=bodies, **kw)
        ),
        root_qposadr=int(model.jnt_qposadr[_free_joint(model)]),
    )


# The import of a user's recording moved to `mjx_gait.reference_import` (which imports this module, so
# it cannot be imported at the top or bottom here without a cycle); its names stay reachable from here.
_IMPORT_NAMES = frozenset(
    (
        "ANATOMICAL_SIGNS GAIT2392_SIGNS CONVENTION_SIGNS CONVENTIONS MISSING_JOINTS MAX_PELVIS_TX "
        "WALKING_SPEEDS read_table ReferenceFit import_reference fit_reference write_mot "
        "build_parser main "
        "_OPENSIM_PELVIS _CLI _read_table _column_key _Recording _read_recording _check_column "
        "_find_strides _stride_rows _weighted_fit _check_options _span_strides _closes _closes_span "
        "_check_left_hip _derivative_coeffs _log"
    ).split()
)


def __getattr__(name: str):
    """`reference.fit_reference` etc.: the names that live in `mjx_gait.reference_import`, loaded on first
    use."""
    if name in _IMPORT_NAMES:
        from mjx_gait import reference_import

        return getattr(reference_import, name)
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")


def __dir__() -> list[str]:
    return sorted({*globals(), *_IMPORT_NAMES})


if __name__ == "__main__":
    # `python -m mjx_gait.reference FILE --out OUT.json`: the CLI lives in reference_import, whose import
    # loads the package's `mjx_gait.reference`, not this __main__ copy.
    from mjx_gait.reference_import import main as _main

    sys.exit(_main())

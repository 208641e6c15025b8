"""Reference gait: periodic Fourier joint kinematics, retiming, OpenSim/CSV import, forward kinematics.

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

A user's recording (OpenSim `.mot`/`.sto` or CSV joint angles) becomes a reference with `fit_reference`:
right heel strikes found in the data (`mjx_gait.strides`), the whole strides between them time-normalized and
averaged, the mean fitted; `python -m mjx_gait.reference FILE --out my_ref.json` does it once and writes the
JSON that `EnvConfig.reference` (`python -m mjx_gait.train --env reference=my_ref.json`) loads.

Device-side parts (`ReferenceGait` methods, `ReferenceTable` lookups, the Fourier helpers) are pure JAX and
jit/vmap-safe. Host-side parts (file import/export, forward kinematics with native MuJoCo) use numpy.

References: Zeni JA et al. (2008) Gait Posture 27:710 (heel strike from the foot-pelvis distance);
Schwartz MH et al. (2008) J Biomech 41:1639 (normative cross-check).
"""

from __future__ import annotations

import argparse
import csv
import dataclasses
import hashlib
import json
import logging
import math
import sys
import warnings
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
from flax import struct

from mjx_gait import model as model_lib
from mjx_gait import strides as strides_lib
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

ANATOMICAL_SIGNS: Mapping[str, float] = {
    "knee_angle_r": -1.0,
    "knee_angle_l": -1.0,
    "hip_adduction_l": -1.0,
    "hip_rotation_l": -1.0,
}
"""Factors from the "anatomical" convention (flexion, adduction, internal rotation and dorsiflexion
positive on both sides, knee flexion positive: OpenSim Rajagopal 2016, MyoSuite myolegs, the MyoSuite
sample CSV) to myolegs26, whose knee flexion is negative and whose left hip adduction/rotation axes are not
mirrored (positive = abduction / external rotation on the left). Joints not listed keep their sign."""

GAIT2392_SIGNS: Mapping[str, float] = {"hip_adduction_l": -1.0, "hip_rotation_l": -1.0}
"""Factors from OpenSim's Gait2392 family (Gait2392, Gait2354, Gait10dof18musc: knee flexion negative as in
myolegs26, left hip adduction/internal rotation positive: the left hip axes are mirrored) to myolegs26."""

CONVENTION_SIGNS: Mapping[str, Mapping[str, float]] = {
    "model": {},
    "anatomical": ANATOMICAL_SIGNS,
    "gait2392": GAIT2392_SIGNS,
}
CONVENTIONS = tuple(CONVENTION_SIGNS)

MISSING_JOINTS = ("error", "zero")
"""`import_reference(missing_joints=)`: refuse a file without some tracked joint, or hold it at 0 rad."""
MAX_ANGLE = math.pi
"""Largest |angle| (rad) accepted from a file: past half a turn it is no joint angle (or degrees read as
radians)."""
MAX_PELVIS_TX = 1000.0
"""Largest |pelvis_tx| (m) accepted from a file."""
WALKING_SPEEDS = (0.3, 3.0)
"""Range (m/s) in which the speed read from pelvis_tx is believed; outside it, speed= is required."""

_BUILTIN_NAMES = ("myosuite", "default", "builtin")
_FORMAT = "mjx_gait.reference_gait/1"
_OPENSIM_PELVIS = ("pelvis_list", "pelvis_tilt", "pelvis_rotation")  # -> roll, -pitch, yaw
_PELVIS_ANGLES = ("pelvis_roll", "pelvis_pitch", "pelvis_yaw")  # `ReferenceFit.channels` names
_CLI = "python -m mjx_gait.reference"
_log = logging.getLogger(__name__)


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
        """Left-right symmetric version: each leg the mean of itself and the other leg half a cycle away.

        The pelvis keeps its symmetric parts: pitch and forward velocity (even harmonics), roll and yaw
        (odd harmonics, which change sign half a cycle later).
        """
        xp = _xp(self.coeffs, self.pelvis_coeffs)
        h = self.num_harmonics
        n = np.r_[0, np.arange(1, h + 1), np.arange(1, h + 1)]
        half = (-1.0) ** n  # q(phase + 1/2) flips the odd harmonics
        rows = list(self.coeffs)
        for side_r, side_l in ((self.index(f"{j}_r"), self.index(f"{j}_l")) for j in _SIDED_JOINTS):
            right = 0.5 * (self.coeffs[side_r] + half * self.coeffs[side_l])
            rows[side_r], rows[side_l] = right, half * right
        even = (n % 2 == 0).astype(np.float64)
        mask = np.stack([1.0 - even, even, 1.0 - even, even])
        return self.replace(coeffs=xp.stack(rows), pelvis_coeffs=self.pelvis_coeffs * mask)


_SIDED_JOINTS = ("hip_flexion", "hip_adduction", "hip_rotation", "knee_angle", "ankle_angle")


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


def read_table(path: str | Path) -> tuple[dict[str, str], list[str], np.ndarray]:
    """Read an OpenSim `.mot`/`.sto` (header until `endheader`) or a comma-separated `.csv` (host).

    Returns (header key=value entries, column names, data [rows, columns]). Raises `ReferenceFileError` for a
    binary file, a ragged or non-numeric row and a file without data rows, naming the file and the line.
    """
    header, columns, data, _ = _read_table(Path(path))
    return header, columns, data


def _read_table(path: Path) -> tuple[dict[str, str], list[str], np.ndarray, np.ndarray]:
    """`read_table` plus the 1-based file line number of each data row [rows]."""
    raw = path.read_bytes()
    nul = raw.find(b"\x00")
    if nul >= 0:
        raise ReferenceFileError(
            f"{path}: binary data (NUL byte at offset {nul}); expected a text table "
            "(OpenSim .mot/.sto or .csv)"
        )
    try:
        text = raw.decode("utf-8")
    except UnicodeDecodeError:
        text = raw.decode("latin-1")  # legacy-encoded headers; the numbers are ASCII either way
    lines = text.splitlines()
    header: dict[str, str] = {}
    start = 0
    if path.suffix.lower() in (".mot", ".sto"):
        for i, line in enumerate(lines):
            if line.strip().lower() == "endheader":
                start = i + 1
                break
            if "=" in line:
                key, value = line.split("=", 1)
                header[key.strip()] = value.strip()
        else:
            raise ReferenceFileError(f"{path}: no 'endheader' line; is this an OpenSim .mot/.sto file?")
        # OpenSim separates columns by tabs; hand-written files often by spaces.
        split = lambda line: line.strip().split("\t") if "\t" in line else line.split()  # noqa: E731
    else:
        split = lambda line: next(csv.reader([line]))  # noqa: E731
    rows = [(n + 1, split(line)) for n, line in enumerate(lines[start:], start) if line.strip()]
    if not rows:
        raise ReferenceFileError(f"{path}: no column header and no data rows")
    header_line, names = rows[0]
    columns = [c.strip() for c in names]
    if len(rows) < 2:
        raise ReferenceFileError(f"{path}: no data rows after the column header (line {header_line})")
    data = np.empty((len(rows) - 1, len(columns)))
    for r, (line_no, values) in enumerate(rows[1:]):
        if len(values) != len(columns):
            raise ReferenceFileError(
                f"{path}: line {line_no} has {len(values)} values, but the header (line {header_line}) names "
                f"{len(columns)} columns"
            )
        for c, v in enumerate(values):
            try:
                data[r, c] = float(v)
            except ValueError:
                raise ReferenceFileError(
                    f"{path}: line {line_no}, column {columns[c]!r}: {v.strip()!r} is not a number"
                ) from None
    return header, columns, data, np.asarray([n for n, _ in rows[1:]])


def _column_key(name: str) -> str:
    """Joint name of a column (OpenSim 4 state path /jointset/hip_r/hip_flexion_r/value -> hip_flexion_r)."""
    parts = [p for p in name.split("/") if p]
    if len(parts) > 1 and parts[-1] in ("value", "speed"):
        return parts[-2] if parts[-1] == "value" else parts[-2] + "/speed"
    return parts[-1] if parts else name


@dataclasses.dataclass(frozen=True)
class ReferenceFit:
    """A reference fitted to a recording, with what went into it (host record, from `fit_reference`).

    Fields:
      reference: the fitted `ReferenceGait` (model convention, period = mean duration of the used strides).
      source: the file.
      strides: candidate strides (start/end times); `strides.used` marks those averaged.
      phase_origin: "right heel strike" (detected in the data) or "span start" (`cycle=`/`num_cycles=`, or a
        file of whole cycles, whose first row is phase 0).
      speed_source: "pelvis_tx" or "speed=".
      filled_joints: joints the file lacks, held at 0 rad (missing_joints="zero").
      channels: names of the last axis of `curves`: the joints, then the pelvis angles the file has
        (pelvis_roll, pelvis_pitch, pelvis_yaw in the reference convention, yaw less its mean).
      curves: [S, P+1, C] the used strides at phases k / P, k = 0..P (rad).
      options: the import options, JSON-ready.
      notes: what the user should know about the fit (printed by the CLI).
    """

    reference: ReferenceGait
    source: str
    strides: strides_lib.Strides
    phase_origin: str
    speed_source: str
    filled_joints: tuple[str, ...]
    channels: tuple[str, ...]
    curves: np.ndarray
    options: dict[str, Any]
    notes: tuple[str, ...] = ()

    @property
    def phase(self) -> np.ndarray:
        """[P+1] phases of `curves`, 0..1."""
        return np.arange(self.curves.shape[1]) / (self.curves.shape[1] - 1)

    @property
    def mean(self) -> np.ndarray:
        """[P+1, C] ensemble mean of the used strides (rad)."""
        return self.curves.mean(axis=0)

    @property
    def sd(self) -> np.ndarray:
        """[P+1, C] stride-to-stride standard deviation (rad; 0 for a single stride)."""
        return self.curves.std(axis=0, ddof=1) if len(self.curves) > 1 else np.zeros_like(self.curves[0])

    @property
    def fit(self) -> np.ndarray:
        """[P+1, C] the fitted Fourier series at `phase` (rad)."""
        ref = _as_host(self.reference)
        joints = fourier_eval(ref.coeffs, self.phase, np)
        pelvis = fourier_eval(ref.pelvis_coeffs[:3], self.phase, np)
        by_name = {
            **dict(zip(ref.joint_names, joints.T, strict=True)),
            **{f"pelvis_{c}": pelvis[:, i] for i, c in enumerate(PELVIS_CHANNELS[:3])},
        }
        return np.stack([by_name[c] for c in self.channels], axis=1)

    @property
    def fit_rms(self) -> dict[str, float]:
        """RMS difference (rad) between the Fourier fit and the ensemble mean, per channel."""
        rms = np.sqrt(np.mean((self.fit - self.mean) ** 2, axis=0))
        return {c: float(v) for c, v in zip(self.channels, rms, strict=True)}

    def spans(self, used: bool = True) -> list[tuple[float, float]]:
        """(start, end) times (s) of the used strides, or of those left out."""
        s = self.strides
        return [(float(a), float(b)) for a, b, u in zip(s.starts, s.ends, s.used, strict=True) if u == used]

    def metadata(self) -> dict[str, Any]:
        """What `save_reference` writes beside the coefficients: provenance, strides, speed, options, fit."""

        def deg(x):
            return np.round(np.degrees(np.asarray(x, dtype=np.float64)), 3).tolist()

        durations = self.strides.durations[self.strides.used]
        return {
            "name": Path(self.source).stem,
            "description": f"Fitted by mjx_gait.reference from {Path(self.source).name}.",
            "source": {
                "file": str(self.source),
                "sha256": hashlib.sha256(Path(self.source).read_bytes()).hexdigest(),
            },
            "strides": {
                "phase_origin": self.phase_origin,
                "used_s": np.round(self.spans(), 4).tolist(),
                "durations_s": np.round(durations, 4).tolist(),
                "left_out_s": np.round(self.spans(used=False), 4).tolist(),
                "period_s": float(self.reference.period),
                "period_sd_s": float(np.std(durations, ddof=1)) if len(durations) > 1 else 0.0,
            },
            "speed": {"m_per_s": float(self.reference.speed), "from": self.speed_source},
            "options": self.options,
            "filled_joints": list(self.filled_joints),
            "fit_rms_deg": dict(zip(self.channels, deg(list(self.fit_rms.values())), strict=True)),
            "stride_sd_deg": dict(zip(self.channels, deg(np.sqrt(np.mean(self.sd**2, axis=0))), strict=True)),
            "notes": list(self.notes),
            "ensemble": {
                "phase": np.round(self.phase, 4).tolist(),
                "mean_deg": dict(zip(self.channels, deg(self.mean.T), strict=True)),
                "sd_deg": dict(zip(self.channels, deg(self.sd.T), strict=True)),
            },
        }

    def summary(self) -> str:
        """A few lines for the user: strides, period, speed, fit error."""

        def spans(used):
            return ", ".join(f"{a:.3f}-{b:.3f}" for a, b in self.spans(used)) + " s"

        ref, s = self.reference, self.strides
        rms = np.degrees(list(self.fit_rms.values()))
        worst = int(np.argmax(rms))
        lines = [
            f"{self.source}: {int(s.used.sum())} stride(s) used, phase 0 = {self.phase_origin}: "
            + spans(True),
            "  durations "
            + ", ".join(f"{d:.3f}" for d in s.durations[s.used])
            + f" s; period {float(ref.period):.3f} s",
        ]
        if not s.used.all():
            lines.append(f"  left out (duration off the median by > 20 %): {spans(False)}")
        lines += [
            f"  speed {float(ref.speed):.3f} m/s (from {self.speed_source}); stride length "
            f"{float(ref.stride_length):.3f} m",
            f"  fit RMS vs ensemble mean: {np.sqrt(np.mean(rms**2)):.2f} deg over all angles, worst "
            f"{self.channels[worst]} {rms[worst]:.2f} deg",
        ]
        return "\n".join(lines + [f"  note: {n}" for n in self.notes])


def import_reference(
    path: str | Path,
    *,
    degrees: bool | None = None,
    cycle: tuple[float, float] | None = None,
    num_cycles: int | None = None,
    num_harmonics: int = 8,
    speed: float | None = None,
    convention: str = "model",
    joint_map: Mapping[str, str] | None = None,
    missing_joints: str = "error",
) -> ReferenceGait:
    """Fit a periodic reference to a user's joint-angle file (host); `fit_reference(...).reference`.

    The strides used, the speed and the fit error are logged (INFO) and kept by `fit_reference`.
    """
    fit = fit_reference(
        path,
        degrees=degrees,
        cycle=cycle,
        num_cycles=num_cycles,
        num_harmonics=num_harmonics,
        speed=speed,
        convention=convention,
        joint_map=joint_map,
        missing_joints=missing_joints,
    )
    _log.info("%s", fit.summary())
    return fit.reference


def fit_reference(
    path: str | Path,
    *,
    degrees: bool | None = None,
    cycle: tuple[float, float] | None = None,
    num_cycles: int | None = None,
    num_harmonics: int = 8,
    speed: float | None = None,
    convention: str = "model",
    joint_map: Mapping[str, str] | None = None,
    missing_joints: str = "error",
) -> ReferenceFit:
    """Fit a periodic reference to a walking recording: strides found, averaged, Fourier-fitted (host).

    Args:
      path: an OpenSim inverse-kinematics result (`.mot`/`.sto`: header until `endheader`, `inDegrees=yes|no`,
        a `time` column and joint columns) or a `.csv` with a `time` column and joint columns.
      degrees: angles are in degrees. Default: the `.mot`/`.sto` header's `inDegrees` (radians if absent);
        radians for `.csv`.
      cycle: (t0, t1) time span holding `num_cycles` whole strides, phase 0 at t0 (which should be a right
        heel strike); it overrides the stride detection. Default: strides detected in the whole file.
      num_cycles: strides in the span (default 1 with `cycle`); without `cycle`, the whole file holds this
        many. A span whose strides the detected heel strikes contradict is refused.
      num_harmonics: harmonics of the fit.
      speed: mean forward speed (m/s), in (0, 3]. Default: from a `pelvis_tx` column (m) when that advances
        at a walking speed (0.3-3 m/s); otherwise (treadmill data) required.
      convention: sign convention of the file (`CONVENTIONS`): "model" (myolegs26), "anatomical" (knee
        flexion positive, left hip adduction/internal rotation positive: OpenSim Rajagopal 2016) or
        "gait2392" (knee flexion negative, left hip adduction/internal rotation positive: OpenSim Gait2392,
        Gait2354, Gait10dof18musc).
      joint_map: optional {file column: model joint name} renames, applied before matching.
      missing_joints: "error" (default) refuses a file that lacks a joint of `REFERENCE_JOINTS`; "zero"
        holds the missing joints at 0 rad (sagittal models) and warns which.

    Strides: without `cycle`/`num_cycles`, right heel strikes are detected (`mjx_gait.strides`: the right
    ankle's most anterior position relative to the hip, Zeni et al. 2008), the file is cut into the whole
    strides between them, those whose duration is off the median by more than 20 % are left out, and the rest
    are time-normalized and averaged; the fit is to that ensemble mean, phase 0 = right heel strike, period =
    their mean duration. A file with fewer than two heel strikes whose last row matches its first is taken
    as whole cycles from its first row.

    Columns are matched by name to `REFERENCE_JOINTS`; other columns are ignored. Optional pelvis columns:
    `pelvis_list`, `pelvis_tilt`, `pelvis_rotation` (OpenSim; mapped to roll = list, pitch = -tilt,
    yaw = rotation, exact for small angles; each absent one is zero) and `pelvis_tx`.

    Raises `ReferenceFileError` for unusable file contents (non-finite or impossible values, ragged rows,
    too few rows, no whole stride) and ValueError for bad options.
    """
    path = Path(path)
    _check_options(convention, missing_joints, num_harmonics, speed, cycle, num_cycles)
    rec = _read_recording(path, degrees, convention, joint_map, missing_joints, num_harmonics)
    strides, origin, notes = _find_strides(path, rec, cycle, num_cycles)
    rows, stride_of, phase, weight = _stride_rows(rec.time, strides)
    min_rows = 2 * num_harmonics + 1
    fewest = int(np.bincount(stride_of).min())
    if fewest < min_rows:
        raise ReferenceFileError(
            f"{path}: a stride holds only {fewest} rows; fitting {num_harmonics} harmonics needs {min_rows} "
            f"per stride; pass num_harmonics={max((fewest - 1) // 2, 1)} or fewer"
        )

    used = strides.used
    channels = (*REFERENCE_JOINTS, *rec.pelvis)
    values = np.column_stack([rec.q, *rec.pelvis.values()])
    curves = strides_lib.time_normalize(rec.time, values, strides.starts[used], strides.ends[used])
    if "pelvis_yaw" in rec.pelvis:
        yaw = channels.index("pelvis_yaw")
        curves[..., yaw] -= curves[..., yaw].mean()  # the reference frame's +x is the mean pelvis heading
    if not {"hip_adduction_r", "hip_adduction_l"} & set(rec.missing):
        _check_left_hip(curves.mean(axis=0), convention)

    # The fit: least squares on the rows of the used strides at their phase in their stride, each stride
    # weighted equally, i.e. the Fourier fit of the ensemble mean without interpolating the rows.
    def fit(y):
        return _weighted_fit(phase, y[rows], weight, num_harmonics)

    coeffs = fit(rec.q)
    pelvis = np.zeros((len(PELVIS_CHANNELS), 2 * num_harmonics + 1))
    for name, angle in rec.pelvis.items():
        pelvis[PELVIS_CHANNELS.index(name.removeprefix("pelvis_"))] = fit(angle)[0]
    pelvis[2, 0] = 0.0
    period = strides.period

    speed_source = "speed="
    if rec.tx is not None:
        # pelvis_tx = distance walked * phase + a periodic ripple in each stride; the ripple gives the
        # velocity's variation in the stride (on a treadmill too, if the belt runs at a steady speed).
        s0, s1 = strides.starts[used], strides.ends[used]
        ends = strides_lib.time_normalize(rec.time, rec.tx[:, None], s0, s1, num_phases=1)[..., 0]
        walked = ends[:, 1] - ends[:, 0]
        ripple = np.zeros_like(rec.tx)
        ripple[rows] = rec.tx[rows] - ends[stride_of, 0] - phase * walked[stride_of]
        pelvis[3] = _derivative_coeffs(fit(ripple)[0]) / period
        tx_speed = float(walked.sum() / (s1 - s0).sum())
        lo, hi = WALKING_SPEEDS
        if speed is None:
            if not lo <= tx_speed <= hi:
                raise ReferenceFileError(
                    f"{path}: pelvis_tx moves {walked.sum():.3f} m in the {int(used.sum())} stride(s) used "
                    f"({(s1 - s0).sum():.2f} s), {tx_speed:.3f} m/s, not a walking speed ({lo}-{hi} m/s): "
                    "treadmill data, or walking along another axis? Pass speed= (m/s), the walking or belt "
                    f"speed ({_CLI}: --speed)"
                )
            speed, speed_source = tx_speed, "pelvis_tx"
        elif lo <= tx_speed <= hi and abs(tx_speed - speed) > 0.1 * speed:
            notes.append(f"speed={speed:g} m/s given, pelvis_tx advances at {tx_speed:.3f} m/s")
    elif speed is None:
        raise ReferenceFileError(
            f"{path}: no pelvis_tx column; pass speed= (m/s), the mean walking speed of the data "
            f"({_CLI}: --speed)"
        )
    pelvis[3, 0] = speed
    options = {
        "degrees": rec.degrees,
        "cycle": None if cycle is None else [float(cycle[0]), float(cycle[1])],
        "num_cycles": num_cycles,
        "num_harmonics": num_harmonics,
        "speed": speed if speed_source == "speed=" else None,
        "convention": convention,
        "joint_map": dict(joint_map) if joint_map else None,
        "missing_joints": missing_joints,
    }
    return ReferenceFit(
        reference=ReferenceGait(
            joint_names=REFERENCE_JOINTS, coeffs=coeffs, pelvis_coeffs=pelvis, period=float(period)
        ),
        source=str(path),
        strides=strides,
        phase_origin=origin,
        speed_source=speed_source,
        filled_joints=rec.missing,
        channels=channels,
        curves=curves,
        options=options,
        notes=tuple(notes),
    )


@dataclasses.dataclass(frozen=True)
class _Recording:
    """The columns of a recording that a fit uses, checked, in rad and the model convention."""

    time: np.ndarray  # [T] s
    q: np.ndarray  # [T, J] REFERENCE_JOINTS, 0 where missing
    pelvis: dict[str, np.ndarray]  # pelvis_roll / _pitch / _yaw present in the file: [T] rad
    tx: np.ndarray | None  # [T] pelvis_tx (m), if present
    missing: tuple[str, ...]
    degrees: bool


def _read_recording(path, degrees, convention, joint_map, missing_joints, num_harmonics) -> _Recording:
    header, columns, data, line_of = _read_table(path)
    if degrees is None:
        degrees = header.get("inDegrees", "no").strip().lower() in ("yes", "true", "1")
    renames = dict(joint_map or {})
    keys = [renames.get(c, renames.get(_column_key(c), _column_key(c))) for c in columns]
    by_key = {k: i for i, k in enumerate(keys)}
    if "time" not in by_key:
        raise ReferenceFileError(f"{path}: no 'time' column; columns are {', '.join(columns)}")
    missing = tuple(j for j in REFERENCE_JOINTS if j not in by_key)
    if missing and missing_joints == "error":
        raise ReferenceFileError(
            f"{path}: missing joint columns {', '.join(missing)}. Allowed joint names: "
            f"{', '.join(REFERENCE_JOINTS)} "
            "(optional: pelvis_list, pelvis_tilt, pelvis_rotation, pelvis_tx); "
            "rename columns with joint_map={'file_name': 'model_name'}, or pass missing_joints='zero' to "
            f"hold the missing joints at 0 rad (sagittal models; {_CLI}: --missing-joints zero)"
        )
    if missing:
        warnings.warn(
            f"{path}: no columns for {', '.join(missing)}; held at 0 rad (missing_joints='zero')",
            stacklevel=3,
        )
    scale = np.pi / 180.0 if degrees else 1.0
    angles = [j for j in (*REFERENCE_JOINTS, *_OPENSIM_PELVIS) if j in by_key]
    unit = "deg" if degrees else "rad"
    limits = {"time": (np.inf, "s"), **{a: (MAX_ANGLE / scale, unit) for a in angles}}
    if "pelvis_tx" in by_key:
        limits["pelvis_tx"] = (MAX_PELVIS_TX, "m")
    for name, (limit, unit_) in limits.items():
        _check_column(path, columns[by_key[name]], data[:, by_key[name]], line_of, limit, unit_)
    time = data[:, by_key["time"]]
    step = np.diff(time)
    if np.any(step <= 0):
        r = int(np.argmax(step <= 0)) + 1
        raise ReferenceFileError(
            f"{path}: line {line_of[r]}: time {time[r]:g} does not increase (previous row {time[r - 1]:g}); "
            "the time column must increase strictly"
        )
    min_rows = 2 * num_harmonics + 1
    if len(time) < min_rows:
        raise ReferenceFileError(
            f"{path}: {len(time)} data rows; fitting {num_harmonics} harmonics needs at least {min_rows} "
            "(a stride sampled at >= 50 Hz has 50 or more)"
        )
    signs = CONVENTION_SIGNS[convention]
    q = np.zeros((len(time), len(REFERENCE_JOINTS)))
    for i, j in enumerate(REFERENCE_JOINTS):
        if j in by_key:
            q[:, i] = data[:, by_key[j]] * scale * signs.get(j, 1.0)
    for side in "rl":
        knee = q[:, REFERENCE_JOINTS.index(f"knee_angle_{side}")]
        if np.median(knee) > 0.1:
            raise ValueError(
                f"knee_angle_{side} is mostly positive (median {np.degrees(np.median(knee)):.1f} deg) but "
                "flexion is negative in the model; for files with knee flexion positive (OpenSim "
                "Rajagopal), pass convention='anatomical'"
            )
    pelvis = {
        name: sign * data[:, by_key[column]] * scale
        for name, column, sign in zip(_PELVIS_ANGLES, _OPENSIM_PELVIS, (1.0, -1.0, 1.0), strict=True)
        if column in by_key
    }
    tx = data[:, by_key["pelvis_tx"]] if "pelvis_tx" in by_key else None
    return _Recording(time=time, q=q, pelvis=pelvis, tx=tx, missing=missing, degrees=bool(degrees))


def _check_column(path, column, values, line_of, limit, unit) -> None:
    """Refuse a non-finite value, or one past `limit`, naming the file, line and column."""
    bad = ~np.isfinite(values)
    if bad.any():
        r = int(np.argmax(bad))
        raise ReferenceFileError(
            f"{path}: line {line_of[r]}, column {column!r}: {values[r]:g} is not a finite number"
        )
    far = np.abs(values) > limit
    if far.any():
        r = int(np.argmax(far))
        hint = (
            " (degrees in a file read as radians? set inDegrees=yes or degrees=True)" if unit == "rad" else ""
        )
        raise ReferenceFileError(
            f"{path}: line {line_of[r]}, column {column!r}: {values[r]:g} {unit} is out of range; allowed "
            f"|value| <= {limit:g} {unit}{hint}"
        )


def _find_strides(path, rec: _Recording, cycle, num_cycles) -> tuple[strides_lib.Strides, str, list[str]]:
    """The strides to average, where phase 0 lies, and notes for the user."""
    time, notes = rec.time, []
    signal = strides_lib.ankle_forward(rec.q[:, 0], rec.q[:, 3])  # hip_flexion_r, knee_angle_r
    events = strides_lib.heel_strikes(time, signal)
    if cycle is not None or num_cycles is not None:
        return _span_strides(path, time, signal, events, cycle, num_cycles or 1), "span start", notes
    if len(events) >= 2:
        strides = strides_lib.select_strides(events)
        if not strides.used.all():
            notes.append(
                f"{int((~strides.used).sum())} stride(s) left out: duration off the median by > 20 %"
            )
        return strides, "right heel strike", notes
    if not _closes(rec.q):
        found = ", ".join(f"{e:.3f}" for e in events) or "none"
        raise ReferenceFileError(
            f"{path}: no whole stride found: {len(events)} right heel strike(s) (at {found} s) in "
            f"{time[0]:g}-{time[-1]:g} s, and a stride runs from one to the next; record at least one whole "
            "stride, or pass cycle=(t0, t1) and num_cycles= for a span of whole strides from a right heel "
            f"strike ({_CLI}: --cycle T0 T1 --num-cycles N)"
        )
    n = strides_lib.count_cycles(signal[:-1])
    strides = strides_lib.equal_strides(float(time[0]), float(time[-1]), n)
    notes.append(
        f"fewer than two right heel strikes; the file ends where it starts, taken as {n} whole cycle(s) from "
        "its first row"
    )
    late = ((events[0] - time[0]) / strides.period) % 1.0 if len(events) else 0.0
    if 0.1 < late < 0.9:
        notes.append(
            f"the right ankle is most anterior (heel strike) at phase {late:.2f}, not 0: does the file "
            f"start at right heel strike? ReferenceGait.shifted({late:.2f}) moves it"
        )
    return strides, "span start", notes


def _stride_rows(time: np.ndarray, strides: strides_lib.Strides):
    """Rows of the used strides, stride by stride (a row on a boundary in both): row indices [N], stride
    (among the used) [N], phase in the stride [N], weight 1 / (rows of the stride) [N]."""
    out = [], [], [], []
    for k, (a, b) in enumerate(zip(strides.starts[strides.used], strides.ends[strides.used], strict=True)):
        tol = 1e-9 * max(1.0, abs(b))  # rows printed with rounded times at the ends
        idx = np.flatnonzero((time >= a - tol) & (time <= b + tol))
        out[0].append(idx)
        out[1].append(np.full(len(idx), k))
        out[2].append((time[idx] - a) / (b - a))
        out[3].append(np.full(len(idx), 1.0 / len(idx)))
    return tuple(np.concatenate(x) for x in out)


def _weighted_fit(phase, values, weight, num_harmonics) -> np.ndarray:
    """`fit_fourier` with row weights: phase [N], values [N, C] or [N], weight [N] -> [C, 2H+1]."""
    w = np.sqrt(weight)[:, None]
    values = np.asarray(values).reshape(len(phase), -1)
    coeffs, *_ = np.linalg.lstsq(fourier_basis(phase, num_harmonics, np) * w, values * w, rcond=None)
    return coeffs.T


def _check_options(convention, missing_joints, num_harmonics, speed, cycle, num_cycles) -> None:
    if convention not in CONVENTIONS:
        raise ValueError(f"convention must be one of {CONVENTIONS}, got {convention!r}")
    if missing_joints not in MISSING_JOINTS:
        raise ValueError(f"missing_joints must be one of {MISSING_JOINTS}, got {missing_joints!r}")
    if not (isinstance(num_harmonics, int) and num_harmonics >= 1):
        raise ValueError(f"num_harmonics must be an integer >= 1, got {num_harmonics!r}")
    if speed is not None and not (math.isfinite(speed) and 0.0 < speed <= 3.0):
        raise ValueError(f"speed must be in (0, 3] m/s, got {speed!r}")
    if num_cycles is not None and not (isinstance(num_cycles, int) and num_cycles >= 1):
        raise ValueError(f"num_cycles must be an integer >= 1, got {num_cycles!r}")
    if cycle is not None and not (len(cycle) == 2 and float(cycle[0]) < float(cycle[1])):
        raise ValueError(f"cycle must be (t0, t1) with t0 < t1, got {cycle!r}")


def _span_strides(path, time, signal, events, cycle, num) -> strides_lib.Strides:
    """`num` equal strides in the span `cycle` (or the file), refused where the heel strikes contradict it."""
    t0, t1 = (float(time[0]), float(time[-1])) if cycle is None else (float(cycle[0]), float(cycle[1]))
    tol = 1e-9 * max(1.0, abs(t1))  # rows printed with rounded times at the span's ends
    if t0 < time[0] - tol or t1 > time[-1] + tol:
        raise ReferenceFileError(
            f"{path}: cycle=({t0:g}, {t1:g}) is not inside the file's {time[0]:g}-{time[-1]:g} s"
        )
    each = (t1 - t0) / num
    if len(events) >= 2:
        stride = float(np.median(np.diff(events)))
        holds = (t1 - t0) / stride
    else:
        inside = (time >= t0 - tol) & (time <= t1 + tol)
        stride, holds = None, None
        if _closes_span(signal[inside]):
            holds = strides_lib.count_cycles(signal[inside][:-1])
            stride = (t1 - t0) / holds
    if holds is not None and not 0.75 < each / stride < 1.33:
        found = ", ".join(f"{e:.3f}" for e in events) or "none"
        raise ReferenceFileError(
            f"{path}: the span {t0:g}-{t1:g} s holds about {holds:.1f} strides of {stride:.3f} s (right "
            f"heel strikes at {found} s), not num_cycles={num}; pass num_cycles={max(round(holds), 1)}, or "
            "leave cycle and num_cycles out to use the detected strides"
        )
    return strides_lib.equal_strides(t0, t1, num)


def _closes(q: np.ndarray) -> bool:
    """The last row repeats the first: every joint within 10 % of its range (or 1 deg) of its start."""
    gap = np.abs(q[-1] - q[0])
    return bool(np.all(gap <= np.maximum(0.1 * np.ptp(q, axis=0), math.radians(1.0))))


def _closes_span(signal: np.ndarray) -> bool:
    return len(signal) > 2 and abs(signal[-1] - signal[0]) <= 0.1 * np.ptp(signal)


def _check_left_hip(mean: np.ndarray, convention: str) -> None:
    """Refuse a left hip adduction that repeats the right one half a stride later with the same sign.

    In myolegs26 the left hip adduction axis is not mirrored, so after the convention's signs the left curve
    is minus the right one half a stride on (correlation about -0.9 for the built-in gait); about +1 means
    the file mirrors the left hip and the convention is wrong.
    """
    p = mean.shape[0] - 1
    right = mean[:p, REFERENCE_JOINTS.index("hip_adduction_r")]
    left = np.roll(mean[:p, REFERENCE_JOINTS.index("hip_adduction_l")], -(p // 2))
    if np.std(right) < 1e-6 or np.std(left) < 1e-6:
        return
    r = float(np.corrcoef(right, left)[0, 1])
    if r > 0.5:
        fix = (
            "convention='gait2392' (knee flexion negative) or 'anatomical' (knee flexion positive)"
            if convention == "model"
            else "convention='model' (left hip not mirrored)"
        )
        raise ValueError(
            f"with convention={convention!r}, hip_adduction_l follows hip_adduction_r half a stride later "
            f"with the same sign (correlation {r:.2f}): the file's left hip axes are mirrored the other way "
            f"than this convention assumes; pass {fix}"
        )


def _derivative_coeffs(coeffs: np.ndarray) -> np.ndarray:
    """Coefficients of d/dphase of a Fourier series [..., 2H+1] (host)."""
    h = num_harmonics_of(coeffs)
    w = 2 * np.pi * np.arange(1, h + 1)
    a, b = coeffs[..., 1 : h + 1], coeffs[..., h + 1 :]
    return np.concatenate([np.zeros_like(coeffs[..., :1]), w * b, -w * a], axis=-1)


def write_mot(
    reference: ReferenceGait,
    path: str | Path,
    *,
    num_samples: int = 100,
    num_cycles: int = 1,
    in_degrees: bool = True,
    convention: str = "model",
    name: str = "reference_gait",
) -> None:
    """Write `reference` as an OpenSim `.mot` (host), readable by `import_reference`.

    Rows at `num_samples` equally spaced phases per stride plus the closing row at the end of the last stride.
    Columns: time, the joints (signs per `convention`), pelvis_list/tilt/rotation and pelvis_tx (forward
    displacement, m; no pelvis_ty since the height depends on the model).
    """
    if convention not in CONVENTIONS:
        raise ValueError(f"convention must be one of {CONVENTIONS}, got {convention!r}")
    ref = _as_host(reference)
    rows = num_samples * num_cycles + 1
    cycles = np.arange(rows) / num_samples
    phase = np.mod(cycles, 1.0)
    q = fourier_eval(ref.coeffs, phase, np)
    signs = CONVENTION_SIGNS[convention]
    q = q * np.asarray([signs.get(j, 1.0) for j in ref.joint_names])
    euler = fourier_eval(ref.pelvis_coeffs[:3], phase, np)
    pelvis = np.stack([euler[:, 0], -euler[:, 1], euler[:, 2]], axis=1)
    scale = 180.0 / np.pi if in_degrees else 1.0
    tx = (
        forward_displacement(ref.pelvis_coeffs[3], ref.period, phase, np)
        + np.floor(cycles) * ref.stride_length
    )
    table = np.column_stack([cycles * ref.period, q * scale, pelvis * scale, tx])
    columns = ["time", *ref.joint_names, *_OPENSIM_PELVIS, "pelvis_tx"]
    with open(path, "w") as f:
        f.write(f"{name}\nversion=1\nnRows={rows}\nnColumns={len(columns)}\n")
        f.write(f"inDegrees={'yes' if in_degrees else 'no'}\nendheader\n")
        f.write("\t".join(columns) + "\n")
        for row in table:
            f.write("\t".join(f"{v:.12g}" for v in row) + "\n")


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


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="python -m mjx_gait.reference",
        description="Fit a reference gait to a walking recording (OpenSim .mot/.sto or .csv of joint angles) "
        "and write the JSON that `python -m mjx_gait.train --env reference=OUT` loads.",
    )
    parser.add_argument("file", help="the recording: OpenSim inverse-kinematics .mot/.sto, or .csv")
    parser.add_argument(
        "--out", required=True, metavar="OUT.json", help="where to write the fitted reference"
    )
    parser.add_argument("--plot", metavar="PNG", help="also plot the fit against the strides")
    parser.add_argument(
        "--speed",
        type=float,
        metavar="M_PER_S",
        help="walking (or belt) speed; default: from pelvis_tx when it advances at 0.3-3 m/s",
    )
    parser.add_argument(
        "--convention",
        choices=CONVENTIONS,
        default="model",
        help="the file's joint signs: model (myolegs26), anatomical (OpenSim Rajagopal), "
        "gait2392 (OpenSim Gait2392/Gait2354/Gait10dof18musc) (default: %(default)s)",
    )
    parser.add_argument(
        "--missing-joints",
        choices=MISSING_JOINTS,
        default="error",
        help="'zero' holds joints the file lacks at 0 rad (sagittal models) (default: %(default)s)",
    )
    parser.add_argument(
        "--harmonics",
        type=int,
        default=8,
        metavar="H",
        help="Fourier harmonics of the fit (default: %(default)s)",
    )
    parser.add_argument(
        "--cycle",
        type=float,
        nargs=2,
        metavar=("T0", "T1"),
        help="use this span (s) instead of the detected strides; T0 should be a right heel strike",
    )
    parser.add_argument(
        "--num-cycles",
        type=int,
        metavar="N",
        help="strides in --cycle (default 1), or in the whole file without --cycle",
    )
    parser.add_argument(
        "--degrees",
        action="store_true",
        default=None,
        help="angles are in degrees (default: the .mot/.sto header's inDegrees; radians for .csv)",
    )
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    if Path(args.out).suffix.lower() != ".json":
        parser.error(f"--out {args.out}: must end in .json (the fitted reference is JSON)")
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        try:
            fit = fit_reference(
                args.file,
                degrees=args.degrees,
                cycle=args.cycle,
                num_cycles=args.num_cycles,
                num_harmonics=args.harmonics,
                speed=args.speed,
                convention=args.convention,
                missing_joints=args.missing_joints,
            )
        except (OSError, ValueError) as exc:
            parser.error(str(exc))
    for w in caught:
        print(f"warning: {w.message}", file=sys.stderr)
    from mjx_gait.model import build_model

    fit = dataclasses.replace(
        fit, notes=fit.notes + tuple(outside_joint_ranges(build_model(), fit.reference))
    )
    try:
        save_reference(fit.reference, args.out, **fit.metadata())
        if args.plot:
            from mjx_gait.reference_plot import plot_reference_fit

            plot_reference_fit(fit, args.plot)
    except OSError as exc:
        parser.error(str(exc))
    print(fit.summary())
    print(f"wrote {args.out}" + (f" and {args.plot}" if args.plot else ""))
    print(f"train on it: python -m mjx_gait.train --env reference={args.out}")
    return 0


if __name__ == "__main__":
    from mjx_gait.reference import main as _main  # the package's module, not this __main__ copy

    sys.exit(_main())

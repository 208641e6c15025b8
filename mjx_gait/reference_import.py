"""Import of a user's own walking data as a reference gait: OpenSim `.mot`/`.sto` or CSV joint angles.

Parsing (`read_table`), sign conventions (`CONVENTIONS`: model, anatomical, gait2392), missing joints,
stride detection (right heel strikes, `mjx_gait.strides`) and the Fourier fit of the ensemble mean
(`fit_reference` -> `ReferenceFit`, `import_reference` -> `ReferenceGait`); `write_mot`, the inverse, writes
a reference in the same format and conventions; and the CLI:

    python -m mjx_gait.reference FILE --out my_ref.json [--plot fit.png]

fits a recording once and writes the JSON that `EnvConfig.reference` (`python -m mjx_gait.train --env
reference=my_ref.json`) loads. The command keeps its name: `mjx_gait.reference`'s `__main__` runs `main`
here, and every name of this module that was once in `mjx_gait.reference` is still importable from there.

This module imports `mjx_gait.reference` (the `ReferenceGait` type, Fourier helpers, JSON writer); that
module imports this one only lazily. All of it is host code (numpy).

References: Zeni JA et al. (2008) Gait Posture 27:710 (heel strike from the foot-pelvis distance);
Schwartz MH et al. (2008) J Biomech 41:1639 (normative cross-check).
"""

from __future__ import annotations

import argparse
import csv
import dataclasses
import hashlib
import logging
import math
import sys
import warnings
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from mjx_gait import strides as strides_lib
from mjx_gait.reference import (
    _PELVIS_ANGLES,
    MAX_ANGLE,
    MIRROR_SIGNS,
    PELVIS_CHANNELS,
    REFERENCE_JOINTS,
    ReferenceFileError,
    ReferenceGait,
    _as_host,
    forward_displacement,
    fourier_basis,
    fourier_eval,
    num_harmonics_of,
    outside_joint_ranges,
    save_reference,
)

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

GAIT2392_SIGNS: Mapping[str, float] = {f"{joint}_l": sign for joint, sign in MIRROR_SIGNS.items()}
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
MAX_PELVIS_TX = 1000.0
"""Largest |pelvis_tx| (m) accepted from a file."""
WALKING_SPEEDS = (0.3, 3.0)
"""Range (m/s) in which the speed read from pelvis_tx is believed; outside it, speed= is required."""

_OPENSIM_PELVIS = ("pelvis_list", "pelvis_tilt", "pelvis_rotation")  # -> roll, -pitch, yaw
_CLI = "python -m mjx_gait.reference"
_log = logging.getLogger("mjx_gait.reference")  # the logger it always had: users filter on it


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

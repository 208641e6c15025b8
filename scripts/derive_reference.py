"""Derive `assets/reference_gait.json` (the built-in reference gait) from MyoSuite's sample gait cycle.

Run by hand from the repository root (the package never reads the source data):

    python scripts/derive_reference.py --data ../shared/data/normative

Source: `myosuite_sample_gait_cycle.csv` (MyoSuite 3.0.0 wheel,
`myosuite/envs/myo/assets/leg/sample_gait_cycle.csv`, Apache-2.0, Copyright MyoSuite authors): one stride of
level walking, 247 equally spaced rows, no time column.
Cross-check only (the JSON gets summary statistics, none of its data): Schwartz, Rozumalski & Trost (2008)
J Biomech 41:1639, Fourier fits of mean sagittal angles, "Free" speed bin (CC-BY-SA).
Heel strike and toe-off: Zeni JA, Richards JG, Higginson JS (2008) Gait Posture 27:710.
"""

from __future__ import annotations

import argparse
import json
import math
from pathlib import Path

import myo_sim
import numpy as np

from mjx_gait import reference as R

CSV_NAME = "myosuite_sample_gait_cycle.csv"
SCHWARTZ_NAME = "schwartz2008_fourier.json"
# CSV column -> model joint; the osl_* columns hold a biological-looking right-leg cycle.
COLUMNS = {
    "hip_flexion_r": "hip_flexion_r",
    "hip_adduction_r": "hip_adduction_r",
    "hip_rotation_r": "hip_rotation_r",
    "osl_knee_angle_r": "knee_angle_r",
    "osl_ankle_angle_r": "ankle_angle_r",
    "hip_flexion_l": "hip_flexion_l",
    "hip_adduction_l": "hip_adduction_l",
    "hip_rotation_l": "hip_rotation_l",
    "knee_angle_l": "knee_angle_l",
    "ankle_angle_l": "ankle_angle_l",
}
# The knee is clamped smoothly below its 0 rad limit, with a margin for the overshoot of the truncated fit.
KNEE_LIMIT_DEG = -1.0
KNEE_LIMIT_WIDTH_DEG = 1.0
EVENT_HARMONICS = 12  # smoothing of the foot trajectories that time heel strike and toe-off
# Mid-stance part of each foot's cycle (from its heel strike) in which the foot rests on the floor.
STANCE_WINDOW = (0.10, 0.50)
SAMPLE_EVERY = 5  # rows of the preprocessed source stored in the JSON for the reconstruction test


NOTES = """
Source: one stride of level walking (MyoSuite sample_gait_cycle.csv), 247 equally spaced rows; row k is at
k/247 of the stride (the CSV starts near left heel strike; row 247 would repeat row 0).

Signs: the CSV follows MyoSuite's myolegs (Rajagopal) model, with knee flexion positive and the left hip
adduction/rotation axes mirrored (adduction and internal rotation positive on both sides). myolegs26 has knee
flexion negative (range [-2.531, 0] rad) and the same hip axes on both sides (left: positive = abduction /
external rotation). Factors applied: {signs}; osl_knee_angle_r -> knee_angle_r and osl_ankle_angle_r ->
ankle_angle_r. Hip flexion and ankle dorsiflexion are positive in both. Evidence: the CSV knees peak at
+60/+62 deg; forward kinematics of the converted angles follows the CSV's foot trajectories
(cross_checks.fk_foot_residual_std_mm: lateral residual about 4 cm adopted, 15 cm with the left hip
unflipped).

Knee: the source extends the knee up to {hyperextension:.1f} deg past the model's 0 rad limit around heel
strike; a smooth clamp min(q, {knee_limit} deg) of width {knee_width} deg (leaving flexed values unchanged)
keeps the truncated fits inside the range.

Closing the cycle: the source stride does not close (last row to first: up to 3 deg at the hips). Each channel
has a zero-mean linear drift removed so that row 247, extrapolated linearly, equals row 0
(cross_checks.cycle_mismatch_rad_or_m_per_s).

Phase 0 = right heel strike: the right foot's most anterior position relative to the pelvis (Zeni et al.
2008), on a {event_harmonics}-harmonic fit of the CSV's r_foot_relative_X: source row {hs_row:.2f} (the right
knee is most extended at row {knee_row}). Toe-off likewise (most posterior). Left heel strike follows at phase
{left_hs:.3f}. This marks contact slightly early: the right heel still slides forward after it and settles
(within 1 cm) at phase {heel_settles:.3f}; Schwartz 2008's sagittal curves align best {schwartz_lag:.3f} of a
cycle later (ReferenceGait.shifted moves the origin).

Stride period {period:.4f} s: in mid-stance ({window} of each foot's cycle from its heel strike)
the foot rests on the floor, so its position relative to the pelvis (the CSV's foot columns) moves back
exactly as far as the integrated pelvis forward velocity moves forward; least squares over both feet
(right {period_r:.3f} s, left {period_l:.3f} s, residual {residual:.1f} mm). Cross-checks: the same with
heel and toes of myolegs26 (forward kinematics) {period_fk:.3f} s (residual {residual_fk:.1f} mm); pelvis
height above the lowest CSV foot point vs integrated vertical velocity {period_vertical:.3f} s; two step
lengths in double support ({step_r:.3f} + {step_l:.3f} m, positions only) / speed {period_steps:.3f} s;
literature at about 1.25 m/s: 1.0-1.15 s (105-115 steps/min). The source is a slightly slow-cadence,
long-stride gait: {cadence:.0f} steps/min, stride {stride:.2f} m.

Speed: mean of the CSV's pelvis_vel_X, {speed:.4f} m/s.

Cross-check against Schwartz 2008 (typically developing children, "Free" speed, Plug-in-Gait angles), right
leg at the default harmonics: correlation hip {r_hip:.2f}, knee {r_knee:.2f}, ankle {r_ankle:.2f}; knee peak
flexion {knee_peak:.0f} deg in swing; the hip is {hip_offset:.0f} deg less flexed on average, as expected
since Plug-in-Gait hip angles include about 10 deg more anterior pelvic tilt.

Pelvis: the CSV's Euler angles are MyoSuite's extrinsic x-y-z (roll, pitch, yaw) of a model that faces +x at
yaw 0 (the CSV walks along -y at yaw about -90 deg); its circular mean yaw ({mean_yaw:.2f} deg) is removed so
the reference walks along its mean heading, +x. Roll and pitch are kept (mean pitch {mean_pitch:.1f} deg
forward tilt). The myolegs26 root quaternion is quat(roll, pitch, yaw) * Rz(+90 deg): the model natively faces
-y.

Fit: least squares, {harmonics} harmonics stored, load_reference() keeps {default_harmonics} by default. The
source carries a ripple of 0.2-0.6 deg at harmonics 9-22 (about 8-20 Hz, above the usual 6 Hz filter of gait
kinematics) that, kept, adds 0.5-1.4 rad/s of noise to the velocity targets
(cross_checks.velocity_ripple_rad_s); load_reference(num_harmonics={harmonics}) keeps it.

Not in the source: mtp angles (left at the model's qpos0), pelvis height (model_qpos puts the lowest foot
point on the floor), lateral pelvis motion (y = 0). On myolegs26 the swing foot clears the floor by only
0-15 mm, so in mid-swing it can be the lowest point and lift the stance foot by up to 1 cm.
""".strip()


def close_cycle(x: np.ndarray) -> tuple[np.ndarray, float]:
    """Remove a zero-mean linear drift so that the cycle closes: row N (extrapolated) meets row 0."""
    n = len(x)
    mismatch = (2 * x[-1] - x[-2]) - x[0]
    ramp = np.arange(n) / n - (n - 1) / (2 * n)
    return x - mismatch * ramp, float(mismatch)


def soft_min(q: np.ndarray, limit: float, width: float) -> np.ndarray:
    """Smooth min(q, limit): unchanged well below the limit, never above it."""
    return limit - width * np.logaddexp(0.0, (limit - q) / width)


def pelvis_travel(v: np.ndarray) -> np.ndarray:
    """Trapezoidal running sum of a periodic velocity over two cycles, in units of (velocity x row): [2N]."""
    step = np.concatenate([(v[1:] + v[:-1]) / 2, [(v[-1] + v[0]) / 2]])
    return np.concatenate([[0.0], np.cumsum(np.tile(step, 2))])[:-1]


def stationary_period(
    travel: np.ndarray, rel: dict[str, np.ndarray], starts: dict[str, int], window
) -> tuple:
    """Stride period (s) that keeps foot points at rest in the world over `window` of their cycle.

    A resting foot point's position relative to the pelvis moves back as far as the pelvis moves forward:
    rel_x(row) = -(T / N) * travel(row) + const, fitted by least squares over all points.
    Args: travel [2N] (`pelvis_travel`), rel {point: rel_x [N]}, starts {point: heel-strike row}.
    Returns (T pooled, {point: T}, residual in m).
    """
    n = len(travel) // 2
    ps, rs, each = [], [], {}
    for key, x in rel.items():
        rows = starts[key] + np.arange(int(window[0] * n), int(window[1] * n))
        p = travel[rows] - travel[rows].mean()
        r = np.tile(x, 2)[rows]
        r = r - r.mean()
        each[key] = float(-np.sum(p * r) / np.sum(p * p) * n)
        ps.append(p)
        rs.append(r)
    p, r = np.concatenate(ps), np.concatenate(rs)
    period = float(-np.sum(p * r) / np.sum(p * p) * n)
    return period, each, float(np.std(period / n * p + r))


def schwartz_curve(fit: dict, phase: np.ndarray) -> np.ndarray:
    n = np.arange(1, len(fit["a"]) + 1)
    angle = 2 * np.pi * phase[:, None] * n
    return fit["a0"] + np.cos(angle) @ np.asarray(fit["a"]) + np.sin(angle) @ np.asarray(fit["b"])


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--data", type=Path, default=Path("../shared/data/normative"))
    parser.add_argument("--out", type=Path, default=Path("assets/reference_gait.json"))
    parser.add_argument("--harmonics", type=int, default=20, help="harmonics stored in the JSON")
    parser.add_argument("--default-harmonics", type=int, default=8, help="harmonics load_reference keeps")
    args = parser.parse_args()

    table = np.genfromtxt(args.data / CSV_NAME, delimiter=",", names=True)
    n = len(table)
    raw_phase = np.arange(n) / n  # row k at k/N of the stride; row N would repeat row 0
    names = list(R.REFERENCE_JOINTS)

    # Signs: the CSV follows MyoSuite's myolegs (knee flexion positive, left hip axes mirrored), myolegs26
    # has knee flexion negative and the same hip adduction/rotation axes on both sides.
    joints = {name: table[col] * R.ANATOMICAL_SIGNS.get(name, 1.0) for col, name in COLUMNS.items()}
    knee_hyperextension = max(math.degrees(float(joints[k].max())) for k in ("knee_angle_r", "knee_angle_l"))
    for k in ("knee_angle_r", "knee_angle_l"):
        joints[k] = soft_min(joints[k], math.radians(KNEE_LIMIT_DEG), math.radians(KNEE_LIMIT_WIDTH_DEG))

    closed, mismatch = {}, {}
    for name, x in joints.items():
        closed[name], mismatch[name] = close_cycle(x)
    yaw = np.unwrap(table["pelvis_euler_yaw"])
    mean_yaw = float(np.arctan2(np.mean(np.sin(yaw)), np.mean(np.cos(yaw))))
    speed = float(np.mean(table["pelvis_vel_X"]))
    pelvis_src = {
        "roll": table["pelvis_euler_roll"],
        "pitch": table["pelvis_euler_pitch"],
        "yaw": yaw - mean_yaw,  # the reference's +x is the mean pelvis heading
        "forward_velocity": table["pelvis_vel_X"],
    }
    pelvis_closed = {}
    for name, x in pelvis_src.items():
        pelvis_closed[name], mismatch[f"pelvis_{name}"] = close_cycle(x)

    # Heel strike / toe-off (Zeni 2008): the foot's most anterior / posterior position relative to the pelvis.
    fine = np.arange(100000) / 100000
    raw_events, foot_fit = {}, {}
    for side in "rl":
        x, _ = close_cycle(table[f"{side}_foot_relative_X"])
        foot_fit[side] = R.fit_fourier(raw_phase, x, EVENT_HARMONICS)
        xs = R.fourier_eval(foot_fit[side], fine, np)[:, 0]
        raw_events[f"{side}_heel_strike"] = float(fine[np.argmax(xs)])
        raw_events[f"{side}_toe_off"] = float(fine[np.argmin(xs)])
    shift = raw_events["r_heel_strike"]  # raw phase of right heel strike = new phase 0
    events = {
        "right_heel_strike": 0.0,
        "left_toe_off": round((raw_events["l_toe_off"] - shift) % 1.0, 4),
        "left_heel_strike": round((raw_events["l_heel_strike"] - shift) % 1.0, 4),
        "right_toe_off": round((raw_events["r_toe_off"] - shift) % 1.0, 4),
    }
    knee_r_extended_row = int(np.argmax(joints["knee_angle_r"]))

    # The fit, phase 0 = right heel strike. The period is set below; the angles per phase do not depend on it.
    phase = (raw_phase - shift) % 1.0
    h = args.harmonics
    q = np.stack([closed[k] for k in names], axis=1)
    coeffs = R.fit_fourier(phase, q, h)
    pelvis = R.fit_fourier(phase, np.stack([pelvis_closed[c] for c in R.PELVIS_CHANNELS], axis=1), h)
    pelvis[2, 0] = 0.0  # +x is the mean heading exactly (the fit leaves ~1e-6 rad)
    pelvis[3, 0] = speed
    reference = R.ReferenceGait(joint_names=tuple(names), coeffs=coeffs, pelvis_coeffs=pelvis, period=1.0)

    # Stride period: in mid-stance the foot rests on the floor, so its position relative to the pelvis moves
    # back exactly as far as the integrated pelvis forward velocity moves forward (the CSV's own foot points).
    travel_x = pelvis_travel(table["pelvis_vel_X"])
    starts = {s: int(round(raw_events[f"{s}_heel_strike"] * n)) % n for s in "rl"}
    period, per_foot, residual = stationary_period(
        travel_x, {s: table[f"{s}_foot_relative_X"] for s in "rl"}, starts, STANCE_WINDOW
    )
    reference = reference.replace(period=period)
    # Cross-check 1: the same with heel and toes of myolegs26 (forward kinematics of the reference).
    model = myo_sim.load_spec("myolegs26").compile()
    rel = R.end_effector_positions(model, reference, phase, frame="pelvis")  # [N, 4, 3], rows of the source
    fk_starts = {b: starts[b[-1]] for b in R.END_EFFECTOR_BODIES}
    period_fk, per_point, residual_fk = stationary_period(
        travel_x, {b: rel[:, i, 0] for i, b in enumerate(R.END_EFFECTOR_BODIES)}, fk_starts, STANCE_WINDOW
    )
    # Cross-check 2: pelvis height above the CSV's lowest foot point vs the integrated vertical velocity.
    height = -np.minimum(table["l_foot_relative_Z"], table["r_foot_relative_Z"])
    z = pelvis_travel(table["pelvis_vel_Z"] - np.mean(table["pelvis_vel_Z"]))[:n]
    z = z - z.mean()
    period_vertical = float(np.sum((height - height.mean()) * z) / np.sum(z * z) * n)
    # Cross-check 3: stride = two step lengths (toes to toes in double support, phase 0.08 after each heel
    # strike, when both feet rest on the floor), from positions only; / speed.
    dsp = np.asarray([0.08, events["left_heel_strike"] + 0.08])
    at_ds = R.end_effector_positions(model, reference, dsp, frame="pelvis")
    steps = (at_ds[0, 1, 0] - at_ds[0, 3, 0], at_ds[1, 3, 0] - at_ds[1, 1, 0])
    period_steps = float(sum(steps)) / speed
    # How far the right heel still slides forward after heel strike, and when it settles (within 1 cm).
    heel = R.end_effector_positions(model, reference, fine[::250], bodies=("calcn_r",))[:, 0, 0]
    rest = float(np.median(heel[(fine[::250] > 0.15) & (fine[::250] < 0.45)]))
    heel_settles = float(fine[::250][np.argmax(np.abs(heel - rest) < 0.01)])

    def rms_deg(k: int, target: np.ndarray) -> dict[str, float]:
        fit = R.fourier_eval(reference.truncate(k).coeffs, phase, np)
        err = np.degrees(np.sqrt(np.mean((fit - target) ** 2, axis=0)))
        return {nm: round(float(e), 3) for nm, e in zip(names, err, strict=True)}

    rms_by_h = {str(k): rms_deg(k, q) for k in sorted({4, 6, args.default_harmonics, 10, 12, 15, h})}
    raw_q = np.stack([table[c] * R.ANATOMICAL_SIGNS.get(nm, 1.0) for c, nm in COLUMNS.items()], axis=1)
    rms_raw = {str(k): rms_deg(k, raw_q) for k in (args.default_harmonics, h)}
    # What the harmonics above the default add to the joint velocity targets (RMS over the cycle, rad/s).
    dense = np.arange(2000) / 2000
    v_all = np.asarray(R.fourier_eval_derivative(coeffs, dense, np)) / period
    v_low = np.asarray(
        R.fourier_eval_derivative(reference.truncate(args.default_harmonics).coeffs, dense, np)
    )
    v_low = v_low / period
    vel_rms = {nm: round(float(v), 2) for nm, v in zip(names, np.sqrt(np.mean(v_low**2, 0)), strict=True)}
    ripple = np.sqrt(np.mean((v_all - v_low) ** 2, 0))
    vel_ripple = {nm: round(float(v), 2) for nm, v in zip(names, ripple, strict=True)}

    # Cross-check against Schwartz 2008 "Free" (Plug-in-Gait: hip/knee flexion and dorsiflexion positive).
    schwartz = json.loads((args.data / SCHWARTZ_NAME).read_text())["fourier"]["Free"]
    low = reference.truncate(args.default_harmonics).coeffs
    ours = {
        "hip": low[names.index("hip_flexion_r")],
        "knee": -low[names.index("knee_angle_r")],
        "ankle": low[names.index("ankle_angle_r")],
    }
    grid = np.arange(1000) / 1000
    lags = np.arange(-100, 101) / 1000
    xcheck = {}
    for joint, c in ours.items():
        theirs = schwartz_curve(schwartz[joint], grid)
        mine = np.degrees(R.fourier_eval(c[None], grid, np)[:, 0])
        corr = [
            np.corrcoef(np.degrees(R.fourier_eval(c[None], grid + lag, np)[:, 0]), theirs)[0, 1]
            for lag in lags
        ]
        xcheck[joint] = {
            "correlation": round(float(np.corrcoef(mine, theirs)[0, 1]), 3),
            "rms_difference_deg": round(float(np.sqrt(np.mean((mine - theirs) ** 2))), 2),
            "mean_offset_deg": round(float(np.mean(mine - theirs)), 2),
            "best_lag_of_phase": round(float(lags[int(np.argmax(corr))]), 3),
        }

    # Sign-convention check: forward kinematics of the converted angles vs the CSV's foot positions relative
    # to the pelvis (X forward, Z up, Y mirrored). The CSV "foot" follows the toes body origin plus a constant
    # offset, so the de-meaned residual is compared.
    fk_std = {}
    for label, flip in (("adopted", False), ("left_hip_adduction_rotation_unflipped", True)):
        c = np.array(coeffs)
        if flip:
            for j in ("hip_adduction_l", "hip_rotation_l"):
                c[names.index(j)] *= -1
        pos = R.end_effector_positions(model, reference.replace(coeffs=c), phase, frame="pelvis")
        fk_std[label] = {}
        for k, side in ((1, "r"), (3, "l")):
            src = np.stack([table[f"{side}_foot_relative_{a}"] for a in "XYZ"], axis=1) * np.array([1, -1, 1])
            fk_std[label][f"toes_{side}_xyz"] = [
                round(1000 * float(v), 1) for v in np.std(pos[:, k] - src, 0)
            ]

    qd = np.degrees(np.asarray(R.fourier_eval(low, fine[::10], np)))
    knee_peak = {s: round(float(-qd[:, names.index(f"knee_angle_{s}")].min()), 1) for s in "rl"}
    knee_peak_phase = {
        s: round(float(fine[::10][np.argmin(qd[:, names.index(f"knee_angle_{s}")])]), 3) for s in "rl"
    }
    hip_at_hs = round(float(qd[0, names.index("hip_flexion_r")]), 1)
    stride = speed * period

    notes = [
        " ".join(paragraph.split())
        for paragraph in NOTES.format(
            signs=json.dumps(dict(R.ANATOMICAL_SIGNS)),
            hyperextension=knee_hyperextension,
            knee_limit=KNEE_LIMIT_DEG,
            knee_width=KNEE_LIMIT_WIDTH_DEG,
            event_harmonics=EVENT_HARMONICS,
            hs_row=shift * n,
            knee_row=knee_r_extended_row,
            left_hs=events["left_heel_strike"],
            heel_settles=heel_settles,
            schwartz_lag=float(np.mean([v["best_lag_of_phase"] for v in xcheck.values()])),
            period=period,
            window=f"{STANCE_WINDOW[0]:.0%}-{STANCE_WINDOW[1]:.0%}",
            period_r=per_foot["r"],
            period_l=per_foot["l"],
            residual=1000 * residual,
            period_fk=period_fk,
            residual_fk=1000 * residual_fk,
            period_vertical=period_vertical,
            step_r=steps[0],
            step_l=steps[1],
            period_steps=period_steps,
            cadence=120 / period,
            stride=stride,
            speed=speed,
            r_hip=xcheck["hip"]["correlation"],
            r_knee=xcheck["knee"]["correlation"],
            r_ankle=xcheck["ankle"]["correlation"],
            knee_peak=knee_peak["r"],
            hip_offset=-xcheck["hip"]["mean_offset_deg"],
            mean_yaw=math.degrees(mean_yaw),
            mean_pitch=math.degrees(float(np.mean(table["pelvis_euler_pitch"]))),
            harmonics=h,
            default_harmonics=args.default_harmonics,
        ).split("\n\n")
    ]
    samples = {
        "phase": [round(float(v), 6) for v in phase[::SAMPLE_EVERY]],
        "joints": {nm: [round(float(v), 6) for v in q[::SAMPLE_EVERY, i]] for i, nm in enumerate(names)},
    }
    out = R.reference_to_dict(
        reference,
        name="myosuite_sample_gait",
        description="Built-in reference gait of mjx_gait: one stride of level walking at 1.24 m/s.",
        source={
            "file": "myosuite/envs/myo/assets/leg/sample_gait_cycle.csv (MyoSuite 3.0.0 wheel on PyPI)",
            "license": "Apache-2.0",
            "copyright": "MyoSuite authors",
            "citation": "Caggiano V, Wang H, Durandau G, Sartori M, Kumar V (2022) MyoSuite: a contact-rich "
            "simulation suite for musculoskeletal motor control. L4DC. https://github.com/MyoHub/myosuite",
            "derived_by": "scripts/derive_reference.py",
        },
        convention={
            "fourier": "q(phase) = c[0] + sum_{n=1..H} c[n] cos(2 pi n phase) + c[H+n] sin(2 pi n phase)",
            "phase": "[0, 1) of the stride; 0 = right heel strike",
            "joints": "rad, myolegs26 joint conventions: hip flexion, knee extension and ankle dorsiflexion "
            "positive; right hip adduction/internal rotation positive, left hip abduction/external rotation "
            "positive",
            "pelvis": "roll, pitch, yaw: rad, extrinsic x-y-z, world +x forward, +y left, +z up; "
            "forward_velocity: m/s at period_s",
        },
        default_num_harmonics=args.default_harmonics,
        source_alignment={"rows": n, "row_of_phase_zero": shift * n},
        events=events,
        fit_rms_deg=rms_by_h[str(h)],
        fit_rms_deg_by_harmonics=rms_by_h,
        fit_rms_vs_unclosed_source_deg=rms_raw,
        samples=samples,
        derivation=notes,
        cross_checks={
            "period_s": {
                "adopted_stance_csv_feet": round(period, 4),
                **{f"stance_csv_foot_{k}": round(v, 4) for k, v in per_foot.items()},
                "stance_fk_heel_toes": round(period_fk, 4),
                **{f"stance_fk_{k}": round(v, 4) for k, v in per_point.items()},
                "vertical": round(period_vertical, 4),
                "double_support_step_lengths": round(period_steps, 4),
            },
            "cadence_steps_per_min": round(120 / period, 1),
            "heel_settles_phase": heel_settles,
            "cycle_mismatch_rad_or_m_per_s": {k: round(v, 5) for k, v in mismatch.items()},
            "velocity_rms_rad_s": vel_rms,
            "velocity_ripple_rad_s": vel_ripple,
            "schwartz2008_free_right_leg": xcheck,
            "knee_peak_flexion_deg": knee_peak,
            "knee_peak_phase": knee_peak_phase,
            "right_hip_flexion_at_heel_strike_deg": hip_at_hs,
            "fk_foot_residual_std_mm": fk_std,
        },
    )
    # 9 significant digits are far below any tolerance of a joint angle.
    out["joints"] = {k: [float(f"{v:.9g}") for v in c] for k, c in out["joints"].items()}
    out["pelvis"] = {k: [float(f"{v:.9g}") for v in c] for k, c in out["pelvis"].items()}
    args.out.write_text(json.dumps(out, indent=1) + "\n")

    print(f"wrote {args.out}")
    for line in notes:
        print("-", line)
    print("fit RMS (deg) by harmonics:", json.dumps(rms_by_h))
    print("fit RMS vs unclosed source (deg):", json.dumps(rms_raw))
    print("velocity RMS at default / ripple above it (rad/s):", vel_rms, vel_ripple)
    print("Schwartz 2008 Free, right leg:", json.dumps(xcheck))
    print("events:", events, "knee peak:", knee_peak, knee_peak_phase, "hip at HS:", hip_at_hs)
    print("periods:", json.dumps(out["cross_checks"]["period_s"]))
    print("FK foot residual std (mm) [x, y, z]:", json.dumps(fk_std))


if __name__ == "__main__":
    main()

"""Strides in a walking recording: right heel strikes, whole strides, time-normalized ensemble mean and SD.

Host code (numpy/scipy) used by `reference_import.fit_reference`. Heel strike follows Zeni et al. (2008)
Gait Posture 27:710: the foot's most anterior position relative to the pelvis. The foot here is the ankle of
a two-segment sagittal leg driven by hip flexion and knee angle, so only joint angles are needed, and
treadmill and overground recordings are treated alike. The pelvis tilt is left out (it moves 2-4 deg in a
stride and barely shifts the maximum).
"""

from __future__ import annotations

import dataclasses

import numpy as np
from scipy.interpolate import CubicSpline

THIGH_LENGTH = 0.395
"""Hip-to-knee distance of myolegs26 (m); only the ratio to the shank matters for the event timing."""
SHANK_LENGTH = 0.400
"""Knee-to-ankle distance of myolegs26 (m)."""
DURATION_TOLERANCE = 0.2
"""Strides whose duration differs from the median by more than this fraction are left out (a stop, a turn,
a missed heel strike)."""
PEAK_HALF_WIDTH = 0.05
"""Heel strike timing: half-width (s) of the parabola fitted around the sampled maximum (about 4 % of a
stride, over which the ankle moves back about 1 cm from its most anterior point)."""
NUM_PHASES = 100
"""Time normalization: samples at 0, 1, ..., 100 % of each stride."""


def ankle_forward(hip_flexion, knee_angle):
    """Forward position of the ankle relative to the hip (m): [T], [T] -> [T].

    Angles in rad, model convention (hip flexion positive, knee flexion negative); the thigh hangs from the
    hip at `hip_flexion` forward of vertical, the shank at `hip_flexion + knee_angle`.
    """
    hip_flexion = np.asarray(hip_flexion, dtype=np.float64)
    return THIGH_LENGTH * np.sin(hip_flexion) + SHANK_LENGTH * np.sin(hip_flexion + np.asarray(knee_angle))


def _thresholds(x: np.ndarray) -> tuple[float, float]:
    # Hysteresis band around the middle of the swing of x: noise near one threshold cannot start a second
    # excursion until x has gone past the other.
    lo, hi = np.percentile(x, [5.0, 95.0])
    center, half = 0.5 * (lo + hi), 0.5 * (hi - lo)
    return center + 0.4 * half, center - 0.4 * half


def _excursions(x: np.ndarray, upper: float, lower: float) -> list[tuple[int, int]]:
    """Index spans [a, b) where x stays at or above `lower` and reaches above `upper`."""
    out, start, high = [], None, False
    for i, v in enumerate(x):
        if v < lower:
            if start is not None and high:
                out.append((start, i))
            start, high = None, False
        else:
            if start is None:
                start = i
            high = high or v > upper
    if start is not None and high:
        out.append((start, len(x)))
    return out


def _vertex(t: np.ndarray, x: np.ndarray, i: int, half_width: float) -> float:
    """Time of the maximum of the parabola fitted to the samples within `half_width` s of sample i.

    Sub-sample event timing; the fit over several samples keeps noise on a flat maximum from moving it
    by whole samples.
    """
    near = np.flatnonzero(np.abs(t - t[i]) <= half_width)
    if len(near) < 3:
        near = np.arange(max(i - 1, 0), min(i + 2, len(t)))
    if len(near) < 3:
        return float(t[i])
    a, b, _ = np.polyfit(t[near] - t[i], x[near], 2)
    if a >= 0:
        return float(t[i])
    return float(t[i] + np.clip(-b / (2 * a), t[near[0]] - t[i], t[near[-1]] - t[i]))


def heel_strikes(time, signal) -> np.ndarray:
    """Times (s) of the maxima of `signal` (e.g. `ankle_forward`), one per excursion: [T] -> [K].

    An excursion that runs into the first or last row counts only if its maximum is inside the file: at
    least 2 rows from the end and 5 % of the signal's swing above the end row (else the maximum may lie
    outside the file).
    """
    t, x = np.asarray(time, dtype=np.float64), np.asarray(signal, dtype=np.float64)
    upper, lower = _thresholds(x)
    margin = 0.05 * float(np.ptp(np.percentile(x, [5.0, 95.0])))
    # The sample nearest the maximum, picked on a moving average so that noise on the flat top cannot.
    width = max(int(np.sum(np.abs(t - t[len(t) // 2]) <= PEAK_HALF_WIDTH)), 1)
    smooth = np.convolve(x, np.ones(width) / width, mode="same")
    events = []
    for a, b in _excursions(x, upper, lower):
        i = a + int(np.argmax(smooth[a:b]))
        if a == 0 and (i < 2 or x[i] - x[0] < margin):
            continue
        if b == len(x) and (i > len(x) - 3 or x[i] - x[-1] < margin):
            continue
        events.append(_vertex(t, x, i, PEAK_HALF_WIDTH))
    return np.asarray(events)


def count_cycles(signal) -> int:
    """Number of excursions of a signal that closes on itself (its last row continues into its first)."""
    x = np.asarray(signal, dtype=np.float64)
    upper, lower = _thresholds(x)
    return len(_excursions(np.roll(x, -int(np.argmin(x))), upper, lower))


@dataclasses.dataclass(frozen=True)
class Strides:
    """Strides cut from a recording at consecutive events (host record).

    Fields:
      starts, ends: [S] stride start and end times (s) of every candidate stride.
      used: [S] bool, False for strides left out by `select_strides`.
    """

    starts: np.ndarray
    ends: np.ndarray
    used: np.ndarray

    @property
    def durations(self) -> np.ndarray:
        return self.ends - self.starts

    @property
    def period(self) -> float:
        """Mean duration of the used strides (s)."""
        return float(np.mean(self.durations[self.used]))


def select_strides(events, tolerance: float = DURATION_TOLERANCE) -> Strides:
    """Strides between consecutive `events` [K] (K >= 2); those off the median duration by > `tolerance`
    (fraction) are marked unused."""
    events = np.asarray(events, dtype=np.float64)
    starts, ends = events[:-1], events[1:]
    d = ends - starts
    used = np.abs(d - np.median(d)) <= tolerance * np.median(d)
    return Strides(starts=starts, ends=ends, used=used)


def equal_strides(t0: float, t1: float, num: int) -> Strides:
    """`num` strides of equal duration filling [t0, t1]."""
    edges = t0 + (t1 - t0) * np.arange(num + 1) / num
    return Strides(starts=edges[:-1], ends=edges[1:], used=np.ones(num, dtype=bool))


def time_normalize(time, values, starts, ends, num_phases: int = NUM_PHASES) -> np.ndarray:
    """Values [T, C] of each stride at phases k / num_phases, k = 0..num_phases: -> [S, num_phases + 1, C].

    Cubic-spline interpolation through the rows; stride bounds fall between rows.
    """
    spline = CubicSpline(np.asarray(time, dtype=np.float64), np.asarray(values, dtype=np.float64), axis=0)
    phase = np.arange(num_phases + 1) / num_phases
    starts, ends = np.asarray(starts, dtype=np.float64), np.asarray(ends, dtype=np.float64)
    return spline(starts[:, None] + phase * (ends - starts)[:, None])

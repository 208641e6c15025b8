"""Gait symmetry metrics from contact forces and joint angles (Yuan, Androwis & Zhou, Sec. II; Herzog 1989).

Device code: pure JAX, fixed shapes, `jit`- and `vmap`-safe; the config is static.

Definitions (paper) and the choices made where the paper is silent:

- Contact is the vertical contact force of foot plus toes, normalized by body weight.
- Heel strike is an upward crossing of `event_threshold` (0.05 BW), toe-off a downward crossing. Crossing
  times are interpolated linearly between samples, so events are sub-sample accurate at 200 Hz.
- The 300 ms rule: an upward crossing less than `min_step_interval` after the same leg's last *accepted*
  heel strike is not a new step (a bounce or tap; it is merged into the ongoing stance). A crossing at
  exactly the interval counts. The rule runs over the whole trace, before the steady-state selection.
- The swing rule (not in the paper): an upward crossing less than `min_swing_time` (0.1 s) after the
  leg's last downward crossing is a drop-out of contact inside stance, not a heel strike. Simulated
  stance can unload below 0.05 BW for a few samples; at 300+ ms after heel strike the 300 ms rule alone
  counts that re-contact as a new step and splits the cycle. A real swing lasts about 0.4 s at 1.25 m/s.
  `min_swing_time=0` gives the paper's rule alone.
- A gait cycle runs from an accepted heel strike to the next accepted heel strike of the same leg. Its
  toe-off is the *last* downward crossing before the next heel strike, so bounces ignored by the 300 ms
  rule stay inside stance. Stance time is toe-off minus heel strike (s).
- Only complete cycles whose heel strike is at or after `steady_state_start` count, at most `max_cycles`
  of them (the earliest ones); only the first `max_events` crossings per leg and direction are seen.
- `toe_off_pct` is the per-cycle stance fraction (toe-off / cycle duration), in %, averaged over cycles;
  `stance_ratio` (extra field) is the per-cycle fraction of time with contact above `stance_threshold`
  (0.1 BW), computed exactly for the linearly interpolated signal, averaged over cycles (a fraction).
- `stance_asym` and `rom_si` are formed from the cycle-averaged left and right values (left and right
  cycles are not paired): (L - R) / ((L + R) / 2), a fraction; positive means left larger.
- ROM is max - min of each cycle's stance curve resampled to `n_stance_points` over stance (phi 0..1),
  averaged over cycles. `corr` is the Pearson r between the cycle-averaged left and right stance curves.
- Peak force is the per-cycle maximum of the sampled contact force (N) during stance; mean and SD over
  cycles. Every SD here is the population SD (ddof=0), so per-env results can be pooled exactly
  (`results.pool_mean_std`) and a single cycle gives SD 0.
- `valid` requires finite inputs, dt > 0, body weight > 0 and at least `min_cycles` counted cycles per
  leg. When not valid every float field is NaN; `n_cycles` is the count found (0 for non-finite input).
  A valid trace can still have NaN in fields that are undefined for it, e.g. `corr` and `rom_si` of a
  joint whose angle is constant.
"""

from __future__ import annotations

import dataclasses
import math

import jax
import jax.numpy as jnp
from flax import struct


@struct.dataclass
class GaitTrace:
    """One recorded walk. Shapes: contact [T, 2] (N; left, right), angles [T, 2, 3] (rad; leg x hip flexion,
    knee, ankle); dt (s between samples) and body_weight (N) are scalars."""

    dt: jax.Array
    contact: jax.Array
    angles: jax.Array
    body_weight: jax.Array

    @classmethod
    def create(cls, contact, angles, dt, body_weight) -> GaitTrace:
        """Build a trace from array-likes, cast to float32 arrays (so batches of traces stack and vmap)."""
        f32 = jnp.float32
        return cls(
            dt=jnp.asarray(dt, f32),
            contact=jnp.asarray(contact, f32),
            angles=jnp.asarray(angles, f32),
            body_weight=jnp.asarray(body_weight, f32),
        )


@dataclasses.dataclass(frozen=True)
class MetricsConfig:
    """Event thresholds and fixed sizes of the gait analysis (static under jit)."""

    event_threshold: float = 0.05
    """Heel-strike / toe-off threshold on contact / body weight (paper: 0.05)."""
    stance_threshold: float = 0.1
    """Threshold of the stance ratio on contact / body weight (paper: 0.1); must be >= event_threshold."""
    min_step_interval: float = 0.3
    """s; a contact sooner than this after the leg's last heel strike is not a new step (paper: 300 ms)."""
    min_swing_time: float = 0.1
    """s; a contact sooner than this after the leg's last toe-off crossing is a drop-out within stance,
    not a new step (not in the paper; 0 turns it off)."""
    steady_state_start: float = 2.0
    """s; cycles whose heel strike is earlier are transient and excluded. The paper says only "the final
    portion"; 2 s skips the first strides from the initial pose of a simulated walk. 0 for trimmed data."""
    n_stance_points: int = 101
    """Samples of each stance resampled over phi in [0, 1] (ROM, corr, stance force curve)."""
    n_cycle_points: int = 101
    """Samples of each gait cycle resampled over 0..100 % (figure curves, cycle_average)."""
    max_cycles: int = 64
    """Most counted cycles per leg (fixed shapes)."""
    max_events: int = 512
    """Most threshold crossings per leg and direction scanned (fixed shapes); covers contact chatter."""
    min_cycles: int = 1
    """Counted cycles per leg needed for `valid`."""

    def __post_init__(self):
        if not 0.0 < self.event_threshold <= self.stance_threshold:
            raise ValueError(
                f"need 0 < event_threshold <= stance_threshold, got {self.event_threshold}, "
                f"{self.stance_threshold} (the exact stance ratio relies on it)"
            )
        for name in ("min_step_interval", "min_swing_time"):
            value = getattr(self, name)
            if not (isinstance(value, int | float) and math.isfinite(value) and value >= 0.0):
                raise ValueError(f"{name} must be a finite number of seconds >= 0, got {value!r}")
        if self.n_stance_points < 2 or self.n_cycle_points < 2:
            raise ValueError("n_stance_points and n_cycle_points must be >= 2")
        if self.max_cycles < 1 or self.min_cycles < 1:
            raise ValueError("max_cycles and min_cycles must be >= 1")
        if self.max_events < self.max_cycles + 1:
            raise ValueError(f"max_events ({self.max_events}) must be > max_cycles ({self.max_cycles})")


@struct.dataclass
class GaitEvents:
    """Counted gait cycles per leg, times in s from the first sample; NaN where `cycle_mask` is False.
    Shapes: heel_strike, next_heel_strike, toe_off, cycle_mask [2, max_cycles]; n_cycles [2]; ok []."""

    heel_strike: jax.Array
    next_heel_strike: jax.Array
    toe_off: jax.Array
    cycle_mask: jax.Array
    n_cycles: jax.Array
    ok: jax.Array  # inputs finite, dt > 0, body weight > 0


@struct.dataclass
class GaitMetrics:
    """Gait symmetry summary of one trace (leg axis: left, right; joint axis: hip, knee, ankle)."""

    toe_off_pct: jax.Array  # [2] stance as % of the gait cycle
    stance_time: jax.Array  # [2] s
    cycle_time: jax.Array  # [2] s
    stance_ratio: jax.Array  # [2] fraction of the cycle with contact > stance_threshold
    stance_asym: jax.Array  # [] (T_left - T_right) / mean
    rom: jax.Array  # [2, 3] stance-phase range of motion, rad
    rom_si: jax.Array  # [3] (ROM_left - ROM_right) / mean
    corr: jax.Array  # [3] Pearson r of the mean left and right stance curves
    peak_force_mean: jax.Array  # [2] N
    peak_force_std: jax.Array  # [2] N, over cycles
    n_cycles: jax.Array  # [2] int32
    valid: jax.Array  # [] bool


@struct.dataclass
class GaitCurves:
    """Mean and SD curves over counted cycles for the paper's figures.

    cycle_angles_* [2, 3, n_cycle_points] (rad, over 0..100 % of the leg's gait cycle);
    stance_angles_* [2, 3, n_stance_points] (rad, over 0..100 % of stance; the curves behind `corr`);
    stance_force_* [2, n_stance_points] (N); toe_off_pct [2]; n_cycles [2] (weights for pooling)."""

    cycle_angles_mean: jax.Array
    cycle_angles_std: jax.Array
    stance_angles_mean: jax.Array
    stance_angles_std: jax.Array
    stance_force_mean: jax.Array
    stance_force_std: jax.Array
    toe_off_pct: jax.Array
    n_cycles: jax.Array


@struct.dataclass
class MeanStd:
    """Cycle average of a signal: mean, std [n_cycle_points, ...] and the number of cycles n []."""

    mean: jax.Array
    std: jax.Array
    n: jax.Array


@struct.dataclass
class _Cycles:
    """Counted cycles in sample units (fractional sample index), [2, max_cycles] each."""

    h0: jax.Array
    h1: jax.Array
    to: jax.Array
    mask: jax.Array


def _crossings(c: jax.Array, threshold: float):
    """Up/down crossing masks of each sample interval [T-1] and the interpolated crossing positions."""
    lo, hi = c[:-1], c[1:]
    up = (lo <= threshold) & (hi > threshold)
    down = (lo > threshold) & (hi <= threshold)
    frac = (threshold - lo) / jnp.where(up | down, hi - lo, 1.0)
    return up, down, jnp.arange(lo.shape[0], dtype=c.dtype) + frac


def _compact(values: jax.Array, mask: jax.Array, size: int) -> jax.Array:
    """values[mask] in order, the first `size` of them, padded with +inf (fixed-shape boolean indexing)."""
    # A cumsum and one scatter: same result as jnp.nonzero(size=...), and much cheaper to compile.
    slot = jnp.where(mask, jnp.cumsum(mask) - 1, size)
    return jnp.full(size, jnp.inf, values.dtype).at[slot].set(values, mode="drop")


def _debounce(times: jax.Array, min_gap: jax.Array) -> jax.Array:
    """Keep mask of event times, ascending apart from +inf (no event, never kept): each kept event is >=
    min_gap after the previous kept one."""

    def step(last, t):
        keep = jnp.isfinite(t) & (t - last >= min_gap)
        return jnp.where(keep, t, last), keep

    _, keep = jax.lax.scan(step, jnp.array(-jnp.inf, times.dtype), times)
    return keep


def _leg_cycles(c_bw: jax.Array, min_gap: jax.Array, min_swing: jax.Array, start: jax.Array,
                config: MetricsConfig):
    """Counted cycles of one leg from its normalized contact [T]; all times in samples."""
    up, down, pos = _crossings(c_bw, config.event_threshold)
    ups = _compact(pos, up, config.max_events)
    downs = _compact(pos, down, config.max_events)
    # The swing rule first: a drop-out is no heel strike, so it cannot restart the 300 ms rule either.
    # Crossings alternate, so up k follows down k - 1, or down k where the trace starts in contact.
    earlier = jnp.concatenate([jnp.full((1,), -jnp.inf, downs.dtype), downs[:-1]])
    last_off = jnp.where(c_bw[0] > config.event_threshold, downs, earlier)
    swung = ups - last_off >= min_swing
    keep = _debounce(jnp.where(swung, ups, jnp.inf), min_gap) & (ups >= start)
    hs = _compact(ups, keep, config.max_cycles + 1)
    h0, h1 = hs[:-1], hs[1:]
    # Last toe-off before the next heel strike: bounces merged by the 300 ms rule stay in stance.
    j = jnp.searchsorted(downs, h1, side="left", method="compare_all") - 1  # small: [E] x [C + 1]
    to = downs[jnp.maximum(j, 0)]
    mask = jnp.isfinite(h1) & (j >= 0) & (to > h0) & (to < h1)
    return _Cycles(h0=h0, h1=h1, to=to, mask=mask)


def _sanitize(trace: GaitTrace):
    """(trace with non-finite inputs replaced by a flat zero walk, ok flag); keeps NaN out of the math."""
    if trace.contact.ndim != 2 or trace.contact.shape[1] != 2 or trace.contact.shape[0] < 2:
        raise ValueError(f"contact must be [T >= 2, 2], got {trace.contact.shape}")
    if trace.angles.shape != (trace.contact.shape[0], 2, 3):
        raise ValueError(f"angles must be [T, 2, 3], T = {trace.contact.shape[0]}, got {trace.angles.shape}")
    dt = jnp.asarray(trace.dt, jnp.float32)
    bw = jnp.asarray(trace.body_weight, jnp.float32)
    contact = jnp.asarray(trace.contact, jnp.float32)
    angles = jnp.asarray(trace.angles, jnp.float32)
    ok = (
        jnp.isfinite(dt)
        & (dt > 0)
        & jnp.isfinite(bw)
        & (bw > 0)
        & jnp.all(jnp.isfinite(contact))
        & jnp.all(jnp.isfinite(angles))
    )
    clean = GaitTrace(
        dt=jnp.where(ok, dt, 1.0),
        contact=jnp.where(ok, contact, 0.0),
        angles=jnp.where(ok, angles, 0.0),
        body_weight=jnp.where(ok, bw, 1.0),
    )
    return clean, ok


def _detect(trace: GaitTrace, config: MetricsConfig):
    """(sanitized trace, counted cycles in samples, ok)."""
    trace, ok = _sanitize(trace)
    c_bw = trace.contact.T / trace.body_weight  # [2, T]
    min_gap = config.min_step_interval / trace.dt
    min_swing = config.min_swing_time / trace.dt
    start = config.steady_state_start / trace.dt
    legs = jax.vmap(_leg_cycles, in_axes=(0, None, None, None, None))
    cycles = legs(c_bw, min_gap, min_swing, start, config)
    return trace, cycles, ok


def _lerp(x: jax.Array, s: jax.Array) -> jax.Array:
    """Linear interpolation of x [T, K] at fractional sample positions s [...] -> [..., K]."""
    t = x.shape[0]
    s = jnp.clip(s, 0.0, t - 1.0)
    i0 = jnp.clip(jnp.floor(s).astype(jnp.int32), 0, t - 2)
    w = (s - i0)[..., None]
    x0, x1 = x[i0], x[i0 + 1]
    return x0 + w * (x1 - x0)  # exact for constant x, so constant angles give exactly zero variance


def _resample(x: jax.Array, start: jax.Array, end: jax.Array, mask: jax.Array, n: int) -> jax.Array:
    """x [T, K] on n evenly spaced positions between start and end of each cycle [C] -> [C, n, K]."""
    start = jnp.where(mask, start, 0.0)
    end = jnp.where(mask, end, 0.0)
    phase = jnp.linspace(0.0, 1.0, n, dtype=x.dtype)
    return _lerp(x, start[:, None] + phase * (end - start)[:, None])


def _masked_mean_std(x: jax.Array, mask: jax.Array):
    """Mean and population SD over axis 0 of x [C, ...] where mask [C]; NaN when no cycle is masked in."""
    m = mask.reshape(mask.shape + (1,) * (x.ndim - 1))
    n = jnp.sum(mask)
    mean = jnp.sum(jnp.where(m, x, 0.0), axis=0) / n
    var = jnp.sum(jnp.where(m, (x - mean) ** 2, 0.0), axis=0) / n
    return mean, jnp.sqrt(var)


def _sym_index(left: jax.Array, right: jax.Array) -> jax.Array:
    return (left - right) / (0.5 * (left + right))


def _pearson(x: jax.Array, y: jax.Array) -> jax.Array:
    """Pearson r over the last axis; NaN where either curve is constant."""
    # Test flatness on the values: the rounding of a mean would make a constant curve look non-constant.
    flat = (jnp.ptp(x, axis=-1) == 0) | (jnp.ptp(y, axis=-1) == 0)
    xc = x - x.mean(-1, keepdims=True)
    yc = y - y.mean(-1, keepdims=True)
    den = jnp.sqrt(jnp.sum(xc**2, -1) * jnp.sum(yc**2, -1))
    return jnp.where(flat, jnp.nan, jnp.sum(xc * yc, -1) / jnp.where(flat, 1.0, den))


def _above_time(c_bw: jax.Array, threshold: float) -> jax.Array:
    """Cumulative samples with c above threshold up to each sample [T], for the linear interpolant of c."""
    lo, hi = c_bw[:-1], c_bw[1:]
    frac = (threshold - lo) / jnp.where(hi != lo, hi - lo, 1.0)
    per_interval = jnp.where(
        lo > threshold,
        jnp.where(hi > threshold, 1.0, frac),
        jnp.where(hi > threshold, 1.0 - frac, 0.0),
    )
    return jnp.concatenate([jnp.zeros(1, c_bw.dtype), jnp.cumsum(per_interval)])


def _peak_in_stance(force: jax.Array, cyc: _Cycles, floor_value: jax.Array) -> jax.Array:
    """Per-cycle max of the sampled force [T] over [heel strike, toe-off] -> [C]."""
    i = jnp.arange(force.shape[0], dtype=cyc.h0.dtype)
    inside = (i >= cyc.h0[:, None]) & (i <= cyc.to[:, None])  # [C, T], fused into the reduction
    peak = jnp.max(jnp.where(inside, force, -jnp.inf), axis=1)
    # The interpolated signal equals the threshold at both events, so a stance with no sample still has it.
    return jnp.maximum(peak, floor_value)


def _leg_analysis(contact, c_bw, angles, cyc: _Cycles, floor_force, config: MetricsConfig):
    """Cycle means of one leg; contact, c_bw [T]; angles [T, 3]; cyc fields [C]."""
    m = cyc.mask
    stance = cyc.to - cyc.h0
    period = jnp.where(m, cyc.h1 - cyc.h0, 1.0)
    above = _above_time(c_bw, config.stance_threshold)
    # Between the sample before a heel strike and the heel strike the signal is below event_threshold <=
    # stance_threshold, so the above-time at the event equals the cumulative value at that sample.
    above_in_cycle = (
        above[jnp.floor(jnp.where(m, cyc.h1, 0.0)).astype(jnp.int32)]
        - above[jnp.floor(jnp.where(m, cyc.h0, 0.0)).astype(jnp.int32)]
    )
    stance_angles = _resample(angles, cyc.h0, cyc.to, m, config.n_stance_points)  # [C, Ps, 3]
    stance_force = _resample(contact[:, None], cyc.h0, cyc.to, m, config.n_stance_points)  # [C, Ps, 1]
    cycle_angles = _resample(angles, cyc.h0, cyc.h1, m, config.n_cycle_points)  # [C, Pc, 3]
    rom = stance_angles.max(axis=1) - stance_angles.min(axis=1)  # [C, 3]
    peaks = _peak_in_stance(contact, cyc, floor_force)
    # Stacked so that all per-cycle scalars (and all stance curves) share one masked reduction.
    scalars = jnp.concatenate(
        [jnp.stack([stance / period, stance, period, above_in_cycle / period, peaks], -1), rom], -1
    )
    s_mean, s_std = _masked_mean_std(scalars, m)  # [8]
    st_mean, st_std = _masked_mean_std(jnp.concatenate([stance_angles, stance_force], -1), m)  # [Ps, 4]
    cy_mean, cy_std = _masked_mean_std(cycle_angles, m)  # [Pc, 3]
    return dict(
        toe_off_pct=100.0 * s_mean[0],
        stance_samples=s_mean[1],
        cycle_samples=s_mean[2],
        stance_ratio=s_mean[3],
        peak_force_mean=s_mean[4],
        peak_force_std=s_std[4],
        rom=s_mean[5:],
        n_cycles=jnp.sum(m).astype(jnp.int32),
        stance_angles_mean=st_mean[:, :3].T,
        stance_angles_std=st_std[:, :3].T,
        stance_force_mean=st_mean[:, 3],
        stance_force_std=st_std[:, 3],
        cycle_angles_mean=cy_mean.T,
        cycle_angles_std=cy_std.T,
    )


def _nan_unless(tree, valid: jax.Array):
    """NaN in every floating leaf of tree where valid is False."""

    def mask(x):
        return jnp.where(valid, x, jnp.nan) if jnp.issubdtype(x.dtype, jnp.floating) else x

    return jax.tree_util.tree_map(mask, tree)


def _events_in_seconds(cyc: _Cycles, ok: jax.Array, dt: jax.Array) -> GaitEvents:
    mask = cyc.mask & ok

    def seconds(x):
        return jnp.where(mask, x * dt, jnp.nan)

    return GaitEvents(
        heel_strike=seconds(cyc.h0),
        next_heel_strike=seconds(cyc.h1),
        toe_off=seconds(cyc.to),
        cycle_mask=mask,
        n_cycles=jnp.sum(mask, axis=1).astype(jnp.int32),
        ok=ok,
    )


@struct.dataclass
class GaitAnalysis:
    """Everything computed from one trace in one pass."""

    metrics: GaitMetrics
    curves: GaitCurves
    events: GaitEvents


def analyze_gait(trace: GaitTrace, config: MetricsConfig = MetricsConfig()) -> GaitAnalysis:
    """Metrics, figure curves and events of one trace (see the module docstring). jit with
    `static_argnames="config"`; vmap over a batch of traces (leading axis on every field, dt and
    body_weight included)."""
    trace, cyc, ok = _detect(trace, config)
    contact = trace.contact.T  # [2, T]
    floor_force = config.event_threshold * trace.body_weight
    legs = jax.vmap(_leg_analysis, in_axes=(0, 0, 1, 0, None, None))(
        contact, contact / trace.body_weight, trace.angles, cyc, floor_force, config
    )
    n_cycles = jnp.where(ok, legs["n_cycles"], 0)
    valid = ok & jnp.all(n_cycles >= config.min_cycles)
    stance_time = legs["stance_samples"] * trace.dt
    metrics = GaitMetrics(
        toe_off_pct=legs["toe_off_pct"],
        stance_time=stance_time,
        cycle_time=legs["cycle_samples"] * trace.dt,
        stance_ratio=legs["stance_ratio"],
        stance_asym=_sym_index(stance_time[0], stance_time[1]),
        rom=legs["rom"],
        rom_si=_sym_index(legs["rom"][0], legs["rom"][1]),
        corr=_pearson(legs["stance_angles_mean"][0], legs["stance_angles_mean"][1]),
        peak_force_mean=legs["peak_force_mean"],
        peak_force_std=legs["peak_force_std"],
        n_cycles=n_cycles,
        valid=valid,
    )
    curves = GaitCurves(
        cycle_angles_mean=legs["cycle_angles_mean"],
        cycle_angles_std=legs["cycle_angles_std"],
        stance_angles_mean=legs["stance_angles_mean"],
        stance_angles_std=legs["stance_angles_std"],
        stance_force_mean=legs["stance_force_mean"],
        stance_force_std=legs["stance_force_std"],
        toe_off_pct=legs["toe_off_pct"],
        n_cycles=n_cycles,
    )
    return GaitAnalysis(
        metrics=_nan_unless(metrics, valid),
        curves=_nan_unless(curves, valid),
        events=_events_in_seconds(cyc, ok, trace.dt),
    )


def compute_gait_metrics(trace: GaitTrace, config: MetricsConfig = MetricsConfig()) -> GaitMetrics:
    """Gait symmetry metrics of one trace; `analyze_gait(...).metrics` (jit / vmap as there)."""
    return analyze_gait(trace, config).metrics


def compute_gait_curves(trace: GaitTrace, config: MetricsConfig = MetricsConfig()) -> GaitCurves:
    """Mean and SD joint-angle and stance-force curves over the counted cycles (figures 2-4)."""
    return analyze_gait(trace, config).curves


def detect_gait_events(trace: GaitTrace, config: MetricsConfig = MetricsConfig()) -> GaitEvents:
    """Counted heel strikes and toe-offs per leg in s (NaN outside `cycle_mask`)."""
    trace, cyc, ok = _detect(trace, config)
    return _events_in_seconds(cyc, ok, trace.dt)


def cycle_average(
    trace: GaitTrace, signal: jax.Array, config: MetricsConfig = MetricsConfig(), leg: int = 1
) -> MeanStd:
    """Mean and SD of any signal [T, ...] (e.g. exo torque) over `leg`'s counted gait cycles (1 = right),
    each resampled to `n_cycle_points` over 0..100 %. NaN unless the trace is valid and the signal finite."""
    if signal.shape[0] != trace.contact.shape[0]:
        raise ValueError(f"signal has {signal.shape[0]} samples, the trace {trace.contact.shape[0]}")
    trace, cyc, ok = _detect(trace, config)
    flat = jnp.asarray(signal, jnp.float32).reshape(signal.shape[0], -1)
    ok = ok & jnp.all(jnp.isfinite(flat))
    flat = jnp.where(ok, flat, 0.0)
    mask = cyc.mask[leg]
    curves = _resample(flat, cyc.h0[leg], cyc.h1[leg], mask, config.n_cycle_points)  # [C, P, K]
    mean, std = _masked_mean_std(curves, mask)
    n = jnp.where(ok, jnp.sum(mask), 0).astype(jnp.int32)
    valid = ok & jnp.all(jnp.sum(cyc.mask, axis=1) >= config.min_cycles)
    shape = (config.n_cycle_points,) + tuple(signal.shape[1:])
    return _nan_unless(MeanStd(mean=mean.reshape(shape), std=std.reshape(shape), n=n), valid)


__all__ = [
    "GaitAnalysis",
    "GaitCurves",
    "GaitEvents",
    "GaitMetrics",
    "GaitTrace",
    "MeanStd",
    "MetricsConfig",
    "analyze_gait",
    "compute_gait_curves",
    "compute_gait_metrics",
    "cycle_average",
    "detect_gait_events",
]

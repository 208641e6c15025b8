"""Known-answer tests of mjx_gait.metrics: synthetic gaits with planted stance, ROM, phase and peak values."""

import dataclasses
import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from mjx_gait import metrics as gm

BW = 700.0  # N
RAMP_SLOPE = 5.0  # BW/s: contact passes 0.05 BW at the planted event and 0.1 BW 10 ms inside stance
CFG = gm.MetricsConfig(steady_state_start=2.0, max_cycles=16, max_events=64)


# One compiled function per trace length and config keeps the test time to a few compilations.
_analyze_jit = jax.jit(gm.analyze_gait, static_argnames="config")
_cycle_average_jit = jax.jit(gm.cycle_average, static_argnames=("config", "leg"))


def analyze(trace, config=CFG):
    """(metrics, curves, events) of one trace, as numpy."""
    out = jax.device_get(_analyze_jit(trace, config=config))
    return out.metrics, out.curves, out.events


def metrics_fn(trace, config=CFG):
    return analyze(trace, config)[0]


def cycle_avg_fn(trace, signal, config=CFG, leg=1):
    return jax.device_get(_cycle_average_jit(trace, signal, config=config, leg=leg))


@dataclasses.dataclass
class Leg:
    """Planted gait of one leg: heel strikes hs [K+1] (s), stance durations [K], peaks [K] (N), joint
    amplitudes [3] (rad), offsets [3] and phase shifts beta [3] of the cosine angle profile."""

    hs: np.ndarray
    stance: np.ndarray
    peaks: np.ndarray
    amp: np.ndarray
    offset: np.ndarray
    beta: np.ndarray


def pulse(t, h, ts, peak_bw):
    """Stance contact in BW: linear ramps through 0.05 BW at h and h + ts (linear 10 ms either side of both
    thresholds, so linear interpolation of samples is exact there), half-sine plateau peaking mid-stance."""
    up = 0.05 + RAMP_SLOPE * (t - h)
    down = 0.05 - RAMP_SLOPE * (t - h - ts)
    width = ts - 0.06
    plateau = 0.2 + (peak_bw - 0.2) * np.sin(np.pi * np.clip((t - h - 0.03) / width, 0.0, 1.0))
    out = np.where((t >= h - 0.01) & (t < h + 0.03), up, 0.0)
    out = np.where((t >= h + 0.03) & (t < h + ts - 0.03), plateau, out)
    return np.where((t >= h + ts - 0.03) & (t <= h + ts + 0.01), down, out)


def leg_signals(t, leg):
    """Contact [T] (N) and angles [T, 3] of one leg. Angles: O + A cos(2 pi phi + beta) over stance phase
    phi and the same over swing phase, so every stance curve has ROM 2A when extremes fall on the grid."""
    stances = zip(leg.hs[:-1], leg.stance, leg.peaks, strict=True)
    contact = sum(pulse(t, h, ts, p / BW) for h, ts, p in stances)
    k = np.clip(np.searchsorted(leg.hs, t, side="right") - 1, 0, len(leg.stance) - 1)
    u = t - leg.hs[k]
    ts = leg.stance[k]
    period = leg.hs[k + 1] - leg.hs[k]
    phase = np.where(u <= ts, u / ts, (u - ts) / (period - ts))
    angles = leg.offset + leg.amp * np.cos(2 * np.pi * phase[:, None] + leg.beta)
    return contact * BW, angles


def make_trace(left, right, rate, duration=12.0):
    t = np.arange(int(round(duration * rate))) / rate
    cl, al = leg_signals(t, left)
    cr, ar = leg_signals(t, right)
    return gm.GaitTrace.create(np.stack([cl, cr], 1), np.stack([al, ar], 1), 1.0 / rate, BW)


PEAK_DEV = np.array([-1.5, -0.5, 0.5, 1.5])


def schedule(t0, period, frac, base_peak, d_peak, amp, beta, n=14):
    hs = t0 + period * np.arange(-1, n)
    k = np.arange(n)
    return Leg(
        hs=hs,
        stance=np.full(n, frac * period),
        peaks=base_peak + d_peak * PEAK_DEV[k % 4],
        amp=np.asarray(amp),
        offset=np.array([0.2, 0.5, -0.1]),
        beta=np.asarray(beta),
    )


AMP_L = np.array([0.30, 0.50, 0.20])
AMP_R = np.array([0.28, 0.40, 0.12])
BETA_R = np.array([0.0, 0.1, 0.2]) * np.pi  # extremes at phi = 0.95/0.45 and 0.9/0.4: on the 101-point grid


def walk(period=1.1, frac_l=0.60, frac_r=0.55):
    """Left 60 % / right 55 % stance, right lagging by half a cycle; peaks 1300 and 1150 N +- per cycle."""
    left = schedule(0.25, period, frac_l, 1300.0, 40.0, AMP_L, np.zeros(3))
    right = schedule(0.25 + 0.5 * period, period, frac_r, 1150.0, 60.0, AMP_R, BETA_R)
    return left, right


def counted(leg, start=2.0, duration=12.0):
    """Indices of planted cycles that are complete inside the trace and start at or after `start`."""
    h0, h1 = leg.hs[:-1], leg.hs[1:]
    return np.nonzero((h0 >= start) & (h1 + 0.01 < duration) & (h0 >= 0.0))[0]


def r_shift(beta):
    """Pearson r of cos(2 pi phi) and cos(2 pi phi + beta) on phi = i/100, i = 0..100. Points 0..99 form a
    full period (sum x = 0, sum x^2 = 50, sum xy = 50 cos b); point 100 repeats point 0 (x = 1, y = cos b):
    Sxx = 51 - 1/101, Syy = 50 + cos^2 b (100/101), Sxy = cos b (51 - 1/101)."""
    c = math.cos(beta)
    return c * math.sqrt((51 - 1 / 101) / (50 + c * c * 100 / 101))


@pytest.mark.parametrize("rate,period", [(200, 1.1), (1200, 1.0)])
def test_known_answer_walk(rate, period):
    left, right = walk(period)
    m = metrics_fn(make_trace(left, right, rate))
    kl, kr = counted(left), counted(right)
    assert bool(m.valid)
    np.testing.assert_array_equal(m.n_cycles, [len(kl), len(kr)])
    # Sub-sample event interpolation makes timing exact up to float32 rounding, even at 200 Hz.
    np.testing.assert_allclose(m.toe_off_pct, [60.0, 55.0], atol=1e-3)
    np.testing.assert_allclose(m.stance_time, [0.60 * period, 0.55 * period], atol=1e-5)
    np.testing.assert_allclose(m.cycle_time, [period, period], atol=1e-5)
    # Above 0.1 BW: stance minus the 10 ms ramp at each end.
    np.testing.assert_allclose(m.stance_ratio, [0.60 - 0.02 / period, 0.55 - 0.02 / period], atol=1e-5)
    # (0.60 - 0.55) / 0.575, whatever the period.
    np.testing.assert_allclose(m.stance_asym, 0.05 / 0.575, atol=1e-5)
    # Angle errors come from linear interpolation of the sampled cosines (~4e-4 relative at 200 Hz).
    np.testing.assert_allclose(m.rom, np.stack([2 * AMP_L, 2 * AMP_R]), rtol=1e-3)
    np.testing.assert_allclose(m.rom_si, (AMP_L - AMP_R) / (0.5 * (AMP_L + AMP_R)), atol=1e-3)
    np.testing.assert_allclose(m.corr, [r_shift(b) for b in BETA_R], atol=1e-4)
    for i, (leg, k) in enumerate([(left, kl), (right, kr)]):
        np.testing.assert_allclose(m.peak_force_mean[i], leg.peaks[k].mean(), atol=0.5)
        np.testing.assert_allclose(m.peak_force_std[i], leg.peaks[k].std(), atol=0.5)


def test_curves_match_planted_profiles():
    left, right = walk()
    trace = make_trace(left, right, 200)
    c = analyze(trace)[1]
    psi = np.linspace(0.0, 1.0, 101)
    for i, (leg, frac) in enumerate([(left, 0.60), (right, 0.55)]):
        phase = np.where(psi <= frac, psi / frac, (psi - frac) / (1 - frac))
        expected = leg.offset[:, None] + leg.amp[:, None] * np.cos(2 * np.pi * phase + leg.beta[:, None])
        np.testing.assert_allclose(c.cycle_angles_mean[i], expected, atol=2e-3)
        assert np.max(c.cycle_angles_std[i]) < 1e-3
        stance = leg.offset[:, None] + leg.amp[:, None] * np.cos(2 * np.pi * psi + leg.beta[:, None])
        np.testing.assert_allclose(c.stance_angles_mean[i], stance, atol=2e-3)
        # Stance force: 0.05 BW = 35 N at both events, the planted peak at mid-stance (index 50).
        k = counted(leg)
        np.testing.assert_allclose(c.stance_force_mean[i, [0, 100]], 0.05 * BW, atol=1e-2)
        np.testing.assert_allclose(c.stance_force_mean[i, 50], leg.peaks[k].mean(), atol=0.5)
        np.testing.assert_allclose(c.stance_force_std[i, 50], leg.peaks[k].std(), atol=0.5)
    np.testing.assert_allclose(c.toe_off_pct, [60.0, 55.0], atol=1e-2)


def test_cycle_average_of_exo_torque():
    left, right = walk()
    trace = make_trace(left, right, 200)
    t = np.arange(trace.contact.shape[0]) / 200.0
    # Torque -g_k sin(2 pi psi) over the right cycle, gains alternating 8 / 12 N m.
    k = np.clip(np.searchsorted(right.hs, t, side="right") - 1, 0, len(right.stance) - 1)
    psi = (t - right.hs[k]) / (right.hs[k + 1] - right.hs[k])
    gains = np.where(np.arange(len(right.stance)) % 2 == 0, 8.0, 12.0)
    torque = -gains[k] * np.sin(2 * np.pi * psi)
    # Two columns (torque and twice it) also cover signals with trailing axes.
    out = cycle_avg_fn(trace, jnp.stack([torque, 2 * torque], 1))
    g = gains[counted(right)]
    assert int(out.n) == len(g) and out.mean.shape == (101, 2)
    np.testing.assert_allclose(out.mean[25], [-g.mean(), -2 * g.mean()], atol=2e-2)  # psi = 0.25: sin = 1
    np.testing.assert_allclose(out.std[25], [g.std(), 2 * g.std()], atol=2e-2)
    np.testing.assert_allclose(out.mean[np.array([0, 50, 100])], 0.0, atol=2e-2)


def test_swapping_legs_flips_signs():
    left, right = walk()
    trace = make_trace(left, right, 200)
    swapped = trace.replace(contact=trace.contact[:, ::-1], angles=trace.angles[:, ::-1])
    a, b = metrics_fn(trace), metrics_fn(swapped)
    np.testing.assert_allclose(b.stance_asym, -a.stance_asym, atol=1e-6)
    np.testing.assert_allclose(b.rom_si, -a.rom_si, atol=1e-6)
    np.testing.assert_allclose(b.corr, a.corr, atol=1e-6)
    np.testing.assert_allclose(b.toe_off_pct, a.toe_off_pct[::-1], atol=1e-5)
    np.testing.assert_allclose(b.peak_force_mean, a.peak_force_mean[::-1], atol=1e-3)


@pytest.mark.parametrize("gap,extra", [(0.29, 0), (0.31, 1)])
def test_300ms_rule(gap, extra):
    # A 50 ms tap (0 -> 0.15 BW -> 0, crossing 0.05 BW up at `tap` and down 40 ms later) `gap` before the
    # real heel strike of planted cycle 5 (5.75 s): at 290 ms the real contact is a re-contact and ignored,
    # at 310 ms it counts and splits off one short extra cycle.
    left, right = walk()
    trace = make_trace(left, right, 200)
    h = left.hs[1 + 5]
    tap = h - gap
    t = np.arange(trace.contact.shape[0]) / 200.0
    tap_force = BW * np.interp(t, [tap - 0.01, tap + 0.02, tap + 0.05], [0.0, 0.15, 0.0])
    trace = trace.replace(contact=trace.contact.at[:, 0].add(jnp.asarray(tap_force, jnp.float32)))
    ev = analyze(trace)[2]
    hs = np.asarray(ev.heel_strike[0][np.asarray(ev.cycle_mask[0])])
    n_base = len(counted(left))
    assert int(ev.n_cycles[0]) == n_base + extra
    assert np.min(np.abs(hs - tap)) < 1e-4
    if extra:
        assert np.min(np.abs(hs - h)) < 1e-4
    else:
        assert np.min(np.abs(hs - h)) > 0.2
        # The tap and the stance merge: the cycle from the tap ends stance at the planted toe-off.
        i = int(np.argmin(np.abs(hs - tap)))
        np.testing.assert_allclose(ev.toe_off[0][i], h + left.stance[5], atol=1e-4)


def test_contact_drop_out_within_stance_is_not_a_step():
    # Every right stance (605 ms) loses contact for 30 ms from 330 ms after its heel strike, as simulated
    # stance does when the foot unloads: the re-contact passes the 300 ms rule, the swing rule catches it.
    left, right = walk()
    clean = make_trace(left, right, 200)
    t = np.arange(clean.contact.shape[0]) / 200.0
    keep = np.ones_like(t)
    for h in right.hs[:-1]:
        keep *= np.clip((np.abs(t - (h + 0.345)) - 0.015) / 0.005, 0.0, 1.0)
    dropped = clean.replace(contact=clean.contact.at[:, 1].multiply(jnp.asarray(keep, jnp.float32)))
    kr = counted(right)
    m_clean, m = metrics_fn(clean), metrics_fn(dropped)
    np.testing.assert_array_equal(m.n_cycles, m_clean.n_cycles)
    assert int(m.n_cycles[1]) == len(kr)
    np.testing.assert_allclose(m.cycle_time[1], 1.1, atol=1e-5)
    np.testing.assert_allclose(m.toe_off_pct, [60.0, 55.0], atol=1e-3)
    for field in ("rom", "rom_si", "corr", "peak_force_mean", "stance_time"):
        np.testing.assert_allclose(getattr(m, field), getattr(m_clean, field), atol=1e-4, err_msg=field)
    # The paper's rule alone splits each right cycle at the re-contact.
    paper = dataclasses.replace(CFG, min_swing_time=0.0)
    m_paper = metrics_fn(dropped, config=paper)
    assert int(m_paper.n_cycles[1]) >= 2 * len(kr) - 1
    assert m_paper.cycle_time[1] < 0.6
    # Without drop-outs the two rules agree: no swing is shorter than 0.1 s.
    m_clean_paper = metrics_fn(clean, config=paper)
    np.testing.assert_array_equal(m_clean_paper.n_cycles, m_clean.n_cycles)
    np.testing.assert_allclose(m_clean_paper.toe_off_pct, m_clean.toe_off_pct, atol=1e-6)


def test_steady_state_start_excludes_early_cycles():
    left, right = walk()
    # Transient first cycles (heel strike before 2.5 s): 70 % stance and 2000 N peaks. With the start at
    # 2.0 s the left cycle at 2.45 s still counts; at 2.5 s none does (right heel strikes: 1.9, 3.0 s).
    for leg in (left, right):
        early = leg.hs[:-1] < 2.5
        leg.stance = np.where(early, 0.70 * 1.1, leg.stance)
        leg.peaks = np.where(early, 2000.0, leg.peaks)
    trace = make_trace(left, right, 200)
    late = metrics_fn(trace, config=dataclasses.replace(CFG, steady_state_start=2.5))
    kl = counted(left, start=2.5)
    np.testing.assert_array_equal(late.n_cycles, [len(kl), len(counted(right, start=2.5))])
    np.testing.assert_allclose(late.toe_off_pct, [60.0, 55.0], atol=1e-2)
    np.testing.assert_allclose(late.peak_force_mean[0], left.peaks[kl].mean(), atol=0.5)
    early = metrics_fn(trace, config=CFG)
    k_all = counted(left, start=2.0)
    assert int(early.n_cycles[0]) == len(k_all) == len(kl) + 1
    # One 70 % cycle among the 60 % ones.
    np.testing.assert_allclose(early.toe_off_pct[0], 100 * (left.stance[k_all] / 1.1).mean(), atol=1e-2)
    np.testing.assert_allclose(early.toe_off_pct[1], 55.0, atol=1e-2)


def test_vmap_equals_loop():
    traces = [make_trace(*walk(1.1), 200), make_trace(*walk(1.0, 0.62, 0.52), 200)]
    flat = traces[0].replace(contact=jnp.zeros_like(traces[0].contact))
    traces.append(flat)
    batch = jax.tree_util.tree_map(lambda *x: jnp.stack(x), *traces)
    out = jax.device_get(jax.jit(jax.vmap(lambda tr: gm.analyze_gait(tr, CFG)))(batch))
    out = (out.metrics, out.curves, out.events)
    np.testing.assert_array_equal(out[0].valid, [True, True, False])
    for i, tr in enumerate(traces):
        jax.tree_util.tree_map(
            lambda v, s, i=i: np.testing.assert_allclose(v[i], s, rtol=1e-5, atol=1e-5, equal_nan=True),
            out,
            analyze(tr),
        )


def _walk_trace():
    return make_trace(*walk(), 200)


def _one_step():
    # One stance per leg: no complete cycle.
    t = np.arange(2400) / 200.0
    contact = np.stack([pulse(t, 3.0, 0.6, 1.8), pulse(t, 3.5, 0.6, 1.8)], 1) * BW
    return gm.GaitTrace.create(contact, np.zeros((2400, 2, 3)), 0.005, BW)


DEGENERATE = {
    "no_steps": lambda: _walk_trace().replace(contact=jnp.zeros((2400, 2))),
    "standing": lambda: _walk_trace().replace(contact=jnp.full((2400, 2), 0.5 * BW, jnp.float32)),
    "constant": lambda: gm.GaitTrace.create(np.full((2400, 2), 350.0), np.full((2400, 2, 3), 0.1), 0.005, BW),
    "one_step": _one_step,
    "nan_contact": lambda: _walk_trace().replace(contact=_walk_trace().contact.at[1000, 1].set(jnp.nan)),
    "nan_angle": lambda: _walk_trace().replace(angles=_walk_trace().angles.at[5, 0, 2].set(jnp.nan)),
    "nan_dt": lambda: _walk_trace().replace(dt=jnp.float32(jnp.nan)),
    "zero_body_weight": lambda: _walk_trace().replace(body_weight=jnp.float32(0.0)),
}


@pytest.mark.parametrize("name", list(DEGENERATE))
def test_degenerate_inputs_give_invalid_nan(name):
    trace = DEGENERATE[name]()
    m, c, ev = analyze(trace)
    avg = cycle_avg_fn(trace, trace.contact)
    assert not bool(m.valid)
    assert not np.any(ev.cycle_mask)
    for tree in (m, c, avg):
        for leaf in jax.tree_util.tree_leaves(tree):
            if np.issubdtype(leaf.dtype, np.floating):
                assert np.all(np.isnan(leaf)), name
    if name.startswith(("nan", "zero")):
        np.testing.assert_array_equal(m.n_cycles, [0, 0])


def test_constant_angles_with_valid_gait():
    # Documented choice: events are fine, so valid; ROM 0 and undefined SI / r are NaN.
    trace = _walk_trace()
    trace = trace.replace(angles=jnp.full_like(trace.angles, 0.3))
    m = metrics_fn(trace)
    assert bool(m.valid)
    np.testing.assert_array_equal(m.rom, np.zeros((2, 3)))
    assert np.all(np.isnan(m.rom_si)) and np.all(np.isnan(m.corr))
    np.testing.assert_allclose(m.toe_off_pct, [60.0, 55.0], atol=1e-2)


def test_config_validation():
    with pytest.raises(ValueError, match="stance_threshold"):
        gm.MetricsConfig(event_threshold=0.2, stance_threshold=0.1)
    with pytest.raises(ValueError, match="max_events"):
        gm.MetricsConfig(max_cycles=64, max_events=10)
    for bad in (-0.1, float("nan")):
        with pytest.raises(ValueError, match="min_swing_time must be a finite number of seconds >= 0, got"):
            gm.MetricsConfig(min_swing_time=bad)
    with pytest.raises(ValueError, match="min_step_interval"):
        gm.MetricsConfig(min_step_interval=float("inf"))

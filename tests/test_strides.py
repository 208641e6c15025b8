"""Tests of mjx_gait.strides: heel-strike events, stride selection, time normalization."""

import numpy as np
import pytest

from mjx_gait import strides as S


def test_ankle_forward_is_two_segment_leg():
    # Hip flexed 30 deg, knee flexed 30 deg (model: -30): thigh 30 deg forward, shank vertical.
    x = S.ankle_forward(np.radians([30.0, 0.0]), np.radians([-30.0, 0.0]))
    np.testing.assert_allclose(x, [S.THIGH_LENGTH * 0.5, 0.0], atol=1e-12)


@pytest.mark.parametrize("noise", [0.0, 0.02])
def test_heel_strikes_at_maxima(noise):
    # cos(2 pi t / 1.1) peaks at t = 0, 1.1, ..., 4.4 in 0..5.3 s; the peak at the first row is not counted
    # (the maximum may be before the file). Noise of 1 % of the swing (as 0.5 deg on a hip swinging 50 deg)
    # at 60 Hz: the parabola through the 7 samples within 50 ms fixes the slope at the peak to
    # 0.02 / sqrt(sum tau^2 = 0.0078 s^2) = 0.23 /s, the vertex to 0.23 / omega^2 = 7 ms
    # (omega = 2 pi / 1.1 s); 30 ms is 4 of those.
    t = np.arange(0.0, 5.3, 1 / 60)
    x = np.cos(2 * np.pi * t / 1.1) + noise * np.random.default_rng(1).standard_normal(len(t))
    events = S.heel_strikes(t, x)
    np.testing.assert_allclose(events, [1.1, 2.2, 3.3, 4.4], atol=1e-3 if noise == 0 else 0.03)


def test_heel_strike_inside_a_boundary_excursion():
    # The file starts 0.1 s before a peak: rising 1 - cos(2 pi 0.1 / 1.1) = 16 % of the swing; counted.
    t = np.arange(-0.1, 2.0, 1 / 100)
    np.testing.assert_allclose(S.heel_strikes(t, np.cos(2 * np.pi * t / 1.1)), [0.0, 1.1], atol=1e-3)


def test_count_cycles_of_closed_signal():
    t = np.arange(301) / 100  # three cycles of 1 s, last row = first
    assert S.count_cycles(np.sin(2 * np.pi * t)) == 3
    assert S.count_cycles(np.sin(2 * np.pi * t / 3)) == 1


def test_select_strides_leaves_out_odd_duration():
    # Durations 1, 1.05, 1.55, 1: median 1.025; 1.55 is 51 % longer, the others within 3 %.
    st = S.select_strides([0.0, 1.0, 2.05, 3.6, 4.6])
    np.testing.assert_allclose(st.durations, [1.0, 1.05, 1.55, 1.0])
    np.testing.assert_array_equal(st.used, [True, True, False, True])
    assert st.period == pytest.approx((1.0 + 1.05 + 1.0) / 3)


def test_time_normalize_exact_for_cubics():
    t = np.arange(0.0, 3.0, 0.05)
    values = np.stack([t, t**3], axis=1)
    curves = S.time_normalize(t, values, [0.3, 1.4], [1.4, 2.6], num_phases=4)
    start, end = np.asarray([0.3, 1.4]), np.asarray([1.4, 2.6])
    expect_t = start[:, None] + np.arange(5) / 4 * (end - start)[:, None]
    np.testing.assert_allclose(curves[..., 0], expect_t, atol=1e-12)
    np.testing.assert_allclose(curves[..., 1], expect_t**3, atol=1e-9)

"""Tests of mjx_gait.figures and mjx_gait.paper: pooling arithmetic, Table 1 values, figure files."""

import csv

import numpy as np
import pytest

from mjx_gait import figures, metrics, paper
from mjx_gait.paper import Condition

P = 101
PNG_MAGIC = b"\x89PNG\r\n\x1a\n"


def fake_result(condition, toe_off=(60.0, 53.0), rom_si=(-0.07, 0.227, -0.258), exo=False):
    """A hand-made ConditionResult: cosine angle curves, half-sine stance forces, optional exo torque."""
    x = np.linspace(0.0, 1.0, P)
    amp = np.array([0.3, 0.5, 0.2])[:, None]
    angles = np.stack([amp * np.cos(2 * np.pi * x), 0.9 * amp * np.cos(2 * np.pi * x + 0.2)])
    force = np.stack([1700.0 * np.sin(np.pi * x), 1050.0 * np.sin(np.pi * x)])
    metric = {name: np.zeros(shape) for name, shape in [("rom", (2, 3)), ("stance_asym", ())]}
    metric |= {
        "toe_off_pct": np.array(toe_off),
        "rom_si": np.array(rom_si),
        "corr": np.array([0.99, 0.91, 0.95]),
        "stance_asym": np.array(0.12),
    }
    return figures.ConditionResult(
        condition=condition,
        n_envs=4,
        n_valid=3,
        metrics=metric,
        metrics_sd={k: np.full_like(v, 0.01) for k, v in metric.items()},
        peak_force_mean=np.array([1700.0, 1050.0]),
        peak_force_sd=np.array([120.0, 90.0]),
        n_cycles=np.array([30.0, 30.0]),
        cycle_angles_mean=angles,
        cycle_angles_sd=np.full_like(angles, 0.02),
        stance_force_mean=force,
        stance_force_sd=np.full_like(force, 50.0),
        exo_torque_mean=-10.0 * np.sin(2 * np.pi * x) if exo else None,
        exo_torque_sd=np.full(P, 2.0) if exo else None,
        speed=0.98,
        speed_sd=0.02,
    )


def test_conditions_and_paper_constants():
    c = Condition(0.5, exo=True)
    assert c.label == "alpha=0.50+exo" and Condition.parse(c.label) == c
    assert Condition(np.float32(0.75)) == Condition(0.75)
    assert c.paper_label == "50% strength + Exo (alpha=0.5)" and c.short_label == "50%+Exo"
    assert paper.JOINTS == metrics.JOINTS and paper.LEGS == metrics.LEGS
    assert set(paper.TABLE1) == set(paper.CONDITIONS) and len(paper.CONDITIONS) == 5
    # Spot checks against the printed Table 1 (hip, knee, ankle order).
    assert paper.TABLE1[Condition(0.25)].si_pct == (7.1, 29.6, -47.1)
    assert paper.TABLE1[c].peak_force_sd == (117.0, 132.8)
    assert [paper.WALKING_SPEED[Condition(a)] for a in (1.0, 0.75, 0.5, 0.25)] == [1.07, 1.05, 0.99, 0.85]
    with pytest.raises(ValueError):
        Condition.parse("alpha=half")


def test_pool_mean_std_hand_example():
    # Groups {990, 1010} and {1090, 1110}: means 1000 / 1100, SD 10, n 2 each. All four values: mean 1050,
    # E[x^2] - mean^2 = (100 + 1000^2 + 100 + 1100^2) / 2 - 1050^2 = 100 + 2500 = 2600.
    mean, sd = figures.pool_mean_std([1000.0, 1100.0, np.nan], [10.0, 10.0, np.nan], [2, 2, 0])
    np.testing.assert_allclose([mean, sd], [1050.0, np.sqrt(2600.0)])
    # Unequal weights: 3 x 1.0 and 1 x 5.0 (SD 0): mean 2, SD sqrt((3 + 25) / 4 - 4) = sqrt(3).
    mean, sd = figures.pool_mean_std([[1.0], [5.0]], [[0.0], [0.0]], [3, 1])
    np.testing.assert_allclose([mean[0], sd[0]], [2.0, np.sqrt(3.0)])
    mean, sd = figures.pool_mean_std([np.nan], [np.nan], [0])
    assert np.isnan(mean) and np.isnan(sd)


def _batched_metrics():
    """Three envs; the third is invalid (NaN) and must be ignored."""
    nan2 = [np.nan, np.nan]
    return metrics.GaitMetrics(
        toe_off_pct=np.array([[60.0, 54.0], [62.0, 52.0], nan2]),
        stance_time=np.array([[0.66, 0.6], [0.68, 0.58], nan2]),
        cycle_time=np.array([[1.1, 1.1], [1.1, 1.1], nan2]),
        stance_ratio=np.array([[0.58, 0.52], [0.6, 0.5], nan2]),
        stance_asym=np.array([0.1, 0.16, np.nan]),
        rom=np.ones((3, 2, 3)),
        rom_si=np.array([[0.1, -0.2, -0.3], [0.3, 0.0, -0.1], [np.nan] * 3]),
        corr=np.array([[0.9, 0.8, np.nan], [0.7, 0.6, 0.5], [np.nan] * 3]),
        peak_force_mean=np.array([[1000.0, 900.0], [1100.0, 900.0], nan2]),
        peak_force_std=np.array([[10.0, 5.0], [10.0, 5.0], nan2]),
        n_cycles=np.array([[2, 3], [2, 1], [0, 0]]),
        valid=np.array([True, True, False]),
    )


def _batched_curves(n_cycles):
    ones = np.ones((3, 2, 3, P))
    return metrics.GaitCurves(
        cycle_angles_mean=ones * np.array([1.0, 3.0, np.nan])[:, None, None, None],
        cycle_angles_std=ones * 0.0,
        stance_angles_mean=ones,
        stance_angles_std=ones * 0.0,
        stance_force_mean=np.ones((3, 2, P)),
        stance_force_std=np.zeros((3, 2, P)),
        toe_off_pct=np.zeros((3, 2)),
        n_cycles=n_cycles,
    )


def test_summarize_condition_by_hand():
    m = _batched_metrics()
    exo = metrics.MeanStd(
        mean=np.array([np.full(P, -4.0), np.full(P, -8.0), np.full(P, np.nan)]),
        std=np.zeros((3, P)),
        n=np.array([3, 1, 0]),
    )
    res = figures.summarize_condition(
        Condition(0.5, True), m, _batched_curves(m.n_cycles), exo, speed=[1.0, 0.9, 0.1]
    )
    assert (res.n_envs, res.n_valid) == (3, 2)
    np.testing.assert_allclose(res.metrics["toe_off_pct"], [61.0, 53.0])
    np.testing.assert_allclose(res.metrics_sd["toe_off_pct"], [1.0, 1.0])  # population SD of {60, 62}
    np.testing.assert_allclose(res.metrics["rom_si"], [0.2, -0.1, -0.2])
    np.testing.assert_allclose(res.metrics["corr"], [0.8, 0.7, 0.5])  # NaN r of a valid env skipped
    # Left: the 1000 / 1100 example of test_pool_mean_std_hand_example; right: all 900, SD 5.
    np.testing.assert_allclose(res.peak_force_mean, [1050.0, 900.0])
    np.testing.assert_allclose(res.peak_force_sd, [np.sqrt(2600.0), 5.0])
    np.testing.assert_allclose(res.n_cycles, [4.0, 4.0])
    # Left curve: 2 cycles at 1 and 2 at 3 -> mean 2, SD 1; right: 3 at 1, 1 at 3 -> 1.5, SD sqrt(3)/2.
    np.testing.assert_allclose(res.cycle_angles_mean[:, 0, 0], [2.0, 1.5])
    np.testing.assert_allclose(res.cycle_angles_sd[:, 0, 0], [1.0, np.sqrt(3.0) / 2])
    # Exo: 3 cycles at -4, 1 at -8 -> -5, SD sqrt((3 * 16 + 64) / 4 - 25) = sqrt(3).
    np.testing.assert_allclose(res.exo_torque_mean[[0, -1]], -5.0)
    np.testing.assert_allclose(res.exo_torque_sd[0], np.sqrt(3.0))
    np.testing.assert_allclose([res.speed, res.speed_sd], [0.95, 0.05])


def test_summarize_single_trace():
    m = _batched_metrics()
    one = metrics.GaitMetrics(**{k: np.asarray(getattr(m, k))[0] for k in m.__dataclass_fields__})
    c = _batched_curves(m.n_cycles)
    one_c = metrics.GaitCurves(**{k: np.asarray(getattr(c, k))[0] for k in c.__dataclass_fields__})
    res = figures.summarize_condition(Condition(1.0), one, one_c)
    assert (res.n_envs, res.n_valid) == (1, 1)
    np.testing.assert_allclose(res.metrics["toe_off_pct"], [60.0, 54.0])
    np.testing.assert_allclose(res.peak_force_sd, [10.0, 5.0])
    assert res.exo_torque_mean is None and res.speed is None


def test_table1_files_match_inputs(tmp_path):
    results = {
        Condition(0.5): fake_result(Condition(0.5)),
        Condition(0.5, True): fake_result(Condition(0.5, True), toe_off=(60.0, 54.0), exo=True),
        Condition(0.4): fake_result(Condition(0.4)),  # not in the paper: its paper cells stay empty
    }
    md, csv_path = figures.write_table1(results, tmp_path)
    assert md.stat().st_size > 0 and csv_path.stat().st_size > 0
    with csv_path.open(newline="") as f:
        rows = {(r["condition"], r["quantity"]): r for r in csv.DictReader(f)}
    r = rows[("alpha=0.50", "ankle_si")]
    np.testing.assert_allclose(
        [float(r["ours"]), float(r["ours_sd"]), float(r["paper"])], [-25.8, 1.0, -25.8]
    )
    r = rows[("alpha=0.50", "peak_force_right")]
    np.testing.assert_allclose(
        [float(r[k]) for k in ("ours", "ours_sd", "paper", "paper_sd")], [1050, 90, 1053.3, 90.5]
    )
    r = rows[("alpha=0.50+exo", "toe_off_right")]
    np.testing.assert_allclose([float(r["ours"]), float(r["paper"])], [54.0, 54.0])
    r = rows[("alpha=0.50+exo", "hip_r")]
    np.testing.assert_allclose([float(r["ours"]), float(r["paper"])], [0.99, 0.977])
    np.testing.assert_allclose(float(rows[("alpha=0.50", "stance_asym")]["ours"]), 12.0)
    assert rows[("alpha=0.50", "speed")]["paper"] == "0.99"
    assert rows[("alpha=0.40", "knee_si")]["paper"] == "" and ("alpha=0.40", "speed") in rows
    assert r["n_valid"] == "3" and r["n_envs"] == "4"
    text = md.read_text()
    assert "1700.0±120.0 / 1050.0±90.0" in text  # ours
    assert "1681.6±130.5 / 1053.3±90.5" in text  # paper, alpha = 0.5
    assert "-25.8, 0.950" in text and "60 / 54" in text
    assert "50% strength + Exo (alpha=0.5)" in text


def test_results_json_roundtrip(tmp_path):
    res = [fake_result(Condition(0.5)), fake_result(Condition(0.5, True), exo=True)]
    back = figures.load_results(figures.save_results(res, tmp_path / "results.json"))
    assert [b.condition for b in back] == [r.condition for r in res]
    np.testing.assert_allclose(back[1].exo_torque_mean, res[1].exo_torque_mean)
    np.testing.assert_allclose(back[0].metrics["rom_si"], res[0].metrics["rom_si"])
    assert back[0].exo_torque_mean is None and back[0].speed == 0.98


def _is_png(path):
    return path.stat().st_size > 1000 and path.read_bytes()[:8] == PNG_MAGIC


def test_figures_write_pngs(tmp_path):
    sweep = [fake_result(Condition(a), rom_si=(0.0, 0.1, -0.5 * (1 - a))) for a in (1.0, 0.75, 0.5, 0.25)]
    with_exo = fake_result(Condition(0.5, True), exo=True)
    outputs = {
        "fig2.png": lambda p: figures.plot_joint_angles(sweep, p),
        "fig3.png": lambda p: figures.plot_stance_force(sweep, p),
        "fig4.png": lambda p: figures.plot_exo_comparison(sweep[2], with_exo, p),
        "fig5.png": lambda p: figures.plot_exo_torque(with_exo, p),
        "sweep.png": lambda p: figures.plot_alpha_sweep([*sweep, with_exo], p),
    }
    for name, plot in outputs.items():
        fig = plot(tmp_path / name)
        assert _is_png(tmp_path / name), name
        assert fig.axes, name
    assert len(figures.plot_joint_angles(sweep).axes) == 12  # 4 alphas x (hip, knee, ankle)
    with pytest.raises(ValueError, match="no exo torque"):
        figures.plot_exo_torque(sweep[0])


def test_learning_curves_from_rows_and_csv(tmp_path):
    rows = [{"env_steps": 1000 * i, "reward": 0.1 * i, "episode_length": 10 * i} for i in range(5)]
    path = tmp_path / "log.csv"
    with path.open("w", newline="") as f:
        writer = csv.DictWriter(f, fieldnames=list(rows[0]))
        writer.writeheader()
        writer.writerows(rows)
    fig = figures.plot_learning_curves({"rows": rows, "csv": path}, tmp_path / "learning.png")
    assert _is_png(tmp_path / "learning.png")
    line = fig.axes[0].lines[1]  # the CSV run, reward panel
    np.testing.assert_allclose(line.get_ydata(), [0.0, 0.1, 0.2, 0.3, 0.4])
    np.testing.assert_allclose(line.get_xdata(), [0, 1000, 2000, 3000, 4000])

"""Tests of mjx_gait.results: the pooling formula (numpy and jax), condition summaries, Table 1, JSON."""

import csv
import dataclasses

import jax
import jax.numpy as jnp
import numpy as np

from mjx_gait import metrics, results
from mjx_gait.paper import Condition

P = 101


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
    return results.ConditionResult(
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


def test_pool_mean_std_hand_example():
    # Groups {990, 1010} and {1090, 1110}: means 1000 / 1100, SD 10, n 2 each. All four values: mean 1050,
    # E[x^2] - mean^2 = (100 + 1000^2 + 100 + 1100^2) / 2 - 1050^2 = 100 + 2500 = 2600.
    mean, sd = results.pool_mean_std([1000.0, 1100.0, np.nan], [10.0, 10.0, np.nan], [2, 2, 0])
    np.testing.assert_allclose([mean, sd], [1050.0, np.sqrt(2600.0)])
    # Unequal weights: 3 x 1.0 and 1 x 5.0 (SD 0): mean 2, SD sqrt((3 + 25) / 4 - 4) = sqrt(3).
    mean, sd = results.pool_mean_std([[1.0], [5.0]], [[0.0], [0.0]], [3, 1])
    np.testing.assert_allclose([mean[0], sd[0]], [2.0, np.sqrt(3.0)])
    mean, sd = results.pool_mean_std([np.nan], [np.nan], [0])
    assert np.isnan(mean) and np.isnan(sd)


def test_pool_mean_std_jitted_float32_matches_float64():
    # Inside the jitted evaluation the same formula runs on float32 jax arrays: forces ~1e3 N with SD ~1 N
    # would lose the SD to cancellation in E[x^2] - E[x]^2; the two-pass form keeps it.
    rng = np.random.default_rng(0)
    mean = 1000.0 + rng.normal(size=(4, 2, 5))
    std = rng.uniform(0.5, 1.0, size=(4, 2, 5))
    n = np.array([[3, 0], [5, 2], [0, 0], [1, 4]])
    pool = jax.jit(lambda m, s, k: results.pool_mean_std(m, s, k, xp=jnp))
    got = pool(jnp.asarray(mean, jnp.float32), jnp.asarray(std, jnp.float32), jnp.asarray(n))
    want = results.pool_mean_std(mean, std, n)
    assert got[0].dtype == jnp.float32
    np.testing.assert_allclose(got[0], want[0], rtol=1e-6)
    np.testing.assert_allclose(got[1], want[1], rtol=1e-3)
    # Pooling a group with itself changes nothing; a group with no cycles pools to NaN.
    m, s = results.pool_mean_std(mean[:1].repeat(2, 0), std[:1].repeat(2, 0), n[:1].repeat(2, 0))
    np.testing.assert_allclose(m[0], mean[0, 0])
    np.testing.assert_allclose(s[0], std[0, 0])
    assert np.isnan(m[1]).all() and np.isnan(s[1]).all()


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
    res = results.summarize_condition(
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
    res = results.summarize_condition(Condition(1.0), one, one_c)
    assert (res.n_envs, res.n_valid) == (1, 1)
    np.testing.assert_allclose(res.metrics["toe_off_pct"], [60.0, 54.0])
    np.testing.assert_allclose(res.peak_force_sd, [10.0, 5.0])
    assert res.exo_torque_mean is None and res.speed is None


def test_table1_files_match_inputs(tmp_path):
    by_condition = {
        Condition(0.5): fake_result(Condition(0.5)),
        Condition(0.5, True): fake_result(Condition(0.5, True), toe_off=(60.0, 54.0), exo=True),
        Condition(0.4): fake_result(Condition(0.4)),  # not in the paper: its paper cells stay empty
    }
    md, csv_path = results.write_table1(by_condition, tmp_path)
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
    back = results.load_results(results.save_results(res, tmp_path / "results.json"))
    assert [b.condition for b in back] == [r.condition for r in res]
    np.testing.assert_allclose(back[1].exo_torque_mean, res[1].exo_torque_mean)
    np.testing.assert_allclose(back[0].metrics["rom_si"], res[0].metrics["rom_si"])
    assert back[0].exo_torque_mean is None and back[0].speed == 0.98


def test_seed_table_by_hand(tmp_path):
    # Three seeds at alpha 0.5 with ankle SI -20, -25, -33 %: mean -26, SD over seeds
    # sqrt(((6)^2 + 1^2 + 7^2) / 2) = sqrt(43) = 6.557; t(0.975, 2 dof) = 4.3027 -> half-width
    # 4.3027 * 6.557 / sqrt(3) = 16.29. One seed that fell (speed NaN) is left out of the speed only.
    seeds = [fake_result(Condition(0.5), rom_si=(0.0, 0.0, si)) for si in (-0.20, -0.25, -0.33)]
    fell = dataclasses.replace(seeds[2], speed=float("nan"))
    by_seed = {Condition(0.5): [seeds[0], seeds[1], fell], Condition(1.0): [fake_result(Condition(1.0))]}
    rows = {(r["condition"], r["quantity"]): r for r in results.seed_rows(by_seed)}
    ankle = rows[("alpha=0.50", "ankle_si")]
    assert (ankle["n"], ankle["n_seeds"]) == (3, 3)
    np.testing.assert_allclose([ankle["mean"], ankle["sd_over_seeds"]], [-26.0, np.sqrt(43.0)], rtol=1e-12)
    np.testing.assert_allclose(ankle["ci_half_width"], 4.302652729911275 * np.sqrt(43.0 / 3.0), rtol=1e-9)
    assert ankle["paper"] == -25.8
    speed = rows[("alpha=0.50", "speed")]
    assert (speed["n"], speed["n_seeds"], speed["mean"]) == (2, 3, 0.98) and speed["ci_half_width"] == 0.0
    one = rows[("alpha=1.00", "ankle_si")]
    assert one["n"] == 1 and one["ci_half_width"] is None and one["sd_over_seeds"] is None
    md, csv_path = results.write_seed_table(by_seed, tmp_path)
    text = md.read_text()
    assert "| alpha=0.50 | ankle_si [%] | -26.0±16.3 | 3/3 | -25.8 |" in text
    assert "| alpha=0.50 | speed [m/s] | 0.98±0.00 | 2/3 | 0.99 |" in text
    with csv_path.open(newline="") as f:
        assert len(list(csv.DictReader(f))) == len(rows)


def test_the_papers_table_holds_its_own_directions_and_a_reversal_is_named(tmp_path):
    # From the paper's Table 1: |ankle SI| 6.4 < 12.9 < 25.8 < 47.1 %, ankle r 0.974 > 0.961 > 0.948 > 0.889,
    # speed 1.07 > 1.05 > 0.99 > 0.85 m/s, left share 1319.1 / 2741.5 = 0.481 < 0.601 < 0.615 < 0.628; with
    # the exo at 0.5: |SI| 18.5 < 25.8 and r 0.966 > 0.948.
    paper = results.paper_direction_values()
    checks = results.check_directions(paper)
    assert [d["holds"] for d in checks] == [True] * 6
    np.testing.assert_allclose(paper[Condition(1.0)]["left_force_share"], 1319.1 / (1319.1 + 1422.4))
    assert checks[0]["values"][0] == ("alpha=1.00", 6.4) and checks[0]["values"][-1] == ("alpha=0.25", 47.1)
    # Ours, hand-made: the ankle r rises from 0.75 to 0.5 (one reversal fails the claim), no exo run, and a
    # NaN speed (a condition that fell) leaves the speed unjudged.
    ours = {c: dict(v) for c, v in paper.items() if not c.exo}
    ours[Condition(0.5)]["ankle_r"] = 0.97
    ours[Condition(0.25)]["speed"] = float("nan")
    checks = {d["claim"]: d["holds"] for d in results.check_directions(ours)}
    assert checks["ankle r falls with weakness"] is False
    assert checks["walking speed falls with weakness"] is None
    assert checks["|ankle ROM SI| grows with weakness"] is True
    assert checks["the exo at alpha 0.5 lowers |ankle ROM SI|"] is None
    text = results.write_directions(ours, tmp_path).read_text()
    assert "| ankle r falls with weakness | does not hold | alpha=1.00 0.974, alpha=0.75 0.961, " in text
    assert "| the exo at alpha 0.5 raises ankle r | not measured | alpha=0.50 0.97 | holds |" in text
    # From a result: |SI| in %, the left share of the summed peak forces.
    values = results.direction_values(fake_result(Condition(0.5)))
    np.testing.assert_allclose(
        [values["abs_ankle_si"], values["ankle_r"], values["speed"], values["left_force_share"]],
        [25.8, 0.95, 0.98, 1700.0 / 2750.0],
    )

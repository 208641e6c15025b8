"""Tests of mjx_gait.evaluate and mjx_gait.render: batched rollouts, falls, device reduction, writers, CLI.

The gait env's rollout compiles in one to several minutes on CPU, so one module-scoped evaluation (2 envs x
2 strengths, 1 s, zero policy) serves every test; the other evaluations (another seed, the CLI smoke test)
repeat exactly its shapes and settings, so they reuse its compiled rollout (`evaluate`'s in-process cache).
The study evaluation of the committed baseline (`study.evaluate_study`, end of this file) repeats them too:
its zero-policy conditions run the fixture's rollout, and its sweep the one that the layout test before it
compiles for two checkpoint-like policies of the baseline's network layout. So the file compiles two
rollouts of the gait env (minutes each on 2 CPU cores) for all its evaluations, when run in this order.
The zero policy falls within a second, which exercises the fall bookkeeping; the valid-gait path of the
reduction is checked on synthetic traces against `results.summarize_condition`.
"""

import csv
import dataclasses
import functools
import json
import logging
import types
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from brax.training.acme import running_statistics

from mjx_gait import checkpoint, metrics, ppo, render, results, study
from mjx_gait import evaluate as ev
from mjx_gait.env import EnvConfig, GaitEnv, Trace
from mjx_gait.paper import Condition

RESULTS = Path(__file__).resolve().parents[1] / "results"
PNG_MAGIC = b"\x89PNG\r\n\x1a\n"
N_ENVS, SECONDS, ALPHAS = 2, 1.0, (1.0, 0.5)
FAST_METRICS = metrics.MetricsConfig(steady_state_start=0.0)


@pytest.fixture(scope="module")
def env():
    return GaitEnv(EnvConfig())


@pytest.fixture(scope="module")
def evaluation(env):
    return ev.evaluate(
        ev.zero_policy(env),
        env,
        N_ENVS,
        SECONDS,
        alphas=ALPHAS,
        metrics_config=FAST_METRICS,
        record_frames=True,
    )


def test_batched_alphas_give_one_result_each(evaluation, env):
    assert [c.condition for c in evaluation.conditions] == [Condition(1.0), Condition(0.5)]
    t = evaluation.timing
    # 2 strengths x 2 envs x 30 control steps of 1/30 s.
    assert t.batch == 4 and t.env_seconds == pytest.approx(4.0)
    assert t.compile_s > 0 and t.env_seconds_per_s == pytest.approx(t.env_seconds / t.run_s)
    for c in evaluation.conditions:
        assert c.per_env["fell"].shape == (N_ENVS,) and c.per_env["toe_off_pct"].shape == (N_ENVS, 2)
        assert c.qpos.shape == (30, env.mj_model.nq)  # env 0 at the control rate
        assert np.isfinite(c.qpos).all()
    # Same reset keys for both strengths (common random numbers), different strength -> different motion.
    q_strong, q_weak = (c.qpos for c in evaluation.conditions)
    assert np.abs(q_strong - q_weak).max() > 1e-3


def test_evaluate_reuses_the_compiled_rollout_for_other_seeds(evaluation, env):
    again = ev.evaluate(
        ev.zero_policy(env),
        env,
        N_ENVS,
        SECONDS,
        alphas=ALPHAS,
        seed=1,
        metrics_config=FAST_METRICS,
        record_frames=True,
    )
    assert again.timing.compile_cached and again.timing.compile_s == 0.0 and again.seeds == (1,)
    # Other reset keys: other initial phases, so other fall times.
    assert not np.allclose(
        again.conditions[0].per_env["fall_time"], evaluation.conditions[0].per_env["fall_time"]
    )
    assert again.conditions[0].per_env["seed"].tolist() == [1, 1]


def test_falls_are_detected_recorded_and_invalidate(evaluation, env):
    min_height = env.config.min_pelvis_height
    for c in evaluation.conditions:
        # Constant half excitation of every muscle cannot walk: every env falls within the second.
        assert c.per_env["fell"].all() and c.fall_rate == 1.0 and c.n_fallen == N_ENVS
        fall_time = c.per_env["fall_time"]
        assert np.all((fall_time > 0) & (fall_time <= SECONDS))
        assert not c.per_env["valid"].any() and np.isnan(c.per_env["toe_off_pct"]).all()
        assert c.result.n_valid == 0 and c.result.n_envs == N_ENVS
        assert np.isnan(c.result.metrics["rom_si"]).all() and np.isnan(c.result.cycle_angles_mean).all()
        # Independent check on env 0's control-rate frames (frame j is at (j + 1) / 30 s): upright before
        # the recorded fall, below the threshold at some point after it.
        frame_t = (np.arange(len(c.qpos)) + 1) / 30.0
        z = c.qpos[:, 2]
        assert np.all(z[frame_t < fall_time[0] - 1e-6] >= min_height)
        assert z.min() < min_height
        assert c.summary()["fall_rate"] == 1.0


def _synthetic_traces(n_envs=3, seconds=4.0, dt=1 / 300):
    """Walks with a 1 s cycle: left stance 0.6 s (peak 1.2 BW), right 0.55 s (peak 1.0 BW) half a cycle
    later, sinusoidal angles, pelvis x = 1.2 t. Env 2 falls at t = 2.5 s."""
    bw = 700.0
    t = (np.arange(int(round(seconds / dt))) + 1) * dt
    contact, angles, pos = [], [], []
    for b in range(n_envs):
        shift = 0.13 * b
        ph_l, ph_r = (t + shift) % 1.0, (t + shift - 0.5) % 1.0
        left = np.where(ph_l < 0.6, 1.2 * bw * np.sin(np.pi * ph_l / 0.6), 0.0)
        right = np.where(ph_r < 0.55, bw * np.sin(np.pi * ph_r / 0.55), 0.0)
        contact.append(np.stack([left, right], -1))
        amp = np.array([0.4, 0.6, 0.3])
        a_l = amp * np.sin(2 * np.pi * ph_l[:, None] + np.array([0.0, 1.0, 2.0]))
        a_r = 0.8 * amp * np.sin(2 * np.pi * ph_r[:, None] + np.array([0.0, 1.1, 2.2]))
        angles.append(np.stack([a_l, a_r], 1))
        z = np.where((b == 2) & (t >= 2.5), 0.4, 0.93)
        pos.append(np.stack([1.2 * t, np.zeros_like(t), z], -1))
    exo = -10.0 * np.sin(2 * np.pi * (t[None] - 0.5)) * np.ones((n_envs, 1))
    f32 = lambda x: jnp.asarray(np.stack(x) if isinstance(x, list) else x, jnp.float32)  # noqa: E731
    return Trace(contact=f32(contact), angles=f32(angles), exo_torque=f32(exo), pelvis_pos=f32(pos)), bw


SYNTH_DT, SYNTH_METRICS = 1 / 300, metrics.MetricsConfig(steady_state_start=1.0)


@pytest.fixture(scope="module")
def synthetic():
    """Synthetic traces and one jitted reduction shared by the tests below (diverged is an argument)."""
    trace, bw = _synthetic_traces(dt=SYNTH_DT)
    reduce = jax.jit(
        functools.partial(
            ev.reduce_traces,
            dt=SYNTH_DT,
            body_weight=bw,
            min_pelvis_height=0.65,
            exo=True,
            config=SYNTH_METRICS,
        )
    )
    return trace, bw, reduce


def test_reduce_traces_matches_summarize_condition_and_hand_values(synthetic):
    dt, cfg = SYNTH_DT, SYNTH_METRICS
    trace, bw, reduce = synthetic
    diverged = jnp.array([False, False, False])
    outcome, curves = jax.device_get(reduce(trace, diverged))
    per_env = {
        f.name: np.asarray(getattr(outcome.metrics, f.name)) for f in dataclasses.fields(outcome.metrics)
    }
    per_env.update(speed=outcome.speed)
    got = results.condition_result(Condition(0.5, exo=True), per_env, curves)

    # Reference: per-env analysis on the host side of the pipeline, pooled by results.summarize_condition.
    gait = metrics.GaitTrace.create(trace.contact, trace.angles, jnp.full(3, dt), jnp.full(3, bw))
    # Jitted (one compilation, seconds) rather than dispatched op by op (three times as long on a CPU).
    analysis, exo = jax.jit(
        lambda gait, torque: (
            jax.vmap(lambda g: metrics.analyze_gait(g, cfg))(gait),
            jax.vmap(lambda g, s: metrics.cycle_average(g, s, cfg, leg=1))(gait, torque),
        )
    )(gait, trace.exo_torque)
    fell = np.array([False, False, True])
    ref_metrics = analysis.metrics.replace(valid=np.asarray(analysis.metrics.valid) & ~fell)
    want = results.summarize_condition(
        Condition(0.5, exo=True), ref_metrics, analysis.curves, exo, outcome.speed
    )
    assert got.n_valid == want.n_valid == 2 and got.n_envs == 3
    for name in results.METRIC_FIELDS:
        np.testing.assert_allclose(got.metrics[name], want.metrics[name], rtol=1e-5, atol=1e-6, err_msg=name)
        np.testing.assert_allclose(
            got.metrics_sd[name], want.metrics_sd[name], rtol=1e-4, atol=1e-5, err_msg=name
        )
    for name in (
        "peak_force_mean",
        "peak_force_sd",
        "n_cycles",
        "cycle_angles_mean",
        "cycle_angles_sd",
        "stance_force_mean",
        "stance_force_sd",
        "exo_torque_mean",
        "exo_torque_sd",
    ):
        np.testing.assert_allclose(
            getattr(got, name), getattr(want, name), rtol=1e-4, atol=1e-3, err_msg=name
        )

    # Hand-derived: pelvis x = 1.2 t, so the speed is 1.2 m/s; env 2's pelvis drops at t = 2.5 s.
    np.testing.assert_allclose(outcome.speed, 1.2, rtol=1e-5)
    assert outcome.fell.tolist() == [False, False, True]
    assert outcome.fall_time[2] == pytest.approx(2.5, abs=dt) and np.isnan(outcome.fall_time[:2]).all()
    assert np.isnan(per_env["toe_off_pct"][2]).all() and not per_env["valid"][2]
    # Stance of a half-sine of peak A * BW above 0.05 BW: T - 2 T asin(0.05 / A) / pi, over a 1 s cycle.
    stance = [0.6 - 1.2 * np.arcsin(0.05 / 1.2) / np.pi, 0.55 - 1.1 * np.arcsin(0.05) / np.pi]
    np.testing.assert_allclose(got.metrics["stance_time"], stance, atol=2e-3)
    np.testing.assert_allclose(got.metrics["toe_off_pct"], 100 * np.array(stance), atol=0.2)
    np.testing.assert_allclose(got.peak_force_mean, [1.2 * bw, bw], rtol=1e-3)


def test_diverged_envs_are_invalid(synthetic):
    trace, _, reduce = synthetic
    outcome, curves = reduce(trace, jnp.array([True, False, False]))
    assert np.asarray(outcome.metrics.valid).tolist() == [False, True, False]  # env 2 fell
    assert np.isnan(np.asarray(outcome.metrics.rom_si[0])).all()
    # Only env 1's cycles are pooled.
    np.testing.assert_array_equal(curves.n_cycles, outcome.metrics.n_cycles[1])
    assert curves.exo_n == outcome.metrics.n_cycles[1, 1]


def _with_exo_copy(evaluation):
    """The fixture plus its alpha 0.5 condition relabeled as an exo one (NaN torque: everyone fell), so the
    Fig. 4/5 writers run without compiling the exo env."""
    weak = evaluation.conditions[1]
    p = weak.result.cycle_angles_mean.shape[-1]
    nan = np.full(p, np.nan)
    exo = dataclasses.replace(
        weak,
        result=dataclasses.replace(
            weak.result, condition=Condition(0.5, exo=True), exo_torque_mean=nan, exo_torque_sd=nan
        ),
        curves=weak.curves.replace(exo_torque_mean=nan, exo_torque_std=nan, exo_n=np.zeros(())),
    )
    return dataclasses.replace(evaluation, conditions=evaluation.conditions + (exo,))


def test_write_results_folder(evaluation, tmp_path):
    written = ev.write_results(_with_exo_copy(evaluation), tmp_path, sweep=True)
    for name in ("results.json", "conditions.json", "per_env.npz", "table1.md", "table1.csv"):
        assert (tmp_path / name).is_file(), name
    for name in (
        "fig2_joint_angles",
        "fig3_stance_force",
        "fig4_exo_comparison",
        "fig5_exo_torque",
        "alpha_sweep",
    ):
        assert (tmp_path / f"{name}.png").read_bytes()[:8] == PNG_MAGIC, name
    assert set(written.values()) <= set(tmp_path.iterdir())

    doc = json.loads((tmp_path / "results.json").read_text())  # strict JSON: NaN written as null
    labels = [c["condition"] for c in doc["conditions"]]
    assert labels == ["alpha=1.00", "alpha=0.50", "alpha=0.50+exo"]
    first = doc["conditions"][0]
    assert first["fall_rate"] == 1.0 and first["n_envs"] == N_ENVS and first["n_valid"] == 0
    assert first["metrics"]["rom_si"] == [None, None, None] and "metrics_sd" in first
    assert doc["evaluations"][0]["timing"]["env_seconds"] == pytest.approx(4.0)
    assert [r.condition.label for r in results.load_results(tmp_path / "conditions.json")] == labels
    per_env = np.load(tmp_path / "per_env.npz")
    assert per_env["alpha=1.00/fell"].tolist() == [True, True]

    with (tmp_path / "table1.csv").open() as f:
        rows = list(csv.DictReader(f))
    peak = next(r for r in rows if r["condition"] == "alpha=1.00" and r["quantity"] == "peak_force_left")
    assert float(peak["paper"]) == 1319.1 and peak["ours"] == "nan"
    assert "| paper |" in (tmp_path / "table1.md").read_text()


def test_merge_conditions_pools_envs(evaluation):
    c = evaluation.conditions[0]
    merged = ev.merge_conditions([c, c])
    assert merged.result.n_envs == 2 * N_ENVS and merged.per_env["fell"].shape == (2 * N_ENVS,)
    with pytest.raises(ValueError, match="different conditions"):
        ev.merge_conditions(list(evaluation.conditions))


def test_render_frames_or_skip_reason(evaluation, env, tmp_path, caplog):
    caplog.set_level(logging.INFO, logger="mjx_gait.render")
    qpos = evaluation.conditions[0].qpos[::6]  # 5 frames keep the software renderer quick
    path = render.render_video(env.mj_model, qpos, tmp_path / "walk.mp4", width=160, height=120)
    if path is None:
        assert "video skipped" in caplog.text
        pytest.skip(f"no headless renderer here: {caplog.text.strip().splitlines()[-1]}")
    assert path.is_file() and path.suffix in (".mp4", ".gif")
    if path.suffix == ".gif":
        from PIL import Image

        with Image.open(path) as im:
            assert im.n_frames == len(qpos)
            frame = np.asarray(im.convert("RGB"))
        assert frame.shape == (120, 160, 3) and frame.std() > 5  # not blank


def test_render_reports_why_it_skips(env, tmp_path, caplog):
    qpos = np.tile(env.mj_model.qpos0, (2, 1))
    assert render.render_video(env.mj_model, qpos, tmp_path / "v.mp4", backends=["no-such-gl"]) is None
    assert "video skipped" in caplog.text and "no-such-gl" in caplog.text
    assert render.render_video(env.mj_model, qpos[:, :3], tmp_path / "v.mp4") is None
    assert "qpos must be" in caplog.text


def test_parse_sweep():
    alphas = ev.parse_sweep("1.0:0.2:-0.05")
    np.testing.assert_allclose(alphas, np.arange(1.0, 0.2, -0.05))
    assert len(alphas) == 16 and Condition(alphas[5]) == Condition(0.75)
    np.testing.assert_allclose(ev.parse_sweep("1.0:0.4:0.5"), [1.0, 0.5])  # descending from the bounds
    for bad in ("1.0:0.2", "a:b:c", "1:0.5:0", "0.5:0.5:-0.1", "1.5:0.5:-0.5"):
        with pytest.raises(ValueError, match="--sweep"):
            ev.parse_sweep(bad)


def test_the_notebooks_full_sweep_is_issue_13s_grid():
    from mjx_gait import notebook_utils

    # 1.0, 0.95, ..., 0.2: 17 strengths, both ends included.
    assert notebook_utils.SIZES["full"].sweep == tuple(round(1.0 - 0.05 * k, 2) for k in range(17))


@pytest.mark.parametrize(
    ("args", "message"),
    [
        (["--policy", "zero", "--n-envs", "0"], "--n-envs 0"),
        (["--policy", "zero", "--seconds", "-1"], "--seconds -1"),
        (["--policy", "zero", "--seconds", "2", "--steady-state", "3"], "--steady-state 3"),
        (["--policy", "zero", "--sweep", "1.0:bad:0.1"], "1.0:bad:0.1"),
        (["--policy", "zero", "--condition", "alpha=half"], "alpha=half"),
        (["--checkpoint", "/nonexistent/run.ckpt"], "/nonexistent/run.ckpt"),
        (["--policy", "sideways"], "sideways"),
        (["--n-envs", "2"], "--checkpoint"),
        (["--policy", "zero", "--exo-off"], "--exo-off: only with --checkpoint (runs trained with the exo)"),
        (["--study", "/nonexistent", "--exo-off"], "not with --study"),
        (["--checkpoint", str(RESULTS / "baseline"), "--exo-off"], "trained without the exo; there is no"),
    ],
)
def test_cli_bad_input_exits_2(args, message, tmp_path, capsys):
    with pytest.raises(SystemExit) as exc:
        ev.main(args + ["--output-dir", str(tmp_path)])
    assert exc.value.code == 2
    assert message in capsys.readouterr().err
    assert not any(tmp_path.iterdir())


def test_builtin_policies(env):
    obs = {"state": jnp.zeros(65)}
    np.testing.assert_array_equal(ev.zero_policy(env)(obs), np.zeros(26))
    assert ev.zero_policy(env) == ev.constant_policy(np.zeros(26))  # equal by value: shared compilations
    exo_env = types.SimpleNamespace(
        action_size=27, agent_actions={"human": np.arange(26), "exo": np.array([26])}
    )
    passive = np.asarray(ev.passive_policy(exo_env)(obs))
    assert (passive[:26] == -1).all() and passive[26] == 1.0  # no excitation, exo command 0


def test_evaluate_validates_arguments(env):
    with pytest.raises(ValueError, match="n_envs"):
        ev.evaluate(ev.zero_policy(env), env, 0, 1.0)
    with pytest.raises(ValueError, match="seconds"):
        ev.evaluate(ev.zero_policy(env), env, 1, 0.0)
    with pytest.raises(ValueError, match=r"\(0, 1\]"):
        ev.evaluate(ev.zero_policy(env), env, 1, 1.0, alphas=[1.0, 0.0])
    with pytest.raises(ValueError, match="exo_off needs an env with the exo.*has exo=False"):
        ev.evaluate(ev.zero_policy(env), env, 1, 1.0, exo_off=True)


def test_exo_off_holds_the_exo_command_at_no_torque_and_leaves_the_rest():
    """`evaluate(exo_off=True)` / `--exo-off`: whatever the actor asks, the exo's action is +1, ctrl
    (a - 1) / 2 = 0, so 0 N·m (tests/test_env.py checks that mapping against the physics: action 0.6 gives
    -20 N·m); the muscles' actions pass through."""
    asked = jnp.linspace(-1.0, 0.9, 27)  # the exo (index 26) asks for 0.9 here
    apply = ev._ExoOff(lambda params, obs: asked + params, (26,))
    out = np.asarray(apply(jnp.float32(0.05), {}))
    np.testing.assert_allclose(out[:26], np.asarray(asked[:26]) + 0.05, rtol=1e-6)
    assert out[26] == 1.0
    assert ev._ExoOff(apply.apply, (26,)) == ev._ExoOff(apply.apply, (26,))  # hashable: compiled once
    # A plain callable binds to itself; a checkpoint's apply is bound inside (tests/test_study.py: the
    # exo of results/exo_assist_exo_off_eval_cpu's checkpoints gives 0 N·m).
    assert apply.bind("env") == apply


def test_cli_smoke_zero_policy(tmp_path, capsys):
    # The fixture's shapes and settings, so the compiled rollout is reused (when run after the fixture).
    argv = [
        "--policy",
        "zero",
        "--n-envs",
        str(N_ENVS),
        "--seconds",
        str(SECONDS),
        "--steady-state",
        "0",
        "--sweep",
        "1.0:0.4:-0.5",
        "--video",
        "--output-dir",
        str(tmp_path),
        "--overwrite",
    ]
    # An earlier evaluation's files are replaced (a stale fig4 removed); other files are kept.
    for name in ("results.json", "fig4_exo_comparison.png"):
        (tmp_path / name).write_text("earlier")
    (tmp_path / "notes.txt").write_text("mine")
    assert ev.main(argv) == 0
    assert (tmp_path / "notes.txt").read_text() == "mine"
    out = capsys.readouterr().out
    timing = json.loads(next(line for line in out.splitlines() if line.startswith("{")))
    assert timing["env_seconds"] == pytest.approx(4.0) and timing["env_seconds_per_s"] > 0
    doc = json.loads((tmp_path / "results.json").read_text())
    assert [c["condition"] for c in doc["conditions"]] == ["alpha=1.00", "alpha=0.50"]
    assert doc["conditions"][0]["source"] == "policy=zero"
    for name in (
        "table1.md",
        "table1.csv",
        "fig2_joint_angles.png",
        "fig3_stance_force.png",
        "alpha_sweep.png",
    ):
        assert (tmp_path / name).is_file(), name
    assert not (tmp_path / "fig4_exo_comparison.png").exists()  # no exo condition
    videos = sorted(p.stem for p in tmp_path.glob("video_*"))
    assert videos in ([], ["video_alpha_0.50", "video_alpha_1.00"])  # none where no renderer works


def test_vmap_strengths_envs_read_their_strength_back(env):
    # Env (m, b) is traced against the model at alphas[m] of full strength, which the critic's strength
    # entries (`GaitEnv.strength`) read back: to round-off compiled (XLA divides by F0 as a multiply by its
    # reciprocal), so a strength applied twice (0.25, 0.0625 on the right leg) or not at all would fail.
    alphas, keys = jnp.array([1.0, 0.5, 0.25]), jax.random.split(jax.random.PRNGKey(0), 2)

    def strengths(a, k):
        return ev.vmap_strengths(env, lambda key: env.strength(), a, k)

    scales = np.asarray(jax.jit(strengths)(alphas, keys))
    expected = np.where(np.arange(26) < 13, np.asarray(alphas)[:, None, None], 1.0)
    np.testing.assert_allclose(scales, np.broadcast_to(expected, (3, 2, 26)), rtol=1e-6)
    np.testing.assert_array_equal(np.asarray(env.strength()), np.ones(26))  # the env's own model again


def test_every_env_of_a_batched_evaluation_runs_at_its_own_strength():
    # With impl="warp" a model batched over strengths only gave env (m, b) the strength of world
    # (m * B + b) mod M (env 0 of alphas 1, 0.5, 0.25 ran at 1, 0.25, 0.5). impl="jax" nests vmaps as
    # written; its batched strengths are checked by test_batched_alphas_give_one_result_each.
    pytest.importorskip("warp")
    env = GaitEnv(EnvConfig(impl="warp"))
    alphas, keys = jnp.array([1.0, 0.5, 0.25]), jax.random.split(jax.random.PRNGKey(0), 2)

    def forces(a, k):
        return ev.vmap_strengths(env, lambda key: env.reset(key).pipeline_state.actuator_force, a, k)

    with env.sized_for(6):
        force = np.asarray(jax.jit(forces)(alphas, keys))[..., :26]
    assert force.shape == (3, 2, 26) and np.count_nonzero(force[0, :, :13]) >= 4
    # Same reset poses for every strength: passive right-leg forces scale with alpha, left-leg ones not.
    expected = np.asarray(alphas)[:, None, None]
    np.testing.assert_allclose(force[:, :, :13], expected * force[:1, :, :13], rtol=1e-5, atol=1e-4)
    np.testing.assert_allclose(force[:, :, 13:], np.broadcast_to(force[:1, :, 13:], (3, 2, 13)), rtol=1e-6)


def _network_policy(env, seed, config):
    """A checkpoint-like policy: fresh PPO networks (init seed) and a normalizer of unit statistics, strongly
    typed as a restored checkpoint is (so of a restored checkpoint's layout)."""
    nets = ppo.make_networks(env, config)
    params = nets.init(jax.random.PRNGKey(seed))
    obs_sizes = {k: v[0] for k, v in env.observation_size.items()}
    normalizer = running_statistics.init_state({k: jnp.zeros((n,)) for k, n in obs_sizes.items()})
    return checkpoint.LoadedPolicy(None, params, checkpoint.strong_types(normalizer), env.config, config)


def test_checkpoints_of_one_layout_share_one_compiled_rollout():
    # Two "checkpoints" with other weights and other training settings: the second reuses the program.
    # The committed baseline's layout and env, as `study.evaluate_study` builds it for its sweep (below).
    run = checkpoint.restore_networks(RESULTS / "baseline").run_config
    env = GaitEnv(dataclasses.replace(run.env, alpha=1.0, impl="jax"))
    first = _network_policy(env, 0, run.ppo)
    trained_otherwise = dict(learning_rate=1e-3, desired_kl=0.02, kl_per_agent=True, min_learning_rate=1e-6,
                             max_learning_rate=1e-3, mirror_coef=0.1)  # fmt: skip
    second = _network_policy(env, 1, dataclasses.replace(run.ppo.with_num_envs(8), **trained_otherwise))
    kw = dict(alphas=ALPHAS, metrics_config=FAST_METRICS, record_frames=True)
    a = ev.evaluate(first, env, N_ENVS, SECONDS, **kw)
    b = ev.evaluate(second, env, N_ENVS, SECONDS, **kw)
    assert not a.timing.compile_cached and b.timing.compile_cached and b.timing.compile_s == 0.0
    # The weights are arguments, not constants: other weights give another motion.
    assert np.abs(a.conditions[0].qpos - b.conditions[0].qpos).max() > 1e-4
    # Same weights again: the same program gives the same motion.
    again = ev.evaluate(first, env, N_ENVS, SECONDS, **kw)
    np.testing.assert_array_equal(again.conditions[0].qpos, a.conditions[0].qpos)


def test_a_rollouts_key_is_what_shapes_the_policy():
    base = ppo.PPOConfig()
    key = ev._NetworkApply.of
    assert key(dataclasses.replace(base, desired_kl=0.01, kl_per_agent=True, mirror_coef=0.5)) == key(base)
    wider = dataclasses.replace(base.network, critic_hidden_sizes=(128, 128))
    assert key(dataclasses.replace(base, network=wider)) != key(base)
    assert key(dataclasses.replace(base, obs_clip=5.0)) != key(base)
    assert key(dataclasses.replace(base, normalize_observations=False)) != key(base)


def test_evaluate_study_from_the_baseline(evaluation, tmp_path):
    # results/baseline is a real run (alpha 1, no exo), trained on a GPU: its networks on the CPU for the
    # alpha sweep (the params as arguments of the compiled rollout; the layout test's program), the zero
    # policy for the two conditions without a run (the fixture's program: `evaluation` compiles it first),
    # and the files written.
    runs = {Condition(1.0): RESULTS / "baseline"}
    conditions = [Condition(0.75), Condition(0.5)]
    lines = []
    evaluated = study.evaluate_study(
        runs, conditions, list(ALPHAS), N_ENVS, SECONDS, metrics_config=FAST_METRICS, impl="jax",
        log=lines.append,
    )  # fmt: skip
    assert [c.condition for c in evaluated.conditions] == conditions
    assert evaluated.sources == {Condition(0.75): "policy=zero", Condition(0.5): "policy=zero"}
    assert [c.condition for c in evaluated.sweep] == [Condition(1.0), Condition(0.5)]
    assert all(np.isfinite(c.qpos).all() for c in evaluated.sweep)
    # The trained policy and the zero policy at the same strength and reset keys move differently.
    assert np.abs(evaluated.sweep[1].qpos - evaluated.get(Condition(0.5)).qpos).max() > 1e-3
    assert any("evaluating" in line for line in lines) and any("compile" in line for line in lines)
    written = study.write_study(evaluated, tmp_path)
    assert (tmp_path / "table1.md").is_file() and (tmp_path / "sweep" / "alpha_sweep.png").is_file()
    assert "sweep/table1.md" in written
    table = study.sources_table(evaluated)
    assert "policy=zero" in table

"""Where the time of one control step goes: each MJX pipeline stage, the policy networks and the env wrapper.

Each stage of `mjx.step` (the public functions that `mjx.forward` calls, in its order: kinematics ...
transmission = fwd_position, then sensors, fwd_velocity, fwd_actuation, fwd_acceleration, solve, euler)
is jitted and vmapped on its own and timed on the same batched data (the output of one `mjx.step`, so
every field is populated). Each call pays a dispatch of the whole Data (`dispatch_floor_ms`, an identity
jit), which is subtracted; isolated stages also lose XLA's fusion across stage boundaries, so their sum
still exceeds one `mjx.step`: compare the shares, not the sum. Also timed: the
policy and critic forward at the paper's sizes, one control step of physics (`lax.scan` of 40 steps)
and the full wrapped env step, whose difference is the observation/reward/reset overhead. Optional:
compile time vs batch size and vs substeps per scan, and a `jax.profiler` trace.

  python -m benchmarks.profile --batch-sizes 4 --steps 20
  python -m benchmarks.profile --batch-sizes 4096 --compile-batch-sizes 1,1024,4096 \
      --compile-substeps 1,10,40 --trace /tmp/mjx_trace
"""

from __future__ import annotations

import argparse
import time
from collections.abc import Sequence

import jax
from mujoco import mjx

from benchmarks import _common, env_step, physics
from mjx_gait import env as env_lib

# (stage, the mjx.step phase it belongs to), in the order mjx.forward / mjx.step run them.
STAGES = (
    ("kinematics", "fwd_position"),
    ("com_pos", "fwd_position"),
    ("camlight", "fwd_position"),
    ("tendon", "fwd_position"),
    ("crb", "fwd_position"),
    ("tendon_armature", "fwd_position"),
    ("factor_m", "fwd_position"),
    ("collision", "fwd_position"),
    ("make_constraint", "fwd_position"),
    ("transmission", "fwd_position"),
    ("sensor_pos", "sensors"),
    ("fwd_velocity", "fwd_velocity"),
    ("sensor_vel", "sensors"),
    ("fwd_actuation", "fwd_actuation"),
    ("fwd_acceleration", "fwd_acceleration"),
    ("solve", "solve"),
    ("sensor_acc", "sensors"),
    ("euler", "integrate"),
)
GROUPS = ("fwd_position", "forward", "step")


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="python -m benchmarks.profile", description=__doc__.splitlines()[0])
    _common.add_common_arguments(parser, steps=20, steps_help="timed calls of each stage")
    parser.add_argument(
        "--stages", default=None, help="comma-separated subset of the stage/group names (default: all)"
    )
    parser.add_argument("--skip-env", action="store_true", help="do not compile the wrapped env step")
    parser.add_argument("--skip-policy", action="store_true")
    parser.add_argument(
        "--compile-batch-sizes",
        default="",
        help="also compile (only) the 40-substep scan at these batch sizes",
    )
    parser.add_argument(
        "--compile-substeps",
        default="",
        help="also compile (only) a scan of this many substeps at the first batch size",
    )
    parser.add_argument("--trace", default=None, metavar="DIR", help="write a jax.profiler trace here")
    parser.add_argument("--num-starts", type=int, default=8)
    parser.add_argument("--episode-length", type=int, default=None)
    parser.set_defaults(repeats=3)  # stages are short: take the fastest of 3 blocks
    return parser


def _time_fn(fn, arg, args) -> tuple[dict, object]:
    """Compile `fn(arg)` ahead of time and time `args.steps` calls on the same input."""
    compiled, compile_s = _common.compile_aot(fn, arg)
    _, timing = _common.run_timed(
        lambda _, i: compiled(arg), None, warmup=args.warmup, steps=args.steps, repeats=args.repeats
    )
    return {"compile_s": round(compile_s, 3), "ms_per_call": 1e3 * timing["per_call_s"]}, compiled


def _stage_fns(sys, names) -> dict:
    fns = {}
    for name in names:
        f = getattr(mjx, name, None)
        fns[name] = None if f is None else jax.jit(jax.vmap(lambda d, f=f: f(sys, d)))
    return fns


def _policy_fn(env):
    """The networks' work per rollout step at the paper's sizes: every actor (mean + sample), critic x2."""
    from mjx_gait import networks

    try:
        from mjx_gait import ppo

        config = ppo.PRESETS["paper"]
        nets = ppo.make_networks(env, config)
        policy_key, value_key = config.policy_obs_key, config.value_obs_key
    except Exception:  # trainer not importable: MyoAssist's sizes directly
        sizes = {name: idx.size for name, idx in env.agent_actions.items()}
        hidden = {"human": (64, 64), "exo": (32, 8)}
        obs = env.observation_size
        nets = networks.make_ppo_networks(obs["state"][0], obs["critic"][0], sizes, hidden, (64, 64))
        policy_key, value_key = "state", "critic"

    def step(params, obs, key):
        out = {}
        for i, (name, actor) in enumerate(nets.actors.items()):
            mean, log_std = actor.apply(params[name], obs[policy_key])
            out[name] = networks.gaussian_sample(jax.random.fold_in(key, i), mean, log_std)
        value = nets.critic.apply(params[networks.CRITIC], obs[value_key])
        bootstrap = nets.critic.apply(params[networks.CRITIC], obs[value_key])
        return out, value + bootstrap

    return nets, step


def run(args: argparse.Namespace) -> list[dict]:
    sizes = _common.batch_sizes(args.batch_sizes)
    wanted = None if args.stages is None else {s.strip() for s in args.stages.split(",")}
    names = [n for n, _ in STAGES] + list(GROUPS)
    names = [n for n in names if wanted is None or n in wanted]
    start = None if args.skip_env else env_step.make_start(args)
    env = start[0] if start else env_lib.make_env(exo=True, impl=args.impl)
    starts = (
        _common.StartStates.from_data(start[2].pipeline_state)
        if start
        else _common.reset_states(env, args.num_starts, args.seed)
    )
    n_sub = env.config.n_substeps
    stage_fns = _stage_fns(env.sys, names)
    scan = physics.make_physics_fn(env.sys, "scan", n_sub)
    scan_fn = jax.jit(lambda d: scan(d, d.ctrl))  # one control step with the ctrl already in d
    records = []
    for batch in sizes:
        record = {
            "benchmark": "profile",
            "impl": args.impl,
            "impl_effective": _common.impl_name(env.sys),
            "batch_size": batch,
            "n_substeps": n_sub,
            "timed_calls": args.steps,
        }
        try:
            record.update(_profile(env, start, starts, stage_fns, scan_fn, batch, args))
            record["status"] = "ok"
        except Exception as exc:
            record.update(_common.failure(exc))
        records.append(_common.emit(record, args.out))
    if args.compile_batch_sizes or args.compile_substeps:
        records.append(_compile_sweep(env, starts, sizes[0], args))
    return records


def _profile(env, start, starts, stage_fns, scan_fn, batch: int, args) -> dict:
    n_sub = env.config.n_substeps
    data = _common.batched_data(env, starts, batch)
    ctrl = _common.random_controls(env.mj_model, jax.random.key(args.seed), 1, batch, data.ctrl.dtype)[0]
    data = data.replace(ctrl=ctrl)
    out = {"dtype": str(data.qpos.dtype)}
    stages = {}
    # Time "step" first on the start data; its output (every derived field populated) feeds the rest.
    step_fn = stage_fns.get("step") or jax.jit(jax.vmap(lambda d: mjx.step(env.sys, d)))
    timing, compiled_step = _time_fn(step_fn, data, args)
    if "step" in stage_fns:
        stages["step"] = timing
    full = jax.block_until_ready(compiled_step(data))
    # What any jitted call on this Data costs here (dispatch of its ~250 buffers): subtract it per stage.
    floor = _time_fn(jax.jit(lambda d: d), full, args)[0]["ms_per_call"]
    out["dispatch_floor_ms"] = floor
    for name, fn in stage_fns.items():
        if name == "step":
            continue
        if fn is None:
            stages[name] = {"status": "missing in this mujoco.mjx"}
            continue
        try:
            stages[name] = _time_fn(fn, full, args)[0]
        except Exception as exc:
            stages[name] = _common.failure(exc)
    step_ms = stages.get("step", {}).get("ms_per_call")
    step_ms = None if step_ms is None or step_ms <= floor else step_ms - floor
    phases = {}
    for name, phase in STAGES:
        ms = stages.get(name, {}).get("ms_per_call")
        if ms is not None:
            ms = max(ms - floor, 0.0)
            stages[name]["ms_above_floor"] = ms
            phases[phase] = phases.get(phase, 0.0) + ms
            if step_ms:
                stages[name]["share_of_step"] = ms / step_ms
    total = sum(phases.values())
    out["stages"] = stages
    out["phase_ms"] = phases
    out["phase_share_of_stage_sum"] = {k: v / total for k, v in phases.items()} if total else {}
    out["stage_sum_over_step"] = total / step_ms if step_ms else None  # both above the floor

    control = {}
    scan, compiled_scan = _time_fn(scan_fn, full, args)
    control["physics_scan_ms"] = scan["ms_per_call"]
    control["physics_scan_compile_s"] = scan["compile_s"]
    if "ms_per_call" in stages.get("step", {}):
        control["substeps_x_step_ms"] = n_sub * stages["step"]["ms_per_call"]
    if not args.skip_policy:
        nets, policy_step = _policy_fn(env)
        params = nets.init(jax.random.key(args.seed))
        obs = {
            k: jax.random.normal(jax.random.key(1), (batch, shape[0]))
            for k, shape in env.observation_size.items()
        }
        pol, _ = _time_fn(jax.jit(lambda o: policy_step(params, o, jax.random.key(2))), obs, args)
        control["policy_ms"] = pol["ms_per_call"]
        control["policy_compile_s"] = pol["compile_s"]
    if start is not None:
        _, wrapped, start_state, _ = start
        state = _common.tile_batch(start_state, batch)
        action = jax.random.uniform(jax.random.key(3), (batch, env.action_size), minval=-1.0, maxval=1.0)
        envr, compiled_env = _time_fn(jax.jit(lambda s: wrapped.step(s, action)), state, args)
        control["env_step_ms"] = envr["ms_per_call"]
        control["env_step_compile_s"] = envr["compile_s"]
        control["env_overhead_ms"] = envr["ms_per_call"] - scan["ms_per_call"]
    out["control_step"] = control
    if args.trace:
        # The already-compiled executables, so the trace holds runs only.
        with jax.profiler.trace(args.trace):
            d = full
            for _ in range(3):
                d = compiled_scan(d)
            jax.block_until_ready(d)
            if start is not None:
                for _ in range(3):
                    state = compiled_env(state)
                jax.block_until_ready(state)
        out["trace_dir"] = args.trace
    return out


def _compile_sweep(env, starts, batch: int, args) -> dict:
    """Compile time only (no run) of the control-step scan vs batch size and vs substeps per scan."""
    vs_batch, vs_substeps = {}, {}
    for b in [int(x) for x in args.compile_batch_sizes.split(",") if x.strip()]:
        d = _common.batched_data(env, starts, b)
        # A fresh function each time, so no in-memory cache entry is reused.
        fn = jax.jit(physics.make_physics_fn(env.sys, "scan", env.config.n_substeps))
        vs_batch[b] = round(_common.compile_aot(fn, d, d.ctrl)[1], 3)
    d = _common.batched_data(env, starts, batch)
    for n in [int(x) for x in args.compile_substeps.split(",") if x.strip()]:
        fn = jax.jit(physics.make_physics_fn(env.sys, "scan", n))
        vs_substeps[n] = round(_common.compile_aot(fn, d, d.ctrl)[1], 3)
    record = {
        "benchmark": "profile_compile",
        "status": "ok",
        "impl": args.impl,
        "batch_size": batch,
        "compile_s_vs_batch_size": vs_batch,
        "compile_s_vs_substeps": vs_substeps,
    }
    return _common.emit(record, args.out)


def main(argv: Sequence[str] | None = None) -> None:
    t0 = time.perf_counter()
    run(_common.finish(build_parser(), argv))
    print(f"benchmarks.profile: done in {time.perf_counter() - t0:.0f} s", flush=True)


if __name__ == "__main__":
    main()

"""The gait imitation environment: one MJX musculoskeletal model, brax `Env` API, paper eqs. 3-4 reward.

Written for one environment; batch it with `mjx_gait.wrappers.wrap_for_training` (re-exported here:
brax's Vmap -> Episode -> AutoReset wrappers, made safe for impl="warp", whose contact buffer is one for
all envs; it also batches weakness levels as model parameters). Design after
MuJoCo Playground's locomotion envs (ids looked up once, reward terms as pure functions, every term
logged) and the paper's MyoAssist set-up (30 Hz control, 1200 Hz physics, reference-state init).

Observation `obs["state"]`, 65-D, shared by the human and the exo actor (paper: "a 65-D observation"):
  [0:12]   leg joint angles (rad): `model.LEG_JOINTS`
  [12:24]  leg joint velocities (rad/s), same order
  [24]     pelvis height (m)
  [25:27]  pelvis roll, pitch (rad), reference convention (`reference.py`)
  [27:30]  pelvis linear velocity (m/s) in the heading frame (x forward, y left, z up)
  [30:33]  pelvis angular velocity (rad/s), root frame
  [33:59]  muscle activations, `model.MUSCLES` order
  [59:63]  vertical contact force / body weight: foot_l, toes_l, foot_r, toes_r
  [63:65]  cos, sin of 2 pi phase
  [65:67]  only with `observe_heading`: cos, sin of the pelvis yaw (heading vs the walking direction +x)
`obs["critic"]`: "state" repeats it; "privileged" (default) appends the reference joint angles at
the current phase (10), the strength scales of the 26 muscles (`GaitEnv.strength`) and the exo command (1):
102-D; "termination" appends to that what ends an episode besides a fall, which no other input shows: the
pelvis lag behind the target-speed point (m), the termination rule's joint error (rad) and the tolerance
it is held to (rad): 105-D. `observation_layout` names the segments (a transfer maps inputs by them).
"""

from __future__ import annotations

import contextlib
import dataclasses
import logging
from collections.abc import Mapping

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
from brax.envs.base import Env, State
from flax import struct
from mujoco import mjx

from mjx_gait import model as model_lib
from mjx_gait import reference as reference_lib
from mjx_gait import reward as reward_lib
from mjx_gait import symmetry

# Re-exported: tests, benchmarks and notebooks reach the wrappers through the env module.
from mjx_gait.wrappers import (  # noqa: F401
    AutoResetWrapper,
    DomainRandomizationVmapWrapper,
    VmapWrapper,
    map_per_env,
    where_done,
    wrap_for_training,
)

log = logging.getLogger(__name__)

OBS_SIZE = 65
IMPLS = ("jax", "warp")
CRITIC_OBS = ("state", "privileged", "termination")
PRIVILEGED = ("privileged", "termination")  # the critic_obs values that append the privileged inputs
STATE_SEGMENTS = (
    ("leg_qpos", 12), ("leg_qvel", 12), ("pelvis_height", 1), ("pelvis_roll_pitch", 2),
    ("pelvis_velocity", 3), ("pelvis_angular_velocity", 3), ("activations", 26), ("contact", 4),
    ("phase", 2),
)
TERMINATIONS = ("rms", "any")

# Push-off: phase 0 is right heel strike (reference.py); the normative right foot-off is at 59 +- 2 % of
# the cycle (Schwartz MH et al. (2008) J Biomech 41:1639, free-speed bin) and the ankle's
# plantarflexion moment and power peak in the late stance before it. The burst spans 35-65 %.
PUSHOFF_CENTER = 0.5
PUSHOFF_HALF_WIDTH = 0.15


def pushoff_torque(phase, peak, center: float = PUSHOFF_CENTER, half_width: float = PUSHOFF_HALF_WIDTH,
                   xp=jnp):
    """`peak` x a raised cosine of the gait phase: `peak` at `center`, 0 from `center` +- `half_width` on
    (phases wrap at 1). `xp`: jax.numpy or numpy."""
    d = (phase - center + 0.5) % 1.0 - 0.5
    return peak * xp.where(xp.abs(d) < half_width, 0.5 * (1.0 + xp.cos(xp.pi * d / half_width)), 0.0)


@dataclasses.dataclass(frozen=True)
class EnvConfig:
    """Everything that defines an environment; stored in checkpoints."""

    exo: bool = False
    alpha: float | tuple[tuple[str, float], ...] = 1.0
    """Right-leg strength in (0, 1], or ((muscle, scale), ...) for per-muscle weakness."""
    ctrl_dt: float = 1.0 / 30.0
    sim_dt: float = model_lib.DEFAULT_TIMESTEP
    """Physics step (s): the model's timestep (`ModelOptions` has none, so this is its one source)."""
    target_speed: float = 1.25
    episode_length: int = 300
    """Control steps before truncation (10 s at 30 Hz): the time limit of `wrap_for_training` and of
    PPO (`ppo.make_ppo`), which take it from here."""
    min_pelvis_height: float = 0.65
    """Termination below this pelvis height (m); standing height is about 0.93 m."""
    max_joint_error: float = 0.7
    """Termination when the error of the tracked leg joint angles exceeds this (rad): their RMS, or
    with `termination="any"` any one of them."""
    max_joint_error_start: float | None = None
    """A curriculum on `max_joint_error`: in training the tolerance starts here and moves linearly to
    `max_joint_error` over the first `curriculum_steps` env steps of the run (PPO sets it from its
    env-step counter before each rollout), or adaptively (`curriculum_min_length`). None: constant.
    Evaluation uses `max_joint_error`."""
    curriculum_steps: int = 0
    """Env steps over which `max_joint_error_start` moves to `max_joint_error` (needs a start)."""
    curriculum_min_length: float | None = None
    """Makes the curriculum adaptive: after each rollout PPO moves the tolerance by one iteration's share
    of `curriculum_steps` towards `max_joint_error` while the rollout's expected episode length (control
    steps, 1 / its termination rate) is at least this, and back towards the start while it is shorter.
    The tolerance then waits at the edge the policy can hold. None: linear in env steps."""
    max_pelvis_lag: float | None = None
    """Termination when the pelvis is more than this (m) behind or ahead of a point that leaves the
    episode's start at `target_speed` along x. None (the paper's rules) lets a policy stand still or
    turn away and still collect most of eq. 3's reward; 0.5 m ends a standing episode after 0.4 s."""
    termination_grace: float = 0.0
    """Seconds after a reset during which only a fall ends an episode: the joint-error and lag rules wait.
    A reset starts on the reference with activations at 0, and a policy may need a moment to catch up;
    ended by those rules there, such episodes never teach it to (the 0.25 policies' falls in evaluation,
    `benchmarks.startup`). 0 (off) is the paper's rule."""
    assist_peak: float = 0.0
    """Training only, with `exo`: an imposed push-off (N·m, < 0) added to the exo actor's command, at this
    peak at 50 % of the gait cycle (`pushoff_torque`), held for the run's first `assist_hold` env steps and
    then faded linearly to nothing over `assist_fade`; evaluation never applies it. A human fitted to its
    weakness without help loses return under any push (`benchmarks.exo_probe`), so an exo that starts at
    zero torque is never paid for assisting; under an imposed push the human learns to use it, and as it
    fades the exo actor is paid for giving it back. Beyond the paper's method. 0 (off) is the paper's."""
    assist_hold: int = 0
    """Env steps of the run at the full `assist_peak` before the fade."""
    assist_fade: int = 0
    """Env steps over which `assist_peak` fades to 0 after `assist_hold` (>= 1 with an assist)."""
    termination: str = "rms"
    """How `max_joint_error` reads the 10 leg-joint errors: "rms" (their RMS) or "any" (the largest
    one, as MyoAssist's walking env ends an episode when any tracked joint is off by more than 0.6)."""
    observe_heading: bool = False
    """Append cos and sin of the pelvis yaw to the 65-D observation (67-D): the paper's observation has
    no heading, so a policy cannot see that it turned."""
    critic_obs: str = "privileged"
    """What the critic observes besides `obs["state"]` (`CRITIC_OBS`, module docstring): "termination"
    lets it see how near the lag and joint-error rules are to ending the episode."""
    impl: str = "jax"
    reference: str | None = None
    """Path of a user reference (`.json`, `.mot`, `.sto`, `.csv`); None is the built-in gait."""
    reward: reward_lib.RewardConfig = dataclasses.field(default_factory=reward_lib.RewardConfig)
    model: model_lib.ModelOptions = dataclasses.field(default_factory=model_lib.ModelOptions)
    """Structural/solver options; the physics step is `sim_dt`."""
    record_every: int = 4
    """Substeps between samples of `step_with_trace` (4 -> 300 Hz at 1200 Hz physics)."""
    warp_max_envs: int = 32768
    """impl="warp": MJX-Warp allocates one contact buffer for all envs together, sized for this many
    envs (contacts per env x warp_max_envs) where a reset is not traced through this module's
    wrappers, which size it for their batch (its cost grows with its size). Ignored by impl="jax"."""

    def __post_init__(self):
        if isinstance(self.alpha, Mapping):
            object.__setattr__(self, "alpha", tuple(sorted(self.alpha.items())))
        model_lib.strength_scale(self.alpha_value)  # validates
        if not (0.0 < self.sim_dt <= self.ctrl_dt):
            raise ValueError(
                f"need 0 < sim_dt <= ctrl_dt, got sim_dt={self.sim_dt!r}, ctrl_dt={self.ctrl_dt!r}"
            )
        ratio = self.ctrl_dt / self.sim_dt
        if abs(ratio - round(ratio)) > 1e-6:
            raise ValueError(f"ctrl_dt / sim_dt must be an integer, got {ratio:.6f}")
        if not (0.0 < self.target_speed <= 3.0):
            raise ValueError(f"target_speed must be in (0, 3] m/s, got {self.target_speed!r}")
        if not (isinstance(self.episode_length, int) and self.episode_length >= 1):
            raise ValueError(f"episode_length must be an integer >= 1, got {self.episode_length!r}")
        if self.termination not in TERMINATIONS:
            raise ValueError(f"termination must be one of {TERMINATIONS}, got {self.termination!r}")
        if not isinstance(self.observe_heading, bool):
            raise ValueError(f"observe_heading must be true or false, got {self.observe_heading!r}")
        if self.critic_obs not in CRITIC_OBS:
            raise ValueError(f"critic_obs must be one of {CRITIC_OBS}, got {self.critic_obs!r}")
        if self.impl not in IMPLS:
            raise ValueError(f"impl must be one of {IMPLS}, got {self.impl!r}")
        if not (isinstance(self.warp_max_envs, int) and self.warp_max_envs >= 1):
            raise ValueError(f"warp_max_envs must be an integer >= 1, got {self.warp_max_envs!r}")
        if not (isinstance(self.record_every, int) and self.record_every >= 1):
            raise ValueError(f"record_every must be an integer >= 1, got {self.record_every!r}")
        if self.max_joint_error_start is not None:
            if isinstance(self.max_joint_error_start, bool) or not self.max_joint_error_start > 0:
                raise ValueError(
                    f"max_joint_error_start must be > 0 rad or null (no curriculum), got "
                    f"{self.max_joint_error_start!r}"
                )
            if isinstance(self.curriculum_steps, bool) or not (
                isinstance(self.curriculum_steps, int) and self.curriculum_steps >= 1
            ):
                raise ValueError(
                    f"curriculum_steps must be an integer >= 1 env steps with max_joint_error_start, got "
                    f"{self.curriculum_steps!r}"
                )
            if self.curriculum_min_length is not None and (
                isinstance(self.curriculum_min_length, bool)
                or not 1 <= self.curriculum_min_length <= self.episode_length
            ):
                raise ValueError(
                    f"curriculum_min_length must be in [1, episode_length={self.episode_length}] control "
                    f"steps or null (a linear curriculum), got {self.curriculum_min_length!r}"
                )
        elif self.curriculum_steps != 0 or self.curriculum_min_length is not None:
            given = [f"{name}={getattr(self, name)!r}" for name, off in
                     (("curriculum_steps", 0), ("curriculum_min_length", None)) if getattr(self, name) != off]
            raise ValueError(
                f"{' and '.join(given)} {'need' if len(given) > 1 else 'needs'} max_joint_error_start (the "
                f"tolerance the curriculum starts from); without one curriculum_steps must be 0 and "
                f"curriculum_min_length null"
            )
        if isinstance(self.termination_grace, bool) or not (
            0.0 <= self.termination_grace < self.episode_length * self.ctrl_dt
        ):
            raise ValueError(
                f"termination_grace must be in [0, {self.episode_length * self.ctrl_dt:g}) s (the episode's "
                f"length), got {self.termination_grace!r}"
            )
        self._check_assist()
        if self.max_pelvis_lag is not None and not self.max_pelvis_lag > 0:
            raise ValueError(f"max_pelvis_lag must be > 0 m or null (off), got {self.max_pelvis_lag!r}")
        if self.min_pelvis_height < 0 or self.max_joint_error <= 0:
            raise ValueError(
                f"min_pelvis_height must be >= 0 and max_joint_error > 0, got "
                f"{self.min_pelvis_height!r}, {self.max_joint_error!r}"
            )

    def _check_assist(self):
        def count(name, low):
            value = getattr(self, name)
            if isinstance(value, bool) or not (isinstance(value, int) and value >= low):
                raise ValueError(f"{name} must be an integer >= {low} env steps, got {value!r}")

        if self.assist_peak == 0:
            given = [f"{n}={getattr(self, n)!r}" for n in ("assist_hold", "assist_fade") if getattr(self, n)]
            if given:
                raise ValueError(f"{' and '.join(given)} need{'' if len(given) > 1 else 's'} an assist_peak "
                                 f"(N·m, < 0); without one assist_hold and assist_fade must be 0")
            return
        peak = model_lib.EXO_PEAK_TORQUE
        if isinstance(self.assist_peak, bool) or not -peak <= self.assist_peak < 0:
            raise ValueError(f"assist_peak must be in [-{peak:g}, 0) N·m (plantarflexion; 0 is off), got "
                             f"{self.assist_peak!r}")
        if not self.exo:
            raise ValueError(f"assist_peak={self.assist_peak!r} is a push of the exo; it needs exo=True")
        count("assist_hold", 0)
        count("assist_fade", 1)

    @property
    def alpha_value(self) -> float | dict[str, float]:
        return dict(self.alpha) if isinstance(self.alpha, tuple) else self.alpha

    @property
    def n_substeps(self) -> int:
        return int(round(self.ctrl_dt / self.sim_dt))


@struct.dataclass
class Trace:
    """Physics-rate samples of one control step, `[n_substeps // record_every, ...]`."""

    contact: jax.Array  # [S, 2] vertical force (N) of foot + toes, left then right
    angles: jax.Array  # [S, 2, 3] hip flexion, knee, ankle (rad), left then right
    exo_torque: jax.Array  # [S] N·m applied at ankle_angle_r (negative = plantarflexion)
    pelvis_pos: jax.Array  # [S, 3]


def observation_layout(config: EnvConfig, n_reference_joints: int) -> dict[str, tuple[tuple[str, int], ...]]:
    """The named segments of `obs["state"]` and `obs["critic"]` under `config`, in order (module docstring);
    `n_reference_joints` is the reference's tracked joint count (10 for the built-in gait)."""
    state = STATE_SEGMENTS + ((("heading", 2),) if config.observe_heading else ())
    critic = state
    if config.critic_obs in PRIVILEGED:
        critic += (("reference_qpos", n_reference_joints), ("strength", len(model_lib.MUSCLES)),
                   ("exo_cmd", 1))
    if config.critic_obs == "termination":
        critic += (("termination", 3),)
    return {"state": state, "critic": critic}


def resolve_impl(impl: str) -> str:
    """ "auto": "warp" on an NVIDIA GPU with warp-lang installed (2-3x faster there, and closer to native
    MuJoCo in float32), else "jax". Other values are checked and returned."""
    if impl == "auto":
        try:
            import warp  # noqa: F401
        except ImportError:
            return "jax"
        return "warp" if jax.default_backend() == "gpu" else "jax"
    if impl not in IMPLS:
        raise ValueError(f"impl must be one of {IMPLS} or 'auto', got {impl!r}")
    return impl


def put_model(m: mujoco.MjModel, impl: str = "jax"):
    """`mjx.put_model`, falling back to impl="jax" with a warning when warp-lang is missing."""
    if impl == "warp":
        try:
            import warp  # noqa: F401
        except ImportError:
            log.warning("impl='warp' needs warp-lang (pip install 'mjx_gait[warp]'); falling back to 'jax'")
            impl = "jax"
    sys = mjx.put_model(m, impl=impl)
    if sys.impl == mjx.Impl.WARP:
        # The solver runs a fixed, small number of iterations on purpose (ModelOptions.iterations; its
        # float32 accuracy is tested): keep warp's overflow warnings except "iterations limit reached".
        from mujoco.mjx.third_party.mujoco_warp._src.types import OverflowType

        opt = sys.opt._impl
        quiet = opt.warn_overflow & ~(OverflowType.ITERATIONS | OverflowType.LS_ITERATIONS)
        sys = sys.replace(opt=sys.opt.replace(_impl=opt.replace(warn_overflow=int(quiet))))
    return sys


class GaitEnv(Env):
    """Imitation walking with 26 muscles (human agent) and optionally the right-ankle exo (exo agent)."""

    def __init__(self, config: EnvConfig | None = None):
        self.config = config = config or EnvConfig()
        # Built at full strength, kept as the base of every strength, then weakened once as `build_model`
        # weakens it (float64, so the physics is that of `build_model(alpha=config.alpha)`).
        m = model_lib.build_model(exo=config.exo, timestep=config.sim_dt, **dataclasses.asdict(config.model))
        self._muscle_ids = model_lib.muscle_ids(m)
        self._full_gainprm = m.actuator_gainprm.copy()
        self._full_biasprm = m.actuator_biasprm.copy()
        model_lib.apply_strength_np(m, model_lib.strength_scale(config.alpha_value))
        self.mj_model = m
        self.sys = put_model(m, config.impl)
        self.impl = "warp" if self.sys.impl == mjx.Impl.WARP else "jax"
        self.max_contacts, self.max_constraint_rows = per_env_capacity(m)
        self._num_envs: int | None = None  # set while a batched reset is traced (`sized_for`)
        self._exo_id = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_ACTUATOR, model_lib.EXO_ACTUATOR)

        jid = lambda n: mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_JOINT, n)  # noqa: E731
        self._leg_qadr = np.array([m.jnt_qposadr[jid(n)] for n in model_lib.LEG_JOINTS])
        self._leg_dadr = np.array([m.jnt_dofadr[jid(n)] for n in model_lib.LEG_JOINTS])
        self._exo_dadr = m.jnt_dofadr[jid(model_lib.EXO_JOINT)]
        ref = reference_lib.load_reference(config.reference)
        self.reference = ref
        self._ref_qadr = np.array([m.jnt_qposadr[jid(n)] for n in ref.joint_names])
        self._ref_dadr = np.array([m.jnt_dofadr[jid(n)] for n in ref.joint_names])
        self._metric_dadr = np.array([m.jnt_dofadr[jid(n)] for n in model_lib.METRIC_JOINTS])
        self._metric_qadr = np.array([m.jnt_qposadr[jid(n)] for n in model_lib.METRIC_JOINTS])
        knees = [jid(f"knee_angle_{side}") for side in "rl"]
        self._knee_qadr = np.array([m.jnt_qposadr[j] for j in knees])
        # MuJoCo activates a joint limit once the distance to it is below the joint's margin.
        self._knee_stop = np.array([m.jnt_range[j, 1] - m.jnt_margin[j] for j in knees], np.float32)
        self._rho = float(ref.speed_scale(config.target_speed))
        self._period = float(ref.period)
        self._table = reference_lib.make_reference_table(m, ref, num_phases=200)
        self._ee_ids = np.array([m.body(b).id for b in reference_lib.END_EFFECTOR_BODIES])
        self._facing_inv = _quat_conj(reference_lib.facing_quat(m))
        groups = model_lib.contact_sensor_slices(m)
        self._contact_adr = [groups[g] for g in model_lib.CONTACT_GROUPS]
        self.body_weight = float(m.body_mass.sum() * -m.opt.gravity[2])
        self._agent_actions = {"human": np.arange(len(model_lib.MUSCLES))}
        if config.exo:
            self._agent_actions["exo"] = np.array([len(model_lib.MUSCLES)])

    # brax Env API.
    @property
    def observation_size(self):
        return {"state": (self._state_size,), "critic": (self._critic_size,)}

    @property
    def _state_size(self) -> int:
        return OBS_SIZE + (2 if self.config.observe_heading else 0)

    @property
    def _critic_size(self) -> int:
        return sum(size for _, size in self.observation_layout()["critic"])

    def observation_layout(self, config: EnvConfig | None = None) -> dict[str, tuple[tuple[str, int], ...]]:
        """Each observation's named segments in order (`observation_layout`) under this env's config, or
        under `config` (a transfer source's) with this env's reference."""
        return observation_layout(self.config if config is None else config, len(self.reference.joint_names))

    @property
    def action_size(self) -> int:
        return len(model_lib.MUSCLES) + (1 if self.config.exo else 0)

    @property
    def backend(self) -> str:
        return "mjx"

    @property
    def agent_actions(self) -> dict[str, np.ndarray]:
        """Indices of each agent's outputs in the flat action vector."""
        return self._agent_actions

    @property
    def dt(self) -> float:
        return self.config.ctrl_dt

    @property
    def cycle_time(self) -> float:
        """One gait cycle (s) at the target speed."""
        return self._period / self._rho

    def mirror_maps(self) -> dict:
        """Left-right mirror maps of `obs["state"]` and of each mirrored actor's action
        (`symmetry`): `{"obs": SignedPermutation, "actions": {"human": SignedPermutation}}`. The exo
        (right ankle only) has no mirror image, so its actor has none."""
        mirror = symmetry.ModelMirror(self.mj_model)
        return {
            "obs": symmetry.observation_map(mirror, observe_heading=self.config.observe_heading),
            "actions": {"human": symmetry.human_action_map()},
        }

    def phase(self, data) -> jax.Array:
        """Gait phase in [0, 1). The start phase is encoded as the start time, so auto-reset restores it."""
        return jnp.mod(data.time * self._rho / self._period, 1.0)

    def make_data(self) -> mjx.Data:
        """One env's zero `mjx.Data` (traceable; vmap it for a batch)."""
        if self.impl == "warp":
            naconmax = self.max_contacts * (self._num_envs or self.config.warp_max_envs)
            return mjx.make_data(self.mj_model, impl="warp", naconmax=naconmax,
                                 njmax=self.max_constraint_rows)
        return mjx.make_data(self.sys)

    @contextlib.contextmanager
    def sized_for(self, num_envs: int):
        """While tracing a reset of `num_envs` envs: size impl="warp"'s shared contact buffer for them."""
        previous, self._num_envs = self._num_envs, int(num_envs)
        try:
            yield
        finally:
            self._num_envs = previous

    def reset(self, rng: jax.Array) -> State:
        """Reference-state initialization at a uniformly random phase, activations at 0."""
        phase0 = jax.random.uniform(rng, ())
        qpos = self._table.qpos_at(phase0)
        qpos = qpos.at[0].set(0.0)  # start every episode at x = 0
        qvel = self._table.qvel_at(phase0) * self._rho  # the table is at the reference's own speed
        data = self.make_data()
        data = data.replace(
            qpos=qpos.astype(data.qpos.dtype),
            qvel=qvel.astype(data.qvel.dtype),
            time=jnp.asarray(phase0 * self._period / self._rho, data.time.dtype),
        )
        data = mjx.forward(self.sys, data)
        # Auto-reset restores the first state and keeps info, so the start time stays the episode's.
        info = {"start_time": data.time}
        # Kept through auto-reset like start_time; PPO sets them before or after each rollout.
        info.update({k: jnp.asarray(v, jnp.float32) for k, v in self.schedule_start.items()})
        termination = None
        if self.config.critic_obs == "termination":  # no lag yet: the episode starts here
            tolerance = info.get("max_joint_error", self.config.max_joint_error)
            termination = jnp.stack([0.0, self._rule_error(self.joint_errors(data)), tolerance])
        obs = self._observation(data, jnp.zeros(()), termination)
        zero = jnp.zeros(())
        metrics = {f"reward/{k}": zero for k in self.config.reward.weights}
        metrics.update({"nan": zero, "fell": zero, "off_reference": zero, "lag_off": zero,
                        "forward_speed": zero})
        metrics.update({"joint_error": zero, "pelvis_lag": zero, "knee_stop": zero, "exo_torque": zero,
                        "reward": zero})
        return State(data, obs, zero, zero, metrics, info)

    def training_schedule(self, env_steps: jax.Array) -> dict[str, jax.Array]:
        """Info entries that training sets before each rollout, after `env_steps` env steps of the run
        (`ppo.make_ppo`): a linear curriculum's joint-error tolerance and the imposed push's weight
        (`assist_peak`), where the config has them."""
        cfg = self.config
        steps = jnp.asarray(env_steps, jnp.float32)
        out = {}
        if cfg.max_joint_error_start is not None and cfg.curriculum_min_length is None:
            done = jnp.clip(steps / cfg.curriculum_steps, 0.0, 1.0)
            limit = cfg.max_joint_error_start + (cfg.max_joint_error - cfg.max_joint_error_start) * done
            out["max_joint_error"] = limit.astype(jnp.float32)
        if cfg.assist_peak:
            faded = jnp.clip((steps - cfg.assist_hold) / cfg.assist_fade, 0.0, 1.0)
            out["assist"] = (1.0 - faded).astype(jnp.float32)
        return out

    @property
    def schedule_start(self) -> dict[str, float]:
        """The info entries a curriculum moves in training, as a fresh env holds them: the final
        tolerance (what evaluation applies) for a linear curriculum, whose values PPO sets before each
        rollout, and the start for an adaptive one, which PPO moves after each; the imposed push's weight
        at 0. Checkpoints record them."""
        cfg = self.config
        out = {}
        if cfg.max_joint_error_start is not None:
            adaptive = cfg.curriculum_min_length is not None
            out["max_joint_error"] = cfg.max_joint_error_start if adaptive else cfg.max_joint_error
        if cfg.assist_peak:
            out["assist"] = 0.0  # evaluation: no imposed push
        return out

    def adapt_schedule(
        self, info: dict, termination_rate: jax.Array, env_steps: int
    ) -> dict[str, jax.Array]:
        """The adaptive curriculum's next tolerance, after a rollout of `env_steps` env steps (all envs)
        whose share of steps that ended an episode was `termination_rate`; nothing without one."""
        cfg = self.config
        if cfg.max_joint_error_start is None or cfg.curriculum_min_length is None:
            return {}
        start, final = cfg.max_joint_error_start, cfg.max_joint_error
        move = (final - start) * env_steps / cfg.curriculum_steps
        holds = termination_rate * cfg.curriculum_min_length <= 1.0
        limit = jnp.mean(info["max_joint_error"]) + jnp.where(holds, move, -move)
        limit = jnp.clip(limit, min(start, final), max(start, final))
        return {"max_joint_error": limit.astype(jnp.float32)}

    def step(self, state: State, action: jax.Array) -> State:
        action = self.assisted(state, action)
        data, nan, _ = self._advance(state.pipeline_state, action, record=False)
        return self._finish(state, data, action, nan)

    def step_with_trace(self, state: State, action: jax.Array) -> tuple[State, Trace]:
        """`step`, plus physics-rate samples for the gait metrics (evaluation)."""
        action = self.assisted(state, action)
        data, nan, trace = self._advance(state.pipeline_state, action, record=True)
        return self._finish(state, data, action, nan), trace

    def assisted(self, state: State, action: jax.Array) -> jax.Array:
        """`action` with the imposed push (`assist_peak` x the weight in `state.info["assist"]`, the
        push-off profile at the phase the control step starts from) added to the exo's command, clipped
        to its range; unchanged without an assist. The exo command then observed is this sum."""
        if not self.config.assist_peak:
            return action
        phase = self.phase(state.pipeline_state)
        push = state.info["assist"] * pushoff_torque(phase, self.config.assist_peak)
        i = self._agent_actions["exo"][0]
        # ctrl = (a - 1) / 2 and torque = ctrl x gear, so a torque t moves the action by 2 t / gear.
        exo = jnp.clip(action[i], -1.0, 1.0) + 2.0 * push / model_lib.EXO_PEAK_TORQUE
        return action.at[i].set(jnp.clip(exo, -1.0, 1.0).astype(action.dtype))

    # Internals.
    def _ctrl(self, action: jax.Array) -> jax.Array:
        action = jnp.clip(action, -1.0, 1.0)
        ctrl = jnp.zeros(self.sys.nu, action.dtype)
        ctrl = ctrl.at[self._muscle_ids].set((action[self._agent_actions["human"]] + 1.0) / 2.0)
        if self.config.exo:
            ctrl = ctrl.at[self._exo_id].set((action[self._agent_actions["exo"][0]] - 1.0) / 2.0)
        return ctrl

    # What one substep hands the next: every other Data field is recomputed from these (and ctrl).
    CARRIED_FIELDS = ("qpos", "qvel", "act", "qacc_warmstart")

    def _advance(self, data, action, record: bool):
        """n_substeps physics steps. A substep that turns an env non-finite is undone in the fields the
        next substep reads (`CARRIED_FIELDS`), so a NaN never reaches the batch's solver loops; once the
        control step ends, such an env returns whole to where its control step began, and its episode
        ends with metrics['nan'] = 1."""
        data = data.replace(ctrl=self._ctrl(action).astype(data.ctrl.dtype))
        start = data

        def substep(carry, _):
            d, bad = carry
            nd = mjx.step(self.sys, d)
            ok = jnp.all(jnp.stack([jnp.isfinite(getattr(nd, f)).all() for f in self.CARRIED_FIELDS]))
            nd = self._keep_finite(nd, d, ok)
            return (nd, bad | ~ok), (self._sample(nd) if record else None)

        data, bad, trace = self._substeps(substep, data, record)
        # One whole-Data select per control step, not per substep (not tree.map: MJX-Warp's contact
        # buffers are shared by all envs).
        return data.where(bad, start), bad, trace

    def _keep_finite(self, new, old, ok):
        """`new` with the carried fields of `old` where not `ok`."""
        kept = {f: jnp.where(ok, getattr(new, f), getattr(old, f)) for f in self.CARRIED_FIELDS}
        return new.replace(**kept)

    def _substeps(self, substep, data, record: bool):
        k, n = self.config.record_every, self.config.n_substeps
        if not record:
            (data, bad), _ = jax.lax.scan(substep, (data, jnp.array(False)), None, length=n)
            return data, bad, None
        # Record every k-th substep: an outer scan over samples, an inner one over k substeps.
        def block(carry, _):
            carry, samples = jax.lax.scan(substep, carry, None, length=k)
            return carry, jax.tree.map(lambda x: x[-1], samples)

        (data, bad), trace = jax.lax.scan(block, (data, jnp.array(False)), None, length=n // k)
        rest = n - (n // k) * k
        if rest:
            (data, bad), _ = jax.lax.scan(substep, (data, bad), None, length=rest)
        return data, bad, trace

    def _contact_forces(self, data) -> jax.Array:
        """Normal force (N) of foot_l, toes_l, foot_r, toes_r from the contact sensors."""
        return jnp.stack([data.sensordata[adr].sum() for adr in self._contact_adr])

    def _exo_torque(self, data) -> jax.Array:
        """Exo torque at the ankle (N·m): actuator force (ctrl units) times the gear."""
        if not self.config.exo:
            return jnp.zeros(())
        return data.actuator_force[self._exo_id] * self.mj_model.actuator_gear[self._exo_id, 0]

    def _sample(self, data) -> Trace:
        f = self._contact_forces(data)
        exo = self._exo_torque(data)
        return Trace(
            contact=jnp.stack([f[0] + f[1], f[2] + f[3]]),
            angles=data.qpos[self._metric_qadr].reshape(2, 3),
            exo_torque=exo,
            pelvis_pos=data.qpos[:3],
        )

    def _pelvis_euler(self, data) -> jax.Array:
        """Pelvis (roll, pitch, yaw) in the reference convention R = Rz(yaw) Ry(pitch) Rx(roll)."""
        q = reference_lib.quat_mul(data.qpos[3:7], jnp.asarray(self._facing_inv, data.qpos.dtype))
        w, x, y, z = q[0], q[1], q[2], q[3]
        roll = jnp.arctan2(2 * (w * x + y * z), 1 - 2 * (x * x + y * y))
        pitch = jnp.arcsin(jnp.clip(2 * (w * y - z * x), -1.0, 1.0))
        yaw = jnp.arctan2(2 * (w * z + x * y), 1 - 2 * (y * y + z * z))
        return jnp.stack([roll, pitch, yaw])

    def _observation(self, data, exo_cmd, termination=None) -> dict[str, jax.Array]:
        """`termination`: (pelvis lag, rule error, tolerance), read only by critic_obs="termination"."""
        euler = self._pelvis_euler(data)
        c, s = jnp.cos(euler[2]), jnp.sin(euler[2])
        v = data.qvel[:3]
        v_heading = jnp.stack([c * v[0] + s * v[1], -s * v[0] + c * v[1], v[2]])
        phase = self.phase(data)
        contact = self._contact_forces(data) / self.body_weight
        heading = [jnp.stack([c, s])] if self.config.observe_heading else []
        state = jnp.concatenate(
            [
                data.qpos[self._leg_qadr],
                data.qvel[self._leg_dadr],
                data.qpos[2:3],
                euler[:2],
                v_heading,
                data.qvel[3:6],
                data.act,  # the 26 muscles are the only actuators with activation dynamics
                contact,
                jnp.stack([jnp.cos(2 * jnp.pi * phase), jnp.sin(2 * jnp.pi * phase)]),
                *heading,
            ]
        )
        state = jnp.nan_to_num(state.astype(jnp.float32), posinf=0.0, neginf=0.0)
        critic = [state]
        if self.config.critic_obs in PRIVILEGED:
            critic += [self.reference.qpos(phase), self.strength(), jnp.reshape(exo_cmd, (1,))]
        if self.config.critic_obs == "termination":
            critic.append(termination)
        return {"state": state, "critic": jnp.concatenate([c.astype(jnp.float32) for c in critic])}

    def joint_errors(self, data, phase=None) -> jax.Array:
        """Angle minus reference angle of the tracked leg joints (`reference.joint_names`, rad): what
        termination reads (`reward_terms`) and `benchmarks.termination` reports."""
        phase = self.phase(data) if phase is None else phase
        return data.qpos[self._ref_qadr] - self.reference.qpos(phase)

    def tracked_angles(self, data, phase=None) -> tuple[jax.Array, jax.Array]:
        """(q, q_ref) of eq. 4a (rad): the reference's joints (`reference.joint_names`), then pelvis list and
        tilt, the order of `reward.QPOS_TERMS`."""
        phase = self.phase(data) if phase is None else phase
        q = jnp.concatenate([data.qpos[self._ref_qadr], self._pelvis_euler(data)[:2]])
        q_ref = jnp.concatenate([self.reference.qpos(phase), self.reference.pelvis_euler(phase)[:2]])
        return q, q_ref

    def knee_stop(self, data) -> jax.Array:
        """Share of the two knees whose extension limit (0 rad) is active: a policy that walks on locked
        knees reads 1 (`benchmarks.limits` measures the forces; this is the cheap per-step flag)."""
        return jnp.mean((data.qpos[self._knee_qadr] > self._knee_stop).astype(jnp.float32))

    def reward_terms(self, data, prev_act) -> tuple[dict[str, jax.Array], jax.Array]:
        """Unweighted eq. 4 terms at `data` (activations compared with `prev_act`) and the leg-joint error
        that termination reads (`EnvConfig.termination`: RMS or largest)."""
        phase = self.phase(data)
        q, q_ref = self.tracked_angles(data, phase)
        qd = jnp.concatenate([data.qvel[self._ref_dadr], data.qvel[0:1]])
        qd_ref = jnp.concatenate(
            [self.reference.qvel(phase), self.reference.pelvis_forward_velocity(phase)[None]]
        )
        p = data.xpos[self._ee_ids] - data.qpos[None, :3]
        p_ref = self._table.ee_at(phase, frame="pelvis")
        terms = reward_lib.compute_reward_terms(
            self.config.reward, q=q, q_ref=q_ref, qd=qd, qd_ref=qd_ref, rho=self._rho, p=p, p_ref=p_ref,
            act=data.act, prev_act=prev_act, dt=self.config.ctrl_dt,
        )
        # `joint_errors`, from the angles already read.
        return terms, self._rule_error((q - q_ref)[: len(self._ref_qadr)])

    def _rule_error(self, errors: jax.Array) -> jax.Array:
        """What the termination rule compares with its tolerance: the largest or the RMS joint error."""
        if self.config.termination == "any":
            return jnp.max(jnp.abs(errors))
        return jnp.sqrt(jnp.mean(jnp.square(errors)))

    def _finish(self, state: State, data, action, nan) -> State:
        cfg = self.config
        terms, joint_err = self.reward_terms(data, state.pipeline_state.act)
        reward = reward_lib.combine(cfg.reward, terms)
        fell = data.qpos[2] < cfg.min_pelvis_height
        tolerance = state.info.get("max_joint_error", cfg.max_joint_error)
        off = joint_err > tolerance
        lag = cfg.target_speed * (data.time - state.info["start_time"]) - data.qpos[0]
        lag_off = jnp.zeros((), bool)
        if cfg.max_pelvis_lag is not None:
            lag_off = jnp.abs(lag) > cfg.max_pelvis_lag
            off = off | lag_off
        if cfg.termination_grace > 0:
            waiting = data.time - state.info["start_time"] < cfg.termination_grace
            off, lag_off = off & ~waiting, lag_off & ~waiting
        done = fell | off | nan
        reward = jnp.where(nan, 0.0, reward)
        exo_cmd = self._ctrl(action)[self._exo_id] if cfg.exo else jnp.zeros(())
        obs = self._observation(data, exo_cmd, jnp.stack([lag, joint_err, jnp.asarray(tolerance, lag.dtype)]))
        metrics = {f"reward/{k}": jnp.where(nan, 0.0, v) for k, v in terms.items()}
        metrics.update(
            nan=nan.astype(jnp.float32),
            fell=fell.astype(jnp.float32),
            off_reference=off.astype(jnp.float32),
            lag_off=lag_off.astype(jnp.float32),  # the share of off_reference that the lag rule ended
            forward_speed=data.qvel[0],
            joint_error=joint_err,
            pelvis_lag=lag.astype(jnp.float32),
            knee_stop=self.knee_stop(data),
            exo_torque=self._exo_torque(data),
            reward=reward.astype(jnp.float32),  # brax's training loop expects the total here
        )
        return state.replace(
            pipeline_state=data, obs=obs, reward=reward.astype(jnp.float32),
            done=done.astype(jnp.float32), metrics=metrics,
        )

    # Weakness as a batched model parameter: the fields a strength changes, all that a batch of
    # strengths needs to batch.
    STRENGTH_FIELDS = model_lib.STRENGTH_FIELDS

    def strength(self) -> jax.Array:
        """`[26]` per-muscle strength scale (`model.MUSCLES` order) of the model this env is traced against:
        `self.sys`, which the randomization wrappers and `evaluate.vmap_strengths` swap for
        `with_strength` models. The privileged critic observes it."""
        return model_lib.read_strength(self.sys.actuator_gainprm, self._full_gainprm, self._muscle_ids)

    def with_strength(self, alpha) -> mjx.Model:
        """This env's mjx.Model at right-leg strength `alpha` of full strength, whatever the env's own
        `config.alpha` (traceable: vmap it over alphas)."""
        scale = model_lib.right_leg_scale(alpha, jnp)
        return model_lib.apply_strength(self.sys, self._full_gainprm, self._full_biasprm, scale,
                                        self._muscle_ids)

    def strength_randomization(self, alphas):
        """A brax `randomization_fn` giving env i the right-leg strength alphas[i] (`[num_envs]`)."""
        if not isinstance(alphas, jax.core.Tracer):  # traced ones (mjx_gait.batched) are checked there
            for a in np.asarray(alphas).ravel():
                model_lib._check_alpha(a, "right leg")
        alphas = jnp.asarray(alphas, jnp.float32)

        def randomize(sys):
            del sys
            # Batch only the strength fields (vmap of `with_strength` would broadcast every field).
            batched = jax.vmap(self.with_strength)(alphas)
            fields = {f: getattr(batched, f) for f in self.STRENGTH_FIELDS}
            in_axes = jax.tree.map(lambda _: None, self.sys).replace(**dict.fromkeys(fields, 0))
            return self.sys.replace(**fields), in_axes

        return randomize


def _quat_conj(q) -> np.ndarray:
    q = np.asarray(q, dtype=np.float64)
    return np.array([q[0], -q[1], -q[2], -q[3]])


def make_env(*, exo: bool = False, alpha: float | Mapping[str, float] = 1.0, **options) -> GaitEnv:
    """The gait env (a brax `Env`); `options` are `EnvConfig` fields."""
    allowed = {f.name for f in dataclasses.fields(EnvConfig)} - {"exo", "alpha"}
    unknown = sorted(set(options) - allowed)
    if unknown:
        raise ValueError(f"unknown env option(s) {unknown}; allowed: {sorted(allowed)}")
    return GaitEnv(EnvConfig(exo=exo, alpha=alpha, **options))


def per_env_capacity(m: mujoco.MjModel) -> tuple[int, int]:
    """(contacts, constraint rows) one env can have: MJX-JAX's fixed contact count and a bound on the
    rows, which size MJX-Warp's buffers (`naconmax` is contacts x envs, `njmax` the rows)."""
    contacts = int(mjx.make_data(m, impl="jax", device=jax.devices("cpu")[0])._impl.contact.dist.shape[0])
    return contacts, constraint_rows_bound(m, contacts)


def constraint_rows_bound(m: mujoco.MjModel, max_contacts: int) -> int:
    """Most constraint rows one env can have: equalities, limits, friction loss and every contact."""
    eq_rows = {mujoco.mjtEq.mjEQ_CONNECT: 3, mujoco.mjtEq.mjEQ_WELD: 6, mujoco.mjtEq.mjEQ_JOINT: 1,
               mujoco.mjtEq.mjEQ_TENDON: 1}
    rows = sum(eq_rows.get(mujoco.mjtEq(t), 6) for t in m.eq_type)
    rows += int(m.jnt_limited.sum() + m.tendon_limited.sum() + (m.dof_frictionloss > 0).sum())
    rows += int((m.tendon_frictionloss > 0).sum())
    condim = int(max(m.geom_condim.max(initial=1), m.pair_dim.max(initial=1)))
    per_contact = condim if m.opt.cone == mujoco.mjtCone.mjCONE_ELLIPTIC else max(1, 2 * (condim - 1))
    return rows + max_contacts * per_contact

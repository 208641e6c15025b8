"""Data-parallel PPO: one run's envs split over all devices, of one host or several, with `jax.shard_map`.

References: JAX's `shard_map` and "Distributed arrays and automatic parallelization" guides (`Mesh`,
`NamedSharding`, `PartitionSpec`) and its multi-process guide (`jax.distributed.initialize`); Brax
`brax/training/agents/ppo/train.py`, which does the same with `pmap` and `pmap_axis_name`.

`make_data_parallel_ppo(env, config, n_devices) -> (init_fn, update_fn)` is a drop-in for `ppo.make_ppo`:
- The mesh is one axis, `AXIS` ("data"), over the first `n_devices` of `jax.devices()` (default: all).
- `TrainState.env_state` is a global array sharded over the mesh on its env axis: each device holds and
  steps `num_envs / n_devices` envs. Everything else (params, Adam state, normalizer, rng, counters) is
  replicated. `config.num_envs` and `config.minibatch_size` stay global: with the same config, a run on
  N devices trains on the same batch as on one.
- `update_fn` runs `ppo`'s update on each device's envs with `axis_name=AXIS`: gradients, advantage
  normalization, normalizer statistics and metrics are averaged over devices, and each env's random draws
  come from its global env id, so the result does not depend on the split (see "Caveats").
- `n_devices=1` returns `ppo.make_ppo`'s functions unchanged.

Checkpoints: the state is an ordinary pytree of global `jax.Array`s, so `checkpoint.Checkpointer.save`
(orbax) writes it as is, each device its shard; on one host `jax.device_get(state)` gathers it. A state
restored onto one device (what `Checkpointer.restore` gives) or built elsewhere is put onto the mesh with
`shard_state(state, mesh)`; `update_fn` needs that, since a jitted computation refuses arrays committed
to other devices. The saved values do not depend on `n_devices`: a run can resume on another count.

Single host (one process, all of its GPUs):

    init_fn, update_fn = make_data_parallel_ppo(env, config)   # or n_devices=N for the first N
    state = init_fn(jax.random.PRNGKey(seed))
    state, metrics = update_fn(state)

Several hosts: start the same program, with the same config and seed, once per host (one process per host
driving all of its local GPUs), and call `jax.distributed.initialize()` before any other JAX call. Under
SLURM or Open MPI it reads the job layout itself; otherwise pass it, e.g. on host i of H:

    jax.distributed.initialize(coordinator_address="host0:1234", num_processes=H, process_id=i)

`jax.devices()` then lists the GPUs of all hosts, the mesh spans them and `update_fn`'s averages are
global; nothing else changes. Every process must make the same calls in the same order (init, every
update, every checkpoint save: orbax coordinates the write). Metrics and the replicated leaves are
readable on every process (`jax.device_get`); let process 0 alone (`jax.process_index() == 0`) write logs.
`env_state` is not fully addressable on any one process: to gather it use
`jax.experimental.multihost_utils.process_allgather`. To restore a checkpoint across hosts, restore
straight into the mesh sharding, i.e. with `state_shardings(template, mesh)` as the target shardings
(`checkpoint.Checkpointer.restore` restores onto one local device, which suits one host only).

Caveats:
- Each device shuffles its own samples, so a minibatch is `minibatch_size / n_devices` samples from each
  device rather than a uniform draw from the whole batch. With one minibatch per epoch (minibatch_size ==
  num_envs * unroll_length) N devices reproduce one device up to float summation order; with several,
  the updates are statistically equivalent but not the same numbers.
- The pair is not `jax.vmap`-able over seeds (`ppo.make_ppo`'s is): vmap a single-device run instead.
- `update_fn` takes only the state; the axis name is fixed by the mesh.
- No `randomization_fn` (per-env systems, e.g. `GaitEnv.strength_randomization`) with several devices:
  brax's wrapper holds all envs' systems as one constant, and each device would need its own slice.
"""

from collections.abc import Callable

import jax
import numpy as np
from brax.envs.base import Env
from jax.sharding import AxisType, Mesh, NamedSharding
from jax.sharding import PartitionSpec as P

from mjx_gait import ppo

AXIS = "data"
"""The mesh axis the envs are split over; `ppo`'s update averages over it."""


def make_mesh(n_devices: int | None = None) -> Mesh:
    """A 1-D mesh over the first `n_devices` of `jax.devices()` (all hosts' devices; default: all)."""
    available = jax.device_count()
    n_devices = available if n_devices is None else _positive_int(n_devices)
    if n_devices > available:
        raise ValueError(
            f"n_devices={n_devices} but only {available} {jax.default_backend()} devices are available"
        )
    if jax.process_count() > 1 and n_devices != available:
        # A mesh over a subset could leave some processes without a device, which then cannot take part.
        raise ValueError(
            f"n_devices={n_devices}: with {jax.process_count()} processes, the mesh must span all "
            f"{available} devices"
        )
    # Auto axes (not Explicit, `jax.make_mesh`'s default): ppo's update is written without sharding types.
    return Mesh(np.asarray(jax.devices()[:n_devices]), (AXIS,), axis_types=(AxisType.Auto,))


def _positive_int(n_devices) -> int:
    if isinstance(n_devices, bool) or not isinstance(n_devices, int | np.integer) or n_devices <= 0:
        raise ValueError(f"n_devices={n_devices!r}; must be a positive int")
    return int(n_devices)


def _state_specs() -> ppo.TrainState:
    """PartitionSpecs, as a TrainState prefix: env state split on the env axis, the rest replicated."""
    return ppo.TrainState(
        params=P(), opt_state=P(), normalizer=P(), env_state=P(AXIS), rng=P(), iteration=P(), env_steps=P(),
        learning_rate=P(),
    )


def state_shardings(state: ppo.TrainState, mesh: Mesh) -> ppo.TrainState:
    """A NamedSharding per leaf of `state` (arrays or ShapeDtypeStructs): the data-parallel layout."""
    return jax.tree.map(
        lambda sharding, subtree: jax.tree.map(lambda _: sharding, subtree),
        _state_sharding_prefix(mesh),
        state,
        is_leaf=_is_sharding,
    )


def shard_state(state: ppo.TrainState, mesh: Mesh) -> ppo.TrainState:
    """`state` (e.g. restored onto one device) placed in the data-parallel layout on `mesh`.

    A no-op for leaves already there. Under several processes every process must pass the same full value
    of the leaves it moves (e.g. each restored the same checkpoint; `jax.device_put` checks).
    """
    return _put(state, state_shardings(state, mesh))


def _put(tree, shardings):
    """`jax.device_put`, also of one process's committed arrays (e.g. restored) onto a mesh of several.

    Multi-controller JAX moves host values (numpy, uncommitted arrays), the same on every process, onto
    another process's devices, but not arrays committed to a local device: those go through the host.
    """

    def host_value(x):
        if (
            jax.process_count() > 1
            and isinstance(x, jax.Array)
            and not isinstance(x, jax.core.Tracer)
            and x.is_fully_addressable
            and not jax.dtypes.issubdtype(x.dtype, jax.dtypes.extended)  # typed PRNG keys have no numpy
        ):
            return np.asarray(x)
        return x

    return jax.device_put(jax.tree.map(host_value, tree), shardings)


def _state_sharding_prefix(mesh: Mesh) -> ppo.TrainState:
    return jax.tree.map(lambda spec: NamedSharding(mesh, spec), _state_specs(), is_leaf=_is_spec)


def _is_spec(x) -> bool:
    return isinstance(x, P)


def _is_sharding(x) -> bool:
    return isinstance(x, NamedSharding)


def make_data_parallel_ppo(
    env: Env,
    config: ppo.PPOConfig,
    n_devices: int | None = None,
    randomization_fn: Callable | None = None,
    *,
    episode_length: int | None = None,
) -> tuple[Callable[..., ppo.TrainState], Callable[..., tuple[ppo.TrainState, ppo.Metrics]]]:
    """`ppo.make_ppo`'s `(init_fn, update_fn)`, with the `config.num_envs` envs split over `n_devices`.

    `init_fn(rng, params=None, normalizer=None) -> TrainState`, as `ppo.make_ppo`'s, with the same
    values, laid out over the mesh (`state_shardings`). `update_fn(state) -> (state, metrics)`: one
    iteration over all devices; `state` must be in that layout (`shard_state`), as `init_fn` and
    `update_fn` return it. `update_fn` is jitted (`.lower` works); `init_fn` calls a jitted function
    (`jax.eval_shape` works). `n_devices` defaults to all devices; 1 returns `ppo.make_ppo`'s pair.
    `episode_length`: as `ppo.make_ppo`'s.
    Raises ValueError unless `n_devices` divides `config.num_envs` and `config.minibatch_size` and that
    many devices are available, and for a `randomization_fn` with `n_devices > 1` (not supported yet).
    """
    n_devices = jax.device_count() if n_devices is None else _positive_int(n_devices)
    # Checked before the device count, so the message names the config whatever the machine.
    for name in ("num_envs", "minibatch_size"):
        value = getattr(config, name)
        if value % n_devices:
            raise ValueError(
                f"{name}={value} is not divisible by n_devices={n_devices}: each device must get the "
                f"same share"
            )
    if randomization_fn is not None and n_devices > 1:
        # brax's DomainRandomizationVmapWrapper builds the systems of all envs once, as a constant that
        # every device would see whole; picking each device's slice needs a change in ppo's wrapping.
        raise ValueError(
            f"randomization_fn with n_devices={n_devices} is not supported: per-env systems cannot be split "
            f"over devices yet; use n_devices=1"
        )
    mesh = make_mesh(n_devices)
    single_init, single_update = ppo.make_ppo(env, config, randomization_fn, episode_length=episode_length)
    if mesh.size == 1:
        return single_init, single_update

    # With the env state's output sharding, XLA splits the batched reset along the env axis (each device
    # resets its own envs); the values are the single-device init's (keys are split for all num_envs).
    sharded_init = jax.jit(single_init, out_shardings=_state_sharding_prefix(mesh))
    replicated = NamedSharding(mesh, P())

    def init_fn(rng: jax.Array, params=None, normalizer=None) -> ppo.TrainState:
        # Given trees are often committed to one device (restored networks); the mesh needs them on all.
        return sharded_init(*_put((rng, params, normalizer), replicated))

    specs = _state_specs()
    # check_vma=False: pmap's semantics, without device-variance types. MJX's solver loops start their
    # carries from constants (device-invariant) and end them device-varying, which the type check
    # rejects. ppo's update needs no types: it pmeans the gradients, so the replicated outputs agree on
    # every device (tests/test_distributed.py compares gradient norms with one device's).
    update_fn = jax.jit(
        jax.shard_map(
            lambda state: single_update(state, axis_name=AXIS),
            mesh=mesh,
            in_specs=(specs,),
            out_specs=(specs, P()),
            check_vma=False,
        )
    )
    return init_fn, update_fn

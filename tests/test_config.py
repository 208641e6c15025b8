"""The run-config layout: one source per knob, and stored configs of the older layout read by `migrate`.

The fixtures of the old layout are the committed runs' run_config.json (written before issue 15: with
`ppo.episode_length`, the network fields in `ppo` and `env.model.timestep`): results/baseline_311 and its
initialization results/baseline_paper_rules (saved before `max_pelvis_lag` existed). Their checkpoints
hold the same layout.
"""

import copy
import dataclasses
import json
from pathlib import Path

import pytest

from mjx_gait import checkpoint, config, ppo, train

RESULTS = Path(__file__).resolve().parents[1] / "results"
RUNS = [RESULTS / name for name in ("baseline_311", "baseline_paper_rules") if (RESULTS / name).is_dir()]
NETWORK_FIELDS = ("actor_hidden_sizes", "critic_hidden_sizes", "activation", "log_std_init", "squash_mean")

pytestmark = pytest.mark.skipif(not RUNS, reason="no committed run")


@pytest.fixture(params=RUNS, ids=lambda path: path.name)
def run_dir(request):
    return request.param


@pytest.fixture
def old(run_dir):
    data = json.loads((run_dir / checkpoint.RUN_CONFIG).read_text())
    assert "episode_length" in data["ppo"] and "timestep" in data["env"]["model"]  # the old layout
    assert set(NETWORK_FIELDS) <= set(data["ppo"]) and "network" not in data["ppo"]
    return data


def _renamed(name: str) -> str:
    for before, after in config.MOVED_FIELDS.items():
        if name == before or name.startswith(before + "."):
            return after + name[len(before):]
    return name


def test_old_layout_is_read_with_identical_values(old):
    untouched = copy.deepcopy(old)
    run = config.run_config_from_dict(old)
    assert old == untouched  # migrate works on a copy
    new = config.to_dict(run)
    assert new["env"]["episode_length"] == old["ppo"]["episode_length"] == 1000
    assert new["ppo"]["network"] == {
        **{name: old["ppo"][name] for name in NETWORK_FIELDS}, "initial_mean": {}, "agent_log_std_init": {}
    }  # the two added since, at their defaults: SB3's start, as those runs had
    assert run.ppo.network.log_std_init == -1.0 and run.ppo.network.actor_hidden_sizes["exo"] == (32, 8)
    assert "episode_length" not in new["ppo"] and "timestep" not in new["env"]["model"]
    assert new["env"]["sim_dt"] == old["env"]["model"]["timestep"]  # the step the run was simulated at
    # Every stored value is where its field now lives, unchanged; fields added since take their defaults.
    expected = {_renamed(name): value for name, value in config.flatten(old).items()}
    flat = config.flatten(new)
    assert {name: flat.get(name) for name in expected} == expected
    added = set(flat) - set(expected)
    defaults = {"env.max_pelvis_lag": None, "ppo.network.initial_mean": {}}
    defaults.update({"env.max_joint_error_start": None, "env.curriculum_steps": 0,
                     "env.curriculum_min_length": None})
    defaults["ppo.network.agent_log_std_init"] = {}
    defaults.update({"ppo.desired_kl": None, "ppo.min_learning_rate": 1e-5, "ppo.max_learning_rate": 1e-2})
    defaults["ppo.mirror_coef"] = 0.0
    defaults["keep_every"] = None
    defaults["ppo.kl_per_agent"] = False
    defaults["env.reward.effort"] = 0.0
    defaults["env.termination_grace"] = 0.0
    defaults.update({"env.assist_peak": 0.0, "env.assist_hold": 0, "env.assist_fade": 0})
    assert added <= set(defaults) and all(flat[name] == defaults[name] for name in added)
    # Today's layout passes through unchanged and round-trips.
    assert config.migrate(new) == new
    assert config.run_config_from_dict(json.loads(json.dumps(new))) == run


def test_old_layout_resumes_with_the_command_that_trained_it(old, run_dir):
    # `python -m mjx_gait.train --preset walk [--env max_pelvis_lag=0.5] --resume` on a GPU (impl warp);
    # the --init-checkpoint of a resumed run is not compared.
    argv = ["--preset", "walk", "--impl", "warp", "--resume"]
    if old["env"].get("max_pelvis_lag") is not None:
        argv += ["--env", f"max_pelvis_lag={old['env']['max_pelvis_lag']}"]
    args = train.build_parser().parse_args(argv)
    requested = train._make_run_config(args, train._ppo_config(args, None), "baseline", 1.0, False, None)
    assert requested.env.episode_length == config.PRESET_EPISODE_LENGTHS["walk"] == 1000
    assert config.resume_differences(old, requested) == []
    stored = checkpoint.read_run_config(run_dir)  # the checkpoint's copy, in the old layout too
    assert "actor_hidden_sizes" in stored["ppo"]
    assert config.resume_differences(stored, requested) == []
    assert train.check_run_dir(run_dir, requested, resume=True, overwrite=False) is True
    # A real difference is still named, in today's layout.
    network = dataclasses.replace(requested.ppo.network, critic_hidden_sizes=(32,))
    other = dataclasses.replace(requested, ppo=dataclasses.replace(requested.ppo, network=network))
    assert config.resume_differences(old, other) == [
        "ppo.network.critic_hidden_sizes: stored [64, 64], requested [32]"
    ]
    # Initialization-only fields are not compared: the walk preset's exo start (added after these runs)
    # and another initial log-std; a resumed run keeps the networks it trained.
    assert requested.ppo.network.initial_mean == {"exo": 0.95} and "initial_mean" not in old["ppo"]
    network = dataclasses.replace(requested.ppo.network, log_std_init=0.0, agent_log_std_init={"human": 1.0})
    other = dataclasses.replace(requested, ppo=dataclasses.replace(requested.ppo, network=network))
    assert config.resume_differences(old, other) == []
    longer = dataclasses.replace(requested, env=dataclasses.replace(requested.env, episode_length=300))
    assert config.resume_differences(old, longer) == ["env.episode_length: stored 1000, requested 300"]


def test_migration_refuses_what_no_run_can_have_written(old):
    unequal = copy.deepcopy(old)
    unequal["ppo"]["episode_length"] = 50
    with pytest.raises(ValueError, match=r"env.episode_length=1000 and ppo.episode_length=50; they must be"):
        config.run_config_from_dict(unequal)
    both = copy.deepcopy(old)
    both["ppo"]["network"] = {"activation": "relu"}
    with pytest.raises(ValueError, match=r"network fields \[.*'activation'.*\] in ppo and also ppo.network="):
        config.run_config_from_dict(both)
    # An unreadable config is compared as stored (no defaults filled in), in today's layout.
    broken = copy.deepcopy(old)
    broken["stage"] = "warmup"
    broken["env"].pop("max_pelvis_lag", None)
    requested = config.run_config_from_dict(old)
    lag = requested.env.max_pelvis_lag
    assert config.resume_differences(broken, requested) == [
        "env.assist_fade: stored (absent), requested 0",
        "env.assist_hold: stored (absent), requested 0",
        "env.assist_peak: stored (absent), requested 0.0",
        "env.curriculum_min_length: stored (absent), requested None",
        "env.curriculum_steps: stored (absent), requested 0",
        "env.max_joint_error_start: stored (absent), requested None",
        f"env.max_pelvis_lag: stored (absent), requested {lag!r}",
        "env.reward.effort: stored (absent), requested 0.0",
        "env.termination_grace: stored (absent), requested 0.0",
        "ppo.desired_kl: stored (absent), requested None",
        "ppo.kl_per_agent: stored (absent), requested False",
        "ppo.max_learning_rate: stored (absent), requested 0.01",
        "ppo.min_learning_rate: stored (absent), requested 1e-05",
        "ppo.mirror_coef: stored (absent), requested 0.0",
        "stage: stored 'warmup', requested 'baseline'",
    ]


def test_each_knob_has_one_source():
    run = config.RunConfig()  # raised before: its env and PPO defaults disagreed on the episode length
    assert "episode_length" not in config.to_dict(run)["ppo"]
    assert "timestep" not in config.to_dict(run)["env"]["model"]
    network_fields = {*NETWORK_FIELDS, "initial_mean", "agent_log_std_init"}
    assert set(config.to_dict(run)["ppo"]["network"]) == network_fields
    for name in NETWORK_FIELDS:
        assert name not in config.to_dict(run)["ppo"]
    # The CLI's time limit per preset is the env's field; --episode-length sets it there.
    args = train.build_parser().parse_args(["--episode-length", "20"])
    made = train._make_run_config(args, train._ppo_config(args, None), "baseline", 1.0, False, None)
    assert made.env.episode_length == 20
    args = train.build_parser().parse_args([])
    made = train._make_run_config(args, train._ppo_config(args, None), "baseline", 1.0, False, None)
    assert made.env.episode_length == config.PRESET_EPISODE_LENGTHS[config.DEFAULT_PRESET] == 50


def test_num_envs_keeps_the_recipes_adam_steps_per_iteration():
    # walk: 4096 x 16 = 65536 samples in minibatches of 4096 -> 16 minibatches; at 16384 envs the same 16
    # minibatches hold 16384 x 16 / 16 = 16384 samples each.
    walk = ppo.PRESETS["walk"]
    wide = walk.with_num_envs(16384)
    assert (wide.num_envs, wide.minibatch_size, wide.num_minibatches) == (16384, 16384, 16)
    assert dataclasses.replace(wide, num_envs=4096, minibatch_size=4096) == walk
    assert ppo.PRESETS["tiny"].with_num_envs(1).minibatch_size >= 1

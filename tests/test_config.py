"""QPGConfig's sub-configs: flat names route to their group, flat config.json files load as nested ones, and the
command line takes a field by its own name or by its group's."""

import dataclasses
import json

import pytest

from mjx_gap.config import GROUPS, NetworkConfig, QPGConfig, RunConfig, group_of, make_config, replace
from mjx_gap.env import EnvConfig, RewardConfig, make_env
from mjx_gap.plant import PlantParams
from mjx_gap.rundir import config_from_dict, config_to_dict, load_config, nest


def test_group_field_names_are_unique():
    names = [f.name for cls in GROUPS.values() for f in dataclasses.fields(cls)]
    own = {f.name for f in dataclasses.fields(QPGConfig)}
    assert len(names) == len(set(names)) and not own & set(names)
    assert group_of("seed") == "run" and group_of("hidden") == "net" and group_of("actor_lr") == "optim"
    assert group_of("horizon") is None and group_of("nope") is None


def test_replace_routes_flat_names_and_leaves_the_rest():
    cfg = replace(QPGConfig(), seed=3, hidden=(8,), horizon=4, critic_lr=1e-3)
    assert cfg.run == RunConfig(seed=3) and cfg.net == NetworkConfig(hidden=(8,)) and cfg.horizon == 4
    assert cfg.optim.critic_lr == 1e-3 and cfg.optim.actor_lr == QPGConfig().optim.actor_lr
    assert make_config(seed=3, hidden=(8,), horizon=4, critic_lr=1e-3) == cfg
    env = replace(EnvConfig(), w_clear=5.0, physics="jax")  # EnvConfig's reward group likewise
    assert (
        env.reward == RewardConfig(w_clear=5.0) and env.physics == "jax" and make_env(w_clear=5.0, physics="jax") == env
    )
    plant = replace(PlantParams(), mass=2.0)  # a dataclass without groups: dataclasses.replace
    assert plant == dataclasses.replace(PlantParams(), mass=2.0)
    with pytest.raises(ValueError, match="needs EnvConfig"):  # validation sees the whole new config
        make_config(actor="visual")
    assert make_config(actor="visual", env=EnvConfig(visual=True)).net.actor == "visual"


def test_flat_config_json_loads_as_nested(tmp_path):
    """pretrained/expert's config.json predates the sub-configs: its flat fields land in their groups, and the
    nested form written now reads back to the same config."""
    with open("pretrained/expert/config.json") as f:
        flat = json.load(f)["config"]
    assert "hidden" in flat and "net" not in flat
    cfg = load_config("pretrained/expert")
    assert cfg.net.hidden == tuple(flat["hidden"]) and cfg.run.seed == flat["seed"]
    assert cfg.optim.actor_lr == flat["actor_lr"] and cfg.net.layer_norm == flat["layer_norm"]
    assert "w_clear" in flat["env"] and cfg.env.reward.w_clear == flat["env"]["w_clear"] == 300.0
    assert cfg.env.reward.w_hover == flat["env"]["w_hover"] and cfg.env.physics == flat["env"]["physics"]
    d = json.loads(json.dumps(config_to_dict(cfg)))
    assert set(GROUPS) <= set(d) and "hidden" not in d and "w_clear" in d["env"]["reward"]
    assert config_from_dict(d) == cfg and nest(d) == d


def test_set_takes_a_field_by_its_name_or_its_group():
    from mjx_gap.train.expert import build_config, make_parser

    parse = lambda *s: build_config(make_parser().parse_args(["--preset", "qpg", *s]))  # noqa: E731
    a = parse("--set", "hidden=8,8", "--set", "seed=4", "--set", "actor_lr=1e-4")
    b = parse("--set", "net.hidden=8,8", "--set", "run.seed=4", "--set", "optim.actor_lr=1e-4")
    assert a == b and a.net.hidden == (8, 8) and a.run.seed == 4 and a.optim.actor_lr == 1e-4
    for bad, why in (("net.nope=1", "no settable field"), ("net.seed=1", "no settable field"), ("x.seed=1", "group")):
        with pytest.raises(SystemExit, match=why):
            parse("--set", bad)


def test_set_takes_an_env_field_and_the_rewards_by_name_or_group():
    from mjx_gap.train.expert import build_config, make_parser

    parse = lambda *s: build_config(make_parser().parse_args(["--preset", "qpg", *s]))  # noqa: E731
    a = parse("--set", "env.w_clear=7", "--set", "env.episode_steps=300")
    assert a == parse("--set", "env.reward.w_clear=7", "--set", "env.episode_steps=300")
    assert a.env.reward.w_clear == 7.0 and a.env.episode_steps == 300
    for bad, why in (("env.reward.physics=jax", "no settable field"), ("env.task.w_clear=1", "no group")):
        with pytest.raises(SystemExit, match=why):
            parse("--set", bad)

"""Stage 2: the visual actor inside the same trainer; warm start; recurrent state handling."""

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from mjx_gap.algos.qpg.train import PRESETS, QPGConfig, evaluate, load_policy, make_policy, make_trainer, train
from mjx_gap.env import EnvConfig


def tiny_stage1():
    env = dataclasses.replace(PRESETS["cpu"].env, episode_steps=30, goal_hold_steps=5)
    return dataclasses.replace(PRESETS["cpu"], env=env, num_envs=4, horizon=4, iterations=2, eval_every=0,
                               checkpoint_every=2, hidden=(16, 16), critic_epochs=1)  # fmt: skip


def test_visual_needs_visual_env():
    with pytest.raises(ValueError, match="visual"):
        QPGConfig(actor="visual")


def test_recurrent_state_resets_and_is_detached():
    cfg = tiny_stage1()
    vcfg = dataclasses.replace(cfg, actor="visual", env=dataclasses.replace(cfg.env, visual=True, cameras="forward"))
    init, it = make_trainer(vcfg)
    ts = init(jax.random.PRNGKey(0))
    assert ts.actor_carry.shape == (4, 256)
    ts, m = it(ts)
    assert np.isfinite(float(m["actor_loss"])) and float(jnp.abs(ts.actor_carry).sum()) > 0
    # episodes of exactly one horizon: every world is reset at the horizon's last step, so is its GRU state
    # (desync off: all worlds start their first episode together)
    short = dataclasses.replace(vcfg, env=dataclasses.replace(vcfg.env, episode_steps=4, goal_hold_steps=1),
                                desync=False)  # fmt: skip
    init, it = make_trainer(short)
    ts, _ = it(init(jax.random.PRNGKey(1)))
    assert float(jnp.abs(ts.actor_carry).max()) == 0.0


@pytest.mark.slow
def test_warm_start_copies_critic_and_visual_policy_evaluates(tmp_path):
    s1 = tiny_stage1()
    train(s1, str(tmp_path / "s1"), log=lambda *_: None)
    _, _, stats1, cp1, tp1 = load_policy(str(tmp_path / "s1"))
    env = dataclasses.replace(s1.env, visual=True, cameras="forward")
    vcfg = dataclasses.replace(s1, actor="visual", env=env, critic_from=str(tmp_path / "s1"), train_critic=False,
                               iterations=1)  # fmt: skip
    ts = train(vcfg, str(tmp_path / "s2"), log=lambda *_: None)
    for a, b in zip(jax.tree.leaves(cp1), jax.tree.leaves(ts.critic_params)):
        np.testing.assert_array_equal(np.asarray(a), np.asarray(b))  # frozen: still the stage-1 critic
    np.testing.assert_array_equal(np.asarray(stats1.mean), np.asarray(ts.obs_stats.mean))
    cfg2, ap, st, _, _ = load_policy(str(tmp_path / "s2"))
    assert cfg2.actor == "visual"
    ev = evaluate(cfg2.env, make_policy(cfg2, ap, st), jax.random.PRNGKey(0), 2, batch=2)
    assert ev["episodes"] == 2
    bad = dataclasses.replace(vcfg, hidden=(8,), critic_from=str(tmp_path / "s1"), train_critic=True)
    with pytest.raises(ValueError, match="layer sizes"):
        train(bad, str(tmp_path / "s3"), log=lambda *_: None)


def test_visual_cli_rejects_missing_critic(capsys):
    from train.visual import main

    with pytest.raises(SystemExit):
        main([])
    assert "--critic-from" in capsys.readouterr().err
    assert EnvConfig(visual=True).rig.shape == (84, 300)

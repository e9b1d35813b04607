"""The behaviour-cloning term of QPG (``QPGConfig.bc_weight``, demo-augmented policy gradient)."""

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np
import optax
import pytest

from mjx_gap.algos.bc.train import bc_loss
from mjx_gap.algos.qpg.train import PRESETS, QPGConfig, load_bc_demos, trainer_parts


def _demo_file(path, obs_value, act_value):
    """Two feasible plans whose steps all share one observation and action, and an infeasible one that differs."""
    obs = np.full((3, 6, 29), obs_value, np.float32)
    act = np.full((3, 6, 4), act_value, np.float32)
    obs[2], act[2] = -3.0, -0.9  # infeasible: must not enter the term
    valid = np.ones((3, 6), bool)
    valid[1, 4:] = False
    np.savez(path, obs=obs, action=act, valid=valid, feasible=np.array([True, True, False]))
    return str(path)


def test_bc_term_adds_the_weighted_cloning_gradient_and_pulls_towards_the_demos(tmp_path):
    path = _demo_file(tmp_path / "d.npz", 0.3, 0.5)
    env = dataclasses.replace(PRESETS["cpu"].env, episode_steps=40, goal_hold_steps=10)
    cfg = dataclasses.replace(PRESETS["cpu"], env=env, num_envs=8, horizon=4, iterations=10, hidden=(16, 16),
                              critic_epochs=1, bc_demos=(path,), bc_weight=3.0, bc_batch=16, bc_decay=4)  # fmt: skip
    demos = load_bc_demos(cfg.bc_demos)
    assert demos["obs"].shape == (10, 29) and demos["action"].shape == (10, 4)  # 6 + 4 valid steps of the feasible
    parts = trainer_parts(cfg)
    ts0 = parts["init"](jax.random.PRNGKey(0))
    step = jax.jit(parts["iteration"])
    ts1, m = step(ts0, demos)
    # every demonstration step is the same, so the sampled loss is the hand-computable loss on one step
    from mjx_gap.algos.qpg.train import ActorSpec

    one = bc_loss(ActorSpec(cfg), ts0.actor_params, ts0.obs_stats, jnp.full((1, 29), 0.3), jnp.full((1, 4), 0.5))
    assert float(m["bc_loss"]) == pytest.approx(float(one), rel=1e-5)
    assert float(m["bc_weight"]) == pytest.approx(3.0)
    # the actor's gradient is the clipped QPG gradient plus the weighted cloning gradient
    _, k_eps, k_c = jax.random.split(ts0.key, 3)
    eps = jax.random.normal(k_eps, (cfg.horizon, cfg.num_envs, 4))
    g_rl = jax.jit(jax.grad(lambda p: parts["rollout_loss"](p, ts0, eps)[0]))(ts0.actor_params)
    _, g_bc = jax.jit(parts["bc_term"])(ts0, demos, jax.random.fold_in(k_c, 1))
    scale = min(1.0, cfg.grad_clip / float(optax.tree_utils.tree_norm(g_rl)))  # the QPG part clipped first
    want = optax.tree_utils.tree_norm(jax.tree.map(lambda a, b: scale * a + 3.0 * b, g_rl, g_bc))
    assert float(m["grad_norm"]) == pytest.approx(float(want), rel=1e-4)
    assert float(optax.tree_utils.tree_norm(g_bc)) > 0
    # the weight decays linearly over bc_decay iterations, and the term pulls the actor to the demonstrations
    ts, weights, losses = ts1, [float(m["bc_weight"])], [float(m["bc_loss"])]
    for _ in range(4):
        ts, m = step(ts, demos)
        weights.append(float(m["bc_weight"]))
        losses.append(float(m["bc_loss"]))
    assert weights == pytest.approx([3.0, 2.25, 1.5, 0.75, 0.0])
    assert losses[3] < losses[0]
    with pytest.raises(ValueError, match="pass the demonstrations"):
        parts["iteration"](ts0)


def test_bc_term_config_and_file_errors(tmp_path):
    with pytest.raises(ValueError, match="needs bc_demos"):
        QPGConfig(bc_weight=1.0)
    with pytest.raises(ValueError, match="bc_weight and bc_decay"):
        QPGConfig(bc_weight=-1.0, bc_demos=("x.npz",))
    with pytest.raises(FileNotFoundError, match="no file"):
        load_bc_demos([str(tmp_path / "missing.npz")])
    from train.expert import build_config, make_parser

    with pytest.raises(SystemExit, match="--bc-demos: no file"):
        build_config(make_parser().parse_args(["--bc-demos", str(tmp_path / "missing.npz")]))
    path = _demo_file(tmp_path / "d.npz", 0.3, 0.5)
    cfg = build_config(make_parser().parse_args(["--preset", "cpu", "--bc-demos", path, "--set", "bc_weight=0.5"]))
    assert cfg.bc_demos == (path,) and cfg.bc_weight == 0.5
    cfg = build_config(make_parser().parse_args(["--preset", "cpu", "--bc-demos", path]))
    assert cfg.bc_weight == 1.0

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from mjx_gap.algos.ppo.losses import gae, ppo_loss, tanh_gaussian_logprob


def test_gae_matches_plain_loop():
    rng = np.random.default_rng(0)
    h, e, g, lam = 10, 3, 0.9, 0.8
    r, v, nv = rng.normal(size=(h, e)), rng.normal(size=(h, e)), rng.normal(size=(h, e))
    d = rng.random((h, e)) < 0.2
    ref = np.zeros((h, e))
    for j in range(e):
        a = 0.0
        for k in reversed(range(h)):
            a = r[k, j] + g * nv[k, j] - v[k, j] + g * lam * (0.0 if d[k, j] else a)
            ref[k, j] = a
    adv, ret = gae(jnp.asarray(r), jnp.asarray(v), jnp.asarray(nv), jnp.asarray(d), g, lam)
    np.testing.assert_allclose(np.asarray(adv), ref, rtol=1e-5, atol=1e-6)
    np.testing.assert_allclose(np.asarray(ret), ref + v, rtol=1e-5, atol=1e-6)


def test_tanh_gaussian_logprob_against_change_of_variables():
    x, mu, ls = jnp.array([0.3, -1.2]), jnp.array([0.1, -1.0]), jnp.array([-0.5, 0.2])
    u = np.tanh(np.asarray(x))
    s = np.exp(np.asarray(ls))
    ref = np.sum(
        -0.5 * ((np.asarray(x) - np.asarray(mu)) / s) ** 2 - np.log(s) - 0.5 * np.log(2 * np.pi) - np.log(1 - u**2)
    )
    assert float(tanh_gaussian_logprob(x, mu, ls)) == pytest.approx(ref, rel=1e-5)


def test_ppo_loss_hand_worked():
    # ratio e^0.5 = 1.65 > 1.2 with positive advantage: clipped to 1.2
    loss, (pg, vf) = ppo_loss(
        jnp.array([0.5]),
        jnp.array([0.0]),
        jnp.array([2.0]),
        jnp.array([1.0]),
        jnp.array([3.0]),
        0.2,
        0.5,
        jnp.array(0.0),
        0.0,
    )
    assert float(pg) == pytest.approx(-2.4) and float(vf) == pytest.approx(4.0)
    assert float(loss) == pytest.approx(-2.4 + 2.0)
    # PPOConfig.vf_coef 2 and ent_coef 0.1 with entropy 3: the value term doubles, the bonus is subtracted
    args = (jnp.array([0.5]), jnp.array([0.0]), jnp.array([2.0]), jnp.array([1.0]), jnp.array([3.0]), 0.2)
    loss = ppo_loss(*args, 2.0, jnp.array(3.0), 0.1)[0]
    assert float(loss) == pytest.approx(-2.4 + 2.0 * 4.0 - 0.1 * 3.0)


@pytest.mark.slow
def test_ppo_run_resumes_exactly_evaluates_spec_starts_and_loads(tmp_path):
    import csv
    import json
    import os

    from mjx_gap.algos.ppo.train import PPOConfig, train_ppo
    from mjx_gap.env import EnvConfig

    # every training world starts past the gate (traversed and clean from the start): an evaluation on the training
    # distribution would report traversed = 1; SPEC's starts are 1.5-2.5 m in front, out of reach in 0.4 s
    env = dataclasses.replace(EnvConfig(physics="jax"), episode_steps=40, goal_hold_steps=10, start_past_gate=1.0)
    cfg = PPOConfig(env=env, num_envs=8, horizon=8, hidden=(16, 16), iterations=4, epochs=1, minibatches=2)
    quiet = lambda *_: None  # noqa: E731
    full = train_ppo(cfg, str(tmp_path / "a"), eval_every=4, eval_envs=8, log=quiet)
    with open(tmp_path / "a" / "eval.csv") as f:
        (ev,) = list(csv.DictReader(f))
    assert int(ev["iteration"]) == 4 and float(ev["traversed"]) == 0.0, ev
    half = train_ppo(cfg, str(tmp_path / "b"), eval_every=0, stop_at=2, log=quiet)
    assert int(half.iteration) == 2
    with pytest.raises(ValueError, match="another config"):
        train_ppo(dataclasses.replace(cfg, seed=1), str(tmp_path / "b"), eval_every=0, log=quiet)
    res = train_ppo(cfg, str(tmp_path / "b"), eval_every=0, log=quiet)
    assert int(res.iteration) == 4
    for a_, b_ in zip(jax.tree.leaves(full.actor_params), jax.tree.leaves(res.actor_params)):
        np.testing.assert_allclose(a_, b_, rtol=1e-5, atol=1e-6)
    with open(tmp_path / "b" / "metrics.csv") as f:
        rows = list(csv.DictReader(f))
    assert [r["iteration"] for r in rows] == ["1", "2", "3", "4"] and all(np.isfinite(float(r["loss"])) for r in rows)
    # the training minutes go on from where the first call stopped (they once restarted at 0)
    minutes = [float(r["minutes"]) for r in rows]
    assert minutes[1] > 0 and all(b >= a for a, b in zip(minutes, minutes[1:])), minutes
    with open(tmp_path / "b" / "config.json") as f:
        assert json.load(f)["train_seconds"] == pytest.approx(60 * minutes[-1], rel=1e-6)
    assert os.path.exists(tmp_path / "b" / "config.json")
    # the deterministic policy loads from policy.msgpack, and from checkpoint.msgpack alone (older runs)
    from mjx_gap.algos.ppo.train import load_ppo_policy

    for drop in (False, True):
        if drop:
            os.remove(tmp_path / "a" / "policy.msgpack")
        loaded_cfg, policy = load_ppo_policy(str(tmp_path / "a"))
        assert loaded_cfg == cfg
        for a_, b_ in zip(jax.tree.leaves(full.actor_params), jax.tree.leaves(policy.params[0])):
            np.testing.assert_array_equal(a_, b_)
    with pytest.raises(ValueError, match="not a PPO run"):
        (tmp_path / "c").mkdir()
        (tmp_path / "c" / "config.json").write_text(json.dumps({"config": {}}))
        load_ppo_policy(str(tmp_path / "c"))


def test_ppo_state_types_are_a_fixed_point_of_the_iteration():
    """As for QPG (tests/test_qpg.py): no weak types, so the iteration compiles once per run and after a resume."""
    from mjx_gap.algos.ppo.train import PPOConfig, make_ppo
    from mjx_gap.env import EnvConfig

    env = dataclasses.replace(EnvConfig(physics="jax"), episode_steps=40, goal_hold_steps=10)
    init, iteration = make_ppo(PPOConfig(env=env, num_envs=2, horizon=2, hidden=(8, 8), epochs=1, minibatches=1))
    ts = jax.eval_shape(init, jax.random.PRNGKey(0))
    out, _ = jax.eval_shape(iteration, ts)
    leaves = jax.tree_util.tree_flatten_with_path(ts)[0]
    assert [jax.tree_util.keystr(p) for p, x in leaves if x.weak_type] == []
    assert [(x.dtype, x.shape) for _, x in leaves] == [(y.dtype, y.shape) for y in jax.tree.leaves(out)]
    assert not any(y.weak_type for y in jax.tree.leaves(out))

"""Demonstrations from batched plans and behaviour cloning of the expert (mjx_gap.algos.bc, train.bc)."""

import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from mjx_gap.algos.bc import demos as dm
from mjx_gap.algos.bc import train as bt
from mjx_gap.env import EnvConfig, GapEnv, full_distribution
from mjx_gap.policy import load_policy, make_policy
from mjx_gap.tools import feasibility as fe

CFG = full_distribution(EnvConfig(physics="jax"))
EXPERT = "pretrained/expert_first"


def _stack(problems):
    return jax.tree.map(lambda *x: jnp.stack(x), *problems)


def test_optimise_batch_equals_optimise_per_plan():
    steps, knot, iters = 60, 5, 6
    problems = [fe.nominal_problem(math.radians(r), CFG) for r in (0.0, 35.0)]
    gates, starts, goals = _stack(problems)
    z0 = jnp.stack([fe.hover_knots(CFG.params, steps, knot)] * 2)
    zb, ok = fe.optimise_batch(z0, CFG.params, starts, gates, goals, steps, knot, iters, 0.03, steps - 50)
    assert ok.shape == (2,) and bool(ok.all())
    for i, (gate, start, goal) in enumerate(problems):
        z, _ = fe.optimise(z0[i], CFG.params, start, gate, goal, steps, knot, iters, 0.03, steps - 50)
        np.testing.assert_allclose(zb[i], z, atol=2e-4)
    assert float(jnp.abs(zb - z0).max()) > 1e-3  # the plans moved


def test_initial_actions_take_the_nearest_roll_mirrored_and_padded():
    plan_rolls = np.array([0.0, 40.0, 80.0])
    plans = np.stack([np.full((10, 4), v, np.float32) for v in (0.1, 0.2, 0.3)])
    a = dm.initial_actions([-35.0, 79.0, 5.0], plan_rolls, plans, steps=12)
    assert a.shape == (3, 12, 4)
    np.testing.assert_allclose(a[0], np.tile(0.2 * fe.MIRROR, (12, 1)), atol=1e-7)  # 40° plan, mirrored
    np.testing.assert_allclose(a[1], 0.3, atol=1e-7)
    np.testing.assert_allclose(a[2], 0.1, atol=1e-7)
    assert dm.initial_actions([10.0], plan_rolls, plans, steps=4).shape == (1, 4, 4)  # cut
    with pytest.raises(ValueError, match="no feasible plan"):
        dm.nominal_plans([dict(roll_deg=0.0, feasible=False, actions=[[0.0] * 4])])


def test_record_agrees_with_replay_and_masks_steps_after_termination():
    gate, start, goal = fe.nominal_problem(0.0, CFG)
    hover = np.asarray(fe.knots_to_actions(fe.hover_knots(CFG.params, 100, 5), 100, 5))
    fall = np.tile(np.array([-1.0, 0.0, 0.0, 0.0], np.float32), (100, 1))  # no thrust: the drone drops to the floor
    gates, starts, goals = _stack([(gate, start, goal)] * 2)
    rec = dm.record(CFG, np.stack([hover, fall]), gates, starts, goals)
    assert rec["obs"].shape == (2, 100, 29) and rec["valid"].shape == (2, 100)
    s0 = fe._start_state(GapEnv(CFG), gate, start, goal)
    np.testing.assert_allclose(rec["obs"][0, 0], s0.obs["privileged"], atol=1e-5)
    for i, acts in enumerate((hover, fall)):
        out = fe.replay_problem(acts, gate, start, goal, CFG)
        assert bool(rec["floor"][i]) == out["floor"] and bool(rec["clean"][i]) == out["clean"]
        assert bool(rec["feasible"][i]) == fe.passed_cleanly(out)
        assert abs(float(rec["d_goal_end"][i]) - out["d_goal_end"]) < 1e-4
    assert rec["valid"][0].all() and not rec["feasible"].any()
    assert rec["floor"][1] and rec["valid"][1, 0] and not rec["valid"][1, -1]
    n_valid = int(rec["valid"][1].sum())
    assert rec["valid"][1, :n_valid].all() and not rec["valid"][1, n_valid:].any()  # running, then frozen
    with pytest.raises(ValueError, match="shape"):
        dm.record(CFG, hover, gates, starts, goals)


def _synthetic_demos(n_plans=4, steps=20, seed=0):
    """Demonstrations of a known smooth policy of the observation (so that a clone can fit them)."""
    rng = np.random.default_rng(seed)
    obs = rng.normal(0.0, 1.0, (n_plans, steps, 29)).astype(np.float32)
    act = np.tanh(0.3 * obs[..., :4] - 0.2 * obs[..., 4:8]).astype(np.float32)
    valid = np.ones((n_plans, steps), bool)
    valid[0, 15:] = False
    feasible = np.array([True] * (n_plans - 1) + [False])
    return dict(
        obs=obs,
        action=act,
        valid=valid,
        feasible=feasible,
        clean=feasible,
        collision=~feasible,
        gate_roll_deg=np.linspace(-60, 60, n_plans),
    )


def test_demo_arrays_keep_valid_steps_of_feasible_plans_and_reject_bad_input():
    d = _synthetic_demos()
    obs, act, plan = bt.demo_arrays(d)
    assert obs.shape == (15 + 2 * 20, 29) and act.shape == (55, 4) and set(plan) == {0, 1, 2}
    with pytest.raises(ValueError, match="obs must be"):
        bt.demo_arrays(dict(d, obs=d["obs"][..., :10]))
    with pytest.raises(ValueError, match="no valid demonstration"):
        bt.demo_arrays(dict(d, feasible=np.zeros(4, bool)))
    with pytest.raises(ValueError, match="val_fraction"):
        bt.BCConfig(val_fraction=1.0)
    with pytest.raises(ValueError, match="positive"):
        bt.BCConfig(updates=0)


def test_fit_clones_the_demonstrations_and_writes_a_loadable_run(tmp_path):
    d = _synthetic_demos(n_plans=6, steps=40)
    cfg = bt.BCConfig(init_from=EXPERT, updates=400, batch_size=256, lr=3e-3, val_fraction=0.2)
    qcfg, params, stats, critic, target, hist = bt.fit(cfg, d, log=None)
    assert hist[0]["update"] == 1 and hist[-1]["update"] == 400
    assert hist[-1]["train_loss"] < 0.2 * hist[0]["train_loss"]
    obs, act, _ = bt.demo_arrays(d)
    np.testing.assert_allclose(stats.mean, obs.mean(0), atol=1e-5)  # refitted normaliser
    assert float(stats.count) == cfg.normaliser_count
    out = tmp_path / "bc"
    bt.save_run(str(out), cfg, qcfg, params, stats, critic, target, hist, summary=dict(note="test"))
    cfg2, actor2, stats2, critic2, _ = load_policy(str(out))
    assert cfg2 == qcfg
    pol = make_policy(cfg2, actor2, stats2)
    a = jax.vmap(lambda o: pol.step({"privileged": o}, jnp.zeros((0,)))[0])(jnp.asarray(obs))
    mse = float(jnp.mean(jnp.sum((a - act) ** 2, -1)))
    assert abs(mse - float(bt.bc_loss(bt.ActorSpec(qcfg), params, stats, jnp.asarray(obs), jnp.asarray(act)))) < 1e-5
    assert mse < 0.5 * hist[0]["train_loss"]
    _, _, _, critic0, _ = load_policy(EXPERT)
    assert jax.tree.all(jax.tree.map(lambda x, y: bool(jnp.all(x == y)), critic2, critic0))  # critic copied


def test_cli_errors_and_fit_from_a_demo_file(tmp_path, capsys):
    from mjx_gap.train import bc

    with pytest.raises(SystemExit):
        bc.main(["--out", str(tmp_path / "x")])  # neither --starts nor --demos
    with pytest.raises(SystemExit):
        bc.main(["--out", str(tmp_path / "x"), "--starts", "4"])  # --starts without --plans
    with pytest.raises(SystemExit):
        bc.main(["--out", str(tmp_path / "x"), "--demos", str(tmp_path / "missing.npz")])
    with pytest.raises(SystemExit):
        bc.main(["--out", str(tmp_path / "nowhere" / "x"), "--demos", str(tmp_path / "missing.npz")])
    path = tmp_path / "d.npz"
    np.savez(path, **_synthetic_demos())
    assert bc.main(["--out", str(tmp_path / "run"), "--demos", str(path), "--updates", "20"]) == 0
    assert "3/4 plans pass cleanly" in capsys.readouterr().out
    assert (tmp_path / "run" / "policy.msgpack").exists() and (tmp_path / "run" / "bc.json").exists()
    # planning from resets end to end (tiny: 2 starts, 1 iteration), demonstrations written and reloadable
    sweep = tmp_path / "sweep.json"
    sweep.write_text('{"results": [{"roll_deg": 0.0, "feasible": true, "actions": [[-0.5, 0.0, 0.1, 0.0]]}]}')
    argv = [
        "--plans",
        str(sweep),
        "--starts",
        "2",
        "--iters",
        "1",
        "--steps",
        "60",
        "--physics",
        "jax",
        "--updates",
        "5",
        "--demos",
        str(path),
        "--demos-out",
        str(tmp_path / "new.npz"),
        "--out",
        str(tmp_path / "r2"),
    ]
    assert bc.main(argv) == 0
    assert np.load(tmp_path / "new.npz")["obs"].shape == (2, 60, 29)
    both = dm.merge([_synthetic_demos(), dict(np.load(tmp_path / "new.npz"))])  # 20 and 60 steps: padded
    assert both["obs"].shape == (6, 60, 29) and not both["valid"][:4, 20:].any()


def test_dagger_round_plans_from_states_the_policy_visits(tmp_path):
    k_fly = jax.random.split(jax.random.PRNGKey(3))[0]  # collect_dagger's draw of the problems
    gates, starts, goals = fe.sample_problem_batch(CFG, k_fly, 3)
    quads, prev, running, acts = dm.fly_policy(CFG, EXPERT, gates, starts, goals, 12)
    assert acts.shape == (3, 12, 4) and running.shape == (3, 12) and bool(running[:, 0].all())
    np.testing.assert_allclose(quads.pos[:, 0], starts.pos, atol=1e-6)  # flights start at the resets
    np.testing.assert_allclose(prev[:, 1:], acts[:, :-1], atol=1e-6)  # u_{k-1} is the previous action
    d = dm.collect_dagger(CFG, jax.random.PRNGKey(3), 3, EXPERT, steps=60, iters=2, max_offset=10, log=None)
    assert d["obs"].shape == (3, 60, 29) and d["offset"].shape == (3,)
    assert ((d["offset"] >= 0) & (d["offset"] <= 10)).all()
    # each plan starts where the flight was at its offset, with that step's u_{k-1} in the observation
    for i, k in enumerate(d["offset"]):
        np.testing.assert_allclose(d["obs"][i, 0, -4:], prev[i, k], atol=1e-5)
    with pytest.raises(ValueError, match="max_offset"):
        dm.collect_dagger(CFG, jax.random.PRNGKey(3), 3, EXPERT, max_offset=-1)


def test_fit_with_other_layer_sizes_starts_fresh_networks(tmp_path):
    d = _synthetic_demos(n_plans=4, steps=20)
    cfg = bt.BCConfig(init_from=EXPERT, updates=200, batch_size=64, lr=3e-3, hidden=(16, 16), val_fraction=0.0)
    qcfg, params, stats, critic, target, hist = bt.fit(cfg, d, log=None)
    assert qcfg.net.hidden == (16, 16) and hist[-1]["train_loss"] < hist[0]["train_loss"]
    bt.save_run(str(tmp_path / "r"), cfg, qcfg, params, stats, critic, target, hist, summary={})
    cfg2, actor2, _, critic2, _ = load_policy(str(tmp_path / "r"))  # loads with the new sizes
    assert cfg2.net.hidden == (16, 16)
    assert {x.shape for x in jax.tree.leaves(actor2)} >= {(29, 16), (16, 16), (16, 4)}
    # refit_normaliser=False keeps init_from's normaliser as it was
    keep = bt.BCConfig(init_from=EXPERT, updates=2, batch_size=64, val_fraction=0.0, refit_normaliser=False)
    stats_keep = bt.fit(keep, d, log=None)[2]
    expert_stats = load_policy(EXPERT)[2]
    for a, b in zip(jax.tree.leaves(stats_keep), jax.tree.leaves(expert_stats), strict=True):
        np.testing.assert_array_equal(np.asarray(a), np.asarray(b))
    assert float(stats.count) == cfg.normaliser_count != float(expert_stats.count)


def test_record_with_a_policy_tail_and_rerecord_from_the_key():
    sweep = [dict(roll_deg=0.0, feasible=True, actions=fe.knots_to_actions(fe.hover_knots(CFG.params, 60, 5), 60, 5))]
    sweep[0]["actions"] = np.asarray(sweep[0]["actions"]).tolist()
    d = dm.collect(CFG, jax.random.PRNGKey(5), 2, sweep, steps=60, iters=1, log=None)
    gates, starts, goals = fe.sample_problem_batch(CFG, jax.random.PRNGKey(5), 2)
    rec = dm.record(CFG, d["action"], gates, starts, goals, tail_policy=EXPERT, tail_steps=15)
    assert rec["obs"].shape == (2, 75, 29) and rec["action"].shape == (2, 75, 4)
    np.testing.assert_allclose(rec["obs"][:, :60], d["obs"], atol=1e-5)  # the plan part is unchanged
    np.testing.assert_allclose(rec["action"][:, :60], d["action"], atol=1e-7)
    # the tail's actions are the policy's on the recorded observations
    pol = dm._load_mlp_policy(EXPERT)
    a = pol.step({"privileged": jnp.asarray(rec["obs"][0, 60])}, jnp.zeros((0,)))[0]
    np.testing.assert_allclose(rec["action"][0, 60], a, atol=1e-5)
    np.testing.assert_allclose(rec["d_goal_end"], d["d_goal_end"], atol=1e-5)  # judged at the plan's end, too
    again = dm.rerecord(CFG, d, jax.random.PRNGKey(5), EXPERT, 15)
    np.testing.assert_allclose(again["obs"], rec["obs"], atol=1e-5)
    with pytest.raises(ValueError, match="do not match"):
        dm.rerecord(CFG, d, jax.random.PRNGKey(6), EXPERT, 15)
    with pytest.raises(ValueError, match="together"):
        dm.record(CFG, d["action"], gates, starts, goals, tail_steps=5)


def test_yaw_rate_penalty_is_the_hand_worked_sum():
    gate, start, goal = fe.nominal_problem(math.radians(20), CFG)
    z = fe.hover_knots(CFG.params, 60, 5).at[:, 3].set(0.4)
    base, _ = fe.cost(z, CFG.params, start, gate, goal, 60, 5, 10)
    pen, _ = fe.cost(z, CFG.params, start, gate, goal, 60, 5, 10, w_yaw_rate=2.0)
    expected = 2.0 * 60 * float(np.tanh(0.4)) ** 2  # 60 steps of u3 = tanh(0.4)
    assert float(pen) - float(base) == pytest.approx(expected, rel=1e-4)


def test_widen_mlp_keeps_the_function_and_noise_tells_copies_apart():
    from mjx_gap.networks import MLP, widen_mlp

    net, wide_net = MLP((8, 6), 3), MLP((16, 18), 3)
    x = jax.random.normal(jax.random.PRNGKey(1), (32, 5))
    params = net.init(jax.random.PRNGKey(0), x)["params"]
    params["Dense_2"]["kernel"] = params["Dense_2"]["kernel"] + 0.3  # a non-trivial output layer
    exact = widen_mlp(params, (16, 18), jax.random.PRNGKey(2))
    y = net.apply({"params": params}, x)
    np.testing.assert_allclose(wide_net.apply({"params": exact}, x), y, atol=1e-5)
    k = exact["Dense_1"]["kernel"]
    np.testing.assert_array_equal(k[:, :6], k[:, 6:12])  # exact copies, which gradient descent would keep tied
    noisy = widen_mlp(params, (16, 18), jax.random.PRNGKey(2), noise=0.01)
    k = noisy["Dense_1"]["kernel"]
    assert not np.allclose(k[:, :6], k[:, 6:12])
    yn = wide_net.apply({"params": noisy}, x)
    assert 0 < float(jnp.max(jnp.abs(yn - y))) < 0.05 * float(jnp.max(jnp.abs(y)))
    with pytest.raises(ValueError, match="whole multiple"):
        widen_mlp(params, (12, 6), jax.random.PRNGKey(0))
    with pytest.raises(ValueError, match="depth"):
        widen_mlp(params, (16,), jax.random.PRNGKey(0))


def test_fit_with_widen_starts_from_the_same_functions():
    d = _synthetic_demos(n_plans=4, steps=20)
    cfg = bt.BCConfig(
        init_from=EXPERT,
        updates=1,
        batch_size=64,
        lr=1e-9,
        hidden=(256, 256),
        widen=True,
        widen_noise=0.0,
        val_fraction=0.0,
    )
    qcfg, params, stats, critic, _, _ = bt.fit(cfg, d, log=None)
    qcfg0, actor0, _, critic0, _ = load_policy(EXPERT)
    assert qcfg.net.hidden == (256, 256) and qcfg0.net.hidden == (128, 128)
    obs, _, _ = bt.demo_arrays(d)
    obs = jnp.asarray(obs[:64])
    mu = bt.ActorSpec(qcfg).apply(params, {"privileged": obs}, stats, None)[0]
    mu0 = bt.ActorSpec(qcfg0).apply(actor0, {"privileged": obs}, stats, None)[0]
    np.testing.assert_allclose(mu, mu0, atol=1e-4)
    v = jax.vmap(lambda o: bt.networks(qcfg)[1].apply(critic, o))(obs)
    v0 = jax.vmap(lambda o: bt.networks(qcfg0)[1].apply(critic0, o))(obs)
    np.testing.assert_allclose(v, v0, rtol=1e-4, atol=1e-4)
    with pytest.raises(ValueError, match="hidden"):
        bt.BCConfig(widen=True)

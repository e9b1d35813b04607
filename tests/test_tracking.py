"""The LQR teacher of a plan (mjx_gap.algos.bc.tracking) and the flights it labels (demos.fly_tracked)."""

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from mjx_gap import math as qm
from mjx_gap.algos.bc import demos as dm
from mjx_gap.algos.bc import tracking as tk
from mjx_gap.env import EnvConfig, full_distribution
from mjx_gap.geometry import Gate
from mjx_gap.physics import QuadState
from mjx_gap.tools import feasibility as fe

CFG = full_distribution(EnvConfig(physics="jax"))
P = CFG.params


def _riccati_loop(a, b, q, r, p_final):
    """Plain numpy reference of the backward recursion."""
    p, ks = np.array(p_final, float), []
    for k in reversed(range(a.shape[0])):
        ak, bk = np.asarray(a[k], float), np.asarray(b[k], float)
        gain = np.linalg.inv(r + bk.T @ p @ bk) @ bk.T @ p @ ak
        p = q + ak.T @ p @ (ak - bk @ gain)
        ks.append(gain)
    return np.stack(ks[::-1])


def test_tvlqr_gains_equal_a_plain_loop_and_a_hand_worked_scalar_step():
    rng = np.random.default_rng(0)
    a = rng.normal(size=(5, 3, 3)).astype(np.float32)
    b = rng.normal(size=(5, 3, 2)).astype(np.float32)
    q, r, pf = np.diag([1.0, 2.0, 0.5]), np.diag([0.3, 1.0]), np.eye(3) * 4.0
    k = tk.tvlqr_gains(
        jnp.asarray(a),
        jnp.asarray(b),
        jnp.asarray(q, jnp.float32),
        jnp.asarray(r, jnp.float32),
        jnp.asarray(pf, jnp.float32),
    )
    np.testing.assert_allclose(k, _riccati_loop(a, b, q, r, pf), rtol=2e-3, atol=2e-4)
    # one scalar step by hand: x' = 2x + u, q = 1, r = 1, P = 3: K = b P a / (r + b² P) = 6 / 4
    k1 = tk.tvlqr_gains(jnp.full((1, 1, 1), 2.0), jnp.ones((1, 1, 1)), jnp.eye(1), jnp.eye(1), jnp.full((1, 1), 3.0))
    np.testing.assert_allclose(k1, [[[1.5]]], rtol=1e-6)


def _far_gate():
    return Gate.rectangle(jnp.array([50.0, 0.0, 1.4]), 0.0, 0.0)  # never in the way


def test_hover_target_is_an_equilibrium_with_a_stabilising_gain():
    goal = jnp.array([0.3, -0.2, 1.5])
    quat = qm.euler_quat(0.2, -0.1, 0.7)
    x_h, u_h = tk.hover_target(P, goal, quat)
    np.testing.assert_allclose(qm.yaw(x_h[6:10]), 0.7, atol=1e-5)
    np.testing.assert_allclose(qm.roll_pitch(x_h[6:10]), (0.0, 0.0), atol=1e-6)
    np.testing.assert_allclose(tk.control_step(P, _far_gate(), x_h, u_h), x_h, atol=2e-5)  # stays put
    tr = tk.build(
        tk.TrackingConfig(), P, _far_gate(), QuadState.at_rest(goal, x_h[6:10], P), goal, jnp.tile(u_h, (4, 1))
    )
    f = lambda x, u: tk.control_step(P, _far_gate(), x, u)  # noqa: E731
    a, b = jax.jacfwd(f, 0)(x_h, u_h), jax.jacfwd(f, 1)(x_h, u_h)
    closed = np.asarray(a - b @ tr.gain_hover, float)
    # the quaternion's norm direction is neutral (normalised every substep); every other mode decays
    rho = np.sort(np.abs(np.linalg.eigvals(closed)))
    assert rho[-1] <= 1.0 + 1e-4 and rho[-2] < 0.999, rho[-3:]
    # the weights fill Q's diagonal block by block; one Riccati iteration from P = Q gives K = (R + BᵀQB)⁻¹ BᵀQA
    one = tk.TrackingConfig(w_pos=1, w_vel=2, w_quat=3, w_rate_dot=4, w_rate=5, w_thrust=6, w_action=0.5, hover_iters=1)
    q = np.repeat([1.0, 2, 3, 4, 5, 6], [3, 3, 4, 3, 3, 1])
    np.testing.assert_array_equal(np.asarray(one.q_diag()), q)
    tr1 = tk.build(one, P, _far_gate(), QuadState.at_rest(goal, x_h[6:10], P), goal, jnp.tile(u_h, (4, 1)))
    a, b, qm_ = np.asarray(a, float), np.asarray(b, float), np.diag(q)
    k1 = np.linalg.solve(0.5 * np.eye(4) + b.T @ qm_ @ b, b.T @ qm_ @ a)
    np.testing.assert_allclose(np.asarray(tr1.gain_hover), k1, rtol=2e-3, atol=1e-4)
    assert np.abs(k1 - np.asarray(tr.gain_hover)).max() > 1e-2


def test_the_teacher_brings_a_displaced_drone_back_where_the_open_loop_plan_does_not():
    gate = _far_gate()
    goal = jnp.array([1.0, 0.0, 1.4])
    start = QuadState.at_rest(jnp.array([0.0, 0.0, 1.4]), jnp.array([1.0, 0.0, 0.0, 0.0]), P)
    # a plan: pitch forward, fly, brake, then hover actions (it need not end exactly at the goal)
    us = np.tile(np.asarray(P.hover_action, np.float32), (60, 1))
    us[0:8, 2], us[30:38, 2] = 0.3, -0.3
    us = jnp.asarray(us)
    tr = tk.build(tk.TrackingConfig(), P, gate, start, goal, us)
    assert tr.xs.shape == (60, 17) and tr.gains.shape == (60, 4, 17) and tr.gain_hover.shape == (4, 17)
    np.testing.assert_allclose(tr.xs[0], start.as_vector())
    # at the plan's own states the teacher returns the plan's actions
    np.testing.assert_allclose(jax.vmap(tk.action, (None, 0, 0))(tr, jnp.arange(60), tr.xs), us, atol=1e-6)
    x0 = start.as_vector().at[:3].add(jnp.array([0.0, 0.1, -0.08]))  # 13 cm off

    def fly(closed):
        def body(x, k):
            u = tk.action(tr, k, x) if closed else us[jnp.minimum(k, 59)]
            return tk.control_step(P, gate, x, u), x

        return jax.lax.scan(body, x0, jnp.arange(200))[0]

    err = lambda x: float(jnp.linalg.norm(x[:3] - goal))  # noqa: E731
    assert err(fly(True)) < 0.02  # settled at the goal, 1.4 s after the plan's end
    assert err(fly(False)) > 0.1


def test_fly_tracked_labels_every_running_step_and_flies_the_label_without_noise():
    cfg = dataclasses.replace(CFG, episode_steps=110)
    gate, start, goal = fe.nominal_problem(0.0, cfg)
    stack = lambda *t: jax.tree.map(lambda *x: jnp.stack(x), *t)  # noqa: E731
    gates, starts, goals = stack(*([(gate, start, goal)] * 2))
    us = jnp.asarray(fe.knots_to_actions(fe.hover_knots(P, 60, 5), 60, 5))
    trs = jax.vmap(lambda g, s, go, u: tk.build(tk.TrackingConfig(), P, g, s, go, u))(
        gates, starts, goals, jnp.stack([us, us])
    )
    out = dm.fly_tracked(cfg, trs, gates, starts, goals, jax.random.PRNGKey(0), rollouts=2, sigma=0.0)
    assert out["obs"].shape == (4, 110, 29) and out["action"].shape == (4, 110, 4) and out["feasible"].all()
    v = out["valid"]
    assert v[:, :50].all() and not (v[:, 1:] & ~v[:, :-1]).any()  # running, then frozen once terminated
    np.testing.assert_allclose(out["obs"][0], out["obs"][3], atol=1e-6)  # no noise: every flight the same
    # the recorded labels, flown open loop, reproduce the flight (what was flown is the label)
    rec = dm.record(cfg, out["action"][:1], *jax.tree.map(lambda x: x[:1], (gates, starts, goals)))
    np.testing.assert_allclose(rec["obs"][0][v[0]], out["obs"][0][v[0]], atol=1e-4)
    np.testing.assert_array_equal(rec["valid"][0], v[0])
    noisy = dm.fly_tracked(cfg, trs, gates, starts, goals, jax.random.PRNGKey(0), rollouts=1, sigma=0.2)
    assert np.abs(noisy["obs"][0] - out["obs"][0]).max() > 1e-3
    # a label radius drops the steps far from the plan, not the flight: the same noisy flight, fewer labels
    near = dm.fly_tracked(cfg, trs, gates, starts, goals, jax.random.PRNGKey(0), rollouts=1, sigma=0.2, radius=0.01)
    np.testing.assert_allclose(near["obs"], noisy["obs"], atol=1e-6)
    assert near["valid"][:, 0].all() and 0 < near["valid"].sum() < noisy["valid"].sum()
    with pytest.raises(ValueError, match="rollouts"):
        dm.fly_tracked(cfg, trs, gates, starts, goals, jax.random.PRNGKey(0), rollouts=0)


def test_dagger_tracked_writes_every_round_and_aggregates_labels(tmp_path):
    from mjx_gap.algos.bc import train as bt

    cfg = dataclasses.replace(CFG, episode_steps=110)
    gate, start, goal = fe.nominal_problem(0.0, cfg)
    gates, starts, goals = jax.tree.map(lambda *x: jnp.stack(x), *([(gate, start, goal)] * 2))
    us = jnp.asarray(fe.knots_to_actions(fe.hover_knots(P, 60, 5), 60, 5))
    trs = jax.vmap(lambda g, s, go: tk.build(tk.TrackingConfig(), P, g, s, go, us))(gates, starts, goals)
    bcfg = bt.BCConfig(updates=4, batch_size=64, hidden=(16, 16))
    out, hist = bt.dagger_tracked(
        bcfg, cfg, trs, gates, starts, goals, jax.random.PRNGKey(0), str(tmp_path / "r"), rounds=1, rollouts=2, log=None
    )
    assert [h["round"] for h in hist] == [0, 1]
    assert [h["flights"] for h in hist] == [4, 6]  # 2 plans x 2 teacher flights, then 2 x 1 clone flights
    for h in hist:
        assert 0.0 <= h["success"] <= h["clean"] <= 1.0 and np.isfinite(h["train_loss"])
    for sub in ("r/round0", "r/round1", "r"):
        assert (tmp_path / sub / "policy.msgpack").exists() and (tmp_path / sub / "config.json").exists()
    # dagger_from: round 0 also holds an existing clone's labelled flights (2 plans x 1), in a single fit
    _, hist = bt.dagger_tracked(
        bcfg,
        cfg,
        trs,
        gates,
        starts,
        goals,
        jax.random.PRNGKey(0),
        str(tmp_path / "d"),
        rounds=0,
        rollouts=2,
        dagger_from=str(tmp_path / "r/round0"),
        log=None,
    )
    assert [h["flights"] for h in hist] == [6]


def test_train_bc_track_refuses_demos_without_their_seeds(tmp_path, capsys):
    from mjx_gap.train import bc

    np.savez(tmp_path / "d.npz", obs=np.zeros((1, 2, 29)))
    with pytest.raises(SystemExit):
        bc.main(["--track", "--demos", str(tmp_path / "d.npz"), "--out", str(tmp_path / "o")])
    assert "--demos-seeds" in capsys.readouterr().err
    with pytest.raises(SystemExit):
        bc.main(["--track", "--dagger", "pretrained/expert_first", "--starts", "2", "--out", str(tmp_path / "o")])
    assert "does not combine" in capsys.readouterr().err


def test_a_mirrored_plan_flies_the_mirrored_path():
    gates, starts, goals = fe.sample_problem_batch(CFG, jax.random.PRNGKey(3), 2)
    us = jnp.asarray(np.random.default_rng(1).uniform(-0.4, 0.4, (2, 40, 4)), jnp.float32)
    us = us.at[:, :, 0].add(float(P.hover_action[0]))
    mg, ms, mgo, mu = dm.mirrored(gates, starts, goals, us)
    np.testing.assert_allclose(qm.roll_pitch(mg.quat)[0], -qm.roll_pitch(gates.quat)[0], atol=1e-6)
    np.testing.assert_allclose(qm.yaw(mg.quat), -qm.yaw(gates.quat), atol=1e-6)
    np.testing.assert_allclose(mgo[:, 1], -goals[:, 1])
    back = dm.mirrored(mg, ms, mgo, mu)  # an involution
    np.testing.assert_allclose(back[1].as_vector(), starts.as_vector(), atol=0)
    np.testing.assert_allclose(back[3], us, atol=0)
    xs = jax.vmap(lambda g, s, u: tk.plan_states(P, g, s, u))(gates, starts, us)
    mxs = jax.vmap(lambda g, s, u: tk.plan_states(P, g, s, u))(mg, ms, mu)
    flip = jnp.array([1, -1, 1] * 2 + [1, -1, 1, -1] + [-1, 1, -1] * 2 + [1], jnp.float32)
    np.testing.assert_allclose(mxs, xs * flip, atol=2e-4)
    assert float(jnp.abs(xs[:, -1, 1] - xs[:, 0, 1]).max()) > 0.01  # the paths move sideways: a real check


def test_a_moved_start_flies_the_plan_past_the_moved_gate():
    gates, starts, goals = fe.sample_problem_batch(CFG, jax.random.PRNGKey(4), 2)
    g0, s0 = jax.tree.map(lambda x: x[0], (gates, starts))
    g1 = jax.tree.map(lambda x: x[1], gates)
    # gate 1 with gate 0's roll: then the plan's path past gate 0, carried over, passes gate 1 the same way
    roll0 = qm.roll_pitch(g0.quat)[0]
    g1 = Gate.rectangle(g1.center, roll0, qm.yaw(g1.quat))
    us = jnp.asarray(np.random.default_rng(2).uniform(-0.3, 0.3, (30, 4)), jnp.float32)
    m = dm.moved_start(g0, s0, g1)
    xa, xb = tk.plan_states(P, g0, s0, us), tk.plan_states(P, g1, m, us)
    to_gate = lambda g, p: (p - g.center) @ g.rot()  # noqa: E731  positions in the gate frame
    np.testing.assert_allclose(to_gate(g1, xb[:, :3]), to_gate(g0, xa[:, :3]), atol=2e-4)
    f = dm.problem_features(jax.tree.map(lambda *x: jnp.stack(x), g0, g1), jax.tree.map(lambda *x: jnp.stack(x), s0, m))
    np.testing.assert_allclose(f[0], f[1], atol=1e-4)  # same roll, same offset in the gate's yaw frame


def test_grow_library_flies_each_start_with_its_nearest_plan_and_keeps_the_successful_flights(monkeypatch):
    """The new starts are the library's own last four problems (same key), behind two decoys: each must be flown by
    the teacher of its own plan (nearest, start carried unchanged), and exactly the flights reported successful come
    back, as their own problems with the flown actions."""
    cfg = dataclasses.replace(CFG, episode_steps=110)
    key = jax.random.PRNGKey(5)
    gates, starts, goals = fe.sample_problem_batch(cfg, key, 4)
    decoys = fe.sample_problem_batch(cfg, jax.random.PRNGKey(55), 2)
    hover = np.asarray(fe.knots_to_actions(fe.hover_knots(P, 60, 5), 60, 5))
    us = hover[None] + np.random.default_rng(2).uniform(-0.05, 0.05, (6, 60, 4)).astype(np.float32)
    library = (
        *jax.tree.map(lambda a, b: np.concatenate([np.asarray(a), np.asarray(b)]), decoys, (gates, starts, goals)),
        us,
    )
    real, seen = dm.fly_tracked, {}

    def spy(env_cfg, teachers, g, s, go, k, *args, **kw):
        out = dict(real(env_cfg, teachers, g, s, go, k, *args, **kw))
        seen.update(teachers=teachers, out=dict(out))
        out["success"] = np.array([True, False, True, False])
        return out

    monkeypatch.setattr(dm, "fly_tracked", spy)
    (ng, ns, ngo, nu), rate = dm.grow_library(tk.TrackingConfig(), cfg, library, key, 4)
    assert rate == 0.5
    np.testing.assert_array_equal(np.asarray(seen["teachers"].us), us[2:])  # each start's own plan, not a decoy
    own = jax.vmap(lambda g, st, go, u: tk.build(tk.TrackingConfig(), P, g, st, go, u))(gates, starts, goals, us[2:])
    np.testing.assert_allclose(np.asarray(seen["teachers"].xs), np.asarray(own.xs), atol=1e-4)
    for a, b in zip(jax.tree.leaves((gates, starts, goals)), jax.tree.leaves((ng, ns, ngo))):
        np.testing.assert_array_equal(np.asarray(a)[[0, 2]], np.asarray(b))
    np.testing.assert_array_equal(nu, np.asarray(seen["out"]["action"])[[0, 2], :60])


def test_a_plan_library_survives_a_round_trip_and_a_foreign_file_is_refused(tmp_path):
    gates, starts, goals = fe.sample_problem_batch(CFG, jax.random.PRNGKey(7), 3)
    us = np.random.default_rng(3).uniform(-1, 1, (3, 20, 4)).astype(np.float32)
    path = str(tmp_path / "lib.npz")
    dm.save_library(path, (gates, starts, goals, us))
    g, s, go, u = dm.load_library(path, CFG)
    assert isinstance(g, Gate) and isinstance(s, QuadState)
    for a, b in zip(jax.tree.leaves((gates, starts, goals, us)), jax.tree.leaves((g, s, go, u))):
        np.testing.assert_array_equal(np.asarray(a), np.asarray(b))
    assert sorted(p.name for p in tmp_path.iterdir()) == ["lib.npz"]  # no temporary file left
    with pytest.raises(ValueError, match="L = 3"):
        dm.save_library(str(tmp_path / "bad.npz"), (gates, starts, goals, us[:2]))
    np.savez(tmp_path / "plans.npz", action=us)  # a demonstrations file, not a library
    with pytest.raises(ValueError, match="not a plan library"):
        dm.load_library(str(tmp_path / "plans.npz"), CFG)
    from mjx_gap.train import bc

    with pytest.raises(SystemExit):
        bc.main(["--track-library", path, "--out", str(tmp_path / "o")])


def test_oversampled_repeats_the_steep_plans_after_the_library(tmp_path, capsys):
    gates, starts, goals = fe.sample_problem_batch(CFG, jax.random.PRNGKey(8), 12)
    us = np.random.default_rng(4).uniform(-1, 1, (12, 5, 4)).astype(np.float32)
    rolls = np.abs(dm.gate_rolls_deg(gates))
    deg = float(np.median(rolls))
    steep = np.flatnonzero(rolls >= deg)
    assert 0 < steep.size < 12  # some plans steep, some not: a real check
    g, s, go, u = dm.oversampled(gates, starts, goals, us, deg, 3)
    assert go.shape[0] == 12 + 2 * steep.size and u.shape == (12 + 2 * steep.size, 5, 4)
    np.testing.assert_array_equal(u[:12], us)  # the library first, as given
    np.testing.assert_array_equal(u[12:], np.concatenate([us[steep], us[steep]]))  # then the steep plans twice
    np.testing.assert_array_equal(np.asarray(g.quat[12:]), np.asarray(jnp.concatenate([gates.quat[steep]] * 2)))
    np.testing.assert_array_equal(np.asarray(s.pos[12:]), np.asarray(jnp.concatenate([starts.pos[steep]] * 2)))
    assert (np.abs(dm.gate_rolls_deg(g)[12:]) >= deg).all()
    same = dm.oversampled(gates, starts, goals, us, deg, 1)
    np.testing.assert_array_equal(same[3], us)
    with pytest.raises(ValueError, match="at least 1"):
        dm.oversampled(gates, starts, goals, us, deg, 0)
    from mjx_gap.train import bc

    for bad in (
        ["--track-oversample", "60", "2"],
        ["--track", "--track-oversample", "95", "2"],
        ["--track", "--track-oversample", "60", "1.5"],
    ):
        with pytest.raises(SystemExit):
            bc.main(["--demos", str(tmp_path / "d.npz"), "--out", str(tmp_path / "o"), *bad])
        assert "--track-oversample" in capsys.readouterr().err  # refused for the option, not the missing file


def test_library_from_policy_keeps_the_policys_successful_flights_as_plans():
    """The committed QPG expert flies from eight starts: the plans kept are exactly the flights that succeed, with the
    policy's own first actions. Replayed open loop and continued by the same policy, each kept plan succeeds again and
    each dropped start fails again (an independent path: ``record`` with a policy tail)."""
    run, steps = "pretrained/expert_first", 60  # the QPG expert: about half its flights succeed
    key = jax.random.PRNGKey(11)
    (g, s, go, u), rate = dm.library_from_policy(CFG, run, key, 8, steps, chunk=4)
    gates, starts, goals = fe.sample_problem_batch(CFG, key, 8)
    rec = dm.record(
        CFG,
        dm.fly_policy(CFG, run, gates, starts, goals, steps)[3],
        gates,
        starts,
        goals,
        tail_policy=run,
        tail_steps=CFG.episode_steps - steps,
    )
    kept = np.flatnonzero(rec["success"])
    assert 0 < kept.size < 8  # some flights kept, some dropped: both are checked
    assert rate == pytest.approx(kept.size / 8) and u.shape == (kept.size, steps, 4)
    np.testing.assert_allclose(u, rec["action"][kept, :steps], atol=1e-5)
    for a, b in zip(jax.tree.leaves((gates, starts, goals)), jax.tree.leaves((g, s, go))):
        np.testing.assert_array_equal(np.asarray(a)[kept], np.asarray(b))
    with pytest.raises(ValueError, match="steps"):
        dm.library_from_policy(CFG, run, key, 8, CFG.episode_steps + 1)


def test_train_bc_refuses_a_bad_seed_policy(tmp_path, capsys):
    from mjx_gap.train import bc

    for bad in (
        ["--track-seed-policy", "pretrained/expert_track", "8"],  # without --track
        ["--track", "--track-seed-policy", str(tmp_path), "8"],  # not a run directory
        ["--track", "--track-seed-policy", "pretrained/expert_track", "0"],
        ["--track", "--track-seed-policy", "pretrained/expert_track", "2.5"],
    ):
        with pytest.raises(SystemExit):
            bc.main([*bad, "--init-from", "pretrained/expert_track", "--out", str(tmp_path / "o")])
        assert "--track-seed-policy" in capsys.readouterr().err
    assert not (tmp_path / "o").exists()

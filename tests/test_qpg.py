"""QPG pieces against plain loops and hand-worked values; the trainer end to end on a tiny run."""

import dataclasses

import jax
import jax.flatten_util
import jax.numpy as jnp
import numpy as np
import pytest

from mjx_gap.algos.qpg.losses import actor_objective, td_lambda


def td_lambda_reference(r, d, v, gamma, lam):
    """Plain-loop λ-returns by definition: G^λ_k = (1-λ) Σ_n λ^{n-1} G^(n)_k + λ^{N-1} G^(N)_k within the
    segment that ends at the next episode end or the horizon (N steps), G^(n) the n-step return."""
    h, e = r.shape
    out = np.zeros((h, e))
    for j in range(e):
        for k in range(h):
            end = k
            while end < h - 1 and not d[end, j]:
                end += 1
            n_max = end - k + 1

            def nstep(n, k=k, j=j):
                g = sum(gamma**i * r[k + i, j] for i in range(n))
                return g + gamma**n * v[k + n - 1, j]

            g = sum((1 - lam) * lam ** (n - 1) * nstep(n) for n in range(1, n_max))
            out[k, j] = g + lam ** (n_max - 1) * nstep(n_max)
    return out


def test_td_lambda_matches_plain_loop():
    rng = np.random.default_rng(0)
    h, e = 12, 5
    r = rng.normal(size=(h, e))
    v = rng.normal(size=(h, e))
    d = rng.random((h, e)) < 0.15
    got = np.asarray(td_lambda(jnp.asarray(r), jnp.asarray(d), jnp.asarray(v), 0.9, 0.8))
    np.testing.assert_allclose(got, td_lambda_reference(r, d, v, 0.9, 0.8), rtol=1e-4, atol=1e-5)
    # λ = 0 is one-step TD, λ = 1 the Monte-Carlo return to the segment end
    np.testing.assert_allclose(np.asarray(td_lambda(jnp.asarray(r), jnp.asarray(d), jnp.asarray(v), 0.9, 0.0)),
                               r + 0.9 * v, rtol=1e-5, atol=1e-6)  # fmt: skip


def test_actor_objective_hand_worked():
    g = 0.5
    r = jnp.array([[1.0], [2.0], [4.0]])
    v = jnp.array([[10.0], [20.0], [40.0]])
    # no episode end: 1 + g·2 + g²·4 + g³·40
    assert float(actor_objective(r, jnp.zeros((3, 1), bool), v, g)[0]) == pytest.approx(1 + 1 + 1 + 5)
    # episode ends after step 0 (value 10 bootstrapped), new segment restarts the discount
    d = jnp.array([[True], [False], [False]])
    assert float(actor_objective(r, d, v, g)[0]) == pytest.approx((1 + g * 10) + (2 + g * 4 + g**2 * 40))


def test_no_gradient_crosses_a_reset():
    """d objective / d r_k for k before an episode end is independent of what follows it."""
    g = 0.9
    d = jnp.array([[False], [True], [False], [False]])

    def f(r):
        return actor_objective(r, d, jnp.zeros((4, 1)), g)[0]

    grad = np.asarray(jax.grad(f)(jnp.ones((4, 1))))[:, 0]
    np.testing.assert_allclose(grad, [1.0, g, 1.0, g], rtol=1e-6)


def test_stopped_terminal_value_is_bptt():
    """With the terminal value stop-gradiented, the objective's gradient equals h-step BPTT's."""
    r_of = lambda th: jnp.stack([th * k for k in range(1, 5)])[:, None]  # noqa: E731
    v_of = lambda th: jnp.full((4, 1), th**2)  # noqa: E731
    d = jnp.zeros((4, 1), bool)
    g_stop = jax.grad(lambda th: actor_objective(r_of(th), d, jax.lax.stop_gradient(v_of(th)), 0.9)[0])(1.5)
    g_bptt = jax.grad(lambda th: actor_objective(r_of(th), d, jnp.zeros((4, 1)), 0.9)[0])(1.5)
    g_full = jax.grad(lambda th: actor_objective(r_of(th), d, v_of(th), 0.9)[0])(1.5)
    assert float(g_stop) == pytest.approx(float(g_bptt)) and abs(float(g_full - g_bptt)) > 0.1


def test_learning_rates_decay_over_the_whole_run():
    """The critic takes epochs x minibatches updates per iteration: its schedule must span all of them
    (a schedule counted in iterations would reach 0 after 1/16 of the run)."""
    from mjx_gap.algos.qpg.train import QPGConfig, lr_schedules

    cfg = QPGConfig(iterations=1000, critic_epochs=8, critic_minibatches=4)
    actor, critic = lr_schedules(cfg)
    assert float(actor(500)) == pytest.approx(cfg.actor_lr / 2)
    assert float(critic(500 * 32)) == pytest.approx(cfg.critic_lr / 2)
    assert float(critic(999 * 32)) > 0.0
    # with imitation passes the actor takes 1 + epochs x minibatches updates an iteration
    dagger = QPGConfig(iterations=1000, teacher_from="pretrained/expert_track", teacher_weight=1.0, qpg_weight=0.0,
                       imitation_epochs=3, imitation_minibatches=4)  # fmt: skip
    assert float(lr_schedules(dagger)[0](500 * 13)) == pytest.approx(dagger.actor_lr / 2)


@pytest.fixture(scope="module")
def curriculum_run(tmp_path_factory):
    """One 4-iteration run with the roll curriculum (threshold 0: every evaluation widens the range by 30 degrees),
    shared by the resume and curriculum tests below (one compiled trainer and evaluation for both)."""
    import math

    from mjx_gap.algos.qpg.train import PRESETS, train

    env = dataclasses.replace(PRESETS["cpu"].env, episode_steps=40, goal_hold_steps=10, gate_roll_max=math.pi / 2)
    cfg = dataclasses.replace(PRESETS["cpu"], env=env, num_envs=8, horizon=8, iterations=4, eval_every=1, eval_envs=8,
                              checkpoint_every=2, hidden=(32, 32), critic_epochs=1, roll_curriculum=True,
                              roll_start_deg=0, roll_step_deg=30, roll_threshold=0.0)  # fmt: skip
    root = tmp_path_factory.mktemp("qpg")
    return cfg, root, train(cfg, str(root / "a"), log=lambda *_: None)


@pytest.mark.slow
def test_trainer_runs_resumes_exactly_and_evaluates(curriculum_run):
    import os

    from mjx_gap.algos.qpg.train import evaluate, load_policy, make_policy, train

    cfg, root, full = curriculum_run
    quiet = lambda *_: None  # noqa: E731
    half = train(cfg, str(root / "b"), log=quiet, stop_at=2)
    assert int(half.iteration) == 2
    with pytest.raises(ValueError, match="different config"):
        train(dataclasses.replace(cfg, seed=1), str(root / "b"), log=quiet)
    res = train(cfg, str(root / "b"), log=quiet)  # resumes from iteration 2, the curriculum's range with it
    assert int(res.iteration) == 4 and float(res.gate_roll_max) == float(full.gate_roll_max)
    for a_, b_ in zip(jax.tree.leaves(full.actor_params), jax.tree.leaves(res.actor_params)):
        np.testing.assert_allclose(a_, b_, rtol=1e-5, atol=1e-6)
    assert os.path.exists(root / "a" / "eval.csv") and os.path.exists(root / "a" / "metrics.csv")
    events = [f for f in os.listdir(root / "a" / "tb") if f.startswith("events.out.tfevents")]
    assert events and os.path.getsize(root / "a" / "tb" / events[0]) > 100
    cfg2, ap, stats, _, _ = load_policy(str(root / "a"))
    assert cfg2 == cfg
    ev = evaluate(cfg.env, make_policy(cfg, ap, stats), jax.random.PRNGKey(0), 4, batch=4)
    assert 0.0 <= ev["success"] <= 1.0 and ev["episodes"] == 4
    # <out>/best: the policy of the first periodic evaluation with the highest success, which it reproduces
    import json

    from mjx_gap.env import full_distribution

    rows = np.loadtxt(root / "a" / "eval.csv", delimiter=",", skiprows=1, usecols=(0, 3), ndmin=2)
    best = json.loads((root / "a" / "best" / "config.json").read_text())
    assert best["iteration"] == int(rows[np.argmax(rows[:, 1]), 0]) and best["eval_success"] == rows[:, 1].max()
    _, bap, bstats, _, _ = load_policy(str(root / "a" / "best"))
    key = jax.random.PRNGKey(10_000 + best["iteration"] - 1)
    again = evaluate(full_distribution(cfg.env), make_policy(cfg, bap, bstats), key, cfg.eval_envs, batch=cfg.eval_envs)
    assert again["success"] == best["eval_success"]


def test_value_grad_weight_warmup_and_ramp():
    from mjx_gap.algos.qpg.train import QPGConfig, value_grad_weight

    cfg = QPGConfig(value_grad_warmup=10, value_grad_ramp=4)
    w = [float(value_grad_weight(cfg, jnp.asarray(i))) for i in (0, 9, 10, 11, 13, 100)]
    assert w == pytest.approx([0.0, 0.0, 0.25, 0.5, 1.0, 1.0])
    assert float(value_grad_weight(QPGConfig(value_grad_warmup=0, value_grad_ramp=1), jnp.asarray(0))) == 1.0


def test_state_features_mask_the_action_channels_of_the_observation():
    """STATE_FEATURES must mark exactly the entries of the privileged observation that u_{k-1} and the
    thrust (accelerometer) write: the terminal adjoint is cut there and nowhere else."""
    from mjx_gap.algos.qpg.train import STATE_FEATURES
    from mjx_gap.env import EnvConfig, GapEnv

    env = GapEnv(EnvConfig(physics="jax"))
    s = env.reset(jax.random.PRNGKey(0))
    k = jax.random.PRNGKey(1)
    base = np.asarray(env.observe(s, k)["privileged"])
    moved = np.asarray(env.observe(s.replace(prev_action=s.prev_action + 0.3,
                                             quad=s.quad.replace(thrust=s.quad.thrust + 2.0)), k)["privileged"])  # fmt: skip
    changed = ~np.isclose(base, moved)
    assert STATE_FEATURES.shape == base.shape
    # the action channels are the accelerometer (its x, y are 0 without disturbances) and u_{k-1}
    assert not np.any(changed & STATE_FEATURES) and changed[9] and changed[25:29].all()
    assert np.flatnonzero(~STATE_FEATURES).tolist() == [7, 8, 9, 25, 26, 27, 28]
    # and a change of the kinematic state moves only unmasked features
    moved = np.asarray(env.observe(s.replace(quad=s.quad.replace(pos=s.quad.pos + 0.1)), k)["privileged"])
    changed = ~np.isclose(base, moved)
    assert changed.any() and not np.any(changed & ~STATE_FEATURES)


def test_evaluation_compiles_once_per_architecture():
    """New weights of the same configuration reuse the compiled evaluation (no re-jit per evaluation)."""
    from mjx_gap.algos.qpg.train import PRESETS, _eval_runner, evaluate, make_policy, make_trainer

    env = dataclasses.replace(PRESETS["cpu"].env, episode_steps=12, goal_hold_steps=4)
    cfg = dataclasses.replace(PRESETS["cpu"], env=env, num_envs=4, horizon=4, hidden=(16, 16), critic_epochs=1)
    init, _ = make_trainer(cfg)
    a, b = init(jax.random.PRNGKey(0)), init(jax.random.PRNGKey(1))
    before = _eval_runner.cache_info().misses
    r1 = evaluate(cfg.env, make_policy(cfg, a.actor_params, a.obs_stats), jax.random.PRNGKey(0), 4, batch=4)
    r2 = evaluate(cfg.env, make_policy(cfg, b.actor_params, b.obs_stats), jax.random.PRNGKey(0), 4, batch=4)
    assert _eval_runner.cache_info().misses == before + 1
    assert r1["episodes"] == r2["episodes"] == 4


def test_evaluate_mean_return_equals_a_plain_loop_over_single_world_steps():
    """``evaluate``'s mean return is SPEC §6's reward summed over each episode's steps (its last one included, none
    after it): the same as stepping each of its episodes alone, unbatched, until ``done``. One policy flies the whole
    episodes, another cuts the thrust so that episodes end early on the floor."""
    from mjx_gap.algos.qpg.train import PRESETS, evaluate, make_policy, make_trainer
    from mjx_gap.env import GapEnv

    env_cfg = dataclasses.replace(PRESETS["cpu"].env, physics="jax", episode_steps=60, goal_hold_steps=4)
    cfg = dataclasses.replace(PRESETS["cpu"], env=env_cfg, num_envs=4, horizon=4, hidden=(16, 16), critic_epochs=1)
    ts = make_trainer(cfg)[0](jax.random.PRNGKey(3))
    actor = make_policy(cfg, ts.actor_params, ts.obs_stats)
    env, key = GapEnv(env_cfg), jax.random.PRNGKey(5)
    step = jax.jit(env.step)
    _, k = jax.random.split(key)  # evaluate's key for its one batch
    cut = jnp.array([-1.0, 0.0, 0.0, 0.0])
    for policy, act, early in (
        (actor, jax.jit(lambda o: actor.step(o, jnp.zeros(0))[0]), False),
        (lambda p: cut + 0.0 * p[:4], lambda o: cut, True),
    ):
        ev = evaluate(env_cfg, policy, key, 3, batch=3)
        returns, lengths = [], []
        for kk in jax.random.split(k, 3):
            s, ret, t = env.reset(kk), 0.0, 0
            while t < env_cfg.episode_steps and not bool(s.done):
                s = step(s, act(s.obs))
                ret, t = ret + float(s.reward), t + 1
            returns.append(ret)
            lengths.append(t)
        assert any(r != 0.0 for r in returns)
        if early:  # the thrust cut ends episodes before the last step, so steps after `done` would count
            assert min(lengths) < env_cfg.episode_steps
        assert ev["mean_return"] == pytest.approx(np.mean(returns), rel=1e-4, abs=1e-3)


def test_reset_each_iteration_starts_every_rollout_from_fresh_episodes():
    """With ``reset_each_iteration`` each rollout flies the first h steps of fresh episodes: no world is past step h
    after an iteration, and an iteration's outcome (weights, worlds) does not depend on where the last rollout left
    the worlds; without it the desynchronised worlds continue from there."""
    from mjx_gap.algos.qpg.train import PRESETS, trainer_parts

    env = dataclasses.replace(PRESETS["cpu"].env, physics="jax")
    # no critic: the option touches the rollout's start alone, and a critic-free iteration compiles faster
    base = dataclasses.replace(PRESETS["cpu"], env=env, num_envs=8, horizon=6, hidden=(16, 16), critic=False)
    for on in (True, False):
        cfg = dataclasses.replace(base, reset_each_iteration=on)
        parts = trainer_parts(cfg)
        step = jax.jit(parts["iteration"])
        ts, _ = step(parts["init"](jax.random.PRNGKey(0)))
        # the same training state with its worlds moved elsewhere
        moved = ts.replace(
            env_state=ts.env_state.replace(quad=ts.env_state.quad.replace(pos=ts.env_state.quad.pos + 0.2))
        )
        a, _ = step(ts)
        b, _ = step(moved)
        same_worlds = np.allclose(np.asarray(a.env_state.quad.pos), np.asarray(b.env_state.quad.pos))
        same_actor = all(
            np.allclose(x, y) for x, y in zip(jax.tree.leaves(a.actor_params), jax.tree.leaves(b.actor_params))
        )
        steps = np.asarray(a.env_state.step)
        if on:
            assert same_worlds and same_actor
            assert steps.max() <= cfg.horizon and (steps == cfg.horizon).any()
        else:
            assert not same_worlds and not same_actor
            assert steps.max() > cfg.horizon  # desynchronised step counters, continued


def test_eval_same_episodes_evaluates_every_iteration_on_one_set_of_episodes(tmp_path):
    """With ``eval_same_episodes`` the periodic evaluations of one policy after different iterations are the same
    episodes (identical rows but the iteration); without it each iteration draws its own."""
    import csv

    from mjx_gap.algos.qpg.train import PRESETS, _evaluate_run, make_trainer

    env = dataclasses.replace(PRESETS["cpu"].env, episode_steps=12, goal_hold_steps=4)
    base = dataclasses.replace(PRESETS["cpu"], env=env, num_envs=4, horizon=4, hidden=(16, 16), critic_epochs=1,
                               eval_envs=8, roll_curriculum=False)  # fmt: skip
    ts = make_trainer(base)[0](jax.random.PRNGKey(0))
    quiet = lambda *_: None  # noqa: E731
    rows = {}
    for same in (False, True):
        out = tmp_path / str(same)
        out.mkdir()
        cfg = dataclasses.replace(base, eval_same_episodes=same)
        for it in (9, 19):
            _evaluate_run(cfg, str(out), ts, it, env.gate_roll_max, 0.0, None, quiet)
        with open(out / "eval.csv") as f:
            rows[same] = [{k: v for k, v in r.items() if k not in ("iteration",)} for r in csv.DictReader(f)]
    assert rows[True][0] == rows[True][1]
    assert rows[False][0]["mean_speed"] != rows[False][1]["mean_speed"]
    # the shared episodes are those an evaluation after iteration 1 draws (key 10,000), not iteration 10's
    assert rows[True][0]["mean_speed"] != rows[False][0]["mean_speed"]


def test_sgd_actor_optimizer_steps_actor_lr_along_the_clipped_gradient():
    """actor_optimizer="sgd": an update is -actor_lr x the gradient clipped to grad_clip (a step of length
    actor_lr x grad_clip along it when larger); Adam's first step moves every weight by about actor_lr instead;
    the critic keeps Adam; unknown names are refused."""
    import optax

    from mjx_gap.algos.qpg.train import QPGConfig, _optimizers

    g = {"a": jnp.array([3.0, -4.0]), "b": jnp.array([[0.0, 12.0]])}  # |g| = 13
    params = jax.tree.map(jnp.zeros_like, g)
    cfg = QPGConfig(actor_optimizer="sgd", actor_lr=0.01, grad_clip=1.0)
    actor_opt, critic_opt = _optimizers(cfg)
    upd, _ = actor_opt.update(g, actor_opt.init(params), params)
    new = optax.apply_updates(params, upd)
    np.testing.assert_allclose(new["a"], [-0.01 * 3 / 13, 0.01 * 4 / 13], rtol=1e-5)
    np.testing.assert_allclose(new["b"], [[0.0, -0.01 * 12 / 13]], rtol=1e-5)
    small = jax.tree.map(lambda x: x / 130, g)  # |g| = 0.1 < grad_clip: not rescaled
    upd, _ = actor_opt.update(small, actor_opt.init(params), params)
    np.testing.assert_allclose(upd["a"], -0.01 * small["a"], rtol=1e-5)
    # Adam (the default, and the critic's in both): its first step is about lr x sign(g) for every weight
    for opt, lr in ((_optimizers(QPGConfig(actor_lr=0.01))[0], 0.01), (critic_opt, cfg.critic_lr)):
        upd, _ = opt.update(g, opt.init(params), params)
        np.testing.assert_allclose(np.abs(upd["a"]), lr, rtol=1e-3)
    with pytest.raises(ValueError, match="actor_optimizer"):
        QPGConfig(actor_optimizer="rmsprop")
    # rates and factors out of their ranges are refused where the config is made, not found mid-run
    for bad, match in ((dict(gamma=0.0), "gamma"), (dict(lam=1.5), "lam"), (dict(actor_lr=-1e-3), "actor_lr"),
                       (dict(critic_lr=0.0), "critic_lr"), (dict(grad_clip=0.0), "grad_clip"),
                       (dict(target_alpha=1.5), "target_alpha"), (dict(reward_scale=0.0), "reward_scale")):  # fmt: skip
        with pytest.raises(ValueError, match=match):
            QPGConfig(**bad)
    QPGConfig(gamma=1.0, lam=0.0, target_alpha=0.0)  # the ranges' ends are allowed


def test_roll_curriculum_widens_on_success_and_caps():
    import math

    from mjx_gap.algos.qpg.train import QPGConfig, initial_roll, widen_roll
    from mjx_gap.env import EnvConfig

    cfg = QPGConfig(env=EnvConfig(gate_roll_max=math.radians(25)), roll_curriculum=True, roll_start_deg=10,
                    roll_step_deg=10, roll_threshold=0.6)  # fmt: skip
    r0 = initial_roll(cfg)
    assert r0 == pytest.approx(math.radians(10))
    assert widen_roll(cfg, r0, 0.59) == r0
    r1 = widen_roll(cfg, r0, 0.6)
    assert r1 == pytest.approx(math.radians(20))
    assert widen_roll(cfg, r1, 0.9) == pytest.approx(math.radians(25))  # capped at the env's range
    off = dataclasses.replace(cfg, roll_curriculum=False)
    assert initial_roll(off) == pytest.approx(math.radians(25)) and widen_roll(off, r0, 1.0) == r0


def test_reset_takes_a_traced_roll_range():
    from mjx_gap import math as qm
    from mjx_gap.env import EnvConfig, GapEnv

    env = GapEnv(EnvConfig())
    keys = jax.random.split(jax.random.PRNGKey(0), 256)

    @jax.jit
    def rolls(limit):
        s = jax.vmap(lambda k: env.reset(k, limit))(keys)
        return jax.vmap(qm.roll_pitch)(s.gate.quat)[0]

    small, big = np.abs(np.asarray(rolls(0.2))), np.abs(np.asarray(rolls(2.0)))
    assert small.max() <= 0.2 + 1e-5 and small.max() > 0.15
    assert big.max() <= np.pi / 2 + 1e-5 and big.max() > 1.4  # capped at the config's ±90°


def test_curriculum_run_records_its_range_and_init_from_copies(curriculum_run):
    import math
    import os

    from mjx_gap.algos.qpg.train import load_policy, make_trainer, train

    cfg, root, ts = curriculum_run
    assert float(ts.gate_roll_max) == pytest.approx(math.radians(90), abs=1e-6)
    with open(root / "a" / "curriculum.csv") as f:
        rows = f.read().splitlines()
    assert [float(r.split(",")[2]) for r in rows[1:]] == pytest.approx([0, 30, 60])
    assert os.path.exists(root / "a" / "metrics.csv")
    # fine-tuning starts from the run's networks (the same trainer otherwise: its compilation is cached)
    ft = dataclasses.replace(cfg, init_from=str(root / "a"), seed=5)
    _, ap, stats, _, _ = load_policy(str(root / "a"))
    ts2 = train(ft, str(root / "ft"), log=lambda *_: None, stop_at=0)
    init, _ = make_trainer(ft)
    fresh = init(jax.random.PRNGKey(ft.seed))
    moved = [float(np.abs(a - b).max()) for a, b in zip(jax.tree.leaves(ts2.actor_params), jax.tree.leaves(ap))]
    assert max(moved) < 0.05  # one small step from the loaded weights ...
    far = [float(np.abs(a - b).max()) for a, b in zip(jax.tree.leaves(fresh.actor_params), jax.tree.leaves(ap))]
    assert max(far) > 0.05  # ... which differ from a fresh initialisation
    # actor_only (a cold-start fine-tune of a visual actor): the run's actor, the fresh critic and normaliser
    from mjx_gap.algos.qpg.train import init_from_run

    only = init_from_run(fresh, str(root / "a"), actor_only=True)
    for got, want in ((only.actor_params, ap), (only.critic_params, fresh.critic_params),
                      (only.target_params, fresh.target_params), (only.obs_stats, fresh.obs_stats)):  # fmt: skip
        for a, b in zip(jax.tree.leaves(got), jax.tree.leaves(want)):
            np.testing.assert_array_equal(np.asarray(a), np.asarray(b))
    with pytest.raises(ValueError, match="init_critic=False"):
        dataclasses.replace(cfg, init_from=str(root / "a"), init_critic=False)


def test_mastered_roll_reads_the_curriculum(tmp_path):
    import math

    from mjx_gap.algos.qpg.train import QPGConfig, mastered_roll
    from mjx_gap.env import EnvConfig

    cfg = QPGConfig(env=EnvConfig(gate_roll_max=math.radians(90)), roll_curriculum=True, roll_threshold=0.6)
    d = tmp_path / "run"
    d.mkdir()
    (d / "curriculum.csv").write_text(
        "iteration,minutes,roll_deg,success,clean,collision,stalled,next_roll_deg\n"
        "100,1,0,0.8,0.8,0.2,0,10\n200,2,10,0.7,0.7,0.3,0,20\n300,3,20,0.3,0.3,0.7,0,20\n"
    )
    assert mastered_roll(str(d), cfg) == pytest.approx(math.radians(10))  # the widest range that passed
    plain = dataclasses.replace(cfg, roll_curriculum=False, env=EnvConfig(gate_roll_max=0.0))
    assert mastered_roll(str(d), plain) == 0.0


def test_csv_rows_keep_the_columns_of_an_existing_file(tmp_path):
    import csv

    from mjx_gap.algos.qpg.train import append_csv_row

    path = str(tmp_path / "eval.csv")
    append_csv_row(path, {"iteration": 1, "success": 0.5})
    append_csv_row(path, {"iteration": 2, "success": 0.75, "missed": 0.1})  # a newer metric: dropped
    append_csv_row(path, {"iteration": 3})  # a missing one: left empty
    with open(path, newline="") as f:
        rows = list(csv.reader(f))
    assert rows == [["iteration", "success"], ["1", "0.5"], ["2", "0.75"], ["3", ""]]


def test_tensorboard_scalars_skip_undefined_values():
    from mjx_gap.algos.qpg.train import _tb_scalars

    class Writer:
        def __init__(self):
            self.got, self.flushed = {}, False

        def add_scalar(self, tag, value, step):
            self.got[tag] = (value, step)

        def flush(self):
            self.flushed = True

    w = Writer()
    row = {"iteration": 5, "time_to_pass_s": float("nan"), "success": np.float32(0.25), "note": "x", "n": 3}
    _tb_scalars(w, "eval", row, 5, flush=True)
    assert w.got == {"eval/success": (0.25, 5), "eval/n": (3.0, 5)} and w.flushed
    _tb_scalars(None, "eval", row, 5)  # no writer: nothing to do


def test_actor_warmup_trains_only_the_critic_first(tmp_path):
    from mjx_gap.algos.qpg.train import PRESETS, make_trainer

    env = dataclasses.replace(PRESETS["cpu"].env, episode_steps=40, goal_hold_steps=10)
    cfg = dataclasses.replace(PRESETS["cpu"], env=env, num_envs=8, horizon=8, iterations=4, hidden=(32, 32),
                              critic_epochs=1, actor_warmup=2)  # fmt: skip
    init, step = make_trainer(cfg)
    ts0 = init(jax.random.PRNGKey(0))
    ts1, _ = step(ts0)
    ts2, _ = step(ts1)
    ts3, _ = step(ts2)
    diff = lambda a, b: max(float(jnp.abs(x - y).max()) for x, y in zip(jax.tree.leaves(a), jax.tree.leaves(b)))  # noqa: E731
    assert diff(ts2.actor_params, ts0.actor_params) == 0.0 and diff(ts2.actor_opt, ts0.actor_opt) == 0.0
    assert diff(ts2.obs_stats, ts0.obs_stats) == 0.0  # the normaliser is part of the held actor
    assert diff(ts1.critic_params, ts0.critic_params) > 0.0  # the critic learns meanwhile
    assert diff(ts3.actor_params, ts2.actor_params) > 0.0  # then the actor
    assert diff(ts3.obs_stats, ts2.obs_stats) > 0.0  # and the normaliser


def test_update_normaliser_false_keeps_the_normaliser_while_the_actor_learns():
    from mjx_gap.algos.qpg.train import PRESETS, make_trainer

    env = dataclasses.replace(PRESETS["cpu"].env, episode_steps=40, goal_hold_steps=10)
    cfg = dataclasses.replace(PRESETS["cpu"], env=env, num_envs=4, horizon=4, hidden=(16, 16), critic_epochs=1,
                              value_grad_warmup=0, update_normaliser=False)  # fmt: skip
    init, step = make_trainer(cfg)
    ts0 = init(jax.random.PRNGKey(0))
    ts1, _ = step(ts0)
    leaves = lambda t: jax.tree.leaves(t)  # noqa: E731
    assert all(bool((x == y).all()) for x, y in zip(leaves(ts1.obs_stats), leaves(ts0.obs_stats)))
    assert any(bool((x != y).any()) for x, y in zip(leaves(ts1.actor_params), leaves(ts0.actor_params)))


def test_obs_gradient_changes_the_actor_gradient_and_not_the_loss():
    """QPG stops the gradient at every observation; obs_gradient=True lets it flow through the closed loop: the
    same rollout and loss, another (finite) gradient."""
    from mjx_gap.algos.qpg.train import PRESETS, trainer_parts

    env = dataclasses.replace(PRESETS["cpu"].env, episode_steps=40, goal_hold_steps=10, physics="jax")
    cfg = dataclasses.replace(PRESETS["cpu"], env=env, num_envs=2, horizon=6, hidden=(8, 8), critic_epochs=1)
    out = {}
    for flag in (False, True):
        parts = trainer_parts(dataclasses.replace(cfg, obs_gradient=flag))
        ts = parts["init"](jax.random.PRNGKey(0))
        eps = jax.random.normal(jax.random.PRNGKey(1), (cfg.horizon, cfg.num_envs, 4))
        out[flag] = jax.value_and_grad(parts["rollout_loss"], has_aux=True)(ts.actor_params, ts, eps)
    (l0, _), g0 = out[False]
    (l1, _), g1 = out[True]
    assert float(l0) == pytest.approx(float(l1), rel=1e-5)
    flat0, flat1 = jax.flatten_util.ravel_pytree(g0)[0], jax.flatten_util.ravel_pytree(g1)[0]
    assert bool(jnp.all(jnp.isfinite(flat1))) and float(jnp.abs(flat1 - flat0).max()) > 1e-6


@pytest.mark.parametrize("actor", ["mlp", "visual"])
def test_train_state_types_are_a_fixed_point_of_the_iteration(actor):
    """No weak types in a fresh state and the same types after an iteration: otherwise the iteration compiles
    twice per run (fresh, then strong-typed or restored from a checkpoint)."""
    from mjx_gap.algos.qpg.train import PRESETS, make_trainer

    env = dataclasses.replace(PRESETS["cpu"].env, episode_steps=40, goal_hold_steps=10)
    if actor == "visual":
        env = dataclasses.replace(env, visual=True, cameras="forward")
    cfg = dataclasses.replace(PRESETS["cpu"], env=env, num_envs=2, horizon=2, hidden=(8, 8), critic_epochs=1,
                              actor=actor)  # fmt: skip
    init, iteration = make_trainer(cfg)
    ts = jax.eval_shape(init, jax.random.PRNGKey(0))
    out, _ = jax.eval_shape(iteration, ts)
    leaves = jax.tree_util.tree_flatten_with_path(ts)[0]
    assert [jax.tree_util.keystr(p) for p, x in leaves if x.weak_type] == []
    assert jax.tree.structure(out) == jax.tree.structure(ts)
    changed = [jax.tree_util.keystr(p) for (p, x), y in zip(leaves, jax.tree.leaves(out))
               if (x.shape, x.dtype, x.weak_type) != (y.shape, y.dtype, y.weak_type)]  # fmt: skip
    assert changed == []


def test_teacher_term_is_the_mean_imitation_error_of_the_rollout(tmp_path):
    """teacher_weight w adds w × mean over the horizon and the worlds of ‖tanh μ − teacher's action‖² at the states
    flown (the teacher's own normaliser); qpg_weight = 0 leaves that term alone, loss and gradient, against the
    error recomputed from the trajectory's observations with the evaluation's policy of the teacher."""
    from mjx_gap.algos.qpg.train import PRESETS, ActorSpec, QPGConfig, load_policy, make_policy, trainer_parts

    teacher = "pretrained/expert_track"
    env = dataclasses.replace(PRESETS["cpu"].env, episode_steps=40, goal_hold_steps=10, physics="jax")
    cfg = dataclasses.replace(PRESETS["cpu"], env=env, num_envs=3, horizon=4, hidden=(8, 8), critic_epochs=1)
    eps = jax.random.normal(jax.random.PRNGKey(1), (cfg.horizon, cfg.num_envs, 4))
    out = {}
    runs = dict(qpg={}, both=dict(teacher_weight=2.0), imitation=dict(teacher_weight=2.0, qpg_weight=0.0))
    for name, over in runs.items():
        parts = trainer_parts(dataclasses.replace(cfg, teacher_from=teacher, **over))
        ts = parts["init"](jax.random.PRNGKey(0))
        out[name] = jax.value_and_grad(parts["rollout_loss"], has_aux=True)(ts.actor_params, ts, eps)
    (l_qpg, (_, traj)), _ = out["qpg"]
    assert "imitation" not in traj  # no teacher term, no labels
    tcfg, t_actor, t_stats, _, _ = load_policy(teacher)
    t_step = jax.vmap(make_policy(tcfg, t_actor, t_stats).step, in_axes=(0, None))
    obs = traj["obs"].reshape(-1, 29)  # the privileged observation of every state flown, (h·E, 29)
    labels = t_step(dict(privileged=obs), jnp.zeros(0))[0]

    student = ActorSpec(cfg)

    def imitation(ap):
        mu = student.apply(ap, dict(privileged=obs), ts.obs_stats, None)[0]
        return jnp.mean(jnp.sum((jnp.tanh(mu) - labels) ** 2, -1))

    want, want_grad = jax.value_and_grad(imitation)(ts.actor_params)
    assert float(want) > 1e-3  # an untrained student is far from the teacher
    (l_both, (_, traj_both)), _ = out["both"]
    np.testing.assert_allclose(float(l_both), float(l_qpg) + 2 * float(want), rtol=1e-5)
    np.testing.assert_allclose(float(traj_both["imitation"].mean()), float(want), rtol=1e-5)
    (l_im, _), g_im = out["imitation"]
    np.testing.assert_allclose(float(l_im), 2 * float(want), rtol=1e-5)
    for a, b in zip(jax.tree.leaves(g_im), jax.tree.leaves(want_grad), strict=True):
        np.testing.assert_allclose(np.asarray(a), 2 * np.asarray(b), rtol=1e-4, atol=1e-7)
    with pytest.raises(ValueError, match="teacher_from"):
        QPGConfig(teacher_weight=1.0)
    with pytest.raises(ValueError, match="nothing to learn"):
        QPGConfig(qpg_weight=0.0)
    with pytest.raises(FileNotFoundError):
        trainer_parts(dataclasses.replace(cfg, teacher_from=str(tmp_path / "none"), teacher_weight=1.0))


def test_imitation_epochs_replay_the_rollouts_imitation_loss_and_lower_it():
    """imitation_epochs: the actor replayed over a rollout's stored observations and labels gives the rollout's own
    imitation loss and gradient (qpg_weight = 0); an iteration's further passes lower that loss below the one step of
    the same iteration without them (same key: same rollout)."""
    from mjx_gap.algos.qpg.train import PRESETS, QPGConfig, trainer_parts

    env = dataclasses.replace(PRESETS["cpu"].env, episode_steps=40, goal_hold_steps=10, physics="jax")
    cfg = dataclasses.replace(PRESETS["cpu"], env=env, num_envs=4, horizon=4, hidden=(8, 8), critic_epochs=1,
                              teacher_from="pretrained/expert_track", teacher_weight=2.0, qpg_weight=0.0,
                              imitation_epochs=3, imitation_minibatches=2)  # fmt: skip
    parts = trainer_parts(cfg)
    ts = parts["init"](jax.random.PRNGKey(0))
    # the exploration noise the iteration draws from ts.key, so that the rollout below is the iteration's own
    eps = jax.random.normal(jax.random.split(ts.key, 3)[1], (cfg.horizon, cfg.num_envs, 4))
    (loss, (_, traj)), grad = jax.value_and_grad(parts["rollout_loss"], has_aux=True)(ts.actor_params, ts, eps)
    replay = parts["replay_data"](dict(traj))
    assert replay["label"].shape == (4, 4, 4) and set(replay["obs"]) == {"privileged"}
    replayed = lambda ap: parts["imitation_replay"](ap, ts, replay, ts.actor_carry)  # noqa: E731
    r_loss, r_grad = jax.value_and_grad(replayed)(ts.actor_params)
    np.testing.assert_allclose(float(r_loss), float(loss), rtol=1e-6)
    for a, b in zip(jax.tree.leaves(r_grad), jax.tree.leaves(grad), strict=True):
        np.testing.assert_allclose(np.asarray(a), np.asarray(b), rtol=1e-5, atol=1e-8)
    ts1, m1 = jax.jit(parts["iteration"])(ts)
    ts0, m0 = jax.jit(trainer_parts(dataclasses.replace(cfg, imitation_epochs=0))["iteration"])(ts)
    assert "imitation_replay" in m1 and "imitation_replay" not in m0
    for m in (m0, m1):  # both iterations flew the rollout above
        np.testing.assert_allclose(float(m["imitation"]), float(loss) / cfg.teacher_weight, rtol=1e-5)
    assert float(replayed(ts1.actor_params)) < float(replayed(ts0.actor_params)) < float(r_loss)
    assert 0 < float(m1["imitation_replay"]) < float(m1["imitation"])
    for bad, match in ((dict(qpg_weight=1.0), "imitation_epochs"), (dict(imitation_minibatches=3), "divide")):
        with pytest.raises(ValueError, match=match):
            dataclasses.replace(cfg, **bad)
    with pytest.raises(ValueError, match="imitation_epochs"):
        QPGConfig(imitation_epochs=1)


def test_drop_rows_after_keeps_the_header_and_the_rows_up_to_the_iteration(tmp_path):
    from mjx_gap.algos.qpg.train import drop_rows_after

    path = tmp_path / "m.csv"
    path.write_text("iteration,x\n" + "".join(f"{i},{i * 0.5}\n" for i in range(1, 6)))
    drop_rows_after(str(path), 3)
    assert path.read_text().splitlines() == ["iteration,x", "1,0.5", "2,1.0", "3,1.5"]
    drop_rows_after(str(path), 0)
    assert path.read_text().splitlines() == ["iteration,x"]
    drop_rows_after(str(tmp_path / "missing.csv"), 3)  # nothing to do
    assert not (tmp_path / "missing.csv").exists()

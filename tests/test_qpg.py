"""QPG pieces against plain loops and hand-worked values; the trainer end to end on a tiny run."""

import jax
import jax.flatten_util
import jax.numpy as jnp
import numpy as np
import pytest

from mjx_gap.algos.qpg.losses import actor_objective, td_lambda
from mjx_gap.config import make_config, replace
from mjx_gap.env import make_env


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
    np.testing.assert_allclose(
        np.asarray(td_lambda(jnp.asarray(r), jnp.asarray(d), jnp.asarray(v), 0.9, 0.0)),
        r + 0.9 * v,
        rtol=1e-5,
        atol=1e-6,
    )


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
    from mjx_gap.algos.qpg.train import lr_schedules

    cfg = make_config(iterations=1000, critic_epochs=8, critic_minibatches=4)
    actor, critic = lr_schedules(cfg)
    assert float(actor(500)) == pytest.approx(cfg.optim.actor_lr / 2)
    assert float(critic(500 * 32)) == pytest.approx(cfg.optim.critic_lr / 2)
    assert float(critic(999 * 32)) > 0.0


@pytest.fixture(scope="module")
def curriculum_run(tmp_path_factory):
    """One 4-iteration run with the roll curriculum (threshold 0: every evaluation widens the range by 30 degrees),
    shared by the resume and curriculum tests below (one compiled trainer and evaluation for both)."""
    import math

    from mjx_gap.algos.qpg.train import PRESETS, train

    env = replace(PRESETS["cpu"].env, episode_steps=40, goal_hold_steps=10, gate_roll_max=math.pi / 2)
    cfg = replace(
        PRESETS["cpu"],
        env=env,
        num_envs=8,
        horizon=8,
        iterations=4,
        eval_every=1,
        eval_envs=8,
        checkpoint_every=2,
        hidden=(32, 32),
        critic_epochs=1,
        roll_curriculum=True,
        roll_start_deg=0,
        roll_step_deg=30,
        roll_threshold=0.0,
    )
    root = tmp_path_factory.mktemp("qpg")
    return cfg, root, train(cfg, str(root / "a"), log=lambda *_: None)


@pytest.mark.slow
def test_trainer_runs_resumes_exactly_and_evaluates(curriculum_run):
    import os

    from mjx_gap.algos.qpg.train import train
    from mjx_gap.evaluation import evaluate
    from mjx_gap.policy import load_policy, make_policy

    cfg, root, full = curriculum_run
    quiet = lambda *_: None  # noqa: E731
    half = train(cfg, str(root / "b"), log=quiet, stop_at=2)
    assert int(half.iteration) == 2
    with pytest.raises(ValueError, match="different config"):
        train(replace(cfg, seed=1), str(root / "b"), log=quiet)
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
    again = evaluate(
        full_distribution(cfg.env), make_policy(cfg, bap, bstats), key, cfg.run.eval_envs, batch=cfg.run.eval_envs
    )
    assert again["success"] == best["eval_success"]


def test_value_grad_weight_warmup_and_ramp():
    from mjx_gap.algos.qpg.train import value_grad_weight

    cfg = make_config(value_grad_warmup=10, value_grad_ramp=4)
    w = [float(value_grad_weight(cfg, jnp.asarray(i))) for i in (0, 9, 10, 11, 13, 100)]
    assert w == pytest.approx([0.0, 0.0, 0.25, 0.5, 1.0, 1.0])
    assert float(value_grad_weight(make_config(value_grad_warmup=0, value_grad_ramp=1), jnp.asarray(0))) == 1.0


def test_state_features_mask_the_action_channels_of_the_observation():
    """STATE_FEATURES must mark exactly the entries of the privileged observation that u_{k-1} and the
    thrust (accelerometer) write: the terminal adjoint is cut there and nowhere else."""
    from mjx_gap.algos.qpg.train import STATE_FEATURES
    from mjx_gap.env import EnvConfig, GapEnv

    env = GapEnv(EnvConfig(physics="jax"))
    s = env.reset(jax.random.PRNGKey(0))
    k = jax.random.PRNGKey(1)
    base = np.asarray(env.observe(s, k)["privileged"])
    moved = np.asarray(
        env.observe(s.replace(prev_action=s.prev_action + 0.3, quad=s.quad.replace(thrust=s.quad.thrust + 2.0)), k)[
            "privileged"
        ]
    )
    changed = ~np.isclose(base, moved)
    assert STATE_FEATURES.shape == base.shape
    # the action channels are the accelerometer (its x, y are 0 without disturbances) and u_{k-1}
    assert not np.any(changed & STATE_FEATURES) and changed[9] and changed[25:29].all()
    assert np.flatnonzero(~STATE_FEATURES).tolist() == [7, 8, 9, 25, 26, 27, 28]
    # and a change of the kinematic state moves only unmasked features
    moved = np.asarray(env.observe(s.replace(quad=s.quad.replace(pos=s.quad.pos + 0.1)), k)["privileged"])
    changed = ~np.isclose(base, moved)
    assert changed.any() and not np.any(changed & ~STATE_FEATURES)


def test_optimisers_clip_then_adam_with_the_configs_betas_hand_worked():
    """Two updates of the actor's optimiser against a hand-worked reference: the global-norm clip (grad_clip), then
    Adam with the config's betas, bias-corrected, at the linearly decaying learning rate."""
    from mjx_gap.algos.qpg.train import _optimizers

    cfg = make_config(iterations=100, betas=(0.5, 0.8), grad_clip=1.0, actor_lr=1e-2)
    opt, _ = _optimizers(cfg)
    x = {"w": jnp.zeros(2)}
    state = opt.init(x)
    grads = [np.array([3.0, 4.0]), np.array([0.0, 2.0])]  # norms 5 and 2: both clipped to 1
    b1, b2, eps = 0.5, 0.8, 1e-8
    m = v = np.zeros(2)
    for k, g in enumerate(grads):
        got, state = opt.update({"w": jnp.asarray(g)}, state, x)
        g = g / max(1.0, np.linalg.norm(g))
        m, v = b1 * m + (1 - b1) * g, b2 * v + (1 - b2) * g**2
        mhat, vhat = m / (1 - b1 ** (k + 1)), v / (1 - b2 ** (k + 1))
        lr = 1e-2 * (1 - k / 100)
        np.testing.assert_allclose(np.asarray(got["w"]), -lr * mhat / (np.sqrt(vhat) + eps), rtol=1e-5, atol=1e-9)


def test_target_critic_moves_by_target_alpha():
    """After one iteration the target critic is target_alpha x its old value + (1 - target_alpha) x the critic."""
    from mjx_gap.algos.qpg.train import PRESETS, make_trainer

    env = replace(PRESETS["cpu"].env, episode_steps=12, goal_hold_steps=4)
    cfg = replace(PRESETS["cpu"], env=env, num_envs=4, horizon=4, hidden=(8, 8), critic_epochs=1, target_alpha=0.5)
    init, iteration = make_trainer(cfg)
    ts = init(jax.random.PRNGKey(0))
    old = ts.target_params
    ts, _ = iteration(ts)
    for t0, c, t in zip(*(jax.tree.leaves(p) for p in (old, ts.critic_params, ts.target_params))):
        np.testing.assert_allclose(np.asarray(t), 0.5 * np.asarray(t0) + 0.5 * np.asarray(c), rtol=1e-5, atol=1e-6)


def test_evaluation_compiles_once_per_architecture():
    """New weights of the same configuration reuse the compiled evaluation (no re-jit per evaluation)."""
    from mjx_gap.algos.qpg.train import PRESETS, make_trainer
    from mjx_gap.evaluation import _eval_runner, evaluate
    from mjx_gap.policy import make_policy

    env = replace(PRESETS["cpu"].env, episode_steps=12, goal_hold_steps=4)
    cfg = replace(PRESETS["cpu"], env=env, num_envs=4, horizon=4, hidden=(16, 16), critic_epochs=1)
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
    from mjx_gap.algos.qpg.train import PRESETS, make_trainer
    from mjx_gap.env import GapEnv
    from mjx_gap.evaluation import evaluate
    from mjx_gap.policy import make_policy

    env_cfg = replace(PRESETS["cpu"].env, physics="jax", episode_steps=60, goal_hold_steps=4)
    cfg = replace(PRESETS["cpu"], env=env_cfg, num_envs=4, horizon=4, hidden=(16, 16), critic_epochs=1)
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


def test_roll_curriculum_widens_on_success_and_caps():
    import math

    from mjx_gap.algos.qpg.train import initial_roll, widen_roll
    from mjx_gap.env import EnvConfig

    cfg = make_config(
        env=EnvConfig(gate_roll_max=math.radians(25)),
        roll_curriculum=True,
        roll_start_deg=10,
        roll_step_deg=10,
        roll_threshold=0.6,
    )
    r0 = initial_roll(cfg)
    assert r0 == pytest.approx(math.radians(10))
    assert widen_roll(cfg, r0, 0.59) == r0
    r1 = widen_roll(cfg, r0, 0.6)
    assert r1 == pytest.approx(math.radians(20))
    assert widen_roll(cfg, r1, 0.9) == pytest.approx(math.radians(25))  # capped at the env's range
    off = replace(cfg, roll_curriculum=False)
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

    from mjx_gap.algos.qpg.train import make_trainer, train
    from mjx_gap.policy import load_policy

    cfg, root, ts = curriculum_run
    assert float(ts.gate_roll_max) == pytest.approx(math.radians(90), abs=1e-6)
    with open(root / "a" / "curriculum.csv") as f:
        rows = f.read().splitlines()
    assert [float(r.split(",")[2]) for r in rows[1:]] == pytest.approx([0, 30, 60])
    assert os.path.exists(root / "a" / "metrics.csv")
    # fine-tuning starts from the run's networks (the same trainer otherwise: its compilation is cached)
    ft = replace(cfg, init_from=str(root / "a"), seed=5)
    _, ap, stats, _, _ = load_policy(str(root / "a"))
    ts2 = train(ft, str(root / "ft"), log=lambda *_: None, stop_at=0)
    init, _ = make_trainer(ft)
    fresh = init(jax.random.PRNGKey(ft.run.seed))
    moved = [float(np.abs(a - b).max()) for a, b in zip(jax.tree.leaves(ts2.actor_params), jax.tree.leaves(ap))]
    assert max(moved) < 0.05  # one small step from the loaded weights ...
    far = [float(np.abs(a - b).max()) for a, b in zip(jax.tree.leaves(fresh.actor_params), jax.tree.leaves(ap))]
    assert max(far) > 0.05  # ... which differ from a fresh initialisation
    # actor_only (a cold-start fine-tune of a visual actor): the run's actor, the fresh critic and normaliser
    from mjx_gap.algos.qpg.train import init_from_run

    only = init_from_run(fresh, str(root / "a"), actor_only=True)
    for got, want in (
        (only.actor_params, ap),
        (only.critic_params, fresh.critic_params),
        (only.target_params, fresh.target_params),
        (only.obs_stats, fresh.obs_stats),
    ):
        for a, b in zip(jax.tree.leaves(got), jax.tree.leaves(want)):
            np.testing.assert_array_equal(np.asarray(a), np.asarray(b))
    with pytest.raises(ValueError, match="init_critic=False"):
        replace(cfg, init_from=str(root / "a"), init_critic=False)


def test_mastered_roll_reads_the_curriculum(tmp_path):
    import math

    from mjx_gap.algos.qpg.train import mastered_roll
    from mjx_gap.env import EnvConfig

    cfg = make_config(env=EnvConfig(gate_roll_max=math.radians(90)), roll_curriculum=True, roll_threshold=0.6)
    d = tmp_path / "run"
    d.mkdir()
    (d / "curriculum.csv").write_text(
        "iteration,minutes,roll_deg,success,clean,collision,stalled,next_roll_deg\n"
        "100,1,0,0.8,0.8,0.2,0,10\n200,2,10,0.7,0.7,0.3,0,20\n300,3,20,0.3,0.3,0.7,0,20\n"
    )
    assert mastered_roll(str(d), cfg) == pytest.approx(math.radians(10))  # the widest range that passed
    plain = replace(cfg, roll_curriculum=False, env=EnvConfig(gate_roll_max=0.0))
    assert mastered_roll(str(d), plain) == 0.0


def test_csv_rows_keep_the_columns_of_an_existing_file(tmp_path):
    import csv

    from mjx_gap.rundir import append_csv_row

    path = str(tmp_path / "eval.csv")
    append_csv_row(path, {"iteration": 1, "success": 0.5})
    append_csv_row(path, {"iteration": 2, "success": 0.75, "missed": 0.1})  # a newer metric: dropped
    append_csv_row(path, {"iteration": 3})  # a missing one: left empty
    with open(path, newline="") as f:
        rows = list(csv.reader(f))
    assert rows == [["iteration", "success"], ["1", "0.5"], ["2", "0.75"], ["3", ""]]


def test_tensorboard_scalars_skip_undefined_values():
    from mjx_gap.rundir import tb_scalars

    class Writer:
        def __init__(self):
            self.got, self.flushed = {}, False

        def add_scalar(self, tag, value, step):
            self.got[tag] = (value, step)

        def flush(self):
            self.flushed = True

    w = Writer()
    row = {"iteration": 5, "time_to_pass_s": float("nan"), "success": np.float32(0.25), "note": "x", "n": 3}
    tb_scalars(w, "eval", row, 5, flush=True)
    assert w.got == {"eval/success": (0.25, 5), "eval/n": (3.0, 5)} and w.flushed
    tb_scalars(None, "eval", row, 5)  # no writer: nothing to do


def test_obs_gradient_changes_the_actor_gradient_and_not_the_loss():
    """QPG stops the gradient at every observation; obs_gradient=True lets it flow through the closed loop: the
    same rollout and loss, another (finite) gradient."""
    from mjx_gap.algos.qpg.train import PRESETS, trainer_parts

    env = replace(PRESETS["cpu"].env, episode_steps=40, goal_hold_steps=10, physics="jax")
    cfg = replace(PRESETS["cpu"], env=env, num_envs=2, horizon=6, hidden=(8, 8), critic_epochs=1)
    out = {}
    for flag in (False, True):
        parts = trainer_parts(replace(cfg, obs_gradient=flag))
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

    env = replace(PRESETS["cpu"].env, episode_steps=40, goal_hold_steps=10)
    if actor == "visual":
        env = replace(env, visual=True, cameras="forward")
    cfg = replace(PRESETS["cpu"], env=env, num_envs=2, horizon=2, hidden=(8, 8), critic_epochs=1, actor=actor)
    init, iteration = make_trainer(cfg)
    ts = jax.eval_shape(init, jax.random.PRNGKey(0))
    out, _ = jax.eval_shape(iteration, ts)
    leaves = jax.tree_util.tree_flatten_with_path(ts)[0]
    assert [jax.tree_util.keystr(p) for p, x in leaves if x.weak_type] == []
    assert jax.tree.structure(out) == jax.tree.structure(ts)
    changed = [
        jax.tree_util.keystr(p)
        for (p, x), y in zip(leaves, jax.tree.leaves(out))
        if (x.shape, x.dtype, x.weak_type) != (y.shape, y.dtype, y.weak_type)
    ]
    assert changed == []


def test_drop_rows_after_keeps_the_header_and_the_rows_up_to_the_iteration(tmp_path):
    from mjx_gap.rundir import drop_rows_after

    path = tmp_path / "m.csv"
    path.write_text("iteration,x\n" + "".join(f"{i},{i * 0.5}\n" for i in range(1, 6)))
    drop_rows_after(str(path), 3)
    assert path.read_text().splitlines() == ["iteration,x", "1,0.5", "2,1.0", "3,1.5"]
    drop_rows_after(str(path), 0)
    assert path.read_text().splitlines() == ["iteration,x"]
    drop_rows_after(str(tmp_path / "missing.csv"), 3)  # nothing to do
    assert not (tmp_path / "missing.csv").exists()


def test_runs_that_differ_in_host_fields_share_one_compiled_iteration():
    """make_trainer keys its cache on the config without RUN_ONLY's fields (seed, init_from, evaluation and
    checkpoint cadence, time limit): those runs share the jitted functions; any field the iteration reads does not."""

    from mjx_gap.algos.qpg.train import make_trainer

    base = make_config(num_envs=4, horizon=2, hidden=(8,))
    same = replace(base, seed=7, init_from="runs/x", eval_every=3, max_minutes=2.0, tensorboard=False)
    assert make_trainer(same) is make_trainer(base)
    other = replace(base, env=replace(base.env, w_clear=base.env.reward.w_clear + 1.0))
    assert make_trainer(other) is not make_trainer(base)
    assert make_trainer(replace(base, gamma=0.9)) is not make_trainer(base)


def test_reward_scale_scales_the_actor_loss():
    """The rollout's rewards are the environment's times reward_scale, and without a critic the actor loss is
    -(1/h) x the mean of their discounted sums (SPEC §10's loss, the bootstrap 0, the discount restarting at a
    reset inside the horizon)."""
    from mjx_gap.algos.qpg.train import PRESETS, trainer_parts

    env = replace(PRESETS["cpu"].env, episode_steps=12, goal_hold_steps=4)
    cfg = replace(
        PRESETS["cpu"], env=env, num_envs=4, horizon=4, hidden=(8, 8), critic=False, reward_scale=0.3, gamma=0.9
    )
    parts = trainer_parts(cfg)
    ts = jax.jit(parts["init"])(jax.random.PRNGKey(0))
    eps = jax.random.normal(jax.random.PRNGKey(1), (4, 4, 4))
    loss, (_, traj) = jax.jit(parts["rollout_loss"])(ts.actor_params, ts, eps)
    np.testing.assert_allclose(np.asarray(traj["r"]), 0.3 * np.asarray(traj["raw_reward"]), rtol=1e-6)
    assert not np.any(np.asarray(traj["v"])) and np.abs(np.asarray(traj["raw_reward"])).max() > 1e-3
    r, done = np.asarray(traj["r"], float), np.asarray(traj["done"])
    total, disc = np.zeros(4), np.ones(4)
    for k in range(4):  # after an episode ends inside the horizon, the next one's discount starts again at 1
        total += disc * r[k]
        disc = np.where(done[k], 1.0, disc * 0.9)
    assert float(loss) == pytest.approx(-total.mean() / 4, rel=1e-5)


def _tiny_curriculum_run(env=None, **fields):
    """The `cpu` preset cut to 4 iterations of 4 worlds and 2 steps, evaluated at 2 and 4, with the roll curriculum
    from level gates up to 10°; ``env`` and ``fields`` change the env's and the config's fields."""
    import math

    from mjx_gap.algos.qpg.train import PRESETS

    base = PRESETS["cpu"]
    env = replace(base.env, episode_steps=12, goal_hold_steps=4, gate_roll_max=math.radians(10), **(env or {}))
    small = dict(num_envs=4, horizon=2, hidden=(8,), critic_epochs=1, critic_minibatches=1, iterations=4)
    run = dict(eval_every=2, eval_envs=4, checkpoint_every=100, tensorboard=False)
    return replace(base, env=env, roll_curriculum=True, roll_start_deg=0.0, **small, **run, **fields)


def test_the_curriculum_widens_inside_the_training_loop(tmp_path):
    """With a threshold of 0 the curriculum widens at the first evaluation (iteration 2 of 4) to the env's 10°,
    the range the rest of the run trains on and its checkpoint keeps; curriculum.csv records the check."""
    import csv
    import math

    from mjx_gap.algos.qpg.train import train

    cfg = _tiny_curriculum_run(roll_step_deg=10.0, roll_threshold=0.0)
    ts = train(cfg, str(tmp_path / "run"), log=lambda *_: None)
    assert int(ts.iteration) == 4 and float(ts.gate_roll_max) == pytest.approx(math.radians(10))
    with open(tmp_path / "run" / "curriculum.csv") as f:
        rows = list(csv.DictReader(f))
    assert [(r["iteration"], float(r["roll_deg"]), float(r["next_roll_deg"])) for r in rows] == [("2", 0.0, 10.0)]


def test_past_gate_on_clean_latches_at_the_trigger():
    from mjx_gap.algos.qpg.train import PAST_GATE_TRIGGER, initial_past_gate, next_past_gate

    on = make_config(past_gate_on_clean=0.2)
    assert initial_past_gate(on) == 0.0 and PAST_GATE_TRIGGER == 0.5
    assert next_past_gate(on, 0.0, 0.49) == 0.0 and next_past_gate(on, 0.0, 0.5) == 0.2
    assert next_past_gate(on, 0.2, 0.0) == 0.2  # latched: a later evaluation that passes less keeps it on
    off = make_config(env=make_env(start_past_gate=0.3))
    assert initial_past_gate(off) == 0.3 and next_past_gate(off, 0.3, 1.0) == 0.3
    with pytest.raises(ValueError, match="set one of them"):
        make_config(past_gate_on_clean=0.2, env=make_env(start_past_gate=0.3))
    with pytest.raises(ValueError, match="past_gate_on_clean must lie"):
        make_config(past_gate_on_clean=1.0)


def test_past_gate_curriculum_switches_on_inside_the_training_loop(tmp_path, monkeypatch):
    """The past-gate starts switch on at the first evaluation (iteration 2 of 4) because the roll curriculum's
    evaluation of the training range (level gates) is clean, while the full distribution's is not (the evaluations'
    clean rates are set to 1 and 0 here): the state, its checkpoint and metrics.csv carry the probability from then
    on. A checkpoint written before the field existed resumes with the config's initial probability."""
    import csv
    import math

    import flax.serialization

    import mjx_gap.algos.qpg.train as qt

    real = qt.evaluate

    def evaluate(env_cfg, *args, **kwargs):  # the real evaluation, its clean rate replaced
        ev = real(env_cfg, *args, **kwargs)
        return dict(ev, clean=1.0 if env_cfg.gate_roll_max < math.radians(10) else 0.0)

    monkeypatch.setattr(qt, "evaluate", evaluate)
    # the range stays level (success on it is below 1)
    cfg = _tiny_curriculum_run(roll_threshold=1.0, past_gate_on_clean=0.3, env=dict(start_past_gate=0.0))
    out = tmp_path / "run"
    ts = qt.train(cfg, str(out), log=lambda *_: None)
    assert float(ts.past_gate) == pytest.approx(0.3)
    with open(out / "metrics.csv") as f:
        assert [float(r["past_gate"]) for r in csv.DictReader(f)] == pytest.approx([0.0, 0.0, 0.3, 0.3])
    ckpt = out / "checkpoint.msgpack"
    state = flax.serialization.msgpack_restore(ckpt.read_bytes())
    assert float(state.pop("past_gate")) == pytest.approx(0.3)
    ckpt.write_bytes(flax.serialization.msgpack_serialize(state))
    old = qt.train(cfg, str(out), log=lambda *_: None)  # at its last iteration already: restored, not trained
    assert int(old.iteration) == 4 and float(old.past_gate) == 0.0


def test_absorbing_termination_bootstraps_with_the_final_reward_for_ever():
    """With the floor above the start every step terminates: SPEC's bootstrap is 0, so the loss is -(1/h) x the mean
    of the rewards summed over the horizon (the discount restarting at every reset); absorbing_termination
    bootstraps r_T / (1 - gamma) instead, which makes each step's term r_T / (1 - gamma)."""
    from mjx_gap.algos.qpg.train import PRESETS, trainer_parts

    env = replace(PRESETS["cpu"].env, episode_steps=12, goal_hold_steps=4, z_min=5.0, physics="jax")
    cfg = replace(PRESETS["cpu"], env=env, num_envs=4, horizon=3, hidden=(8, 8), critic_epochs=1, gamma=0.9)
    out = {}
    for flag in (False, True):
        parts = trainer_parts(replace(cfg, absorbing_termination=flag))
        ts = jax.jit(parts["init"])(jax.random.PRNGKey(0))
        eps = jax.random.normal(jax.random.PRNGKey(1), (3, 4, 4))
        out[flag] = jax.jit(parts["rollout_loss"])(ts.actor_params, ts, eps)
    for flag, scale in ((False, 1.0), (True, 1.0 / (1.0 - 0.9))):
        loss, (_, traj) = out[flag]
        r, v = np.asarray(traj["r"], float), np.asarray(traj["v"], float)
        assert np.asarray(traj["terminated"]).all() and np.abs(r).max() > 1e-3
        np.testing.assert_allclose(v, r / 0.1 if flag else 0.0, rtol=1e-5, atol=1e-6)
        assert float(loss) == pytest.approx(-scale * r.sum(0).mean() / 3, rel=1e-5)
    with pytest.raises(ValueError, match="absorbing_termination needs gamma < 1"):
        make_config(absorbing_termination=True, gamma=1.0)

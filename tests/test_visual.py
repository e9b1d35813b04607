"""Stage 2: the visual actor inside the same trainer; warm start; recurrent state handling."""

import jax
import jax.numpy as jnp
import numpy as np
import optax
import pytest

from mjx_gap.algos.qpg.train import PRESETS, make_trainer, train, trainer_parts
from mjx_gap.config import make_config, replace
from mjx_gap.env import PRIVILEGED_DIM, EnvConfig
from mjx_gap.evaluation import evaluate
from mjx_gap.networks import RunningStats
from mjx_gap.policy import load_policy, make_policy, networks
from mjx_gap.rundir import save_policy_run


def tiny_stage1():
    env = replace(PRESETS["cpu"].env, episode_steps=30, goal_hold_steps=5)
    return replace(
        PRESETS["cpu"],
        env=env,
        num_envs=4,
        horizon=4,
        iterations=2,
        eval_every=0,
        checkpoint_every=2,
        hidden=(16, 16),
        critic_epochs=1,
    )


def test_visual_needs_visual_env():
    with pytest.raises(ValueError, match="visual"):
        make_config(actor="visual")


@pytest.fixture(scope="module")
def warm_visual(tmp_path_factory):
    """A stage-1 run directory written directly (a trained one costs a compile and shows nothing more): critic,
    target critic and normaliser unlike anything the visual run would draw for itself; and the frozen-critic visual
    config warm-started from it. Both tests below use this one config, so they share one compiled trainer
    (``make_trainer`` is cached per config)."""
    root = tmp_path_factory.mktemp("warm")
    s1 = tiny_stage1()
    actor, critic = networks(s1)
    cp1 = critic.init(jax.random.PRNGKey(11), jnp.zeros((PRIVILEGED_DIM,)))
    tp1 = critic.init(jax.random.PRNGKey(12), jnp.zeros((PRIVILEGED_DIM,)))
    stats1 = RunningStats.create(PRIVILEGED_DIM).update(jax.random.normal(jax.random.PRNGKey(13), (8, PRIVILEGED_DIM)))
    save_policy_run(str(root / "s1"), s1, actor.init(jax.random.PRNGKey(10)), stats1, cp1, tp1)
    # episodes of exactly two horizons, all worlds starting together (desync off)
    env = replace(s1.env, visual=True, cameras="forward", episode_steps=8, goal_hold_steps=1)
    # the encoder's gradient batched over the horizon (the same gradient: test below; at the tests' XLA level 0 the
    # convolutions' backward pass inside the scan costs about 30 s an iteration)
    vcfg = replace(
        s1,
        actor="visual",
        env=env,
        desync=False,
        critic_from=str(root / "s1"),
        train_critic=False,
        iterations=2,
        visual_encoder_grad="batched",
    )
    return root, vcfg, (cp1, tp1, stats1)


def test_recurrent_state_resets_and_is_detached(warm_visual):
    # the GRU state is live after the first horizon and zero after the second, whose last step resets every world
    _, vcfg, _ = warm_visual
    init, it = make_trainer(vcfg)
    ts = init(jax.random.PRNGKey(0))
    assert ts.actor_carry.shape == (4, 256)
    ts, m = it(ts)
    assert np.isfinite(float(m["actor_loss"])) and bool(np.all(np.asarray(ts.env_state.step) == 4))
    assert bool(np.all(np.abs(np.asarray(ts.actor_carry)).sum(axis=1) > 0))  # every world's state carried on
    ts, m = it(ts)
    assert np.isfinite(float(m["actor_loss"])) and float(jnp.abs(ts.actor_carry).max()) == 0.0


@pytest.mark.slow
def test_warm_start_copies_critic_and_visual_policy_evaluates(warm_visual):
    root, vcfg, (cp1, tp1, stats1) = warm_visual
    ts = train(vcfg, str(root / "s2"), log=lambda *_: None)
    assert int(ts.iteration) == 2
    for want, got in ((cp1, ts.critic_params), (tp1, ts.target_params)):
        for a, b in zip(jax.tree.leaves(want), jax.tree.leaves(got), strict=True):
            np.testing.assert_array_equal(np.asarray(a), np.asarray(b))  # frozen: still the stage-1 critic
    np.testing.assert_array_equal(np.asarray(stats1.mean), np.asarray(ts.obs_stats.mean))
    cfg2, ap, st, _, _ = load_policy(str(root / "s2"))
    assert cfg2.net.actor == "visual"
    ev = evaluate(cfg2.env, make_policy(cfg2, ap, st), jax.random.PRNGKey(0), 2, batch=2)
    assert ev["episodes"] == 2
    bad = replace(vcfg, hidden=(8,), train_critic=True)
    with pytest.raises(ValueError, match="layer sizes"):
        train(bad, str(root / "s3"), log=lambda *_: None)


def test_batched_encoder_gradient_is_the_scan_gradient():
    """visual_encoder_grad="batched" (features with the encoder stopped, ∂L/∂f_t through zero offsets, one batched
    VJP of the encoder over the horizon's masks) gives the loss, trajectory and gradient of the scan's own."""
    with pytest.raises(ValueError, match="visual_encoder_grad"):
        replace(tiny_stage1(), visual_encoder_grad="loop")
    s1 = tiny_stage1()
    env = replace(s1.env, visual=True, cameras="forward", episode_steps=8, goal_hold_steps=1)
    cfg = replace(s1, actor="visual", env=env, visual_moments=True)
    eps = jax.random.normal(jax.random.PRNGKey(3), (cfg.horizon, cfg.num_envs, 4))
    out = {}
    for mode in ("scan", "batched"):
        parts = trainer_parts(replace(cfg, visual_encoder_grad=mode))
        ts = jax.jit(parts["init"])(jax.random.PRNGKey(0))
        out[mode] = jax.jit(parts["actor_gradient"])(ts.actor_params, ts, eps)
    (loss_a, (_, traj_a)), grad_a = out["scan"]
    (loss_b, (_, traj_b)), grad_b = out["batched"]
    np.testing.assert_allclose(float(loss_b), float(loss_a), rtol=1e-6)
    assert set(traj_b) == set(traj_a)
    np.testing.assert_allclose(np.asarray(traj_b["r"]), np.asarray(traj_a["r"]), rtol=1e-6, atol=1e-6)
    enc = grad_a["params"]["encoder"]
    assert float(optax.tree_utils.tree_norm(enc)) > 0  # the encoder does get a gradient
    for a, b in zip(jax.tree.leaves(grad_a), jax.tree.leaves(grad_b), strict=True):
        np.testing.assert_allclose(np.asarray(b), np.asarray(a), rtol=1e-4, atol=1e-6 * float(np.abs(a).max() + 1e-12))


def test_visual_actor_feature_projection_sizes():
    """features=0 is SPEC §10's direct flatten (12.1 M parameters at 84 x 300, almost all GRU input weights); the
    default projection to 32 features keeps the checkpoint small (DEVIATIONS 19). Same outputs' shapes."""
    from mjx_gap.networks import VisualActor

    def size(features):
        net = VisualActor(features=features)
        p = net.init(jax.random.PRNGKey(0), jnp.zeros((84, 300)), jnp.zeros(12), jnp.zeros(256))
        mu, log_std, carry = net.apply(p, jnp.ones((84, 300), bool), jnp.ones(12), jnp.zeros(256))
        assert mu.shape == (4,) and log_std.shape == (4,) and carry.shape == (256,)
        return sum(x.size for x in jax.tree.leaves(p))

    flat = 7 * 34 * 64  # the CNN's output for one 84 x 300 mask
    gru_in = lambda n: 3 * (n + 256) * 256 + 3 * 256 * 256  # noqa: E731  flax GRUCell: input and hidden kernels
    spec, small = size(0), size(32)
    assert spec > 12_000_000 and small < 1_000_000
    assert spec - small == gru_in(flat + 12) - gru_in(32 + 12) - (flat * 32 + 32)
    from mjx_gap.policy import ActorSpec  # the config's field builds that network

    for n in (0, 32):
        assert ActorSpec(make_config(actor="visual", visual_features=n, env=EnvConfig(visual=True))).net.features == n


def test_masks_encoded_in_one_batch_give_the_per_step_outputs():
    """networks.encode_masks over a (B, T) stack of masks, fed step by step as features, gives the actor's outputs
    and recurrent states of calling it on each mask, with and without remat, and with
    the mask moments appended."""
    from mjx_gap.networks import VisualActor, encode_masks

    masks = jax.random.uniform(jax.random.PRNGKey(3), (2, 3, 84, 150)) > 0.9  # (B, T, 84, 150)
    low = jax.random.normal(jax.random.PRNGKey(4), (2, 3, 12))
    for remat, moments in ((True, False), (False, False), (True, True)):
        net = VisualActor(remat=remat, moments=moments)
        p = net.init(jax.random.PRNGKey(0), jnp.zeros((84, 150)), jnp.zeros(12), jnp.zeros(256))
        feats = encode_masks(net, p, masks)
        assert feats.shape == (2, 3, 32 + 14 * moments)
        h_a = h_b = jnp.zeros((2, 256))
        for t in range(3):
            mu_a, _, h_a = net.apply(p, masks[:, t], low[:, t], h_a)
            mu_b, _, h_b = net.apply(p, None, low[:, t], h_b, features=feats[:, t])
            np.testing.assert_allclose(mu_a, mu_b, atol=1e-6)
            np.testing.assert_allclose(h_a, h_b, atol=1e-6)
        assert float(jnp.abs(h_a).max()) > 0.0


def test_mask_moments_reach_the_gru():
    """With ``moments`` the encoder's output is the CNN's features followed by render.mask_moments times the fixed
    gains (the CNN's weights and output unchanged by the option)."""
    from mjx_gap.networks import MOMENT_GAIN, MaskEncoder
    from mjx_gap.render import mask_moments

    masks = jax.random.uniform(jax.random.PRNGKey(5), (4, 84, 300)) > 0.95
    enc, plain = MaskEncoder(32, moments=True), MaskEncoder(32)
    p = enc.init(jax.random.PRNGKey(0), masks)
    out = enc.apply(p, masks)
    assert out.shape == (4, 32 + 28)
    np.testing.assert_allclose(out[:, :32], plain.apply(p, masks), atol=1e-6)  # the same CNN weights
    np.testing.assert_allclose(out[:, 32:], mask_moments(masks) * jnp.tile(jnp.asarray(MOMENT_GAIN), 2), atol=1e-6)


def test_visual_actor_remat_matches_stored_activations():
    """Recomputing the CNN in the backward pass changes neither the outputs nor the gradients."""
    from mjx_gap.networks import VisualActor

    mask = jax.random.uniform(jax.random.PRNGKey(1), (3, 84, 150)) > 0.9
    low, carry = jnp.ones((3, 12)), jnp.zeros((3, 256))
    nets = [VisualActor(remat=r, mean_bias=(0.1, 0.0, 0.0, 0.0)) for r in (True, False)]
    params = nets[0].init(jax.random.PRNGKey(0), mask, low, carry)

    def loss(p, net):
        mu, _, c = net.apply(p, mask, low, carry)
        return jnp.sum(mu**2) + jnp.sum(c**2)

    (l1, g1), (l0, g0) = (jax.value_and_grad(loss)(params, n) for n in nets)
    assert float(l1) == pytest.approx(float(l0), rel=1e-6) and float(l1) > 0
    for a, b in zip(jax.tree.leaves(g1), jax.tree.leaves(g0)):
        np.testing.assert_allclose(np.asarray(a), np.asarray(b), rtol=1e-5, atol=1e-7)
    assert any(float(jnp.abs(g).max()) > 0 for g in jax.tree.leaves(g1["params"]["encoder"]))


def test_visual_cli_inherits_the_stage1_recipe(tmp_path):
    import json

    from mjx_gap.rundir import config_to_dict
    from mjx_gap.train.visual import build_config, make_parser

    s1 = replace(tiny_stage1(), log_std_init=-2.5, value_grad_warmup=7)
    (tmp_path / "s1").mkdir()
    (tmp_path / "s1" / "config.json").write_text(json.dumps({"config": config_to_dict(s1)}))  # as train writes it

    def cfg(*argv):
        return build_config(make_parser().parse_args(["--critic-from", str(tmp_path / "s1"), *argv]))

    warm = cfg()
    assert warm.net.actor == "visual" and warm.env.visual and warm.critic_from == str(tmp_path / "s1")
    assert warm.net.log_std_init == -2.5 and warm.net.hidden == s1.net.hidden and warm.value_grad_warmup == 0
    cold = cfg("--cold-start")
    assert cold.critic_from == "" and cold.value_grad_warmup == 7 and cold.env == warm.env
    assert cold.init_critic and cfg("--set", "init_from=runs/d").init_critic  # (only with init_from, below)
    assert not cfg("--cold-start", "--set", "init_from=runs/d").init_critic  # the fine-tuned actor alone
    assert cfg("--frozen-critic", "--set", "init_from=runs/d").init_critic
    assert cfg("--set", "env.w_hover=40", "--gate-roll-max-deg", "0").env.reward.w_hover == 40.0
    assert cfg("--single-camera").env.cameras == "forward"


def test_visual_cli_rejects_missing_critic(capsys, tmp_path):
    import json

    from mjx_gap.rundir import config_to_dict
    from mjx_gap.train.visual import main

    with pytest.raises(SystemExit):
        main([])
    assert "--critic-from" in capsys.readouterr().err
    with pytest.raises(SystemExit):
        main(["--critic-from", "/nonexistent/stage1"])
    assert "no config.json" in capsys.readouterr().err
    (tmp_path / "config.json").write_text(json.dumps({"config": config_to_dict(tiny_stage1())}))
    with pytest.raises(SystemExit):
        main(["--critic-from", str(tmp_path), "--set", "init_from=/nonexistent/run", "--out", str(tmp_path / "v")])
    assert "no policy.msgpack" in capsys.readouterr().err and not (tmp_path / "v").exists()
    assert EnvConfig(visual=True).rig.shape == (84, 300)

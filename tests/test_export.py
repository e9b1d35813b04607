"""ONNX export (mjx_gap.export) against the JAX policies it was written from, in onnxruntime."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from mjx_gap.config import make_config, replace

ort = pytest.importorskip("onnxruntime")


def _session(model):
    return ort.InferenceSession(model.SerializeToString(), providers=["CPUExecutionProvider"])


def _rollout_obs(env_cfg, policy, worlds: int, steps: int):
    """Observations of ``worlds`` episodes flown ``steps`` steps by ``policy`` (pure-JAX physics): a list, one per step."""
    from mjx_gap.env import GapEnv

    env = GapEnv(replace(env_cfg, physics="jax"))
    s = jax.vmap(env.reset)(jax.random.split(jax.random.PRNGKey(0), worlds))
    act = jax.jit(jax.vmap(lambda o, c: policy.apply(policy.params, o, c)))
    step = jax.jit(jax.vmap(env.step))
    carry, out = jnp.zeros((worlds, policy.carry_dim)), []
    for _ in range(steps):
        out.append(jax.device_get(s.obs))
        a, carry = act(s.obs, carry)
        s = step(s, a)
    return out


@pytest.mark.parametrize("ckpt", ["pretrained/expert", "pretrained/expert_first"])  # without and with LayerNorm
def test_expert_matches_the_jax_policy_on_recorded_observations(ckpt):
    from mjx_gap.export import checkpoint_model
    from mjx_gap.policy import load_policy, make_policy

    cfg, ap, stats, _, _ = load_policy(ckpt)
    policy = make_policy(cfg, ap, stats)
    obs = np.concatenate([o["privileged"] for o in _rollout_obs(cfg.env, policy, 4, 30)])  # (120, 29)
    ref = jax.vmap(lambda o: policy.apply(policy.params, {"privileged": o}, jnp.zeros(0))[0])(obs)
    (got,) = _session(checkpoint_model(ckpt)).run(["action"], {"obs": obs.astype(np.float32)})
    assert got.shape == (120, 4)
    np.testing.assert_allclose(got, np.asarray(ref), atol=1e-5, rtol=0)


def test_visual_actor_matches_step_by_step_with_its_gru_state_carried():
    """A visual actor (random weights) flown 50 steps: onnxruntime, fed its own ``carry_out`` back, gives the JAX
    policy's actions and GRU states on the recorded masks."""
    from mjx_gap.env import PRIVILEGED_DIM, EnvConfig
    from mjx_gap.export import visual_model
    from mjx_gap.networks import RunningStats
    from mjx_gap.policy import ActorSpec, make_policy

    cfg = make_config(actor="visual", env=EnvConfig(visual=True, physics="jax"))
    spec = ActorSpec(cfg)
    params = spec.init(jax.random.PRNGKey(1))
    policy = make_policy(cfg, params, RunningStats.create(PRIVILEGED_DIM))
    sess = _session(visual_model(spec.net, params, tuple(spec.mask_shape)))
    apply = jax.jit(jax.vmap(lambda o, c: policy.apply(policy.params, o, c)))
    carry, ort_carry = jnp.zeros((3, spec.carry_dim)), np.zeros((3, spec.carry_dim), np.float32)
    recorded = _rollout_obs(cfg.env, policy, 3, 50)
    assert sum(float(o["mask"].mean()) for o in recorded) > 0  # the gate is in view
    for obs in recorded:
        action, carry = apply(obs, carry)
        got, ort_carry = sess.run(
            ["action", "carry_out"],
            {"mask": obs["mask"].astype(np.float32), "lowdim": obs["lowdim"], "carry": ort_carry},
        )
        np.testing.assert_allclose(got, np.asarray(action), atol=1e-5, rtol=0)
        np.testing.assert_allclose(ort_carry, np.asarray(carry), atol=1e-5, rtol=0)
    assert np.abs(ort_carry).max() > 1e-3  # the state moved


def test_cli_writes_the_model_and_refuses_bad_paths(tmp_path, capsys):
    import onnx

    from mjx_gap.export import main

    out = tmp_path / "expert.onnx"
    assert main(["--checkpoint", "pretrained/expert", "--out", str(out)]) == 0
    model = onnx.load(str(out))
    assert [i.name for i in model.graph.input] == ["obs"] and [o.name for o in model.graph.output] == ["action"]
    assert sorted(p.name for p in tmp_path.iterdir()) == ["expert.onnx"]  # no temporary file left
    for argv, why in (
        (["--checkpoint", str(tmp_path), "--out", str(tmp_path / "x.onnx")], "not a run directory"),
        (["--checkpoint", "pretrained/expert", "--out", str(tmp_path)], "is a directory"),
    ):
        with pytest.raises(SystemExit) as e:
            main(argv)
        assert e.value.code == 2 and why in capsys.readouterr().err
    assert not (tmp_path / "x.onnx").exists()


def test_exported_expert_flies_the_episodes_the_jax_policy_flies():
    """Closed loop: the exported expert, stepped in onnxruntime inside the environment's loop, succeeds in the same
    episodes as the JAX policy under ``evaluate`` (pure-JAX physics here; the CLI's --verify uses MJX)."""
    from mjx_gap.env import full_distribution
    from mjx_gap.evaluation import _eval_runner
    from mjx_gap.export import checkpoint_model, fly_onnx
    from mjx_gap.policy import load_policy, make_policy

    cfg, ap, stats, _, _ = load_policy("pretrained/expert")
    env_cfg = replace(full_distribution(cfg.env), physics="jax", gate_roll_max=0.5)
    key = jax.random.PRNGKey(0)
    got = fly_onnx(checkpoint_model("pretrained/expert"), env_cfg, key, 12)
    pol = make_policy(cfg, ap, stats)
    final = _eval_runner(env_cfg, pol.apply, pol.carry_dim, 12)(pol.params, jax.random.split(key)[1])[0]
    ref = np.asarray(final["success"])
    assert got.shape == (12,) and ref.any()  # some episodes succeed, so agreement is not all-zero
    assert (got != ref).sum() <= 1, (got, ref)

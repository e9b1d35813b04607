import jax
import pytest

from mjx_gap.algos.qpg.train import trainer_parts
from mjx_gap.config import make_config
from mjx_gap.env import make_env
from mjx_gap.rundir import save_policy_run
from mjx_gap.tools.gradcheck import diagnose, main


def _run(tmp_path, **over):
    """A run directory of an untrained small expert (the tool reads any checkpoint)."""
    env = make_env(physics="jax", episode_steps=60, goal_hold_steps=10, **over.pop("env", {}))
    cfg = make_config(env=env, num_envs=8, horizon=8, hidden=(16, 16), layer_norm=False, critic_minibatches=1, **over)
    ts = jax.jit(trainer_parts(cfg)["init"])(jax.random.PRNGKey(1))
    save_policy_run(str(tmp_path), cfg, ts.actor_params, ts.obs_stats, ts.critic_params, ts.target_params)
    return str(tmp_path)


def test_gradcheck_reference(tmp_path):
    """With the gradient through the closed loop and the full model itself (obs_gradient, grad_model="full"), no
    critic and no progress term (whose direction SPEC stop-gradients), the gradient is the objective's own: the
    predicted change is the realised one at small steps, so the finite-difference machinery is right. The critic's
    correlation is a correlation."""
    run = _run(tmp_path, obs_gradient=True, critic=False, env=dict(grad_model="full", w_prog=0.0))
    res = diagnose(run, envs=8, warmup=0, states=8, mc_steps=5)
    small = res["actor"]["steps"][0]
    assert small["ratio"] == pytest.approx(1.0, abs=0.05), res["actor"]
    assert -1.0 <= res["critic"]["correlation"] <= 1.0 and res["critic"]["states"] > 2


def test_gradcheck_cli_errors(tmp_path, capsys):
    with pytest.raises(SystemExit) as e:
        main(["--checkpoint", str(tmp_path / "missing")])
    assert e.value.code == 2 and "config.json" in capsys.readouterr().err
    with pytest.raises(SystemExit) as e:
        main(["--checkpoint", str(tmp_path), "--states", "0"])
    assert e.value.code == 2

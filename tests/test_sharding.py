"""The environment batch sharded over several (host) devices gives the same iteration as one device."""

import os
import subprocess
import sys
import textwrap

import pytest

SCRIPT = textwrap.dedent(
    """
    import sys
    import jax, numpy as np
    from mjx_gap.algos.qpg.train import PRESETS, make_trainer, shard_state
    from mjx_gap.config import replace
    assert len(jax.devices()) == 2, jax.devices()
    env = replace(PRESETS["cpu"].env, episode_steps=40, goal_hold_steps=10)
    cfg = replace(PRESETS["cpu"], env=env, num_envs=8, horizon=8, hidden=(32, 32), critic_epochs=1)
    init, it = make_trainer(cfg)
    a = init(jax.random.PRNGKey(0))
    b = shard_state(a)
    assert len(jax.tree.leaves(b.env_state)[0].sharding.device_set) == 2
    for _ in range(2):
        a, ma = it(a)
        b, mb = it(b)
    for x, y in zip(jax.tree.leaves(a.actor_params), jax.tree.leaves(b.actor_params)):
        np.testing.assert_allclose(np.asarray(x), np.asarray(y), rtol=2e-4, atol=2e-5)
    np.testing.assert_allclose(float(ma["reward"]), float(mb["reward"]), rtol=1e-4, atol=1e-5)
    print("ok")
    """
)


@pytest.mark.slow
def test_sharded_iteration_matches_single_device():
    flags = f"{os.environ.get('XLA_FLAGS', '')} --xla_force_host_platform_device_count=2".strip()  # keeps conftest's
    env = dict(os.environ, XLA_FLAGS=flags, JAX_PLATFORMS="cpu")
    r = subprocess.run(
        [sys.executable, "-c", SCRIPT],
        env=env,
        capture_output=True,
        text=True,
        timeout=600,
        cwd=os.path.dirname(os.path.dirname(os.path.abspath(__file__))),
    )
    assert r.returncode == 0 and "ok" in r.stdout, r.stderr[-3000:]

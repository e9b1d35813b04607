"""jax.grad through a 64-step QPG-style rollout: finite, and equal to finite differences on the surrogate path."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from mjx_gap.env import EnvConfig, GapEnv

H = 64
GAMMA = 0.99


def qpg_loss(env, theta, s0, stop_obs=True):
    """Linear policy on stop-gradiented observations; loss = -(1/h) Σ γ^k R_k."""
    hover = jnp.asarray(env.config.params.hover_action)

    def body(carry, k):
        s, acc = carry
        o = s.obs["privileged"]
        o = jax.lax.stop_gradient(o) if stop_obs else o
        a = jnp.tanh(jnp.arctanh(hover) + 0.05 * jnp.tanh(theta @ o))
        s = env.step(s, a)
        return (s, acc + GAMMA**k * s.reward), None

    (s, acc), _ = jax.lax.scan(body, (s0, 0.0), jnp.arange(H))
    return -acc / H


@pytest.mark.parametrize("physics", ["jax", "mjx"])
def test_qpg_gradient_finite_with_alignment(physics):
    env = GapEnv(EnvConfig(physics=physics))
    s0 = env.reset(jax.random.PRNGKey(0))
    theta = 0.01 * jax.random.normal(jax.random.PRNGKey(1), (4, 29))
    g = jax.jit(jax.grad(lambda th: qpg_loss(env, th, s0)))(theta)
    assert np.all(np.isfinite(np.asarray(g))) and float(jnp.abs(g).max()) > 0


class SurrogateOnly(GapEnv):
    """The environment with the full model replaced by the surrogate: alignment is then the identity and
    the rollout is one smooth differentiable function, so finite differences must match jax.grad."""

    def step(self, state, action):
        from mjx_gap.physics import surrogate_step

        x_sim = surrogate_step(self.config.params, state.quad, action, self.config.dt)
        return self.finish_step(state, action, x_sim, x_sim, jnp.array(False))


def test_gradient_matches_finite_differences_on_surrogate_path():
    env = SurrogateOnly(EnvConfig(physics="jax"))
    s0 = env.reset(jax.random.PRNGKey(2))
    theta = 0.01 * jax.random.normal(jax.random.PRNGKey(3), (4, 29))
    d = jax.random.normal(jax.random.PRNGKey(4), theta.shape)
    d = d / jnp.linalg.norm(d)
    f = jax.jit(lambda th: qpg_loss(env, th, s0, stop_obs=False))
    g = jax.jit(jax.grad(lambda th: qpg_loss(env, th, s0, stop_obs=False)))(theta)
    eps = 1e-2
    fd = (float(f(theta + eps * d)) - float(f(theta - eps * d))) / (2 * eps)
    an = float(jnp.sum(g * d))
    assert an == pytest.approx(fd, rel=0.03, abs=1e-4)


def test_full_grad_model_differentiates_the_full_model():
    """grad_model="full": a step's gradient is the pure-JAX full model's (checked by finite differences),
    not the surrogate's; the trainer refuses it with MJX physics (which is not differentiated)."""
    import dataclasses

    from mjx_gap.algos.qpg.train import PRESETS, trainer_parts

    cfg = PRESETS["cpu"]
    with pytest.raises(ValueError, match="physics='jax'"):
        trainer_parts(dataclasses.replace(cfg, env=dataclasses.replace(cfg.env, physics="mjx", grad_model="full")))
    s0 = GapEnv(EnvConfig(physics="jax")).reset(jax.random.PRNGKey(6))
    a0 = jnp.array([0.1, 0.3, -0.2, 0.25])

    def velocity_after(env, a, steps=3):
        s = s0
        for _ in range(steps):
            s = env.step(s, a)
        return s.quad.vel

    full = GapEnv(EnvConfig(physics="jax", grad_model="full"))
    f_full = lambda a: velocity_after(full, a)  # noqa: E731
    jac_full = np.asarray(jax.jit(jax.jacobian(f_full))(a0))
    jac_sur = np.asarray(jax.jit(jax.jacobian(lambda a: velocity_after(GapEnv(EnvConfig(physics="jax")), a)))(a0))
    eps = 1e-3
    v = np.asarray(jax.jit(jax.vmap(f_full))(jnp.concatenate([a0 + eps * jnp.eye(4), a0 - eps * jnp.eye(4)])))
    fd = (v[:4] - v[4:]).T / (2 * eps)  # (3, 4): d velocity / d action
    np.testing.assert_allclose(jac_full, fd, rtol=0.02, atol=2e-4)
    assert np.abs(jac_full - jac_sur).max() > 10 * np.abs(jac_full - fd).max()

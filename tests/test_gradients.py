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
